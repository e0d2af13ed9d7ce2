"""``~/residual``: measured effort − model torque, in-process on a real DynamicsNode.

The node models the Panda (fingers locked) WITHOUT a payload; the "drives" report the torques
of the robot WITH a known payload. The residual must then be exactly the payload's torque
(``identification.payload_regressor``), computed by the core on the same doubles: tolerance
1e-9 N m absolute on torques of ~10 N m (same Pinocchio algorithms, float64 fields round-trip
exactly, so agreement is ~1e-14; any wrong term or joint order is >= 1e-3).
"""

from __future__ import annotations

import time

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.identification import (
    AccelerationFilter,
    payload_parameters,
    payload_regressor,
)
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload

pytestmark = pytest.mark.ros

EXACT = 1e-9
PAYLOAD = Payload(2.0, (0.01, 0.02, 0.08), (0.003, 0.0, 0.0, 0.003, 0.0, 0.002), "panda_hand")
PANDA = {"robot": "panda", "locked_joints": ["panda_finger_joint1"],
         "locked_positions": [0.02], "stale_timeout": 0.0}
Q = np.array([0.1, -0.6, 0.2, -2.0, 0.3, 1.6, 0.7])
V = np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.25, 0.4])
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def cores():
    loaded = load_model(robot="panda", locked_joints={"panda_finger_joint1": 0.02})
    plain, with_payload = RobotDynamics(loaded), RobotDynamics(loaded)
    with_payload.set_payload(PAYLOAD)
    return plain, with_payload


class Rig(ros_test_utils.RosRig):
    """The shared rig: a Panda DynamicsNode and a peer collecting residual and gravity."""

    def __init__(self, context, **parameters):
        # synthetic header stamps (sec = 1, 2, ...), not the node's clock: no age check
        values = {**PANDA, "stamp_check": False, **parameters}
        super().__init__(context, ros_test_utils.dynamics_node(context, **values),
                         "residual_peer")
        self.peer = self.probe
        self.joint_states = self.peer.create_publisher(JointState, "joint_states", 10)
        self.residuals, self.gravity = [], []
        self._subscriptions = [
            self.peer.create_subscription(JointState, "/robot_dynamics/residual",
                                          self.residuals.append, RELIABLE_ALL),
            self.peer.create_subscription(JointState, "/robot_dynamics/gravity",
                                          self.gravity.append, RELIABLE_ALL)]
        self.names = self.node.serving_model.joint_names

    def spin_until(self, predicate, what: str, timeout: float = 10.0):
        self.spin_until_or_fail(predicate, timeout, f"timed out waiting for {what}")

    def matched(self) -> None:
        residual_wanted = len(self._subscriptions) == 2
        self.spin_until(lambda: self.joint_states.get_subscription_count() > 0
                        and all(s.get_publisher_count() > 0 for s in self._subscriptions)
                        and (not residual_wanted
                             or self.node.count_subscribers("/robot_dynamics/residual") > 0),
                        "discovery")

    def send(self, stamp_ns: int, q, v, effort=None, names=None) -> None:
        """Publish one joint_states (best effort: resent until the gravity answer arrives)."""
        message = JointState(name=list(names or self.names), position=list(q),
                             velocity=list(v), effort=[] if effort is None else list(effort))
        message.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        target = len(self.gravity) + 1
        deadline = time.monotonic() + 10.0
        while len(self.gravity) < target:
            self.joint_states.publish(message)
            resend = time.monotonic() + 0.2
            while len(self.gravity) < target and time.monotonic() < resend:
                self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise AssertionError("timed out waiting for the node's gravity output")

    def residual_for(self, stamp_ns: int):
        self.spin_until(lambda: any(_ns(r) == stamp_ns for r in self.residuals),
                        f"a residual stamped {stamp_ns}", timeout=5.0)
        return next(r for r in self.residuals if _ns(r) == stamp_ns)


def _ns(message) -> int:
    return message.header.stamp.sec * 10**9 + message.header.stamp.nanosec


@pytest.fixture
def rig_factory(ros_rig):
    def make(**parameters):
        rig = ros_rig(rig_type=Rig, **parameters)
        rig.matched()
        return rig

    return make


