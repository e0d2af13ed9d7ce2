"""Identities the dynamics core must satisfy on real robot models, at seeded random states.

Models: panda (prismatic finger with a ``<mimic>`` follower: the reduced ``GᵀMG`` path), panda
with locked fingers (plain ABA path), ur5, kinova (three continuous joints, nq ≠ nv) and
talos_reduced (32 joints, a tree). States: positions uniform within the URDF limits (continuous
joints in [−2π, 2π], beyond ±π on purpose), velocities and accelerations uniform in [−2, 2].

The comparison of every term against an independent RNEA lives in ``test_reference_rnea.py``;
here the core is checked against itself through identities that a wrong term breaks:
FD∘ID = identity, M symmetric positive definite, kinetic energy = ½ q̇ᵀ M q̇, h = c + g,
c quadratic in q̇, power balance (skew symmetry of Ṁ − 2C), payload = extra URDF link
(Steiner), linearity of payload blending and of gravity, batch = loop, friction and clamping.

Tolerances (all relative to the magnitude of the quantities involved, see ``_close``):

* ``TIGHT = 1e-10`` for identities between two evaluations of the same algorithm (rounding of a
  few hundred flops over ≤ 40 bodies is ≤ 1e-13 relative; a wrong term is ≥ 1e-3 relative).
* ``URDF_TOL = 1e-9`` where two different models are compared (payload vs. URDF link: a
  different order of the inertia sums; the URDF text holds 17 significant digits).
* Forward dynamics: see :func:`_fd_tolerance` (scaled by cond(M)).
"""

import math

import numpy as np
import pinocchio as pin
import pytest
import reference_dynamics as rd
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import (
    DynamicsError,
    RobotDynamics,
    TipWrench,
    clamp_to_limits,
)
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload, PayloadError

TIGHT = 1e-10
URDF_TOL = 1e-9
SEEDS = range(3)

#: case → (load_model kwargs, tip-wrench frame, payload frame).
CASES = {
    'panda_mimic': ({'robot': 'panda'}, 'panda_hand_tcp', 'panda_hand'),
    'panda_locked': (
        {'robot': 'panda', 'locked_joints': {'panda_finger_joint1': 0.02}},
        'panda_hand_tcp', 'panda_hand',
    ),
    'ur5': ({'robot': 'ur5'}, 'tool0', 'tool0'),
    'kinova': ({'robot': 'kinova'}, 'j2s6s200_end_effector', 'j2s6s200_link_6'),
    'talos_reduced': ({'robot': 'talos_reduced'}, 'gripper_left_base_link', 'arm_left_7_link'),
}
_LOADED = {}


def _loaded(case):
    if case not in _LOADED:
        _LOADED[case] = load_model(**CASES[case][0])
    return _LOADED[case]


def _dynamics(case, gravity=(0.0, 0.0, -9.81)):
    """Fresh RobotDynamics per test (it is stateful: payload, friction, armature)."""
    return RobotDynamics(_loaded(case), gravity=gravity)


def _no_friction(dyn):
    for name in dyn.model.names[1:]:
        dyn.set_friction(name, 0.0, 0.0)
    return dyn


def _close(actual, expected, rtol):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, rtol=0.0,
                               atol=rtol * (1.0 + np.max(np.abs(expected))))


def _state(dyn, rng):
    """Random (q, q̇, q̈) in ``dyn.joint_names`` order, q within the URDF limits."""
    lower, upper = np.full(dyn.dof, -math.pi), np.full(dyn.dof, math.pi)
    for k, name in enumerate(dyn.joint_names):
        if dyn.loaded.joint_types[name] == 'continuous':
            lower[k], upper[k] = -2.0 * math.pi, 2.0 * math.pi
            continue
        limits = dyn.loaded.limits[name]
        if math.isfinite(limits.lower) and math.isfinite(limits.upper):
            lower[k], upper[k] = limits.lower, limits.upper
    return (rng.uniform(lower, upper), rng.uniform(-2.0, 2.0, dyn.dof),
            rng.uniform(-2.0, 2.0, dyn.dof))


def _follower_multipliers(dyn):
    """Independent joint name → [(follower name, multiplier)] from the URDF <mimic> tags."""
    followers = {name: [] for name in dyn.joint_names}
    for mimic in dyn.loaded.mimic_joints:
        followers[mimic.leader].append((mimic.name, mimic.multiplier))
    return followers


