"""The managed node ``lifecycle_dynamics_node``, driven through its lifecycle services.

The node runs as a separate process; this test process calls ``/robot_dynamics/change_state``
and ``get_state`` (lifecycle_msgs) like a lifecycle manager, feeds joint_states and checks the
torque outputs against the core.
"""

from pathlib import Path
import sys
import time

import numpy as np
import pytest
import ros_test_utils

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
Q = np.array([0.2, -0.6, 0.1, -2.1, 0.2, 1.4, 0.5])  # rad, panda_joint1..7
ARM = [f'panda_joint{i}' for i in range(1, 8)]


def start_node(tmp_path, ros_env, *ros_args):
    return ros_test_utils.start_in_session(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.lifecycle_dynamics_node', '--ros-args',
         '--params-file', str(ROOT / 'config' / 'panda.yaml'), *ros_args],
        dict(ros_env, PYTHONPATH=str(ROOT)), tmp_path / 'node.log')


class Manager(ros_test_utils.RosRig):
    """The shared rig's probe as lifecycle client + joint_states source + output recorder."""

    def __init__(self, context):
        from lifecycle_msgs.srv import ChangeState, GetState
        from rcl_interfaces.srv import SetParameters
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        super().__init__(context, None, 'lifecycle_manager_probe')
        self.node = self.probe  # the test's own node
        self.change = self.node.create_client(ChangeState, '/robot_dynamics/change_state')
        self.get = self.node.create_client(GetState, '/robot_dynamics/get_state')
        self.set_parameters = self.node.create_client(SetParameters,
                                                      '/robot_dynamics/set_parameters')
        self.joint_pub = self.node.create_publisher(JointState, 'joint_states', 10)
        self.gravity = []  # (receive time, effort)
        self.commands = []
        self.node.create_subscription(
            JointState, '/robot_dynamics/gravity',
            lambda m: self.gravity.append((time.monotonic(), np.array(m.effort))), 50)
        self.node.create_subscription(
            Float64MultiArray, '/robot_dynamics/gravity/command',
            lambda m: self.commands.append(np.array(m.data)), 50)
        self.joint_state = JointState(name=ARM, position=Q.tolist(), velocity=[0.0] * 7)
        self.next_publish = 0.0

    def spin(self, duration, until=None):
        """Spin (publishing joint_states at ~50 Hz) for ``duration`` s or until ``until()``."""
        deadline = time.monotonic() + duration
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            if time.monotonic() >= self.next_publish:
                self.joint_state.header.stamp = self.node.get_clock().now().to_msg()
                self.joint_pub.publish(self.joint_state)
                self.next_publish = time.monotonic() + 0.02
            self.executor.spin_once(timeout_sec=0.01)
        return until() if until is not None else False

    def wait_for_services(self, timeout=30.0):
        """Both lifecycle services matched: a request sent before is lost.

        Waiting for ``get_state`` alone let the first ``change_state`` go out before its
        service was matched (CI: "did not answer" after 15 s, the rerun passed).
        """
        return all(client.wait_for_service(timeout_sec=timeout)
                   for client in (self.get, self.change))

    def call(self, client, request, timeout=15.0):
        future = client.call_async(request)
        assert self.spin(timeout, future.done), f'{client.srv_name} did not answer'
        return future.result()

    def transition(self, transition_id):
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request(transition=Transition(id=transition_id))
        return self.call(self.change, request).success

    def state(self):
        from lifecycle_msgs.srv import GetState

        return self.call(self.get, GetState.Request()).current_state.label


