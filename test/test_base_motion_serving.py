"""Moving base, tool presets and command groups in the ROS-free server (issue 15, node side).

Expected torques come from :class:`RobotDynamics` built with the equivalent fixed-base gravity
(a still base tilted by ``R_WB`` feels ``R_WBᵀ g_W``: lecture notes, RNEA with ``V̇_0 = −g``), with
the payload scaled in closed form (mass and inertia linear in the ramp weight), and from joint
names looked up in the model's vector: never from the server's own output. Rotations are
written here with Rodrigues' formula, independently of ``core.base_motion``.

Tolerance 1e-9 N·m (absolute, torques up to ~70 N·m): both sides run exact double-precision
recursions on the same numbers (the moving-base path has a few extra rotations, ~1e-14); a
wrong frame or a sign error is O(1) N·m.
"""

import math
import re

import numpy as np
import pytest

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.server.dynamics_server import ERROR, OK, WARN, DynamicsServer, Rejection
from robot_dynamics_ros.server.settings import SettingsError, settings_from_values

TOL = 1e-9
G_WORLD = np.array([0.0, 0.0, -9.81])
UR5 = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
       'wrist_2_joint', 'wrist_3_joint')
Q = np.array([0.4, -1.0, 1.1, -0.6, 1.3, 0.2])
#: UR5 frame 'base' sits on the root with rpy (0, 0, -pi) (base_link-base_fixed_joint): Rz(pi).
R_ROOT_BASE = np.diag([-1.0, -1.0, 1.0])
#: An IMU orientation in the world: 0.5 rad about (1, 2, 0.5)/|.|, as a quaternion x y z w.
AXIS, ANGLE = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5]), 0.5
QUATERNION = (*(AXIS * math.sin(ANGLE / 2.0)), math.cos(ANGLE / 2.0))


def rodrigues(axis, angle):
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k


R_WORLD_IMU = rodrigues(AXIS, ANGLE)
R_WORLD_ROOT = R_WORLD_IMU @ R_ROOT_BASE.T
#: A still IMU reads the specific force −g in its own axes.
STILL_READING = -R_WORLD_IMU.T @ G_WORLD


@pytest.fixture(scope='module')
def ur5():
    return load_model(robot='ur5')


def serve(values, now=0.0, robot='ur5'):
    server = DynamicsServer(settings_from_values({'robot': robot, 'stale_timeout': 0.0,
                                                  **values}), now=now)
    assert server.load_initial(now), server.model_error
    return server


def refused(values, robot='ur5'):
    """Why the model with ``values`` is not served (the server keeps waiting)."""
    server = DynamicsServer(settings_from_values({'robot': robot, **values}))
    assert not server.load_initial(0.0)
    return server.model_error


def gravity_out(server, now, names=UR5, q=Q):
    outputs = server.on_joint_state(names, q, (), (), 0, now)
    return outputs if isinstance(outputs, Rejection) else outputs.gravity


def fixed_base(loaded, gravity=G_WORLD, payload=None):
    dynamics = RobotDynamics(loaded, gravity=gravity)
    if payload is not None:
        dynamics.set_payload(payload)
    return dynamics.gravity_torques(Q)


def close(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=TOL)


def test_rodrigues_quaternion_agree():
    """The test's two descriptions of the IMU orientation are the same rotation."""
    x, y, z, w = QUATERNION
    assert abs(w - math.cos(ANGLE / 2)) < 1e-15
    np.testing.assert_allclose(R_WORLD_IMU @ AXIS, AXIS, atol=1e-15)
    np.testing.assert_allclose(R_WORLD_IMU.T @ R_WORLD_IMU, np.eye(3), atol=1e-15)
    assert math.isclose(np.trace(R_WORLD_IMU), 1 + 2 * math.cos(ANGLE), abs_tol=1e-15)
    assert (x, y, z) == tuple(AXIS * math.sin(ANGLE / 2))


