"""``/diagnostics`` reports model, rates, latency, input age, staleness, rejections, saturations.

A real :class:`DynamicsNode` (``diagnostics_period`` 0.2 s to keep the test short) is fed
joint_states in-process while a probe receives its ``diagnostic_msgs/DiagnosticArray``.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.spinning import StartupError

pytestmark = pytest.mark.ros

LOCKED = {"panda_finger_joint1": 0.02}
HEAVY_GRAVITY = [0.0, 0.0, -196.2]  # 20 g: some joints saturate at Q (see below)
Q = np.array([0.1, -0.6, 0.2, -2.0, 0.3, 1.5, 0.4])
PERIOD = 0.2  # s
STALE_TIMEOUT = 0.5  # s


def values_of(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_diagnostics_report_everything_the_issue_lists(ros_context, ros_rig):
    rig = ros_rig(ros_test_utils.dynamics_node(
        ros_context, robot="panda", locked_joints=list(LOCKED),
        locked_positions=list(LOCKED.values()), gravity=HEAVY_GRAVITY,
        stale_timeout=STALE_TIMEOUT, diagnostics_period=PERIOD), "diagnostics_probe")
    node = rig.node
    arrays: list[DiagnosticArray] = []
    rig.probe.create_subscription(DiagnosticArray, "/diagnostics", arrays.append, 100)

    def spin_until(predicate, timeout=10.0, feed=False):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            if feed:
                node.joint_states_callback(good)
            rig.executor.spin_once(timeout_sec=0.01)
        return predicate()

    heavy = RobotDynamics(load_model(robot="panda", locked_joints=LOCKED), HEAVY_GRAVITY)
    saturating = np.abs(heavy.gravity_torques(Q)) > heavy.effort_limits
    assert saturating.any()
    names = list(heavy.joint_names)
    good = JointState(name=names, position=list(Q))
    # Before any input: WARN "no joint_states yet".
    assert spin_until(lambda: arrays)
    first = arrays[-1].status[0]
    assert first.level == DiagnosticStatus.WARN and "no joint_states" in first.message

    bad_nan = JointState(name=names, position=[float("nan")] + list(Q[1:]))
    bad_duplicate = JointState(name=names[:-1] + names[:1], position=list(Q))
    for _ in range(3):
        node.joint_states_callback(bad_nan)
    for _ in range(2):
        node.joint_states_callback(bad_duplicate)
    fed_before = len(arrays)
    # Feed continuously until a report covers a window with input (rate > 0).
    assert spin_until(lambda: len(arrays) > fed_before + 1 and float(
        values_of(arrays[-1].status[0])["input_rate_hz"]) > 0, feed=True)
    status = arrays[-1].status[0]
    values = values_of(status)
    assert status.level == DiagnosticStatus.OK, status.message
    assert values["model"] == "panda" and status.hardware_id == "panda"
    assert values["dof"] == "7"
    assert float(values["input_rate_hz"]) > 0 and float(values["output_rate_hz"]) > 0
    p50, p99 = float(values["compute_latency_p50_us"]), float(
        values["compute_latency_p99_us"])
    assert 0 < p50 <= p99 and np.isfinite(p99)
    assert 0 <= float(values["input_age_s"]) < STALE_TIMEOUT
    assert values["stale"] == "False"
    assert values["rejected.non_finite"] == "3"
    assert values["rejected.duplicate_names"] == "2"
    for name, saturated in zip(names, saturating, strict=True):
        if saturated:
            assert int(values[f"saturated.{name}"]) > 0
        else:
            assert f"saturated.{name}" not in values

    # Input stops: rates fall to 0, age grows, then stale → ERROR.
    assert spin_until(lambda: values_of(arrays[-1].status[0])["stale"] == "True")
    stale = arrays[-1].status[0]
    assert stale.level == DiagnosticStatus.ERROR and "stale" in stale.message
    stale_values = values_of(stale)
    assert float(stale_values["input_age_s"]) > STALE_TIMEOUT
    count = len(arrays)
    assert spin_until(lambda: len(arrays) > count)
    assert float(values_of(arrays[-1].status[0])["input_rate_hz"]) == 0.0
    # Counters are cumulative: rejections are still reported.
    assert values_of(arrays[-1].status[0])["rejected.non_finite"] == "3"


def test_diagnostics_without_a_model_say_why(ros_context, ros_rig):
    # A model parameter that cannot be served does not start the node at all (issue 11 item
    # 8: exit 1 with the reason, test_startup_and_parameter_faults.py) ...
    with pytest.raises(StartupError, match="urdf_path: .*/nonexistent/robot.urdf"):
        ros_test_utils.dynamics_node(ros_context, urdf_path="/nonexistent/robot.urdf")
    # ... a node waiting for robot_description says so, and a refused one says why.
    node = ros_rig(ros_test_utils.dynamics_node(ros_context)).node
    status = node.diagnostics_status()
    assert status.level == DiagnosticStatus.ERROR
    assert "waiting for a robot model" in status.message
    node.transport.robot_description_callback(String(data="<robot name='broken'>"))
    status = node.diagnostics_status()
    assert status.level == DiagnosticStatus.ERROR
    assert "robot_description refused" in status.message and "robot_description" in \
        node.model_error
    assert values_of(status)["dof"] == "0"
