"""The node with a moving base, tool presets and command groups, in-process (issue 15).

A real DynamicsNode and a probe on one executor (the shared ``RosRig``). Expected torques come
from the core (:class:`RobotDynamics` with the equivalent gravity vector, a payload scaled in
closed form, joint names looked up in the model's vector), never from the node's output.
Tolerance 1e-9 N·m as in test_node_inprocess (float64 message fields round-trip exactly; the
moving-base recursion differs from the fixed-base one by a few ulp).
"""

from __future__ import annotations

import math
from pathlib import Path

from geometry_msgs.msg import Vector3Stamped
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

pytestmark = pytest.mark.ros

EXACT = 1e-9
G_WORLD = np.array([0.0, 0.0, -9.81])
UR5 = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
       'wrist_2_joint', 'wrist_3_joint')
Q = np.array([0.4, -1.0, 1.1, -0.6, 1.3, 0.2])
#: UR5 frame 'base' is Rz(pi) on the root link (base_link-base_fixed_joint rpy 0 0 -pi).
R_ROOT_BASE = np.diag([-1.0, -1.0, 1.0])
AXIS, ANGLE = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5]), 0.5
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
CONFIG = Path(__file__).resolve().parents[1] / 'config'


def rodrigues(axis, angle):
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k


R_WORLD_IMU = rodrigues(AXIS, ANGLE)
TILTED_GRAVITY_IN_ROOT = (R_WORLD_IMU @ R_ROOT_BASE.T).T @ G_WORLD


class Rig(ros_test_utils.RosRig):
    """The shared rig with publishers for joint_states, ~/base_imu and ~/gravity_vector."""

    def __init__(self, context, node):
        super().__init__(context, node, 'mobile_probe')
        self.joint_states = self.probe.create_publisher(JointState, 'joint_states', 10)
        self.imu = self.probe.create_publisher(Imu, '/robot_dynamics/base_imu', 10)
        self.gravity_vector = self.probe.create_publisher(
            Vector3Stamped, '/robot_dynamics/gravity_vector', 10)

    def output(self, topic, message_type=JointState):
        received = self.collect(message_type, topic, RELIABLE_ALL)
        self.spin_until_or_fail(lambda: self.node.count_publishers(topic) > 0
                                and self.probe.count_subscribers(topic) > 0, 10.0, 'discovery')
        return received

    def diagnostic(self, key):
        return {pair.key: pair.value for pair in self.node.diagnostics_status().values}[key]

    def send_until(self, publisher, message, predicate, what):
        """Publish ``message`` every 0.1 s (best-effort inputs) until ``predicate()``."""
        self.spin_until_or_fail(lambda: publisher.get_subscription_count() > 0, 10.0,
                                'discovery')
        for _ in range(100):
            publisher.publish(message)
            if self.spin_until(predicate, 0.1):
                return
        raise AssertionError(f'timed out waiting for {what}')

    def gravity_for(self, received, names, q):
        """Publish joint_states until one more ~/gravity arrives; its efforts."""
        target = len(received) + 1
        self.send_until(self.joint_states, JointState(name=list(names), position=list(q)),
                        lambda: len(received) >= target, '~/gravity')
        return np.array(received[-1].effort)


@pytest.fixture
def rig(ros_context, ros_rig):
    def make(**parameters):
        return ros_rig(ros_test_utils.dynamics_node(ros_context, **parameters), rig_type=Rig)

    return make


def still_imu(quaternion=None) -> Imu:
    """A still IMU tilted by R_WORLD_IMU: it reads the specific force −g in its axes."""
    message = Imu()
    message.header.frame_id = 'base'
    if quaternion is None:
        message.orientation_covariance[0] = -1.0  # no orientation
    else:
        (message.orientation.x, message.orientation.y, message.orientation.z,
         message.orientation.w) = quaternion
    force = -R_WORLD_IMU.T @ G_WORLD
    (message.linear_acceleration.x, message.linear_acceleration.y,
     message.linear_acceleration.z) = (float(x) for x in force)
    return message


