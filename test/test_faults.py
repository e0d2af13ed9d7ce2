"""Process faults: a dying joint_states publisher, a dying node, a model swapped mid-batch.

The node and the publishers run as real processes (``dynamics_node`` console script, started in
their own session and killed by process group, always in ``finally``), in a namespace of the
test's own (``ros_namespace``); the test process only observes over DDS. Staleness is seen in
what the node does (outputs stop, ``/diagnostics`` turns ERROR with ``stale: True``), and the
expected numbers come from the numpy oracle (``reference_dynamics``) or Example 3's closed form,
never from the package.
"""

from __future__ import annotations

from pathlib import Path
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
import reference_dynamics as rd
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from urdf_factory import planar_2r_closed_form, planar_2r_point_masses

from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.forward_dynamics_client import (
    ForwardDynamicsClient,
    ForwardDynamicsTimeout,
)

pytestmark = pytest.mark.ros

UR5_Q = [0.3, -1.2, 1.1, -0.4, 0.9, 0.2]
UR5_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint"]
# Publishes UR5 joint_states at 100 Hz for at most 60 s (bounded even if never killed), in the
# namespace given as its argument.
PUBLISHER_SCRIPT = f"""
import sys, time, rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node('fault_joint_state_publisher', namespace=sys.argv[1])
publisher = node.create_publisher(JointState, 'joint_states', 10)
end = time.monotonic() + 60.0
while time.monotonic() < end:
    message = JointState(name={UR5_JOINTS!r}, position={UR5_Q!r})
    message.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(message)
    time.sleep(0.01)
"""


class Process:
    """A child process in its own session, output to a log file, killed by process group."""

    def __init__(self, command: list[str], env: dict, log_path: Path):
        self.log_path = log_path
        self.popen = ros_test_utils.start_in_session(command, env, log_path)

    def kill(self) -> None:
        ros_test_utils.kill_process_group(self.popen)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def start_node(venv_bin: Path, env: dict, log_path: Path, namespace: str,
               *parameters: str) -> Process:
    arguments = [str(venv_bin / "dynamics_node"), "--ros-args", "-r", f"__ns:={namespace}"]
    for parameter in parameters:
        arguments += ["-p", parameter]
    return Process(arguments, env, log_path)


class Observer(ros_test_utils.RosRig):
    """The shared rig without a node under test (that one is a process): the probe only."""

    def __init__(self, context):
        super().__init__(context, None, "fault_observer")
        self.node = self.probe  # the test's own node


@pytest.fixture
def observer(ros_rig):
    return ros_rig(rig_type=Observer)


def ur5_reference() -> rd.ReferenceRobot:
    reference = rd.ReferenceRobot.from_urdf(load_model(robot="ur5").urdf_xml)
    assert reference.joint_names == UR5_JOINTS
    return reference


def node_statuses(observer: Observer) -> list[tuple[int, dict[str, str]]]:
    """(level, values) of every ``/diagnostics`` status of the dynamics node, in arrival order."""
    statuses: list[tuple[int, dict[str, str]]] = []

    def callback(array: DiagnosticArray) -> None:
        for status in array.status:
            if status.name == "robot_dynamics: dynamics":
                statuses.append((int.from_bytes(status.level, "little")
                                 if isinstance(status.level, bytes) else int(status.level),
                                 {kv.key: kv.value for kv in status.values}))

    observer.node.create_subscription(DiagnosticArray, "/diagnostics", callback, 10)
    return statuses


