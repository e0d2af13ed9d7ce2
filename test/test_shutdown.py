"""Every executable stops with status 0 on SIGINT and on SIGTERM, repeatedly, also under launch.

Each run waits until the node is on the graph (so the signal reaches the spinning node, not
the interpreter start-up), sends one signal to the process alone (as ``ros2 launch`` does) and
requires exit status 0 within :data:`STOP_BOUND`. ``SHUTDOWN_REPEATS`` (default 2) sets the
number of runs per case; ``SHUTDOWN_REPEATS=10`` is the stress run of the report.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

import pytest
import ros2_cli
import ros_test_utils

pytestmark = [pytest.mark.ros, pytest.mark.timeout(600)]

REPEATS = int(os.environ.get("SHUTDOWN_REPEATS", "2"))
STOP_BOUND = 10.0  # s from the signal to the exit (measured: < 1 s when it works)
STARTUP = 60.0
GRAPH_LEASE = 30.0  # s: longer than Fast DDS's default participant lease (20 s)
EXECUTABLES = {
    "dynamics_node": ["-p", "robot:=ur5"],
    "lifecycle_dynamics_node": ["-p", "robot:=ur5"],
    # Lockstep with no controller: the tick waits for commands and then for command_timeout.
    "sim_node": ["-p", "robot:=ur5", "-p", "lockstep:=true", "-p", "wait_for_command:=false",
                 "-p", "command_timeout:=0.5"],
}
NODE_NAMES = {"dynamics_node": "/robot_dynamics", "lifecycle_dynamics_node": "/robot_dynamics",
              "sim_node": "/robot_sim"}


@pytest.fixture
def graph(ros_context):
    import rclpy

    node = rclpy.create_node("shutdown_probe", context=ros_context)
    executor = ros_test_utils.executor_with(ros_context, node)

    def wait_for(name: str, present: bool, timeout: float, why) -> None:
        def check():
            names = {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}
            return (name in names) == present
        ros_test_utils.spin_until_or_fail(executor, check, timeout, why)

    yield wait_for
    ros_test_utils.shutdown(executor, node)


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM],
                         ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("executable", sorted(EXECUTABLES))
def test_executable_stops_on_signal(executable, signal_number, graph, ros_env, tmp_path):
    command = [str(Path(sys.executable).parent / executable), "--ros-args",
               *EXECUTABLES[executable]]
    for run in range(REPEATS):
        log = tmp_path / f"{executable}-{run}.log"
        process = ros_test_utils.start_in_session(command, ros_env, log)
        try:
            graph(NODE_NAMES[executable], True, STARTUP,
                  lambda log=log: f"{executable} did not come up:\n{log.read_text()}")
            time.sleep(0.5)  # well inside the spin loop, timers running
            sent = time.monotonic()
            process.send_signal(signal_number)  # the process alone, as ros2 launch does
            try:
                status = process.wait(timeout=STOP_BOUND)
            except subprocess.TimeoutExpired:
                pytest.fail(f"run {run}: {executable} ignored {signal_number.name} for "
                            f"{STOP_BOUND} s:\n{log.read_text()}")
            assert status == 0, f"run {run}: exit {status}\n{log.read_text()}"
            assert time.monotonic() - sent < STOP_BOUND
        finally:
            ros_test_utils.kill_process_group(process)
        graph(NODE_NAMES[executable], False, 30.0, "the stopped node stayed on the graph")


LIFECYCLE_LAUNCH = """
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    return LaunchDescription([Node(package="robot_dynamics_ros",
                                   executable="lifecycle_dynamics_node",
                                   parameters=[{"robot": "ur5"}], output="screen")])
