"""Torque scales ``s`` (issue 14): the identification's per-joint scale, in the core.

The payload identification fits ``τ_meas = s ⊙ (τ_model + Y·π) + o`` (``core/identification``).
``RobotDynamics.set_torque_scales`` serves it through the one effort seam
``efforts_of_joint_torques`` (``s ⊙ τ + o``) and its inverse ``joint_torques_of_efforts``
(``(τ − o) / s``), so every model torque carries it and forward dynamics undoes it. Plain
pytest, no ROS.

Tolerances:

* ``ULPS = 4`` units in the last place of ``|s ⊙ τ| + |o|`` for ``τ_scaled = s ⊙ τ + o``: the
  scaled and the plain model run the same RNEA, friction and folding on the same doubles, so
  their ``τ`` before the seam are the same numbers; the seam adds one product and one sum, each
  rounded once (≤ ε/2 relative each), which the comparison's own ``s * τ + o`` repeats. 4 ulps
  leaves room for a different evaluation order (e.g. a fused multiply-add) and nothing for a
  missing, doubled or misplaced scale (≥ 1e-2 relative here).
* Forward dynamics: ``test_dynamics_identities._fd_tolerance`` (backward-stable ID and FD,
  amplified by cond(M)), as for the offsets.
* ``EXACT_FIT``: noise-free efforts of a "true" robot with known scales, offsets and payload;
  the exact (Gauss–Newton) fit reproduces them to the solver's rounding, ~1e-9 relative on a
  design matrix of condition ~1e2, so 1e-6 is far below the first-order model's bias (the mass
  off by ~0.1 kg, the scales by ~0.03-0.15 on this data).
"""

import math

import numpy as np
import pytest
from test_dynamics_identities import _fd_tolerance
from test_torque_offsets import CASES, _loaded, _states

from robot_dynamics_ros.core.base_motion import BaseMotion, MovingBaseDynamics
from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, TipWrench
from robot_dynamics_ros.core.identification import IdentificationOptions, identify_payload
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.core.recording import JointRecording
from robot_dynamics_ros.tools import cli

ULPS = 4
EXACT_FIT = 1e-6


def _pair(case, friction=True, offsets=True):
    """(plain model, the same with scales (and offsets), scales, offsets); friction on both."""
    loaded = _loaded(case)
    plain, scaled = RobotDynamics(loaded), RobotDynamics(loaded)
    rng = np.random.default_rng(11)
    scales = rng.uniform(0.9, 1.1, plain.dof)
    torque_offsets = rng.uniform(-2.0, 2.0, plain.dof) if offsets else np.zeros(plain.dof)
    if friction:
        for dyn in (plain, scaled):
            for name in loaded.model.names[1:]:
                dyn.set_friction(name, viscous=0.3, coulomb=0.4)
    scaled.set_torque_scales(scales)
    scaled.set_torque_offsets(torque_offsets)
    return plain, scaled, scales, torque_offsets


def _assert_within_ulps(actual, torques, scales, offsets):
    expected = scales * torques + offsets
    tolerance = ULPS * np.finfo(float).eps * (np.abs(scales * torques) + np.abs(offsets))
    assert (np.abs(actual - expected) <= tolerance).all(), np.abs(actual - expected).max()


@pytest.mark.parametrize('offsets', [False, True])
@pytest.mark.parametrize('case', CASES)
def test_inverse_dynamics_is_s_times_the_joint_torque_plus_o_single_and_batch(case, offsets):
    plain, scaled, scales, torque_offsets = _pair(case, offsets=offsets)
    q, v, a = _states(plain, 5, seed=1)
    wrench = TipWrench(plain.frame_names()[-1], (1.0, -2.0, 3.0, 0.1, 0.2, -0.3))
    _assert_within_ulps(scaled.inverse_dynamics_batch(q, v, a),
                        plain.inverse_dynamics_batch(q, v, a), scales, torque_offsets)
    for k in range(5):
        for tip in (None, wrench):  # the tip wrench's Jᵀ F is scaled with the rest
            _assert_within_ulps(scaled.inverse_dynamics(q[k], v[k], a[k], tip),
                                plain.inverse_dynamics(q[k], v[k], a[k], tip), scales,
                                torque_offsets)