def _load_everything(dyn, rng, payload_frame):
    """Set friction, armature (every model joint, mimic followers too) and a payload."""
    armature = {}
    for name in dyn.model.names[1:]:
        dyn.set_friction(name, viscous=rng.uniform(0.1, 2.0), coulomb=rng.uniform(0.1, 3.0))
        armature[name] = rng.uniform(0.01, 0.5)
        dyn.set_armature(name, armature[name])
    dyn.set_payload(Payload(2.5, (0.02, -0.03, 0.07), uf.random_inertia(rng, 0.01),
                            payload_frame))
    return armature


def _fd_tolerance(mass, tau, qdd):
    """Absolute tolerance (rad/s², m/s²) for comparing forward dynamics with the exact q̈.

    ID and FD are each backward stable: they return the exact answer of a problem whose torques
    are perturbed by δτ with ‖δτ‖ ≲ n·ε·(‖τ‖ + ‖M‖‖q̈‖) (the large terms τ, h, Jᵀ F cancel
    into M q̈, so the error scales with them, not with M q̈). Solving with M amplifies δτ by
    ‖M⁻¹‖ = cond(M)/‖M‖, so ‖δq̈‖ ≲ n·ε·cond(M)·(‖q̈‖ + ‖τ‖/‖M‖). n·ε for n ≤ 32 and ~40
    bodies is < 1e-13; 1e-12 keeps a margin. Here cond(M) is 1e2..1e4, so the tolerance is
    1e-9..1e-7 of max|q̈| (observed errors ≤ 2e-13 rad/s²), while a real error (a missing
    term) is O(1) relative to q̈.
    """
    norm = np.linalg.norm(mass, 2)
    return 1e-12 * np.linalg.cond(mass) * (np.max(np.abs(qdd)) + np.max(np.abs(tau)) / norm)


# ------------------------------------------------------------------ forward ∘ inverse


@pytest.mark.parametrize('seed', SEEDS)
@pytest.mark.parametrize('case', CASES)
def test_forward_dynamics_inverts_inverse_dynamics(case, seed):
    """FD(q, q̇, ID(q, q̇, q̈)) = q̈, plain and with friction, armature, payload, tip wrench."""
    rng = np.random.default_rng(seed)
    dyn = _dynamics(case)
    q, qd, qdd = _state(dyn, rng)
    tau = dyn.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(dyn.forward_dynamics(q, qd, tau), qdd, rtol=0.0,
                               atol=_fd_tolerance(dyn.mass_matrix(q), tau, qdd))

    _, tip_frame, payload_frame = CASES[case]
    _load_everything(dyn, rng, payload_frame)
    wrench = TipWrench(tip_frame, tuple(rng.normal(size=6) * 20.0))
    tau_loaded = dyn.inverse_dynamics(q, qd, qdd, tip_wrench=wrench)
    # Each addition changes the torques (else this half would not test them).
    assert np.max(np.abs(tau_loaded - tau)) > 1e-2
    acc = dyn.forward_dynamics(q, qd, tau_loaded, tip_wrench=wrench)
    np.testing.assert_allclose(acc, qdd, rtol=0.0,
                               atol=_fd_tolerance(dyn.mass_matrix(q), tau_loaded, qdd))


# ------------------------------------------------------------------ mass matrix


@pytest.mark.parametrize('case', CASES)
def test_mass_matrix_symmetric_positive_definite_and_armature_on_diagonal(case):
    """M = Mᵀ > 0; with armature, M + diag(armature) (followers fold in with multiplier²)."""
    rng = np.random.default_rng(7)
    dyn = _dynamics(case)
    q, _, _ = _state(dyn, rng)
    mass = dyn.mass_matrix(q)
    assert mass.shape == (dyn.dof, dyn.dof)
    np.testing.assert_array_equal(mass, mass.T)  # mirrored triangle: exactly symmetric
    assert np.linalg.eigvalsh(mass).min() > 0.0
    np.linalg.cholesky(mass)

    armature = {name: rng.uniform(0.01, 0.5) for name in dyn.model.names[1:]}
    for name, value in armature.items():
        dyn.set_armature(name, value)
    expected_diagonal = np.array([
        armature[name] + sum(mult**2 * armature[follower]
                             for follower, mult in _follower_multipliers(dyn)[name])
        for name in dyn.joint_names
    ])
    with_armature = dyn.mass_matrix(q)
    _close(with_armature, mass + np.diag(expected_diagonal), TIGHT)
    np.testing.assert_array_equal(with_armature, with_armature.T)
    assert np.linalg.eigvalsh(with_armature).min() > np.linalg.eigvalsh(mass).min()