"""


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM],
                         ids=["SIGINT", "SIGTERM"])
def test_nodes_stop_under_ros2_launch(signal_number, graph, ros_env, tmp_path):
    """demo.launch.py (sim_node + dynamics_node in lockstep) and a lifecycle node, stopped.

    SIGINT goes to ``ros2 launch`` (Ctrl-C), which forwards it to its nodes. SIGTERM goes to
    the nodes themselves (what launch escalates to after 5 s, and what a system shutdown
    sends): ``ros2 launch`` itself has no SIGTERM handler in this version and would just die.
    Either way every node must end cleanly (launch logs "process has finished cleanly") and
    launch must exit 0 (after SIGTERM it ends by itself: nothing is left to run).
    """
    import psutil

    ros2 = ros2_cli.ros2_executable(need_launch=True)
    env = ros2_cli.cli_env(ros_env, ros2)
    lifecycle_file = tmp_path / "lifecycle.launch.py"
    lifecycle_file.write_text(LIFECYCLE_LAUNCH)
    cases = [(["launch", "robot_dynamics_ros", "demo.launch.py"],
              ["/robot_sim", "/robot_dynamics"]),
             (["launch", str(lifecycle_file)], ["/robot_dynamics"])]
    for run in range(REPEATS):
        for arguments, names in cases:
            log = tmp_path / f"launch-{run}-{len(arguments)}.log"
            process = ros_test_utils.start_in_session([ros2, *arguments], env, log,
                                                      cwd=ros2_cli.REPO)
            try:
                for name in names:
                    graph(name, True, STARTUP, lambda log=log, name=name:
                          f"{name} did not come up:\n{log.read_text()}")
                time.sleep(1.0)
                if signal_number == signal.SIGINT:
                    process.send_signal(signal.SIGINT)
                else:
                    children = [child for child in
                                psutil.Process(process.pid).children(recursive=True)
                                if any(Path(part).name in EXECUTABLES
                                       for part in child.cmdline())]
                    assert len(children) == len(names), children
                    for child in children:
                        child.send_signal(signal.SIGTERM)
                    # launch ends by itself once none of its processes is left
                try:
                    status = process.wait(timeout=2 * STOP_BOUND)
                except subprocess.TimeoutExpired:
                    pytest.fail(f"run {run}: ros2 launch did not stop:\n{log.read_text()}")
            finally:
                ros2_cli.stop_tree(process)
            text = log.read_text()
            assert status == 0, f"run {run}: ros2 launch exit {status}\n{text}"
            assert text.count("process has finished cleanly") == len(names), text
            assert "process has died" not in text, text
            # The next case's nodes have the same names: "came up" must not be read off the
            # graph entries of these (a rerun in make test signalled a lifecycle node still
            # importing Pinocchio, seen up by the demo's /robot_dynamics that had just ended).
            # A participant whose goodbye was lost leaves the graph when its lease ends (Fast
            # DDS: 20 s); seen once in CI after 10 s.
            for name in names:
                graph(name, False, GRAPH_LEASE, lambda name=name: f"{name} still in the graph")


FLOOD_S = 20.0  # s: the flood's length, well beyond STOP_BOUND
PROMPT_STOP = 3.0  # s from SIGTERM to the exit under the flood (< 1 s measured when it works)


@pytest.mark.saturates_machine  # a publisher thread at ~100 kHz and the node, for seconds
@pytest.mark.parametrize("flood_before_signal", [2.0, 8.0])
def test_a_node_under_a_joint_states_flood_stops_on_sigterm(graph, ros_context, ros_env,
                                                           tmp_path, ros_namespace,
                                                           flood_before_signal):
    """joint_states faster than the node can serve them: SIGTERM still stops it at once.

    The node's loop checks its stop flag between executor slices. A slice that ran the
    EventsExecutor until a deadline (``spin_until_future_complete`` with a timeout) never
    returned while events kept coming: rclpy 7.1's event queue looks at the deadline only when
    it is empty, so under a backlog the flag was never read and the node stopped only when the
    flood did (found by review). A stop that waits its turn in that queue (a timer's event
    behind the backlog, which only grows while the node is behind) stops later the longer the
    flood has lasted (found by review): hence the two flood lengths and a bound of
    :data:`PROMPT_STOP` s. A publisher thread here sends the same 6-joint message as fast as it
    can (tens of kHz; the node serves a few kHz) for :data:`FLOOD_S` s.
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model

    names = list(RobotDynamics(load_model(robot="ur5")).joint_names)
    command = [str(Path(sys.executable).parent / "dynamics_node"), "--ros-args",
               "-p", "robot:=ur5", "-p", "stamp_check:=false", "-r", f"__ns:={ros_namespace}"]
    log = tmp_path / "node.log"
    process = ros_test_utils.start_in_session(command, ros_env, log)
    flooder = rclpy.create_node("joint_states_flood", context=ros_context)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    publisher = flooder.create_publisher(JointState, f"{ros_namespace}/joint_states",
                                         best_effort)
    data = serialize_message(JointState(name=names, position=[0.1] * len(names)))
    sent = [0]
    stop_flood = threading.Event()

    def flood() -> None:
        end = time.monotonic() + FLOOD_S
        while not stop_flood.is_set() and time.monotonic() < end:
            for _ in range(100):
                publisher.publish(data)
            sent[0] += 100

    thread = threading.Thread(target=flood, daemon=True)
    try:
        graph(f"{ros_namespace}/robot_dynamics", True, STARTUP,
              lambda: f"dynamics_node did not come up:\n{log.read_text()}")
        thread.start()
        time.sleep(flood_before_signal)  # the backlog builds up
        assert thread.is_alive() and sent[0] > 10_000, sent[0]
        signalled = time.monotonic()
        process.send_signal(signal.SIGTERM)
        try:
            status = process.wait(timeout=STOP_BOUND)
        except subprocess.TimeoutExpired:
            pytest.fail(f"ignored SIGTERM for {STOP_BOUND} s under the flood "
                        f"({sent[0]} messages sent):\n{log.read_text()}")
        stopped_after = time.monotonic() - signalled
        assert status == 0, log.read_text()
        assert stopped_after < PROMPT_STOP, f"stopped {stopped_after:.1f} s after SIGTERM"
        assert thread.is_alive(), "the flood ended before the node stopped: nothing was shown"
    finally:
        stop_flood.set()
        thread.join(timeout=FLOOD_S)
        flooder.destroy_node()
        ros_test_utils.kill_process_group(process)