@pytest.mark.needs_spare_cpu
def test_joint_state_publisher_killed_and_restarted_output_resumes(
        observer, ros_env, venv_bin, tmp_path, ros_namespace):
    expected = ur5_reference().gravity_torques(np.array(UR5_Q))
    gravity: list[JointState] = ros_test_utils.collect(
        observer.node, JointState, f"{ros_namespace}/robot_dynamics/gravity",
        QoSProfile(depth=1000))
    statuses = node_statuses(observer)
    node = start_node(venv_bin, ros_env, tmp_path / "node.log", ros_namespace, "robot:=ur5",
                      "stale_timeout:=0.3", "diagnostics_period:=0.2")
    publisher_command = [sys.executable, "-c", PUBLISHER_SCRIPT, ros_namespace]
    publisher = None
    try:
        publisher = Process(publisher_command, ros_env, tmp_path / "publisher1.log")
        assert observer.spin_until(lambda: len(gravity) >= 20, 30.0), node.log()
        np.testing.assert_allclose(gravity[-1].effort, expected, rtol=0, atol=1e-9)
        # OK once fresh. Not at the first fresh status: on a loaded machine a message can reach
        # the node more than stale_timeout after its stamp, and is then rightly refused as
        # too_old (WARN for a while; CI saw it).
        assert observer.spin_until(lambda: statuses and statuses[-1][1]["stale"] == "False"
                                   and statuses[-1][0] == DiagnosticStatus.OK[0], 20.0), (
            statuses[-1:])
        publisher.kill()
        killed_at = observer.node.get_clock().now().nanoseconds
        # The node notices the silence: /diagnostics says stale (ERROR) and gravity stops.
        seen = len(statuses)
        assert observer.spin_until(lambda: any(
            values["stale"] == "True" for _, values in statuses[seen:]), 10.0), statuses[seen:]
        stale_level, stale_values = next(status for status in statuses[seen:]
                                         if status[1]["stale"] == "True")
        assert stale_level == DiagnosticStatus.ERROR[0]
        assert float(stale_values["input_age_s"]) > 0.3
        count_after_kill = len(gravity)
        observer.spin_until(lambda: False, 0.5)
        assert len(gravity) == count_after_kill
        publisher = Process(publisher_command, ros_env, tmp_path / "publisher2.log")
        assert observer.spin_until(lambda: len(gravity) >= count_after_kill + 20, 30.0)
        resumed = gravity[-1]
        stamp_ns = resumed.header.stamp.sec * 1_000_000_000 + resumed.header.stamp.nanosec
        assert stamp_ns > killed_at  # fresh data from the new publisher, not a leftover
        np.testing.assert_allclose(resumed.effort, expected, rtol=0, atol=1e-9)
        seen = len(statuses)
        assert observer.spin_until(lambda: any(
            values["stale"] == "False" for _, values in statuses[seen:]), 10.0)
        assert observer.spin_until(  # fresh again: OK (as above, after any too_old refusal)
            lambda: statuses[-1][0] == DiagnosticStatus.OK[0], 20.0), statuses[-1:]
        assert node.popen.poll() is None  # the node never died
    finally:
        if publisher is not None:
            publisher.kill()
        node.kill()


def test_forward_dynamics_client_times_out_while_node_is_dead_then_recovers(
        observer, ros_env, venv_bin, tmp_path, ros_namespace):
    client = ForwardDynamicsClient(observer.node, server=f"{ros_namespace}/robot_dynamics")
    q, v, tau = np.array(UR5_Q), np.zeros(6), np.linspace(-5.0, 5.0, 6)
    expected = ur5_reference().forward_dynamics(q, v, tau)  # M⁻¹ (τ − h) from the oracle

    def call(timeout_sec: float):
        future = client.call_async(UR5_JOINTS, q, v, tau, timeout_sec=timeout_sec)
        # The client's timer resolves the future at its deadline; allow 5 s for scheduling.
        assert observer.spin_until(future.done, timeout_sec + 5.0), "future never resolved"
        return future

    node = start_node(venv_bin, ros_env, tmp_path / "node1.log", ros_namespace, "robot:=ur5")
    try:
        answered = call(30.0)
        np.testing.assert_allclose(answered.result().accelerations[0], expected, rtol=1e-9,
                                   atol=1e-9)
        node.kill()
        for _ in range(2):  # every call while the node is dead fails the same way
            future = call(1.0)
            with pytest.raises(ForwardDynamicsTimeout, match=f"{ros_namespace}/robot_dynamics"):
                future.result()
        node = start_node(venv_bin, ros_env, tmp_path / "node2.log", ros_namespace,
                          "robot:=ur5")
        recovered = call(30.0)
        np.testing.assert_allclose(recovered.result().accelerations[0], expected, rtol=1e-9,
                                   atol=1e-9)
        assert client.pending_count == 0
    finally:
        client.destroy()
        node.kill()


