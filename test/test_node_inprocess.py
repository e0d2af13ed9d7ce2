"""The dynamics node's outputs, in-process: a real DynamicsNode and a peer node on one executor.

Every published number is compared with the ROS-free core (:class:`RobotDynamics`) evaluated on
the same inputs. Tolerance ``EXACT = 1e-9`` (absolute, on torques of at most ~100 N·m): the node
and the reference run the same double-precision Pinocchio algorithms on the same doubles, and the
float64 fields of ROS messages round-trip exactly, so the two agree to a few ulp (~1e-14); 1e-9
leaves a wide margin while any mapping error (a joint order, a missing term, a stale state) is
O(1e-2) or more. Forward dynamics is compared to ``1e-9 (1 + |a|)``: the node's batch ABA
(``abaInParallel``) and the core's ``aba`` are the same algorithm, but accelerations can reach
~1e3 rad/s² on light wrist links, hence the relative part.

The executor is driven by ``spin_once`` with monotonic deadlines, never by sleeps.
"""

from __future__ import annotations

import math
import threading
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pinocchio as pin
import pytest
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.core.dynamics import RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.ros.forward_dynamics_client import (
    ForwardDynamicsClient,
    ForwardDynamicsError,
    ForwardDynamicsTimeout,
)

pytestmark = pytest.mark.ros

EXACT = 1e-9
UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint")
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Test-friendly timing: on a loaded 2-core machine a reference may be older than the default 1 s
# when the next joint_states is processed; expiry is not what these tests are about.
NO_EXPIRY = {"reference_timeout": 0.0, "tip_wrench.timeout": 0.0, "stale_timeout": 0.0}


def core(robot: str) -> RobotDynamics:
    """A fresh reference core for ``robot`` (each test may attach payloads to its own)."""
    return RobotDynamics(load_model(robot=robot))


def assert_exact(actual, expected, tolerance=EXACT):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=tolerance)


def assert_within_limits(torques, dynamics: RobotDynamics):
    """The node clamps to URDF effort limits: only unclamped values make an exact comparison."""
    assert np.all(np.abs(torques) < dynamics.effort_limits), "pick a state that does not saturate"


