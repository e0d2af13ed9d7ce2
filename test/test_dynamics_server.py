"""The serving rules of README "Failure behaviour", one test per row, on the ROS-free server.

Plain pytest: no rclpy, no executor; time is passed in (``now``, s), so staleness, expiry and
ramps are exact. The model is the lecture notes' planar 2R arm with point masses (Example 3,
``urdf_factory.planar_2r_point_masses``), whose ``g(q)`` has a closed form
(``planar_2r_closed_form``). Tolerances:

* ``CLOSED_FORM = 1e-9`` N·m: Pinocchio's RNEA and the printed formula evaluate the same
  expression in float64 on torques below 20 N·m; they differ by rounding (~1e-14) only, while a
  wrong joint order, a missing term or a stale state changes the result by >= 1e-2.
* ``SAME_CORE = 1e-12``: where the server's number is compared with
  :class:`RobotDynamics` on the same doubles, the same algorithm runs on the same inputs; only
  a different summation order could separate them.

Rows that are transport behaviour (the ForwardDynamicsClient timing out on a killed node; the
``guarded`` last resort around rclpy callbacks; the exit status of a node with invalid start-up
parameters) are tested through rclpy in ``test_faults.py``, ``test_property_based.py`` and
``test_model_changes.py``; their ROS-free part (the refusal itself) is tested here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import subprocess
import sys

import numpy as np
import pytest
from server_harness import (
    CLOSED_FORM,
    L1,
    L2,
    M1,
    M2,
    NAMES,
    SAME_CORE,
    URDF,
    Q,
    gravity_of,
    make_server,
)
from urdf_factory import (
    inertial_xml,
    joint_xml,
    link_xml,
    planar_2r_closed_form,
    planar_2r_point_masses,
    robot_xml,
    serial_chain,
    singular_chain,
)

from robot_dynamics_ros.core.dynamics import RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.ros.messages import RequestError, set_joint_columns, trajectory_arrays
from robot_dynamics_ros.server.dynamics_server import (
    ERROR,
    OK,
    WARN,
    Outputs,
    Rejection,
)
from robot_dynamics_ros.server.settings import PARAMETERS, SettingsError, settings_from_values


def feed(server, q, now, stamp_ns=0, names=NAMES, velocities=None, efforts=(), **kwargs):
    velocities = np.zeros(len(q)) if velocities is None else velocities
    return server.on_joint_state(list(names), list(q), list(velocities), list(efforts),
                                 stamp_ns, now, **kwargs)


@dataclass
class Point:
    """A JointTrajectoryPoint stand-in (the conversions read these four fields only)."""

    positions: list = field(default_factory=list)
    velocities: list = field(default_factory=list)
    accelerations: list = field(default_factory=list)
    effort: list = field(default_factory=list)


@dataclass
class Trajectory:
    """A JointTrajectory stand-in."""

    joint_names: list
    points: list


def test_the_serving_core_and_conversions_import_no_rclpy():
    check = ("import sys, robot_dynamics_ros.server.dynamics_server, "
             "robot_dynamics_ros.ros.messages; assert 'rclpy' not in sys.modules")
    assert subprocess.run([sys.executable, "-c", check], timeout=60).returncode == 0


# ------------------------------------------------------------------ joint_states validation
def test_good_joint_states_give_the_closed_form_gravity():
    server, _ = make_server()
    outputs = feed(server, Q, now=1.0)
    assert isinstance(outputs, Outputs) and outputs.joint_names == NAMES
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    assert outputs.inverse_dynamics is None and outputs.coriolis is None  # nothing asked


@pytest.mark.parametrize("bad, reason", [
    (dict(q=[0.1, float("nan")]), "non_finite"),
    (dict(q=[float("inf"), 0.1]), "non_finite"),
    (dict(q=[0.1, 0.2], velocities=[0.0, float("-inf")]), "non_finite"),
    (dict(q=[0.1]), "length_mismatch"),
    (dict(q=[0.1, 0.2], velocities=[0.0]), "length_mismatch"),
    (dict(q=[0.1, 0.2], efforts=[1.0, 2.0, 3.0]), "length_mismatch"),
    (dict(q=[0.1, 0.2], names=("joint1", "joint1")), "duplicate_names"),
    (dict(q=[], names=(), velocities=[]), "empty"),
], ids=["nan_position", "inf_position", "inf_velocity", "position_short", "velocity_short",
        "effort_long", "duplicates", "empty"])
def test_bad_joint_states_refused_whole_state_untouched(bad, reason):
    server, log = make_server()
    feed(server, Q, now=1.0, stamp_ns=10)
    result = feed(server, now=1.1, stamp_ns=20, **bad)
    assert result == Rejection(reason, result.detail)
    assert server.rejection_counts == {reason: 1}
    assert log.containing(f"rejected {reason}", "warning")
    np.testing.assert_array_equal(server.serving.merger.positions, Q)  # untouched
    np.testing.assert_allclose(feed(server, Q, now=1.2, stamp_ns=30).gravity, gravity_of(Q),
                               rtol=0, atol=CLOSED_FORM)


def test_nan_of_another_robots_joint_does_not_refuse_the_message():
    server, _ = make_server()
    outputs = feed(server, [*Q, float("nan")], now=1.0, names=(*NAMES, "other_joint"))
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)


def test_nan_effort_accepted_and_ignored_only_the_residual_uses_efforts():
    server, _ = make_server(publish__residual=True)
    measured = np.array([5.0, float("nan")])
    outputs = feed(server, Q, now=1.0, efforts=measured)
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    assert outputs.residual_names == ["joint1"]
    # At rest (q̇ = 0, q̈ = 0 without the acceleration filter) the model torque is g(q).
    np.testing.assert_allclose(outputs.residual, [5.0 - gravity_of(Q)[0]], rtol=0,
                               atol=CLOSED_FORM)


def test_more_than_max_joint_names_refused_unread():
    server, _ = make_server(max_joint_names=3)
    names = [f"j{i}" for i in range(4)]
    result = feed(server, [float("nan")] * 4, now=1.0, names=names)  # NaNs never looked at
    assert result.reason == "too_many_names" and "4 names" in result.detail


def test_stamp_backwards_refused_until_a_stale_period_resets_the_ordering():
    server, log = make_server(stale_timeout=0.5)
    feed(server, Q, now=1.0, stamp_ns=1000)
    assert feed(server, Q + 0.1, now=1.1, stamp_ns=999).reason == "stamp_backwards"
    assert server.tick(1.2) is None and not server.stale
    server.tick(1.6)  # 0.6 s of silence > 0.5 s
    assert server.stale
    moved = Q + 0.2
    outputs = feed(server, moved, now=2.0, stamp_ns=10)  # a restarted source
    np.testing.assert_allclose(outputs.gravity, gravity_of(moved), rtol=0, atol=CLOSED_FORM)
    assert not server.stale and log.containing("ordering reset", "warning")
    assert feed(server, Q, now=2.1, stamp_ns=5).reason == "stamp_backwards"  # ordered again
    assert server.rejection_counts == {"stamp_backwards": 2}


def test_unknown_names_ignored_model_joints_used_warned_once_per_name():
    server, log = make_server()
    names = ("other_a", "joint2", "joint1", "other_b")
    for now in (1.0, 1.1, 1.2):
        outputs = feed(server, [9.0, Q[1], Q[0], -9.0], now=now, names=names)
        np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    warnings = log.containing("not in the model", "warning")
    assert len(warnings) == 1 and "other_a" in warnings[0] and "other_b" in warnings[0]
    feed(server, [1.0, *Q], now=1.3, names=("other_c", *NAMES))
    assert len(log.containing("not in the model")) == 2  # a new name is warned once more
    assert server.rejection_counts == {}


def test_message_with_only_other_robots_joints_is_not_fresh_data():
    server, _ = make_server(stale_timeout=0.5)
    feed(server, Q, now=1.0)
    assert feed(server, [0.3], now=1.4, names=("other_joint",)) is None
    server.tick(1.6)
    assert server.stale  # 0.6 s since the last message about THIS robot


def test_no_output_until_every_joint_known_missing_names_reported():
    server, _ = make_server()
    result = feed(server, [Q[1]], now=1.0, names=("joint2",))
    assert result.reason == "incomplete" and "joint1" in result.detail
    report = server.diagnostics(1.0)
    assert report.level == WARN and report.message == "waiting for joints: joint1"
    outputs = feed(server, [Q[0]], now=1.1, names=("joint1",))  # merged with joint2's value
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    assert server.rejection_counts == {"incomplete": 1}
    assert server.diagnostics(1.1).level == OK


# ------------------------------------------------------------------ reference, trajectory, wrench
def reference(server, names, q, v, a, now, require_all=False):
    """What the node does with a ~/reference: convert in model order, hand to the server."""
    serving = server.serving
    request = trajectory_arrays(Trajectory(list(names), [Point(list(q), list(v), list(a))]),
                                serving, require_all)
    arrays = request.arrays
    return server.set_reference(serving, arrays["positions"][0], arrays["velocities"][0],
                                arrays["accelerations"][0], request.mask, now)


@pytest.mark.parametrize("names, points, text", [
    (list(NAMES), [], "no points"),
    ([], [Point([])], "no joint_names"),
    (["joint1", "joint1"], [Point([0.0, 0.0])], "duplicate joint_names"),
    (["joint1", "nope"], [Point([0.0, 0.0])], "unknown joint names: nope"),
    (["joint1"], [Point([0.0])], "missing joints: joint2"),
    (list(NAMES), [Point([0.0])], "point 0: 1 positions values for 2 joint names"),
    (list(NAMES), [Point([0.0, 0.0], [0.0, 0.0, 0.0])], "point 0: 3 velocities values"),
    (list(NAMES), [Point([0.0, 0.0]), Point([0.0, float("nan")])],
     "point 1: non-finite positions"),
], ids=["no_points", "no_names", "duplicates", "unknown", "missing", "positions_short",
        "velocities_long", "nan"])
def test_bad_reference_or_trajectory_refused_with_the_reason(names, points, text):
    server, _ = make_server()
    with pytest.raises(RequestError, match=text.replace("(", r"\(")):
        trajectory_arrays(Trajectory(names, points), server.serving, require_all=True)


def test_refused_reference_keeps_the_previous_one_in_use():
    server, _ = make_server(reference_timeout=0.0)
    a = np.array([1.5, -2.0])
    reference(server, NAMES, Q, (0, 0), a, now=1.0)
    with pytest.raises(RequestError):  # refused before it reaches the server
        reference(server, NAMES, Q, (0, 0), (float("nan"), 0.0), now=1.1)
    outputs = feed(server, Q, now=1.2)
    expected = planar_2r_closed_form(M1, M2, L1, L2, Q, (0, 0), a).tau
    np.testing.assert_allclose(outputs.inverse_dynamics, expected, rtol=0, atol=CLOSED_FORM)


def test_reference_expires_after_reference_timeout():
    server, _ = make_server(reference_timeout=0.5)
    reference(server, NAMES, Q, (0, 0), (1.0, 1.0), now=1.0)
    assert feed(server, Q, now=1.5).inverse_dynamics is not None  # 0.5 s old: still used
    assert feed(server, Q, now=1.51).inverse_dynamics is None


def test_trajectory_efforts_are_the_closed_form_torques():
    server, _ = make_server(subtract_gravity=True)
    serving = server.admit("trajectory", 2, 1.0)
    q, v, a = np.array([Q, -Q]), np.array([[0.5, -1.0], [0.2, 0.3]]), np.ones((2, 2))
    torques = server.trajectory_efforts(serving, q, v, a, 1.0)
    for row, (qi, vi, ai) in enumerate(zip(q, v, a, strict=True)):
        terms = planar_2r_closed_form(M1, M2, L1, L2, qi, vi, ai)
        np.testing.assert_allclose(torques[row], terms.tau - terms.g, rtol=0, atol=CLOSED_FORM)


def test_too_long_trajectory_refused():
    server, _ = make_server(forward_dynamics__max_points=3)
    assert server.admit("trajectory", 4, 1.0).reason == "bad_trajectory"
    assert server.rejection_counts == {"bad_trajectory": 1}


def test_tip_wrench_refused_in_unknown_frame_or_non_finite_previous_stays_until_timeout():
    server, _ = make_server(tip_wrench__timeout=1.0, reference_timeout=0.0,
                            feedforward__state="reference")
    core = RobotDynamics(load_model(urdf_xml=URDF))
    wrench = (3.0, 0.0, -4.0, 0.0, 0.5, 0.0)
    assert server.set_tip_wrench("tool", wrench, 1.0) is None
    assert server.set_tip_wrench("no_such_frame", (1.0,) * 6, 1.2).reason == "bad_tip_wrench"
    assert server.set_tip_wrench("tool", (float("nan"),) + (0.0,) * 5, 1.3).reason == \
        "bad_tip_wrench"
    with_wrench = core.inverse_dynamics(Q, np.zeros(2), np.zeros(2), TipWrench("tool", wrench))
    outputs = reference(server, NAMES, Q, (0, 0), (0, 0), now=1.9)
    np.testing.assert_allclose(outputs.inverse_dynamics, with_wrench, rtol=0, atol=SAME_CORE)
    assert np.abs(with_wrench - gravity_of(Q)).max() > 0.5  # the wrench is visible
    outputs = reference(server, NAMES, Q, (0, 0), (0, 0), now=2.1)  # 1.1 s old: expired
    np.testing.assert_allclose(outputs.inverse_dynamics, gravity_of(Q), rtol=0,
                               atol=CLOSED_FORM)
    assert server.rejection_counts == {"bad_tip_wrench": 2}


# ------------------------------------------------------------------ forward dynamics
def test_forward_dynamics_inverts_the_closed_form_inverse_dynamics():
    server, _ = make_server()
    serving = server.admit("forward_dynamics", 1, 1.0)
    v, a = np.array([0.4, -0.3]), np.array([1.0, -2.0])
    tau = planar_2r_closed_form(M1, M2, L1, L2, Q, v, a).tau
    result = server.forward_dynamics(serving, Q[None], v[None], tau[None], 1.0)
    # q̈ = M⁻¹(τ − h): M has condition number ~10 here, so 1e-9 on torques is ~1e-8 on q̈.
    np.testing.assert_allclose(result[0], a, rtol=0, atol=1e-8)


def test_forward_dynamics_refusals_no_model_too_many_points_singular():
    server, _ = make_server(load=False, robot_description="")
    assert server.admit("forward_dynamics", 1, 1.0).reason == "no_model"
    server, _ = make_server(forward_dynamics__max_points=5)
    refused = server.admit("forward_dynamics", 6, 1.0)
    assert "6 points, more than forward_dynamics.max_points = 5" in refused.detail
    server.forward_dynamics_failed("req-1", refused.detail, 1.0)
    assert server.rejection_counts == {"bad_forward_dynamics_request": 1}
    massless, _ = make_server(urdf=singular_chain())
    serving = massless.admit("forward_dynamics", 1, 1.0)
    zeros = np.zeros((1, 2))
    singular = massless.forward_dynamics(serving, zeros, zeros, np.ones((1, 2)), 1.0)
    assert "mass matrix is singular" in singular.detail and "j1" in singular.detail
    # The next request is served normally (by a model that has mass).
    assert isinstance(server.forward_dynamics(server.admit("forward_dynamics", 1, 1.0),
                                              zeros, zeros, zeros, 1.0), np.ndarray)
    values = server.diagnostics(1.0).values
    assert values["forward_dynamics_requests"] == 2 and values["forward_dynamics_errors"] == 1
    # The worker's heartbeat reads the same two counts without building the diagnostics.
    assert server.forward_dynamics_counts == (2, 1)


def test_forward_dynamics_request_fields_checked_missing_effort():
    server, _ = make_server()
    request = Trajectory(list(NAMES), [Point([0.0, 0.0], [], [], [1.0, 1.0]), Point([0.0, 0.0])])
    with pytest.raises(RequestError, match="point 1: 0 effort values for 2 joint names"):
        trajectory_arrays(request, server.serving, True, effort_required=True,
                          fields=("positions", "velocities", "effort"))


def test_request_in_flight_is_answered_wholly_by_the_model_it_started_with():
    server, _ = make_server(robot_description="", load=False)
    assert server.set_robot_description(URDF, 0.5) is None
    serving = server.admit("forward_dynamics", 1, 1.0)
    heavier = planar_2r_point_masses(2 * M1, 2 * M2, L1, L2)
    assert server.set_robot_description(heavier, 1.1) is None  # swapped meanwhile
    assert server.serving is not serving
    tau = gravity_of(Q)  # holds the ORIGINAL arm still
    result = server.forward_dynamics(serving, Q[None], np.zeros((1, 2)), tau[None], 1.2)
    np.testing.assert_allclose(result[0], 0.0, rtol=0, atol=1e-8)


# ------------------------------------------------------------------ gate, gain, lifecycle
def test_inactive_server_merges_but_outputs_nothing_and_refuses_requests():
    server, _ = make_server(active=False)
    assert feed(server, Q, now=1.0) is None
    assert server.serving.merger.complete
    assert "not active" in server.admit("forward_dynamics", 1, 1.0).detail
    assert server.admit("trajectory", 1, 1.0).reason == "bad_trajectory"
    assert server.tick(10.0) is None and not server.stale  # no stale handling while inactive


def test_activation_ramps_every_torque_output_linearly():
    server, _ = make_server(active=False, stale_timeout=0.0)
    server.activate(10.0, ramp=2.0)
    for now, gain in ((10.0, 0.0), (10.5, 0.25), (11.0, 0.5), (12.0, 1.0), (13.0, 1.0)):
        outputs = feed(server, Q, now=now)
        np.testing.assert_allclose(outputs.gravity, gain * gravity_of(Q), rtol=0,
                                   atol=CLOSED_FORM)
    server.deactivate()
    assert feed(server, Q, now=14.0) is None


# ------------------------------------------------------------------ parameters and models
@pytest.mark.parametrize("values, text", [
    ({"payload.mass": -1.0}, "payload.mass"),
    ({"payload.mass": 1.0, "payload.frame": "tool",
      "payload.inertia": [0.01, 0.0, 0.0, 0.01, 0.0, -0.01]}, "positive semi-definite"),
    ({"payload.mass": 1.0, "payload.frame": "tool",
      "payload.inertia": [0.01, 0.0, 0.0, 0.01, 0.0, 0.05]}, "triangle inequality"),
    ({"gravity": [0.0, float("nan"), -9.81]}, "gravity must be finite"),
    ({"gravity": [0.0, -9.81]}, "gravity needs 3 values"),
    ({"payload.inertia": [0.01] * 9}, "payload.inertia needs 6 values"),
    ({"locked_positions": [0.1]}, "locked_positions has 1 values for 0 locked_joints"),
    ({"command_joints": ["joint1", "joint1"]}, "command_joints has duplicates"),
    ({"friction.viscous": [0.1, -0.1]}, "friction.viscous values must be >= 0"),
    ({"torque_offsets": [0.1, float("nan")]}, "torque_offsets must be finite"),
    ({"torque_offsets": [float("inf"), 0.0]}, "torque_offsets must be finite"),
    ({"torque_scales": [1.0, 0.0]}, r"torque_scales values must be > 0, got \[1.0, 0.0\]"),
    ({"torque_scales": [-1.1, 1.0]}, "torque_scales values must be > 0"),
    ({"torque_scales": [1.0, float("nan")]}, "torque_scales must be finite"),
    ({"torque_scales": [float("inf"), 1.0]}, "torque_scales must be finite"),
], ids=["negative_mass", "inertia_not_psd", "triangle", "gravity_nan", "gravity_length",
        "inertia_nine", "locked_lengths", "duplicate_commands", "negative_friction",
        "offset_nan", "offset_inf", "scale_zero", "scale_negative", "scale_nan", "scale_inf"])
def test_bad_parameter_values_refused_by_the_settings(values, text):
    with pytest.raises(SettingsError, match=text):
        settings_from_values({"robot_description": URDF, **values})


@pytest.mark.parametrize("values, text", [
    ({"command_joints": ["joint1", "elbow"]}, "command_joints not in the model: elbow"),
    ({"friction.coulomb": [0.1, 0.2, 0.3]}, "friction.coulomb needs 2 values"),
    ({"payload.mass": 1.0, "payload.frame": "nowhere"}, "payload.frame 'nowhere'"),
    ({"torque_offsets": [0.5]}, "torque_offsets needs 2 values (one per joint: joint1, "
                                "joint2) or none, got 1"),
    ({"torque_scales": [1.1, 0.9, 1.0]}, "torque_scales needs 2 values (one per joint: joint1, "
                                         "joint2) or none, got 3"),
], ids=["command_joint_unknown", "friction_length", "payload_frame", "offsets_length",
        "scales_length"])
def test_parameter_change_that_does_not_fit_the_model_refused_old_state_stays(values, text):
    server, _ = make_server()
    before = server.settings
    serving = server.serving
    reason = server.apply(settings_from_values({"robot_description": URDF, **values}),
                          set(values), 1.0)
    assert text in reason
    assert server.settings is before and server.serving is serving
    np.testing.assert_allclose(feed(server, Q, now=1.1).gravity, gravity_of(Q), rtol=0,
                               atol=CLOSED_FORM)


def test_good_parameter_change_applies_gravity_is_linear_in_g():
    server, _ = make_server()
    settings = settings_from_values({"robot_description": URDF, "gravity": [0.0, 0.0, -1.62]})
    assert server.apply(settings, {"gravity"}, 1.0) is None
    np.testing.assert_allclose(feed(server, Q, now=1.1).gravity, gravity_of(Q) * 1.62 / 9.81,
                               rtol=0, atol=CLOSED_FORM)


OFFSETS = np.array([0.75, -0.25])  # N m


def test_torque_offsets_on_every_model_torque_output_and_off_the_effort_in_fd():
    """``torque_offsets`` (issue 14): the identification model τ = Y·π + τ_f + o, served.

    ``~/gravity`` = g(q) + o (the model's torque at rest), ``~/inverse_dynamics`` and the
    trajectory efforts + o (also with ``subtract_gravity``, which removes g(q) only: a drive's
    own gravity compensation does not supply o), ``~/residual`` = measured − (model + o),
    forward dynamics q̈ = M⁻¹(τ − h − o); set at runtime and back to empty (= 0).
    """
    server, _ = make_server(publish__residual=True, torque_offsets=list(OFFSETS),
                            reference_timeout=0.0)
    v, a = np.array([0.4, -0.3]), np.array([1.0, -2.0])
    terms = planar_2r_closed_form(M1, M2, L1, L2, Q, v, a)
    measured = np.array([3.0, -1.0])
    reference(server, NAMES, Q, v, a, now=1.0)
    outputs = feed(server, Q, now=1.0, velocities=v, efforts=measured)
    np.testing.assert_allclose(outputs.gravity, terms.g + OFFSETS, rtol=0, atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.inverse_dynamics, terms.tau + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)
    at_zero_acceleration = planar_2r_closed_form(M1, M2, L1, L2, Q, v, (0.0, 0.0)).tau
    np.testing.assert_allclose(outputs.residual, measured - at_zero_acceleration - OFFSETS,
                               rtol=0, atol=CLOSED_FORM)
    serving = server.admit("forward_dynamics", 1, 1.0)
    accelerations = server.forward_dynamics(serving, Q[None], v[None],
                                            (terms.tau + OFFSETS)[None], 1.0)
    np.testing.assert_allclose(accelerations[0], a, rtol=0, atol=1e-8)  # as in the FD test
    trajectory = server.trajectory_efforts(serving, Q[None], v[None], a[None], 1.0)
    np.testing.assert_allclose(trajectory[0], terms.tau + OFFSETS, rtol=0, atol=CLOSED_FORM)

    subtracting = settings_from_values({"robot_description": URDF, "publish.residual": True,
                                        "torque_offsets": list(OFFSETS),
                                        "reference_timeout": 0.0, "subtract_gravity": True})
    assert server.apply(subtracting, {"subtract_gravity"}, 2.0) is None
    outputs = feed(server, Q, now=2.0, velocities=v)
    np.testing.assert_allclose(outputs.gravity, terms.g + OFFSETS, rtol=0, atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.inverse_dynamics, terms.tau - terms.g + OFFSETS,
                               rtol=0, atol=CLOSED_FORM)
    trajectory = server.trajectory_efforts(server.admit("trajectory", 1, 2.0), Q[None],
                                           v[None], a[None], 2.0)
    np.testing.assert_allclose(trajectory[0], terms.tau - terms.g + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)

    cleared = settings_from_values({"robot_description": URDF, "publish.residual": True,
                                    "torque_offsets": [], "reference_timeout": 0.0})
    assert server.apply(cleared, {"torque_offsets", "subtract_gravity"}, 3.0) is None
    outputs = feed(server, Q, now=3.0, velocities=v, efforts=measured)
    np.testing.assert_allclose(outputs.gravity, terms.g, rtol=0, atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.inverse_dynamics, terms.tau, rtol=0, atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.residual, measured - at_zero_acceleration, rtol=0,
                               atol=CLOSED_FORM)


SCALES = np.array([1.1, 0.8])  # dimensionless


def test_torque_scales_multiply_every_model_torque_before_the_offsets_fd_inverts_them():
    """``torque_scales`` (issue 14): the served model is s ⊙ τ + o, the identification's.

    ``~/gravity`` = s ⊙ g + o, ``~/inverse_dynamics`` and the trajectory efforts s ⊙ τ + o
    (with ``subtract_gravity`` minus the rigid body's g(q), unscaled, as on the offsets' test),
    ``~/residual`` = measured − (s ⊙ τ(q̈ = 0) + o), forward dynamics q̈ = M⁻¹((τ − o)/s − h).
    Set at runtime back to empty (= all 1); refusals are the settings tests above.
    """
    values = {"robot_description": URDF, "publish.residual": True, "reference_timeout": 0.0,
              "torque_offsets": list(OFFSETS), "torque_scales": list(SCALES)}
    server, _ = make_server(**{name.replace(".", "__"): value for name, value in values.items()
                               if name != "robot_description"})
    v, a = np.array([0.4, -0.3]), np.array([1.0, -2.0])
    terms = planar_2r_closed_form(M1, M2, L1, L2, Q, v, a)
    measured = np.array([3.0, -1.0])
    reference(server, NAMES, Q, v, a, now=1.0)
    outputs = feed(server, Q, now=1.0, velocities=v, efforts=measured)
    np.testing.assert_allclose(outputs.gravity, SCALES * terms.g + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.inverse_dynamics, SCALES * terms.tau + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)
    at_zero_acceleration = planar_2r_closed_form(M1, M2, L1, L2, Q, v, (0.0, 0.0)).tau
    np.testing.assert_allclose(outputs.residual,
                               measured - (SCALES * at_zero_acceleration + OFFSETS), rtol=0,
                               atol=CLOSED_FORM)
    serving = server.admit("forward_dynamics", 1, 1.0)
    accelerations = server.forward_dynamics(serving, Q[None], v[None],
                                            (SCALES * terms.tau + OFFSETS)[None], 1.0)
    np.testing.assert_allclose(accelerations[0], a, rtol=0, atol=1e-8)  # as in the FD test
    trajectory = server.trajectory_efforts(serving, Q[None], v[None], a[None], 1.0)
    np.testing.assert_allclose(trajectory[0], SCALES * terms.tau + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)

    subtracting = settings_from_values({**values, "subtract_gravity": True})
    assert server.apply(subtracting, {"subtract_gravity"}, 2.0) is None
    outputs = feed(server, Q, now=2.0, velocities=v)
    np.testing.assert_allclose(outputs.gravity, SCALES * terms.g + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.inverse_dynamics, SCALES * terms.tau + OFFSETS - terms.g,
                               rtol=0, atol=CLOSED_FORM)
    trajectory = server.trajectory_efforts(server.admit("trajectory", 1, 2.0), Q[None],
                                           v[None], a[None], 2.0)
    np.testing.assert_allclose(trajectory[0], SCALES * terms.tau + OFFSETS - terms.g, rtol=0,
                               atol=CLOSED_FORM)

    cleared = settings_from_values({**values, "torque_scales": []})
    assert server.apply(cleared, {"torque_scales", "subtract_gravity"}, 3.0) is None
    outputs = feed(server, Q, now=3.0, velocities=v, efforts=measured)
    np.testing.assert_allclose(outputs.gravity, terms.g + OFFSETS, rtol=0, atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.inverse_dynamics, terms.tau + OFFSETS, rtol=0,
                               atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.residual, measured - at_zero_acceleration - OFFSETS,
                               rtol=0, atol=CLOSED_FORM)


def test_malformed_description_refused_old_model_keeps_serving():
    server, log = make_server(load=False, robot_description="")
    assert server.set_robot_description(URDF, 1.0) is None
    serving = server.serving
    for broken in ("<robot name='x'><link name='a'>", ""):
        assert server.set_robot_description(broken, 1.1) is not None
        assert server.serving is serving
    assert len(log.containing("robot_description refused (the previous model keeps "
                              "serving)", "error")) == 2
    assert "robot_description refused" in server.model_error


def test_description_refused_for_the_parameters_is_retried_when_they_are_fixed():
    server, log = make_server(load=False, robot_description="", locked_joints=["no_such"])
    assert server.set_robot_description(URDF, 1.0) is not None
    assert server.serving is None and log.containing("no model yet", "error")
    fixed = settings_from_values({"locked_joints": ["joint2"]})
    assert server.apply(fixed, {"locked_joints"}, 2.0) is None
    assert server.serving is not None and server.serving.joint_names == ("joint1",)


def test_a_refused_description_is_retried_when_fixed_also_while_another_model_serves():
    """Serving model A; the description of B refused for the parameters; the fix serves B.

    docs/failure-behaviour.md promises it; it held only while nothing served (found by a
    hostile review: the node served the robot before until restarted, as
    robot_state_publisher latches the description once). A parameter change that does not
    fix it still applies, to the model that serves.
    """
    server, log = make_server(load=False, robot_description="",
                              torque_offsets=[0.0, 0.0])  # fits the 2R, not the 3R chain
    assert server.set_robot_description(URDF, 1.0) is None
    assert server.serving.joint_names == NAMES
    chain = serial_chain(np.random.default_rng(4), ("revolute",) * 3)
    assert "torque_offsets" in server.set_robot_description(chain, 2.0)
    assert server.serving.joint_names == NAMES  # the previous model keeps serving
    unrelated = settings_from_values({"torque_offsets": [0.0, 0.0], "stale_timeout": 0.7})
    assert server.apply(unrelated, {"stale_timeout"}, 2.5) is None
    assert server.serving.joint_names == NAMES and server.settings.stale_timeout == 0.7
    fixed = settings_from_values({"torque_offsets": [], "stale_timeout": 0.7})
    assert server.apply(fixed, {"torque_offsets"}, 3.0) is None
    assert len(server.serving.joint_names) == 3
    assert log.containing("the robot_description refused before is served now", "info")
    again = settings_from_values({"torque_offsets": [0.1, 0.0, 0.0], "stale_timeout": 0.7})
    assert server.apply(again, {"torque_offsets"}, 4.0) is None  # served: no retry any more
    assert len(server.serving.joint_names) == 3


def test_while_a_refused_description_waits_other_changes_apply():
    """No model: the stored description is still refused; stale_timeout is not about it."""
    server, _ = make_server(load=False, robot_description="", locked_joints=["no_such"])
    assert server.set_robot_description(URDF, 1.0) is not None
    change = settings_from_values({"locked_joints": ["no_such"], "stale_timeout": 0.7})
    assert server.apply(change, {"stale_timeout"}, 2.0) is None
    assert server.serving is None and server.settings.stale_timeout == 0.7
    assert "robot_description refused" in server.model_error


def test_an_unconfigured_server_does_not_judge_changes_by_the_stored_description():
    """A lifecycle node's stored URDF (2 joints) is not the model it will be configured with."""
    server, _ = make_server(load=False, robot_description="")
    server.loading = False  # unconfigured
    assert server.set_robot_description(URDF, 1.0) is None
    six = settings_from_values({"torque_offsets": [0.0] * 6})
    assert server.apply(six, {"torque_offsets"}, 2.0) is None
    assert server.serving is None


def test_invalid_start_up_value_has_no_silent_default():
    with pytest.raises(SettingsError, match="on_stale must be one of stop, zero"):
        settings_from_values({"on_stale": "ignore"})


def test_new_model_drops_the_stored_reference_and_tip_wrench():
    server, log = make_server(robot_description="", load=False, reference_timeout=0.0,
                              tip_wrench__timeout=0.0)
    server.set_robot_description(URDF, 0.0)
    reference(server, NAMES, Q, (0, 0), (1.0, 1.0), now=1.0)
    server.set_tip_wrench("tool", (1.0,) * 6, 1.0)
    server.set_robot_description(planar_2r_point_masses(M1, M2, L1, 2 * L2), 2.0)
    assert log.containing("stored ~/reference and ~/tip_wrench are dropped", "warning")
    assert feed(server, Q, now=2.1).inverse_dynamics is None


def test_payload_change_ramps_linearly_between_the_two_models():
    server, _ = make_server(payload__transition_time=2.0, payload__frame="tool")
    payload = Payload(mass=1.5, com=(0.0, 0.0, 0.0), frame="tool")
    settings = settings_from_values({"robot_description": URDF, "payload.mass": 1.5,
                                     "payload.frame": "tool", "payload.transition_time": 2.0})
    assert server.apply(settings, {"payload.mass"}, 10.0) is None
    after = RobotDynamics(load_model(urdf_xml=URDF))
    after.set_payload(payload)
    g_before, g_after = gravity_of(Q), after.gravity_torques(Q)
    # g is linear in the payload's mass: at α = (t − t0) / T the blend is exact.
    for now, alpha in ((10.0, 0.0), (10.5, 0.25), (11.0, 0.5), (12.0, 1.0), (15.0, 1.0)):
        np.testing.assert_allclose(feed(server, Q, now=now).gravity,
                                   g_before + alpha * (g_after - g_before), rtol=0,
                                   atol=CLOSED_FORM)


# ------------------------------------------------------------------ limits, finiteness
def limited_arm(joint1_limit: float, joint2_limit: float) -> str:
    """The 2R arm with these effort limits (N·m) instead of 1000 N·m."""
    head, middle, tail = URDF.split('effort="1000.0"')
    return f'{head}effort="{joint1_limit}"{middle}effort="{joint2_limit}"{tail}'


def test_torques_clamped_to_each_joints_limit_and_saturations_counted():
    # joint2's g (7.2 N·m at Q) is under joint1's limit but above its own 2 N·m: the shortcut
    # "max |τ| within the limit" must compare with the SMALLEST limit, or joint2 goes out.
    server, _ = make_server(urdf=limited_arm(1000.0, 2.0), command_joints=["joint2"])
    g = gravity_of(Q)
    assert abs(g[1]) > 2.0 and abs(g[0]) < 1000.0
    for now in (1.0, 1.1):
        outputs = feed(server, Q, now=now)
    np.testing.assert_allclose(outputs.gravity, [g[0], np.sign(g[1]) * 2.0], rtol=0,
                               atol=CLOSED_FORM)
    np.testing.assert_array_equal(outputs.gravity_command, [np.sign(g[1]) * 2.0])
    np.testing.assert_array_equal(server.serving.saturation_counts, [0, 2])
    assert server.diagnostics(1.1).values["saturated.joint2"] == 2
    unclamped = settings_from_values({"robot_description": limited_arm(1000.0, 2.0),
                                      "clamp_to_effort_limits": False})
    assert server.apply(unclamped, {"clamp_to_effort_limits"}, 1.2) is None
    np.testing.assert_allclose(feed(server, Q, now=1.3).gravity, g, rtol=0, atol=CLOSED_FORM)


def test_non_finite_computed_torque_not_published():
    server, log = make_server(reference_timeout=0.0)
    reference(server, NAMES, Q, (0, 0), (0.0, 0.0), now=1.0)
    huge = np.array([1e200, 1e200])  # finite input, but c(q, q̇) ∝ q̇² overflows
    outputs = feed(server, Q, now=1.1, velocities=huge)
    assert outputs.inverse_dynamics is None
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    assert server.rejection_counts == {"non_finite_output": 1}
    assert log.containing("inverse dynamics torques were not finite")


# ------------------------------------------------------------------ staleness
@pytest.mark.parametrize("on_stale", ["stop", "zero"])
def test_stale_stops_or_zeros_once_reports_error_and_resumes(on_stale):
    server, log = make_server(stale_timeout=0.5, on_stale=on_stale, command_joints=["joint2"],
                              reference_timeout=0.0)
    reference(server, NAMES, Q, (0, 0), (0.0, 0.0), now=1.0)
    feed(server, Q, now=1.0)
    assert server.tick(1.5) is None and not server.stale  # exactly 0.5 s: not yet
    zeros = server.tick(1.6)
    assert server.stale
    if on_stale == "zero":
        for name in ("gravity", "inverse_dynamics"):
            np.testing.assert_array_equal(getattr(zeros, name), [0.0, 0.0])
            np.testing.assert_array_equal(getattr(zeros, name + "_command"), [0.0])
    else:
        assert zeros is None
    assert server.tick(1.7) is None and server.tick(5.0) is None  # only once
    report = server.diagnostics(2.0)
    assert report.level == ERROR and "stale" in report.message
    assert report.values["stale"] is True and report.values["input_age_s"] == 1.0
    assert log.containing("joint_states stale", "error")
    # While stale a reference in reference mode would not publish either; fresh data resumes.
    outputs = feed(server, Q, now=2.0)
    assert not server.stale and log.containing("fresh again", "info")
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    assert server.diagnostics(2.0).level == OK


def test_refused_joint_states_are_no_fresh_data():
    server, _ = make_server(stale_timeout=0.5)
    feed(server, Q, now=1.0)
    feed(server, [float("nan"), 0.0], now=1.4)
    server.tick(1.6)
    assert server.stale


def test_stale_timeout_zero_disables_the_check():
    server, _ = make_server(stale_timeout=0.0)
    feed(server, Q, now=1.0)
    assert server.tick(1000.0) is None and not server.stale


def test_no_model_yet_joint_states_refused_with_the_reason():
    server, _ = make_server(load=False, robot_description="")
    assert feed(server, Q, now=1.0).reason == "no_model"
    report = server.diagnostics(1.0)
    assert report.level == ERROR and report.values["dof"] == 0


def test_rejections_counted_every_time_logged_once_per_second():
    server, log = make_server()
    for index in range(200):  # 200 bad messages over 1.99 s
        feed(server, [float("nan"), 0.0], now=1.0 + index * 0.01)
    assert server.rejection_counts == {"non_finite": 200}
    lines = log.containing("rejected non_finite")
    assert len(lines) == 2  # at t = 1.0 and t = 2.0 (period 1 s)
    assert "(99 more since the last report)" in lines[1]


def test_settings_have_one_field_per_parameter_with_its_default():
    """The table is the single source: every spec is a Settings field, defaults converted."""
    settings = settings_from_values({})
    for spec in PARAMETERS:
        value = getattr(settings, spec.field)
        expected = tuple(spec.default) if isinstance(spec.default, list) else spec.default
        assert value == expected and type(value) is type(expected), spec.name
    assert settings.locked == {} and settings.payload is None and not settings.has_model_source


# ---- mutation-check additions ----------------------------------------------------------------
# Rules scripts/mutate.py mutates that no fast test above pinned down on its own.
FOLLOWER_MULTIPLIER = -1.5  # written into the URDF below: the expected ratio q̈_f / q̈_leader


def mimic_arm() -> str:
    """Chain lead (revolute) → follow (mimics lead × −1.5 + 0.25) → slide (prismatic)."""
    inertial = inertial_xml(1.0, (0.1, 0.0, 0.0), inertia=(0.01, 0.0, 0.0, 0.01, 0.0, 0.01))
    return robot_xml("mimic_arm", [
        link_xml("base_link"),
        joint_xml("lead", "revolute", "base_link", "l1", axis=(0.0, 1.0, 0.0)),
        link_xml("l1", inertial),
        joint_xml("follow", "continuous", "l1", "l2", xyz=(0.3, 0.0, 0.0),
                  axis=(0.0, 1.0, 0.0), mimic=("lead", FOLLOWER_MULTIPLIER, 0.25)),
        link_xml("l2", inertial),
        joint_xml("slide", "prismatic", "l2", "l3", xyz=(0.3, 0.0, 0.0)),
        link_xml("l3", inertial),
    ])


def test_forward_dynamics_answer_gives_a_mimic_follower_multiplier_times_leader():
    # What the node does with a ~/forward_dynamics request that names the follower too: the
    # follower's column is q̈_f = k·q̈_leader (k from the URDF), the others the server's answer.
    server, _ = make_server(urdf=mimic_arm())
    assert server.serving.joint_names == ("lead", "slide")
    names = ["follow", "slide", "lead"]  # the follower first, the model joints reordered
    points = [Point([0.0, 0.1, 0.3], [0.0, 0.2, -0.4], [], [0.0, 1.0, 2.0]),
              Point([0.0, -0.1, -0.6], [0.0, 0.0, 0.5], [], [0.0, -3.0, 0.5])]
    message = Trajectory(names, points)
    fields = ("positions", "velocities", "effort")
    serving = server.admit("forward_dynamics", len(points), 1.0)
    request = trajectory_arrays(message, serving, True, effort_required=True, fields=fields)
    accelerations = server.forward_dynamics(serving, *(request.arrays[f] for f in fields), 1.0)
    set_joint_columns(message, "accelerations", accelerations, request, serving)
    answer = np.array([list(point.accelerations) for point in message.points])
    np.testing.assert_array_equal(answer[:, [2, 1]], accelerations)  # lead, slide
    assert np.abs(answer[:, 2]).min() > 0.1  # the leader accelerates: a 0 would show
    # k·q̈ is one float multiplication in the code and here: equal to rounding (1 ulp).
    np.testing.assert_allclose(answer[:, 0], FOLLOWER_MULTIPLIER * answer[:, 2], rtol=1e-15,
                               atol=0)


def test_command_outputs_follow_the_command_joints_order():
    server, _ = make_server(command_joints=["joint2", "joint1"])
    outputs = feed(server, Q, now=1.0)
    np.testing.assert_allclose(outputs.gravity, gravity_of(Q), rtol=0, atol=CLOSED_FORM)
    np.testing.assert_allclose(outputs.gravity_command, gravity_of(Q)[::-1], rtol=0,
                               atol=CLOSED_FORM)


def test_negative_torque_beyond_the_limit_is_clamped_to_minus_the_limit():
    server, _ = make_server(urdf=limited_arm(1000.0, 2.0))
    q = np.array([2.0, 1.0])  # q1 + q2 = 3 rad: link 2 hangs the other way
    g = gravity_of(q)
    assert g[1] < -2.0 and abs(g[0]) < 1000.0
    np.testing.assert_allclose(feed(server, q, now=1.0).gravity, [g[0], -2.0], rtol=0,
                               atol=CLOSED_FORM)


@pytest.mark.parametrize("cpus, expected", [({0}, 1), (None, None)])
def test_forward_dynamics_threads_zero_leaves_a_cpu_to_the_stream(cpus, expected):
    """``forward_dynamics.threads: 0`` (the default) uses the usable CPUs less one, at least 1.

    Run in a child process whose CPU affinity is set first: on one CPU it is 1 (not 0); with
    every CPU of this machine it is one less than their number (1 on the 2-core CI machine).
    A positive value is used as it is.
    """
    script = ("import os, sys\n"
              f"cpus = {cpus!r}\n"
              "if cpus is not None: os.sched_setaffinity(0, cpus)\n"
              "from robot_dynamics_ros.server.dynamics_server import batch_threads\n"
              "print(batch_threads(0), batch_threads(3), len(os.sched_getaffinity(0)))\n")
    output = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            check=True, timeout=60).stdout.split()
    automatic, explicit, usable = (int(value) for value in output[-3:])
    assert explicit == 3
    assert automatic == (expected if expected is not None else max(1, usable - 1))
    assert 1 <= automatic < max(usable, 2)
