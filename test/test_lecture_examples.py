"""The package's dynamics core reproduces the lecture notes' worked examples exactly.

Each example is built as a URDF by :mod:`urdf_factory` (geometry and conventions are documented
there) and loaded through the package's public path ``load_model`` -> ``RobotDynamics``. The
expected values are the notes' printed formulas (Examples 1 and 3) and the Lagrange derivation
for Example 2 in :func:`urdf_factory.bent_link_1dof`, evaluated in closed form -- not another
dynamics implementation.

Tolerance: ``1e-12 * (1 + max|expected|)``. Both sides are short double-precision computations
(a few dozen operations on numbers of magnitude 1..100), so their difference is a few hundred
ulp of the magnitude at most (~1e-14 relative); 1e-12 leaves ~100x margin, while any modelling
error (a sign, a wrong frame, a missing Steiner term) is O(1) relative.
"""

import math

import numpy as np
import pytest
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model

SEEDS = range(10)
EXACT = 1e-12


def _close(actual, expected, rtol=EXACT):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, rtol=0.0,
                               atol=rtol * (1.0 + np.max(np.abs(expected))))


def _dynamics(urdf, g=uf.G0):
    return RobotDynamics(load_model(urdf_xml=urdf), gravity=(0.0, 0.0, -g))


def _state(rng, n):
    return (rng.uniform(-math.pi, math.pi, n), rng.uniform(-2.0, 2.0, n),
            rng.uniform(-2.0, 2.0, n))


