"""The installed launch files under the real ``ros2 launch`` (pip path: the venv as ament prefix).

Each ``ros2 launch`` line is the docs' own string (``ros2_cli.documented``). The answers are
compared with the dynamics core on the same model and pose; both sides run the same
Pinocchio computation, so 1e-9 N m absolute is rounding-level.
"""

from __future__ import annotations

import re
import subprocess
import time

import numpy as np
import pytest
import ros2_cli
from ros2_cli import documented
import ros_test_utils

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]

REPO = ros2_cli.REPO
STARTUP = 90.0  # s: launch + node start + model load on 2 busy cores

LAUNCH_LEFT_UR5 = "ros2 launch robot_dynamics_ros dynamics.launch.py robot:=ur5 namespace:=left"
LAUNCH_UR5 = "ros2 launch robot_dynamics_ros dynamics.launch.py robot:=ur5"
LAUNCH_PANDA_PARAMS = ("ros2 launch robot_dynamics_ros dynamics.launch.py "
                       "params_file:=config/panda.yaml use_sim_time:=false")
LAUNCH_LEFT = "ros2 launch robot_dynamics_ros dynamics.launch.py namespace:=left"
LAUNCH_RIGHT = "ros2 launch robot_dynamics_ros dynamics.launch.py namespace:=right"
LAUNCH_DEMO = "ros2 launch robot_dynamics_ros demo.launch.py"


@pytest.fixture(scope="module")
def ros2():
    return ros2_cli.ros2_executable(need_launch=True)


@pytest.fixture
def launcher(ros2, ros_env, tmp_path):
    """Start documented ``ros2 launch`` lines; stop them (SIGINT, as Ctrl-C) afterwards."""
    env = ros2_cli.cli_env(ros_env, ros2)
    started = []

    class Launcher:
        def start(self, command: str) -> subprocess.Popen:
            log = tmp_path / f"launch{len(started)}.log"
            process = ros_test_utils.start_in_session(["bash", "-c", documented(command)],
                                                      env, log, cwd=REPO)
            started.append((process, log))
            return process

        def logs(self) -> str:
            return "\n".join(f"--- {p.args[-1]}\n{log.read_text()[-2000:]}"
                             for p, log in started)

        def stop_all(self) -> list[int]:
            return [ros2_cli.stop_tree(p) for p, _ in started]

    launcher = Launcher()
    yield launcher
    launcher.stop_all()


@pytest.fixture
def probe(ros_context):
    import rclpy

    node = rclpy.create_node("launch_probe", context=ros_context)
    executor = ros_test_utils.executor_with(ros_context, node)
    yield node, executor
    ros_test_utils.shutdown(executor, node)