def example_3_matches(parameters, q, v, tau, accelerations) -> np.ndarray:
    """Per point: whether ``accelerations`` solve Example 3's closed form ``M q̈ + c + g = τ``.

    The notes' printed τ1, τ2 evaluated at the answered q̈ must give back the request's τ.
    Rounding: a few dozen operations on O(1..100) numbers, ~1e-13; 1e-8 (1 + |τ| + |q̈|) leaves
    a wide margin while the two models differ by O(0.1..10) N·m at the same q̈.
    """
    torques = np.array([planar_2r_closed_form(*parameters, qi, vi, ai).tau
                        for qi, vi, ai in zip(q, v, accelerations, strict=True)])
    scale = 1.0 + np.abs(tau) + np.abs(accelerations)
    return (np.abs(torques - tau) <= 1e-8 * scale).all(axis=1)


def test_new_robot_description_during_batches_never_mixes_models(
        observer, ros_env, venv_bin, tmp_path, ros_namespace):
    # Same joint names, different masses and lengths: every answer must be wholly A or B.
    parameters_a, parameters_b = (1.0, 2.0, 0.5, 0.4), (4.0, 0.5, 0.3, 0.7)
    urdf_a = planar_2r_point_masses(*parameters_a)
    urdf_b = planar_2r_point_masses(*parameters_b)
    names = ("joint1", "joint2")
    description_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
    descriptions = observer.node.create_publisher(
        String, f"{ros_namespace}/robot_description", description_qos)
    descriptions.publish(String(data=urdf_a))
    client = ForwardDynamicsClient(observer.node, server=f"{ros_namespace}/robot_dynamics")
    rng = np.random.default_rng(42)
    points = 3000
    node = start_node(venv_bin, ros_env, tmp_path / "node.log", ros_namespace,
                      "stale_timeout:=0.0")
    futures = []
    try:
        # Until the node has read robot_description it refuses requests ("no robot model").
        deadline = time.monotonic() + 30.0
        while True:
            first = client.call_async(names, np.zeros(2), np.zeros(2), np.zeros(2),
                                      timeout_sec=30.0)
            assert observer.spin_until(first.done, 35.0), node.log()
            if first.exception() is None:
                break
            assert "no robot model" in str(first.exception())
            assert time.monotonic() < deadline, node.log()
            observer.spin_until(lambda: False, 0.2)
        batches = []
        for index in range(12):
            batch = (rng.uniform(-3, 3, (points, 2)), rng.uniform(-2, 2, (points, 2)),
                     rng.uniform(-10, 10, (points, 2)))
            batches.append(batch)
            futures.append(client.call_async(names, *batch, timeout_sec=60.0))
            descriptions.publish(String(data=urdf_b if index % 2 == 0 else urdf_a))
            observer.executor.spin_once(timeout_sec=0.0)
        descriptions.publish(String(data=urdf_b))
        assert observer.spin_until(lambda: all(f.done() for f in futures), 60.0)
        used = []
        for future, (q, v, tau) in zip(futures, batches, strict=True):
            accelerations = future.result().accelerations
            assert accelerations.shape == (points, 2)
            matches = {label: example_3_matches(parameters, q, v, tau, accelerations)
                       for label, parameters in (("A", parameters_a), ("B", parameters_b))}
            per_point = np.where(matches["A"], "A", np.where(matches["B"], "B", "?"))
            assert "?" not in per_point
            assert len(set(per_point)) == 1, "one response mixes two models"
            used.append(per_point[0])
        # After the last description B is served: a final request proves the switch happened.
        tail_q, tail_v, tail_tau = (rng.uniform(-1, 1, (5, 2)) for _ in range(3))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            tail = client.call_async(names, tail_q, tail_v, tail_tau, timeout_sec=10.0)
            assert observer.spin_until(tail.done, 15.0)
            if example_3_matches(parameters_b, tail_q, tail_v, tail_tau,
                                 tail.result().accelerations).all():
                break
        else:
            pytest.fail(f"model B never served; batches used {used}")
        assert node.popen.poll() is None
    finally:
        client.destroy()
        node.kill()
