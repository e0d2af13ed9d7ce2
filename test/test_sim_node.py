"""The simulator node ``robot_sim`` as a separate process: state, command mapping, rejections.

Talks to it from the test process over loopback DDS (ROS_DOMAIN_ID of this run).
"""

from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import pytest
import ros_test_utils
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
Q0 = [0.1, -0.5, 0.2, -2.0, 0.3, 1.5, 0.6]  # rad, model order (panda_joint1..7)


@pytest.fixture
def sim_process(tmp_path, ros_env):
    names = [f'panda_joint{i}' for i in range(1, 8)]
    params = {'robot_sim': {'ros__parameters': {
        'robot': 'panda', 'locked_joints': ['panda_finger_joint1'], 'locked_positions': [0.02],
        'command_joints': names[::-1],  # reversed: the node must map by name
        'initial_positions': Q0, 'integrator': 'rk4', 'command_timeout': 0.3,
        'publish_rate': 100.0,
    }}}
    params_path = tmp_path / 'sim.yaml'
    params_path.write_text(yaml.safe_dump(params))
    log_path = tmp_path / 'sim.log'
    env = dict(ros_env, PYTHONPATH=str(ROOT))
    process = ros_test_utils.start_in_session(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.sim_node', '--ros-args',
         '--params-file', str(params_path)], env, log_path)
    try:
        yield process, log_path
    finally:
        ros_test_utils.stop_process_group(process)  # SIGINT, then SIGKILL after 10 s


class Probe(ros_test_utils.RosRig):
    """The shared rig's probe: commands the simulator process and records its joint_states."""

    def __init__(self, context):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        super().__init__(context, None, 'sim_probe')
        self.node = self.probe  # the test's own node
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.states = []
        self.node.create_subscription(JointState, 'joint_states', self.states.append, qos)
        self.command_pub = self.node.create_publisher(Float64MultiArray,
                                                      '/robot_sim/effort_command', qos)
        self.message_type = Float64MultiArray

    def send(self, values):
        self.command_pub.publish(self.message_type(data=[float(x) for x in values]))


def test_sim_node_holds_under_gravity_torque_and_falls_without(sim_process, ros_rig):
    process, log_path = sim_process
    probe = ros_rig(rig_type=Probe)
    dynamics = RobotDynamics(load_model(robot='panda',
                                        locked_joints={'panda_finger_joint1': 0.02}))
    gravity = dynamics.gravity_torques(np.array(Q0))

    # Frozen until the first command: the initial pose, at rest, zero effort, stamped.
    assert probe.spin_until(lambda: len(probe.states) >= 3 or process.poll() is not None,
                             30.0)
    assert process.poll() is None and len(probe.states) >= 3, log_path.read_text()
    first = probe.states[-1]
    assert list(first.name) == list(dynamics.joint_names)
    np.testing.assert_array_equal(first.position, Q0)
    np.testing.assert_array_equal(first.velocity, np.zeros(7))
    np.testing.assert_array_equal(first.effort, np.zeros(7))
    assert first.header.stamp.sec > 0

    # g(q0) sent in the reversed command_joints order comes back in model order, unchanged
    # (float64 end to end; g is far below the 87/12 N m limits, so no clamping).
    probe.states.clear()
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # keep it fresh (command_timeout 0.3 s)
        probe.send(gravity[::-1])
        probe.spin_until(lambda: False, 0.05)
    held = [s for s in probe.states if np.any(s.effort)]
    assert len(held) >= 10
    np.testing.assert_array_equal(held[-1].effort, gravity)
    # τ = g(q) with the arm at rest: q̈ = 0 up to rounding (1e-12 rad/s² → ~1e-12 rad in 1 s);
    # a joint-order mix-up would put e.g. joint4's 22 N m on joint5 and move it by > 0.1 rad.
    assert np.abs(np.array(held[-1].position) - Q0).max() < 1e-6
    stamps = [s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in held]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))

    # Bad commands are refused with a reason and the good one stays applied.
    probe.send(gravity[:3])
    probe.send([float('nan')] * 7)
    probe.send(gravity[::-1])
    probe.states.clear()
    assert probe.spin_until(lambda: len(probe.states) >= 3, 5.0)
    np.testing.assert_array_equal(probe.states[-1].effort, gravity)

    # No command for longer than command_timeout: zero effort, the arm falls.
    probe.states.clear()
    assert probe.spin_until(
        lambda: probe.states and not np.any(probe.states[-1].effort), 5.0)
    probe.spin_until(lambda: False, 0.5)
    fallen = np.array(probe.states[-1].position)
    # Free fall from rest for >= 0.2 s: joint 4 alone (g4 = 22 N m on ~1 kg m^2) moves by
    # ~½·20·0.2² = 0.4 rad; 0.01 rad is far above the held drift and far below the fall.
    assert np.abs(fallen - Q0).max() > 0.01

    log = log_path.read_text()
    assert 'rejected wrong_length' in log and 'expected 7' in log
    assert 'rejected non_finite' in log
    assert 'applying zero effort' in log


def test_sim_node_refuses_a_bad_configuration(tmp_path, ros_env):
    env = dict(ros_env, PYTHONPATH=str(ROOT))
    result = subprocess.run(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.sim_node', '--ros-args',
         '-p', 'robot:=panda', '-p', 'initial_positions:=[0.0, 1.0]'],
        env=env, capture_output=True, text=True, timeout=60, start_new_session=True)
    assert result.returncode == 1
    assert 'initial_positions needs 8 finite values' in result.stderr
