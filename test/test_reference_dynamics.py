"""Self-tests of the reference RNEA oracle (``reference_dynamics``) -- no pinocchio, no package.

The oracle is what the package is checked against, so here it must earn that role on its own:
it reproduces the lecture notes' worked examples, and on random chains it satisfies the
structural properties (M symmetric positive definite, K = 1/2 qd^T M qd, Lagrange's equations
by finite differences of its own energies, tip wrench = J^T F by finite differences of its own
forward kinematics).

Tolerances:

* Closed-form comparisons: both sides are a few dozen floating point operations on O(1..100)
  numbers, so the rounding error is a small multiple of eps = 2.2e-16 times the magnitude;
  ``1e-12 * (1 + |value|)`` leaves a margin of ~100x.
* Finite-difference checks: see the comment at each test.
"""

import math

import numpy as np
import pytest
import reference_dynamics as rd
import urdf_factory as uf

SEEDS = range(8)
EXACT = 1e-12  # relative tolerance for closed-form comparisons (see module docstring)


def _close(actual, expected, rtol=EXACT):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    scale = 1.0 + np.max(np.abs(expected))
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=rtol * scale)


def _random_state(rng, n, scale=1.5):
    return (rng.uniform(-math.pi, math.pi, n), rng.uniform(-scale, scale, n),
            rng.uniform(-scale, scale, n))


