"""Four node behaviours a mutation check found unguarded, each against the independent oracle.

* forward dynamics of a model with a mimic joint answers the follower's acceleration as
  ``multiplier × leader`` (Panda fingers; a random chain with a multiplier ≠ 1);
* ``tip_wrench.timeout`` and ``reference_timeout``: a 0.2 s timeout really expires (the test waits
  0.5 s of real time), and 0 keeps the input for ever;
* the clamp: 20 N·m on the Panda's 12 N·m wrist joint is clamped although every torque is below
  the 87 N·m of the big joints (the clamp's shortcut compares with the *smallest* limit).

A real :class:`DynamicsNode` in a namespace of its own (``ros_namespace``) and a peer node on one
executor, driven with deadlines (``ros_test_utils``). Expected numbers come from the numpy RNEA of
``reference_dynamics`` on the raw URDF, never from the package. Tolerances: torques 1e-9 N·m
(both sides are exact double-precision algorithms; observed differences ~1e-13); accelerations
``1e-12 · cond(M) · (1 + |q̈|)`` as in ``test_reference_rnea``.
"""

from __future__ import annotations

import math
import time

from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import reference_dynamics as rd
import ros_test_utils
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import urdf_factory as uf

from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.forward_dynamics_client import ForwardDynamicsClient

pytestmark = pytest.mark.ros

TORQUE_TOLERANCE = 1e-9  # N·m
FD_TOLERANCE = 1e-12  # times cond(M), relative to 1 + max|q̈|
TIMEOUT = 0.2  # s: the timeout under test
PAST_TIMEOUT = 0.5  # s of real time waited after the last input: 2.5 × the timeout
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
UR5 = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
       "wrist_2_joint", "wrist_3_joint")
PANDA_LOCKED = {"panda_finger_joint1": 0.02}


class Rig:
    """A DynamicsNode with ``parameters`` in ``namespace`` and a peer node there, one executor."""

    def __init__(self, context, namespace: str, **parameters):
        from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

        overrides = [Parameter(name.replace("__", "."), value=value)
                     for name, value in parameters.items()]
        self.node = DynamicsNode(context=context, namespace=namespace,
                                 parameter_overrides=overrides)
        self.peer = rclpy.create_node("peer", namespace=namespace, context=context)
        self.executor = ros_test_utils.executor_with(context, self.node, self.peer)
        self.joint_states = self.peer.create_publisher(JointState, "joint_states", 10)
        self.references = self.peer.create_publisher(JointTrajectory, "robot_dynamics/reference",
                                                     RELIABLE_ALL)
        self.wrenches = self.peer.create_publisher(WrenchStamped, "robot_dynamics/tip_wrench",
                                                   RELIABLE_ALL)
        self.gravity = self.output("robot_dynamics/gravity")
        self.inverse = self.output("robot_dynamics/inverse_dynamics")
        self.spin_until(lambda: all(publisher.get_subscription_count() for publisher in (
            self.joint_states, self.references, self.wrenches)), "discovery of the node")

    def output(self, topic: str) -> list:
        received = ros_test_utils.collect(self.peer, JointState, topic, RELIABLE_ALL)
        self.spin_until(lambda: self.peer.count_publishers(
            f"{self.peer.get_namespace()}/{topic}") > 0, f"a publisher of {topic}")
        return received

    def spin_until(self, predicate, what: str, timeout: float = 10.0):
        return ros_test_utils.spin_until_or_fail(self.executor, predicate, timeout,
                                                 f"timed out after {timeout} s: {what}")

    def spin_for(self, seconds: float) -> None:
        ros_test_utils.spin_until(self.executor, lambda: False, seconds)

    def send_until(self, send, received: list, what: str, accept=lambda message: True):
        """Call ``send()`` every 0.2 s until a new message in ``received`` passes ``accept``."""
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            count = len(received)
            send()
            if ros_test_utils.spin_until(self.executor, lambda count=count: len(received) > count,
                                         0.2):
                self.spin_for(0.05)  # what else this send produced
                if any(accept(message) for message in received[count:]):
                    return received[-1]
        raise AssertionError(f"timed out waiting for {what}")

    def close(self) -> None:
        ros_test_utils.shutdown(self.executor, self.node, self.peer)