def fixed_base(gravity=G_WORLD, payload=None, q=Q, robot='ur5'):
    dynamics = RobotDynamics(load_model(robot=robot), gravity=gravity)
    if payload is not None:
        dynamics.set_payload(payload)
    return dynamics.gravity_torques(q)


def assert_exact(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=EXACT)


def test_tilted_still_imu_gives_the_gravity_parameter_rotated_then_falls_back(rig):
    node_rig = rig(robot='ur5', stale_timeout=0.0, **{'base_motion.imu_frame': 'base',
                                                      'base_motion.timeout': 1.5})
    gravity = node_rig.output('/robot_dynamics/gravity')
    quaternion = (*(AXIS * math.sin(ANGLE / 2.0)), math.cos(ANGLE / 2.0))
    node_rig.send_until(node_rig.imu, still_imu(quaternion),
                        lambda: node_rig.diagnostic('base_motion') == 'imu', 'the IMU')
    expected = fixed_base(TILTED_GRAVITY_IN_ROOT)
    assert_exact(node_rig.gravity_for(gravity, UR5, Q), expected)
    assert np.abs(expected - fixed_base()).max() > 1.0  # the tilt is visible
    # no IMU for longer than base_motion.timeout: the gravity parameter, reported as fallback
    node_rig.spin_until_or_fail(lambda: node_rig.diagnostic('base_motion') == 'fallback', 10.0,
                                'the fallback')
    assert node_rig.node.diagnostics_status().level == b'\x01'  # WARN
    assert_exact(node_rig.gravity_for(gravity, UR5, Q), fixed_base())


def test_stale_imu_stops_the_torque_outputs_when_configured(rig):
    node_rig = rig(robot='ur5', stale_timeout=0.0, **{'base_motion.imu_frame': 'base',
                                                      'base_motion.on_stale': 'stop'})
    gravity = node_rig.output('/robot_dynamics/gravity')
    node_rig.send_until(node_rig.joint_states, JointState(name=list(UR5), position=list(Q)),
                        lambda: node_rig.node.rejection_counts.get('base_motion_stale', 0) >= 2,
                        'the refusals')
    assert gravity == []
    assert node_rig.diagnostic('base_motion') == 'stale'
    assert node_rig.node.diagnostics_status().level == b'\x02'  # ERROR
    # a fresh reading (no orientation: the torques do not need it) resumes the outputs
    node_rig.send_until(node_rig.imu, still_imu(),
                        lambda: node_rig.diagnostic('base_motion') == 'imu', 'the IMU')
    node_rig.send_until(node_rig.joint_states, JointState(name=list(UR5), position=list(Q)),
                        lambda: gravity, '~/gravity')
    assert_exact(np.array(gravity[-1].effort), fixed_base(TILTED_GRAVITY_IN_ROOT))


def test_gravity_vector_in_a_model_frame(rig):
    node_rig = rig(robot='ur5', stale_timeout=0.0, **{'base_motion.timeout': 60.0})
    gravity = node_rig.output('/robot_dynamics/gravity')
    message = Vector3Stamped()
    message.header.frame_id = 'base'
    message.vector.x, message.vector.y, message.vector.z = 1.0, -2.0, -2.9
    node_rig.send_until(node_rig.gravity_vector, message,
                        lambda: node_rig.diagnostic('base_motion') == 'gravity_vector',
                        'the gravity vector')
    assert_exact(node_rig.gravity_for(gravity, UR5, Q),
                 fixed_base(R_ROOT_BASE @ np.array([1.0, -2.0, -2.9])))
    message.header.frame_id = 'tool0'  # moves with the arm: refused, counted
    node_rig.send_until(node_rig.gravity_vector, message,
                        lambda: node_rig.node.rejection_counts.get('bad_gravity_vector'),
                        'the refusal')


