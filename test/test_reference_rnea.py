"""The package's dynamics core agrees with the independent reference RNEA on real robot models.

The reference (:mod:`reference_dynamics`) is the lecture notes' twist-wrench recursive
Newton-Euler, written with numpy on the raw URDF; the package uses pinocchio through
``load_model`` -> ``RobotDynamics``. Agreement on example-robot-data arms (panda: mimic finger;
kinova: continuous joints; ur5; xarm7; talos_left_arm; z1; baxter: a tree) and on random chains
with odd geometry (rpy everywhere, non-unit axes, trees, shuffled names, mimic with
multiplier/offset) is checked for M, c, g, h, inverse dynamics with and without a tip wrench,
kinetic energy and forward dynamics.

Friction: the notes' model is friction-free; the package adds URDF ``<dynamics>`` friction. The
rigid-body comparisons zero it (``set_friction``), and :func:`test_urdf_friction_is_added`
checks the difference separately.

Tolerance: ``1e-9 * (1 + max|expected|)``. Both sides compute the same quantity in double
precision by different but exact algorithms; rounding over up to ~30 bodies of 6x6 products
stays below ~1e-13 relative (observed: <= 3e-14). 1e-9 keeps a wide margin while any modelling
difference -- a mis-placed inertia, a sign, a wrong frame for the wrench -- is >= 1e-3 relative.
Forward dynamics solves with M: a relative error eps_rel of M and tau - h becomes at most
cond(M) * eps_rel in qdd, so its tolerance is ``1e-12 * cond(M)`` relative (cond(M) is 1e2..5e3
here; observed errors are ~1e-17 relative to max|qdd|).
"""

import math
import xml.etree.ElementTree as ET  # noqa: N817

import numpy as np
import pytest
import reference_dynamics as rd
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model

TOL = 1e-9
FD_TOL = 1e-12  # times cond(M), see module docstring
ROBOTS = ['panda', 'ur5', 'kinova', 'xarm7', 'talos_left_arm', 'z1', 'baxter']
SEEDS = range(3)


def _close(actual, expected, rtol=TOL):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, rtol=0.0,
                               atol=rtol * (1.0 + np.max(np.abs(expected))))


class Pair:
    """The package model and the reference model of one URDF, with index maps by joint name."""

    def __init__(self, loaded, gravity=(0.0, 0.0, -9.81), locked=None, friction=False):
        self.loaded = loaded
        self.dyn = RobotDynamics(loaded, gravity=gravity)
        if not friction:
            for name in self.dyn.model.names[1:]:
                self.dyn.set_friction(name, 0.0, 0.0)
        self.gravity = np.asarray(gravity, dtype=float)
        self.ref = rd.ReferenceRobot.from_urdf(loaded.urdf_xml, mimic=True, locked_joints=locked)
        names = list(self.dyn.joint_names)
        assert sorted(names) == sorted(self.ref.joint_names)
        # ref vector -> package order
        self.perm = np.array([self.ref.joint_names.index(n) for n in names], dtype=int)

    def to_pkg(self, x):
        return np.asarray(x)[self.perm]

    def state(self, rng):
        """Random (q, qd, qdd) in the reference order; q within finite URDF limits."""
        lower = np.full(self.ref.dof, -math.pi)
        upper = np.full(self.ref.dof, math.pi)
        for k, name in enumerate(self.ref.joint_names):
            lim = self.loaded.limits.get(name)
            if lim is not None and math.isfinite(lim.lower) and math.isfinite(lim.upper):
                lower[k], upper[k] = lim.lower, lim.upper
        return (rng.uniform(lower, upper), rng.uniform(-2.0, 2.0, self.ref.dof),
                rng.uniform(-2.0, 2.0, self.ref.dof))

    def tip_frames(self, rng):
        """Link frames (leaf, random) and a random joint frame, avoiding ambiguous names."""
        ambiguous = set(self.ref.link_names) & set(self.ref.joint_child)
        links = [n for n in self.ref.link_names[1:] if n not in ambiguous]
        joints = [n for n in self.ref.joint_child if n not in ambiguous]
        return [(links[-1], links[-1]),
                (str(rng.choice(links)),) * 2,
                (j := str(rng.choice(joints)), self.ref.joint_child[j])]


