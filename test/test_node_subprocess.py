"""The node as users run it: the ``dynamics_node`` console script in its own process.

Started exactly as the README says (``dynamics_node --ros-args --params-file config/ur5.yaml``
and ``dynamics_node --ros-args -p robot:=kinova``), fed by joint_states from another process
(``_publisher_process.py``), and checked from this process: ``~/gravity`` against the core to
``1e-9`` (same double-precision algorithm on the same doubles, float64 fields round-trip
exactly), forward dynamics through :class:`ForwardDynamicsClient` to ``1e-9 (1 + |a|)``, and a
clean exit (status 0) on SIGINT and SIGTERM sent to the process group (the venv's rclpy
bootstrapper re-executes Python, so the node may be a child of the process we started).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys

import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.forward_dynamics_client import (
    ForwardDynamicsClient,
    ForwardDynamicsTimeout,
)

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
PUBLISHER = Path(__file__).with_name("_publisher_process.py")
EXACT = 1e-9
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
STARTUP_TIMEOUT = 30.0  # s: two Python start-ups (with the re-exec) on a shared 2-core machine
EXIT_TIMEOUT = 10.0  # s: "a few seconds", with margin for a loaded machine


def node_command(venv_bin: Path) -> list[str]:
    """The console script users run; ``python -m`` only if the package is not installed."""
    script = venv_bin / "dynamics_node"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "robot_dynamics_ros.ros.dynamics_node"]


class Processes:
    """Subprocesses in their own sessions, killed (process group) if still running at the end."""

    def __init__(self, env: dict, log_dir: Path):
        self._env, self._log_dir, self._started = env, log_dir, []

    def start(self, name: str, command: list[str]) -> subprocess.Popen:
        process = ros_test_utils.start_in_session(command, self._env,
                                                  self._log_dir / f"{name}.log", cwd=REPO)
        self._started.append(process)
        return process

    def log(self, name: str) -> str:
        return (self._log_dir / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for process in self._started:
            ros_test_utils.kill_process_group(process)


@pytest.fixture
def processes(ros_env, tmp_path):
    started = Processes(ros_env, tmp_path)
    try:
        yield started
    finally:
        started.stop_all()


def stop_with(process: subprocess.Popen, signal_number: int) -> int:
    """Send ``signal_number`` to the process group; return the exit status."""
    os.killpg(process.pid, signal_number)
    return process.wait(timeout=EXIT_TIMEOUT)


class Probe(ros_test_utils.RosRig):
    """The shared rig's probe: listens to the node under test (a process), asks it questions."""

    def __init__(self, context):
        super().__init__(context, None, "subprocess_probe")
        self.node = self.probe  # the test's own node

    def collect(self, message_type, topic: str) -> list:
        return super().collect(message_type, topic, RELIABLE_ALL)

    def spin_until(self, predicate, timeout: float, what: str, process=None, log=None):
        def done() -> bool:
            if predicate():
                return True
            if process is not None and process.poll() is not None:
                raise AssertionError(f"node exited ({process.returncode}) while waiting for "
                                     f"{what}:\n{log() if log else ''}")
            return False

        self.spin_until_or_fail(
            done, timeout,
            lambda: f"timed out after {timeout} s waiting for {what}:\n{log() if log else ''}")


@pytest.fixture
def probe(ros_rig):
    return ros_rig(rig_type=Probe)


def start_publisher(processes: Processes, names, q, v) -> subprocess.Popen:
    order = np.random.default_rng(0).permutation(len(names))  # any order is merged by name
    spec = {"name": [names[i] for i in order], "position": [float(q[i]) for i in order],
            "velocity": [float(v[i]) for i in order], "rate": 20.0, "duration": 60.0}
    return processes.start("publisher", [sys.executable, str(PUBLISHER), json.dumps(spec)])


