"""Torque offsets ``o`` (issue 14): the identification model's constant torque, in the core.

The identification model is ``τ = Y(q, q̇, q̈)·π + τ_f + o`` (``core/base_parameters``: the
offset column is 1 on its joint's row). ``RobotDynamics.set_torque_offsets`` puts ``o`` into
the one extra-torque seam, so inverse dynamics adds it, forward dynamics subtracts it, and
``holding_torques = g(q) + o`` is the model's torque at rest. Plain pytest, no ROS.

Tolerances:

* ``ADDED = 1e-12`` N·m for ``τ_with − τ_without = o``: the two evaluations run the same RNEA
  on the same doubles; they differ only by the rounding of adding ``o`` (and friction) to
  torques below 300 N·m, at most a few ε/2·300 N·m ≈ 3e-14 N·m each, with the folding by
  ``Gᵀ`` (mimic followers) adding one more. A missing, scaled or misplaced offset is >= 0.05
  N·m off.
* Forward dynamics: ``test_dynamics_identities._fd_tolerance`` (backward-stable ID and FD,
  amplified by cond(M): 1e-9..1e-7 of max|q̈| here).
* ``REGRESSOR = 1e-9`` N·m relative to 1 + max|τ| where ``Y·π`` (the regressor's algebra) is
  compared with RNEA (test_full_identification uses the same for its identity).
"""

import math

import numpy as np
import pytest
from test_dynamics_identities import _fd_tolerance

from robot_dynamics_ros.core.base_motion import BaseMotion, MovingBaseDynamics
from robot_dynamics_ros.core.base_parameters import ArmRegressor, random_states
from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model

ADDED = 1e-12
REGRESSOR = 1e-9
CASES = {
    'panda_mimic': {'robot': 'panda'},  # a mimic follower: the coupled GᵀMG paths
    'panda_locked': {'robot': 'panda', 'locked_joints': {'panda_finger_joint1': 0.02}},
    'ur5': {'robot': 'ur5'},
    'kinova': {'robot': 'kinova'},  # continuous joints: nq != nv
}
_LOADED = {}


def _loaded(case):
    if case not in _LOADED:
        _LOADED[case] = load_model(**CASES[case])
    return _LOADED[case]


def _pair(case, friction=True):
    """(without offsets, with offsets, the offsets): the same model, friction on both."""
    loaded = _loaded(case)
    plain, offset = RobotDynamics(loaded), RobotDynamics(loaded)
    offsets = np.random.default_rng(4).uniform(-2.0, 2.0, plain.dof)
    if friction:
        for dyn in (plain, offset):
            for name in loaded.model.names[1:]:
                dyn.set_friction(name, viscous=0.3, coulomb=0.4)
    offset.set_torque_offsets(offsets)
    return plain, offset, offsets


def _states(dyn, count, seed):
    q, v, a = random_states(dyn, count, seed=seed)
    if dyn.loaded.mimic_joints:
        q[:, -1] = 0.02  # the Panda finger inside its [0, 0.04] m range
    return q, v, a


@pytest.mark.parametrize('friction', [False, True])
@pytest.mark.parametrize('case', CASES)
def test_offsets_are_added_exactly_to_inverse_dynamics_single_and_batch(case, friction):
    plain, offset, offsets = _pair(case, friction)
    q, v, a = _states(plain, 5, seed=1)
    wrench = TipWrench(plain.frame_names()[-1], (1.0, -2.0, 3.0, 0.1, 0.2, -0.3))
    batch_without = plain.inverse_dynamics_batch(q, v, a)
    assert np.abs(batch_without).max() < 300.0  # the premise of ADDED
    difference = offset.inverse_dynamics_batch(q, v, a) - batch_without
    np.testing.assert_allclose(difference, np.tile(offsets, (5, 1)), rtol=0, atol=ADDED)
    for k in range(5):
        for tip in (None, wrench):
            single = offset.inverse_dynamics(q[k], v[k], a[k], tip)
            np.testing.assert_allclose(single - plain.inverse_dynamics(q[k], v[k], a[k], tip),
                                       offsets, rtol=0, atol=ADDED)


@pytest.mark.parametrize('case', CASES)
def test_forward_dynamics_subtracts_the_offsets_fd_of_id_is_the_acceleration(case):
    plain, offset, offsets = _pair(case)
    q, v, a = _states(plain, 4, seed=2)
    torques = offset.inverse_dynamics_batch(q, v, a)
    batch = offset.forward_dynamics_batch(q, v, torques)
    for k in range(4):
        mass = offset.mass_matrix(q[k])
        tolerance = _fd_tolerance(mass, torques[k], a[k])
        assert tolerance < 1e-6
        np.testing.assert_allclose(batch[k], a[k], rtol=0, atol=tolerance)
        single = offset.forward_dynamics(q[k], v[k], torques[k])
        np.testing.assert_allclose(single, a[k], rtol=0, atol=tolerance)
        # q̈ = M⁻¹(τ − h − τ_f − o): the same torque on the model without offsets is o more
        without = plain.forward_dynamics(q[k], v[k], torques[k] - offsets)
        np.testing.assert_allclose(without, a[k], rtol=0, atol=tolerance)
        # and the offset is felt: o more effort than the model needs accelerates by M⁻¹ o
        np.testing.assert_allclose(plain.forward_dynamics(q[k], v[k], torques[k]) - a[k],
                                   np.linalg.solve(mass, offsets), rtol=0,
                                   atol=tolerance + _fd_tolerance(mass, offsets, a[k]))


