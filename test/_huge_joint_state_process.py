"""A separate process that publishes one JointState with a million names, as bytes (test helper).

Usage: ``python _huge_joint_state_process.py TOPIC COUNT``. Builds the bytes with
``test_raw_joint_states.huge_joint_state``, waits until the topic's subscription is matched,
prints ``ready``, publishes once (reliable) when a line arrives on stdin, prints ``sent`` and
exits 0 (1 after 60 s without a match or a line). Bounded by construction.

It runs in its own process so that building and sending 16 MB does not stall the test's
executor, which must keep the good stream going and answered meanwhile.
"""

from pathlib import Path
import select
import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_raw_joint_states import huge_joint_state  # noqa: E402


def main() -> int:
    topic, count = sys.argv[1], int(sys.argv[2])
    data = huge_joint_state(count)
    deadline = time.monotonic() + 60.0
    rclpy.init()
    node = rclpy.create_node("huge_joint_state_sender")
    try:
        publisher = node.create_publisher(JointState, topic, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE))
        while publisher.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        print("ready", flush=True)
        while not select.select([sys.stdin], [], [], 0.05)[0]:
            if time.monotonic() > deadline:
                return 1
            rclpy.spin_once(node, timeout_sec=0.0)
        sys.stdin.readline()
        publisher.publish(data)
        print("sent", flush=True)
        end = time.monotonic() + 2.0  # let DDS deliver the fragments (reliable)
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
