"""The QoS profiles of the node's interface, in one place (node, client and benchmark share them).

* joint_states: best effort, keep last ``depth``, volatile. A best-effort subscription is
  reached by reliable publishers (joint_state_broadcaster) and best-effort ones alike.
* torque outputs and other streams: reliable, keep last ``depth``, volatile.
* requests, responses and trajectories: reliable, keep all — never dropped by a full queue.
* robot_description: reliable, transient local, depth 1 (the robot_state_publisher convention).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def joint_states_qos(depth: int = 10) -> QoSProfile:
    """Sensor-style subscription QoS for ``joint_states``."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)


def stream_qos(depth: int = 10) -> QoSProfile:
    """Reliable keep-last QoS of the torque outputs, references and tip wrenches."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def request_qos() -> QoSProfile:
    """Reliable keep-all QoS of forward-dynamics requests/responses and trajectories."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def robot_description_qos() -> QoSProfile:
    """Latched QoS of ``robot_description``."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