GRIPPER = Payload(2.0, (0.0, 0.01, 0.06), (0.004, 0.0, 0.0, 0.005, 0.0, 0.002), 'tool0')
TOOLS = {'tools.gripper.mass': GRIPPER.mass, 'tools.gripper.com': list(GRIPPER.com),
         'tools.gripper.inertia': list(GRIPPER.inertia), 'tools.gripper.frame': 'tool0',
         'tools.probe.mass': 0.3, 'payload.frame': 'tool0'}


def test_tool_switch_ramps_and_an_unknown_tool_is_refused_with_the_list(rig):
    node_rig = rig(robot='ur5', stale_timeout=0.0, **TOOLS,
                   **{'payload.transition_time': 1.0})
    node = node_rig.node
    assert node.get_parameter('tools.gripper.mass').value == 2.0  # declared from overrides
    gravity = node_rig.output('/robot_dynamics/gravity')
    bare, loaded = fixed_base(), fixed_base(payload=GRIPPER)
    assert_exact(node_rig.gravity_for(gravity, UR5, Q), bare)
    result = node.set_parameters([Parameter('payload.tool', value='gripperr')])[0]
    assert not result.successful
    assert "unknown tool 'gripperr'; known tools: gripper, probe" in result.reason
    assert node.set_parameters([Parameter('payload.tool', value='gripper')])[0].successful
    # during the ramp: τ = τ0 + α (τ1 − τ0) with one α in (0, 1) for every joint
    during = node_rig.gravity_for(gravity, UR5, Q)
    moving = np.abs(loaded - bare) > 0.05
    alphas = (during - bare)[moving] / (loaded - bare)[moving]
    assert 0.0 < alphas[0] < 1.0
    np.testing.assert_allclose(alphas, alphas[0], rtol=0.0, atol=1e-9)
    node_rig.spin_for(1.1)
    assert_exact(node_rig.gravity_for(gravity, UR5, Q), loaded)
    # a preset's values may change at run time; they are validated like every parameter
    bad = node.set_parameters([Parameter('tools.gripper.mass', value=-1.0)])[0]
    assert not bad.successful and 'mass' in bad.reason


LEFT = ('left_s0', 'left_s1', 'left_e0', 'left_e1', 'left_w0', 'left_w1', 'left_w2')
RIGHT = tuple(name.replace('left', 'right') for name in LEFT)


def test_baxter_params_file_publishes_one_command_per_arm(ros_context, ros_rig):
    """config/baxter.yaml as a user starts it: each group's command is g(q) at its joints."""
    node = DynamicsNode(context=ros_context, cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'baxter.yaml'),
        '-p', 'stale_timeout:=0.0'])
    node_rig = ros_rig(node, rig_type=Rig)
    assert node.get_parameter('command_groups.left_arm').value == list(LEFT)
    left = node_rig.output('/robot_dynamics/gravity/command/left_arm', Float64MultiArray)
    right = node_rig.output('/robot_dynamics/gravity/command/right_arm', Float64MultiArray)
    dynamics = RobotDynamics(load_model(robot='baxter', locked_joints={
        'l_gripper_l_finger_joint': 0.0, 'r_gripper_l_finger_joint': 0.0}))
    q = np.random.default_rng(5).uniform(-1.0, 1.0, dynamics.dof)
    node_rig.send_until(node_rig.joint_states,
                        JointState(name=list(dynamics.joint_names), position=list(q)),
                        lambda: left and right, 'both arms')
    by_name = dict(zip(dynamics.joint_names, dynamics.gravity_torques(q), strict=True))
    assert_exact(left[-1].data, [by_name[name] for name in LEFT])
    assert_exact(right[-1].data, [by_name[name] for name in RIGHT])
    assert np.abs(left[-1].data).max() > 1.0
    result = node.set_parameters([Parameter('command_groups.left_arm', value=['left_s0'])])[0]
    assert not result.successful  # read-only: the publishers are made at start-up
