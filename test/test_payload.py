"""Payload validation and inertia parsing (:mod:`robot_dynamics_ros.core.payload`).

Valid examples are the lecture notes' inertias of uniform solids about their centre of mass,
axes along the body's symmetry axes (box of side lengths a, b, c along x, y, z):

* box: ``Ixx = m(b² + c²)/12``, ``Iyy = m(a² + c²)/12``, ``Izz = m(a² + b²)/12``,
* solid cylinder (radius r, height h along z): ``Ixx = Iyy = m(3r² + h²)/12``, ``Izz = m r²/2``,
* solid sphere: ``2/5 m r²``; a thin rod along z: ``Ixx = Iyy = m L²/12``, ``Izz = 0`` (the
  triangle inequality holds with equality: the limiting case must be accepted).
"""

import math

import numpy as np
import pytest

from robot_dynamics_ros.core.payload import Payload, PayloadError, inertia_matrix


def _box(m, a, b, c):
    return (m * (b**2 + c**2) / 12, 0.0, 0.0, m * (a**2 + c**2) / 12, 0.0, m * (a**2 + b**2) / 12)


def _rotated(inertia6, rpy):
    """R I Rᵀ for R = Rz(yaw) Ry(pitch) Rx(roll): the same body with turned axes."""
    roll, pitch, yaw = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)],
                   [0, math.sin(roll), math.cos(roll)]])
    ry = np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0],
                   [-math.sin(pitch), 0, math.cos(pitch)]])
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                   [0, 0, 1]])
    rotation = rz @ ry @ rx
    full = rotation @ inertia_matrix(inertia6) @ rotation.T
    return tuple(full.ravel())


def test_box_inertia_from_the_notes():
    """2 kg box 0.1 × 0.2 × 0.3 m: Ixx = 2(0.04 + 0.09)/12 = 0.021666… kg·m²."""
    inertia = _box(2.0, 0.1, 0.2, 0.3)
    np.testing.assert_allclose(inertia, (0.13 / 6, 0, 0, 0.1 / 6, 0, 0.05 / 6), rtol=1e-15)
    Payload(2.0, (0.0, 0.0, 0.15), inertia, 'tool0').validate()


@pytest.mark.parametrize('inertia', [
    _box(2.0, 0.1, 0.2, 0.3),
    _box(1.0, 0.5, 0.5, 0.5),  # cube: isotropic
    (1.5 * (3 * 0.04**2 + 0.2**2) / 12, 0.0, 0.0, 1.5 * (3 * 0.04**2 + 0.2**2) / 12, 0.0,
     1.5 * 0.04**2 / 2),  # cylinder r = 0.04 m, h = 0.2 m
    (0.4 * 3.0 * 0.1**2, 0.0, 0.0, 0.4 * 3.0 * 0.1**2, 0.0, 0.4 * 3.0 * 0.1**2),  # sphere
    (0.5 * 0.6**2 / 12, 0.0, 0.0, 0.5 * 0.6**2 / 12, 0.0, 0.0),  # thin rod: I1 + I2 = I3
    (0.0,) * 6,  # point mass
    _rotated(_box(2.0, 0.1, 0.2, 0.3), (0.3, -1.1, 2.0)),  # full tensor, 9 values
])
def test_physical_inertias_are_accepted(inertia):
    payload = Payload(1.0, (0.01, 0.02, 0.03), inertia, 'tool0')
    payload.validate()
    assert payload.inertia_about_com().shape == (3, 3)


def test_zero_mass_payload_is_valid():
    Payload().validate()  # the default: no payload, not attached


@pytest.mark.parametrize('mass', [-0.1, math.nan, math.inf, -math.inf])
def test_bad_mass(mass):
    with pytest.raises(PayloadError, match='mass must be finite and >= 0'):
        Payload(mass, (0.0, 0.0, 0.0), _box(1.0, 0.1, 0.1, 0.1), 'f').validate()


@pytest.mark.parametrize('com', [(0.0, math.nan, 0.0), (math.inf, 0.0, 0.0), (0.0, 0.0),
                                 (0.0, 0.0, 0.0, 0.0)])
def test_bad_com(com):
    with pytest.raises(PayloadError, match='com must be 3 finite values'):
        Payload(1.0, com, _box(1.0, 0.1, 0.1, 0.1), 'f').validate()


def test_non_finite_inertia():
    inertia = list(_box(1.0, 0.1, 0.1, 0.1))
    inertia[3] = math.nan
    with pytest.raises(PayloadError, match='non-finite'):
        Payload(1.0, (0.0, 0.0, 0.0), tuple(inertia), 'f').validate()


def test_non_symmetric_inertia():
    full = np.diag([0.02, 0.02, 0.02])
    full[0, 1] = 0.001  # ixy != iyx
    with pytest.raises(PayloadError, match='not symmetric'):
        Payload(1.0, (0.0, 0.0, 0.0), tuple(full.ravel()), 'f').validate()
    full[1, 0] = 0.001 + 1e-16  # rounding-level asymmetry (e.g. from R I Rᵀ) is fine
    Payload(1.0, (0.0, 0.0, 0.0), tuple(full.ravel()), 'f').validate()


@pytest.mark.parametrize('inertia', [
    (-0.01, 0.0, 0.0, 0.02, 0.0, 0.02),
    (0.01, 0.02, 0.0, 0.01, 0.0, 0.01),  # ixy too large: eigenvalues 0.03, −0.01, 0.01
    _rotated((-0.01, 0.0, 0.0, 0.02, 0.0, 0.02), (0.4, 0.5, 0.6)),
])
def test_not_positive_semi_definite(inertia):
    with pytest.raises(PayloadError, match='not positive semi-definite'):
        Payload(1.0, (0.0, 0.0, 0.0), inertia, 'f').validate()


@pytest.mark.parametrize('inertia', [
    (0.1, 0.0, 0.0, 0.1, 0.0, 0.5),  # 0.1 + 0.1 < 0.5
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.01),
    _rotated((0.1, 0.0, 0.0, 0.1, 0.0, 0.21), (1.0, -0.2, 0.7)),
])
def test_triangle_inequality_violated(inertia):
    with pytest.raises(PayloadError, match='triangle inequality'):
        Payload(1.0, (0.0, 0.0, 0.0), inertia, 'f').validate()


def test_inertia_matrix_six_and_nine_values():
    six = (1.0, 0.1, 0.2, 2.0, 0.3, 3.0)
    expected = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    np.testing.assert_array_equal(inertia_matrix(six), expected)
    np.testing.assert_array_equal(inertia_matrix(expected.ravel()), expected)
    np.testing.assert_array_equal(inertia_matrix(expected), expected)
    row_major = np.arange(9.0)
    np.testing.assert_array_equal(inertia_matrix(row_major), row_major.reshape(3, 3))
    assert inertia_matrix(row_major)[0, 1] == 1.0 and inertia_matrix(row_major)[1, 0] == 3.0


@pytest.mark.parametrize('count', [0, 1, 5, 7, 10])
def test_inertia_matrix_other_lengths(count):
    with pytest.raises(PayloadError, match=f'got {count}'):
        inertia_matrix(np.zeros(count))
    with pytest.raises(PayloadError):
        Payload(1.0, (0.0, 0.0, 0.0), (0.0,) * count, 'f').validate()
