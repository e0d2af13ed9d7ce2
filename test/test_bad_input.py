"""Bad input never crashes the node, never corrupts its state, and is counted with a reason.

Every case sends a good message, the bad one, and another good message into a real
:class:`DynamicsNode` (callbacks called in-process, outputs received over DDS by a probe node),
then checks that exactly the good messages produced output, with the torques of the core
:class:`RobotDynamics`, and that the bad one was counted and logged (on ``/rosout``) under its
reason code.
"""

from __future__ import annotations

import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from urdf_factory import joint_xml, link_xml, planar_2r_point_masses, robot_xml

from robot_dynamics_ros.core.dynamics import RobotDynamics, clamp_to_limits
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = pytest.mark.ros

LOCKED = {"panda_finger_joint1": 0.02}
PANDA_PARAMETERS = {"robot": "panda", "locked_joints": list(LOCKED),
                    "locked_positions": list(LOCKED.values())}
# Agreement between the node's output and the core computed here: both run the same
# Pinocchio RNEA on the same float64 inputs, so only the message round trip (exact for
# float64) separates them; 1e-9 N·m leaves room for a different summation order only.
TORQUE_TOLERANCE = 1e-9


@pytest.fixture(scope="module")
def panda_core() -> RobotDynamics:
    return RobotDynamics(load_model(robot="panda", locked_joints=LOCKED), (0.0, 0.0, -9.81))