# ------------------------------------------------------------------------------------------
# Lecture notes worked examples
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize('seed', SEEDS)
def test_planar_2r_matches_notes(seed):
    """Notes Example 3: M, c, g and the printed tau1, tau2 at random states."""
    rng = np.random.default_rng(seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    robot = rd.ReferenceRobot.from_urdf(uf.planar_2r_point_masses(m1, m2, l1, l2))
    assert robot.joint_names == ['joint1', 'joint2']
    q, qd, qdd = _random_state(rng, 2)
    expected = uf.planar_2r_closed_form(m1, m2, l1, l2, q, qd, qdd)
    _close(robot.mass_matrix(q), expected.M)
    _close(robot.coriolis_torques(q, qd), expected.c)
    _close(robot.gravity_torques(q), expected.g)
    _close(robot.inverse_dynamics(q, qd, qdd), expected.tau)
    # The printed tau1/tau2 and the gathered M, c, g agree with each other.
    _close(expected.M @ qdd + expected.c + expected.g, expected.tau)


def test_planar_2r_known_numbers():
    """Hand-evaluated 2R numbers: m = L = 1, th = 0: M = [[5, 2], [2, 1]], g = [3g, g]."""
    robot = rd.ReferenceRobot.from_urdf(uf.planar_2r_point_masses(1.0, 1.0, 1.0, 1.0))
    _close(robot.mass_matrix([0.0, 0.0]), [[5.0, 2.0], [2.0, 1.0]])
    _close(robot.gravity_torques([0.0, 0.0]), [3 * 9.81, 9.81])
    # Arm straight up: no gravity torque; th2 = pi/2 with th1d = 1: c = [0, m2 L1 L2] = [0, 1].
    _close(robot.gravity_torques([math.pi / 2, 0.0]), [0.0, 0.0])
    _close(robot.coriolis_torques([0.3, math.pi / 2], [1.0, 0.0]), [0.0, 1.0])


def test_planar_2r_gravity_magnitude_scales():
    """Non-default |g| along -z: g(q) scales linearly, c and M do not change."""
    robot = rd.ReferenceRobot.from_urdf(uf.planar_2r_point_masses(1.5, 0.5, 0.8, 0.4))
    q = [0.4, -1.1]
    expected = uf.planar_2r_closed_form(1.5, 0.5, 0.8, 0.4, q, [0, 0], [0, 0], g=1.62)
    _close(robot.gravity_torques(q, gravity=(0.0, 0.0, -1.62)), expected.g)


@pytest.mark.parametrize('seed', SEEDS)
def test_particle_matches_notes(seed):
    """Notes Example 1: f = m xdd + m g for any x, xd."""
    rng = np.random.default_rng(seed)
    m = rng.uniform(0.1, 10.0)
    robot = rd.ReferenceRobot.from_urdf(uf.particle_on_vertical_line(m))
    assert robot.joint_names == ['slider']
    x, xd, xdd = rng.uniform(-2.0, 2.0, 3)
    _close(robot.inverse_dynamics([x], [xd], [xdd]), [uf.particle_closed_form(m, x, xd, xdd)])
    _close(robot.mass_matrix([x]), [[m]])
    _close(robot.gravity_torques([x]), [m * 9.81])


@pytest.mark.parametrize('split', [True, False])
@pytest.mark.parametrize('seed', SEEDS)
def test_bent_link_matches_derivation(seed, split):
    """Notes Example 2 (geometry and Lagrange derivation in ``urdf_factory.bent_link_1dof``)."""
    rng = np.random.default_rng(seed)
    m1, m2 = rng.uniform(0.2, 5.0, 2)
    l1, l2 = rng.uniform(0.1, 2.0, 2)
    phi = rng.uniform(-math.pi, math.pi)
    robot = rd.ReferenceRobot.from_urdf(
        uf.bent_link_1dof(m1, m2, l1, l2, phi, split=split, origin_xyz=rng.uniform(-1, 1, 3)))
    assert robot.joint_names == ['joint1']
    th, thd, thdd = _random_state(rng, 1)
    expected = uf.bent_link_closed_form(m1, m2, l1, l2, phi, th[0], thd[0], thdd[0])
    _close(robot.inverse_dynamics(th, thd, thdd), [expected['tau']])
    _close(robot.mass_matrix(th), [[expected['M']]])
    _close(robot.coriolis_torques(th, thd), [0.0])
    _close(robot.gravity_torques(th), [expected['g']])


@pytest.mark.parametrize('seed', SEEDS)
def test_bent_link_is_2r_with_frozen_elbow(seed):
    """Cross-check of two examples: bent link tau == 2R tau1 at th2 = phi, th2d = th2dd = 0."""
    rng = np.random.default_rng(seed)
    m1, m2, l1, l2 = rng.uniform(0.2, 3.0, 4)
    phi = rng.uniform(-math.pi, math.pi)
    th, thd, thdd = _random_state(rng, 1)
    two_r = uf.planar_2r_closed_form(m1, m2, l1, l2, [th[0], phi], [thd[0], 0.0], [thdd[0], 0.0])
    bent = uf.bent_link_closed_form(m1, m2, l1, l2, phi, th[0], thd[0], thdd[0])
    _close(bent['tau'], two_r.tau[0])


# ------------------------------------------------------------------------------------------
# Structural properties on random chains
# ------------------------------------------------------------------------------------------

CHAINS = [
    ('revolute', 'continuous', 'prismatic'),
    ('prismatic', 'revolute', 'revolute', 'continuous'),
    ('revolute', 'revolute', 'revolute', 'revolute', 'revolute', 'revolute'),
]


def _chain(seed, types, **kwargs):
    rng = np.random.default_rng(1000 + seed)
    return rd.ReferenceRobot.from_urdf(uf.serial_chain(rng, types, **kwargs)), rng


@pytest.mark.parametrize('types', CHAINS)
@pytest.mark.parametrize('seed', SEEDS)
def test_mass_matrix_symmetric_positive_definite(seed, types):
    """M(q) = M(q)^T > 0 (notes: G_i symmetric positive definite => M too)."""
    robot, rng = _chain(seed, types, branch=seed % 2 == 1, unit_axes=seed % 3 == 0)
    q = rng.uniform(-math.pi, math.pi, robot.dof)
    mass = robot.mass_matrix(q)
    # Built column by column from independent RNEA passes, so symmetry is a real check;
    # rounding ~ eps * |M| * (number of operations), 1e-12 relative is ample.
    _close(mass, mass.T)
    assert np.linalg.eigvalsh(mass).min() > 1e-9


@pytest.mark.parametrize('types', CHAINS)
@pytest.mark.parametrize('seed', SEEDS)
def test_kinetic_energy_is_quadratic_form_of_mass_matrix(seed, types):
    """sum_i 1/2 V_i^T G_i V_i == 1/2 qd^T M(q) qd."""
    robot, rng = _chain(seed, types, branch=seed % 2 == 0)
    q, qd, _ = _random_state(rng, robot.dof)
    _close(robot.kinetic_energy(q, qd), 0.5 * qd @ robot.mass_matrix(q) @ qd)


@pytest.mark.parametrize('types', CHAINS)
@pytest.mark.parametrize('seed', SEEDS)
def test_inverse_dynamics_is_m_qdd_plus_c_plus_g(seed, types):
    """tau(q, qd, qdd) == M qdd + c(q, qd) + g(q): ID is affine in qdd and in gravity."""
    robot, rng = _chain(seed, types)
    q, qd, qdd = _random_state(rng, robot.dof)
    gravity = rng.normal(size=3) * 5.0
    _close(robot.inverse_dynamics(q, qd, qdd, gravity=gravity),
           robot.mass_matrix(q) @ qdd + robot.coriolis_torques(q, qd)
           + robot.gravity_torques(q, gravity=gravity))


@pytest.mark.parametrize('types', CHAINS[:2])
@pytest.mark.parametrize('seed', SEEDS)
def test_lagrange_equations_by_finite_differences(seed, types):
    """Tau = d/dt dL/dqd - dL/dq, L = K - P, from the oracle's own energies only.

    * ``dL/dqd_j = dK/dqd_j = (K(q, qd + e_j) - K(q, qd - e_j)) / 2`` is exact (up to
      rounding) because K is quadratic in qd.
    * ``d/dt`` is a central difference with step h along the trajectory
      ``q(t) = q + t qd + t^2/2 qdd``, ``qd(t) = qd + t qdd``; ``dL/dq`` a central difference
      with step h. Truncation error h^2/6 * (third derivative) ~ 1e-10 for h = 1e-5 and O(1)
      geometry; rounding eps * |L| / h ~ 1e-10. So the error is ~1e-9 * (1 + |tau|); the
      tolerance 1e-7 * (1 + |tau|) leaves two orders of magnitude of margin while any
      modelling error (a wrong sign, a missing term) shows up at O(1).
    """
    robot, rng = _chain(seed, types)
    q, qd, qdd = _random_state(rng, robot.dof, scale=1.0)
    gravity = np.array([0.7, -1.3, -9.81])
    h = 1e-5
    n = robot.dof
    eye = np.eye(n)

    def lagrangian(qq, vv):
        return robot.kinetic_energy(qq, vv) - robot.potential_energy(qq, gravity)

    def momentum(qq, vv):
        return np.array([(robot.kinetic_energy(qq, vv + e) - robot.kinetic_energy(qq, vv - e))
                         / 2.0 for e in eye])

    dp_dt = (momentum(q + h * qd + 0.5 * h * h * qdd, qd + h * qdd)
             - momentum(q - h * qd + 0.5 * h * h * qdd, qd - h * qdd)) / (2.0 * h)
    dl_dq = np.array([(lagrangian(q + h * e, qd) - lagrangian(q - h * e, qd)) / (2.0 * h)
                      for e in eye])
    _close(dp_dt - dl_dq, robot.inverse_dynamics(q, qd, qdd, gravity=gravity), rtol=1e-7)


def test_potential_energy_gradient_is_gravity_torque():
    """dP/dq = g(q) (central differences, h = 1e-6: error ~ h^2 + eps/h ~ 1e-10)."""
    robot, rng = _chain(3, CHAINS[1], branch=True)
    q = rng.uniform(-math.pi, math.pi, robot.dof)
    h = 1e-6
    grad = np.array([(robot.potential_energy(q + h * e) - robot.potential_energy(q - h * e))
                     / (2 * h) for e in np.eye(robot.dof)])
    _close(grad, robot.gravity_torques(q), rtol=1e-8)


def _body_jacobian_fd(robot, q, link, h=1e-6):
    """Body Jacobian of ``link`` in its own frame, (omega, v) rows, by central differences.

    Column j = vee(T^-1 dT/dq_j); error O(h^2) + O(eps/h) ~ 1e-10.
    """
    t0_inv = rd.inverse_transform(robot.link_poses(q)[link])
    cols = []
    for e in np.eye(robot.dof):
        dt = (robot.link_poses(q + h * e)[link] - robot.link_poses(q - h * e)[link]) / (2 * h)
        xi = t0_inv @ dt
        cols.append([xi[2, 1], xi[0, 2], xi[1, 0], xi[0, 3], xi[1, 3], xi[2, 3]])
    return np.array(cols).T


@pytest.mark.parametrize('link', ['tool', 'link2', 'fixed1', 'link1'])
@pytest.mark.parametrize('seed', SEEDS)
def test_tip_wrench_is_jacobian_transpose(seed, link):
    """tau(F) - tau(0) == J_b^T (m, f): F applied TO the environment, in the link frame."""
    robot, rng = _chain(seed, CHAINS[0], branch=seed % 2 == 1)
    q, qd, qdd = _random_state(rng, robot.dof)
    wrench = rng.normal(size=6) * 10.0  # [fx, fy, fz, mx, my, mz]
    delta = (robot.inverse_dynamics(q, qd, qdd, tip_wrench=wrench, tip_frame=link)
             - robot.inverse_dynamics(q, qd, qdd))
    jac = _body_jacobian_fd(robot, q, link)
    expected = jac.T @ np.concatenate([wrench[3:], wrench[:3]])
    _close(delta, expected, rtol=1e-8)


def test_tip_force_on_2r_by_hand():
    """2R, th = 0, tool pushes on the environment with f_z = +1 N (world up = tool z).

    The joints must push the arm up: with the -y joint axes (positive rotation lifts the arm)
    tau = J^T F = +(L1 + L2, L2) = (1.1, 0.4) N m. Zero gravity isolates J^T F.
    """
    robot = rd.ReferenceRobot.from_urdf(uf.planar_2r_point_masses(1.0, 1.0, 0.7, 0.4))
    tau = robot.inverse_dynamics([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], gravity=(0, 0, 0),
                                 tip_wrench=[0, 0, 1.0, 0, 0, 0], tip_frame='tool')
    _close(tau, [1.1, 0.4])


# ------------------------------------------------------------------------------------------
# URDF parsing conventions
# ------------------------------------------------------------------------------------------


def test_rpy_convention():
    """URDF rpy is fixed-axis X-Y-Z: R = Rz(y) Ry(p) Rx(r)."""
    r, p, y = 0.3, -0.7, 1.9
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    _close(rd.rpy_matrix((r, p, y)), rz @ ry @ rx)
    _close(rd.rpy_matrix((math.pi / 2, 0, 0)) @ [0, 0, 1], [0, -1, 0])


def test_spatial_inertia_is_steiner():
    """Top-left block of G about a shifted frame = I_c + m [p]^T [p] (notes, Steiner)."""
    rng = np.random.default_rng(5)
    inertia = np.array(uf.random_inertia(rng))[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
    mass, com = 2.5, np.array([0.1, -0.4, 0.3])
    g = rd.spatial_inertia(mass, com, (0, 0, 0), inertia)
    _close(g[:3, :3], inertia + mass * rd.skew(com).T @ rd.skew(com))
    _close(g[3:, 3:], mass * np.eye(3))
    _close(g[:3, 3:], mass * rd.skew(com))


def test_axis_is_normalised():
    """Scaling <axis> does not change the dynamics."""
    xml_unit = uf.serial_chain(np.random.default_rng(7), CHAINS[0], unit_axes=True)
    xml_scaled = uf.serial_chain(np.random.default_rng(7), CHAINS[0], unit_axes=False)
    assert xml_unit != xml_scaled
    a = rd.ReferenceRobot.from_urdf(xml_unit)
    b = rd.ReferenceRobot.from_urdf(xml_scaled)
    q, qd, qdd = _random_state(np.random.default_rng(8), a.dof)
    _close(a.inverse_dynamics(q, qd, qdd), b.inverse_dynamics(q, qd, qdd))


def test_joint_order_urdfdom_versus_file():
    """Default order sorts sibling joints by name (as pinocchio/urdfdom); 'file' keeps order."""
    xml = uf.robot_xml('order', [
        uf.link_xml('base_link'),
        uf.joint_xml('zz', 'revolute', 'base_link', 'a', axis=(0, 0, 1)),
        uf.link_xml('a', uf.inertial_xml(1.0, (1, 0, 0))),
        uf.joint_xml('aa', 'revolute', 'base_link', 'b', axis=(0, 1, 0)),
        uf.link_xml('b', uf.inertial_xml(1.0, (1, 0, 0))),
        uf.joint_xml('mm', 'revolute', 'a', 'c', axis=(1, 0, 0)),
        uf.link_xml('c', uf.inertial_xml(1.0, (0, 1, 0))),
    ])
    default = rd.ReferenceRobot.from_urdf(xml)
    in_file = rd.ReferenceRobot.from_urdf(xml, order='file')
    assert default.joint_names == ['aa', 'zz', 'mm']
    assert in_file.joint_names == ['zz', 'mm', 'aa']
    q, qd, qdd = _random_state(np.random.default_rng(1), 3)
    perm = [in_file.joint_names.index(n) for n in default.joint_names]
    _close(default.inverse_dynamics(q[perm], qd[perm], qdd[perm]),
           in_file.inverse_dynamics(q, qd, qdd)[perm])


def _mimic_chain():
    rng = np.random.default_rng(11)

    def link(name):
        return uf.link_xml(name, uf.inertial_xml(rng.uniform(0.5, 2), rng.uniform(-.3, .3, 3),
                                                 rng.uniform(-3, 3, 3), uf.random_inertia(rng)))

    return uf.robot_xml('mimic', [
        link('base_link'),
        uf.joint_xml('j1', 'revolute', 'base_link', 'l1', xyz=(0, 0, 0.3), axis=(0, 0, 1)),
        link('l1'),
        uf.joint_xml('j2', 'revolute', 'l1', 'l2', xyz=(0.2, 0, 0.1), rpy=(0.4, 0, 0),
                     axis=(0, 1, 0), mimic=('j1', -1.7, 0.25)),
        link('l2'),
        uf.joint_xml('j3', 'prismatic', 'l2', 'l3', xyz=(0.3, 0.1, 0), axis=(1, 1, 0)),
        link('l3'),
    ])


def test_mimic_is_virtual_work_projection():
    """With mimic: tau = E^T tau_full(E q + o, E qd, E qdd), E the leader->follower map."""
    xml = _mimic_chain()
    full = rd.ReferenceRobot.from_urdf(xml)  # mimic ignored: 3 independent joints
    reduced = rd.ReferenceRobot.from_urdf(xml, mimic=True)
    assert full.joint_names == ['j1', 'j2', 'j3']
    assert reduced.joint_names == ['j1', 'j3']
    e = np.array([[1.0, 0.0], [-1.7, 0.0], [0.0, 1.0]])
    offset = np.array([0.0, 0.25, 0.0])
    q, qd, qdd = _random_state(np.random.default_rng(2), 2)
    wrench = np.arange(1.0, 7.0)
    _close(reduced.inverse_dynamics(q, qd, qdd, tip_wrench=wrench, tip_frame='l3'),
           e.T @ full.inverse_dynamics(e @ q + offset, e @ qd, e @ qdd,
                                       tip_wrench=wrench, tip_frame='l3'))


def test_locked_joints_are_frozen():
    """Locking j2 at 0.6 equals the free model at q2 = 0.6, qd2 = qdd2 = 0 without row 2."""
    xml = _mimic_chain()
    full = rd.ReferenceRobot.from_urdf(xml)
    locked = rd.ReferenceRobot.from_urdf(xml, locked_joints={'j2': 0.6})
    assert locked.joint_names == ['j1', 'j3']
    q, qd, qdd = _random_state(np.random.default_rng(3), 2)
    ins = lambda x, v: np.array([x[0], v, x[1]])  # noqa: E731
    _close(locked.inverse_dynamics(q, qd, qdd),
           full.inverse_dynamics(ins(q, 0.6), ins(qd, 0.0), ins(qdd, 0.0))[[0, 2]])
    # A locked leader locks its mimic followers too.
    both = rd.ReferenceRobot.from_urdf(xml, mimic=True, locked_joints={'j1': 0.1})
    assert both.joint_names == ['j3']
    _close(both.inverse_dynamics([0.2], [0.3], [0.4]),
           full.inverse_dynamics([0.1, -1.7 * 0.1 + 0.25, 0.2], [0, 0, 0.3], [0, 0, 0.4])[[2]])


def test_rejects_bad_input():
    """Wrong lengths, unknown frames and unsupported joints raise ValueError."""
    robot = rd.ReferenceRobot.from_urdf(uf.planar_2r_point_masses(1, 1, 1, 1))
    with pytest.raises(ValueError):
        robot.inverse_dynamics([0.0], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        robot.inverse_dynamics([0, 0], [0, 0], [0, 0], tip_wrench=np.ones(6), tip_frame='nope')
    floating = uf.robot_xml('f', [uf.link_xml('a'), uf.link_xml('b'),
                                  uf.joint_xml('j', 'floating', 'a', 'b')])
    with pytest.raises(ValueError):
        rd.ReferenceRobot.from_urdf(floating)
    two_roots = uf.robot_xml('r', [uf.link_xml('a'), uf.link_xml('b')])
    with pytest.raises(ValueError):
        rd.ReferenceRobot.from_urdf(two_roots)


def test_oracle_is_independent_of_pinocchio_and_the_package():
    """Importing the oracle and the factory pulls in neither pinocchio nor robot_dynamics_ros."""
    import pathlib
    import subprocess
    import sys

    code = ('import sys, reference_dynamics, urdf_factory; '
            'bad = [m for m in sys.modules if m.split(".")[0] in '
            '("pinocchio", "robot_dynamics_ros")]; '
            'assert not bad, bad')
    subprocess.run([sys.executable, '-c', code], check=True,
                   cwd=pathlib.Path(__file__).parent, timeout=60)


# ------------------------------------------------------------------------------------------
# Batches, friction, forward dynamics: built on the RNEA above, checked against it
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize('seed', range(3))
def test_batch_inverse_dynamics_equals_one_state_at_a_time(seed):
    """The batched recursion is the same arithmetic per row: equal to rounding (1e-12)."""
    rng = np.random.default_rng(900 + seed)
    urdf = uf.serial_chain(rng, ('revolute', 'prismatic', 'continuous', 'revolute'),
                           branch=True, mimic=True)
    robot = rd.ReferenceRobot.from_urdf(urdf, mimic=True)
    q, qd, qdd = (rng.uniform(-2.0, 2.0, (40, robot.dof)) for _ in range(3))
    gravity = rng.normal(size=3) * 5.0
    batch = robot.inverse_dynamics_batch(q, qd, qdd, gravity=gravity)
    rows = np.array([robot.inverse_dynamics(*state, gravity=gravity)
                     for state in zip(q, qd, qdd, strict=True)])
    _close(batch, rows)


def test_friction_torques_closed_form_with_a_mimic_follower():
    """Friction b qd + f sign(qd); a follower (multiplier k) adds k (b_f k qd + f_f sign(k qd))."""
    elements = [uf.link_xml('base_link'), uf.link_xml('a', uf.inertial_xml(1.0, (0.1, 0, 0))),
                uf.link_xml('b', uf.inertial_xml(1.0, (0.1, 0, 0))),
                uf.joint_xml('leader', 'revolute', 'base_link', 'a', axis=(0, 0, 1)),
                uf.joint_xml('follower', 'revolute', 'a', 'b', xyz=(0.2, 0, 0), axis=(0, 0, 1),
                             mimic=('leader', -2.0, 0.0))]
    urdf = uf.robot_xml('friction', elements)
    urdf = urdf.replace('<mimic', '<dynamics damping="0.5" friction="0.25"/><mimic')
    urdf = urdf.replace('<child link="a"/>', '<child link="a"/><dynamics damping="0.3" '
                        'friction="1.5"/>')
    robot = rd.ReferenceRobot.from_urdf(urdf, mimic=True)
    assert robot.joint_names == ['leader']
    for qd in (0.4, -0.7, 0.0):
        follower = -2.0 * qd
        expected = (0.3 * qd + 1.5 * np.sign(qd)
                    - 2.0 * (0.5 * follower + 0.25 * np.sign(follower)))
        _close(robot.friction_torques(np.array([qd])), [expected])


@pytest.mark.parametrize('seed', range(3))
def test_forward_dynamics_inverts_inverse_dynamics(seed):
    """FD(q, qd, ID(q, qd, qdd) + tau_f(qd)) = qdd (cond(M) x 1e-12 relative)."""
    rng = np.random.default_rng(950 + seed)
    urdf = uf.serial_chain(rng, ('revolute', 'revolute', 'prismatic'), mimic=True)
    urdf = urdf.replace('<limit', '<dynamics damping="0.2" friction="0.1"/><limit')
    robot = rd.ReferenceRobot.from_urdf(urdf, mimic=True)
    q, qd, qdd = _random_state(rng, robot.dof)
    tau = robot.inverse_dynamics(q, qd, qdd) + robot.friction_torques(qd)
    assert np.abs(robot.friction_torques(qd)).max() > 0.05  # the friction is really there
    cond = np.linalg.cond(robot.mass_matrix(q))
    _close(robot.forward_dynamics(q, qd, tau), qdd, rtol=1e-12 * cond)


def test_attach_payload_adds_its_weight_at_its_centre_of_mass():
    """2 kg welded 0.3 m out on Example 3's link 2: g += 2 g [L1 c1 + 0.3 c12, 0.3 c12]."""
    urdf = uf.planar_2r_point_masses(1.0, 1.0, 1.0, 1.0)
    robot = rd.ReferenceRobot.from_urdf(urdf)
    heavy = rd.ReferenceRobot.from_urdf(uf.attach_payload(urdf, 'link2', 2.0, (0.3, 0.0, 0.0),
                                                          (0.0,) * 6))
    q = np.array([0.4, -0.9])
    extra = heavy.gravity_torques(q) - robot.gravity_torques(q)
    # link2's frame sits at the end of link 1 (L1 = 1 m); the payload 0.3 m along link 2.
    lever = np.array([math.cos(q[0]) + 0.3 * math.cos(q.sum()), 0.3 * math.cos(q.sum())])
    _close(extra, 2.0 * uf.G0 * lever)