@pytest.fixture
def rig(ros_context, ros_namespace):
    made = []

    def make(**parameters) -> Rig:
        made.append(Rig(ros_context, ros_namespace, **parameters))
        return made[-1]

    yield make
    for each in made:
        each.close()


def reference_of(loaded, locked=None) -> rd.ReferenceRobot:
    robot = rd.ReferenceRobot.from_urdf(loaded.urdf_xml, mimic=True, locked_joints=locked)
    return robot


def trajectory(names, q, v, a) -> JointTrajectory:
    point = JointTrajectoryPoint(positions=[float(x) for x in q],
                                 velocities=[float(x) for x in v],
                                 accelerations=[float(x) for x in a])
    return JointTrajectory(joint_names=list(names), points=[point])


def wrench_message(frame: str, wrench) -> WrenchStamped:
    message = WrenchStamped()
    message.header.frame_id = frame
    force, torque = message.wrench.force, message.wrench.torque
    force.x, force.y, force.z, torque.x, torque.y, torque.z = (float(x) for x in wrench)
    return message


def effort(message) -> np.ndarray:
    return np.asarray(message.effort, dtype=float)


def is_close(expected):
    return lambda message: np.allclose(effort(message), expected, rtol=0,
                                       atol=TORQUE_TOLERANCE)


# ------------------------------------------------------------------ mimic follower in FD
def _fd_expected(reference: rd.ReferenceRobot, q, v, tau) -> tuple[np.ndarray, float]:
    accelerations = reference.forward_dynamics(q, v, tau)
    return accelerations, float(np.linalg.cond(reference.mass_matrix(q)))


def _check_mimic_answer(rig, loaded, q, v, tau, rng_points: int = 3):
    """Request FD with the follower's column; compare every column with the oracle."""
    reference = reference_of(loaded)
    (mimic,) = loaded.mimic_joints
    names = [*reference.joint_names, mimic.name]
    leader = reference.joint_names.index(mimic.leader)
    follower_column = np.full((rng_points, 1), 123.0)  # a follower's inputs are ignored
    client = ForwardDynamicsClient(rig.peer, server=f"{rig.node.get_namespace()}/robot_dynamics")
    future = client.call_async(names, np.hstack([q, follower_column]),
                               np.hstack([v, follower_column]),
                               np.hstack([tau, follower_column]), 10.0)
    rig.spin_until(future.done, "the forward dynamics answer", 15.0)
    answer = future.result().accelerations
    for row in range(rng_points):
        expected, cond = _fd_expected(reference, q[row], v[row], tau[row])
        expected = np.append(expected, mimic.multiplier * expected[leader])
        np.testing.assert_allclose(answer[row], expected, rtol=0,
                                   atol=FD_TOLERANCE * cond * (1.0 + np.abs(expected).max()))
    client.destroy()
    return answer, leader


def test_forward_dynamics_answers_the_panda_finger_follower_as_multiplier_times_leader(rig):
    loaded = load_model(robot="panda")
    node_rig = rig(robot="panda", stale_timeout=0.0)
    rng = np.random.default_rng(16)
    q = np.hstack([rng.uniform(-1.0, 1.0, (3, 7)), np.full((3, 1), 0.02)])
    v = np.hstack([rng.uniform(-0.5, 0.5, (3, 7)), np.full((3, 1), 0.05)])
    tau = np.hstack([rng.uniform(-5.0, 5.0, (3, 7)), np.full((3, 1), 10.0)])
    answer, leader = _check_mimic_answer(node_rig, loaded, q, v, tau)
    # The fingers really accelerate (10 N on ~0.03 kg, damped): a 0 for the follower shows.
    assert np.abs(answer[:, leader]).min() > 1.0
    np.testing.assert_array_equal(answer[:, -1], answer[:, leader])  # multiplier 1


