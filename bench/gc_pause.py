"""Garbage-collector pauses in a dynamics node's process, before and after the heap freeze.

Not a test. Builds the Panda ``DynamicsNode`` (no spinning; no message leaves the process),
then times full (generation 2) collections: 7 repeats before ``gc.freeze()`` and 7 after,
and prints the minimum and the maximum of each in ms, with the number of tracked objects.
A full collection traverses every tracked object, so before the freeze each one is a stall
of that length at an unpredictable moment on the message path (CPython starts one when the
objects that survived younger collections reach a quarter of the long-lived ones). After
the freeze (``robot_dynamics_ros.ros.spinning.freeze_startup_heap``, what ``run_node``
calls once the node is built) only objects made later are traversed.

Run: ``.venv/bin/python bench/gc_pause.py [robot]`` (default panda).
"""

from __future__ import annotations

import gc
import os
import sys
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")

REPEATS = 7


def full_collections_ms(repeats: int = REPEATS) -> list[float]:
    """Wall time of ``repeats`` full collections, ms each."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        gc.collect()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def main(argv: list[str] | None = None) -> int:
    """Print the pause table for one robot's node."""
    argv = sys.argv[1:] if argv is None else argv
    robot = argv[0] if argv else "panda"
    import rclpy
    from rclpy.parameter import Parameter

    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode
    from robot_dynamics_ros.ros.spinning import freeze_startup_heap

    rclpy.init()
    node = DynamicsNode(parameter_overrides=[Parameter("robot", value=robot)])
    try:
        tracked = len(gc.get_objects())
        before = full_collections_ms()
        frozen = freeze_startup_heap()
        after = full_collections_ms()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"| {robot} node | tracked objects | full collection ms, min / max |")
    print("|---|---|---|")
    print(f"| before the freeze | {tracked} | {min(before):.2f} / {max(before):.2f} |")
    print(f"| after the freeze | {tracked - frozen} (+{frozen} frozen) | "
          f"{min(after):.3f} / {max(after):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