@pytest.mark.parametrize('case', CASES)
def test_holding_torques_are_gravity_plus_offsets_and_inverse_dynamics_at_rest(case):
    plain, offset, offsets = _pair(case)
    q, _, _ = _states(plain, 3, seed=3)
    rest = np.zeros(plain.dof)
    for point in q:
        np.testing.assert_array_equal(offset.gravity_torques(point), plain.gravity_torques(point))
        np.testing.assert_allclose(offset.holding_torques(point) - plain.gravity_torques(point),
                                   offsets, rtol=0, atol=ADDED)
        # friction is 0 at rest (sign 0 = 0): the torque at rest is the holding torque
        np.testing.assert_allclose(offset.inverse_dynamics(point, rest, rest),
                                   offset.holding_torques(point), rtol=0, atol=ADDED)
        # without offsets the holding torque is g(q) itself, bitwise
        np.testing.assert_array_equal(plain.holding_torques(point), plain.gravity_torques(point))


def test_the_offsets_are_the_identification_models_offset_column():
    """Y·π with the offset column set to o is the inverse dynamics with torque offsets o."""
    dynamics = RobotDynamics(load_model(robot='ur5'))
    for joint, value in zip(dynamics.joint_names, np.linspace(0.05, 0.3, dynamics.dof),
                            strict=True):
        dynamics.set_friction(joint, viscous=value, coulomb=2 * value)
    offsets = np.array([0.4, -0.3, 0.2, 0.0, 0.1, -0.2])
    regressor = ArmRegressor(dynamics, fit_offsets=True)
    parameters = regressor.nominal_parameters()  # offsets 0 there
    for joint in range(dynamics.dof):
        parameters[regressor.joint_column(joint, 'offset')] = offsets[joint]
    dynamics.set_torque_offsets(offsets)
    for q, v, a in zip(*random_states(dynamics, 5, seed=7), strict=True):
        torques = dynamics.inverse_dynamics(q, v, a)
        np.testing.assert_allclose(regressor.regressor(q, v, a) @ parameters, torques, rtol=0,
                                   atol=REGRESSOR * (1.0 + np.abs(torques).max()))


def test_zero_or_empty_offsets_leave_every_output_bitwise_unchanged():
    plain, offset, _ = _pair('panda_mimic')
    q, v, a = _states(plain, 3, seed=5)
    for values in ([], np.zeros(plain.dof)):
        offset.set_torque_offsets(values)
        assert offset.torque_offsets.tolist() == [0.0] * plain.dof
        np.testing.assert_array_equal(offset.inverse_dynamics_batch(q, v, a),
                                      plain.inverse_dynamics_batch(q, v, a))
        np.testing.assert_array_equal(offset.forward_dynamics(q[0], v[0], a[0]),
                                      plain.forward_dynamics(q[0], v[0], a[0]))
        np.testing.assert_array_equal(offset.holding_torques(q[0]), plain.gravity_torques(q[0]))


@pytest.mark.parametrize('values, text', [
    ([0.1, 0.2], 'torque offsets must have 6 values'),
    ([0.1, 0.2, math.nan, 0.0, 0.0, 0.0], 'torque offsets must be finite'),
    ([0.1, 0.2, math.inf, 0.0, 0.0, 0.0], 'torque offsets must be finite'),
], ids=['length', 'nan', 'inf'])
def test_bad_offsets_refused_the_previous_ones_stay(values, text):
    dynamics = RobotDynamics(load_model(robot='ur5'))
    dynamics.set_torque_offsets([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    with pytest.raises(DynamicsError, match=text):
        dynamics.set_torque_offsets(values)
    assert dynamics.torque_offsets.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    with pytest.raises(ValueError):
        dynamics.torque_offsets[0] = 0.0  # read-only: only the setter changes them


@pytest.mark.parametrize('case', ['panda_mimic', 'ur5'])
def test_moving_base_adds_the_offsets_like_the_fixed_base(case):
    plain, offset, offsets = _pair(case)
    moving_plain, moving = MovingBaseDynamics(plain), MovingBaseDynamics(offset)
    base = BaseMotion(angular_velocity=(0.1, -0.2, 0.3), angular_acceleration=(0.5, 0.0, -0.4),
                      linear_acceleration=(1.0, -0.5, 0.2))
    q, v, a = _states(plain, 2, seed=6)
    for k in range(2):
        np.testing.assert_allclose(moving.inverse_dynamics(q[k], v[k], a[k], base)
                                   - moving_plain.inverse_dynamics(q[k], v[k], a[k], base),
                                   offsets, rtol=0, atol=ADDED)
        np.testing.assert_array_equal(moving.gravity_torques(q[k], base),
                                      moving_plain.gravity_torques(q[k], base))
        np.testing.assert_allclose(moving.holding_torques(q[k], base)
                                   - moving_plain.gravity_torques(q[k], base),
                                   offsets, rtol=0, atol=ADDED)