_LOADED = {}


def _robot(name):
    if name not in _LOADED:
        _LOADED[name] = load_model(robot=name)
    return _LOADED[name]


def _check_all_terms(pair, rng):
    ref, dyn, to_pkg = pair.ref, pair.dyn, pair.to_pkg
    q, qd, qdd = pair.state(rng)
    qp, qdp, qddp = to_pkg(q), to_pkg(qd), to_pkg(qdd)
    g = pair.gravity
    mass_ref = ref.mass_matrix(q)[np.ix_(pair.perm, pair.perm)]
    _close(dyn.mass_matrix(qp), mass_ref)
    _close(dyn.gravity_torques(qp), to_pkg(ref.gravity_torques(q, gravity=g)))
    _close(dyn.coriolis_torques(qp, qdp), to_pkg(ref.coriolis_torques(q, qd)))
    bias_ref = to_pkg(ref.inverse_dynamics(q, qd, np.zeros(ref.dof), gravity=g))
    _close(dyn.bias_torques(qp, qdp), bias_ref)
    tau_ref = to_pkg(ref.inverse_dynamics(q, qd, qdd, gravity=g))
    _close(dyn.inverse_dynamics(qp, qdp, qddp), tau_ref)
    _close(dyn.kinetic_energy(qp, qdp), ref.kinetic_energy(q, qd))
    for pkg_frame, ref_link in pair.tip_frames(rng):
        wrench = rng.normal(size=6) * 20.0
        expected = to_pkg(ref.inverse_dynamics(q, qd, qdd, gravity=g, tip_wrench=wrench,
                                               tip_frame=ref_link))
        actual = dyn.inverse_dynamics(qp, qdp, qddp,
                                      tip_wrench=TipWrench(pkg_frame, tuple(wrench)))
        _close(actual, expected)
    # Forward dynamics: qdd = M^-1 (tau - h), solved from the reference M and h.
    tau = to_pkg(ref.inverse_dynamics(q, qd, qdd, gravity=g)) + rng.normal(size=ref.dof)
    expected_acc = np.linalg.solve(mass_ref, tau - bias_ref)
    _close(dyn.forward_dynamics(qp, qdp, tau), expected_acc,
           rtol=FD_TOL * np.linalg.cond(mass_ref))


