"""Stale joint_states stop (or zero) the torque outputs; outputs are clamped to effort limits.

A real :class:`DynamicsNode` with a short ``stale_timeout``; its stale timer runs on the
executor the test spins, so staleness is detected by the node itself, not simulated.
"""

from __future__ import annotations

import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

pytestmark = pytest.mark.ros

LOCKED = {"panda_finger_joint1": 0.02}
STALE_TIMEOUT = 0.3  # s
# Node and test evaluate the same RNEA on the same float64 numbers (see test_bad_input).
TORQUE_TOLERANCE = 1e-9


class Harness(ros_test_utils.RosRig):
    """The shared rig with a Panda DynamicsNode (short stale timeout) and its torque outputs."""

    def __init__(self, context, **parameters):
        values = {"robot": "panda", "locked_joints": list(LOCKED),
                  "locked_positions": list(LOCKED.values()), "stale_timeout": STALE_TIMEOUT,
                  # synthetic header stamps (sec = 1, 2, ...), not the node's clock: no age check
                  "stamp_check": False}
        values.update(parameters)
        super().__init__(context, ros_test_utils.dynamics_node(context, **values),
                         "stale_probe")
        self.gravity = self.collect(JointState, "/robot_dynamics/gravity")
        self.inverse = self.collect(JointState, "/robot_dynamics/inverse_dynamics")
        self.command = self.collect(Float64MultiArray, "/robot_dynamics/gravity/command")
        self.sequence = 0

    def collect(self, message_type, topic: str) -> list:
        received = super().collect(message_type, topic, QoSProfile(depth=1000))
        assert self.spin_until(lambda: self.node.count_subscribers(topic) >= 1)
        return received

    def spin_until(self, predicate, timeout: float = 5.0) -> bool:
        return super().spin_until(predicate, timeout, step=0.02)

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, timeout=seconds)

    def feed(self, q: np.ndarray) -> None:
        """One joint_states message with positions ``q`` (rad) and a new stamp."""
        self.sequence += 1
        message = JointState(name=list(self.node.serving_model.joint_names),
                             position=[float(x) for x in q])
        message.header.stamp = Time(sec=self.sequence)
        self.node.joint_states_callback(message)


@pytest.fixture(scope="module")
def core() -> RobotDynamics:
    return RobotDynamics(load_model(robot="panda", locked_joints=LOCKED), (0.0, 0.0, -9.81))


Q = np.array([0.1, -0.6, 0.2, -2.0, 0.3, 1.5, 0.4])


def reference(names, accelerations) -> JointTrajectory:
    zeros = [0.0] * len(names)
    return JointTrajectory(joint_names=list(names), points=[JointTrajectoryPoint(
        positions=list(Q), velocities=zeros, accelerations=[float(a) for a in accelerations])])


def diagnostics_values(node: DynamicsNode) -> tuple[DiagnosticStatus, dict[str, str]]:
    status = node.diagnostics_status()
    return status, {kv.key: kv.value for kv in status.values}


@pytest.mark.parametrize("feedforward", ["measured", "reference"])
def test_stale_stops_outputs_reports_error_and_resumes(ros_rig, core, feedforward):
    harness = ros_rig(rig_type=Harness, **{"feedforward.state": feedforward})
    node = harness.node
    names = node.serving_model.joint_names
    node.reference_callback(reference(names, np.zeros(7)))
    harness.feed(Q)  # measured mode: τ_ff on joint_states with the latest reference
    assert harness.spin_until(lambda: harness.gravity and harness.inverse)
    status, values = diagnostics_values(node)
    assert status.level == DiagnosticStatus.OK and values["stale"] == "False"

    assert harness.spin_until(lambda: node.stale, timeout=STALE_TIMEOUT + 5.0)
    status, values = diagnostics_values(node)
    assert status.level == DiagnosticStatus.ERROR and "stale" in status.message
    assert values["stale"] == "True"
    assert float(values["input_age_s"]) > STALE_TIMEOUT
    published = (len(harness.gravity), len(harness.inverse))
    # While stale a new reference must not drive ~/inverse_dynamics either.
    node.reference_callback(reference(names, np.ones(7)))
    harness.spin_for(2 * STALE_TIMEOUT)
    assert (len(harness.gravity), len(harness.inverse)) == published

    # Rejected joint_states (NaN) and other robots' joint_states are no fresh data.
    nan_message = JointState(name=list(names), position=[float("nan")] * 7)
    node.joint_states_callback(nan_message)
    node.joint_states_callback(JointState(name=["other_robot_joint"], position=[0.0]))
    harness.spin_for(0.1)
    assert node.stale and len(harness.gravity) == published[0]

    harness.feed(Q)
    assert not node.stale
    assert harness.spin_until(lambda: len(harness.gravity) == published[0] + 1)
    np.testing.assert_allclose(harness.gravity[-1].effort, core.gravity_torques(Q),
                               rtol=0, atol=TORQUE_TOLERANCE)
    status, _ = diagnostics_values(node)
    assert status.level == DiagnosticStatus.OK