def test_residual_is_the_unmodelled_payload_torque(rig_factory, cores):
    plain, with_payload = cores
    rig = rig_factory()
    measured = with_payload.inverse_dynamics(Q, V, np.zeros(7))  # what the drives report
    rig.send(10**10, Q, V, measured)
    residual = rig.residual_for(10**10)
    assert list(residual.name) == list(plain.joint_names)
    expected = payload_regressor(plain, "panda_hand", Q, V, np.zeros(7)) @ payload_parameters(
        PAYLOAD)
    assert np.abs(expected).max() > 1.0  # a payload the residual must show
    np.testing.assert_allclose(residual.effort, expected, rtol=0, atol=EXACT)
    # Diagnostics: RMS over one sample is |residual| per joint.
    values = {kv.key: kv.value for kv in rig.node.diagnostics_status().values}
    for name, value in zip(plain.joint_names, expected, strict=True):
        assert float(values[f"residual_rms.{name}"]) == pytest.approx(abs(value), abs=1e-6)


def test_no_residual_without_efforts_and_only_for_joints_with_one(rig_factory, cores):
    plain, with_payload = cores
    rig = rig_factory()
    rig.send(10**10, Q, V)  # no efforts at all: gravity answers, no residual
    rig.executor.spin_once(timeout_sec=0.2)
    assert rig.gravity and not rig.residuals
    # Efforts NaN for joints 3 and 5 (a drive that does not report): only the others appear.
    measured = with_payload.inverse_dynamics(Q, V, np.zeros(7))
    partial = measured.copy()
    partial[[2, 4]] = np.nan
    rig.send(2 * 10**10, Q, V, partial)
    residual = rig.residual_for(2 * 10**10)
    keep = [0, 1, 3, 5, 6]
    assert list(residual.name) == [plain.joint_names[i] for i in keep]
    expected = measured - plain.inverse_dynamics(Q, V, np.zeros(7))
    np.testing.assert_allclose(residual.effort, expected[keep], rtol=0, atol=EXACT)


def test_residual_with_filtered_acceleration(rig_factory, cores):
    plain, with_payload = cores
    time_constant = 0.05
    rig = rig_factory(**{"residual.acceleration_filter": True,
                         "residual.filter_time_constant": time_constant})
    # Two samples 10 ms apart; the drives report the torques of the true acceleration.
    v1 = V + np.array([0.01, -0.02, 0.015, 0.03, -0.01, 0.02, 0.005])
    stamps = (10 * 10**9, 10 * 10**9 + 10_000_000)
    reference = AccelerationFilter(7, time_constant)
    for stamp, v in zip(stamps, (V, v1), strict=True):
        estimate = reference.update(stamp * 1e-9, v).copy()
        rig.send(stamp, Q, v, with_payload.inverse_dynamics(Q, v, estimate))
    # Backward difference 1-3 rad/s^2 low-passed by alpha = 0.01 / 0.06: 1/6 of it.
    raw = (v1 - V) / ((stamps[1] - stamps[0]) * 1e-9)
    np.testing.assert_allclose(estimate, raw * 0.01 / (time_constant + 0.01), rtol=1e-9)
    residual = rig.residual_for(stamps[1])
    expected = payload_regressor(plain, "panda_hand", Q, v1, estimate) @ payload_parameters(
        PAYLOAD)
    np.testing.assert_allclose(residual.effort, expected, rtol=0, atol=EXACT)
    # The q̈ term matters: the same residual with q̈ = 0 would differ by far more than EXACT.
    without = payload_regressor(plain, "panda_hand", Q, v1, np.zeros(7)) @ payload_parameters(
        PAYLOAD)
    assert np.abs(np.asarray(residual.effort) - without).max() > 1e-4


def test_residual_published_only_on_demand(ros_rig, cores):
    """publish.residual false and nobody subscribed: nothing is computed or published."""
    plain, with_payload = cores
    rig = ros_rig(rig_type=Rig)
    rig.peer.destroy_subscription(rig._subscriptions[0])
    rig._subscriptions = rig._subscriptions[1:]
    rig.matched()
    rig.send(10**10, Q, V, with_payload.inverse_dynamics(Q, V, np.zeros(7)))
    keys = {kv.key for kv in rig.node.diagnostics_status().values}
    assert not any(key.startswith("residual_rms.") for key in keys)
    assert rig.gravity  # the message was processed
    # publish.residual true: computed without subscribers (RMS shows in diagnostics).
    assert rig.node.set_parameters([Parameter("publish.residual", value=True)])[0].successful
    rig.send(2 * 10**10, Q, V, with_payload.inverse_dynamics(Q, V, np.zeros(7)))
    values = {kv.key: float(kv.value) for kv in rig.node.diagnostics_status().values
              if kv.key.startswith("residual_rms.")}
    expected = payload_regressor(plain, "panda_hand", Q, V, np.zeros(7)) @ \
        payload_parameters(PAYLOAD)
    assert values == {f"residual_rms.{name}": pytest.approx(abs(x), abs=1e-6)
                      for name, x in zip(plain.joint_names, expected, strict=True)}