def _gravity(probe, namespace: str, names, q, timeout: float, logs) -> list[float]:
    """Publish joint_states in ``namespace`` until its node answers on ~/gravity."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    node, executor = probe
    prefix = f"/{namespace}" if namespace else ""
    received = ros_test_utils.collect(node, JointState, f"{prefix}/robot_dynamics/gravity",
                                      qos_profile_sensor_data)
    publisher = node.create_publisher(JointState, f"{prefix}/joint_states", 10)

    def publish():
        message = JointState(name=list(names), position=[float(x) for x in q])
        message.header.stamp = node.get_clock().now().to_msg()
        publisher.publish(message)

    timer = node.create_timer(0.05, publish)
    try:
        answer = ros_test_utils.spin_until_or_fail(
            executor, lambda: received[-1] if received else None, timeout,
            lambda: f"no {prefix}/robot_dynamics/gravity within {timeout} s:\n{logs()}")
    finally:
        node.destroy_timer(timer)
    assert list(answer.name) == list(names)
    return list(answer.effort)


def _publish_description(probe, namespace: str, urdf_xml: str):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    node, _ = probe
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = node.create_publisher(String, f"/{namespace}/robot_description", qos)
    publisher.publish(String(data=urdf_xml))
    return publisher


def _urdf(robot: str) -> str:
    loaded = load_model(robot=robot)
    path = re.search(r"\((/[^)]*\.urdf)\)", loaded.source).group(1)
    with open(path, encoding="utf-8") as handle:
        return handle.read()


def test_two_robots_on_one_graph(launcher, probe):
    """Two namespaced instances, each with its own robot_description and joint_states."""
    launcher.start(LAUNCH_LEFT)
    launcher.start(LAUNCH_RIGHT)
    descriptions = [_publish_description(probe, "left", _urdf("ur5")),
                    _publish_description(probe, "right", _urdf("kinova"))]
    for namespace, robot, q in (("left", "ur5", [0.1, -1.2, 0.8, -0.4, 1.1, 0.3]),
                                ("right", "kinova", [0.3, 2.0, 1.5, 0.2, 3.0, -0.5])):
        dynamics = RobotDynamics(load_model(robot=robot))
        effort = _gravity(probe, namespace, dynamics.joint_names, q, STARTUP, launcher.logs)
        np.testing.assert_allclose(effort, dynamics.gravity_torques(np.array(q)), rtol=0,
                                   atol=1e-9, err_msg=namespace)
    assert len(descriptions) == 2
    assert launcher.stop_all() == [0, 0], launcher.logs()


def test_robot_namespace_and_params_file_arguments(launcher, probe):
    launcher.start(LAUNCH_LEFT_UR5)
    launcher.start(LAUNCH_PANDA_PARAMS)
    ur5 = RobotDynamics(load_model(robot="ur5"))
    q = [0.0, -1.57, 1.57, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(
        _gravity(probe, "left", ur5.joint_names, q, STARTUP, launcher.logs),
        ur5.gravity_torques(np.array(q)), rtol=0, atol=1e-9)
    # config/panda.yaml locks the finger at 0.02 m.
    panda = RobotDynamics(load_model(robot="panda", locked_joints={"panda_finger_joint1": 0.02}))
    q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    np.testing.assert_allclose(
        _gravity(probe, "", panda.joint_names, q, STARTUP, launcher.logs),
        panda.gravity_torques(np.array(q)), rtol=0, atol=1e-9)
    assert launcher.stop_all() == [0, 0], launcher.logs()


def test_robot_argument_alone(launcher, probe):
    launcher.start(LAUNCH_UR5)
    ur5 = RobotDynamics(load_model(robot="ur5"))
    q = [0.4, -1.0, 1.2, 0.0, 0.5, 0.0]
    np.testing.assert_allclose(_gravity(probe, "", ur5.joint_names, q, STARTUP, launcher.logs),
                               ur5.gravity_torques(np.array(q)), rtol=0, atol=1e-9)
    assert launcher.stop_all() == [0], launcher.logs()


def test_demo_launch_holds_the_arm_in_closed_loop(launcher, probe):
    """sim_node + dynamics_node: gravity compensation keeps the Panda at its start pose.

    Same model on both sides and lockstep, so q̈ = 0 up to rounding: the demo's own hold bound
    (1 mrad over seconds) is generous. The simulated time must advance (the loop is closed).
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    node, executor = probe
    received = ros_test_utils.collect(node, JointState, "/joint_states",
                                      QoSProfile(depth=100,
                                                 reliability=ReliabilityPolicy.RELIABLE))
    launcher.start(LAUNCH_DEMO)
    start = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

    def simulated_seconds():
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in received]
        return stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0

    ros_test_utils.spin_until_or_fail(executor, lambda: received, STARTUP,
                                      lambda: f"no /joint_states:\n{launcher.logs()}")
    received.clear()
    deadline = time.monotonic() + 60.0
    while simulated_seconds() < 1.0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert simulated_seconds() >= 1.0, f"the loop did not run:\n{launcher.logs()}"
    drift = max(np.abs(np.array(m.position) - start).max() for m in received)
    assert drift < 1e-3, drift
    assert launcher.stop_all() == [0], launcher.logs()
