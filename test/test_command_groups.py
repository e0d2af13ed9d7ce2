"""Command groups: per-controller torque vectors, checked against the model (Baxter: two arms).

Expected values are looked up by joint name in the model's torque vector, independently of the
precomputed index arrays; the Baxter configs are read as the user would write them.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_dynamics_ros.core.command_groups import (
    CommandGroupError,
    CommandGroups,
    parse_command_groups,
)
from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

CONFIG = Path(__file__).resolve().parents[1] / 'config'
LEFT = ('left_s0', 'left_s1', 'left_e0', 'left_e1', 'left_w0', 'left_w1', 'left_w2')
RIGHT = tuple(name.replace('left', 'right') for name in LEFT)


def _node_parameters():
    document = yaml.safe_load((CONFIG / 'baxter.yaml').read_text(encoding='utf-8'))
    return document['robot_dynamics']['ros__parameters']


def _controller_joints():
    document = yaml.safe_load((CONFIG / 'baxter_ros2_controllers.yaml').read_text(
        encoding='utf-8'))
    return {name: tuple(document[name]['ros__parameters']['joints'])
            for name in ('left_arm_effort_controller', 'right_arm_effort_controller')}


@pytest.fixture(scope='module')
def baxter():
    parameters = _node_parameters()
    locked = dict(zip(parameters['locked_joints'], parameters['locked_positions'], strict=True))
    return load_model(robot=parameters['robot'], locked_joints=locked)


def test_baxter_config_groups_match_the_two_effort_controllers(baxter):
    controllers = _controller_joints()
    assert controllers == {'left_arm_effort_controller': LEFT,
                           'right_arm_effort_controller': RIGHT}
    configured = parse_command_groups(_node_parameters())  # the live parameters
    assert configured == {'left_arm': LEFT, 'right_arm': RIGHT}
    groups = CommandGroups.for_model(configured, baxter)
    assert groups.names == ('left_arm', 'right_arm')
    # the head and the locked grippers are in no group; the arms are all there is besides
    assert set(baxter.independent_joint_names) - set(LEFT) - set(RIGHT) == {'head_pan'}


def test_baxter_gravity_torques_split_per_arm(baxter):
    dynamics = RobotDynamics(baxter)
    groups = CommandGroups.for_model({'right_arm': RIGHT, 'left_arm': LEFT}, baxter)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.0, 1.0, dynamics.dof)
    torques = dynamics.gravity_torques(q)
    by_name = dict(zip(dynamics.joint_names, torques, strict=True))
    split = groups.split(torques)
    assert list(split) == ['right_arm', 'left_arm']  # the given order
    np.testing.assert_array_equal(split['left_arm'], [by_name[name] for name in LEFT])
    np.testing.assert_array_equal(split['right_arm'], [by_name[name] for name in RIGHT])
    assert np.abs(split['left_arm']).max() > 1.0  # real torques, not zeros
    # a batch (N, dof) splits the same way, row by row
    batch = np.stack([torques, 2.0 * torques])
    np.testing.assert_array_equal(groups.split(batch)['left_arm'][1], 2.0 * split['left_arm'])


def test_controller_order_is_kept_not_the_model_order():
    groups = CommandGroups({'arm': ('c', 'a'), 'both': ('a', 'b', 'c')}, ('a', 'b', 'c'))
    np.testing.assert_array_equal(groups.groups['arm'].indices, [2, 0])
    split = groups.split(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(split['arm'], [3.0, 1.0])
    np.testing.assert_array_equal(split['both'], [1.0, 2.0, 3.0])  # a joint in two groups


def test_every_problem_is_named_in_one_message():
    with pytest.raises(CommandGroupError) as caught:
        CommandGroups({'left_arm': ('left_s0', 'left_s0', 'left_s9', 'left_s1', 'left_s1'),
                       'right_arm': (),
                       'bad-name': ('a',)},
                      ('left_s0', 'left_s1', 'a'))
    message = str(caught.value)
    assert "group 'left_arm' lists left_s0, left_s1 more than once" in message
    assert "group 'left_arm': left_s9 is not a joint of the model" in message
    assert "group 'right_arm' is empty" in message
    assert "group name 'bad-name' must start with a letter" in message
    assert message.endswith('(model joints: left_s0, left_s1, a)')


def test_locked_and_mimic_joints_are_named_as_such(baxter):
    with pytest.raises(CommandGroupError,
                       match=r"l_gripper_l_finger_joint is locked, not a commanded joint"):
        CommandGroups.for_model({'left_gripper': ('l_gripper_l_finger_joint',)}, baxter)
    free_grippers = load_model(robot='baxter')
    with pytest.raises(CommandGroupError,
                       match=r'l_gripper_r_finger_joint is a mimic follower of '
                             r'l_gripper_l_finger_joint'):
        CommandGroups.for_model({'left_gripper': ('l_gripper_l_finger_joint',
                                                  'l_gripper_r_finger_joint')}, free_grippers)


def test_parse_command_groups_flattened_and_nested():
    flat = {'command_groups.left_arm': ['left_s0', 'left_s1'], 'command_joints': ['x'],
            'command_groups.right_arm': ['right_s0']}
    nested = {'command_groups': {'left_arm': ['left_s0', 'left_s1'],
                                 'right_arm': ['right_s0']}, 'command_joints': ['x']}
    expected = {'left_arm': ('left_s0', 'left_s1'), 'right_arm': ('right_s0',)}
    assert parse_command_groups(flat) == expected
    assert parse_command_groups(nested) == expected
    with pytest.raises(CommandGroupError, match=r"'command_groups\.arm\.extra' is not"):
        parse_command_groups({'command_groups.arm.extra': ['a']})
    with pytest.raises(CommandGroupError, match=r'command_groups\.arm must be a list of joint'):
        parse_command_groups({'command_groups.arm': 'left_s0'})
    with pytest.raises(CommandGroupError, match=r'command_groups\.arm must be a list of joint'):
        parse_command_groups({'command_groups.arm': [1.0, 2.0]})


def test_split_refuses_a_vector_of_the_wrong_length():
    groups = CommandGroups({'arm': ('a',)}, ('a', 'b'))
    with pytest.raises(CommandGroupError, match='must have 2 values'):
        groups.split(np.zeros(3))
