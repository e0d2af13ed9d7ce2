"""Every way of loading a model, and every refusal, of the model loader.

The loader is :mod:`robot_dynamics_ros.core.model_loading`.

Small URDFs come from :mod:`urdf_factory` (the lecture notes' planar 2R and a random chain) and
are edited as strings to produce the bad cases. Numbers compared between two loads of the same
URDF must be identical (same parser, same text), so those comparisons are exact.
"""

import math
from pathlib import Path
import shutil

import numpy as np
import pinocchio as pin
import pytest
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import (
    EXAMPLE_ROBOTS,
    ModelLoadError,
    available_robots,
    example_robot_data_dir,
    load_model,
)

TIGHT = 1e-12

#: (nq, nv, independent joints) where the count is known from the robot's documentation.
KNOWN_COUNTS = {
    'panda': (9, 9, 8),  # 7 arm joints + 2 fingers, finger_joint2 mimics finger_joint1
    'ur3': (6, 6, 6),
    'ur5': (6, 6, 6),
    'ur10': (6, 6, 6),
    'kinova': (9, 6, 6),  # three continuous joints: (cos, sin) each
    'xarm7': (7, 7, 7),
    'talos_reduced': (32, 32, 32),
    'talos_left_arm': (7, 7, 7),
    'double_pendulum': (2, 2, 2),
    'double_pendulum_continuous': (4, 2, 2),
}


def _two_link():
    return uf.planar_2r_point_masses(1.5, 0.8, 0.6, 0.4)


def _replace_once(text, old, new):
    assert text.count(old) == 1, old
    return text.replace(old, new)


def _assert_same_model(first, second):
    a, b = first.model, second.model
    assert (a.nq, a.nv, a.njoints) == (b.nq, b.nv, b.njoints)
    assert list(a.names) == list(b.names)
    assert [f.name for f in a.frames] == [f.name for f in b.frames]
    for joint_id in range(a.njoints):
        np.testing.assert_array_equal(a.inertias[joint_id].toDynamicParameters(),
                                      b.inertias[joint_id].toDynamicParameters())
        np.testing.assert_array_equal(a.jointPlacements[joint_id].homogeneous,
                                      b.jointPlacements[joint_id].homogeneous)
    assert first.joint_types == second.joint_types
    assert first.limits == second.limits
    assert first.mimic_joints == second.mimic_joints
    assert first.urdf_damping == second.urdf_damping
    assert first.independent_joint_names == second.independent_joint_names


# ------------------------------------------------------------------ example-robot-data


def test_available_robots_lists_the_usual_arms():
    robots = available_robots()
    assert robots == sorted(robots)
    assert {'panda', 'ur5', 'kinova', 'talos_reduced'} <= set(robots)
    assert set(robots) <= set(EXAMPLE_ROBOTS)


@pytest.mark.parametrize('robot', available_robots())
def test_every_available_robot_loads(robot):
    """Each name loads, has 1-DoF joints only and gives finite gravity torques."""
    loaded = load_model(robot=robot)
    model = loaded.model
    assert loaded.source.startswith(f'example-robot-data:{robot} ')
    assert all(model.joints[j].nv == 1 for j in range(1, model.njoints))
    assert model.nq >= model.nv == len(loaded.movable_joint_names) > 0
    assert set(loaded.independent_joint_names) <= set(loaded.movable_joint_names)
    if robot in KNOWN_COUNTS:
        assert (model.nq, model.nv, len(loaded.independent_joint_names)) == KNOWN_COUNTS[robot]
    dyn = RobotDynamics(loaded)
    assert np.isfinite(dyn.gravity_torques(np.zeros(dyn.dof))).all()
    assert sum(inertia.mass for inertia in model.inertias) > 0.0


