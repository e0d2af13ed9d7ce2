"""What survives a change of robot model, and what a node with bad start-up parameters does.

Real DynamicsNode and LifecycleDynamicsNode instances with a peer node on one executor, plus one
subprocess for the start-up refusal. Numbers are compared with the ROS-free core to 1e-9 (same
double-precision algorithms on the same doubles; see test_node_inprocess.py).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import find_example_robot_urdf, load_model
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode
from robot_dynamics_ros.ros.forward_dynamics_client import (
    ForwardDynamicsClient,
    ForwardDynamicsError,
)
from robot_dynamics_ros.ros.lifecycle_dynamics_node import LifecycleDynamicsNode
from robot_dynamics_ros.ros.qos import robot_description_qos
from robot_dynamics_ros.server.settings import SettingsError

pytestmark = pytest.mark.ros

EXACT = 1e-9
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
UR5 = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
       "wrist_2_joint", "wrist_3_joint")


class Rig(ros_test_utils.RosRig):
    """The shared rig (node under test + peer) with a joint_states publisher."""

    def __init__(self, context, node):
        super().__init__(context, node, "peer")
        self.peer = self.probe
        self.joint_states = self.peer.create_publisher(JointState, "joint_states", 10)

    def output(self, topic: str, message_type=JointState) -> list:
        return self.collect(message_type, topic, RELIABLE_ALL)

    def until(self, predicate, what: str, timeout: float = 10.0):
        return self.spin_until_or_fail(predicate, timeout, f"timed out waiting for {what}")

    def send_until(self, publisher, message, received: list, what: str):
        """Publish ``message`` every 0.2 s until ``received`` grows (best-effort joint_states)."""
        target = len(received) + 1
        for _ in range(50):
            publisher.publish(message)
            if self.spin_until(lambda: len(received) >= target, 0.2):
                return received[-1]
        raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def rig(ros_context, ros_rig):
    def make(node_type=DynamicsNode, **parameters):
        return ros_rig(ros_test_utils.dynamics_node(ros_context, node_type, **parameters),
                       rig_type=Rig)

    return make


def _state(names, positions, velocities=None) -> JointState:
    return JointState(name=list(names), position=[float(x) for x in positions],
                      velocity=[float(x) for x in (velocities if velocities is not None
                                                   else np.zeros(len(names)))])


def _reference(names, accelerations) -> JointTrajectory:
    point = JointTrajectoryPoint(positions=[0.0] * len(names),
                                 accelerations=[float(x) for x in accelerations])
    return JointTrajectory(joint_names=list(names), points=[point])


def test_invalid_start_up_parameters_refuse_to_start(ros_context, ros_env, venv_bin):
    """One bad value does not silently fall back to defaults: the node does not start."""
    with pytest.raises(SettingsError, match="gravity"):
        DynamicsNode(context=ros_context,
                     parameter_overrides=[Parameter("robot", value="ur5"),
                                          Parameter("gravity", value=[0.0, 0.0])])
    command = [sys.executable, "-m", "robot_dynamics_ros.ros.dynamics_node", "--ros-args",
               "-p", "robot:=ur5", "-p", "gravity:=[0.0, 0.0]"]
    finished = subprocess.run(command, env=ros_env, capture_output=True, text=True, timeout=60)
    assert finished.returncode == 1
    assert "cannot start" in finished.stderr and "gravity" in finished.stderr


def test_a_new_model_drops_the_old_reference(rig):
    """A reference for the UR5's joints is not applied to the Panda that replaces it."""
    node_rig = rig(robot="ur5", reference_timeout=0.0, stale_timeout=0.0)
    inverse = node_rig.output("/robot_dynamics/inverse_dynamics")
    references = node_rig.peer.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
    node_rig.until(lambda: references.get_subscription_count() > 0, "discovery")
    references.publish(_reference(UR5, np.full(6, 0.5)))
    node_rig.send_until(node_rig.joint_states, _state(UR5, np.zeros(6)), inverse,
                        "inverse dynamics on the UR5")
    result = node_rig.node.set_parameters([Parameter("robot", value="panda")])[0]
    assert result.successful, result.reason
    panda = RobotDynamics(load_model(robot="panda"))
    names = [*panda.joint_names, "panda_finger_joint2"]
    gravity = node_rig.output("/robot_dynamics/gravity")
    q = np.array([0.1, -0.5, 0.2, -2.0, 0.1, 1.5, 0.7, 0.02])
    answer = node_rig.send_until(node_rig.joint_states, _state(names, [*q, 0.02]), gravity,
                                 "gravity on the Panda")
    np.testing.assert_allclose(answer.effort, panda.gravity_torques(q), rtol=0, atol=EXACT)
    node_rig.spin_for(0.3)  # UR5 answers in flight
    count = len(inverse)
    # joint_states keep arriving (measured mode: each would carry τ_ff if a reference were
    # kept; reference_timeout 0 never expires it): gravity answers them, inverse stays silent.
    for _ in range(5):
        node_rig.send_until(node_rig.joint_states, _state(names, [*q, 0.02]), gravity,
                            "gravity on the Panda")
    node_rig.spin_for(0.3)
    assert len(inverse) == count, "the UR5 reference must not drive the Panda"
    assert "internal_error" not in node_rig.node.rejection_counts


def test_refused_description_is_retried_when_the_parameters_are_fixed(rig):
    """robot_state_publisher latches its URDF once; fixing the parameter must use it."""
    node_rig = rig(locked_joints=["no_such_joint"])
    latched = node_rig.peer.create_publisher(String, "robot_description",
                                             robot_description_qos())
    latched.publish(String(data=find_example_robot_urdf("ur5").read_text()))
    node_rig.until(lambda: "robot_description" in node_rig.node.model_error,
                   "the refusal of the description")
    assert node_rig.node.serving_model is None
    fixed = node_rig.node.set_parameters([Parameter("locked_joints", value=["wrist_3_joint"])])
    assert fixed[0].successful, fixed[0].reason
    serving = node_rig.node.serving_model
    assert serving is not None and serving.joint_names == UR5[:5]


def test_inactive_lifecycle_node_publishes_nothing_and_refuses_requests(rig):
    node_rig = rig(LifecycleDynamicsNode, robot="ur5", **{"publish.coriolis": True})
    node = node_rig.node
    assert node.trigger_configure() is not None
    assert node.serving_model is not None
    coriolis = node_rig.output("/robot_dynamics/coriolis")
    gravity = node_rig.output("/robot_dynamics/gravity")
    for _ in range(10):
        node_rig.joint_states.publish(_state(UR5, np.full(6, 0.3), np.full(6, 0.5)))
        node_rig.spin_for(0.05)
    assert node.serving_model.merger.complete, "the inactive node keeps its state up to date"
    assert coriolis == [] and gravity == []
    client = ForwardDynamicsClient(node_rig.peer)
    future = client.call_async(list(UR5), np.zeros(6), np.zeros(6), np.zeros(6),
                               timeout_sec=10.0)
    node_rig.until(future.done, "the forward-dynamics answer")
    with pytest.raises(ForwardDynamicsError, match="not active"):
        future.result()
    node.trigger_activate()
    node_rig.send_until(node_rig.joint_states, _state(UR5, np.full(6, 0.3), np.full(6, 0.5)),
                        coriolis, "coriolis once active")
    client.destroy()