@pytest.mark.parametrize('orientation', [QUATERNION, None], ids=['oriented', 'no_orientation'])
def test_tilted_still_imu_gives_the_gravity_parameter_rotated(ur5, orientation):
    """IMU on the UR5 'base' frame (Rz(pi) on the root), tilted, still: g_B = R_WBᵀ g_W."""
    server = serve({'base_motion.imu_frame': 'base', 'base_motion.timeout': 1.0})
    assert server.on_base_imu(orientation, (0.0, 0.0, 0.0), STILL_READING, 0, 1.0) is None
    expected = fixed_base(ur5, R_WORLD_ROOT.T @ G_WORLD)
    close(gravity_out(server, 1.01), expected)
    assert np.abs(expected - fixed_base(ur5)).max() > 1.0  # the tilt is visible
    diagnostics = server.diagnostics(1.02)
    assert diagnostics.values['base_motion'] == 'imu' and diagnostics.level == OK


def test_accelerating_imu_gives_gravity_minus_acceleration(ur5):
    """Level IMU on a base accelerating at a (not rotating): the arm feels g − a."""
    server = serve({'base_motion.imu_frame': 'base', 'base_motion.timeout': 1.0})
    acceleration_root = np.array([1.5, -0.7, 2.0])
    reading = R_ROOT_BASE.T @ (acceleration_root - G_WORLD)  # f = a − g, in the IMU's axes
    server.on_base_imu(None, (0.0, 0.0, 0.0), reading, 0, 1.0)
    close(gravity_out(server, 1.01), fixed_base(ur5, G_WORLD - acceleration_root))


def test_stale_imu_falls_back_to_the_gravity_parameter(ur5):
    server = serve({'base_motion.imu_frame': 'base', 'base_motion.timeout': 0.1})
    close(gravity_out(server, 0.5), fixed_base(ur5))  # missing: the gravity parameter
    assert server.diagnostics(0.5).values['base_motion'] == 'fallback'
    assert server.diagnostics(0.5).level == WARN
    server.on_base_imu(QUATERNION, (0.0, 0.0, 0.0), STILL_READING, 0, 1.0)
    close(gravity_out(server, 1.09), fixed_base(ur5, R_WORLD_ROOT.T @ G_WORLD))
    close(gravity_out(server, 1.11), fixed_base(ur5))  # 0.11 s > 0.1 s: stale
    diagnostics = server.diagnostics(1.12)
    assert diagnostics.values['base_motion'] == 'fallback' and diagnostics.level == WARN
    assert 'gravity parameter' in diagnostics.message


def test_stale_imu_stops_the_torque_outputs_when_configured(ur5):
    server = serve({'base_motion.imu_frame': 'base', 'base_motion.timeout': 0.1,
                    'base_motion.on_stale': 'stop'})
    refused = gravity_out(server, 0.5)
    assert isinstance(refused, Rejection) and refused.reason == 'base_motion_stale'
    server.on_base_imu(QUATERNION, (0.0, 0.0, 0.0), STILL_READING, 0, 1.0)
    close(gravity_out(server, 1.05), fixed_base(ur5, R_WORLD_ROOT.T @ G_WORLD))
    assert isinstance(gravity_out(server, 1.2), Rejection)
    diagnostics = server.diagnostics(1.2)
    assert diagnostics.values['base_motion'] == 'stale' and diagnostics.level == ERROR
    assert server.rejection_counts['base_motion_stale'] == 2
    server.on_base_imu(QUATERNION, (0.0, 0.0, 0.0), STILL_READING, 0, 1.3)  # fresh again
    close(gravity_out(server, 1.31), fixed_base(ur5, R_WORLD_ROOT.T @ G_WORLD))


