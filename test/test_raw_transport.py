"""``ros/raw_transport.py`` with real rclpy nodes in one process, raw and typed alike.

The peer side is always ordinary typed rclpy: a typed publisher feeds ``JointStateInput``, and
typed subscribers receive what ``TorqueOutput`` / ``ArrayOutput`` publish. Both transports must
give identical results (floats compared bit for bit). The executor is the EventsExecutor the
node runs with, driven by ``spin_once`` with deadlines.
"""

from __future__ import annotations

from array import array

import numpy as np
import pytest
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from robot_dynamics_ros.ros.raw_transport import ArrayOutput, JointStateInput, TorqueOutput

pytestmark = pytest.mark.ros

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


class Rig:
    """A node under test and a typed peer node on one EventsExecutor."""

    def __init__(self, context):
        self.node = rclpy.create_node("transport_under_test", context=context)
        self.peer = rclpy.create_node("typed_peer", context=context)
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)

    def spin_until(self, predicate, timeout=10.0):
        return ros_test_utils.spin_until(self.executor, predicate, timeout, step=0.02)

    def close(self):
        for node in (self.node, self.peer):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def rig(ros_context):
    made = Rig(ros_context)
    yield made
    made.close()


def bits(values) -> bytes:
    return np.asarray(values, dtype="<f8").tobytes()


def sample_states():
    names = ["joint_a", "j_bb", "jointccc"]
    states = []
    for index, (position, velocity, effort) in enumerate([
            ([0.1, -0.2, 0.3], [], []),
            ([1.0, 2.0, 3.0], [0.5, 0.25, -0.0], [np.nan, 1e308, -4.0]),
            ([0.0], [], [2.0]),  # mismatched lengths are the server's to refuse
    ]):
        message = JointState(name=names if index != 2 else names[:1])
        message.header.stamp.sec, message.header.stamp.nanosec = 10 + index, 999_999_999
        message.header.frame_id = "base" if index == 1 else ""
        message.position, message.velocity = array("d", position), array("d", velocity)
        message.effort = array("d", effort)
        states.append(message)
    return states


@pytest.mark.parametrize("raw", [True, False])
def test_joint_state_input_delivers_what_a_typed_publisher_sent(rig, raw):
    received, errors = [], []
    JointStateInput(rig.node, "joint_states", received.append, RELIABLE, raw=raw,
                    on_error=lambda error: errors.append(str(error)))
    publisher = rig.peer.create_publisher(JointState, "joint_states", RELIABLE)
    assert rig.spin_until(lambda: publisher.get_subscription_count() > 0)
    sent = sample_states()
    for message in sent:
        publisher.publish(message)
    assert rig.spin_until(lambda: len(received) == len(sent))
    for got, message in zip(received, sent, strict=True):
        assert (got.sec, got.nanosec) == (message.header.stamp.sec,
                                          message.header.stamp.nanosec)
        assert got.frame_id == message.header.frame_id
        assert got.names == tuple(message.name)
        assert bits(got.position) == bits(message.position)
        assert bits(got.velocity) == bits(message.velocity)
        assert bits(got.effort) == bits(message.effort)
    assert errors == []


