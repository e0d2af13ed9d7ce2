"""Every ``ros2`` command of the README and docs/*.md, run exactly as written with the real CLI.

The commands are the docs' own strings (``ros2_cli.documented`` fails if a string here is not
in the docs verbatim), run by ``bash -c`` from the repository root on the pip path (the venv is
the ament prefix, ``AMENT_PREFIX_PATH``). ``test_every_documented_ros2_command_is_run`` fails
when the docs gain a command no test here (or in test_launch.py / test_colcon_build.py) runs.
Outputs are checked against the dynamics core: ``ros2 topic echo`` prints floats with repr
precision, so values agree with the core to rounding (1e-9 N m absolute is generous).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import os
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import pytest
import ros2_cli
from ros2_cli import documented
import ros_test_utils
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = pytest.mark.ros

REPO = ros2_cli.REPO
UR5_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint"]
UR5_Q = [0.0, -1.57, 1.57, 0.0, 0.0, 0.0]
CLI_TIMEOUT = 60.0  # s for one foreground ros2 command (a CLI start is 1-3 s on 2 busy cores)

RUN_UR5 = "ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file config/ur5.yaml"
PUB_JOINT_STATES = (
    'ros2 topic pub -r 50 /joint_states sensor_msgs/msg/JointState "{name: [shoulder_pan_joint, '
    'shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint], position: '
    '[0.0, -1.57, 1.57, 0.0, 0.0, 0.0]}"')
ECHO_GRAVITY = "ros2 topic echo --once /robot_dynamics/gravity"
ECHO_GRAVITY_COMMAND = "ros2 topic echo --once /robot_dynamics/gravity/command"
PUB_REFERENCE = (
    'ros2 topic pub --once /robot_dynamics/reference trajectory_msgs/msg/JointTrajectory '
    '"{joint_names: [shoulder_lift_joint, elbow_joint], points: [{positions: [0.0, 0.0], '
    'accelerations: [1.0, -0.5]}]}"')
ECHO_INVERSE = "ros2 topic echo --once /robot_dynamics/inverse_dynamics"
PUB_TIP_WRENCH = (
    'ros2 topic pub --once /robot_dynamics/tip_wrench geometry_msgs/msg/WrenchStamped '
    '"{header: {frame_id: tool0}, wrench: {force: {z: 10.0}}}"')
ECHO_TRAJECTORY = "ros2 topic echo --once /robot_dynamics/trajectory_with_effort"
PUB_TRAJECTORY = (
    'ros2 topic pub --once /robot_dynamics/trajectory trajectory_msgs/msg/JointTrajectory '
    '"{joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, '
    'wrist_2_joint, wrist_3_joint], points: [{positions: [0.0, -1.57, 1.57, 0.0, 0.0, 0.0], '
    'velocities: [0.0, 0.1, 0.0, 0.0, 0.0, 0.0], accelerations: [0.0, 0.5, 0.0, 0.0, 0.0, '
    '0.0]}]}"')
ECHO_MASS_MATRIX = "ros2 topic echo --once /robot_dynamics/mass_matrix"
ECHO_CORIOLIS = "ros2 topic echo --once /robot_dynamics/coriolis"
ECHO_FD_RESPONSE = "ros2 topic echo --once /robot_dynamics/forward_dynamics/response"
PUB_FD_REQUEST = (
    'ros2 topic pub --once /robot_dynamics/forward_dynamics/request '
    'trajectory_msgs/msg/JointTrajectory "{header: {frame_id: request-1}, joint_names: '
    '[shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, '
    'wrist_3_joint], points: [{positions: [0.0, -1.57, 1.57, 0.0, 0.0, 0.0], effort: [0.0, 0.0, '
    '0.0, 0.0, 0.0, 0.0]}]}"')
ECHO_FD_ERROR = "ros2 topic echo --once /robot_dynamics/forward_dynamics/error"
PUB_FD_BAD_REQUEST = (
    'ros2 topic pub --once /robot_dynamics/forward_dynamics/request '
    'trajectory_msgs/msg/JointTrajectory "{header: {frame_id: request-2}, joint_names: '
    '[no_such_joint], points: [{positions: [0.0], effort: [0.0]}]}"')
ECHO_DIAGNOSTICS = "ros2 topic echo --once /diagnostics"
PARAM_SET_REFUSED = "ros2 param set /robot_dynamics payload.mass -1.0"
PARAM_DESCRIBE = "ros2 param describe /robot_dynamics payload.mass"
PARAM_GET = "ros2 param get /robot_dynamics payload.mass"

RUN_LIFECYCLE = ("ros2 run robot_dynamics_ros lifecycle_dynamics_node --ros-args --params-file "
                 "config/ur5.yaml")
LIFECYCLE_GET = "ros2 lifecycle get /robot_dynamics"
LIFECYCLE_SETS = [f"ros2 lifecycle set /robot_dynamics {transition}"
                  for transition in ("configure", "activate", "deactivate")]
RUN_ROS2_CONTROL = (
    "ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file "
    "config/panda_ros2_control.yaml "
    "-r /robot_dynamics/gravity/command:=/effort_controller/commands")

#: Commands run by other test files (named so that the coverage check below can see them).
RUN_ELSEWHERE = {
    "test/test_colcon_build.py": [
        "ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file "
        "install/robot_dynamics_ros/share/robot_dynamics_ros/config/panda.yaml"],
    "test/test_launch.py": [
        "ros2 launch robot_dynamics_ros dynamics.launch.py robot:=ur5 namespace:=left",
        "ros2 launch robot_dynamics_ros dynamics.launch.py robot:=ur5",
        "ros2 launch robot_dynamics_ros dynamics.launch.py params_file:=config/panda.yaml "
        "use_sim_time:=false",
        "ros2 launch robot_dynamics_ros dynamics.launch.py namespace:=left",
        "ros2 launch robot_dynamics_ros dynamics.launch.py namespace:=right",
        "ros2 launch robot_dynamics_ros demo.launch.py",
    ],
}
RUN_HERE = [RUN_UR5, PUB_JOINT_STATES, ECHO_GRAVITY, ECHO_GRAVITY_COMMAND, PUB_REFERENCE,
            ECHO_INVERSE, PUB_TIP_WRENCH, ECHO_TRAJECTORY, PUB_TRAJECTORY, ECHO_MASS_MATRIX,
            ECHO_CORIOLIS, ECHO_FD_RESPONSE, PUB_FD_REQUEST, ECHO_FD_ERROR, PUB_FD_BAD_REQUEST,
            ECHO_DIAGNOSTICS, PARAM_SET_REFUSED, PARAM_DESCRIBE, PARAM_GET, RUN_LIFECYCLE,
            LIFECYCLE_GET, *LIFECYCLE_SETS, RUN_ROS2_CONTROL]


def test_every_documented_ros2_command_is_run():
    documented_commands = ros2_cli.documented_ros2_commands()
    run = set(RUN_HERE).union(*RUN_ELSEWHERE.values())
    missing = {command: pages for command, pages in documented_commands.items()
               if command not in run}
    assert not missing, f"documented ros2 commands no test runs: {missing}"
    assert not run - set(documented_commands), "tests run commands the docs do not show"
    import importlib

    for path, commands in RUN_ELSEWHERE.items():
        module = importlib.import_module(Path(path).stem)
        constants = {value for value in vars(module).values() if isinstance(value, str)}
        for command in commands:
            assert command in constants, f"{path} does not run {command!r}"


@pytest.fixture(scope="module")
def ros2():
    return ros2_cli.ros2_executable()


@pytest.fixture
def cli(ros2, ros_env, tmp_path):
    """Start (background) and run (foreground) documented commands; stop them all after."""
    env = ros2_cli.cli_env(ros_env, ros2)
    started: list[tuple[subprocess.Popen, Path]] = []

    class Cli:
        def start(self, command: str) -> subprocess.Popen:
            log = tmp_path / f"bg{len(started)}.log"
            process = ros_test_utils.start_in_session(["bash", "-c", documented(command)],
                                                      env, log, cwd=REPO)
            started.append((process, log))
            return process

        def run(self, command: str, timeout: float = CLI_TIMEOUT) -> str:
            deadline = time.monotonic() + timeout
            while True:
                process, out, _ = ros_test_utils.communicate_in_session(
                    ["bash", "-c", documented(command)], env, timeout, cwd=REPO,
                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                # A fresh `ros2 topic echo` may not have discovered the topic's type yet
                # (its own discovery, not the probe's): as a user would, try again.
                if ("Could not determine the type" not in out
                        or time.monotonic() > deadline):
                    break
            assert process.returncode == 0, f"{command} exited {process.returncode}:\n{out}"
            return out

        def run_all(self, *commands: str) -> list[str]:
            """:meth:`run` the independent ``commands`` side by side; their outputs, in order.

            A CLI start is mostly Python imports and discovery waits: five at once take about
            what two take one after the other.
            """
            with ThreadPoolExecutor(len(commands)) as pool:
                return list(pool.map(self.run, commands))

        def output(self, process: subprocess.Popen, timeout: float = CLI_TIMEOUT) -> str:
            """Wait for a background command (an `echo --once`) to end; its output."""
            log = next(log for p, log in started if p is process)
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{process.args[-1]} did not end:\n{log.read_text()}")
            return log.read_text()

        def output_after_sending(self, process: subprocess.Popen, command: str,
                                 tries: int = 4, wait: float = 10.0) -> str:
            """Run ``command`` (a ``pub --once``) until the background echo ends; its output.

            The answer to a request (or the inverse dynamics of a reference, published while it
            is fresh) goes out to the readers its sender has matched by then (volatile
            durability). The forward-dynamics worker, which answers, runs below
            the node's priority, and on a busy machine it matched a just-started echo only after
            it had answered: the echo waited for good (CI, "trajectory_with_effort did not
            end"). A user sends again; so does this.
            """
            for _ in range(tries):
                self.run(command)
                try:
                    process.wait(timeout=wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
            return self.output(process)

        def logs(self) -> str:
            return "\n".join(f"--- {p.args[-1][:80]}\n{log.read_text()[-1500:]}"
                             for p, log in started)

    yield Cli()
    for process, _ in reversed(started):
        ros_test_utils.stop_process_group(process)
    ros2_cli.stop_daemon(ros2, env)


def _echoed(text: str) -> dict:
    """The first message printed by ``ros2 topic echo`` (YAML, ended by ``---``).

    Without the lines of echo's "A message was lost!!!" notice (printed when the sender's
    sequence numbers jump, e.g. an echo that joins a 50 Hz stream), which are not YAML.
    """
    lines = [line for line in text.splitlines()
             if not line.startswith(("A message was lost", "\t"))]
    return yaml.safe_load("\n".join(lines).split("\n---")[0])


def _wait_for_subscriber(probe, executor, topic: str, count: int, timeout: float = 30.0):
    ros_test_utils.spin_until_or_fail(
        executor, lambda: probe.count_subscribers(topic) >= count, timeout,
        f"{topic}: fewer than {count} subscribers after {timeout} s")


@pytest.fixture
def probe(ros_context):
    import rclpy

    node = rclpy.create_node("ros2_cli_probe", context=ros_context)
    executor = ros_test_utils.executor_with(ros_context, node)
    yield node, executor
    ros_test_utils.shutdown(executor, node)


@pytest.mark.timeout(900)  # ~25 CLI starts, 2-8 s each on a busy 2-core machine
def test_documented_node_commands(cli, probe):
    node, executor = probe
    ur5 = RobotDynamics(load_model(robot="ur5"))
    assert list(ur5.joint_names) == UR5_JOINTS
    cli.start(RUN_UR5)
    # `ros2 topic echo` needs the topic on the graph to learn its type: wait for the node.
    ros_test_utils.spin_until_or_fail(
        executor, lambda: node.count_publishers("/robot_dynamics/gravity") > 0, CLI_TIMEOUT,
        lambda: f"the node did not come up:\n{cli.logs()}")
    cli.start(PUB_JOINT_STATES)
    # The outputs of the measured state (q from joint_states, q̇ = 0), side by side.
    gravity, command, mass_matrix, coriolis, diagnostics = (_echoed(text) for text in cli.run_all(
        ECHO_GRAVITY, ECHO_GRAVITY_COMMAND, ECHO_MASS_MATRIX, ECHO_CORIOLIS, ECHO_DIAGNOSTICS))
    assert gravity["name"] == UR5_JOINTS
    np.testing.assert_allclose(gravity["effort"], ur5.gravity_torques(np.array(UR5_Q)),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(command["data"], gravity["effort"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.reshape(mass_matrix["data"], (6, 6)),
                               ur5.mass_matrix(np.array(UR5_Q)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(coriolis["effort"], np.zeros(6), atol=1e-12)  # q̇ = 0
    assert any(status["hardware_id"] == "ur5" for status in diagnostics["status"]), diagnostics

    # The answers to what the commands below send: their echoes subscribe first.
    inverse_echo, trajectory_echo, response_echo, error_echo = (cli.start(echo) for echo in (
        ECHO_INVERSE, ECHO_TRAJECTORY, ECHO_FD_RESPONSE, ECHO_FD_ERROR))
    for topic in ("inverse_dynamics", "trajectory_with_effort", "forward_dynamics/response",
                  "forward_dynamics/error"):
        _wait_for_subscriber(node, executor, f"/robot_dynamics/{topic}", 1)
    # Inverse dynamics is published while a reference is fresh (1 s): an echo that the node's
    # writer matched only later saw nothing and waited for good (CI, "timed out after 60 s";
    # the graph lists a reader before the writer has matched it). The reference goes again.
    inverse = _echoed(cli.output_after_sending(inverse_echo, PUB_REFERENCE))
    qdd = np.array([0.0, 1.0, -0.5, 0.0, 0.0, 0.0])
    expected = ur5.inverse_dynamics(np.array(UR5_Q), np.zeros(6), qdd)
    if yaml.safe_load((REPO / "config/ur5.yaml").read_text())["robot_dynamics"][
            "ros__parameters"].get("subtract_gravity"):
        expected = expected - ur5.gravity_torques(np.array(UR5_Q))
    np.testing.assert_allclose(inverse["effort"], expected, rtol=0, atol=1e-6)
    cli.run(PUB_TIP_WRENCH)

    point = _echoed(cli.output_after_sending(trajectory_echo, PUB_TRAJECTORY))["points"][0]
    assert len(point["effort"]) == 6 and point["positions"] == UR5_Q
    response = _echoed(cli.output_after_sending(response_echo, PUB_FD_REQUEST))
    assert response["header"]["frame_id"] == "request-1"
    np.testing.assert_allclose(
        response["points"][0]["accelerations"],
        ur5.forward_dynamics(np.array(UR5_Q), np.zeros(6), np.zeros(6)), rtol=0, atol=1e-6)
    error = _echoed(cli.output_after_sending(error_echo, PUB_FD_BAD_REQUEST))
    assert error["name"] == "request-2" and "no_such_joint" in error["message"]

    refused = cli.run(PARAM_SET_REFUSED)
    assert "Setting parameter failed" in refused, refused
    described, value = cli.run_all(PARAM_DESCRIBE, PARAM_GET)
    assert "Parameter name: payload.mass" in described and "Min value: 0.0" in described
    assert "Double value is: 0.0" in value  # the refused value is not in force


@pytest.mark.timeout(400)
def test_documented_lifecycle_commands(cli):
    cli.start(RUN_LIFECYCLE)

    def until_found(command: str) -> str:
        """Run ``command`` until the CLI finds the node and gets its answer.

        ("Node not found" while the discovery of the just-started node, or the ros2
        daemon's view of it, is incomplete. And ``ros2 lifecycle get`` waits for its
        GetState answer without a timeout: a request sent the moment the service looked
        ready, before the server's response path had matched the client, is never answered
        (a DDS service-discovery race, measured once in CI as a 30 s hang), so a command that
        hangs is run again, as a user would.)
        """
        deadline = time.monotonic() + CLI_TIMEOUT
        while True:
            try:
                return cli.run(command, timeout=30)
            except AssertionError as error:
                if "Node not found" not in str(error) and "not available" not in str(error):
                    raise
                if time.monotonic() > deadline:
                    raise
            except subprocess.TimeoutExpired:
                if time.monotonic() > deadline:
                    raise

    state = until_found(LIFECYCLE_GET)
    assert state.strip() == "unconfigured [1]", state
    for command in LIFECYCLE_SETS:
        assert "Transitioning successful" in until_found(command), command
    assert until_found(LIFECYCLE_GET).strip() == "inactive [2]"


def test_documented_ros2_control_command_starts_the_node(cli, probe):
    """The node of the ros2_control wiring waits for /robot_description, remapped output."""
    node, executor = probe
    process = cli.start(RUN_ROS2_CONTROL)
    ros_test_utils.spin_until_or_fail(
        executor, lambda: "/robot_dynamics" in {
            f"{ns.rstrip('/')}/{name}" for name, ns in node.get_node_names_and_namespaces()},
        CLI_TIMEOUT, lambda: f"the node did not appear:\n{cli.logs()}")
    assert process.poll() is None
    os.killpg(process.pid, signal.SIGINT)
    assert process.wait(timeout=15) == 0, cli.logs()
