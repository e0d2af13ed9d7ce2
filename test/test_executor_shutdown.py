"""The node on the EventsExecutor (the default) starts, serves and stops cleanly on signals.

rclpy 7.1's EventsExecutor, stopped by rclpy's own signal handler, never returns from ``spin()``
and busy-loops; :mod:`robot_dynamics_ros.ros.spinning` works around it. Here two ``dynamics_node``
processes run at once (UR5, own namespaces; one per signal, to stay within the time budget):
both must answer joint_states on ``~/gravity`` with the core's g(q) (callbacks really are
dispatched), then exit with status 0 within a few seconds of SIGINT resp. SIGTERM sent to the
process group. A regression of the trap shows as a timeout here.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]

STARTUP_TIMEOUT = 30.0  # s: Python start-up with the re-exec, on a shared 2-core machine
EXIT_TIMEOUT = 8.0  # s: the spin loop checks the stop flag every 0.1 s; the rest is teardown
#: Same double-precision algorithm on the same doubles; float64 fields round-trip exactly.
EXACT = 1e-9


def test_events_executor_serves_and_stops_on_sigint_and_sigterm(ros_env, venv_bin, tmp_path,
                                                                 ros_context):
    script = venv_bin / "dynamics_node"
    assert script.exists(), "the package must be installed (make venv)"
    signals = {"/ev_int": signal.SIGINT, "/ev_term": signal.SIGTERM}
    processes: dict[str, subprocess.Popen] = {}
    logs = {}
    node = rclpy.create_node("executor_shutdown_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        for namespace in signals:
            logs[namespace] = open(tmp_path / f"{namespace[1:]}.log", "w")
            processes[namespace] = subprocess.Popen(
                [str(script), "--executor", "events", "--ros-args", "-p", "robot:=ur5",
                 "-r", f"__ns:={namespace}"],
                env=ros_env, stdout=logs[namespace], stderr=subprocess.STDOUT,
                start_new_session=True)
        dynamics = RobotDynamics(load_model(robot="ur5"))
        q = np.array([0.1, -1.2, 0.8, -0.4, 1.1, 0.3])
        received: dict[str, JointState] = {}
        publishers = {}
        for namespace in signals:
            publishers[namespace] = node.create_publisher(
                JointState, f"{namespace}/joint_states",
                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            node.create_subscription(
                JointState, f"{namespace}/robot_dynamics/gravity",
                lambda message, key=namespace: received.__setitem__(key, message), 10)
        command = JointState(name=list(dynamics.joint_names), position=q.tolist())
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while len(received) < len(signals) and time.monotonic() < deadline:
            for namespace, process in processes.items():
                assert process.poll() is None, (tmp_path / f"{namespace[1:]}.log").read_text()
                publishers[namespace].publish(command)
            executor.spin_once(timeout_sec=0.05)
        assert set(received) == set(signals), f"no ~/gravity from {set(signals) - set(received)}"
        expected = dynamics.gravity_torques(q)
        for message in received.values():
            assert list(message.name) == list(dynamics.joint_names)
            np.testing.assert_allclose(message.effort, expected, rtol=0, atol=EXACT)

        for namespace, number in signals.items():
            os.killpg(processes[namespace].pid, number)
        for namespace, process in processes.items():
            try:
                status = process.wait(EXIT_TIMEOUT)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{signals[namespace].name}: node still running after "
                            f"{EXIT_TIMEOUT} s (EventsExecutor shutdown trap)")
            log = Path(logs[namespace].name).read_text()
            assert status == 0, f"{signals[namespace].name}: exit status {status}\n{log}"
            assert "Traceback" not in log, log
    finally:
        for process in processes.values():
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(5)
        for log in logs.values():
            log.close()
        executor.shutdown()
        node.destroy_node()


def test_run_node_freezes_the_start_up_heap(ros_env, venv_bin):
    """run_node moves the start-up heap out of the collector's reach before it spins.

    A full collection traverses every tracked object; with the heap of a node's process
    (rclpy, numpy, Pinocchio: tens of thousands of objects) that is a stall of tens of ms
    on the message path (bench/gc_pause.py measures it). Frozen, nothing of it is traversed.
    """
    code = (
        "import gc\n"
        "from rclpy.node import Node\n"
        "from robot_dynamics_ros.ros.spinning import run_node\n"
        "seen = []\n"
        "status = run_node(lambda: Node('gc_probe'), 'events', ['gc_probe'],\n"
        "                  done=lambda node: seen.append(gc.get_freeze_count()) or True)\n"
        "print('RESULT', status, seen[0])\n")
    result = subprocess.run([os.fspath(venv_bin / "python"), "-c", code], env=ros_env,
                            capture_output=True, text=True, timeout=60)
    line = [each for each in result.stdout.splitlines() if each.startswith("RESULT")]
    assert line, result.stdout + result.stderr
    status, frozen = map(int, line[0].split()[1:])
    assert status == 0
    # rclpy + numpy alone are > 10 000 tracked objects; none may be left to the collector.
    assert frozen > 10_000, frozen
