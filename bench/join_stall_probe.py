"""Does a ROS process joining the domain pause the node's 1 kHz torque stream? Not a test.

Starts ``dynamics_node`` (Panda, defaults; ``--echo``: the typed echo instead), waits until the
ROS graph has been quiet for ``run_bench.DISCOVERY_SETTLE_S``, then streams 12 000 joint_states
at 1 kHz from the bench's driver while another process starts three times and subscribes to
``~/gravity`` for 2 s (as ``ros2 topic echo`` would), each 2 s after the previous one ended
(about 2, 6 and 10.5 s into the stream; a slow host may push the last one past its end).
Prints, per run: outputs received, the largest RTT, the driver's longest ``publish`` call (a
block there is the source's, not the server's) and the node's stall warnings. Fast DDS 2.14
can block a process's publishers for ~333 ms when it first opens a peer's shared-memory port
(eProsima/Fast-DDS#6535).

Run: ``.venv/bin/python bench/join_stall_probe.py [--echo] [--runs N]``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import raw_path_bench  # noqa: E402
import run_bench  # noqa: E402

MESSAGES, JOINS, JOIN_EVERY_S = 12_000, 3, 2.0
JOINER = """
import rclpy, sys, time
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node('join_stall_probe_joiner')
node.create_subscription(JointState, sys.argv[1], lambda message: None, 10)
end = time.monotonic() + 2.0
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
"""


def one_run(echo: bool) -> str:
    """One stream with three joins; one line of results."""
    from sensor_msgs.msg import JointState

    driver = raw_path_bench.raw_driver(run_bench)
    server = (run_bench.echo_server("/join", "events", 1) if echo
              else run_bench.node_server("/join", "panda", "events"))
    server.start(Path(tempfile.mkdtemp(prefix="join-stall-")))
    topic = "/join/robot_dynamics/gravity"
    message = run_bench.joint_state_message("panda")
    try:
        driver.watch(topic, JointState)
        if run_bench.wait_for_first_output(driver, server, message, topic, 90.0) is None:
            raise RuntimeError(f"no output; see {server.log}")
        settled = run_bench.settle_discovery(driver)
        if not settled["quiet"]:
            print(f"the ROS graph was never quiet for {run_bench.DISCOVERY_SETTLE_S} s: "
                  "another process is joining and leaving; measured anyway", flush=True)

        def joins() -> None:
            for _ in range(JOINS):
                time.sleep(JOIN_EVERY_S)
                subprocess.run([sys.executable, "-c", JOINER, topic], timeout=30)

        joiner = threading.Thread(target=joins, daemon=True)
        joiner.start()
        result = driver.stream(server, message, [topic], MESSAGES, 1000.0, measure_cpu=False)
        joiner.join(30.0)
    finally:
        try:
            server.stop()
        finally:
            driver.close()
    gravity = result["topics"]["gravity"]
    stalls = [line.split("]: ", 1)[-1] for line in server.log.read_text().splitlines()
              if "stalled" in line]
    longest = f"{np.max(gravity['rtt_us']) / 1e3:.1f} ms" if gravity["rtt_us"] else "-"
    return (f"{server.label}: received {gravity['received']}/{MESSAGES}, RTT max "
            f"{longest}, driver publish max "
            f"{result['driver_publish_max_ms']:.1f} ms, stall warnings {stalls or 'none'}")


def main() -> int:
    """Run ``--runs`` streams and print one line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--echo", action="store_true", help="the typed echo, not the node")
    parser.add_argument("--runs", type=int, default=1)
    options = parser.parse_args()
    for run in range(options.runs):
        print(f"run {run + 1}: {one_run(options.echo)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