def test_panda_structure():
    loaded = load_model(robot='panda')
    assert loaded.independent_joint_names == tuple(
        [f'panda_joint{i}' for i in range(1, 8)] + ['panda_finger_joint1'])
    (mimic,) = loaded.mimic_joints
    assert (mimic.name, mimic.leader, mimic.multiplier, mimic.offset) == (
        'panda_finger_joint2', 'panda_finger_joint1', 1.0, 0.0)
    assert loaded.joint_types['panda_finger_joint1'] == 'prismatic'
    assert loaded.limits['panda_joint1'].effort == 87.0
    # panda_link8 (flange) and panda_hand_tcp are frames on fixed joints: no warning
    assert not any('panda_link8' in warning for warning in loaded.warnings)


def test_kinova_continuous_joints_have_no_position_limits():
    loaded = load_model(robot='kinova')
    continuous = [n for n, kind in loaded.joint_types.items() if kind == 'continuous']
    assert continuous == ['j2s6s200_joint_1', 'j2s6s200_joint_4', 'j2s6s200_joint_6']
    for name in continuous:
        assert loaded.model.joints[loaded.model.getJointId(name)].nq == 2
        assert (loaded.limits[name].lower, loaded.limits[name].upper) == (-math.inf, math.inf)


def test_unknown_robot_name_lists_the_available_ones():
    with pytest.raises(ModelLoadError, match='unknown robot name') as error:
        load_model(robot='no_such_robot')
    for name in ('panda', 'ur5', 'kinova'):
        assert name in str(error.value)


def _fake_prefix(root: Path, robots=('ur5',)) -> Path:
    """An install prefix with an ament index entry and copies of some robots' URDFs."""
    marker = root / 'share/ament_index/resource_index/packages/example-robot-data'
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    real = example_robot_data_dir()
    for robot in robots:
        target = root / 'share/example-robot-data/robots' / EXAMPLE_ROBOTS[robot]
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(real / EXAMPLE_ROBOTS[robot], target)
    return root


def test_ament_prefix_path_is_searched_first(tmp_path, monkeypatch):
    """A prefix without the marker is skipped; the first one with it wins over the pip copy."""
    pip_robots = example_robot_data_dir()
    (tmp_path / 'empty/share').mkdir(parents=True)
    fake = _fake_prefix(tmp_path / 'fake')
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{tmp_path / "empty"}:{fake}')
    assert example_robot_data_dir() == fake / 'share/example-robot-data/robots'
    assert example_robot_data_dir() != pip_robots
    assert available_robots() == ['ur5']
    loaded = load_model(robot='ur5')
    assert str(fake) in loaded.source
    assert loaded.model.nv == 6
    with pytest.raises(ModelLoadError, match='not installed here'):
        load_model(robot='panda')  # a known name whose URDF is not in this prefix

    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'empty'))
    assert example_robot_data_dir() == pip_robots


def test_ament_marker_without_robots_directory_is_skipped(tmp_path, monkeypatch):
    marker = tmp_path / 'share/ament_index/resource_index/packages/example-robot-data'
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    assert tmp_path not in example_robot_data_dir().parents


# ------------------------------------------------------------------ URDF string and file


def test_urdf_string_and_file_give_identical_models(tmp_path):
    urdf = uf.serial_chain(np.random.default_rng(3), mimic=True, branch=True)
    path = tmp_path / 'chain.urdf'
    path.write_text(urdf, encoding='utf-8')
    from_string = load_model(urdf_xml=urdf)
    from_file = load_model(urdf_path=path)
    from_str_path = load_model(urdf_path=str(path))
    _assert_same_model(from_string, from_file)
    _assert_same_model(from_string, from_str_path)
    assert from_string.source == 'robot_description string'
    assert from_file.source == str(path)
    assert from_file.urdf_xml == urdf
    assert from_string.name == 'random_chain'


def test_example_robot_equals_its_urdf_file():
    path = example_robot_data_dir() / EXAMPLE_ROBOTS['kinova']
    _assert_same_model(load_model(robot='kinova'), load_model(urdf_path=path))