def test_bad_and_unused_imu_readings_are_refused():
    server = serve({})
    assert server.on_base_imu(None, (0, 0, 0), STILL_READING, 0, 1.0).reason == 'base_imu_unused'
    diagnostics = server.diagnostics(1.0)  # nothing configured or received: a fixed base
    assert diagnostics.values['base_motion'] == 'fixed'
    server = serve({'base_motion.imu_frame': 'base'})
    bad = server.on_base_imu(None, (0.0, math.nan, 0.0), STILL_READING, 0, 1.0)
    assert bad.reason == 'bad_base_imu' and 'angular_velocity' in bad.detail
    assert server.on_base_imu((0, 0, 0, 0), (0, 0, 0), STILL_READING, 0, 1.0).reason == \
        'bad_base_imu'
    assert re.search('base_motion.imu_frame.*moves with joint',
                     refused({'base_motion.imu_frame': 'tool0'}))


def test_gravity_vector_in_a_model_frame_sets_direction_and_magnitude(ur5):
    """~/gravity_vector (3.7 m/s², Mars-like, tilted) in 'base': g_root = Rz(pi) g."""
    server = serve({'base_motion.timeout': 0.5})
    vector = np.array([1.0, -2.0, -2.9])
    assert server.on_gravity_vector('base', vector, 1.0) is None
    close(gravity_out(server, 1.1), fixed_base(ur5, R_ROOT_BASE @ vector))
    assert server.diagnostics(1.1).values['base_motion'] == 'gravity_vector'
    close(gravity_out(server, 1.6), fixed_base(ur5))  # stale: the gravity parameter
    assert server.diagnostics(1.6).values['base_motion'] == 'fallback'
    server.on_gravity_vector('', vector, 2.0)  # "" = the root frame itself
    close(gravity_out(server, 2.1), fixed_base(ur5, vector))
    for frame in ('tool0', 'no_such_frame'):
        assert server.on_gravity_vector(frame, vector, 2.2).reason == 'bad_gravity_vector'
    assert server.on_gravity_vector('', (0.0, math.inf, 1.0), 2.2).reason == \
        'bad_gravity_vector'


def test_fresh_imu_wins_over_a_gravity_vector(ur5):
    server = serve({'base_motion.imu_frame': 'base', 'base_motion.timeout': 1.0})
    server.on_gravity_vector('', (0.0, 0.0, -1.62), 1.0)
    close(gravity_out(server, 1.1), fixed_base(ur5, (0.0, 0.0, -1.62)))  # no IMU yet
    server.on_base_imu(QUATERNION, (0.0, 0.0, 0.0), STILL_READING, 0, 1.2)
    close(gravity_out(server, 1.3), fixed_base(ur5, R_WORLD_ROOT.T @ G_WORLD))


GRIPPER = {'tools.gripper.mass': 2.0, 'tools.gripper.com': [0.0, 0.01, 0.06],
           'tools.gripper.inertia': [0.004, 0.0, 0.0, 0.005, 0.0, 0.002],
           'tools.gripper.frame': 'tool0',
           'tools.probe.mass': 0.3, 'tools.probe.com': [0.0, 0.0, 0.15]}
GRIPPER_PAYLOAD = Payload(2.0, (0.0, 0.01, 0.06), (0.004, 0.0, 0.0, 0.005, 0.0, 0.002), 'tool0')


def scaled(payload, weight):
    return Payload(weight * payload.mass, payload.com,
                   tuple(weight * value for value in payload.inertia), payload.frame)