@pytest.mark.parametrize('case', CASES)
def test_forward_dynamics_inverts_the_scale_fd_of_id_is_the_acceleration(case):
    plain, scaled, scales, torque_offsets = _pair(case)
    q, v, a = _states(plain, 4, seed=2)
    efforts = scaled.inverse_dynamics_batch(q, v, a)
    batch = scaled.forward_dynamics_batch(q, v, efforts)
    for k in range(4):
        mass = scaled.mass_matrix(q[k])
        tolerance = _fd_tolerance(mass, efforts[k], a[k])
        assert tolerance < 1e-6
        np.testing.assert_allclose(batch[k], a[k], rtol=0, atol=tolerance)
        np.testing.assert_allclose(scaled.forward_dynamics(q[k], v[k], efforts[k]), a[k],
                                   rtol=0, atol=tolerance)
        # q̈ = M⁻¹((τ − o)/s − h − τ_f): the plain model given the joint torque (τ − o)/s
        joint_torques = (efforts[k] - torque_offsets) / scales
        np.testing.assert_allclose(plain.forward_dynamics(q[k], v[k], joint_torques), a[k],
                                   rtol=0, atol=tolerance)
        # and the scale is felt: the plain model given the effort accelerates otherwise
        assert np.abs(plain.forward_dynamics(q[k], v[k], efforts[k]) - a[k]).max() > 1e3 * (
            tolerance)


@pytest.mark.parametrize('case', CASES)
def test_holding_torques_are_s_times_gravity_plus_o_and_inverse_dynamics_at_rest(case):
    plain, scaled, scales, torque_offsets = _pair(case)
    rest = np.zeros(plain.dof)
    for point in _states(plain, 3, seed=3)[0]:
        gravity = plain.gravity_torques(point)
        np.testing.assert_array_equal(scaled.gravity_torques(point), gravity)  # the term: g(q)
        _assert_within_ulps(scaled.holding_torques(point), gravity, scales, torque_offsets)
        np.testing.assert_allclose(scaled.inverse_dynamics(point, rest, rest),
                                   scaled.holding_torques(point), rtol=0,
                                   atol=ULPS * np.finfo(float).eps
                                   * (1.0 + np.abs(scaled.holding_torques(point)).max()))


def test_the_seam_and_its_inverse_undo_each_other():
    _, scaled, scales, torque_offsets = _pair('ur5')
    torques = np.random.default_rng(3).uniform(-100.0, 100.0, (4, scaled.dof))
    efforts = scaled.efforts_of_joint_torques(torques)
    _assert_within_ulps(efforts, torques, scales, torque_offsets)
    back = scaled.joint_torques_of_efforts(efforts)
    np.testing.assert_allclose(back, torques, rtol=0, atol=ULPS * np.finfo(float).eps * 200.0)


def test_unit_or_empty_scales_leave_every_output_bitwise_unchanged():
    loaded = _loaded('panda_mimic')
    plain, scaled = RobotDynamics(loaded), RobotDynamics(loaded)
    q, v, a = _states(plain, 3, seed=5)
    for values in ([], np.ones(plain.dof)):
        scaled.set_torque_scales(values)
        assert scaled.torque_scales.tolist() == [1.0] * plain.dof
        np.testing.assert_array_equal(scaled.inverse_dynamics_batch(q, v, a),
                                      plain.inverse_dynamics_batch(q, v, a))
        np.testing.assert_array_equal(scaled.inverse_dynamics(q[0], v[0], a[0]),
                                      plain.inverse_dynamics(q[0], v[0], a[0]))
        np.testing.assert_array_equal(scaled.forward_dynamics(q[0], v[0], a[0]),
                                      plain.forward_dynamics(q[0], v[0], a[0]))
        np.testing.assert_array_equal(scaled.forward_dynamics_batch(q, v, a),
                                      plain.forward_dynamics_batch(q, v, a))
        np.testing.assert_array_equal(scaled.holding_torques(q[0]), plain.gravity_torques(q[0]))


@pytest.mark.parametrize('values, text', [
    ([1.0, 1.1], 'torque scales must have 6 values'),
    ([1.0, 0.0, 1.0, 1.0, 1.0, 1.0], 'torque scales must be > 0'),
    ([1.0, -0.9, 1.0, 1.0, 1.0, 1.0], 'torque scales must be > 0'),
    ([1.0, math.nan, 1.0, 1.0, 1.0, 1.0], 'torque scales must be finite'),
    ([1.0, math.inf, 1.0, 1.0, 1.0, 1.0], 'torque scales must be finite'),
], ids=['length', 'zero', 'negative', 'nan', 'inf'])
def test_bad_scales_refused_the_previous_ones_stay(values, text):
    dynamics = RobotDynamics(load_model(robot='ur5'))
    dynamics.set_torque_scales([0.9, 1.0, 1.1, 1.2, 0.8, 1.05])
    with pytest.raises(DynamicsError, match=text):
        dynamics.set_torque_scales(values)
    assert dynamics.torque_scales.tolist() == [0.9, 1.0, 1.1, 1.2, 0.8, 1.05]
    with pytest.raises(ValueError):
        dynamics.torque_scales[0] = 1.0  # read-only: only the setter changes them