def test_lifecycle_configure_activate_ramp_deactivate_cleanup_shutdown(tmp_path, ros_env,
                                                                       ros_rig):
    from lifecycle_msgs.msg import Transition

    ramp = 1.0  # s
    process = start_node(tmp_path, ros_env, '-p', f'activation_ramp:={ramp}')
    try:
        manager = ros_rig(rig_type=Manager)
        assert manager.wait_for_services(), (tmp_path / 'node.log').read_text()
        assert manager.state() == 'unconfigured'
        manager.spin(0.3)
        assert not manager.gravity  # nothing loaded, nothing published

        assert manager.transition(Transition.TRANSITION_CONFIGURE)
        assert manager.state() == 'inactive'
        manager.spin(0.4)
        assert not manager.gravity  # configured but inactive: outputs off

        assert manager.transition(Transition.TRANSITION_ACTIVATE)
        activated = time.monotonic()
        assert manager.state() == 'active'
        manager.spin(ramp + 3.0, lambda: len(manager.gravity) > 5
                     and manager.gravity[-1][0] > activated + ramp + 0.3)
        expected = RobotDynamics(load_model(
            robot='panda', locked_joints={'panda_finger_joint1': 0.02})).gravity_torques(Q)
        efforts = np.array([effort for _, effort in manager.gravity])
        # Every output is gain(t) · g(q): one common factor per message. Joints with |g| >
        # 0.5 N m give it to ~1e-15 relative (float64 products); 1e-9 allows the clamp-free
        # path's rounding and nothing else.
        strong = np.abs(expected) > 0.5
        gains = efforts[:, strong] / expected[strong]
        assert np.ptp(gains, axis=1).max() < 1e-9
        gain = gains[:, 0]
        assert gain[0] < 1.0  # ramp-in: the first torque is not the full g(q)
        assert np.all(np.diff(gain) >= -1e-12)  # never decreasing
        assert gain[-1] == pytest.approx(1.0, abs=1e-12)  # full after activation_ramp
        np.testing.assert_allclose(efforts[-1], expected, rtol=1e-12, atol=1e-12)
        assert manager.commands  # command_joints (the 7 arm joints) in panda.yaml order
        np.testing.assert_allclose(manager.commands[-1], expected, rtol=1e-12, atol=1e-12)

        assert manager.transition(Transition.TRANSITION_DEACTIVATE)
        assert manager.state() == 'inactive'
        manager.spin(0.2)  # let messages already in flight arrive
        count = len(manager.gravity)
        manager.spin(0.6)
        assert len(manager.gravity) == count  # inactive: outputs stopped

        assert manager.transition(Transition.TRANSITION_CLEANUP)
        assert manager.state() == 'unconfigured'
        assert manager.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        # Finalized: the process exits by itself, cleanly.
        assert process.wait(timeout=15) == 0
    finally:
        ros_test_utils.stop_process_group(process)  # SIGINT, then SIGKILL after 10 s


def test_configure_with_a_bad_model_fails_and_stays_unconfigured(tmp_path, ros_env,
                                                                  ros_rig):
    from lifecycle_msgs.msg import Transition
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    process = start_node(tmp_path, ros_env, '-p', 'robot:=no_such_robot')
    try:
        manager = ros_rig(rig_type=Manager)
        assert manager.wait_for_services(), (tmp_path / 'node.log').read_text()
        assert not manager.transition(Transition.TRANSITION_CONFIGURE)
        assert manager.state() == 'unconfigured'
        assert 'no_such_robot' in (tmp_path / 'node.log').read_text()
        # Fixing the parameter while unconfigured loads nothing yet; configure then succeeds.
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value='panda')
        result = manager.call(manager.set_parameters, SetParameters.Request(
            parameters=[Parameter(name='robot', value=value)]))
        assert result.results[0].successful, result.results[0].reason
        assert manager.transition(Transition.TRANSITION_CONFIGURE)
        assert manager.state() == 'inactive'
    finally:
        ros_test_utils.stop_process_group(process)  # SIGINT, then SIGKILL after 10 s


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_invalid_transition_requests_are_refused_and_the_node_lives(tmp_path, ros_env,
                                                                    ros_context, executor):
    """Any peer may send ChangeState: one that is not valid now gets success=false, no exit."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    process = ros_test_utils.start_in_session(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.lifecycle_dynamics_node',
         '--executor', executor, '--ros-args',
         '--params-file', str(ROOT / 'config' / 'panda.yaml')],
        dict(ros_env, PYTHONPATH=str(ROOT)), tmp_path / 'node.log')
    try:
        manager = Manager(ros_context)
        assert manager.wait_for_services(), (tmp_path / 'node.log').read_text()
        for transition_id in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_DEACTIVATE,
                              Transition.TRANSITION_CLEANUP, 99):
            assert not manager.transition(transition_id)
            assert process.poll() is None, (tmp_path / 'node.log').read_text()
            assert manager.state() == 'unconfigured'
        request = ChangeState.Request(transition=Transition(label='no_such_transition'))
        assert not manager.call(manager.change, request).success
        # Still a working managed node: the valid path goes on from where it was.
        assert manager.transition(Transition.TRANSITION_CONFIGURE)
        assert not manager.transition(Transition.TRANSITION_CONFIGURE)  # again: not valid
        assert manager.state() == 'inactive'
        log = (tmp_path / 'node.log').read_text()
        assert "not valid in state 'unconfigured'" in log
        assert process.poll() is None
    finally:
        ros_test_utils.stop_process_group(process)
