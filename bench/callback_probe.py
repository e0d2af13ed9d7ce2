"""Executor-thread CPU per callback of raw joint_states callbacks, stage by stage; not a test.

One process, EventsExecutor, a publisher thread sending the Panda joint_states bytes at 1 kHz
(2000 messages) to a ``raw=True`` subscription whose callback does one variant of the raw
gravity path. ``time.thread_time_ns`` around the callback body counts only the executor
thread's CPU (not DDS threads, not the publisher thread). Comparing the variants shows what
each library call costs when it runs once per millisecond, with caches cooled by whatever else
the machine runs, instead of in a tight ``timeit`` loop.

Run: ``.venv/bin/python bench/callback_probe.py VARIANT [VARIANT ...]`` with variants from
:data:`VARIANTS` (default: all); one line per variant (median, p90, mean µs).
"""

from __future__ import annotations

import os
from pathlib import Path
import sys
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

VARIANTS = ("nothing", "isfinite", "gravity", "decode", "decode_gravity",
            "decode_gravity_encode", "decode_gravity_encode_publish", "full", "publish_fixed",
            "echo")


def probe(variant: str, messages: int = 2000) -> np.ndarray:
    """Executor-thread CPU (µs) of each callback of ``variant``."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    import run_bench
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model
    from robot_dynamics_ros.ros import cdr

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("callback_probe", context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    loaded = load_model(robot="panda", locked_joints={"panda_finger_joint1": 0.02})
    dynamics = RobotDynamics(loaded)
    joints = tuple(loaded.independent_joint_names)
    message = run_bench.joint_state_message("panda")
    data = serialize_message(message)
    index = np.array([list(message.name).index(name) for name in joints])
    decoder, encoder = cdr.JointStateDecoder(), cdr.JointStateEncoder(joints)
    q = np.asarray(message.position)[index]
    fixed = encoder.encode(1, 2, q)
    out = node.create_publisher(JointState, "/callback_probe/out", reliable)
    node.create_subscription(JointState, "/callback_probe/out", lambda _: None, reliable,
                             raw=True)

    def decode_gravity(received):
        decoded = decoder.decode(received)
        return decoded, dynamics.gravity_torques(decoded.position[index])

    def full(received):
        decoded, torques = decode_gravity(received)
        if np.isfinite(torques).all():
            out.publish(encoder.encode(decoded.sec, decoded.nanosec, torques))

    def with_publish(received):
        decoded, torques = decode_gravity(received)
        out.publish(encoder.encode(decoded.sec, decoded.nanosec, torques))

    bodies = {
        "nothing": lambda received: None,
        "isfinite": lambda received: np.isfinite(q).all(),
        "gravity": lambda received: dynamics.gravity_torques(q),
        "decode": decoder.decode,
        "decode_gravity": decode_gravity,
        "decode_gravity_encode": lambda received: encoder.encode(
            0, 0, decode_gravity(received)[1]),
        "decode_gravity_encode_publish": with_publish,
        "full": full,
        "publish_fixed": lambda received: out.publish(fixed),
        "echo": out.publish,
    }
    body, costs, clock = bodies[variant], [], time.thread_time_ns

    def callback(received):
        started = clock()
        body(received)
        costs.append(clock() - started)

    node.create_subscription(JointState, "/callback_probe/in", callback, best_effort, raw=True)
    publisher = node.create_publisher(JointState, "/callback_probe/in", best_effort)
    deadline = time.monotonic() + 10.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    done = threading.Event()

    def publish_all():
        start = time.perf_counter()
        for number in range(messages):
            while time.perf_counter() < start + number * 1e-3:
                time.sleep(0.0002)
            publisher.publish(data)
        done.set()

    threading.Thread(target=publish_all, daemon=True).start()
    deadline = time.monotonic() + messages * 3e-3 + 10.0
    while not done.is_set() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for _ in range(10):
        executor.spin_once(timeout_sec=0.01)
    executor.remove_node(node)
    node.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=context)
    return np.array(costs) / 1e3


def main(argv: list[str]) -> int:
    """Probe each variant named in ``argv`` (default: all) and print one line each."""
    for variant in argv or VARIANTS:
        costs = probe(variant)
        print(f"{variant:32s} {costs.size:5d} callbacks: executor-thread CPU median "
              f"{np.median(costs):6.1f} µs, p90 {np.percentile(costs, 90):6.1f}, mean "
              f"{costs.mean():6.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