def test_armature_rejects_bad_values():
    dyn = _dynamics('ur5')
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(DynamicsError):
            dyn.set_armature('shoulder_pan_joint', bad)
    with pytest.raises(DynamicsError, match='unknown joint'):
        dyn.set_armature('no_such_joint', 0.1)


# ------------------------------------------------------------------ energy


@pytest.mark.parametrize('seed', SEEDS)
@pytest.mark.parametrize('case', CASES)
def test_kinetic_energy_is_quadratic_form_and_sum_over_links(case, seed):
    """½ q̇ᵀ M q̇ = kinetic_energy = Σ_links ½ Vᵀ G V (independent numpy oracle).

    With armature the rotors add ½ Σ armature·v² (v of every model joint, followers included).
    """
    rng = np.random.default_rng(seed)
    dyn = _dynamics(case)
    q, qd, _ = _state(dyn, rng)
    oracle = rd.ReferenceRobot.from_urdf(dyn.loaded.urdf_xml, mimic=True,
                                         locked_joints=dyn.loaded.locked_joints)
    to_oracle = [dyn.joint_names.index(name) for name in oracle.joint_names]
    links_energy = oracle.kinetic_energy(q[to_oracle], qd[to_oracle])
    quadratic_form = 0.5 * qd @ dyn.mass_matrix(q) @ qd
    assert links_energy > 0.0
    _close(quadratic_form, links_energy, URDF_TOL)
    _close(dyn.kinetic_energy(q, qd), links_energy, URDF_TOL)

    armature = {name: rng.uniform(0.01, 0.5) for name in dyn.model.names[1:]}
    for name, value in armature.items():
        dyn.set_armature(name, value)
    rotors = 0.0
    for k, name in enumerate(dyn.joint_names):
        rotors += 0.5 * armature[name] * qd[k] ** 2
        for follower, mult in _follower_multipliers(dyn)[name]:
            rotors += 0.5 * armature[follower] * (mult * qd[k]) ** 2
    _close(dyn.kinetic_energy(q, qd), links_energy + rotors, URDF_TOL)
    _close(0.5 * qd @ dyn.mass_matrix(q) @ qd, links_energy + rotors, URDF_TOL)


def test_kinetic_energy_from_pinocchio_body_velocities():
    """Σ ½ Vᵢᵀ Gᵢ Vᵢ with Vᵢ = data.v[i] (body twist) and Gᵢ = model.inertias[i] (kinova)."""
    rng = np.random.default_rng(3)
    dyn = _dynamics('kinova')
    q, qd, _ = _state(dyn, rng)
    model, data = dyn.model, dyn.model.createData()
    pin.forwardKinematics(model, data, dyn.layout.configuration(q), dyn.layout.full_velocities(qd))
    links_energy = sum(
        0.5 * data.v[i].vector @ model.inertias[i].matrix() @ data.v[i].vector
        for i in range(1, model.njoints)
    )
    _close(dyn.kinetic_energy(q, qd), links_energy, TIGHT)


