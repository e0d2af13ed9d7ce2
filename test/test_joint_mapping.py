"""JointLayout (user joint vectors ↔ Pinocchio q/v) and JointStateMerger (joint_states merging).

Layouts are checked on kinova (continuous joints: q holds (cos θ, sin θ)), on ur5 (identity) and
on a small URDF with a mimic follower of known multiplier and offset, against hand-built
expectations (the coupling matrix G written out by hand, math.cos/math.sin at the indices
Pinocchio reports). Angle round trips are exact up to a few ulp of the angle, hence 1e-12.
"""

import math

import numpy as np
import pytest
import urdf_factory as uf

from robot_dynamics_ros.core.joint_mapping import JointLayout
from robot_dynamics_ros.core.joint_state_merger import JointStateMerger
from robot_dynamics_ros.core.model_loading import load_model

ANGLE_TOL = 1e-12
MULTIPLIER, OFFSET = -1.5, 0.25


def _mimic_urdf():
    """Base → lead (revolute) → follow (continuous, mimics lead ×−1.5 + 0.25) → slide (prism.)."""
    inertial = uf.inertial_xml(1.0, (0.1, 0.0, 0.0), inertia=(0.01, 0.0, 0.0, 0.01, 0.0, 0.01))
    return uf.robot_xml('mimic_test', [
        uf.link_xml('base_link'),
        uf.joint_xml('lead', 'revolute', 'base_link', 'l1', axis=(0.0, 0.0, 1.0)),
        uf.link_xml('l1', inertial),
        uf.joint_xml('follow', 'continuous', 'l1', 'l2', xyz=(0.3, 0.0, 0.0),
                     axis=(0.0, 1.0, 0.0), mimic=('lead', MULTIPLIER, OFFSET)),
        uf.link_xml('l2', inertial),
        uf.joint_xml('slide', 'prismatic', 'l2', 'l3', xyz=(0.3, 0.0, 0.0)),
        uf.link_xml('l3', inertial),
    ])


@pytest.fixture(scope='module')
def mimic_layout():
    return JointLayout(load_model(urdf_xml=_mimic_urdf()))


@pytest.fixture(scope='module')
def kinova():
    loaded = load_model(robot='kinova')
    return loaded, JointLayout(loaded)


def _wrap(angles):
    """Angles into (−π, π], the range of atan2."""
    wrapped = np.mod(np.asarray(angles) + math.pi, 2.0 * math.pi) - math.pi
    return np.where(wrapped == -math.pi, math.pi, wrapped)


# ------------------------------------------------------------------ JointLayout


def test_kinova_configuration_holds_cos_sin(kinova):
    loaded, layout = kinova
    assert (layout.nq, layout.nv, layout.dof) == (9, 6, 6)
    assert layout.is_identity and layout.has_continuous
    np.testing.assert_array_equal(layout.continuous_mask, [True, False, False, True, False, True])
    angles = np.array([4.0, 0.3, -0.4, -3.6, 1.1, 7.5])
    q = layout.configuration(angles)
    model = loaded.model
    for k, name in enumerate(layout.joint_names):
        joint = model.joints[model.getJointId(name)]
        if layout.continuous_mask[k]:
            assert q[joint.idx_q] == math.cos(angles[k])
            assert q[joint.idx_q + 1] == math.sin(angles[k])
        else:
            assert q[joint.idx_q] == angles[k]
    zero = layout.configuration(np.zeros(6))
    assert zero.shape == (9,)
    # q = [cos θ1, sin θ1, θ2, θ3, cos θ4, sin θ4, θ5, cos θ6, sin θ6]
    np.testing.assert_array_equal(zero, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0])


@pytest.mark.parametrize('angle', [0.0, 1.0, math.pi - 1e-9, -math.pi + 1e-9, 3.5, -4.5, 7.0,
                                   -12.0, 2.5 * math.pi])