def test_forward_dynamics_follower_with_a_multiplier_other_than_one(rig):
    urdf = uf.serial_chain(np.random.default_rng(4), ("revolute", "revolute", "prismatic"),
                           mimic=True)
    loaded = load_model(urdf_xml=urdf)
    (mimic,) = loaded.mimic_joints
    assert abs(abs(mimic.multiplier) - 1.0) > 0.05  # the multiplier is visible in the answer
    node_rig = rig(robot_description=urdf, stale_timeout=0.0)
    rng = np.random.default_rng(17)
    dof = len(reference_of(loaded).joint_names)
    q, v, tau = (rng.uniform(-1.0, 1.0, (3, dof)) for _ in range(3))
    answer, leader = _check_mimic_answer(node_rig, loaded, q, v, 5.0 * tau)
    assert np.abs(answer[:, leader]).min() > 1e-3


# ------------------------------------------------------------------ timeouts
@pytest.mark.parametrize("timeout, expires", [(TIMEOUT, True), (0.0, False)],
                         ids=["0.2s_expires", "0_never"])
def test_tip_wrench_timeout(rig, timeout, expires):
    """Reference mode: τ_ff = ID + J(q)ᵀF while the wrench is fresh, plain ID once it expired."""
    loaded = load_model(robot="ur5")
    reference = reference_of(loaded)
    assert tuple(reference.joint_names) == UR5
    node_rig = rig(robot="ur5", feedforward__state="reference", stale_timeout=0.0,
                   reference_timeout=0.0, tip_wrench__timeout=timeout)
    q, v, a = (np.array([0.2, -1.1, 1.3, -0.7, 1.0, 0.4]), np.zeros(6), np.zeros(6))
    force = (5.0, -3.0, 10.0, 0.2, -0.1, 0.3)  # N, N·m in tool0 axes at the tool0 origin
    without = reference.inverse_dynamics(q, v, a)
    with_wrench = reference.inverse_dynamics(q, v, a, tip_wrench=force, tip_frame="tool0")
    assert np.abs(with_wrench - without).max() > 0.5  # the wrench is visible in the torques
    message = trajectory(UR5, q, v, a)

    def wrench_then_reference():
        node_rig.wrenches.publish(wrench_message("tool0", force))
        node_rig.spin_for(0.02)
        node_rig.references.publish(message)

    node_rig.send_until(wrench_then_reference, node_rig.inverse, "the wrench applied",
                        is_close(with_wrench))
    node_rig.spin_for(PAST_TIMEOUT)  # no new wrench: past a 0.2 s timeout
    answer = node_rig.send_until(lambda: node_rig.references.publish(message),
                                 node_rig.inverse, "τ_ff after the wait")
    np.testing.assert_allclose(effort(answer), without if expires else with_wrench, rtol=0,
                               atol=TORQUE_TOLERANCE)


@pytest.mark.parametrize("timeout, expires", [(TIMEOUT, True), (0.0, False)],
                         ids=["0.2s_expires", "0_never"])
