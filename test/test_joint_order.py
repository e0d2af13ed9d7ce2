"""joint_states with exactly the model's joints in another order (no foreign joint).

The merger copies a message without index arrays only when its names are the model's, in the
model's order; any other order must be permuted. The in-process node tests elsewhere always add
a foreign joint to shuffled messages (which takes the general path), so here the messages name
exactly the model's joints: reversed, rotated and shuffled, alternating with the model order
(each order has its own cached index map). Expected torques come from the numpy oracle
(``reference_dynamics``): exact algorithms on the same doubles, 1e-9 N·m.
"""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import reference_dynamics as rd
import ros_test_utils
from sensor_msgs.msg import JointState

from robot_dynamics_ros.core.joint_state_merger import JointStateMerger
from robot_dynamics_ros.core.model_loading import load_model

UR5 = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
       "wrist_2_joint", "wrist_3_joint")
ORDERS = [tuple(range(6)), tuple(reversed(range(6))), (1, 2, 3, 4, 5, 0), (3, 0, 5, 1, 4, 2)]
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def test_merger_permutes_a_message_of_exactly_the_models_joints():
    merger = JointStateMerger(UR5)
    rng = np.random.default_rng(21)
    for _ in range(2):  # second round: the cached index maps
        for order in ORDERS:
            q, v = rng.uniform(-3.0, 3.0, 6), rng.uniform(-1.0, 1.0, 6)
            update = merger.update([UR5[i] for i in order], list(q[list(order)]),
                                   list(v[list(order)]))
            assert update.accepted and update.matched == 6
            np.testing.assert_array_equal(merger.positions, q)
            np.testing.assert_array_equal(merger.velocities, v)


@pytest.mark.ros
def test_node_answers_reordered_joint_states_in_model_order(ros_context, ros_namespace):
    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    reference = rd.ReferenceRobot.from_urdf(load_model(robot="ur5").urdf_xml)
    assert tuple(reference.joint_names) == UR5
    node = DynamicsNode(context=ros_context, namespace=ros_namespace, parameter_overrides=[
        Parameter("robot", value="ur5"), Parameter("stale_timeout", value=0.0)])
    peer = rclpy.create_node("peer", namespace=ros_namespace, context=ros_context)
    executor = ros_test_utils.executor_with(ros_context, node, peer)
    try:
        gravity = ros_test_utils.collect(peer, JointState, "robot_dynamics/gravity",
                                         RELIABLE_ALL)
        publisher = peer.create_publisher(JointState, "joint_states", 10)
        ros_test_utils.spin_until_or_fail(
            executor, lambda: publisher.get_subscription_count() and peer.count_publishers(
                f"{ros_namespace}/robot_dynamics/gravity"), 10.0, "discovery")
        rng = np.random.default_rng(22)
        for order in ORDERS * 2:
            q = rng.uniform(-3.0, 3.0, 6)
            message = JointState(name=[UR5[i] for i in order],
                                 position=[float(q[i]) for i in order])
            count = len(gravity)
            for _ in range(50):  # best effort: resend until answered
                publisher.publish(message)
                if ros_test_utils.spin_until(executor, lambda c=count: len(gravity) > c, 0.2):
                    break
            ros_test_utils.spin_until(executor, lambda: False, 0.05)
            answer = gravity[-1]
            assert tuple(answer.name) == UR5  # output in model order, whatever the input order
            np.testing.assert_allclose(answer.effort, reference.gravity_torques(q), rtol=0,
                                       atol=1e-9)
    finally:
        ros_test_utils.shutdown(executor, node, peer)