def test_continuous_angle_round_trip(kinova, angle):
    """θ → (cos θ, sin θ) → atan2 gives θ wrapped into (−π, π]; θ and θ + 2π map to one q."""
    _, layout = kinova
    angles = np.array([angle, 0.2, -0.3, -angle, 0.5, angle / 2])
    q = layout.configuration(angles)
    back = layout.positions_from_configuration(q)
    expected = angles.copy()
    expected[layout.continuous_mask] = _wrap(angles[layout.continuous_mask])
    np.testing.assert_allclose(back, expected, rtol=0, atol=ANGLE_TOL * (1 + abs(angle)))
    shifted = angles + 2.0 * math.pi * layout.continuous_mask
    np.testing.assert_allclose(layout.configuration(shifted), q, rtol=0,
                               atol=ANGLE_TOL * (1 + abs(angle)))


def test_identity_layout_passes_vectors_through():
    layout = JointLayout(load_model(robot='ur5'))
    assert layout.is_identity and not layout.has_mimic and not layout.has_continuous
    values = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    np.testing.assert_array_equal(layout.configuration(values), values)
    np.testing.assert_array_equal(layout.full_velocities(values), values)
    np.testing.assert_array_equal(layout.project_forces(values), values)
    np.testing.assert_array_equal(layout.coupling, np.eye(6))


def test_mimic_full_angles_velocities_and_configuration(mimic_layout):
    """θ_follow = −1.5·θ_lead + 0.25 (rad); velocities get the multiplier but no offset."""
    layout = mimic_layout
    assert layout.joint_names == ('lead', 'slide')
    assert layout.has_mimic and not layout.is_identity
    assert (layout.nq, layout.nv, layout.dof) == (4, 3, 2)
    lead, slide = 0.7, -0.12
    np.testing.assert_allclose(layout.full_angles(np.array([lead, slide])),
                               [lead, MULTIPLIER * lead + OFFSET, slide], rtol=0, atol=1e-15)
    np.testing.assert_allclose(layout.full_velocities(np.array([2.0, 0.5])),
                               [2.0, MULTIPLIER * 2.0, 0.5], rtol=0, atol=1e-15)
    follower_angle = MULTIPLIER * lead + OFFSET
    np.testing.assert_allclose(
        layout.configuration(np.array([lead, slide])),
        [lead, math.cos(follower_angle), math.sin(follower_angle), slide], rtol=0, atol=1e-15)
    back = layout.positions_from_configuration(layout.configuration(np.array([lead, slide])))
    np.testing.assert_allclose(back, [lead, slide], rtol=0, atol=ANGLE_TOL)