def test_first_source_wins():
    loaded = load_model(urdf_xml=_two_link(), urdf_path='/nonexistent.urdf', robot='panda')
    assert loaded.independent_joint_names == ('joint1', 'joint2')
    assert load_model(urdf_path=example_robot_data_dir() / EXAMPLE_ROBOTS['ur5'],
                      robot='panda').model.nv == 6


def test_no_source_is_an_error():
    with pytest.raises(ModelLoadError, match='no robot model given'):
        load_model()
    with pytest.raises(ModelLoadError, match='no robot model given'):
        load_model(urdf_xml='', urdf_path='', robot='')


def test_missing_file_names_the_path(tmp_path):
    missing = tmp_path / 'nope' / 'robot.urdf'
    with pytest.raises(ModelLoadError, match='not found') as error:
        load_model(urdf_path=missing)
    assert str(missing) in str(error.value)
    with pytest.raises(ModelLoadError, match='is a directory'):
        load_model(urdf_path=tmp_path)  # a directory is not a file


def test_unreadable_file(tmp_path):
    path = tmp_path / 'latin1.urdf'
    path.write_bytes(b'<robot name="\xe9\xff"/>')
    with pytest.raises(ModelLoadError, match='cannot read') as error:
        load_model(urdf_path=path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize('text', [
    '<robot name="r"><link name="a"></robot>',
    'this is not xml',
    '<?xml version="1.0"?>',
])
def test_malformed_xml(text):
    with pytest.raises(ModelLoadError, match='malformed URDF XML'):
        load_model(urdf_xml=text)


def test_root_element_must_be_robot():
    with pytest.raises(ModelLoadError, match='root element is <sdf>'):
        load_model(urdf_xml='<sdf version="1.6"><model name="m"/></sdf>')


@pytest.mark.parametrize('joint_type', ['planar', 'floating', 'ball'])
def test_unsupported_joint_types_are_refused_by_name(joint_type):
    urdf = _replace_once(_two_link(), '<joint name="joint2" type="revolute">',
                         f'<joint name="joint2" type="{joint_type}">')
    with pytest.raises(ModelLoadError, match='unsupported type') as error:
        load_model(urdf_xml=urdf)
    assert "'joint2'" in str(error.value)
    assert joint_type in str(error.value)


def test_joint_without_type_is_refused():
    urdf = _replace_once(_two_link(), ' type="revolute"><parent link="link1"/>',
                         '><parent link="link1"/>')
    with pytest.raises(ModelLoadError, match='without name or type'):
        load_model(urdf_xml=urdf)


def test_non_numeric_attribute_is_refused():
    urdf = _replace_once(_two_link(), '<limit lower="-10.0" upper="10.0" effort="1000.0" '
                         'velocity="100.0"/></joint>\n  <link name="link2">',
                         '<limit lower="-10.0" upper="10.0" effort="lots" '
                         'velocity="100.0"/></joint>\n  <link name="link2">')
    with pytest.raises(ModelLoadError, match="effort='lots'"):
        load_model(urdf_xml=urdf)


def test_link_without_inertia_warns():
    """A massless frame on a fixed joint does not warn, a moving link that carries no mass does.

    The planar 2R's ``tool`` has no inertial but hangs on a fixed joint; link2 of mass 0 with
    nothing massive below it leaves joint2 without inertia.
    """
    loaded = load_model(urdf_xml=_two_link())
    assert loaded.warnings == []
    zero_mass = _replace_once(_two_link(), '<mass value="0.8"/>', '<mass value="0.0"/>')
    warnings = load_model(urdf_xml=zero_mass).warnings
    assert any("'link2'" in warning for warning in warnings)
    # The root link does not move: no warning although base_link has no <inertial>.
    assert not any("'base_link'" in warning for warning in warnings)


def test_mimic_of_a_fixed_joint_and_mimic_chains_are_refused():
    urdf = uf.serial_chain(np.random.default_rng(1), ('revolute', 'revolute', 'revolute'),
                           mimic=True, fixed_joints=True)
    bad_leader = _replace_once(urdf, '<mimic joint="joint_00"', '<mimic joint="tool_joint"')
    with pytest.raises(ModelLoadError, match='not a movable joint'):
        load_model(urdf_xml=bad_leader)
    chain = _replace_once(urdf, '<joint name="joint_02" type="revolute">',
                          '<joint name="joint_02" type="revolute"><mimic joint="joint_01"/>')
    with pytest.raises(ModelLoadError, match='follows another mimic joint'):
        load_model(urdf_xml=chain)


def test_urdf_limits_friction_and_mimic_are_read():
    urdf = _replace_once(
        _two_link(), '<axis xyz="0.0 -1.0 0.0"/><limit lower="-10.0" upper="10.0" '
        'effort="1000.0" velocity="100.0"/></joint>\n  <link name="link2">',
        '<axis xyz="0.0 -1.0 0.0"/><limit lower="-1.5" upper="2.5" effort="40.0" '
        'velocity="3.0"/><dynamics damping="0.7" friction="1.2"/>'
        '</joint>\n  <link name="link2">')
    loaded = load_model(urdf_xml=urdf)
    limits = loaded.limits['joint2']
    assert (limits.lower, limits.upper, limits.effort, limits.velocity) == (-1.5, 2.5, 40.0, 3.0)
    assert loaded.urdf_damping == {'joint1': 0.0, 'joint2': 0.7}
    assert loaded.urdf_friction == {'joint1': 0.0, 'joint2': 1.2}
    np.testing.assert_array_equal(RobotDynamics(loaded).effort_limits, [1000.0, 40.0])


# ------------------------------------------------------------------ locked joints


def test_locking_an_unknown_joint_is_refused():
    with pytest.raises(ModelLoadError, match='unknown to the model: no_such_joint'):
        load_model(robot='ur5', locked_joints={'no_such_joint': 0.0})
    with pytest.raises(ModelLoadError, match='wrist_3_link-tool0_fixed_joint'):
        load_model(robot='ur5', locked_joints={'wrist_3_link-tool0_fixed_joint': 0.0})


@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_locking_at_a_non_finite_position_is_refused(value):
    with pytest.raises(ModelLoadError, match="'elbow_joint' has a non-finite position"):
        load_model(robot='ur5', locked_joints={'elbow_joint': value})


def test_locking_a_mimic_follower_alone_is_refused():
    with pytest.raises(ModelLoadError, match="lock its leader 'panda_finger_joint1'"):
        load_model(robot='panda', locked_joints={'panda_finger_joint2': 0.02})


def _gravity_and_mass(loaded, q):
    dyn = RobotDynamics(loaded)
    return dyn.gravity_torques(q), dyn.mass_matrix(q)


def test_locking_the_leader_locks_the_follower_at_its_mimic_position():
    """Locked fingers at 0.02 m give the arm the same g and M as free fingers at 0.02 m.

    The fingers open symmetrically, so g does not see their position, but M does: each
    0.015 kg finger 0.02 m off the axis adds ~1e-5 kg·m², far above the rounding tolerance.
    """
    locked = load_model(robot='panda', locked_joints={'panda_finger_joint1': 0.02})
    assert locked.model.nv == 7 and locked.model.nq == 7
    assert locked.mimic_joints == ()
    assert locked.independent_joint_names == tuple(f'panda_joint{i}' for i in range(1, 8))
    assert locked.locked_joints == {'panda_finger_joint1': 0.02}
    both = load_model(robot='panda', locked_joints={'panda_finger_joint1': 0.02,
                                                    'panda_finger_joint2': 0.02})
    assert both.independent_joint_names == locked.independent_joint_names

    q_arm = np.array([0.3, -0.7, 0.2, -2.1, 0.4, 1.6, 0.9])
    g_free, m_free = _gravity_and_mass(load_model(robot='panda'), np.append(q_arm, 0.02))
    for model in (locked, both):
        g_locked, m_locked = _gravity_and_mass(model, q_arm)
        np.testing.assert_allclose(g_locked, g_free[:7], rtol=0,
                                   atol=TIGHT * (1 + np.abs(g_free).max()))
        np.testing.assert_allclose(m_locked, m_free[:7, :7], rtol=0, atol=TIGHT * 10)
    _, m_wrong = _gravity_and_mass(load_model(robot='panda'), np.append(q_arm, 0.0))
    assert np.abs(m_wrong[:7, :7] - m_free[:7, :7]).max() > 1e-7  # the check above can fail


@pytest.mark.parametrize('seed', range(3))
def test_locked_leader_puts_the_follower_at_multiplier_times_position_plus_offset(seed):
    """Random chain whose joint 2 mimics joint 1 (random multiplier and offset): lock joint 1."""
    urdf = uf.serial_chain(np.random.default_rng(seed), ('revolute', 'revolute', 'revolute'),
                           mimic=True)
    free = load_model(urdf_xml=urdf)
    assert free.independent_joint_names == ('joint_00', 'joint_02')
    (mimic,) = free.mimic_joints
    assert mimic.offset != 0.0 and mimic.multiplier != 1.0
    leader_position = 0.8
    locked = load_model(urdf_xml=urdf, locked_joints={'joint_00': leader_position})
    assert locked.independent_joint_names == ('joint_02',)
    assert locked.mimic_joints == ()
    q_free = np.array([leader_position, -0.6])
    g_free, m_free = _gravity_and_mass(free, q_free)
    g_locked, m_locked = _gravity_and_mass(locked, q_free[1:])
    np.testing.assert_allclose(g_locked, g_free[1:], rtol=0,
                               atol=TIGHT * (1 + np.abs(g_free).max()))
    np.testing.assert_allclose(m_locked, m_free[1:, 1:], rtol=0, atol=TIGHT * 10)


@pytest.mark.parametrize('angle', [0.7, 4.0, -3.5])
def test_locking_a_continuous_joint(angle):
    """Kinova's continuous joint 4 locked at ``angle`` (also beyond ±π) = free joint there."""
    locked = load_model(robot='kinova', locked_joints={'j2s6s200_joint_4': angle})
    assert (locked.model.nq, locked.model.nv) == (7, 5)
    assert 'j2s6s200_joint_4' not in locked.independent_joint_names
    free = load_model(robot='kinova')
    q_free = np.array([0.4, 2.9, 1.2, angle, 2.0, -0.8])
    keep = [0, 1, 2, 4, 5]
    g_free, m_free = _gravity_and_mass(free, q_free)
    g_locked, m_locked = _gravity_and_mass(locked, q_free[keep])
    np.testing.assert_allclose(g_locked, g_free[keep], rtol=0,
                               atol=TIGHT * (1 + np.abs(g_free).max()))
    np.testing.assert_allclose(m_locked, m_free[np.ix_(keep, keep)], rtol=0, atol=TIGHT * 10)


def test_locked_model_keeps_pinocchio_consistency():
    locked = load_model(robot='ur5', locked_joints={'shoulder_pan_joint': 0.5,
                                                    'wrist_3_joint': -1.0})
    model = locked.model
    assert list(model.names[1:]) == ['shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
                                     'wrist_2_joint']
    data = model.createData()
    q = pin.neutral(model)
    assert np.isfinite(pin.rnea(model, data, q, np.zeros(4), np.zeros(4))).all()


def test_locking_a_leader_removes_its_follower_too():
    """The follower of a locked leader is reported as removed, with its derived position."""
    locked = load_model(robot='panda', locked_joints={'panda_finger_joint1': 0.02})
    assert locked.removed_joints == {'panda_finger_joint1': 0.02, 'panda_finger_joint2': 0.02}
    assert 'panda_finger_joint2' not in locked.model.names