# ------------------------------------------------------------------------------------------
# Example 3: planar 2R, point masses
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize('seed', SEEDS)
def test_planar_2r_terms(seed):
    """M(th), c(th, thd), g(th), h = c + g and the printed tau1, tau2 of the notes' Example 3."""
    rng = np.random.default_rng(seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    dyn = _dynamics(uf.planar_2r_point_masses(m1, m2, l1, l2))
    assert tuple(dyn.joint_names) == ('joint1', 'joint2')
    assert dyn.dof == 2
    q, qd, qdd = _state(rng, 2)
    expected = uf.planar_2r_closed_form(m1, m2, l1, l2, q, qd, qdd)
    _close(dyn.mass_matrix(q), expected.M)
    _close(dyn.coriolis_torques(q, qd), expected.c)
    _close(dyn.gravity_torques(q), expected.g)
    _close(dyn.bias_torques(q, qd), expected.c + expected.g)
    _close(dyn.inverse_dynamics(q, qd, qdd), expected.tau)
    _close(dyn.kinetic_energy(q, qd), 0.5 * qd @ expected.M @ qd)


@pytest.mark.parametrize('seed', SEEDS)
def test_planar_2r_forward_dynamics_inverts_notes(seed):
    """Thdd = M^-1 (tau - c - g) with the notes' M, c, g.

    The tolerance is scaled by cond(M) (|dq| <= cond(M) * eps-level relative error of tau).
    """
    rng = np.random.default_rng(100 + seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    dyn = _dynamics(uf.planar_2r_point_masses(m1, m2, l1, l2))
    q, qd, qdd = _state(rng, 2)
    expected = uf.planar_2r_closed_form(m1, m2, l1, l2, q, qd, qdd)
    _close(dyn.forward_dynamics(q, qd, expected.tau), qdd,
           rtol=EXACT * np.linalg.cond(expected.M))


def test_planar_2r_hand_numbers():
    """M = L = 1, th = 0: M = [[5, 2], [2, 1]], g = [3 * 9.81, 9.81]; upright arm: g = 0."""
    dyn = _dynamics(uf.planar_2r_point_masses(1.0, 1.0, 1.0, 1.0))
    _close(dyn.mass_matrix(np.zeros(2)), [[5.0, 2.0], [2.0, 1.0]])
    _close(dyn.gravity_torques(np.zeros(2)), [29.43, 9.81])
    _close(dyn.gravity_torques(np.array([math.pi / 2, 0.0])), [0.0, 0.0])
    _close(dyn.coriolis_torques(np.array([0.3, math.pi / 2]), np.array([1.0, 0.0])), [0.0, 1.0])


def test_planar_2r_default_gravity_is_the_notes_gravity():
    """The package default gravity (0, 0, -9.81) is the notes' g = 9.81 in this geometry."""
    dyn = RobotDynamics(load_model(urdf_xml=uf.planar_2r_point_masses(1.2, 0.8, 0.9, 0.6)))
    q = np.array([0.4, -0.9])
    _close(dyn.gravity_torques(q),
           uf.planar_2r_closed_form(1.2, 0.8, 0.9, 0.6, q, [0, 0], [0, 0], g=9.81).g)


@pytest.mark.parametrize('seed', SEEDS)
def test_planar_2r_tip_wrench_is_analytic_jacobian_transpose(seed):
    """Tau = notes' tau + J^T F_tip, J written by hand for the x-z plane 2R.

    Tool position p = (L1 c1 + L2 c12, 0, L1 s1 + L2 s12); both joint axes are world -y, so
    J_v = [[-L1 s1 - L2 s12, -L2 s12], [0, 0], [L1 c1 + L2 c12, L2 c12]], J_w = [-y, -y].
    The tool frame is link 2 rotated by th1 + th2 about -y; the wrench [f, m] is given in it
    and is the wrench the tool applies TO the environment.
    """
    rng = np.random.default_rng(200 + seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    dyn = _dynamics(uf.planar_2r_point_masses(m1, m2, l1, l2))
    q, qd, qdd = _state(rng, 2)
    wrench = rng.normal(size=6) * 10.0
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    j_v = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [0.0, 0.0], [l1 * c1 + l2 * c12, l2 * c12]])
    j_w = np.array([[0.0, 0.0], [-1.0, -1.0], [0.0, 0.0]])
    a = q[0] + q[1]  # rotation about -y by a == rotation about +y by -a
    rot = np.array([[math.cos(a), 0.0, -math.sin(a)], [0.0, 1.0, 0.0],
                    [math.sin(a), 0.0, math.cos(a)]])
    expected = (uf.planar_2r_closed_form(m1, m2, l1, l2, q, qd, qdd).tau
                + j_v.T @ rot @ wrench[:3] + j_w.T @ rot @ wrench[3:])
    actual = dyn.inverse_dynamics(q, qd, qdd, tip_wrench=TipWrench('tool', tuple(wrench)))
    _close(actual, expected)


# ------------------------------------------------------------------------------------------
# Example 1: particle on a vertical line
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize('seed', SEEDS)
def test_particle(seed):
    """F = m xdd + m g, whatever x and xd; M = m, c = 0, g = m g; FD inverts it."""
    rng = np.random.default_rng(300 + seed)
    m = rng.uniform(0.1, 10.0)
    g = rng.uniform(1.0, 25.0)
    dyn = _dynamics(uf.particle_on_vertical_line(m), g=g)
    assert tuple(dyn.joint_names) == ('slider',)
    x, xd, xdd = (np.array([v]) for v in rng.uniform(-2.0, 2.0, 3))
    f = uf.particle_closed_form(m, x[0], xd[0], xdd[0], g=g)
    _close(dyn.inverse_dynamics(x, xd, xdd), [f])
    _close(dyn.mass_matrix(x), [[m]])
    _close(dyn.coriolis_torques(x, xd), [0.0])
    _close(dyn.gravity_torques(x), [m * g])
    _close(dyn.forward_dynamics(x, xd, np.array([f])), xdd)


def test_particle_hand_numbers():
    """M = 2 kg, xdd = 1 m/s^2, g = 9.81: f = 21.62 N; f = 0 gives free fall xdd = -9.81."""
    dyn = _dynamics(uf.particle_on_vertical_line(2.0))
    _close(dyn.inverse_dynamics(np.array([0.5]), np.array([-3.0]), np.array([1.0])), [21.62])
    _close(dyn.forward_dynamics(np.array([0.5]), np.array([-3.0]), np.array([0.0])), [-9.81])


def test_particle_tip_force():
    """Pushing the environment up with f_z = +F costs +F more joint force (tau += J^T F)."""
    dyn = _dynamics(uf.particle_on_vertical_line(2.0))
    base = dyn.inverse_dynamics(np.zeros(1), np.zeros(1), np.zeros(1))
    pushed = dyn.inverse_dynamics(np.zeros(1), np.zeros(1), np.zeros(1),
                                  tip_wrench=TipWrench('tool', (0.0, 0.0, 5.0, 1.0, 2.0, 3.0)))
    _close(pushed - base, [5.0])


# ------------------------------------------------------------------------------------------
# Example 2: 1-DOF bent link
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize('split', [True, False], ids=['fixed-joint', 'compound-inertial'])
@pytest.mark.parametrize('seed', SEEDS)
def test_bent_link(seed, split):
    """Tau = [m1 l1^2 + m2 (l1^2 + l2^2 + 2 l1 l2 cos phi)] thdd + (m1+m2) g l1 cos th
    + m2 g l2 cos(th + phi) (derivation and geometry in ``urdf_factory.bent_link_1dof``).
    """  # noqa: D205, D400
    rng = np.random.default_rng(400 + seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    phi = rng.uniform(-math.pi, math.pi)
    dyn = _dynamics(uf.bent_link_1dof(m1, m2, l1, l2, phi, split=split,
                                      origin_xyz=rng.uniform(-1.0, 1.0, 3)))
    assert tuple(dyn.joint_names) == ('joint1',)
    th, thd, thdd = _state(rng, 1)
    expected = uf.bent_link_closed_form(m1, m2, l1, l2, phi, th[0], thd[0], thdd[0])
    _close(dyn.inverse_dynamics(th, thd, thdd), [expected['tau']])
    _close(dyn.mass_matrix(th), [[expected['M']]])
    _close(dyn.coriolis_torques(th, thd), [0.0])
    _close(dyn.gravity_torques(th), [expected['g']])
    _close(dyn.forward_dynamics(th, thd, np.array([expected['tau']])), thdd)


def test_bent_link_hand_numbers():
    """M = l = 1, phi = pi/2, th = 0, thdd = 1: M = 3, g = 2 * 9.81, tau = 22.62."""
    for split in (True, False):
        dyn = _dynamics(uf.bent_link_1dof(1.0, 1.0, 1.0, 1.0, math.pi / 2, split=split))
        _close(dyn.mass_matrix(np.zeros(1)), [[3.0]])
        _close(dyn.inverse_dynamics(np.zeros(1), np.zeros(1), np.ones(1)), [3.0 + 19.62])