@pytest.mark.parametrize('case', CASES)
def test_power_balance_along_a_trajectory(case):
    """d/dt KE = q̇ᵀ(τ − g) along q(t) (τ = ID without friction): q̇ᵀ(Ṁ − 2C)q̇ = 0.

    ``τ − g = M q̈ + c``, so the identity holds iff ½ q̇ᵀ Ṁ q̇ = q̇ᵀ c, the skew symmetry of
    Ṁ − 2C. Checked with armature set, so the rotors' energy is part of it too.

    d/dt KE by the 4th-order central difference with step h = 1e-3 s: truncation error
    h⁴/30·|KE⁽⁵⁾| with |KE⁽⁵⁾| ≲ (2ω)⁵·KE_scale ≈ 250·KE_scale for ω ≤ 1.5 rad/s, i.e.
    ≲ 1e-11·KE_scale; rounding 1.5·ε·KE/h ≈ 3e-13·KE. Tolerance 1e-8 × the power scale
    Σ|q̇ᵢ (τ − g)ᵢ| (+ KE·ω) leaves a wide margin; a wrong Coriolis term (e.g. C instead of
    ½C) breaks it by O(1) of that scale.
    """
    rng = np.random.default_rng(11)
    dyn = _no_friction(_dynamics(case))
    for name in dyn.model.names[1:]:
        dyn.set_armature(name, rng.uniform(0.01, 0.2))
    q0, _, _ = _state(dyn, rng)
    amplitude = rng.uniform(0.2, 0.6, dyn.dof)
    omega = rng.uniform(0.5, 1.5, dyn.dof)
    phase = rng.uniform(0.0, 2.0 * math.pi, dyn.dof)

    def trajectory(t):
        angle = omega * t + phase
        return (q0 + amplitude * np.sin(angle), amplitude * omega * np.cos(angle),
                -amplitude * omega**2 * np.sin(angle))

    def energy(t):
        q, qd, _ = trajectory(t)
        return dyn.kinetic_energy(q, qd)

    step = 1e-3
    for t in (0.0, 0.7, 1.9):
        q, qd, qdd = trajectory(t)
        power_terms = qd * (dyn.inverse_dynamics(q, qd, qdd) - dyn.gravity_torques(q))
        energy_rate = (-energy(t + 2 * step) + 8 * energy(t + step) - 8 * energy(t - step)
                       + energy(t - 2 * step)) / (12 * step)
        scale = np.abs(power_terms).sum() + energy(t) * omega.max()
        assert abs(energy_rate - power_terms.sum()) <= 1e-8 * scale, (energy_rate, scale)


# ------------------------------------------------------------------ bias terms


@pytest.mark.parametrize('seed', SEEDS)
@pytest.mark.parametrize('case', CASES)
def test_bias_is_coriolis_plus_gravity_and_coriolis_is_quadratic(case, seed):
    """Bias h = c + g; c(q, 0) = 0; c(q, 2q̇) = 4 c(q, q̇); c(q, −q̇) = c(q, q̇); ID = M q̈ + h."""
    rng = np.random.default_rng(seed)
    dyn = _no_friction(_dynamics(case))
    q, qd, qdd = _state(dyn, rng)
    coriolis = dyn.coriolis_torques(q, qd)
    gravity = dyn.gravity_torques(q)
    assert np.max(np.abs(coriolis)) > 1e-3  # nonzero, else the scaling checks are empty
    _close(dyn.bias_torques(q, qd), coriolis + gravity, TIGHT)
    _close(dyn.coriolis_torques(q, np.zeros(dyn.dof)), np.zeros(dyn.dof), TIGHT * (
        1.0 + np.max(np.abs(gravity))))  # c = nle − g: rounding of g remains
    _close(dyn.coriolis_torques(q, 2.0 * qd), 4.0 * coriolis, TIGHT)
    _close(dyn.coriolis_torques(q, -qd), coriolis, TIGHT)
    _close(dyn.inverse_dynamics(q, qd, qdd), dyn.mass_matrix(q) @ qdd + coriolis + gravity,
           TIGHT)


# ------------------------------------------------------------------ gravity


@pytest.mark.parametrize('case', CASES)
def test_gravity_flip_zero_and_linearity(case):
    """Gravity torques g flip exactly with the gravity vector, vanish without it, are linear."""
    rng = np.random.default_rng(5)
    dyn = _dynamics(case)
    q, _, _ = _state(dyn, rng)
    down = dyn.gravity_torques(q)
    assert np.max(np.abs(down)) > 1.0
    dyn.set_gravity((0.0, 0.0, 9.81))
    # Negating the base acceleration negates every intermediate of RNEA exactly (IEEE rounding
    # is symmetric), so this is bit-exact.
    np.testing.assert_array_equal(dyn.gravity_torques(q), -down)
    np.testing.assert_array_equal(dyn.gravity, [0.0, 0.0, 9.81])
    dyn.set_gravity((0.0, 0.0, 0.0))
    np.testing.assert_array_equal(dyn.gravity_torques(q), np.zeros(dyn.dof))
    sideways = (3.0, -4.0, 0.0)
    dyn.set_gravity(sideways)
    g_side = dyn.gravity_torques(q)
    dyn.set_gravity((3.0, -4.0, -9.81))
    _close(dyn.gravity_torques(q), g_side + down, TIGHT)
    for bad in ((0.0, 0.0), (0.0, math.nan, 0.0), (math.inf, 0.0, 0.0)):
        with pytest.raises(DynamicsError):
            dyn.set_gravity(bad)


# ------------------------------------------------------------------ payload


def _rotation_rpy(rpy):
    return rd.rpy_matrix(rpy)