@pytest.mark.parametrize('case', ['panda_mimic', 'ur5'])
def test_moving_base_scales_like_the_fixed_base(case):
    plain, scaled, scales, torque_offsets = _pair(case)
    moving_plain, moving = MovingBaseDynamics(plain), MovingBaseDynamics(scaled)
    base = BaseMotion(angular_velocity=(0.1, -0.2, 0.3), angular_acceleration=(0.5, 0.0, -0.4),
                      linear_acceleration=(1.0, -0.5, 0.2))
    q, v, a = _states(plain, 2, seed=6)
    for k in range(2):
        _assert_within_ulps(moving.inverse_dynamics(q[k], v[k], a[k], base),
                            moving_plain.inverse_dynamics(q[k], v[k], a[k], base), scales,
                            torque_offsets)
        gravity = moving_plain.gravity_torques(q[k], base)
        np.testing.assert_array_equal(moving.gravity_torques(q[k], base), gravity)
        _assert_within_ulps(moving.holding_torques(q[k], base), gravity, scales, torque_offsets)


def test_identification_fits_the_model_the_node_serves_exactly():
    """Noise-free data of s ⊙ (τ + Y·π) + o: the exact fit returns s, o and the payload.

    The Panda (fingers locked) holds 60 still poses with 1.5 kg on its hand; its drives scale
    by 0.9-1.1 and offset by up to 0.5 N m. ``panda_joint1``'s axis is vertical, so its model
    torque at rest is 0 in every pose: its scale is not identifiable (None), whatever it is.
    The first-order fit (``δ·Y·π`` left out) misses the mass by ~0.1 kg on this data.
    """
    loaded = load_model(robot='panda', locked_joints={'panda_finger_joint1': 0.02})
    payload = Payload(1.5, (0.02, -0.01, 0.09), frame='panda_hand')
    carrying = RobotDynamics(loaded)
    carrying.set_payload(payload)
    scales = np.array([1.0, 0.92, 1.05, 0.95, 1.1, 0.9, 1.04])
    torque_offsets = np.array([0.3, -0.5, 0.2, 0.4, -0.1, 0.25, -0.3])
    names = carrying.joint_names
    lower = np.array([loaded.limits[n].lower for n in names])
    upper = np.array([loaded.limits[n].upper for n in names])
    margin = 0.1 * (upper - lower)
    q = np.random.default_rng(2).uniform(lower + margin, upper - margin, (60, 7))
    still = np.zeros_like(q)
    # the truth written out, not through the seam under test: s * (rigid body + payload) + o
    efforts = scales * carrying.inverse_dynamics_batch(q, still, still) + torque_offsets
    recording = JointRecording(np.arange(60.0), names, q, still, efforts, True, 0, 'exact')
    options = IdentificationOptions(fit_offsets=True, fit_scales=True)
    result = identify_payload(RobotDynamics(loaded), 'panda_hand', recording, options)
    assert result.payload is not None, result.problems
    assert result.mass == pytest.approx(payload.mass, abs=EXACT_FIT)
    np.testing.assert_allclose(result.com, payload.com, rtol=0, atol=EXACT_FIT)
    assert result.scales['panda_joint1'] is None
    np.testing.assert_allclose([result.scales[n] for n in names[1:]], scales[1:], rtol=0,
                               atol=EXACT_FIT)
    np.testing.assert_allclose([result.offsets[n] for n in names], torque_offsets, rtol=0,
                               atol=EXACT_FIT)
    assert max(result.rms_after) < EXACT_FIT
    first_order = identify_payload(RobotDynamics(loaded), 'panda_hand', recording,
                                   IdentificationOptions(fit_offsets=True, fit_scales=True,
                                                         max_scale_iterations=0))
    assert abs(first_order.mass - payload.mass) > 0.05  # what the iterations are for


def test_full_model_refuses_scales_instead_of_ignoring_them(tmp_path, capsys):
    """``--model full`` fits no scales: ``--scales`` is bad input (exit 2), nothing written."""
    recording = tmp_path / 'rec.csv'
    recording.write_text('t,joint1.position,joint1.effort\n0.0,0.0,0.0\n')
    status = cli.main(['identify', 'ur5', str(recording), '--model', 'full', '--scales', '-o',
                       str(tmp_path / 'calibration')])
    assert status == 2
    assert '--scales is fitted by --model payload only' in capsys.readouterr().err
    assert not (tmp_path / 'calibration').exists()
