"""Where the node's and the echo's CPU goes, thread by thread, under a 1 kHz joint_states stream.

Starts ``dynamics_node`` (raw transport, its forward-dynamics worker included) and the typed
echo (``bench/echo_node.py``), waits for a quiet ROS graph, then streams Panda joint_states to
both: in alternating rounds (``run_bench.Driver.stream``), or with ``--interleaved`` in one
stream whose messages alternate between them (``Driver.stream_interleaved``). Each thread's CPU
time is read from ``/proc/PID/task/TID/stat`` (user + system, ticks of 10 ms) around each
round; the table is µs per message, averaged over the rounds, threads named as the kernel
names them (``dds.shm.*``: Fast DDS's shared-memory receive threads; ``dds.ev.*``: its event
thread; the process's own name: the Python main thread, i.e. the executor). Not a test; its
record is ``bench/results/local/thread_cpu-20261224.md``.

Run: ``python bench/thread_cpu_probe.py [--interleaved] [--rounds 4] [--count 8000]
[--node-parameter forward_dynamics.worker:=false]``.
"""

from __future__ import annotations

import argparse
import collections
import os
from pathlib import Path
import sys
import tempfile

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")

BENCH_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH_DIR.parent))
sys.path.insert(0, str(BENCH_DIR))

import psutil  # noqa: E402
import raw_path_bench  # noqa: E402
import run_bench as bench  # noqa: E402

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def thread_ticks(root: int) -> dict[tuple[str, str, int], int]:
    """``(process role, thread group name, tid) -> user + system ticks`` of ``root``'s tree.

    Threads of one kind (Fast DDS's ``dds.shm.<port>``) share a group name; the main thread
    keeps its tid (the process's, unique).
    """
    ticks = {}
    try:  # the node and its worker, as run_bench.Server.cpu_seconds counts them
        tree = [root] + [child.pid for child in psutil.Process(root).children(recursive=True)]
    except psutil.Error:
        tree = [root]
    for pid in tree:
        role = "node" if pid == root else "child"
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            except OSError:
                continue
            name = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat[stat.rindex(")") + 2:].split()
            key = (role, "dds.shm" if name.startswith("dds.shm") else name,
                   int(tid) if int(tid) == pid else 0)
            ticks[key] = ticks.get(key, 0) + int(fields[11]) + int(fields[12])
    return ticks


def main(argv: list[str] | None = None) -> int:
    """Stream, read the threads' CPU around each round, print µs per message per thread."""
    from sensor_msgs.msg import JointState

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interleaved", action="store_true",
                        help="one stream, the two servers' messages alternating")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--count", type=int, default=8000, help="messages per round and server")
    parser.add_argument("--node-parameter", action="append", default=[], metavar="NAME:=VALUE",
                        help="one more parameter of the node (repeatable)")
    options = parser.parse_args(argv)
    log_dir = Path(tempfile.mkdtemp(prefix="thread-cpu-"))
    more = [argument for parameter in options.node_parameter for argument in ("-p", parameter)]
    node = bench.node_server("/tc_node", "panda", "events",
                             ["-p", "raw_transport:=true", *more])
    echo = bench.echo_server("/tc_echo", "events", 1)
    servers = (node, echo)
    driver = raw_path_bench.raw_driver(bench)
    message = bench.joint_state_message("panda")

    def topic(server) -> str:
        return f"{server.namespace}/robot_dynamics/gravity"

    try:
        for server in servers:
            server.start(log_dir)
            driver.watch(topic(server), JointState)
        for server in servers:
            if bench.wait_for_first_output(driver, server, message, topic(server), 90.0) is None:
                raise RuntimeError(f"{server.label} never answered; see {server.log}")
        settled = bench.settle_discovery(driver)
        per_thread = {server.label: collections.Counter() for server in servers}
        totals = {server.label: [] for server in servers}
        for index in range(options.rounds):
            order = servers if index % 2 == 0 else servers[::-1]
            if options.interleaved:
                before = {s.label: thread_ticks(s.process.pid) for s in order}
                results = driver.stream_interleaved(list(order), message,
                                                    [[topic(s)] for s in order],
                                                    options.count, 1000.0)
                after = {s.label: thread_ticks(s.process.pid) for s in order}
            else:
                before, after, results = {}, {}, []
                for server in order:
                    before[server.label] = thread_ticks(server.process.pid)
                    results.append(driver.stream(server, message, [topic(server)],
                                                 options.count, 1000.0))
                    after[server.label] = thread_ticks(server.process.pid)
            for server, result in zip(order, results, strict=True):
                then = before[server.label]
                for key, ticks in after[server.label].items():
                    per_thread[server.label][key] += ((ticks - then.get(key, 0)) * TICK_S
                                                      / options.count * 1e6)
                totals[server.label].append(result["cpu_s"] / options.count * 1e6)
        mode = "interleaved" if options.interleaved else "alternating rounds"
        print(f"# thread CPU, {mode}, {options.rounds} rounds x {options.count} messages at "
              f"1 kHz (graph quiet: {settled})\n")
        for server in servers:
            print(f"{server.label}: CPU µs per message per round (clock of the process tree) "
                  + ", ".join(f"{value:.0f}" for value in totals[server.label]))
            for (role, group, _tid), value in sorted(per_thread[server.label].items(),
                                                    key=lambda item: -item[1]):
                if value / options.rounds >= 0.3:
                    print(f"    {role:<5} {group:<16} {value / options.rounds:6.1f}")
        return 0
    finally:
        for server in servers:
            server.stop()
        driver.close()


if __name__ == "__main__":
    sys.exit(main())
