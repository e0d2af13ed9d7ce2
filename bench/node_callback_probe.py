"""Executor-thread CPU of the real dynamics node's raw joint_states callback at 1 kHz; not a test.

The node (``DynamicsNode``, Panda, forward dynamics in process) runs in this process on an
EventsExecutor; a peer process publishes Panda joint_states at 1 kHz, stamped now, and
subscribes to ``~/gravity`` (so that the node publishes). ``time.thread_time_ns`` around
``JointStateInput._raw_callback`` counts only the executor thread's CPU: the steady lane, the
torque computation and the publish, not DDS threads and not the peer. Unlike
``callback_probe.py`` (library calls in isolation) this is the node's own code path, with the
caches as cold as one message per millisecond leaves them.

A/B of two trees (the numbers move by 10-20 % with the machine's phase: alternate)::

    AB_TREE=/path/to/other/checkout .venv/bin/python bench/node_callback_probe.py
    .venv/bin/python bench/node_callback_probe.py

``AB_TREE`` puts another checkout's ``robot_dynamics_ros`` first on the path (the editable
install's finder is dropped). ``N`` (default 4000) sets the number of messages. One line:
median, p90 and mean µs per callback, the first 100 callbacks left out.
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")
TREE = os.environ.get("AB_TREE")
if TREE:
    sys.path.insert(0, TREE)
    sys.meta_path[:] = [finder for finder in sys.meta_path if "editable" not in str(finder)]
    import robot_dynamics_ros.ros.dynamics_node  # noqa: F401 - before bench/ adds the repo
BENCH_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH_DIR))

MESSAGES = int(os.environ.get("N", "4000"))
WARM_UP = 100  # callbacks left out of the statistics


def peer() -> int:
    """The peer process: publish joint_states at 1 kHz, count the ~/gravity answers."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    import run_bench
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.ros.qos import joint_states_qos

    rclpy.init()
    node = rclpy.create_node("node_callback_probe_peer")
    answered = [0]
    node.create_subscription(JointState, "/robot_dynamics/gravity",
                             lambda _: answered.__setitem__(0, answered[0] + 1), 10, raw=True)
    publisher = node.create_publisher(JointState, "joint_states", joint_states_qos(10))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    deadline = time.monotonic() + 20.0
    while (publisher.get_subscription_count() == 0
           or node.count_publishers("/robot_dynamics/gravity") == 0) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    message = run_bench.joint_state_message("panda")
    start = time.perf_counter()
    for number in range(MESSAGES):
        while time.perf_counter() < start + number * 1e-3:
            time.sleep(0.0002)
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        publisher.publish(message)
    time.sleep(0.5)
    print(f"peer: {answered[0]} of {MESSAGES} answered", flush=True)
    os._exit(0)  # the spinning thread: no teardown needed for a probe


def probe_node():
    """The node measured, in a context of its own.

    ``DynamicsNode``: Panda, finger locked, forward dynamics in process.
    """
    import rclpy
    from rclpy.parameter import Parameter

    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    context = rclpy.Context()
    rclpy.init(context=context)
    return DynamicsNode(context=context, parameter_overrides=[
        Parameter("robot", value="panda"), Parameter("forward_dynamics.worker", value=False),
        Parameter("locked_joints", value=["panda_finger_joint1"]),
        Parameter("locked_positions", value=[0.02])])


def serve_peer(node) -> None:
    """Spin ``node`` on an EventsExecutor until the peer process has sent its messages."""
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    process = subprocess.Popen([sys.executable, __file__, "--peer"])
    while process.poll() is None:
        executor.spin_once(timeout_sec=0.05)


def main() -> int:
    """Run the node until the peer has sent its messages; print the callback's CPU."""
    import numpy as np

    import robot_dynamics_ros
    from robot_dynamics_ros.ros import raw_transport

    costs: list[int] = []
    untimed = raw_transport.JointStateInput._raw_callback

    def timed(self, data, clock=time.thread_time_ns):
        started = clock()
        untimed(self, data)
        costs.append(clock() - started)

    raw_transport.JointStateInput._raw_callback = timed
    serve_peer(probe_node())
    values = np.array(costs[WARM_UP:]) / 1e3
    where = Path(robot_dynamics_ros.__file__).parent.parent
    print(f"{where}: {values.size} callbacks, executor-thread CPU median "
          f"{np.median(values):.1f} µs, p90 {np.percentile(values, 90):.1f}, "
          f"mean {values.mean():.1f}", flush=True)
    os._exit(0)  # like the peer: the numbers are out, the teardown is not measured


if __name__ == "__main__":
    sys.exit(peer() if sys.argv[1:] == ["--peer"] else main())