def check_forward_dynamics(probe: Probe, reference: RobotDynamics, seed: int) -> None:
    client = ForwardDynamicsClient(probe.node)
    rng = np.random.default_rng(seed)
    names = list(reference.joint_names)[::-1]
    count, dof = 200, reference.dof
    q = rng.uniform(-math.pi, math.pi, (count, dof))
    v, tau = rng.uniform(-1.0, 1.0, (count, dof)), rng.uniform(-10.0, 10.0, (count, dof))
    future = client.call_async(names, q[:, ::-1], v[:, ::-1], tau[:, ::-1], timeout_sec=20.0)
    probe.spin_until(future.done, 25.0, "the forward dynamics answer")
    result = future.result()
    expected = np.array([reference.forward_dynamics(*state)
                         for state in zip(q, v, tau, strict=True)])[:, ::-1]
    np.testing.assert_allclose(result.accelerations, expected, rtol=0.0,
                               atol=EXACT * (1.0 + np.abs(expected).max()))
    client.destroy()


def test_params_file_node_gravity_forward_dynamics_and_sigint(venv_bin, processes, probe):
    reference = RobotDynamics(load_model(robot="ur5"))
    names = reference.joint_names
    q = np.array([0.3, -1.1, 0.9, -1.3, 1.4, 0.5])
    v = np.array([0.2, -0.1, 0.3, 0.0, -0.2, 0.1])  # velocities do not change g(q)
    gravity = probe.collect(JointState, "/robot_dynamics/gravity")
    command = probe.collect(Float64MultiArray, "/robot_dynamics/gravity/command")
    node = processes.start("node", node_command(venv_bin) + [
        "--ros-args", "--params-file", str(REPO / "config" / "ur5.yaml")])
    publisher = start_publisher(processes, names, q, v)
    probe.spin_until(lambda: gravity and command, STARTUP_TIMEOUT, "~/gravity from the node",
                     node, lambda: processes.log("node"))
    expected = reference.gravity_torques(q)
    assert np.all(np.abs(expected) < reference.effort_limits)  # not clamped: exact comparison
    assert tuple(gravity[-1].name) == names
    np.testing.assert_allclose(gravity[-1].effort, expected, rtol=0.0, atol=EXACT)
    # config/ur5.yaml lists command_joints in model order.
    np.testing.assert_allclose(command[-1].data, expected, rtol=0.0, atol=EXACT)
    check_forward_dynamics(probe, reference, seed=10)

    assert stop_with(node, signal.SIGINT) == 0, processes.log("node")
    assert stop_with(publisher, signal.SIGTERM) == 0, processes.log("publisher")


def test_robot_parameter_node_continuous_joints_and_sigterm(venv_bin, processes, probe):
    reference = RobotDynamics(load_model(robot="kinova"))
    names = reference.joint_names
    # Continuous joints (kinova 1, 4, 6) several turns away: the angle, not (cos, sin), is sent.
    q = np.array([7.0, 2.8, 1.2, -5.0, 1.0, 9.5])
    gravity = probe.collect(JointState, "/robot_dynamics/gravity")
    node = processes.start("node", node_command(venv_bin) + ["--ros-args", "-p",
                                                             "robot:=kinova"])
    publisher = start_publisher(processes, names, q, np.zeros(6))
    probe.spin_until(lambda: gravity, STARTUP_TIMEOUT, "~/gravity from the node", node,
                     lambda: processes.log("node"))
    expected = reference.gravity_torques(q)
    assert np.all(np.abs(expected) < reference.effort_limits)
    assert tuple(gravity[-1].name) == names
    np.testing.assert_allclose(gravity[-1].effort, expected, rtol=0.0, atol=EXACT)
    check_forward_dynamics(probe, reference, seed=11)

    assert stop_with(node, signal.SIGTERM) == 0, processes.log("node")
    # The server is gone: a request resolves by the client's own timer, never hangs.
    client = ForwardDynamicsClient(probe.node)
    future = client.call_async(names, q, None, np.zeros(6), timeout_sec=1.0)
    probe.spin_until(future.done, 15.0, "the client timeout")
    with pytest.raises(ForwardDynamicsTimeout):
        future.result()
    assert stop_with(publisher, signal.SIGINT) == 0, processes.log("publisher")