def _urdf_with_link(urdf_xml, parent_link, payload, joint_xyz, joint_rpy):
    """The URDF plus the payload as a link fixed to ``parent_link`` at (joint_xyz, joint_rpy).

    The payload's com c and inertia I_c are given in the parent link's frame {p}; the new link
    {n} sits at T_pn = (R, p0), so in {n}: com Rᵀ(c − p0) and inertia Rᵀ I_c R (same body,
    other coordinates). Pinocchio then merges it into the parent body by Steiner's theorem.
    """
    rotation = _rotation_rpy(joint_rpy)
    com_new = rotation.T @ (np.asarray(payload.com) - np.asarray(joint_xyz))
    inertia_new = rotation.T @ payload.inertia_about_com() @ rotation
    inertia6 = (inertia_new[0, 0], inertia_new[0, 1], inertia_new[0, 2], inertia_new[1, 1],
                inertia_new[1, 2], inertia_new[2, 2])
    extra = (
        uf.joint_xml('test_payload_joint', 'fixed', parent_link, 'test_payload_link',
                     xyz=joint_xyz, rpy=joint_rpy)
        + uf.link_xml('test_payload_link', uf.inertial_xml(payload.mass, com_new,
                                                           inertia=inertia6))
    )
    head, closing, tail = urdf_xml.rpartition('</robot>')
    assert closing, 'URDF without </robot>'
    return head + extra + closing + tail


@pytest.mark.parametrize('case', ['panda_mimic', 'ur5', 'kinova', 'talos_reduced'])
def test_payload_equals_fixed_urdf_link(case):
    """set_payload(Payload(m, c, I, frame)) = the same body as a fixed URDF link on ``frame``."""
    rng = np.random.default_rng(17)
    _, _, frame = CASES[case]
    payload = Payload(1.7, tuple(rng.uniform(-0.1, 0.1, 3)), uf.random_inertia(rng, 0.01), frame)
    dyn = _dynamics(case)
    dyn.set_payload(payload)
    urdf = _urdf_with_link(dyn.loaded.urdf_xml, frame, payload,
                           rng.uniform(-0.05, 0.05, 3), rng.uniform(-math.pi, math.pi, 3))
    reference = RobotDynamics(load_model(urdf_xml=urdf))
    assert reference.joint_names == dyn.joint_names
    bare = _dynamics(case)
    for _ in range(2):
        q, qd, qdd = _state(dyn, rng)
        assert np.max(np.abs(dyn.gravity_torques(q) - bare.gravity_torques(q))) > 1e-2
        _close(dyn.gravity_torques(q), reference.gravity_torques(q), URDF_TOL)
        _close(dyn.mass_matrix(q), reference.mass_matrix(q), URDF_TOL)
        _close(dyn.inverse_dynamics(q, qd, qdd), reference.inverse_dynamics(q, qd, qdd),
               URDF_TOL)
        _close(dyn.kinetic_energy(q, qd), reference.kinetic_energy(q, qd), URDF_TOL)
    dyn.set_payload(None)
    np.testing.assert_array_equal(dyn.gravity_torques(q), bare.gravity_torques(q))


@pytest.mark.parametrize('case', ['panda_mimic', 'kinova'])
def test_payload_blend_is_linear(case):
    """Torques at blend α are (1 − α)·τ(p1) + α·τ(p2): dynamics is linear in the inertias.

    g, M and ID are linear in the inertial parameters (m, m·c, I), and blending scales those,
    so this is exact up to rounding (TIGHT).
    """
    rng = np.random.default_rng(23)
    dyn = _dynamics(case)
    _, tip_frame, payload_frame = CASES[case]
    first = Payload(1.2, (0.0, 0.01, 0.05), uf.random_inertia(rng, 0.01), payload_frame)
    second = Payload(3.0, (0.04, -0.02, 0.1), uf.random_inertia(rng, 0.02), tip_frame)
    q, qd, qdd = _state(dyn, rng)

    def terms():
        return (dyn.gravity_torques(q), dyn.mass_matrix(q), dyn.inverse_dynamics(q, qd, qdd))

    dyn.set_payload(first)
    terms_first = terms()
    dyn.set_payload(second)
    terms_second = terms()
    alpha = 0.3
    dyn.set_payloads(((first, 1.0 - alpha), (second, alpha)))
    for blended, t_first, t_second in zip(terms(), terms_first, terms_second, strict=True):
        _close(blended, (1.0 - alpha) * t_first + alpha * t_second, TIGHT)
    assert np.max(np.abs(terms_first[0] - terms_second[0])) > 1e-2

    dyn.set_payloads(((first, 1.0), (second, 0.0)))
    for ends, t_first in zip(terms(), terms_first, strict=True):
        _close(ends, t_first, TIGHT)


