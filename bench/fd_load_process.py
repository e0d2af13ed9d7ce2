"""The forward-dynamics load of ``bench/raw_path_bench.py`` part B, in its own process.

One closed loop per process: it keeps one ``points``-point request outstanding on
``<namespace>/robot_dynamics/forward_dynamics/request`` while started (each response sends the
next request). It runs in a process of its own so that taking the ~200 kB responses and
publishing the next request (milliseconds of the executor thread, under the GIL) does not
delay the driver's timestamps of the torque stream it measures: in the driver's own executor,
that measurement artefact was the p99 it reported.

Commands, one per line on stdin, each answered by one JSON line on stdout (``responses``,
``outstanding``, ``matched``, ``last_bytes``, ``latencies_s``): ``status``, ``start``,
``stop``, ``send`` (one request now) and ``send_big`` (one request of ``--big`` points now).
It stops at EOF on stdin. Run by :class:`raw_path_bench.ProcessFdLoad`;
``ROS_AUTOMATIC_DISCOVERY_RANGE`` and ``ROS_DOMAIN_ID`` come from the bench's environment.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported


def main(argv: list[str]) -> int:
    """Serve commands until stdin closes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("namespace")
    parser.add_argument("--points", type=int, required=True)
    parser.add_argument("--big", type=int, default=0)
    options = parser.parse_args(argv)
    if hasattr(os, "sched_setscheduler"):  # a client from another terminal: not real-time,
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # whatever the bench is
    from raw_path_bench import fd_request
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                          reliability=ReliabilityPolicy.RELIABLE)
    requests = {"send": fd_request(options.points)}
    if options.big:
        requests["send_big"] = fd_request(options.big)
    rclpy.init()
    node = rclpy.create_node("fd_load")
    executor = EventsExecutor()
    executor.add_node(node)
    topic = f"{options.namespace}/robot_dynamics/forward_dynamics"
    publisher = node.create_publisher(JointTrajectory, f"{topic}/request", keep_all)
    state = {"responses": 0, "outstanding": False, "running": False, "sent": 0.0,
             "latencies": [], "last_bytes": 0}

    def send(request: bytes) -> None:
        state["outstanding"], state["sent"] = True, time.perf_counter()
        publisher.publish(request)

    def response_callback(data: bytes) -> None:
        state["responses"] += 1
        state["outstanding"], state["last_bytes"] = False, len(data)
        state["latencies"].append(time.perf_counter() - state["sent"])
        if state["running"]:
            send(requests["send"])

    node.create_subscription(JointTrajectory, f"{topic}/response", response_callback,
                             keep_all, raw=True)
    commands: queue.Queue[str | None] = queue.Queue()

    def read_commands() -> None:
        for line in sys.stdin:
            commands.put(line.strip())
        commands.put(None)

    threading.Thread(target=read_commands, daemon=True).start()
    try:
        while True:
            # Commands are rare (start, stop, status): 20 ms is soon enough. At 2 ms this
            # idle loop alone cost 54 ms/s of CPU (500 wake-ups/s at normal priority),
            # taken from the stream it loads.
            executor.spin_once(timeout_sec=0.02)
            try:
                command = commands.get_nowait()
            except queue.Empty:
                continue
            if command is None:
                break
            if command == "start":
                state["running"], state["responses"], state["latencies"] = True, 0, []
                if not state["outstanding"]:
                    send(requests["send"])
            elif command == "stop":
                state["running"] = False
            elif command in requests:
                send(requests[command])
            print(json.dumps({"responses": state["responses"],
                              "outstanding": state["outstanding"],
                              "matched": publisher.get_subscription_count() > 0,
                              "last_bytes": state["last_bytes"],
                              "latencies_s": state["latencies"][-1000:]}), flush=True)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