def test_tool_switch_ramps_over_the_transition_time_on_a_tilted_base(ur5):
    """payload.tool '' → 'gripper' at t=10 over 2 s, IMU tilted: at t=11 half the gripper."""
    values = {**GRIPPER, 'payload.frame': 'tool0', 'payload.transition_time': 2.0,
              'base_motion.imu_frame': 'base', 'base_motion.timeout': 60.0}
    server = serve(values)
    server.on_base_imu(QUATERNION, (0.0, 0.0, 0.0), STILL_READING, 0, 9.0)
    tilted = R_WORLD_ROOT.T @ G_WORLD
    close(gravity_out(server, 9.5), fixed_base(ur5, tilted))
    moving_before = server.serving.moving
    assert server.apply(settings_from_values({'robot': 'ur5', 'stale_timeout': 0.0, **values,
                                              'payload.tool': 'gripper'}),
                        {'payload.tool'}, 10.0) is None
    assert server.serving.moving is not moving_before  # a new RobotDynamics: a new copy
    assert server.serving.moving.dynamics is server.serving.dynamics
    close(gravity_out(server, 11.0), fixed_base(ur5, tilted, scaled(GRIPPER_PAYLOAD, 0.5)))
    close(gravity_out(server, 12.5), fixed_base(ur5, tilted, GRIPPER_PAYLOAD))
    assert server.diagnostics(12.5).values['base_motion'] == 'imu'  # reading kept


def test_unknown_tool_is_refused_with_the_list():
    with pytest.raises(SettingsError, match="unknown tool 'gripperr'; known tools: "
                                            "gripper, probe"):
        settings_from_values({**GRIPPER, 'payload.frame': 'tool0', 'payload.tool': 'gripperr'})
    with pytest.raises(SettingsError, match='tools.gripper.mas'):
        settings_from_values({'tools.gripper.mas': 1.0})


def test_tool_frame_defaults_to_payload_frame_and_must_be_a_model_frame(ur5):
    settings = settings_from_values({**GRIPPER, 'payload.frame': 'wrist_3_link',
                                     'payload.tool': 'probe'})
    assert settings.payload == Payload(0.3, (0.0, 0.0, 0.15), (0.0,) * 6, 'wrist_3_link')
    server = serve({**GRIPPER, 'payload.frame': 'wrist_3_link', 'payload.tool': 'probe'})
    close(gravity_out(server, 1.0), fixed_base(ur5, payload=settings.payload))
    bad = settings_from_values({'robot': 'ur5', 'tools.far.mass': 1.0,
                                'tools.far.frame': 'no_link', 'payload.tool': 'far'})
    reason = server.apply(bad, {'payload.tool'}, 2.0)
    assert reason is not None and 'tools.far.frame' in reason


BAXTER_LEFT = ('left_s0', 'left_s1', 'left_e0', 'left_e1', 'left_w0', 'left_w1', 'left_w2')
BAXTER_RIGHT = tuple(name.replace('left', 'right') for name in BAXTER_LEFT)


def test_command_groups_split_every_torque_output_in_group_order():
    groups = {'command_groups.right_arm': list(BAXTER_RIGHT[::-1]),
              'command_groups.left_arm': list(BAXTER_LEFT)}
    locked = {'locked_joints': ['l_gripper_l_finger_joint', 'r_gripper_l_finger_joint']}
    server = serve({**groups, **locked}, robot='baxter')
    dynamics = RobotDynamics(load_model(robot='baxter', locked_joints={
        'l_gripper_l_finger_joint': 0.0, 'r_gripper_l_finger_joint': 0.0}))
    q = np.random.default_rng(3).uniform(-1.0, 1.0, dynamics.dof)
    outputs = server.on_joint_state(dynamics.joint_names, q, (), (), 0, 1.0)
    by_name = dict(zip(dynamics.joint_names, dynamics.gravity_torques(q), strict=True))
    assert set(outputs.gravity_groups) == {'left_arm', 'right_arm'}
    close(outputs.gravity_groups['left_arm'], [by_name[name] for name in BAXTER_LEFT])
    close(outputs.gravity_groups['right_arm'], [by_name[name] for name in BAXTER_RIGHT[::-1]])
    assert outputs.inverse_dynamics_groups is None  # no reference: no inverse dynamics
    assert "group 'bad': nope is not a joint of the model" in refused(
        {'command_groups.bad': ['left_s0', 'nope'], **locked}, robot='baxter')
    assert 'r_gripper_l_finger_joint is locked' in refused(
        {'command_groups.bad': ['r_gripper_l_finger_joint'], **locked}, robot='baxter')