def test_on_stale_zero_publishes_zeros_exactly_once(ros_rig, core):
    harness = ros_rig(rig_type=Harness, on_stale="zero",
                      command_joints=["panda_joint7", "panda_joint2"])
    node = harness.node
    harness.feed(Q)
    node.reference_callback(reference(node.serving_model.joint_names, np.zeros(7)))
    harness.feed(Q)
    assert harness.spin_until(lambda: len(harness.gravity) == 2 and harness.inverse
                              and len(harness.command) == 2)
    assert np.abs(np.asarray(harness.gravity[-1].effort)).max() > 1.0  # really non-zero
    counts = (len(harness.gravity), len(harness.inverse), len(harness.command))
    assert harness.spin_until(lambda: node.stale, timeout=STALE_TIMEOUT + 5.0)
    harness.spin_for(3 * STALE_TIMEOUT)  # more stale checks must not repeat the zeros
    assert (len(harness.gravity), len(harness.inverse), len(harness.command)) == (
        counts[0] + 1, counts[1] + 1, counts[2] + 1)
    assert list(harness.gravity[-1].effort) == [0.0] * 7
    assert list(harness.inverse[-1].effort) == [0.0] * 7
    assert list(harness.command[-1].data) == [0.0, 0.0]
    harness.feed(Q)
    assert harness.spin_until(lambda: len(harness.gravity) == counts[0] + 2)
    np.testing.assert_allclose(harness.gravity[-1].effort, core.gravity_torques(Q),
                               rtol=0, atol=TORQUE_TOLERANCE)


def test_older_stamps_refused_while_fresh_accepted_after_stale(ros_rig, core):
    """A source restarted with an earlier clock (sim time reset) is not refused forever."""
    harness = ros_rig(rig_type=Harness)
    node = harness.node
    names = list(node.serving_model.joint_names)

    def stamped(sec: int, q: np.ndarray) -> JointState:
        message = JointState(name=names, position=[float(x) for x in q])
        message.header.stamp = Time(sec=sec)
        return message

    node.joint_states_callback(stamped(1000, Q))
    node.joint_states_callback(stamped(10, Q))  # while fresh: out of order, refused
    assert node.rejection_counts == {"stamp_backwards": 1}
    assert harness.spin_until(lambda: node.stale, timeout=STALE_TIMEOUT + 5.0)
    moved = Q + 0.2
    node.joint_states_callback(stamped(10, moved))  # after the silence: a new source
    assert not node.stale
    assert harness.spin_until(lambda: harness.gravity
                              and harness.gravity[-1].header.stamp.sec == 10)
    np.testing.assert_allclose(harness.gravity[-1].effort, core.gravity_torques(moved),
                               rtol=0, atol=TORQUE_TOLERANCE)
    node.joint_states_callback(stamped(5, Q))  # and ordering holds again from there
    assert node.rejection_counts == {"stamp_backwards": 2}


def test_under_a_stream_the_watchdog_runs_twice_per_timeout_and_sees_the_stop_on_time(
        ros_rig):
    """The watchdog's wake-ups: about 2 per ``stale_timeout`` while joint_states flow.

    Each is an executor wake-up (~0.1 ms CPU on the benchmark machine, issue 12); at a fixed
    tenth of the timeout they were 20 per second. Over 1.5 s of a 50 Hz stream (0.3 s
    timeout: planned every 0.15 s) it runs about 10 times, not 50; a wake-up too many per
    0.15 s would be 20. The stop is then seen at its stale moment, not up to a period late:
    within the timeout plus scheduling (1 s for a busy CI machine).
    """
    harness = ros_rig(rig_type=Harness)
    node, ticks = harness.node, []
    tick = node.transport.server.tick
    node.transport.server.tick = lambda now: ticks.append(now) or tick(now)
    harness.feed(Q)
    assert harness.spin_until(lambda: harness.gravity)
    started = time.monotonic()
    while time.monotonic() - started < 1.5:
        harness.feed(Q)
        harness.spin_for(0.02)
    streamed = time.monotonic() - started
    during = [t for t in ticks if started <= t <= started + streamed]
    assert not node.stale
    assert len(during) <= streamed / (STALE_TIMEOUT / 2) + 2, during
    stopped = time.monotonic()
    assert harness.spin_until(lambda: node.stale, timeout=5.0)
    assert time.monotonic() - stopped < STALE_TIMEOUT + 1.0


def test_stale_timeout_zero_disables_the_check(ros_rig):
    harness = ros_rig(rig_type=Harness, stale_timeout=0.0)
    harness.feed(Q)
    assert harness.spin_until(lambda: harness.gravity)
    harness.spin_for(3 * STALE_TIMEOUT)
    assert not harness.node.stale