def test_rejected_payload_keeps_the_previous_one():
    dyn = _dynamics('ur5')
    q = np.array([0.1, -1.2, 0.8, -0.4, 1.1, 0.3])
    good = Payload(2.0, (0.0, 0.0, 0.05), (0.01, 0.0, 0.0, 0.01, 0.0, 0.01), 'tool0')
    dyn.set_payload(good)
    expected = dyn.gravity_torques(q)
    with pytest.raises(DynamicsError, match='not a frame'):
        dyn.set_payload(Payload(1.0, frame='no_such_frame'))
    with pytest.raises(PayloadError):
        dyn.set_payload(Payload(-1.0, frame='tool0'))
    with pytest.raises(PayloadError, match='weight'):
        dyn.set_payloads(((good, 1.5),))
    np.testing.assert_array_equal(dyn.gravity_torques(q), expected)
    assert dyn.payloads == ((good, 1.0),)


# ------------------------------------------------------------------ batches


@pytest.mark.parametrize('count', [1, 7])
@pytest.mark.parametrize('threads', [1, 2])
@pytest.mark.parametrize('case', ['panda_mimic', 'panda_locked', 'kinova'])
def test_batches_equal_the_loop(case, threads, count):
    """forward/inverse_dynamics_batch = per-point calls (1e-12 relative), friction included.

    The compiled batch runs the same ABA/RNEA on the same numbers, so only the order of a few
    additions (friction) may differ: 1e-12 relative is ~5000 ulp of margin.
    """
    rng = np.random.default_rng(29)
    dyn = _dynamics(case)
    for name in dyn.model.names[1:]:
        dyn.set_friction(name, viscous=rng.uniform(0.1, 1.0), coulomb=rng.uniform(0.1, 1.0))
    states = [_state(dyn, rng) for _ in range(count)]
    positions, velocities, accelerations = (np.array(col) for col in zip(*states, strict=True))
    torques = dyn.inverse_dynamics_batch(positions, velocities, accelerations, threads=threads)
    assert torques.shape == (count, dyn.dof)
    loop_torques = np.array([dyn.inverse_dynamics(*state) for state in states])
    _close(torques, loop_torques, 1e-12)
    efforts = torques + rng.normal(size=torques.shape)
    loop_acc = np.array([dyn.forward_dynamics(q, qd, tau)
                         for q, qd, tau in zip(positions, velocities, efforts, strict=True)])
    batch_acc = dyn.forward_dynamics_batch(positions, velocities, efforts, threads=threads)
    assert batch_acc.shape == (count, dyn.dof)
    _close(batch_acc, loop_acc, 1e-12)


def test_batch_after_model_change_and_bad_shapes():
    """The thread pool follows payload/armature changes; wrong shapes raise; N = 0 is empty."""
    rng = np.random.default_rng(31)
    dyn = _dynamics('ur5')
    states = [_state(dyn, rng) for _ in range(3)]
    positions, velocities, accelerations = (np.array(col) for col in zip(*states, strict=True))
    changes = (lambda: dyn.set_armature('elbow_joint', 0.4),
               lambda: dyn.set_payload(Payload(3.0, (0.0, 0.0, 0.1), (0.0,) * 6, 'tool0')),
               lambda: dyn.set_gravity((0.0, 9.81, 0.0)))
    for change in changes:
        before = dyn.inverse_dynamics_batch(positions, velocities, accelerations, threads=2)
        change()
        loop = np.array([dyn.inverse_dynamics(*state) for state in states])
        assert np.max(np.abs(loop - before)) > 1e-2
        _close(dyn.inverse_dynamics_batch(positions, velocities, accelerations, threads=2), loop,
               1e-12)
    assert dyn.forward_dynamics_batch(np.zeros((0, 6)), np.zeros((0, 6)),
                                      np.zeros((0, 6))).shape == (0, 6)
    with pytest.raises(DynamicsError, match='shape'):
        dyn.inverse_dynamics_batch(positions, velocities[:2], accelerations)
    with pytest.raises(DynamicsError, match='shape'):
        dyn.forward_dynamics_batch(positions[:, :5], velocities[:, :5], accelerations[:, :5])