def test_project_forces_is_coupling_transpose(mimic_layout):
    """Gᵀτ with G written by hand; virtual work (Gᵀτ)·v = τ·(G v) for any v."""
    layout = mimic_layout
    coupling = np.array([[1.0, 0.0], [MULTIPLIER, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(layout.coupling, coupling)
    full_forces = np.array([2.0, -4.0, 3.0])
    np.testing.assert_allclose(layout.project_forces(full_forces),
                               [2.0 + MULTIPLIER * -4.0, 3.0], rtol=0, atol=1e-15)
    velocities = np.array([0.3, -1.1])
    np.testing.assert_allclose(layout.project_forces(full_forces) @ velocities,
                               full_forces @ layout.full_velocities(velocities), rtol=1e-15)


@pytest.mark.parametrize('source', ['mimic', 'panda'])  # coupling −1.5; unit (fingers)
def test_project_forces_of_a_matrix_folds_each_column(source, mimic_layout):
    """Forces of nv × k (a regressor's columns) fold column by column, as vectors do.

    With the Panda's fingers (a unit-multiplier mimic) ``bincount`` took only vectors:
    ``robot-dynamics identify panda ... --frame panda_hand`` without ``--lock`` said "object
    too deep for desired array" (found by a new-user walkthrough).
    """
    layout = mimic_layout if source == 'mimic' else JointLayout(load_model(robot=source))
    forces = np.random.default_rng(2).normal(size=(layout.nv, 4))
    folded = layout.project_forces(forces)
    assert folded.shape == (layout.dof, 4)
    for column in range(4):
        np.testing.assert_allclose(folded[:, column], layout.project_forces(forces[:, column]),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize('source', ['kinova', 'mimic', 'ur5', 'panda'])
def test_batch_configurations_equal_rows(source, kinova, mimic_layout):
    layouts = {'kinova': kinova[1], 'mimic': mimic_layout}
    layout = layouts.get(source) or JointLayout(load_model(robot=source))
    rows = np.random.default_rng(2).uniform(-7.0, 7.0, (5, layout.dof))
    batch = layout.configurations(rows)
    assert batch.shape == (layout.nq, 5)
    for column, row in zip(batch.T, rows, strict=True):
        np.testing.assert_array_equal(column, layout.configuration(row))


# ------------------------------------------------------------------ JointStateMerger


def _merger(**kwargs):
    return JointStateMerger(('a', 'b', 'c'), ignored_names=('follower',), **kwargs)


def _snapshot(merger):
    return [array.copy() for array in (merger.positions, merger.velocities, merger.efforts,
                                       merger.known, merger.efforts_known, merger.last_stamp_ns)]


def test_any_order_and_partial_updates_are_merged():
    merger = _merger()
    assert not merger.complete and merger.missing_names() == ['a', 'b', 'c']
    result = merger.update(['c', 'a'], [3.0, 1.0], [0.3, 0.1])
    assert result.accepted and result.reason == '' and result.unknown_names == ()
    assert merger.missing_names() == ['b'] and not merger.complete
    np.testing.assert_array_equal(merger.positions, [1.0, 0.0, 3.0])
    np.testing.assert_array_equal(merger.velocities, [0.1, 0.0, 0.3])
    assert merger.update(['b'], [2.0]).accepted  # no velocities: the old ones stay
    assert merger.complete and merger.missing_names() == []
    np.testing.assert_array_equal(merger.positions, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(merger.velocities, [0.1, 0.0, 0.3])
    assert merger.update(('b', 'c', 'a'), np.array([20.0, 30.0, 10.0]), (2.0, 3.0, 1.0)).accepted
    np.testing.assert_array_equal(merger.positions, [10.0, 20.0, 30.0])
    np.testing.assert_array_equal(merger.velocities, [1.0, 2.0, 3.0])


def test_efforts_are_merged_with_their_own_known_mask():
    merger = _merger()
    merger.update(['a', 'b', 'c'], [0.0] * 3)
    assert not merger.efforts_known.any()
    merger.update(['b', 'a'], [0.0, 0.0], [], [5.0, 4.0])
    np.testing.assert_array_equal(merger.efforts, [4.0, 5.0, 0.0])
    np.testing.assert_array_equal(merger.efforts_known, [True, True, False])
    # A NaN effort (a driver without torque sensing) marks that effort unknown; not an error.
    result = merger.update(['a', 'c'], [0.0, 0.0], [], [math.nan, 7.0])
    assert result.accepted
    np.testing.assert_array_equal(merger.efforts_known, [False, True, True])
    assert merger.efforts[2] == 7.0


def test_unknown_names_are_reported_and_ignored_names_accepted_silently():
    merger = _merger()
    result = merger.update(['zz', 'a', 'follower', 'yy'], [9.0, 1.0, 8.0, 7.0])
    assert result.accepted
    assert result.unknown_names == ('zz', 'yy')
    assert result.matched == 1
    np.testing.assert_array_equal(merger.positions, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(merger.known, [True, False, False])
    result = merger.update(['follower'], [1.0])
    assert result.accepted and result.unknown_names == () and result.matched == 0
    np.testing.assert_array_equal(merger.known, [True, False, False])


@pytest.mark.parametrize('names, positions, velocities, efforts, reason', [
    ([], [], [], [], 'empty'),
    (['a', 'b', 'c', 'zz'], [0.0] * 4, [], [], 'too_many_names'),
    (['a', 'b'], [1.0], [], [], 'length_mismatch'),
    (['a', 'b'], [1.0, 2.0, 3.0], [], [], 'length_mismatch'),
    (['a', 'b'], [], [], [], 'length_mismatch'),
    (['a', 'b'], [1.0, 2.0], [0.1], [], 'length_mismatch'),
    (['a', 'b'], [1.0, 2.0], [0.1, 0.2, 0.3], [], 'length_mismatch'),
    (['a', 'b'], [1.0, 2.0], [], [1.0], 'length_mismatch'),
    (['a', 'b', 'a'], [1.0, 2.0, 3.0], [], [], 'duplicate_names'),
    (['zz', 'b', 'zz'], [1.0, 2.0, 3.0], [], [], 'duplicate_names'),
    (['a', 'b'], [1.0, math.nan], [], [], 'non_finite'),
    (['a', 'b'], [math.inf, 2.0], [], [], 'non_finite'),
    (['a', 'b'], [1.0, 2.0], [0.0, math.nan], [], 'non_finite'),
    (['a', 'b'], [1.0, 2.0], [-math.inf, 0.0], [], 'non_finite'),
])
def test_rejected_messages_leave_the_state_untouched(names, positions, velocities, efforts,
                                                     reason):
    merger = _merger(max_names=3)
    assert merger.update(['a', 'b', 'c'], [0.5, 0.6, 0.7], [0.1, 0.2, 0.3], [1.0, 2.0, 3.0],
                         stamp_ns=100).accepted
    before = _snapshot(merger)
    result = merger.update(names, positions, velocities, efforts, stamp_ns=200)
    assert not result.accepted
    assert result.reason == reason
    assert result.detail
    for after, previous in zip(_snapshot(merger), before, strict=True):
        np.testing.assert_array_equal(after, previous)


def test_non_finite_detail_names_the_joint():
    result = _merger().update(['a', 'b', 'c'], [0.0, math.nan, 0.0])
    assert result.reason == 'non_finite' and 'b' in result.detail and 'a' not in result.detail


@pytest.mark.parametrize('bad_name', ['zz', 'follower'])
def test_non_finite_values_of_joints_we_ignore_do_not_reject(bad_name):
    """A NaN in a slot we ignore (unknown joint, mimic follower) cannot harm the state."""
    merger = _merger()
    result = merger.update(['a', bad_name], [1.0, math.nan], [0.5, math.inf])
    assert result.accepted
    np.testing.assert_array_equal(merger.positions, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(merger.velocities, [0.5, 0.0, 0.0])


def test_stamp_must_not_go_backwards_per_joint():
    merger = _merger()
    assert merger.update(['a', 'b'], [1.0, 2.0], stamp_ns=1_000).accepted
    # Another joint may have an older stamp (a separate driver with its own clock phase).
    assert merger.update(['c'], [3.0], stamp_ns=500).accepted
    result = merger.update(['a'], [9.0], stamp_ns=900)
    assert not result.accepted and result.reason == 'stamp_backwards'
    assert '900' in result.detail and '1000' in result.detail
    result = merger.update(['c', 'b'], [9.0, 9.0], stamp_ns=800)  # b's last stamp is 1000
    assert result.reason == 'stamp_backwards'
    np.testing.assert_array_equal(merger.positions, [1.0, 2.0, 3.0])
    assert merger.update(['a'], [4.0], stamp_ns=1_000).accepted  # equal stamp is fine
    assert merger.update(['a'], [5.0], stamp_ns=0).accepted  # unstamped: no ordering check
    assert merger.update(['zz'], [5.0], stamp_ns=1).accepted  # no known joint: nothing to order
    np.testing.assert_array_equal(merger.positions, [5.0, 2.0, 3.0])
    np.testing.assert_array_equal(merger.last_stamp_ns, [1_000, 1_000, 500])


def test_merger_with_a_real_layout():
    """Panda: the mimic follower is derived, so its name is ignored, not reported unknown."""
    loaded = load_model(robot='panda')
    layout = JointLayout(loaded)
    followers = tuple(mimic.name for mimic in loaded.mimic_joints)
    merger = JointStateMerger(layout.joint_names, ignored_names=followers)
    names = list(reversed(loaded.movable_joint_names))
    result = merger.update(names, list(range(len(names))))
    assert result.accepted and result.unknown_names == ()
    assert merger.complete
    assert merger.positions[layout.index_of['panda_joint1']] == len(names) - 1