@pytest.mark.parametrize('seed', SEEDS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_example_robot_matches_reference(robot, seed):
    """All dynamics terms of an example-robot-data model equal the reference RNEA."""
    pair = Pair(_robot(robot))
    # Both use pinocchio's/urdfdom's depth-first order (siblings sorted by joint name).
    assert list(pair.dyn.joint_names) == pair.ref.joint_names
    _check_all_terms(pair, np.random.default_rng(seed))


@pytest.mark.parametrize('robot', ['panda', 'kinova', 'z1'])
def test_example_robot_other_gravity(robot):
    """A non-default gravity vector (tilted base) is applied as the notes' Vd_0 = (0, -g)."""
    rng = np.random.default_rng(42)
    gravity = rng.normal(size=3) * 5.0
    _check_all_terms(Pair(_robot(robot), gravity=tuple(gravity)), rng)


def test_panda_mimic_finger():
    """panda_finger_joint2 mimics joint1: one coordinate, its torque folded onto the leader."""
    pair = Pair(_robot('panda'))
    assert 'panda_finger_joint2' not in pair.dyn.joint_names
    assert pair.dyn.joint_names[-1] == 'panda_finger_joint1'
    _check_all_terms(pair, np.random.default_rng(7))


@pytest.mark.parametrize('locked', [
    {'panda_finger_joint1': 0.02},
    {'panda_joint3': 0.4, 'panda_joint7': -1.0},
])
def test_panda_locked_joints(locked):
    """Locked joints (and a locked mimic leader's follower) match the reference's locking."""
    loaded = load_model(robot='panda', locked_joints=locked)
    pair = Pair(loaded, locked=locked)
    assert not set(locked) & set(pair.dyn.joint_names)
    _check_all_terms(pair, np.random.default_rng(8))


def test_kinova_continuous_angle_wraps():
    """Continuous joints take angles: q and q + 2 pi give the same torques."""
    pair = Pair(_robot('kinova'))
    rng = np.random.default_rng(9)
    q, qd, qdd = pair.state(rng)
    mask = pair.dyn.layout.continuous_mask
    assert mask.any()
    shifted = pair.to_pkg(q) + 2.0 * math.pi * mask
    _close(pair.dyn.inverse_dynamics(shifted, pair.to_pkg(qd), pair.to_pkg(qdd)),
           pair.to_pkg(pair.ref.inverse_dynamics(q, qd, qdd)))


CHAINS = [
    dict(joint_types=('revolute', 'continuous', 'prismatic')),
    dict(joint_types=('revolute', 'prismatic', 'continuous', 'revolute'), unit_axes=True),
    dict(joint_types=('continuous', 'revolute', 'revolute'), branch=True, shuffle_names=True),
    dict(joint_types=('revolute', 'revolute', 'prismatic', 'revolute'), fixed_joints=False,
         branch=True, shuffle_names=True),
    dict(joint_types=('revolute', 'prismatic', 'revolute'), mimic=True),
    dict(joint_types=('revolute', 'revolute', 'continuous', 'prismatic'), mimic=True,
         branch=True, shuffle_names=True),
]


@pytest.mark.parametrize('seed', range(4))
@pytest.mark.parametrize('options', CHAINS, ids=lambda o: '-'.join(
    k for k, v in o.items() if v is True) or 'plain')
def test_random_chain_matches_reference(options, seed):
    """Arbitrary geometry: rpy on joints and inertials, non-unit axes, trees, mimic."""
    rng = np.random.default_rng(500 + seed)
    urdf = uf.serial_chain(rng, **options)
    pair = Pair(load_model(urdf_xml=urdf))
    assert list(pair.dyn.joint_names) == pair.ref.joint_names
    _check_all_terms(pair, rng)


def _urdf_friction(urdf_xml):
    """``{joint: (damping, friction)}`` from the URDF ``<dynamics>`` tags."""
    out = {}
    for joint in ET.fromstring(urdf_xml).findall('joint'):
        dyn = joint.find('dynamics')
        if dyn is not None and joint.get('type') != 'fixed':
            out[joint.get('name')] = (float(dyn.get('damping', 0.0)),
                                      float(dyn.get('friction', 0.0)))
    return out


@pytest.mark.parametrize('robot', ['xarm7', 'z1', 'panda'])
def test_urdf_friction_is_added(robot):
    """Package ID - reference ID == b qd + f_c sign(qd) per joint, folded through mimic."""
    loaded = _robot(robot)
    pair = Pair(loaded, friction=True)
    rng = np.random.default_rng(10)
    q, qd, qdd = pair.state(rng)
    expected = pair.ref.inverse_dynamics(q, qd, qdd)
    index = {n: k for k, n in enumerate(pair.ref.joint_names)}
    mimic = {m.name: m for m in loaded.mimic_joints}
    friction = _urdf_friction(loaded.urdf_xml)
    assert any(b or f for b, f in friction.values())
    for name, (damping, coulomb) in friction.items():
        if name in mimic:
            k, mult = index[mimic[name].leader], mimic[name].multiplier
        else:
            k, mult = index[name], 1.0
        velocity = mult * qd[k]
        expected[k] += mult * (damping * velocity + coulomb * np.sign(velocity))
    _close(pair.dyn.inverse_dynamics(pair.to_pkg(q), pair.to_pkg(qd), pair.to_pkg(qdd)),
           pair.to_pkg(expected))