class Harness(ros_test_utils.RosRig):
    """The shared rig (DynamicsNode + probe) plus the node's log lines from ``/rosout``."""

    def __init__(self, context, parameters: dict):
        # synthetic header stamps (sec = 1, 2, ...), not the node's clock: no age check
        parameters = {"stamp_check": False, **parameters}
        super().__init__(context, ros_test_utils.dynamics_node(context, **parameters),
                         "bad_input_probe")
        self.logs: list[Log] = []
        # Transient local: the node's log lines from before discovery completes arrive too.
        self.probe.create_subscription(
            Log, "/rosout", self._log_callback,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def _log_callback(self, message: Log) -> None:
        if message.name == self.node.get_name():
            self.logs.append(message)

    def spin_until(self, predicate, timeout: float = 5.0) -> bool:
        return super().spin_until(predicate, timeout)

    def wait_connected(self, topic: str = "/robot_dynamics/gravity") -> None:
        """Wait until the probe's subscription to ``topic`` has matched the node (discovery)."""
        assert self.spin_until(lambda: self.probe.count_publishers(topic) >= 1
                               and self.node.count_subscribers(topic) >= 1)

    def warnings_containing(self, text: str) -> list[str]:
        return [log.msg for log in self.logs if log.level >= Log.WARN and text in log.msg]


@pytest.fixture
def harness(ros_rig):
    return ros_rig(PANDA_PARAMETERS, rig_type=Harness)


def joint_state(names, positions, velocities=(), stamp_sec=0) -> JointState:
    message = JointState(name=list(names), position=[float(x) for x in positions],
                         velocity=[float(x) for x in velocities])
    message.header.stamp = Time(sec=stamp_sec)
    return message


def good_state(core: RobotDynamics, seed: int, stamp_sec: int) -> tuple[JointState, np.ndarray]:
    """A full, valid joint_states message (random q within ±1 rad) and its q."""
    q = np.random.default_rng(seed).uniform(-1.0, 1.0, core.dof)
    return joint_state(core.joint_names, q, np.zeros(core.dof), stamp_sec), q


def expected_gravity(core: RobotDynamics, q: np.ndarray) -> np.ndarray:
    return clamp_to_limits(core.gravity_torques(q), core.effort_limits)[0]


def bad_joint_states(names: tuple[str, ...]) -> dict[str, tuple[str, JointState]]:
    """Bad joint_states messages by case: (expected reason code, message); stamp 20 s."""
    count = len(names)
    ok = [0.1] * count

    def with_value(index, value, field="position"):
        values = list(ok)
        values[index] = value
        if field == "position":
            return joint_state(names, values, ok, 20)
        return joint_state(names, ok, values, 20)

    return {
        "nan_position": ("non_finite", with_value(2, float("nan"))),
        "inf_position": ("non_finite", with_value(0, float("inf"))),
        "minus_inf_velocity": ("non_finite", with_value(5, float("-inf"), "velocity")),
        "nan_velocity": ("non_finite", with_value(1, float("nan"), "velocity")),
        "position_shorter": ("length_mismatch", joint_state(names, ok[:-1], ok, 20)),
        "position_longer": ("length_mismatch", joint_state(names, ok + [0.1], ok, 20)),
        "velocity_shorter": ("length_mismatch", joint_state(names, ok, ok[:-2], 20)),
        "duplicate_names": ("duplicate_names",
                            joint_state(names[:-1] + (names[0],), ok, ok, 20)),
        "empty": ("empty", joint_state((), (), (), 20)),
        "stamp_backwards": ("stamp_backwards", joint_state(names, ok, ok, 5)),
        "hundred_thousand_names": ("too_many_names", joint_state(
            [f"joint_{i}" for i in range(100_000)], np.zeros(100_000), (), 20)),
    }


BAD_CASES = list(bad_joint_states(("a", "b", "c", "d", "e", "f", "g")))


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_joint_states_rejected_with_reason_good_ones_still_served(harness, panda_core, case):
    reason, bad = bad_joint_states(panda_core.joint_names)[case]
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    before, q_before = good_state(panda_core, 1, stamp_sec=10)
    after, q_after = good_state(panda_core, 2, stamp_sec=30)

    harness.node.joint_states_callback(before)
    harness.node.joint_states_callback(bad)
    harness.node.joint_states_callback(after)
    assert harness.spin_until(lambda: len(gravity) >= 2)
    assert harness.spin_until(lambda: harness.warnings_containing(f"rejected {reason}"))

    # Outputs are published in order on one reliable publisher: the bad message would have
    # come between the two good ones, so seeing exactly stamps 10 and 30 proves it produced
    # nothing.
    assert [message.header.stamp.sec for message in gravity] == [10, 30]
    np.testing.assert_allclose(gravity[0].effort, expected_gravity(panda_core, q_before),
                               rtol=0, atol=TORQUE_TOLERANCE)
    np.testing.assert_allclose(gravity[1].effort, expected_gravity(panda_core, q_after),
                               rtol=0, atol=TORQUE_TOLERANCE)
    assert list(gravity[1].name) == list(panda_core.joint_names)
    assert harness.node.rejection_counts == {reason: 1}


def test_rejections_counted_every_time_but_logged_throttled(harness, panda_core):
    reason, bad = bad_joint_states(panda_core.joint_names)["nan_position"]
    started = time.monotonic()
    for _ in range(200):
        harness.node.joint_states_callback(bad)
    elapsed = time.monotonic() - started
    harness.spin_until(lambda: False, timeout=0.3)  # let /rosout deliver
    assert harness.node.rejection_counts[reason] == 200
    lines = harness.warnings_containing(f"rejected {reason}")
    # RejectionLog period is 1 s: at most one line per started second of the burst.
    assert 1 <= len(lines) <= 1 + int(np.ceil(elapsed / 1.0))
    assert "non-finite position/velocity for panda_joint3" in lines[0]


def test_unknown_names_ignored_and_warned_once(harness, panda_core):
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    names = ("other_robot_joint1",) + panda_core.joint_names + ("other_robot_joint2",)
    qs = []
    for sec in (1, 2, 3):
        q = np.random.default_rng(sec).uniform(-1, 1, panda_core.dof)
        qs.append(q)
        # Other robots' values may be anything, even NaN: they are never read.
        harness.node.joint_states_callback(
            joint_state(names, [float("nan"), *q, 7.0], (), sec))
    assert harness.spin_until(lambda: len(gravity) == 3)
    for message, q in zip(gravity, qs, strict=True):
        np.testing.assert_allclose(message.effort, expected_gravity(panda_core, q),
                                   rtol=0, atol=TORQUE_TOLERANCE)
    assert harness.spin_until(lambda: harness.warnings_containing("not in the model"))
    harness.spin_until(lambda: False, timeout=0.2)
    warnings = harness.warnings_containing("not in the model")
    assert len(warnings) == 1
    assert "other_robot_joint1" in warnings[0] and "other_robot_joint2" in warnings[0]
    assert harness.node.rejection_counts == {}


def test_message_with_only_other_robots_joints_is_not_fresh_data(harness, panda_core):
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    first, q = good_state(panda_core, 3, stamp_sec=1)
    harness.node.joint_states_callback(first)
    harness.node.joint_states_callback(joint_state(["other_robot_joint1"], [0.3], (), 2))
    marker, q_marker = good_state(panda_core, 4, stamp_sec=3)
    harness.node.joint_states_callback(marker)
    assert harness.spin_until(lambda: len(gravity) >= 2)
    # No output for stamp 2: none of our joints moved, so nothing new to say.
    assert [message.header.stamp.sec for message in gravity] == [1, 3]


def test_no_output_until_every_joint_known_and_missing_names_reported(harness, panda_core):
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    names = panda_core.joint_names
    q = np.random.default_rng(5).uniform(-1, 1, panda_core.dof)
    # Two partial messages in scrambled order, as from two drivers on one topic.
    first = [4, 0, 2]
    second = [6, 1, 5, 3]
    harness.node.joint_states_callback(
        joint_state([names[i] for i in first], q[first], (), 1))
    assert harness.spin_until(lambda: harness.warnings_containing("rejected incomplete"))
    report = harness.warnings_containing("rejected incomplete")[0]
    for i in second:
        assert names[i] in report
    for i in first:
        assert names[i] not in report
    status = harness.node.diagnostics_status()
    assert "waiting for joints" in status.message and names[6] in status.message
    harness.node.joint_states_callback(
        joint_state([names[i] for i in second], q[second], (), 2))
    assert harness.spin_until(lambda: len(gravity) >= 1)
    harness.spin_until(lambda: False, timeout=0.2)
    assert [message.header.stamp.sec for message in gravity] == [2]
    np.testing.assert_allclose(gravity[0].effort, expected_gravity(panda_core, q),
                               rtol=0, atol=TORQUE_TOLERANCE)
    assert harness.node.rejection_counts == {"incomplete": 1}


# ------------------------------------------------------------------ reference, trajectory, wrench
def trajectory(names, points) -> JointTrajectory:
    return JointTrajectory(joint_names=list(names), points=[
        JointTrajectoryPoint(positions=[float(x) for x in p],
                             velocities=[float(x) for x in v],
                             accelerations=[float(x) for x in a]) for p, v, a in points])


@pytest.mark.parametrize("case", ["no_points", "positions_short", "velocities_long",
                                  "second_point_short", "unknown_joint"])
def test_bad_trajectory_rejected_next_one_answered(harness, panda_core, case):
    names = panda_core.joint_names
    dof = panda_core.dof
    zero = np.zeros(dof)
    bad = {
        "no_points": trajectory(names, []),
        "positions_short": trajectory(names, [(zero[:-1], zero, zero)]),
        "velocities_long": trajectory(names, [(zero, np.zeros(dof + 1), zero)]),
        "second_point_short": trajectory(names, [(zero, zero, zero), (zero[:3], zero, zero)]),
        "unknown_joint": trajectory(names[:-1] + ("no_such_joint",), [(zero, zero, zero)]),
    }[case]
    outputs = harness.collect(JointTrajectory, "/robot_dynamics/trajectory_with_effort")
    harness.wait_connected("/robot_dynamics/trajectory_with_effort")
    harness.node.trajectory_callback(bad)
    rng = np.random.default_rng(7)
    q, v, a = (rng.uniform(-1, 1, dof) for _ in range(3))
    harness.node.trajectory_callback(trajectory(names, [(q, v, a)]))
    assert harness.spin_until(lambda: outputs)
    harness.spin_until(lambda: False, timeout=0.2)
    assert len(outputs) == 1 and len(outputs[0].points) == 1
    np.testing.assert_allclose(outputs[0].points[0].effort, panda_core.inverse_dynamics(q, v, a),
                               rtol=0, atol=TORQUE_TOLERANCE)
    assert harness.node.rejection_counts == {"bad_trajectory": 1}
    assert harness.spin_until(lambda: harness.warnings_containing("rejected bad_trajectory"))


@pytest.mark.parametrize("case", ["no_points", "positions_short", "accelerations_long",
                                  "nan_acceleration"])
def test_bad_reference_rejected_and_previous_reference_kept(harness, panda_core, case):
    names = panda_core.joint_names
    dof = panda_core.dof
    zero = np.zeros(dof)
    nan = zero.copy()
    nan[3] = float("nan")
    bad = {
        "no_points": trajectory(names, []),
        "positions_short": trajectory(names, [(zero[:-1], zero, zero)]),
        "accelerations_long": trajectory(names, [(zero, zero, np.zeros(dof + 1))]),
        "nan_acceleration": trajectory(names, [(zero, zero, nan)]),
    }[case]
    inverse = harness.collect(JointState, "/robot_dynamics/inverse_dynamics")
    harness.wait_connected("/robot_dynamics/inverse_dynamics")
    accelerations = np.linspace(-2.0, 2.0, dof)
    harness.node.reference_callback(trajectory(names, [(zero, zero, accelerations)]))
    harness.node.reference_callback(bad)
    message, q = good_state(panda_core, 8, stamp_sec=1)
    harness.node.joint_states_callback(message)
    assert harness.spin_until(lambda: inverse)
    # Measured mode: q, v from joint_states (v = 0), accelerations of the last good reference.
    expected = clamp_to_limits(panda_core.inverse_dynamics(q, zero, accelerations),
                               panda_core.effort_limits)[0]
    np.testing.assert_allclose(inverse[0].effort, expected, rtol=0, atol=TORQUE_TOLERANCE)
    assert harness.node.rejection_counts == {"bad_reference": 1}


def test_tip_wrench_in_unknown_frame_rejected_not_applied(harness, panda_core):
    names = panda_core.joint_names
    zero = np.zeros(panda_core.dof)
    inverse = harness.collect(JointState, "/robot_dynamics/inverse_dynamics")
    harness.wait_connected("/robot_dynamics/inverse_dynamics")
    wrench = WrenchStamped()
    wrench.header.frame_id = "no_such_frame"
    wrench.wrench.force.z = 50.0
    harness.node.tip_wrench_callback(wrench)
    harness.node.reference_callback(trajectory(names, [(zero, zero, zero)]))
    message, q = good_state(panda_core, 9, stamp_sec=1)
    harness.node.joint_states_callback(message)
    assert harness.spin_until(lambda: inverse)
    # Without a wrench, τ = RNEA(q, 0, 0) = g(q); a 50 N force would change it by J^T F.
    np.testing.assert_allclose(inverse[0].effort, expected_gravity(panda_core, q),
                               rtol=0, atol=TORQUE_TOLERANCE)
    assert harness.node.rejection_counts == {"bad_tip_wrench": 1}
    assert harness.spin_until(lambda: harness.warnings_containing("'no_such_frame'"))


# ------------------------------------------------------------------ parameters
def bad_parameter_cases() -> dict[str, tuple[list[Parameter], str]]:
    """Parameter updates that must be refused: case → (parameters, text the reason has)."""
    on_hand = [Parameter("payload.frame", value="panda_hand"),
               Parameter("payload.com", value=[0.0, 0.0, 0.05]),
               Parameter("payload.mass", value=1.0)]
    return {
        "negative_payload_mass": ([Parameter("payload.mass", value=-1.0)], "payload.mass"),
        "inertia_not_psd": (on_hand + [Parameter(
            "payload.inertia", value=[0.01, 0.0, 0.0, 0.01, 0.0, -0.01])],
            "positive semi-definite"),
        # PSD, but principal moments 0.01 + 0.01 < 0.05: no mass distribution has them.
        "inertia_triangle_inequality": (on_hand + [Parameter(
            "payload.inertia", value=[0.01, 0.0, 0.0, 0.01, 0.0, 0.05])],
            "triangle inequality"),
        # Six values (ixx ixy ixz iyy iyz izz) are symmetric by construction; a 9-value
        # (here asymmetric) matrix cannot be given and is refused outright.
        "inertia_nine_values": (on_hand + [Parameter(
            "payload.inertia", value=[0.01, 0.005, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01])],
            "payload.inertia needs 6 values"),
        "gravity_nan": ([Parameter("gravity", value=[0.0, float("nan"), -9.81])],
                        "gravity must be finite"),
        "gravity_inf": ([Parameter("gravity", value=[0.0, 0.0, float("-inf")])],
                        "gravity must be finite"),
        "gravity_two_values": ([Parameter("gravity", value=[0.0, -9.81])],
                               "gravity needs 3 values"),
        "command_joint_unknown": ([Parameter("command_joints",
                                             value=["panda_joint1", "elbow_joint"])],
                                  "command_joints not in the model: elbow_joint"),
    }


@pytest.mark.parametrize("case", list(bad_parameter_cases()))
def test_bad_parameter_refused_old_value_stays(harness, panda_core, case):
    node = harness.node
    updates, reason_text = bad_parameter_cases()[case]
    before = {parameter.name: node.get_parameter(parameter.name).value for parameter in updates}
    result = node.set_parameters_atomically(updates)
    assert not result.successful
    assert reason_text in result.reason
    for name, value in before.items():
        assert node.get_parameter(name).value == value
    # The old settings still serve: gravity output equals the unchanged core's.
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    message, q = good_state(panda_core, 10, stamp_sec=1)
    node.joint_states_callback(message)
    assert harness.spin_until(lambda: gravity)
    np.testing.assert_allclose(gravity[0].effort, expected_gravity(panda_core, q),
                               rtol=0, atol=TORQUE_TOLERANCE)
    assert node.serving_model.settings.payload is None
    assert node.serving_model.command_index is None


def test_good_parameter_change_after_refusal_is_applied(harness, panda_core):
    node = harness.node
    assert not node.set_parameters([Parameter("gravity", value=[0.0, 0.0, float("nan")])])[
        0].successful
    assert node.set_parameters([Parameter("gravity", value=[0.0, 0.0, -1.62])])[0].successful
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    message, q = good_state(panda_core, 11, stamp_sec=1)
    node.joint_states_callback(message)
    assert harness.spin_until(lambda: gravity)
    # g(q) is linear in the gravity vector: the Moon's is 1.62/9.81 of the Earth's.
    np.testing.assert_allclose(gravity[0].effort, panda_core.gravity_torques(q) * 1.62 / 9.81,
                               rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ robot_description
def test_malformed_urdf_on_topic_refused_old_model_keeps_serving(ros_rig):
    urdf = planar_2r_point_masses(1.0, 2.0, 0.5, 0.4)
    core = RobotDynamics(load_model(urdf_xml=urdf), (0.0, 0.0, -9.81))
    harness = ros_rig({}, rig_type=Harness)
    description_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = harness.probe.create_publisher(String, "/robot_description",
                                               description_qos)
    publisher.publish(String(data=urdf))
    assert harness.spin_until(lambda: harness.node.serving_model is not None)
    serving = harness.node.serving_model
    malformed = {
        "not_xml": "<robot name='x'><link name='a'>",
        "joint_to_missing_link": robot_xml("broken", [
            link_xml("base_link"),
            joint_xml("j1", "revolute", "base_link", "nowhere")]),
        "empty": "",
    }
    for count, (case, text) in enumerate(malformed.items(), start=1):
        publisher.publish(String(data=text))
        assert harness.spin_until(lambda: len(harness.warnings_containing(
            "robot_description refused")) == count), case  # noqa: B023 - called here
        assert harness.node.serving_model is serving, case
    gravity = harness.collect(JointState, "/robot_dynamics/gravity")
    harness.wait_connected()
    q = np.array([0.3, -0.7])
    harness.node.joint_states_callback(joint_state(core.joint_names, q, (), 1))
    assert harness.spin_until(lambda: gravity)
    np.testing.assert_allclose(gravity[0].effort, core.gravity_torques(q),
                               rtol=0, atol=TORQUE_TOLERANCE)