def test_raw_input_reports_malformed_bytes_and_keeps_receiving(rig):
    received, errors = [], []
    subscription = JointStateInput(rig.node, "joint_states", received.append, RELIABLE,
                                   raw=True, on_error=lambda error: errors.append(str(error)),
                                   max_names=2)
    publisher = rig.peer.create_publisher(JointState, "joint_states", RELIABLE)
    assert rig.spin_until(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(b"\x00\x01\x00\x00\x01")  # bytes straight onto the wire, not a JointState
    publisher.publish(sample_states()[1])  # 3 names: over max_names
    publisher.publish(sample_states()[2])
    assert rig.spin_until(lambda: len(errors) == 2 and len(received) == 1)
    assert "truncated" in errors[0]
    assert "3 names, more than the limit of 2" in errors[1]
    assert received[0].names == ("joint_a",)
    assert subscription.decoder.cache_misses == 1


@pytest.mark.parametrize("steady_says", [True, False, None])
def test_a_message_the_steady_hook_did_not_take_goes_to_the_callback(rig, steady_says):
    """The raw lane's hook sees each message laid out as the previous one; only True takes it.

    False (not taken) and None (a guard that caught an exception in the lane) send the
    message on to the decoder and the callback: a bug in the fast path never drops data.
    """
    received, offered = [], []

    def steady(names, values, columns, sec, nanosec):
        offered.append((names, list(values[columns[0]:columns[0] + len(names)]), sec))
        return steady_says

    JointStateInput(rig.node, "joint_states", received.append, RELIABLE, raw=True,
                    steady=steady)
    publisher = rig.peer.create_publisher(JointState, "joint_states", RELIABLE)
    assert rig.spin_until(lambda: publisher.get_subscription_count() > 0)
    message = sample_states()[0]
    for sec in (1, 2, 3):
        message.header.stamp.sec = sec
        publisher.publish(message)
    expected_received = 1 if steady_says is True else 3  # the first one is always decoded
    assert rig.spin_until(lambda: len(received) == expected_received and len(offered) == 2)
    assert offered == [(("joint_a", "j_bb", "jointccc"), [0.1, -0.2, 0.3], sec)
                       for sec in (2, 3)]
    assert [got.sec for got in received] == ([1] if steady_says is True else [1, 2, 3])


@pytest.mark.parametrize("raw", [True, False])
def test_torque_output_reaches_a_typed_subscriber_as_the_same_message(rig, raw):
    received = []
    rig.peer.create_subscription(JointState, "torques", received.append, RELIABLE)
    output = TorqueOutput(rig.node, "torques", RELIABLE, ["j1", "joint_2", "j3"], raw=raw)
    assert rig.spin_until(lambda: output.get_subscription_count() > 0)
    efforts = [np.array([1.5, -2.25, 1e-300]), np.array([0.0, -0.0, 87.0])]
    output.publish(7, 123, efforts[0])
    output.set_names(["only"])
    output.publish(-1, 0, efforts[1][2:])
    assert rig.spin_until(lambda: len(received) == 2)
    first, second = received
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (7, 123)
    assert first.header.frame_id == "" and first.name == ["j1", "joint_2", "j3"]
    assert len(first.position) == len(first.velocity) == 0
    assert bits(first.effort) == bits(efforts[0])
    assert (second.header.stamp.sec, second.name, list(second.effort)) == (-1, ["only"], [87.0])
    with pytest.raises(ValueError, match="2 effort values for 1 names"):
        output.publish(0, 0, np.zeros(2))


@pytest.mark.parametrize("raw", [True, False])
def test_array_output_reaches_a_typed_subscriber(rig, raw):
    received = []
    rig.peer.create_subscription(Float64MultiArray, "command", received.append, RELIABLE)
    rig.peer.create_subscription(Float64MultiArray, "matrix", received.append, RELIABLE)
    command = ArrayOutput(rig.node, "command", RELIABLE, raw=raw)
    matrix = ArrayOutput(rig.node, "matrix", RELIABLE, dims=[("rows", 2, 4), ("cols", 2, 2)],
                         raw=raw)
    assert rig.spin_until(lambda: command.get_subscription_count() > 0
                          and matrix.get_subscription_count() > 0)
    command.publish(np.array([3.0, -4.5]))
    assert rig.spin_until(lambda: len(received) == 1)
    matrix.publish(np.arange(4.0).reshape(2, 2))
    assert rig.spin_until(lambda: len(received) == 2)
    assert received[0].layout.dim == [] and list(received[0].data) == [3.0, -4.5]
    assert [(d.label, d.size, d.stride) for d in received[1].layout.dim] == [
        ("rows", 2, 4), ("cols", 2, 2)]
    assert list(received[1].data) == [0.0, 1.0, 2.0, 3.0]