# ------------------------------------------------------------------ friction, clamping


def test_friction_torques_hand_numbers():
    """Module docstring example: b = 0.5, f_c = 2, q̇ = −0.1 → −0.05 − 2 = −2.05 N·m."""
    dyn = _dynamics('ur5')
    dyn.set_friction('elbow_joint', viscous=0.5, coulomb=2.0)
    dyn.set_friction('wrist_1_joint', viscous=0.5)
    velocities = np.array([1.0, 0.0, -0.1, 0.3, 0.0, 0.0])
    expected = np.array([0.0, 0.0, -2.05, 0.15, 0.0, 0.0])
    np.testing.assert_allclose(dyn.friction_torques(velocities), expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(dyn.friction_torques(np.zeros(6)), np.zeros(6))  # sign(0)=0
    with pytest.raises(DynamicsError):
        dyn.set_friction('elbow_joint', viscous=-1.0)
    with pytest.raises(DynamicsError):
        dyn.set_friction('elbow_joint', coulomb=math.nan)
    with pytest.raises(DynamicsError, match='unknown joint'):
        dyn.set_friction('no_such_joint', viscous=1.0)


def test_panda_urdf_friction_folds_the_follower_onto_the_leader():
    """The mimic follower's URDF damping adds to its leader's (virtual work, multiplier 1).

    Panda URDF: damping 0.003 N·m·s/rad on the arm, 0.3 N·s/m on both fingers → 0.6 N·s/m on
    panda_finger_joint1.
    """
    dyn = _dynamics('panda_mimic')
    velocities = np.array([1.0, -2.0, 0.0, 0.5, 0.0, 0.0, 1.0, 0.1])
    expected = np.array([0.003, -0.006, 0.0, 0.0015, 0.0, 0.0, 0.003, 0.06])
    np.testing.assert_allclose(dyn.friction_torques(velocities), expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize('case', ['panda_mimic', 'ur5'])
def test_friction_is_the_difference_in_inverse_and_forward_dynamics(case):
    """ID(friction) − ID(no friction) = τ_f(q̇); FD(ID) = q̈ with friction on."""
    rng = np.random.default_rng(37)
    dyn = _dynamics(case)
    frictionless = _no_friction(_dynamics(case))
    for name in dyn.model.names[1:]:
        dyn.set_friction(name, viscous=rng.uniform(0.1, 2.0), coulomb=rng.uniform(0.1, 3.0))
    q, qd, qdd = _state(dyn, rng)
    tau = dyn.inverse_dynamics(q, qd, qdd)
    _close(tau - frictionless.inverse_dynamics(q, qd, qdd), dyn.friction_torques(qd), TIGHT)
    np.testing.assert_allclose(dyn.forward_dynamics(q, qd, tau), qdd, rtol=0.0,
                               atol=_fd_tolerance(dyn.mass_matrix(q), tau, qdd))
    # The same torque without friction accelerates more along q̇ (friction dissipates).
    acc_free = frictionless.forward_dynamics(q, qd, tau)
    assert qd @ frictionless.mass_matrix(q) @ (acc_free - qdd) > 0.0


def test_clamp_to_limits_hand_numbers():
    limits = np.array([1.0, 2.0, math.inf, 5.0])
    clamped, saturated = clamp_to_limits(np.array([0.5, -3.0, 1e9, 5.0]), limits)
    np.testing.assert_array_equal(clamped, [0.5, -2.0, 1e9, 5.0])
    np.testing.assert_array_equal(saturated, [False, True, False, False])  # |5| = 5: not over
    torques = np.array([-1.0, 2.0, -7.0, 0.0])
    clamped, saturated = clamp_to_limits(torques, limits)
    np.testing.assert_array_equal(clamped, torques)
    assert not saturated.any()
    clamped, saturated = clamp_to_limits(np.array([9.0, 9.0, 9.0, -9.0]), limits)
    np.testing.assert_array_equal(clamped, [1.0, 2.0, 9.0, -5.0])
    np.testing.assert_array_equal(saturated, [True, True, False, True])


def test_effort_limits_come_from_the_urdf():
    """UR5 URDF: 150 N·m on the three big joints, 28 N·m on the wrist."""
    np.testing.assert_array_equal(_dynamics('ur5').effort_limits, [150, 150, 150, 28, 28, 28])
