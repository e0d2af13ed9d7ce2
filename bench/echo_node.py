"""Raw rclpy echo node: the baseline the dynamics node is measured against (no computation).

It has the node's name and topic names, QoS and executor, so the benchmark driver talks to both
in the same way:

* ``joint_states`` (JointState, best effort, depth ``--depth``) → ``~/gravity`` and, with
  ``--outputs 2``, ``~/inverse_dynamics`` (JointState, reliable, depth ``--depth``): the header
  stamp and names are copied and ``effort`` is the input's ``position`` (the same bytes the node
  would produce for a robot with as many joints as names; no arithmetic).
* ``~/forward_dynamics/request`` (JointTrajectory, reliable keep-all) →
  ``~/forward_dynamics/response`` (reliable keep-all): the request republished unchanged, so the
  response has the request's size.

Run: ``python bench/echo_node.py --executor events --outputs 1`` (stops on SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import sys

from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.ros.qos import joint_states_qos, request_qos, stream_qos
from robot_dynamics_ros.ros.spinning import EXECUTORS, run_node


class EchoNode(Node):
    """Republishes joint_states and forward-dynamics requests with no computation."""

    def __init__(self, outputs: int = 1, depth: int = 10, **node_options):
        super().__init__("robot_dynamics", **node_options)
        # The node's own profiles: the baseline differs from it only in doing no work.
        reliable, keep_all, sensor = stream_qos(depth), request_qos(), joint_states_qos(depth)
        topics = ("~/gravity", "~/inverse_dynamics")[:outputs]
        self._outputs = [self.create_publisher(JointState, topic, reliable)
                            for topic in topics]
        self._reply = JointState()
        self.create_subscription(JointState, "joint_states", self.joint_states_callback, sensor)
        self._trajectory_pub = self.create_publisher(JointTrajectory,
                                                     "~/forward_dynamics/response", keep_all)
        self.create_subscription(JointTrajectory, "~/forward_dynamics/request",
                                 self.trajectory_callback, keep_all)

    def joint_states_callback(self, message: JointState) -> None:
        """Copy stamp, names and positions (as effort) into the reply and publish it."""
        reply = self._reply
        reply.header.stamp = message.header.stamp
        reply.name = message.name
        reply.effort = message.position
        for publisher in self._outputs:
            publisher.publish(reply)

    def trajectory_callback(self, message: JointTrajectory) -> None:
        """Republish the request unchanged."""
        self._trajectory_pub.publish(message)


def main(args: list[str] | None = None) -> int:
    """Parse ``--executor``, ``--outputs``, ``--depth`` and spin until SIGINT/SIGTERM."""
    argv = remove_ros_args(args if args is not None else sys.argv)[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--executor", choices=EXECUTORS, default=EXECUTORS[0])
    parser.add_argument("--outputs", type=int, choices=(1, 2), default=1)
    parser.add_argument("--depth", type=int, default=10)
    options = parser.parse_args(argv)
    return run_node(lambda: EchoNode(options.outputs, options.depth), options.executor, args)


if __name__ == "__main__":
    sys.exit(main())