def test_stale_timeout_changed_at_runtime_retimes_the_watchdog(ros_rig):
    """The watchdog is re-planned when stale_timeout changes.

    With nothing received it runs every stale_timeout / 2: 15 s for 30 s. Lowered to 0.1 s,
    it must run within 0.05 s, not 15 s later, and a stop of joint_states is detected within
    the new timeout (plus scheduling), not the old one.
    """
    harness = ros_rig(rig_type=Harness, stale_timeout=30.0)
    node = harness.node
    timer = node.transport._stale_timer
    assert timer.timer_period_ns == 15_000_000_000
    for value in (30.0, 0.1):
        result = node.set_parameters([Parameter("stale_timeout", value=value)])[0]
        assert result.successful, result.reason
    assert node.transport._stale_timer is timer  # one timer, re-planned
    assert timer.timer_period_ns == 50_000_000
    assert timer.time_until_next_call() <= 50_000_000
    harness.feed(Q)
    assert harness.spin_until(lambda: harness.gravity)
    harness.feed(Q)
    stopped = node.get_clock().now()
    assert harness.spin_until(lambda: node.stale, timeout=5.0)
    detected_after = (node.get_clock().now() - stopped).nanoseconds * 1e-9
    assert detected_after < 0.1 + 0.02 + 1.0, detected_after  # 1 s for a busy CI machine


# ------------------------------------------------------------------ effort limits
# 20 g: the panda's gravity torques at Q exceed the 87 N·m (joints 1-4) / 12 N·m limits.
HEAVY_GRAVITY = [0.0, 0.0, -196.2]


def test_outputs_clamped_to_effort_limits_and_saturations_counted(ros_rig):
    heavy = RobotDynamics(load_model(robot="panda", locked_joints=LOCKED), HEAVY_GRAVITY)
    unclamped = heavy.gravity_torques(Q)
    limits = heavy.effort_limits
    over = np.abs(unclamped) > limits
    assert over.any() and not over.all()  # the test needs both kinds of joint
    harness = ros_rig(rig_type=Harness, gravity=HEAVY_GRAVITY, stale_timeout=0.0)
    node = harness.node
    for _ in range(3):
        harness.feed(Q)
    assert harness.spin_until(lambda: len(harness.gravity) == 3)
    output = np.asarray(harness.gravity[-1].effort)
    # Saturated joints sit exactly at ±limit with the sign of the true torque; the others
    # are untouched.
    np.testing.assert_array_equal(output[over], np.sign(unclamped[over]) * limits[over])
    np.testing.assert_allclose(output[~over], unclamped[~over], rtol=0,
                               atol=TORQUE_TOLERANCE)
    np.testing.assert_array_equal(node.serving_model.saturation_counts, 3 * over)
    _, values = diagnostics_values(node)
    for name, saturated in zip(node.serving_model.joint_names, over, strict=True):
        assert values.get(f"saturated.{name}") == ("3" if saturated else None)

    # Measured-mode inverse dynamics with a huge reference acceleration saturates too.
    node.reference_callback(reference(node.serving_model.joint_names, np.full(7, 1e4)))
    harness.feed(Q)
    assert harness.spin_until(lambda: harness.inverse)
    assert np.all(np.abs(harness.inverse[-1].effort) <= limits)

    result = node.set_parameters([Parameter("clamp_to_effort_limits", value=False)])[0]
    assert result.successful
    harness.feed(Q)
    assert harness.spin_until(lambda: len(harness.gravity) == 5)
    np.testing.assert_allclose(harness.gravity[-1].effort, unclamped, rtol=0,
                               atol=TORQUE_TOLERANCE)
    # Counts survive the parameter change (same model) and stop growing without clamping.
    saturation_total = node.serving_model.saturation_counts.sum()
    harness.feed(Q)
    assert harness.spin_until(lambda: len(harness.gravity) == 6)
    assert node.serving_model.saturation_counts.sum() == saturation_total


def test_an_activation_that_finds_old_joint_states_plans_the_stale_check_at_once(ros_context):
    """An activation plans the stale check again.

    Planned while inactive (a period, 0.15 s here), the check came up to that long after
    an activation that found the joint_states old already (a hostile review): outputs went
    on meanwhile in reference mode. Every transition plans it again: overdue data are
    looked at within the 20 ms floor.
    """
    from rclpy.parameter import Parameter

    from robot_dynamics_ros.ros.lifecycle_dynamics_node import LifecycleDynamicsNode

    node = LifecycleDynamicsNode(context=ros_context, parameter_overrides=[
        Parameter(name, value=value) for name, value in (
            ("robot", "panda"), ("locked_joints", list(LOCKED)),
            ("locked_positions", list(LOCKED.values())), ("stale_timeout", STALE_TIMEOUT),
            ("stamp_check", False), ("forward_dynamics.worker", False))])
    try:
        assert node.trigger_configure().success
        message = JointState(name=list(node.serving_model.joint_names),
                             position=[float(x) for x in Q])
        message.header.stamp = Time(sec=1)
        node.joint_states_callback(message)
        time.sleep(STALE_TIMEOUT + 0.05)  # old by the time of the activation
        node.transport.stale_check_callback()  # inactive: planned a full period away
        timer = node.transport._stale_timer
        assert timer.time_until_next_call() > 100_000_000
        assert node.trigger_activate().success
        assert timer.time_until_next_call() <= 20_000_000
    finally:
        node.destroy_node()