class Harness(ros_test_utils.RosRig):
    """The shared rig (a DynamicsNode with ``parameters``, peer node) plus /rosout lines."""

    def __init__(self, context, parameters: dict):
        # synthetic header stamps (sec = 1, 2, ...), not the node's clock: no age check
        parameters = {"stamp_check": False, **parameters}
        super().__init__(context, ros_test_utils.dynamics_node(context, **parameters), "peer")
        self.peer = self.probe
        self.joint_states = self.peer.create_publisher(JointState, "joint_states", 10)
        self.log: list[str] = []
        self.peer.create_subscription(
            Log, "/rosout",
            lambda m: self.log.append(m.msg) if m.name == "robot_dynamics" else None,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def collect(self, message_type, topic: str, qos=RELIABLE_ALL) -> list:
        received = []
        self._last_subscription = self.peer.create_subscription(message_type, topic,
                                                                received.append, qos)
        return received

    def spin_until(self, predicate, timeout: float = 10.0, what: str = "a condition"):
        return self.spin_until_or_fail(predicate, timeout,
                                       f"timed out after {timeout} s waiting for {what}")

    def wait_matched(self, publisher=None, subscription=None) -> None:
        self.spin_until(
            lambda: (publisher is None or publisher.get_subscription_count() > 0)
            and (subscription is None or subscription.get_publisher_count() > 0),
            what="discovery")

    def output(self, topic: str, message_type=JointState) -> list:
        """Collect ``topic`` and wait until the node's publisher is matched."""
        received = self.collect(message_type, topic)
        self.wait_matched(subscription=self._last_subscription)
        return received

    def publish_until(self, publisher, message, received: list, count: int = 1,
                      what: str = "an answer"):
        """Publish ``message`` until ``received`` holds ``count`` more; return the newest.

        The message is sent again every 0.2 s: joint_states is best effort.
        """
        target = len(received) + count
        self.wait_matched(publisher=publisher)
        deadline = time.monotonic() + 10.0
        while len(received) < target:
            publisher.publish(message)
            resend = time.monotonic() + 0.2
            while len(received) < target and time.monotonic() < resend:
                self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
        return received[-1]


@pytest.fixture
def harness(ros_rig):
    def make(**parameters) -> Harness:
        return ros_rig(parameters, rig_type=Harness)

    return make


def joint_state(names, positions, velocities=(), stamp=(0, 0)) -> JointState:
    message = JointState(name=list(names), position=[float(x) for x in positions],
                         velocity=[float(x) for x in velocities])
    message.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    return message


def shuffled_state(rng, names, q, v=None):
    """A joint_states message with the joints in a random order (and one foreign joint)."""
    order = rng.permutation(len(names))
    velocities = () if v is None else list(np.asarray(v)[order]) + [0.0]
    return joint_state([names[i] for i in order] + ["other_robot_joint"],
                       list(np.asarray(q)[order]) + [0.5], velocities)


def trajectory(names, positions, velocities=None, accelerations=None) -> JointTrajectory:
    message = JointTrajectory(joint_names=list(names))
    for index, q in enumerate(positions):
        point = JointTrajectoryPoint(positions=[float(x) for x in q])
        if velocities is not None:
            point.velocities = [float(x) for x in velocities[index]]
        if accelerations is not None:
            point.accelerations = [float(x) for x in accelerations[index]]
        message.points.append(point)
    return message


def effort_of(message: JointState) -> np.ndarray:
    return np.array(message.effort)


# ------------------------------------------------------------------ joint_states -> ~/gravity
def test_gravity_on_shuffled_joint_states_matches_core_with_stamp(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    gravity = rig.output("/robot_dynamics/gravity")
    rng = np.random.default_rng(1)
    for sample in range(3):
        q = rng.uniform(-math.pi, math.pi, 6)
        message = shuffled_state(rng, UR5_JOINTS, q)
        message.header.stamp = Time(sec=1000 + sample, nanosec=123456789)
        answer = rig.publish_until(rig.joint_states, message, gravity)
        expected = reference.gravity_torques(q)
        assert_within_limits(expected, reference)
        assert tuple(answer.name) == UR5_JOINTS  # output order = model order, not input order
        assert_exact(effort_of(answer), expected)
        assert (answer.header.stamp.sec, answer.header.stamp.nanosec) == (1000 + sample,
                                                                          123456789)


def test_partial_joint_states_merged_no_output_until_all_known(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    gravity = rig.output("/robot_dynamics/gravity")
    arm = rig.peer.create_publisher(JointState, "joint_states", 10)  # e.g. one driver per part
    arm_names, wrist_names = UR5_JOINTS[:3], UR5_JOINTS[3:]
    q = np.array([0.3, -1.2, 1.1, -0.4, 0.9, 2.0])
    rig.wait_matched(publisher=arm)
    arm.publish(joint_state(arm_names[::-1], q[:3][::-1]))
    # The subset arrives and is refused as incomplete (counted), and nothing is published.
    rig.spin_until(lambda: rig.node.rejection_counts.get("incomplete", 0) >= 1,
                   what="the incomplete message to be processed")
    rig.spin_for(0.3)
    assert gravity == []
    answer = rig.publish_until(rig.joint_states, joint_state(wrist_names, q[3:]), gravity)
    assert_exact(effort_of(answer), reference.gravity_torques(q))
    # A later arm-only message updates those joints and keeps the last wrist values.
    q[:3] = [-0.5, -0.7, 0.4]
    answer = rig.publish_until(arm, joint_state(arm_names, q[:3]), gravity)
    assert_exact(effort_of(answer), reference.gravity_torques(q))


def test_continuous_joints_kinova_any_angle(harness):
    rig = harness(robot="kinova")
    reference = core("kinova")
    names = reference.joint_names
    continuous = [name for name in names if reference.loaded.joint_types[name] == "continuous"]
    assert len(continuous) == 3  # the fixture robot really has continuous joints
    gravity = rig.output("/robot_dynamics/gravity")
    rng = np.random.default_rng(2)
    q = rng.uniform(-math.pi, math.pi, len(names))
    wrapped = q.copy()
    for name in continuous:  # several turns away: the same physical configuration
        wrapped[names.index(name)] += 4 * math.pi
    first = rig.publish_until(rig.joint_states, shuffled_state(rng, names, q), gravity)
    second = rig.publish_until(rig.joint_states, shuffled_state(rng, names, wrapped), gravity)
    expected = reference.gravity_torques(q)
    assert_within_limits(expected, reference)
    assert_exact(effort_of(first), expected)
    assert_exact(effort_of(second), reference.gravity_torques(wrapped))
    # cos/sin of 4π shifts differ from the original by ~1e-15: same torques to 1e-9.
    assert_exact(effort_of(second), expected)


# ------------------------------------------------------------------ inverse dynamics
def test_inverse_dynamics_measured_mode_uses_reference_accelerations(harness):
    rig = harness(robot="ur5", **NO_EXPIRY)
    reference = core("ur5")
    inverse = rig.output("/robot_dynamics/inverse_dynamics")
    references = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
    rng = np.random.default_rng(3)
    q, v = rng.uniform(-math.pi, math.pi, 6), rng.uniform(-1.0, 1.0, 6)
    a = rng.uniform(-1.0, 1.0, 6)
    order = rng.permutation(6)
    # The reference's positions/velocities are ignored in measured mode: make them wrong.
    rig.wait_matched(publisher=references)
    references.publish(trajectory([UR5_JOINTS[i] for i in order], [q[order] + 1.0],
                                  [v[order] - 1.0], [a[order]]))
    answer = rig.publish_until(rig.joint_states, shuffled_state(rng, UR5_JOINTS, q, v), inverse)
    expected = reference.inverse_dynamics(q, v, a)
    assert_within_limits(expected, reference)
    assert_exact(effort_of(answer), expected)


def test_inverse_dynamics_reference_mode_subtract_gravity_and_command_order(harness):
    command_joints = list(UR5_JOINTS[::-1])
    rig = harness(robot="ur5", command_joints=command_joints, **{"feedforward.state": "reference"})
    reference = core("ur5")
    inverse = rig.output("/robot_dynamics/inverse_dynamics")
    command = rig.output("/robot_dynamics/inverse_dynamics/command", Float64MultiArray)
    references = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
    rng = np.random.default_rng(4)
    q, v, a = (rng.uniform(-math.pi, math.pi, 6), rng.uniform(-1.0, 1.0, 6),
               rng.uniform(-1.0, 1.0, 6))
    message = trajectory(UR5_JOINTS, [q], [v], [a])
    message.header.stamp = Time(sec=77, nanosec=5)
    answer = rig.publish_until(references, message, inverse)
    rig.spin_until(lambda: command, what="the command output")
    expected = reference.inverse_dynamics(q, v, a)
    assert_within_limits(expected, reference)
    assert_exact(effort_of(answer), expected)
    assert (answer.header.stamp.sec, answer.header.stamp.nanosec) == (77, 5)
    index = [UR5_JOINTS.index(name) for name in command_joints]
    assert_exact(command[-1].data, expected[index])

    result = rig.node.set_parameters([Parameter("subtract_gravity", value=True)])[0]
    assert result.successful, result.reason
    answer = rig.publish_until(references, message, inverse)
    assert_exact(effort_of(answer), expected - reference.gravity_torques(q))


def test_locked_fingers_are_accepted_by_name_in_references_and_joint_states(harness):
    """Panda with its fingers locked (config/panda.yaml): finger names are known, not errors.

    panda_finger_joint2 mimics panda_finger_joint1 and is locked with it; a reference or a
    joint_states message naming both fingers is answered for the seven arm joints.
    """
    rig = harness(robot="panda", locked_joints=["panda_finger_joint1"], locked_positions=[0.02],
                  **{"feedforward.state": "reference"})
    reference = RobotDynamics(load_model(robot="panda",
                                         locked_joints={"panda_finger_joint1": 0.02}))
    arm = reference.joint_names
    assert len(arm) == 7
    inverse = rig.output("/robot_dynamics/inverse_dynamics")
    gravity = rig.output("/robot_dynamics/gravity")
    references = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
    rng = np.random.default_rng(11)
    q, v, a = rng.uniform(-1.0, 1.0, 7), rng.uniform(-0.5, 0.5, 7), rng.uniform(-1.0, 1.0, 7)
    names = [*arm, "panda_finger_joint1", "panda_finger_joint2"]
    answer = rig.publish_until(references, trajectory(names, [[*q, 0.03, 0.03]],
                                                      [[*v, 0.0, 0.0]], [[*a, 0.0, 0.0]]),
                               inverse)
    assert list(answer.name) == list(arm)
    assert_exact(effort_of(answer), np.clip(reference.inverse_dynamics(q, v, a),
                                            -reference.effort_limits, reference.effort_limits))
    answer = rig.publish_until(rig.joint_states, joint_state(names, [*q, 0.03, 0.03]), gravity)
    assert_exact(effort_of(answer), reference.gravity_torques(q))
    assert "bad_reference" not in rig.node.rejection_counts


def test_gravity_command_in_command_joints_order(harness):
    command_joints = ["elbow_joint", "wrist_1_joint", "shoulder_pan_joint", "shoulder_lift_joint",
                      "wrist_3_joint", "wrist_2_joint"]
    rig = harness(robot="ur5", command_joints=command_joints)
    reference = core("ur5")
    command = rig.output("/robot_dynamics/gravity/command", Float64MultiArray)
    q = np.array([0.1, -1.0, 0.8, -1.4, 1.2, 0.3])
    answer = rig.publish_until(rig.joint_states, joint_state(UR5_JOINTS, q), command)
    expected = reference.gravity_torques(q)
    in_command_order = [expected[UR5_JOINTS.index(name)] for name in command_joints]
    assert np.abs(np.subtract(in_command_order, expected)).max() > 1.0  # the order is visible
    assert_exact(answer.data, in_command_order)


def test_coriolis_and_mass_matrix_computed_only_when_subscribed(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    served = rig.node.serving_model.dynamics
    calls = {"coriolis": 0, "mass": 0}
    real_coriolis, real_mass = served.coriolis_torques, served.mass_matrix

    def counted(name, function):  # a call counter around the real method, not a stand-in
        def wrapper(*args):
            calls[name] += 1
            return function(*args)
        return wrapper

    served.coriolis_torques = counted("coriolis", real_coriolis)
    served.mass_matrix = counted("mass", real_mass)
    gravity = rig.output("/robot_dynamics/gravity")
    rng = np.random.default_rng(5)
    q, v = rng.uniform(-math.pi, math.pi, 6), rng.uniform(-2.0, 2.0, 6)
    rig.publish_until(rig.joint_states, joint_state(UR5_JOINTS, q, v), gravity)
    assert calls == {"coriolis": 0, "mass": 0}

    coriolis = rig.output("/robot_dynamics/coriolis")
    mass = rig.output("/robot_dynamics/mass_matrix", Float64MultiArray)
    rig.publish_until(rig.joint_states, joint_state(UR5_JOINTS, q, v), gravity)
    rig.spin_until(lambda: coriolis and mass, what="coriolis and mass matrix")
    assert calls["coriolis"] >= 1 and calls["mass"] >= 1
    assert tuple(coriolis[-1].name) == UR5_JOINTS
    assert_exact(effort_of(coriolis[-1]), reference.coriolis_torques(q, v))
    rows, columns = mass[-1].layout.dim
    assert (rows.size, rows.stride, columns.size, columns.stride) == (6, 36, 6, 6)
    matrix = np.array(mass[-1].data).reshape(rows.size, columns.size)
    assert_exact(matrix, reference.mass_matrix(q))


# ------------------------------------------------------------------ trajectory and tip wrench
def test_trajectory_with_effort_every_point_is_inverse_dynamics(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    answers = rig.output("/robot_dynamics/trajectory_with_effort", JointTrajectory)
    requests = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/trajectory",
                                         RELIABLE_ALL)
    rng = np.random.default_rng(6)
    count = 25
    q, v, a = (rng.uniform(-math.pi, math.pi, (count, 6)), rng.uniform(-1.0, 1.0, (count, 6)),
               rng.uniform(-1.0, 1.0, (count, 6)))
    order = rng.permutation(6)
    names = [UR5_JOINTS[i] for i in order]
    answer = rig.publish_until(requests, trajectory(names, q[:, order], v[:, order],
                                                    a[:, order]), answers)
    assert list(answer.joint_names) == names and len(answer.points) == count
    for point, qi, vi, ai in zip(answer.points, q, v, a, strict=True):
        expected = reference.inverse_dynamics(qi, vi, ai)[order]  # in the message's order
        assert_exact(point.effort, expected)
        assert_exact(point.positions, qi[order], 0.0)  # inputs echoed untouched

    result = rig.node.set_parameters([Parameter("subtract_gravity", value=True)])[0]
    assert result.successful, result.reason
    answer = rig.publish_until(requests, trajectory(names, q[:, order], v[:, order],
                                                    a[:, order]), answers)
    for point, qi, vi, ai in zip(answer.points, q, v, a, strict=True):
        expected = reference.inverse_dynamics(qi, vi, ai) - reference.gravity_torques(qi)
        assert_exact(point.effort, expected[order])


def test_tip_wrench_adds_jacobian_transpose_times_wrench(harness):
    rig = harness(robot="ur5", **{"feedforward.state": "reference"}, **NO_EXPIRY)
    reference = core("ur5")
    inverse = rig.output("/robot_dynamics/inverse_dynamics")
    references = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
    wrenches = rig.peer.create_publisher(WrenchStamped, "/robot_dynamics/tip_wrench", 10)
    q, v, a = (np.array([0.2, -1.1, 1.3, -0.7, 1.0, 0.4]), np.zeros(6), np.zeros(6))
    force = (5.0, -3.0, 10.0, 0.2, -0.1, 0.3)  # N, N·m in tool0 axes, at the tool0 origin
    wrench = WrenchStamped()
    wrench.header.frame_id = "tool0"
    (wrench.wrench.force.x, wrench.wrench.force.y, wrench.wrench.force.z,
     wrench.wrench.torque.x, wrench.wrench.torque.y, wrench.wrench.torque.z) = force
    without = reference.inverse_dynamics(q, v, a)
    with_wrench = reference.inverse_dynamics(q, v, a, TipWrench("tool0", force))
    # Independent of the core's code path: τ_tip = J(q)ᵀ F with the LOCAL frame Jacobian.
    model = reference.model
    jacobian = pin.computeFrameJacobian(model, model.createData(), q,
                                        model.getFrameId("tool0"), pin.LOCAL)
    assert_exact(with_wrench - without, jacobian.T @ np.array(force))
    assert np.abs(with_wrench - without).max() > 0.5  # the wrench is visible in the torques
    assert_within_limits(with_wrench, reference)

    rig.wait_matched(publisher=wrenches)
    wrenches.publish(wrench)
    message = trajectory(UR5_JOINTS, [q], [v], [a])
    deadline = time.monotonic() + 10.0
    while True:  # the wrench and the references travel on two topics: wait for the wrench
        effort = effort_of(rig.publish_until(references, message, inverse))
        if np.allclose(effort, with_wrench, rtol=0.0, atol=EXACT):
            break
        assert_exact(effort, without)  # anything else than "not yet applied" is wrong
        assert time.monotonic() < deadline, "tip wrench never applied"


# ------------------------------------------------------------------ parameters
def payload_parameters(payload: Payload) -> list[Parameter]:
    return [Parameter("payload.mass", value=payload.mass),
            Parameter("payload.com", value=list(payload.com)),
            Parameter("payload.inertia", value=list(payload.inertia)),
            Parameter("payload.frame", value=payload.frame)]


def test_payload_change_ramps_linearly_then_equals_core_with_payload(harness):
    transition = 1.5  # s
    rig = harness(robot="ur5", stale_timeout=0.0,
                  **{"payload.frame": "tool0", "payload.transition_time": transition})
    before = core("ur5")
    after = core("ur5")
    payload = Payload(mass=3.0, com=(0.0, 0.02, 0.08), inertia=(0.01, 0.0, 0.0, 0.012, 0.0,
                                                                 0.008), frame="tool0")
    after.set_payload(payload)
    gravity = rig.output("/robot_dynamics/gravity")
    q = np.array([0.4, -0.9, 1.0, -1.2, 1.1, 0.2])
    g_before, g_after = before.gravity_torques(q), after.gravity_torques(q)
    assert np.linalg.norm(g_after - g_before) > 1.0  # 3 kg at the tool: a visible change
    assert_within_limits(g_after, after)
    message = joint_state(UR5_JOINTS, q)
    assert_exact(effort_of(rig.publish_until(rig.joint_states, message, gravity)), g_before)

    result = rig.node.set_parameters_atomically(payload_parameters(payload))
    assert result.successful, result.reason
    # Gravity torques are linear in the payload's mass-weighted inertial parameters, so a
    # blend (1 - α)·none + α·payload gives g = g_before + α (g_after - g_before) exactly.
    step = g_after - g_before
    alphas = []
    deadline = time.monotonic() + transition + 15.0
    while True:
        effort = effort_of(rig.publish_until(rig.joint_states, message, gravity))
        alpha = float(np.dot(effort - g_before, step) / np.dot(step, step))
        assert_exact(effort, g_before + alpha * step)  # on the segment, no other change
        alphas.append(alpha)
        if alpha >= 1.0 - 1e-12:
            break
        assert time.monotonic() < deadline, f"ramp never finished: {alphas}"
        rig.spin_for(0.05)
    assert_exact(effort, g_after)  # after the ramp: the core with set_payload
    midway = [alpha for alpha in alphas if 0.0 < alpha < 1.0]
    assert midway, f"no sample during the {transition} s ramp: {alphas}"
    assert all(0.0 < alpha < 1.0 for alpha in alphas[:-1])  # strictly between the endpoints
    assert alphas == sorted(alphas)  # monotonic in time


def test_payload_ramp_advances_without_joint_states(harness):
    """Reference mode, ~/trajectory and forward dynamics each move the ramp on by themselves."""
    rig = harness(robot="ur5", **{"feedforward.state": "reference", "payload.frame": "tool0",
                                  "payload.transition_time": 0.3})
    inverse = rig.output("/robot_dynamics/inverse_dynamics")
    with_effort = rig.output("/robot_dynamics/trajectory_with_effort", JointTrajectory)
    references = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
    trajectories = rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/trajectory",
                                             RELIABLE_ALL)
    client = ForwardDynamicsClient(rig.peer)
    q, v, a = np.array([0.4, -0.9, 1.0, -1.2, 1.1, 0.2]), np.full(6, 0.3), np.full(6, -0.5)
    tau = np.array([[1.0, 20.0, 5.0, 1.0, 0.5, 0.1]])
    message = trajectory(UR5_JOINTS, [q], [v], [a])

    def forward_dynamics():
        future = client.call_async(UR5_JOINTS, q, v, tau, 10.0)
        rig.spin_until(future.done, 15.0, "the forward dynamics answer")
        return future.result().accelerations[0]

    def via_reference():
        return effort_of(rig.publish_until(references, message, inverse))

    def via_trajectory():
        return np.array(rig.publish_until(trajectories, message, with_effort).points[0].effort)

    for mass, (output, expected_of) in zip((2.0, 4.0, 1.0), (
            (forward_dynamics, lambda dyn: dyn.forward_dynamics(q, v, tau[0])),
            (via_reference, lambda dyn: dyn.inverse_dynamics(q, v, a)),
            (via_trajectory, lambda dyn: dyn.inverse_dynamics(q, v, a))), strict=True):
        payload = Payload(mass=mass, com=(0.0, 0.0, 0.05),
                          inertia=(0.004, 0.0, 0.0, 0.004, 0.0, 0.002), frame="tool0")
        after = core("ur5")
        after.set_payload(payload)
        expected = expected_of(after)
        result = rig.node.set_parameters_atomically(payload_parameters(payload))
        assert result.successful, result.reason
        deadline = time.monotonic() + 10.0
        # Only this output's own callback runs (no joint_states): it must finish the ramp.
        while not np.allclose(output(), expected, rtol=0.0,
                              atol=EXACT * (1.0 + np.abs(expected).max())):
            assert time.monotonic() < deadline, f"{output.__name__}: ramp never finished"
            rig.spin_for(0.1)


@pytest.mark.parametrize("parameters, reason", [
    ([Parameter("payload.mass", value=-1.0)], "payload.mass"),
    ([Parameter("payload.mass", value=1.0), Parameter("payload.frame", value="tool0"),
      Parameter("payload.inertia", value=[0.01, 0.0, 0.0, -0.01, 0.0, 0.01])],
     "positive semi-definite"),
    ([Parameter("gravity", value=[0.0, 0.0, math.nan])], "gravity must be finite"),
    ([Parameter("gravity", value=[0.0, math.inf, -9.81])], "gravity must be finite"),
    ([Parameter("command_joints", value=["shoulder_pan_joint", "no_such_joint"])],
     "no_such_joint"),
], ids=["negative_mass", "inertia_not_psd", "gravity_nan", "gravity_inf", "unknown_command"])
def test_parameter_refused_with_reason_and_old_values_serve(harness, parameters, reason):
    rig = harness(robot="ur5")
    reference = core("ur5")
    gravity = rig.output("/robot_dynamics/gravity")
    q = np.array([0.0, -1.5, 1.0, 0.0, 0.5, 0.0])
    result = rig.node.set_parameters_atomically(parameters)
    assert not result.successful
    assert reason in result.reason
    assert rig.node.get_parameter("payload.mass").value == 0.0
    assert list(rig.node.get_parameter("gravity").value) == [0.0, 0.0, -9.81]
    assert list(rig.node.get_parameter("command_joints").value) == []
    answer = rig.publish_until(rig.joint_states, joint_state(UR5_JOINTS, q), gravity)
    assert_exact(effort_of(answer), reference.gravity_torques(q))


# ------------------------------------------------------------------ robot_description topic
def test_robot_description_published_late_then_invalid_one_refused(harness):
    rig = harness()  # no model parameter: waits for the topic
    assert rig.node.serving_model is None
    reference = core("ur5")
    gravity = rig.output("/robot_dynamics/gravity")
    q = np.array([0.5, -1.0, 0.7, -0.3, 0.2, 0.1])
    rig.wait_matched(publisher=rig.joint_states)
    rig.joint_states.publish(joint_state(UR5_JOINTS, q))
    rig.spin_until(lambda: rig.node.rejection_counts.get("no_model", 0) >= 1,
                   what="joint_states before a model to be refused")
    assert gravity == []

    description = rig.peer.create_publisher(String, "robot_description", LATCHED)
    description.publish(String(data=reference.loaded.urdf_xml))
    rig.spin_until(lambda: rig.node.serving_model is not None, what="the model from the topic")
    assert rig.node.serving_model.joint_names == UR5_JOINTS
    answer = rig.publish_until(rig.joint_states, joint_state(UR5_JOINTS, q), gravity)
    assert_exact(effort_of(answer), reference.gravity_torques(q))

    served = rig.node.serving_model
    description.publish(String(data="<robot name='broken'><link name='a'/><joint"))
    rig.spin_until(lambda: any("robot_description refused" in line for line in rig.log),
                   what="the refusal on /rosout")
    assert rig.node.serving_model is served
    q[1] = -0.4
    answer = rig.publish_until(rig.joint_states, joint_state(UR5_JOINTS, q), gravity)
    assert_exact(effort_of(answer), reference.gravity_torques(q))


# ------------------------------------------------------------------ forward dynamics
def random_batch(rng, count, dof):
    return (rng.uniform(-math.pi, math.pi, (count, dof)), rng.uniform(-1.0, 1.0, (count, dof)),
            rng.uniform(-20.0, 20.0, (count, dof)))


def assert_forward_dynamics(result, reference, names, q, v, tau):
    """``result`` (columns in ``names`` order) equals the core's per-state forward dynamics."""
    order = [reference.joint_names.index(name) for name in names]
    expected = np.array([reference.forward_dynamics(qi, vi, ti)
                         for qi, vi, ti in zip(q, v, tau, strict=True)])[:, order]
    assert result.accelerations.shape == expected.shape
    np.testing.assert_allclose(result.accelerations, expected, rtol=0.0,
                               atol=EXACT * (1.0 + np.abs(expected).max()))


@pytest.mark.parametrize("count", [1, 100, 1000])
def test_forward_dynamics_batches_match_core(harness, count):
    rig = harness(robot="ur5")
    reference = core("ur5")
    client = ForwardDynamicsClient(rig.peer)
    rng = np.random.default_rng(count)
    q, v, tau = random_batch(rng, count, 6)
    order = rng.permutation(6)
    names = [UR5_JOINTS[i] for i in order]
    if count == 1:  # a single (n,) state is accepted too
        future = client.call_async(names, q[0, order], v[0, order], tau[0, order], 10.0)
    else:
        future = client.call_async(names, q[:, order], v[:, order], tau[:, order], 10.0)
    rig.spin_until(future.done, 15.0, "the forward dynamics answer")
    result = future.result()
    assert result.joint_names == tuple(names)
    assert result.response.header.frame_id == result.request_id
    assert len(result.response.points) == count
    assert_forward_dynamics(result, reference, names, q, v, tau)
    assert client.pending_count == 0


def test_forward_dynamics_errors_and_blocking_call(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    client = ForwardDynamicsClient(rig.peer)
    q, v, tau = random_batch(np.random.default_rng(7), 3, 6)
    unknown = client.call_async(list(UR5_JOINTS[:5]) + ["nope"], q, v, tau, 10.0)
    missing = client.call_async(UR5_JOINTS[:5], q[:, :5], v[:, :5], tau[:, :5], 10.0)
    rig.spin_until(lambda: unknown.done() and missing.done(), 15.0, "the error answers")
    with pytest.raises(ForwardDynamicsError, match="unknown joint names: nope"):
        unknown.result()
    with pytest.raises(ForwardDynamicsError, match="missing joints: wrist_3_joint"):
        missing.result()
    assert client.pending_count == 0  # the empty response arriving second is ignored
    result = client.call(UR5_JOINTS, q, None, tau, timeout_sec=10.0, executor=rig.executor)
    assert_forward_dynamics(result, reference, UR5_JOINTS, q, np.zeros_like(v), tau)
    with pytest.raises(ValueError, match="efforts must have shape"):
        client.call_async(UR5_JOINTS, q, v, tau[:, :5])


def test_forward_dynamics_times_out_without_server(harness):
    rig = harness(robot="ur5")
    client = ForwardDynamicsClient(rig.peer, server="/no_such_node")
    future = client.call_async(UR5_JOINTS, np.zeros(6), None, np.zeros(6), timeout_sec=0.3)
    rig.spin_until(future.done, 10.0, "the timeout")
    with pytest.raises(ForwardDynamicsTimeout, match="no forward dynamics server at "
                                                     "/no_such_node"):
        future.result()
    assert client.pending_count == 0
    client.destroy()


def test_concurrent_clients_each_get_their_own_answers(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    clients = [ForwardDynamicsClient(rig.add_node(f"client_{i}")) for i in range(3)]
    rng = np.random.default_rng(8)
    in_flight = []  # (client index, future, inputs or None for an expected error)
    for round_index in range(4):
        for index, client in enumerate(clients):
            count = int(rng.integers(1, 60))
            q, v, tau = random_batch(rng, count, 6)
            if (round_index + index) % 5 == 4:  # some requests are refused
                future = client.call_async(list(UR5_JOINTS[:5]) + ["bad"], q, v, tau, 15.0)
                in_flight.append((index, future, None))
            else:
                in_flight.append((index, client.call_async(UR5_JOINTS, q, v, tau, 15.0),
                                  (q, v, tau)))
    rig.spin_until(lambda: all(future.done() for _, future, _ in in_flight), 20.0,
                   "every future")
    for _, future, inputs in in_flight:
        if inputs is None:
            with pytest.raises(ForwardDynamicsError, match="unknown joint names: bad"):
                future.result()
        else:
            assert_forward_dynamics(future.result(), reference, UR5_JOINTS, *inputs)
    assert all(client.pending_count == 0 for client in clients)
    ids = [future.result().request_id for _, future, inputs in in_flight if inputs is not None]
    assert len(set(ids)) == len(ids)


def test_blocking_call_while_another_thread_spins_and_without_spinning(harness):
    rig = harness(robot="ur5")
    reference = core("ur5")
    client = ForwardDynamicsClient(rig.peer)
    q, v, tau = random_batch(np.random.default_rng(9), 20, 6)
    with pytest.raises(ForwardDynamicsTimeout, match="is the node being spun"):
        client.call(UR5_JOINTS, q, v, tau, timeout_sec=0.2)  # nobody spins: no timer either
    assert client.pending_count == 0
    spinner = threading.Thread(target=rig.executor.spin, daemon=True)
    spinner.start()
    try:
        result = client.call(UR5_JOINTS, q, v, tau, timeout_sec=10.0)
    finally:
        rig.executor.shutdown()
        spinner.join(timeout=10.0)
    assert not spinner.is_alive()
    assert_forward_dynamics(result, reference, UR5_JOINTS, q, v, tau)


def test_every_output_of_the_server_has_exactly_one_row_in_the_output_table():
    """Adding an output is one Outputs field plus one OUTPUTS row: nothing else to wire."""
    import dataclasses

    from robot_dynamics_ros.ros.dynamics_node import OUTPUTS
    from robot_dynamics_ros.server.dynamics_server import Outputs

    published = {field.name for field in dataclasses.fields(Outputs)} - {
        "joint_names", "residual_names"}
    rows = [row.field for row in OUTPUTS]
    assert sorted(rows) == sorted(published)
    assert len({row.topic for row in OUTPUTS}) == len(OUTPUTS)
    assert all(row.names is None or row.names in {f.name for f in dataclasses.fields(Outputs)}
               for row in OUTPUTS)
