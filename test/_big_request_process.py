"""A separate process that sends one huge forward-dynamics request as bytes (test helper).

Usage: ``python _big_request_process.py '{"topic": "/ns/robot_dynamics", "id": "big",
"names": [...], "points": 1000000, "timeout": 60.0}'``. Builds the request with
:func:`robot_dynamics_ros.ros.cdr.encode_joint_trajectory` (positions, velocities and effort
of width ``len(names)``, zeros), publishes it once on ``<topic>/forward_dynamics/request``
(reliable, keep all) once the node's subscription is matched, waits for the error status
whose name is the request id, prints one JSON line (``bytes``, ``seconds_to_error``,
``message``) and exits 0, or exits 1 after ``timeout`` s. Bounded by construction.

It runs in its own process so that serializing and sending ~200 MB does not stall the test's
executor, which must keep answering the joint_states stream meanwhile.
"""

import json
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.ros import cdr

KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def main() -> int:
    spec = json.loads(sys.argv[1])
    deadline = time.monotonic() + float(spec.get("timeout", 60.0))
    width, count = len(spec["names"]), int(spec["points"])
    zeros = np.zeros((count, width))
    data = cdr.encode_joint_trajectory(0, 0, spec["id"], spec["names"], zeros, zeros,
                                       np.zeros((count, 0)), zeros)
    rclpy.init()
    node = rclpy.create_node("big_request_sender")
    errors = []
    try:
        node.create_subscription(DiagnosticStatus, spec["topic"] + "/forward_dynamics/error",
                                 errors.append, KEEP_ALL)
        request_topic = spec["topic"] + "/forward_dynamics/request"
        publisher = node.create_publisher(JointTrajectory, request_topic, KEEP_ALL)
        while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        sent = time.monotonic()
        publisher.publish(data)
        while not any(e.name == spec["id"] for e in errors) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        answer = [e for e in errors if e.name == spec["id"]]
        print(json.dumps({"bytes": len(data), "seconds_to_error": time.monotonic() - sent,
                          "message": answer[0].message if answer else None}), flush=True)
        return 0 if answer else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