def test_reference_timeout(rig, timeout, expires):
    """Measured mode: joint_states give τ_ff while the reference is fresh, none once expired."""
    reference = reference_of(load_model(robot="ur5"))
    node_rig = rig(robot="ur5", stale_timeout=0.0, reference_timeout=timeout,
                   tip_wrench__timeout=0.0)
    q, v = np.array([0.3, -1.2, 1.1, -0.4, 0.9, 0.2]), np.array([0.1, -0.2, 0.3, 0.0, 0.1, 0.2])
    a = np.array([0.5, -0.4, 0.3, 0.2, -0.1, 0.6])
    expected = reference.inverse_dynamics(q, v, a)
    state = JointState(name=list(UR5), position=[float(x) for x in q],
                       velocity=[float(x) for x in v])
    # The reference's positions and velocities are not used in measured mode: make them wrong.
    message = trajectory(UR5, q + 1.0, v - 1.0, a)

    def reference_then_state():
        node_rig.references.publish(message)
        node_rig.spin_for(0.02)
        node_rig.joint_states.publish(state)

    node_rig.send_until(reference_then_state, node_rig.inverse, "τ_ff from the fresh reference",
                        is_close(expected))
    node_rig.spin_for(PAST_TIMEOUT)  # no new reference: past a 0.2 s timeout
    inverse_count = len(node_rig.inverse)
    answer = node_rig.send_until(lambda: node_rig.joint_states.publish(state), node_rig.gravity,
                                 "gravity after the wait")
    np.testing.assert_allclose(effort(answer), reference.gravity_torques(q), rtol=0,
                               atol=TORQUE_TOLERANCE)  # the joint_states were processed
    node_rig.spin_for(0.3)
    if expires:
        assert len(node_rig.inverse) == inverse_count, "an expired reference drove τ_ff"
    else:
        assert len(node_rig.inverse) > inverse_count
        np.testing.assert_allclose(effort(node_rig.inverse[-1]), expected, rtol=0,
                                   atol=TORQUE_TOLERANCE)


# ------------------------------------------------------------------ clamp: the smallest limit
def test_twenty_newton_metres_on_a_twelve_newton_metre_wrist_joint_are_clamped(rig):
    """τ = [0, 0, 0, 0, 0, +20, −15] N·m (limits 87 ×4, 12 ×3) goes out as [0 … +12, −12].

    The accelerations that make exactly this τ come from the oracle: q̈ = M⁻¹(τ − h) at q̇ = 0.
    Every |τ| is far below 87 N·m, so a shortcut against the largest limit would skip the clamp.
    """
    loaded = load_model(robot="panda", locked_joints=PANDA_LOCKED)
    reference = reference_of(loaded, PANDA_LOCKED)
    names = reference.joint_names
    limits = np.array([loaded.limits[name].effort for name in names])
    np.testing.assert_array_equal(limits, [87.0] * 4 + [12.0] * 3)
    q, v = np.array([0.1, -0.6, 0.2, -2.0, 0.3, 1.5, 0.4]), np.zeros(7)
    wanted = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 20.0, -15.0])
    a = reference.forward_dynamics(q, v, wanted, friction=False)  # q̇ = 0: no friction anyway
    np.testing.assert_allclose(reference.inverse_dynamics(q, v, a), wanted, rtol=0, atol=1e-9)
    node_rig = rig(robot="panda", locked_joints=list(PANDA_LOCKED),
                   locked_positions=list(PANDA_LOCKED.values()), feedforward__state="reference",
                   stale_timeout=0.0)
    answer = node_rig.send_until(lambda: node_rig.references.publish(trajectory(names, q, v, a)),
                                 node_rig.inverse, "τ_ff")
    np.testing.assert_allclose(effort(answer), np.clip(wanted, -limits, limits), rtol=0,
                               atol=TORQUE_TOLERANCE)
    assert effort(answer)[5] == 12.0 and effort(answer)[6] == -12.0  # exactly at the limits

    assert node_rig.node.set_parameters([Parameter("clamp_to_effort_limits",
                                                   value=False)])[0].successful
    answer = node_rig.send_until(lambda: node_rig.references.publish(trajectory(names, q, v, a)),
                                 node_rig.inverse, "τ_ff without the clamp")
    np.testing.assert_allclose(effort(answer), wanted, rtol=0, atol=TORQUE_TOLERANCE)
    assert math.isclose(effort(answer)[5], 20.0, abs_tol=1e-9)
