"""Executor-thread CPU of each stage of the node's raw joint_states lane at 1 kHz; not a test.

``bench/node_callback_probe.py`` with every stage of the path wrapped in a timer
(``time.thread_time_ns``): the raw callback as a whole, the decoder's same-layout check, the
server's steady lane, the merge, the gravity-only tail, the Pinocchio call, the output table's
publish, the encode, the latency record and the stamp clock. The wrappers cost ~0.3 µs each, so
the stages add up to more than ``node_callback_probe.py``'s callback; compare stages with each
other, not with it. One line per stage: median, p90 and mean µs, the first 100 left out.

Run: ``.venv/bin/python bench/stage_probe.py`` (``N`` messages, default 4000).
"""

from __future__ import annotations

import collections
import os
from pathlib import Path
import sys
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import node_callback_probe  # noqa: E402 - the peer process and the node's parameters

WARM_UP = 100


def main() -> int:
    """Run the node with its stages timed until the peer is done; print one line per stage."""
    import numpy as np

    from robot_dynamics_ros.core import joint_state_merger
    from robot_dynamics_ros.ros import cdr, dynamics_node, raw_transport
    from robot_dynamics_ros.server import dynamics_server

    costs: dict[str, list[int]] = collections.defaultdict(list)

    def wrap(owner, name: str, label: str) -> None:
        inner = getattr(owner, name)

        def timed(*arguments, clock=time.thread_time_ns, **options):
            started = clock()
            result = inner(*arguments, **options)
            costs[label].append(clock() - started)
            return result

        setattr(owner, name, timed)

    wrap(raw_transport.JointStateInput, "_raw_callback", "0 raw callback (all)")
    wrap(cdr.JointStateDecoder, "values_same_layout", "1 same-layout check + unpack")
    wrap(dynamics_server.DynamicsServer, "on_steady_joint_state", "2 server steady lane")
    wrap(joint_state_merger.JointStateMerger, "update_all", "3 merge")
    wrap(dynamics_server.DynamicsServer, "_gravity_only_outputs", "4 gravity-only tail")
    wrap(raw_transport.OutputTable, "publish", "5 output table publish")
    wrap(cdr.JointStateEncoder, "encode", "5a encode")
    wrap(dynamics_server.DynamicsServer, "record_compute_latency", "6 latency record")
    wrap(dynamics_node.DynamicsTransport, "_stamp_check_clock_ns", "7 stamp clock")
    node = node_callback_probe.probe_node()
    wrap(type(node.serving_model.dynamics), "holding_torque_list", "4a Pinocchio gravity")
    node_callback_probe.serve_peer(node)
    for label in sorted(costs):
        values = np.array(costs[label][WARM_UP:]) / 1e3
        print(f"{label:32s} n={values.size:5d} median {np.median(values):6.1f} "
              f"p90 {np.percentile(values, 90):6.1f} mean {values.mean():6.1f} µs", flush=True)
    os._exit(0)  # like node_callback_probe: the numbers are out, the teardown is not measured


if __name__ == "__main__":
    sys.exit(main())
