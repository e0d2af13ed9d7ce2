"""Measurements that decide the raw-CDR and isolation design (issue 12); not a test.

Two questions, each answered by real rclpy processes with the EventsExecutor (as the node runs),
Panda (example-robot-data ``panda``, ``panda_finger_joint1`` locked at 0.02 m as in
config/panda.yaml), 1 kHz joint_states, rounds alternating between the servers so the machine's
noise hits all of them alike:

N. **Target 2 on the real node** (issue 12): ``dynamics_node`` with ``raw_transport`` on and
   off against ``bench/echo_node.py`` (typed, computing nothing): CPU per answered message, RTT
   p50/p99 and loss in alternating rounds, with PASS/FAIL against the limits (CPU ≤ 1.0×,
   p50 ≤ 1.0×, p99 ≤ 1.3× the echo, no more loss than the echo). N2: the raw node and the
   echo again in interleaved rounds (one stream to both, their messages alternating, both
   servers' CPU over the same seconds), the same rows.
A. **Cost per message** of ``joint_states → g(q) → ~/gravity``:
   ``typed``  (JointState callback → Pinocchio gravity → typed publish),
   ``raw``    (``raw=True`` bytes → :mod:`robot_dynamics_ros.ros.cdr` decode → gravity → CDR
   encode → ``publish(bytes)``) and
   ``echo``   (``bench/echo_node.py``: typed, copies positions into effort, computes nothing) and
   ``raw-echo`` (``raw=True`` bytes republished unchanged: the floor of the raw transport).
B. **Isolation**: loss and RTT percentiles of the 1 kHz gravity stream while a client keeps one
   1000-point forward-dynamics request outstanding (closed loop), and while one 100 000-point
   request arrives, with forward dynamics served
   ``node``         by today's ``dynamics_node`` (typed, same process),
   ``typed-inproc`` by a typed FD callback in the gravity server's process,
   ``raw-inproc``   by a raw-CDR FD callback in the gravity server's process,
   ``worker``       by a second process (same code, FD only) subscribed to the request topic,
   the gravity server then doing gravity only (raw),
   ``worker-nice``  the same with the worker at ``nice 10`` (the control path wins the CPU).
   With ``--target1``: the real ``dynamics_node`` with ``forward_dynamics.worker`` true and
   false (and, where SCHED_FIFO 40 is allowed, with ``realtime_priority: 40``), judged
   PASS/FAIL against issue 12 target 1's limits, with the host's steal of CPU time per
   stream (``/proc/stat``). ``--realtime N`` runs the driver and every server at SCHED_FIFO
   N (the FD client at SCHED_OTHER); ``--node-parameter NAME:=VALUE`` adds a parameter to
   the nodes that serve target 1's stream.

Run: ``.venv/bin/python bench/raw_path_bench.py [--quick]`` (``--skip cost isolation big
micro``: part N alone). Results go to ``bench/results/local/`` (or ``--output``):
``raw_path.json`` and ``raw_path.md`` (the latest) and a time-stamped copy of each; the runs
that docs/performance-design.md quotes are committed there. Every process
runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the environment's ``ROS_DOMAIN_ID``.
The server side of this file is started by the bench itself with ``--serve``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
from pathlib import Path
import platform
import sys
import tempfile
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")

BENCH_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH_DIR.parent))
sys.path.insert(0, str(BENCH_DIR))

import numpy as np  # noqa: E402

from robot_dynamics_ros.ros import scheduling  # noqa: E402

LOCKED = {"panda_finger_joint1": 0.02}
FD_POINTS = 1000
BIG_POINTS = 100_000
#: joint_states rate of every stream, Hz (``--rate``; the issue's targets are at 1 kHz).
RATE = [1000.0]
#: ``--only``: the group keys to run (empty: all of the part's groups).
ONLY: list[str] = []
#: ``--node-parameter``: more ``-p NAME:=VALUE`` for the nodes that serve target 1's stream.
NODE_PARAMETERS: list[str] = []
#: Void rounds (``run_bench.checked_stream``: which, why, and whether the last attempt was
#: counted anyway); the report lists them.
VOIDED: list[dict] = []
#: Each part's wait for a quiet graph (``run_bench.settle_discovery``): part, quiet, waited.
SETTLED: list[dict] = []


# ---------------------------------------------------------------------------------- servers
def make_server(gravity: str, forward_dynamics: str, node_name: str):
    """The benchmark server node (imports rclpy only here: the driver imports it lazily)."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model
    from robot_dynamics_ros.ros import cdr
    from robot_dynamics_ros.ros.messages import (
        set_point_field,
        stack_point_field,
        to_float_array,
    )
    from robot_dynamics_ros.ros.qos import joint_states_qos, request_qos, stream_qos

    class BenchServer(Node):
        """gravity ∈ {typed, raw, raw-echo, none}; forward_dynamics ∈ {typed, raw, none}."""

        def __init__(self):
            super().__init__(node_name)
            loaded = load_model(robot="panda", locked_joints=LOCKED)
            self._dynamics = RobotDynamics(loaded)
            self._joints = tuple(loaded.independent_joint_names)
            self._index_for: dict[tuple, np.ndarray] = {}
            if gravity != "none":
                self._typed_out = JointState(name=list(self._joints))
                self._encoder = cdr.JointStateEncoder(self._joints)
                self._decoder = cdr.JointStateDecoder(max_names=4096)
                self._gravity_pub = self.create_publisher(JointState, "~/gravity",
                                                          stream_qos())
                callback = {"typed": self.typed_callback, "raw": self.raw_callback,
                            "raw-echo": self.raw_echo_callback}[gravity]
                self.create_subscription(JointState, "joint_states", callback,
                                         joint_states_qos(), raw=gravity != "typed")
            if forward_dynamics != "none":
                prefix = "~" if node_name == "robot_dynamics" else "robot_dynamics"
                self._fd_pub = self.create_publisher(
                    JointTrajectory, f"{prefix}/forward_dynamics/response", request_qos())
                callback = (self.typed_fd_callback if forward_dynamics == "typed"
                            else self.raw_fd_callback)
                self.create_subscription(JointTrajectory, f"{prefix}/forward_dynamics/request",
                                         callback, request_qos(),
                                         raw=forward_dynamics == "raw")

        def _index(self, names) -> np.ndarray:
            index = self._index_for.get(names)
            if index is None:
                position = {name: i for i, name in enumerate(names)}
                index = np.array([position[name] for name in self._joints], dtype=np.intp)
                self._index_for[names] = index
            return index

        def typed_callback(self, message) -> None:
            q = np.asarray(message.position)[self._index(tuple(message.name))]
            torques = self._dynamics.gravity_torques(q)
            if np.isfinite(torques).all():
                out = self._typed_out
                out.header.stamp = message.header.stamp
                out.effort = to_float_array(torques)
                self._gravity_pub.publish(out)

        def raw_callback(self, data: bytes) -> None:
            message = self._decoder.decode(data)
            q = message.position[self._index(message.names)]
            torques = self._dynamics.gravity_torques(q)
            if np.isfinite(torques).all():
                self._gravity_pub.publish(self._encoder.encode(message.sec, message.nanosec,
                                                               torques))

        def raw_echo_callback(self, data: bytes) -> None:
            self._gravity_pub.publish(data)  # the floor of the raw transport: no decode

        def typed_fd_callback(self, message) -> None:
            dof = len(self._joints)
            q = stack_point_field(message.points, "positions", dof, True)
            v = stack_point_field(message.points, "velocities", dof, False)
            tau = stack_point_field(message.points, "effort", dof, True)
            accelerations = self._dynamics.forward_dynamics_batch(
                q, np.zeros_like(q) if v is None else v, tau)
            set_point_field(message.points, "accelerations", accelerations)
            self._fd_pub.publish(message)

        def raw_fd_callback(self, data: bytes) -> None:
            request = cdr.decode_joint_trajectory(data, max_points=1_000_000)
            q, v = request.fields["positions"], request.fields["velocities"]
            accelerations = self._dynamics.forward_dynamics_batch(
                q, np.zeros_like(q) if v.shape[1] == 0 else v, request.fields["effort"])
            self._fd_pub.publish(cdr.encode_trajectory_response(data, request, accelerations))

    return BenchServer()


def serve(argv: list[str]) -> int:
    """Server process entry: ``--serve GRAVITY --fd FD [--name NAME] --ros-args ...``."""
    from rclpy.utilities import remove_ros_args

    from robot_dynamics_ros.ros.spinning import run_node

    parser = argparse.ArgumentParser()
    parser.add_argument("--serve", choices=("typed", "raw", "raw-echo", "none"), required=True)
    parser.add_argument("--fd", choices=("typed", "raw", "none"), default="none")
    parser.add_argument("--name", default="robot_dynamics")
    parser.add_argument("--nice", type=int, default=0, help="lower this process's priority")
    options = parser.parse_args(remove_ros_args(argv)[1:])
    if options.nice:
        os.nice(options.nice)
    return run_node(lambda: make_server(options.serve, options.fd, options.name), "events",
                    argv)


# ---------------------------------------------------------------------------------- driver side
def server_command(gravity: str, fd: str = "none", name: str = "robot_dynamics",
                   nice: int = 0) -> list[str]:
    """The command line of one benchmark server process (namespace appended by Server)."""
    return [sys.executable, str(Path(__file__).resolve()), "--serve", gravity, "--fd", fd,
            "--name", name, "--nice", str(nice), "--ros-args"]


class Group:
    """One configuration: the processes serving one namespace (CPU is summed over them)."""

    def __init__(self, label: str, namespace: str, servers, fd_namespace: str = ""):
        self.label, self.namespace, self.servers = label, namespace, servers
        #: Where part B's forward-dynamics load goes (default: the stream's namespace).
        self.fd_namespace = fd_namespace or namespace

    def start(self, log_dir: Path) -> None:
        """Spawn every process of the group."""
        for index, server in enumerate(self.servers):  # own folder: logs named by namespace
            folder = log_dir / f"{self.namespace.strip('/')}-{index}"
            folder.mkdir(parents=True, exist_ok=True)
            server.start(folder)

    def cpu_seconds(self) -> float:
        """User + system CPU time of all the group's processes, s."""
        return sum(server.cpu_seconds() for server in self.servers)

    def stop(self) -> list:
        """Stop every process; their exit statuses."""
        return [server.stop() for server in self.servers]


#: Target 1's ``node-worker-fifo`` row: the node at SCHED_FIFO, below a ros2_control loop's
#: default 50 (``realtime_priority``; the driver and the FD client stay at SCHED_OTHER).
T1_PRIORITY = 40


def selected(groups: dict[str, Group]) -> dict[str, Group]:
    """``groups`` without those ``--only`` leaves out (an ``--only`` naming none: an error)."""
    chosen = {key: group for key, group in groups.items() if not ONLY or key in ONLY}
    if not chosen:
        raise SystemExit(f"--only {' '.join(ONLY)}: none of this part's groups "
                         f"({', '.join(groups)})")
    return chosen


def build_groups(bench, kind: str) -> dict[str, Group]:
    """The server groups of part A (``kind="cost"``) or part B (``kind="isolation"``)."""
    Server = bench.Server

    def one(label, namespace, command, name=""):
        return Server(label, namespace + name, command)

    if kind == "node":
        return {
            "node-raw": Group("node, raw_transport on", "/n_raw", [bench.node_server(
                "/n_raw", "panda", "events", ["-p", "raw_transport:=true"])]),
            "node-typed": Group("node, raw_transport off", "/n_typed", [bench.node_server(
                "/n_typed", "panda", "events", ["-p", "raw_transport:=false"])]),
            "echo": Group("echo", "/n_echo", [one("echo", "/n_echo", [
                sys.executable, str(BENCH_DIR / "echo_node.py"), "--executor", "events",
                "--outputs", "1", "--ros-args"])]),
        }
    if kind == "cost":
        return {
            "typed": Group("typed", "/a_typed", [one("typed", "/a_typed",
                                                     server_command("typed"))]),
            "raw": Group("raw", "/a_raw", [one("raw", "/a_raw", server_command("raw"))]),
            "raw-echo": Group("raw echo", "/a_rawecho", [one("raw echo", "/a_rawecho",
                                                              server_command("raw-echo"))]),
            "echo": Group("echo", "/a_echo", [one("echo", "/a_echo", [
                sys.executable, str(BENCH_DIR / "echo_node.py"), "--executor", "events",
                "--outputs", "1", "--ros-args"])]),
        }
    if kind == "target1":  # the node itself, forward dynamics in its worker or in process
        # The driver's stamps are sequence numbers, not times: no stamp age check.
        more = [argument for parameter in NODE_PARAMETERS for argument in ("-p", parameter)]
        fifo = {}
        if scheduling.fifo_allowed(T1_PRIORITY):  # else the node only warns: a default row
            fifo["node-worker-fifo"] = Group(
                f"node, forward_dynamics.worker: true, realtime_priority: {T1_PRIORITY}",
                "/t1_fifo", [bench.node_server("/t1_fifo", "panda", "events",
                                               ["-p", "forward_dynamics.worker:=true",
                                                "-p", f"realtime_priority:={T1_PRIORITY}",
                                                "-p", "stamp_check:=false", *more])])
        return {
            "node-worker": Group("node, forward_dynamics.worker: true", "/t1_worker", [
                bench.node_server("/t1_worker", "panda", "events",
                                  ["-p", "forward_dynamics.worker:=true",
                                   "-p", "stamp_check:=false", *more])]),
            **fifo,
            "node-worker-2t": Group(
                "node, forward_dynamics.worker: true, forward_dynamics.threads: 2",
                "/t1_worker2", [bench.node_server("/t1_worker2", "panda", "events",
                                                  ["-p", "forward_dynamics.worker:=true",
                                                   "-p", "forward_dynamics.threads:=2",
                                                   "-p", "stamp_check:=false", *more])]),
            # The floor: the typed echo serves the stream (no validation, no dynamics) while
            # a node of its own serves the same FD load from its worker: what any Python
            # server's stream gets on this machine while that batch and its client run.
            "echo-beside-worker": Group(
                "typed echo serving the stream, FD on a separate node's worker", "/t1_echo", [
                    bench.echo_server("/t1_echo", "events", 1),
                    bench.node_server("/t1_echo_fd", "panda", "events",
                                      ["-p", "forward_dynamics.worker:=true"])],
                fd_namespace="/t1_echo_fd"),
            "node-inproc": Group("node, forward_dynamics.worker: false (raw in process)",
                                 "/t1_inproc", [
                bench.node_server("/t1_inproc", "panda", "events",
                                  ["-p", "forward_dynamics.worker:=false",
                                   "-p", "stamp_check:=false", *more])]),
        }
    node = bench.node_server("/b_node", "panda", "events")
    worker_gravity = Server("worker gravity", "/b_worker", server_command("raw"))
    worker_fd = Server("worker fd", "/b_worker",
                       server_command("none", "raw", "robot_dynamics_worker"))
    nice_gravity = Server("nice worker gravity", "/b_nice", server_command("raw"))
    nice_fd = Server("nice worker fd", "/b_nice",
                     server_command("none", "raw", "robot_dynamics_worker", nice=10))
    return {
        "node": Group("node (today)", "/b_node", [node]),
        "typed-inproc": Group("typed FD in process", "/b_typed",
                              [one("typed", "/b_typed", server_command("typed", "typed"))]),
        "raw-inproc": Group("raw FD in process", "/b_raw",
                            [one("raw", "/b_raw", server_command("raw", "raw"))]),
        "worker": Group("raw FD in a worker process", "/b_worker",
                        [worker_gravity, worker_fd]),
        "worker-nice": Group("raw FD in a worker process at nice 10", "/b_nice",
                             [nice_gravity, nice_fd]),
    }


def raw_driver(bench):
    """``run_bench.Driver`` that publishes and receives serialized bytes (cheaper for it).

    The driver shares the two cores with the servers: with typed messages its own
    (de)serialization would be part of what is measured. Inputs are the message's CDR bytes
    with the stamp patched in; outputs are matched by the stamp read from their bytes.
    """
    import struct

    from rclpy.serialization import serialize_message

    stamp = struct.Struct("<iI")

    class RawDriver(bench.Driver):
        def watch(self, topic: str, message_type, qos=None) -> None:
            if topic in self._subscribed:
                return
            self._subscribed.add(topic)

            def callback(data, topic=topic):
                now = time.perf_counter_ns()
                self.last_output[topic] = data
                sec, nanosec = stamp.unpack_from(data, 4)
                times = self.receive_ns.get(topic)
                if times is not None and sec == self.segment:
                    index = nanosec - 1
                    if 0 <= index < times.size and times[index] < 0:
                        times[index] = now

            self.node.create_subscription(message_type, topic, callback, qos or self.reliable,
                                          raw=True)

        def outgoing(self, message, segment):
            """The serialized message with (segment, index + 1) patched into its stamp."""
            template = serialize_message(message)
            head, tail = template[:4], template[12:]
            return lambda index: head + stamp.pack(segment, index + 1) + tail

    return RawDriver()


def summarise(bench, runs: list[dict]) -> dict:
    """``run_bench.summarise_stream`` plus CPU per *answered* message (µs).

    On a loaded machine inputs are dropped before the server sees them (best effort, depth
    10); CPU per sent message then flatters the slower server. Each answered input is one
    callback, so CPU per output is the cost per processed message.
    """
    summary = bench.summarise_stream(runs, "gravity")
    received = summary["received"]
    cpu = sum(run["cpu_s"] for run in runs)
    summary["cpu_us_per_output"] = cpu / received * 1e6 if received else float("nan")
    if all("steal_pct" in run for run in runs):  # part B's rounds: the host's share
        summary["steal_pct"] = float(np.mean([run["steal_pct"] for run in runs]))
    return summary


class ProcessFdLoad:
    """Keeps one forward-dynamics request outstanding (closed loop) from its own process.

    The client is ``bench/fd_load_process.py``. In the driver's executor the closed loop
    took each ~200 kB response and published the next request in the thread that timestamps
    the torque stream, delaying those timestamps by milliseconds: the loaded p99 measured the
    driver. In its own process it loads the node and the machine as a client would, and the
    driver only times the stream. It runs in a session of its own, as a client started from
    another terminal or launch file would: with the kernel's autogroups, a process of the
    driver's session shares the driver's CPU share and delays its timestamps.
    """

    def __init__(self, namespace: str, request: bytes, points: int, big_points: int = 0):
        import subprocess

        self._request = request
        self._lock = threading.Lock()
        self._process = subprocess.Popen(
            [sys.executable, str(BENCH_DIR / "fd_load_process.py"), namespace,
             "--points", str(points), "--big", str(big_points)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            start_new_session=True)
        self._status: dict = {"responses": 0, "outstanding": False, "matched": False,
                              "last_bytes": 0, "latencies_s": []}
        self.running = False

    def _ask(self, command: str) -> dict:
        with self._lock:
            self._process.stdin.write(command + "\n")
            self._process.stdin.flush()
            line = self._process.stdout.readline()
        if not line:
            raise RuntimeError(f"the FD load process stopped (exit {self._process.poll()})")
        self._status = json.loads(line)
        return self._status

    @property
    def responses(self) -> int:
        """Responses since the last :meth:`start`."""
        return self._ask("status")["responses"]

    @property
    def outstanding(self) -> bool:
        """Whether a request is waiting for its response."""
        return self._ask("status")["outstanding"]

    @property
    def latencies(self) -> list[float]:
        """Request-to-response times, s (the last 1000)."""
        return self._ask("status")["latencies_s"]

    @property
    def last_response_bytes(self) -> int:
        """Size of the last response, bytes."""
        return self._ask("status")["last_bytes"]

    def matched(self) -> bool:
        """Whether a server subscribes to the requests."""
        return self._ask("status")["matched"]

    def send(self, request: bytes | None = None) -> None:
        """Send the closed-loop request now, or the big one (any other ``request``)."""
        self._ask("send" if request is None or request is self._request else "send_big")

    def start(self) -> None:
        """Start the closed loop: every response sends the next request."""
        self.running = True
        self._ask("start")

    def stop(self) -> None:
        """Stop sending (the outstanding request is still answered)."""
        self.running = False
        self._ask("stop")

    def close(self) -> None:
        """End the process (EOF on its stdin)."""
        self._process.stdin.close()
        try:
            self._process.wait(10.0)
        except Exception:  # noqa: BLE001 - a bench: make sure it is gone
            self._process.kill()


def fd_request(points: int, seed: int = 5) -> bytes:
    """A serialized FD request: ``points`` random Panda states (rad, rad/s, N·m)."""
    from robot_dynamics_ros.ros import cdr

    generator = np.random.default_rng(seed)
    names = [f"panda_joint{i}" for i in range(1, 8)]
    shape = (points, len(names))
    return cdr.encode_joint_trajectory(
        0, 0, f"bench-{points}", names, generator.uniform(-1.5, 1.5, shape),
        generator.uniform(-1, 1, shape), np.zeros((points, 0)), generator.uniform(-5, 5, shape),
        np.zeros((points, 2), dtype=np.int64))


def wait_answering(bench, driver, group: Group, message, timeout: float = 90.0) -> None:
    """Publish joint_states until the group's gravity topic answers (or raise)."""
    topic = f"{group.namespace}/robot_dynamics/gravity"
    if bench.wait_for_first_output(driver, group.servers[0], message, topic, timeout) is None:
        raise RuntimeError(f"{group.label} never answered; see {group.servers[0].log}")


def part_cost(bench, driver, message, rounds: int, per_round: int, log_dir: Path,
              kind: str = "cost", interleave: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """Part A (or N with ``kind="node"``): the servers of ``kind`` in alternating rounds.

    ``interleave``: groups also measured in interleaved rounds (:data:`INTERLEAVED`),
    :data:`INTERLEAVED_PER_ROUND` after each alternating round, each group sent to first in
    one of them.
    :return: the alternating rounds' result and the interleaved ones' (``{}`` without).
    """
    from sensor_msgs.msg import JointState

    groups = selected(build_groups(bench, kind))
    interleave = tuple(key for key in interleave if key in groups)
    if len(interleave) < 2:
        interleave = ()
    try:
        for group in groups.values():
            group.start(log_dir)
        for group in groups.values():
            driver.watch(f"{group.namespace}/robot_dynamics/gravity", JointState)
            wait_answering(bench, driver, group, message)
        SETTLED.append({"part": kind, **bench.settle_discovery(driver)})
        for group in groups.values():  # warm-up
            driver.stream(group, message, [f"{group.namespace}/robot_dynamics/gravity"], 500,
                          RATE[0])
        runs = {key: [] for key in groups}
        mixed = {key: [] for key in interleave}
        for index in range(rounds):
            order = list(groups) if index % 2 == 0 else list(reversed(groups))
            for key in order:
                group = groups[key]
                runs[key].append(bench.checked_stream(
                    driver, group, VOIDED, message,
                    [f"{group.namespace}/robot_dynamics/gravity"], per_round, RATE[0],
                    label=f"part {kind}: {group.label}, round {index + 1}"))
            for half in range(INTERLEAVED_PER_ROUND if interleave else 0):
                order = list(interleave) if half == 0 else list(reversed(interleave))
                number = index * INTERLEAVED_PER_ROUND + half + 1
                results = bench.checked_interleaved(
                    driver, [groups[key] for key in order], VOIDED, message,
                    [[f"{groups[key].namespace}/robot_dynamics/gravity"] for key in order],
                    per_round, RATE[0], label=f"part {kind}: interleaved round {number}")
                for key, result in zip(order, results, strict=True):
                    mixed[key].append(result)
        return tuple({key: {"pooled": summarise(bench, series[key]),
                            "rounds": [summarise(bench, [run]) for run in series[key]]}
                      for key in series} for series in (runs, mixed))
    finally:
        for group in groups.values():
            group.stop()


#: Target 2's servers measured again with their messages interleaved in one stream
#: (``Driver.stream_interleaved``): one server's message half a period after the other's (each
#: first in one of a pair of rounds), each at the full rate, their CPU over the same window. In
#: alternating rounds of 3000 messages, one server's CPU per message moved 66-148 µs within one
#: run (2026-12-24 15:50, the host's speed): the ratio of one run then moves ±10 %.
INTERLEAVED = ("node-raw", "echo")
#: Interleaved rounds after each alternating one (the node first, then the echo first): 16 of
#: 3000 messages in an 8-round run. Over seven recorded runs of 8 (2026-12-24 17:40-18:23) the
#: interleaved CPU ratio was 0.92-0.97 (one round's standard deviation 0.03-0.07): more rounds
#: narrow a run's own noise, which is what a single run's verdict is made of.
INTERLEAVED_PER_ROUND = 2


#: Part B's first rounds, run and not counted. The first stream measured in a run (the first
#: group's idle round) had a p99 of 2.0-8.0 ms in three of five runs against 0.4-1.6 ms in
#: the later rounds (2026-12-21): start-up transients of the processes just started (six
#: servers, four FD clients), not the configuration measured.
ISOLATION_WARMUP_ROUNDS = 1


def part_isolation(bench, driver, message, rounds: int, per_round: int, log_dir: Path,
                   big: bool, kind: str = "isolation") -> dict:
    """Part B: every configuration idle, with the closed-loop FD load, and alone (FD only).

    ``kind="target1"``: the node itself with and without its forward-dynamics worker.
    """
    from sensor_msgs.msg import JointState

    groups = selected(build_groups(bench, kind))
    request, big_request = fd_request(FD_POINTS), fd_request(BIG_POINTS) if big else None
    result = {key: {"label": group.label} for key, group in groups.items()}
    try:
        for group in groups.values():
            group.start(log_dir)
        loads = {key: ProcessFdLoad(group.fd_namespace, request, FD_POINTS,
                                    BIG_POINTS if big else 0)
                 for key, group in groups.items()}
        for key, group in groups.items():
            driver.watch(f"{group.namespace}/robot_dynamics/gravity", JointState)
            wait_answering(bench, driver, group, message)
            # A worker subscribes only once it has started: a request sent before is lost.
            driver.spin_until(lambda load=loads[key]: load.matched(), 60.0)
            driver.spin_until(lambda: False, 0.5)  # and its response publisher matched too
            loads[key].send()
            if not driver.spin_until(lambda load=loads[key]: not load.outstanding, 60.0):
                raise RuntimeError(f"{group.label}: no FD response")
            driver.stream(group, message, [f"{group.namespace}/robot_dynamics/gravity"], 500,
                          RATE[0])
        SETTLED.append({"part": kind, **bench.settle_discovery(driver)})
        runs = {key: {"idle": [], "loaded": []} for key in groups}
        throughput = {key: {"loaded": [], "alone": []} for key in groups}
        for index in range(ISOLATION_WARMUP_ROUNDS + rounds):
            order = list(groups) if index % 2 == 0 else list(reversed(groups))
            for key in order:
                group, load = groups[key], loads[key]
                topics = [f"{group.namespace}/robot_dynamics/gravity"]
                label = (f"part B: {group.label}, "
                         + (f"round {index + 1 - ISOLATION_WARMUP_ROUNDS}"
                            if index >= ISOLATION_WARMUP_ROUNDS else "warm-up round"))
                # Each attempt restarts the windows: a void attempt's stream gap (the batch
                # had the machine to itself) must not count in the loaded throughput.
                window: dict = {}

                def restart(window=window, load=None):
                    window["ticks"], window["started"] = cpu_ticks(), time.perf_counter()
                    window["responses"] = load.responses if load is not None else 0

                runs[key]["idle"].append(bench.checked_stream(
                    driver, group, VOIDED, message, topics, per_round, RATE[0],
                    label=label + ", idle", before=restart))
                runs[key]["idle"][-1]["steal_pct"] = steal_percent(window["ticks"], cpu_ticks())
                load.start()
                runs[key]["loaded"].append(bench.checked_stream(
                    driver, group, VOIDED, message, topics, per_round, RATE[0],
                    label=label + ", loaded", before=lambda load=load: restart(load=load)))
                runs[key]["loaded"][-1]["steal_pct"] = steal_percent(window["ticks"],
                                                                     cpu_ticks())
                throughput[key]["loaded"].append(
                    (load.responses - window["responses"]) * FD_POINTS
                    / (time.perf_counter() - window["started"]))
                driver.spin_until(lambda: False, 1.0)  # FD alone, no stream
                responses, started = load.responses, time.perf_counter()
                driver.spin_until(lambda: False, 2.0)
                throughput[key]["alone"].append(
                    (load.responses - responses) * FD_POINTS / (time.perf_counter() - started))
                load.stop()
                driver.spin_until(lambda load=load: not load.outstanding, 30.0)
        for key in groups:  # the warm-up rounds are not counted
            for series in (*runs[key].values(), *throughput[key].values()):
                del series[:ISOLATION_WARMUP_ROUNDS]
        for key in groups:
            result[key]["idle"] = summarise(bench, runs[key]["idle"])
            result[key]["loaded"] = summarise(bench, runs[key]["loaded"])
            result[key]["rounds_loaded"] = [summarise(bench, [r])
                                            for r in runs[key]["loaded"]]
            result[key]["rounds_idle"] = [summarise(bench, [r])
                                          for r in runs[key]["idle"]]
            result[key]["fd_points_per_s"] = {k: float(np.median(v))
                                              for k, v in throughput[key].items()}
            result[key]["fd_points_per_s_rounds"] = throughput[key]
        if big:
            for key, group in groups.items():
                result[key]["big_request"] = big_request_run(bench, driver, group, message,
                                                             loads[key], big_request)
    finally:
        for load in locals().get("loads", {}).values():
            load.close()
        for group in groups.values():
            group.stop()
    return result


#: Issue 12 target 1: loaded loss ≤ 0.5 %; loaded p99 ≤ 2× idle p99 or ≤ 3 ms; batch
#: throughput with the stream ≥ 80 % of alone.
TARGET1_LOSS_PCT, TARGET1_P99_RATIO, TARGET1_P99_US, TARGET1_THROUGHPUT = 0.5, 2.0, 3000.0, 0.8


def target1_verdict(value: dict) -> dict:
    """PASS/FAIL of one configuration of part B against issue 12 target 1's limits."""
    idle, loaded, fd = value["idle"], value["loaded"], value["fd_points_per_s"]
    share = fd["loaded"] / fd["alone"] if fd["alone"] else float("nan")
    checks = {
        "loss": loaded["loss_pct"] <= TARGET1_LOSS_PCT,
        "p99": (loaded["rtt_p99_us"] <= TARGET1_P99_RATIO * idle["rtt_p99_us"]
                or loaded["rtt_p99_us"] <= TARGET1_P99_US),
        "throughput": share >= TARGET1_THROUGHPUT}
    return {"checks": checks, "throughput_share": share, "pass": all(checks.values())}


def big_request_run(bench, driver, group: Group, message, load: ProcessFdLoad,
                    request: bytes) -> dict:
    """One BIG_POINTS request sent 0.5 s into a 4 s stream: the stream's loss and tail."""
    topics = [f"{group.namespace}/robot_dynamics/gravity"]
    sent = {}

    def fire():
        sent["at"] = time.perf_counter()
        load.send(request)
    before = load.responses
    timer = threading.Timer(0.5, fire)
    timer.start()
    run = driver.stream(group, message, topics, int(4 * RATE[0]), RATE[0])
    timer.join()
    driver.spin_until(lambda: load.responses > before, 120.0)
    summary = summarise(bench, [run])
    summary["fd_response_s"] = (load.latencies[-1] if load.responses > before
                                else float("nan"))
    summary["response_bytes"] = load.last_response_bytes
    return summary


def part_micro(message, repeats: int = 7, number: int = 2000) -> dict:
    """C: in-process µs per message of each stage, no DDS (min over repeats: least noisy).

    ``typed`` = rclpy deserialize + the typed callback's work + rclpy serialize of the reply
    (what ``publish(msg)`` does in C); ``raw`` = :mod:`cdr` decode + the same work + encode.
    """
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model
    from robot_dynamics_ros.ros import cdr
    from robot_dynamics_ros.ros.messages import to_float_array

    loaded = load_model(robot="panda", locked_joints=LOCKED)
    dynamics = RobotDynamics(loaded)
    joints = list(loaded.independent_joint_names)
    data = serialize_message(message)
    index = np.array([list(message.name).index(name) for name in joints])
    out = JointState(name=joints)
    decoder, encoder = cdr.JointStateDecoder(), cdr.JointStateEncoder(joints)
    q = np.asarray(message.position)[index]

    def typed():
        received = deserialize_message(data, JointState)
        torques = dynamics.gravity_torques(np.asarray(received.position)[index])
        out.header.stamp = received.header.stamp
        out.effort = to_float_array(torques)
        return serialize_message(out)

    def raw():
        received = decoder.decode(data)
        torques = dynamics.gravity_torques(received.position[index])
        return encoder.encode(received.sec, received.nanosec, torques)

    stages = {"typed_total": typed, "raw_total": raw,
              "rclpy_deserialize": lambda: deserialize_message(data, JointState),
              "cdr_decode": lambda: decoder.decode(data),
              "gravity": lambda: dynamics.gravity_torques(q),
              "rclpy_serialize_reply": lambda: serialize_message(out),
              "cdr_encode_reply": lambda: encoder.encode(1, 2, q)}
    return {name: min(timeit.repeat(stage, number=number, repeat=repeats)) / number * 1e6
            for name, stage in stages.items()}


def node_micro(message, repeats: int = 7, number: int = 2000) -> dict:
    """C-node: in-process µs per joint_states message through the real node, raw vs typed.

    ``raw``: the bytes handed to the node's raw subscription callback (decode, serve, encode,
    ``publish(bytes)``); ``typed``: rclpy's deserialization, then the typed callback (serve,
    typed publish, whose serialization rclpy does in C); ``echo_typed``: the same for the
    typed echo's callback (``bench/echo_node.py``: copy, typed publish), target 2's baseline.
    Nobody subscribes: the publishes go nowhere, as on an idle graph. Each message has a new
    stamp. Minimum over repeats.
    """
    import struct
    import timeit

    from echo_node import EchoNode
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = {raw: DynamicsNode(context=context, namespace=f"/micro_{raw}", parameter_overrides=[
        Parameter("robot", value="panda"), Parameter("stamp_check", value=False),
        Parameter("locked_joints", value=list(LOCKED)),
        Parameter("locked_positions", value=list(LOCKED.values())),
        Parameter("raw_transport", value=raw)]) for raw in (True, False)}
    echo = EchoNode(context=context, namespace="/micro_echo")
    data = serialize_message(message)
    head, tail, stamp, count = data[:4], data[12:], struct.Struct("<iI"), [0]

    def raw():
        count[0] += 1
        nodes[True].transport._joint_states._raw_callback(head + stamp.pack(1, count[0]) + tail)

    def typed():
        count[0] += 1
        nodes[False].transport._joint_states._typed_callback(
            deserialize_message(head + stamp.pack(1, count[0]) + tail, JointState))

    def echo_typed():
        count[0] += 1
        echo.joint_states_callback(
            deserialize_message(head + stamp.pack(1, count[0]) + tail, JointState))

    try:
        result = {name: min(timeit.repeat(stage, number=number, repeat=repeats)) / number * 1e6
                  for name, stage in (("node_raw", raw), ("node_typed", typed),
                                      ("echo_typed", echo_typed))}
        assert not any(node.rejection_counts for node in nodes.values())
    finally:
        echo.destroy_node()
        for node in nodes.values():
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return result


def fd_micro(points: int = FD_POINTS, repeats: int = 5) -> dict:
    """C2: in-process ms per FD request of ``points`` points: typed vs raw, without DDS."""
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model
    from robot_dynamics_ros.ros import cdr
    from robot_dynamics_ros.ros.messages import set_point_field, stack_point_field

    dynamics = RobotDynamics(load_model(robot="panda", locked_joints=LOCKED))
    data = fd_request(points)

    def typed():
        message = deserialize_message(data, JointTrajectory)
        q = stack_point_field(message.points, "positions", 7, True)
        v = stack_point_field(message.points, "velocities", 7, False)
        tau = stack_point_field(message.points, "effort", 7, True)
        set_point_field(message.points, "accelerations",
                        dynamics.forward_dynamics_batch(q, v, tau))
        return serialize_message(message)

    def raw():
        request = cdr.decode_joint_trajectory(data, max_points=points)
        accelerations = dynamics.forward_dynamics_batch(
            request.fields["positions"], request.fields["velocities"], request.fields["effort"])
        return cdr.encode_trajectory_response(data, request, accelerations)

    request = cdr.decode_joint_trajectory(data)
    arrays = [request.fields[f] for f in ("positions", "velocities", "effort")]
    stages = {"typed_total": typed, "raw_total": raw,
              "aba_only": lambda: dynamics.forward_dynamics_batch(*arrays),
              "cdr_decode": lambda: cdr.decode_joint_trajectory(data),
              "rclpy_deserialize": lambda: deserialize_message(data, JointTrajectory)}
    return {name: min(timeit.repeat(stage, number=1, repeat=repeats)) * 1e3
            for name, stage in stages.items()}


def gil_probe(points: int = 20_000) -> dict:
    """C3: whether ``forward_dynamics_batch`` (``pin.abaInParallel``) lets other threads run.

    A thread that wakes every 0.5 ms counts its wake-ups while the main thread computes a
    ``points`` batch; if the GIL were released it would wake about ``duration / 0.55 ms`` times.
    """
    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model

    dynamics = RobotDynamics(load_model(robot="panda", locked_joints=LOCKED))
    generator = np.random.default_rng(1)
    q = generator.uniform(-1, 1, (points, dynamics.dof))
    ticks, stop = [0], threading.Event()

    def tick():
        while not stop.is_set():
            ticks[0] += 1
            time.sleep(0.0005)

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    time.sleep(0.05)
    before, started = ticks[0], time.perf_counter()
    dynamics.forward_dynamics_batch(q, 0.1 * q, 2.0 * q)
    duration, during = time.perf_counter() - started, ticks[0] - before
    stop.set()
    thread.join()
    return {"points": points, "batch_s": duration, "ticks_during": during,
            "ticks_if_released": duration / 0.00055}


def target2(node: dict) -> list[tuple[str, str, bool]]:
    """(target, measured, passed) of issue 12 target 2: the raw node against the echo."""
    raw, echo = node["node-raw"]["pooled"], node["echo"]["pooled"]
    rows = []
    for label, key, limit in (("CPU/answered msg", "cpu_us_per_output", 1.0),
                              ("RTT p50", "rtt_p50_us", 1.0), ("RTT p99", "rtt_p99_us", 1.3)):
        ratio = raw[key] / echo[key] if raw[key] and echo[key] else float("nan")
        rows.append((f"raw node {label} ≤ {limit:.1f}× echo",
                     f"{raw[key]:.0f} vs {echo[key]:.0f} µs ({ratio:.2f}×)", ratio <= limit))
    rows.append(("raw node loses no more than the echo", f"{raw['lost']} vs {echo['lost']} of "
                 f"{raw['sent']}", raw["lost"] <= echo["lost"]))
    return rows


#: Student t's 97.5 % quantile for 1-30 degrees of freedom.
_T95 = (12.71, 4.30, 3.18, 2.78, 2.57, 2.45, 2.36, 2.31, 2.26, 2.23, 2.20, 2.18, 2.16, 2.14, 2.13,
        2.12, 2.11, 2.10, 2.09, 2.09, 2.08, 2.07, 2.07, 2.06, 2.06, 2.06, 2.05, 2.05, 2.05, 2.04)


def _mean_interval(values) -> str:
    """``"m ± h×"``: the mean and the half-width of its 95 % interval (Student t)."""
    from statistics import mean, stdev

    if len(values) < 2:
        return f"{mean(values):.3f}×"
    degrees = len(values) - 1
    t95 = _T95[degrees - 1] if degrees <= len(_T95) else 2.0  # 2.04-1.96 beyond 30
    half = t95 * stdev(values) / len(values) ** 0.5
    return f"{mean(values):.3f} ± {half:.3f}× (95 %)"


def _cost_table(cost: dict) -> list[str]:
    lines = ["| server | CPU µs per answered msg (rounds) | CPU µs per sent msg | p50 µs |"
             " p99 µs | max µs | lost |",
             "|---|---|---|---|---|---|---|"]
    for key, value in cost.items():
        pooled = value["pooled"]
        per = ", ".join(f"{r['cpu_us_per_output']:.0f}" for r in value["rounds"])
        lines.append(f"| {key} | **{pooled['cpu_us_per_output']:.0f}** ({per}) | "
                     f"{pooled['cpu_us_per_msg']:.0f} | "
                     f"{pooled['rtt_p50_us']:.0f} | {pooled['rtt_p99_us']:.0f} | "
                     f"{pooled['rtt_max_us']:.0f} | {pooled['lost']}/{pooled['sent']} |")
    return lines


# ---------------------------------------------------------------------------------- report
def cpu_ticks() -> list[int]:
    """The machine's CPU time counters (``/proc/stat``'s ``cpu`` line, ticks); [] off Linux."""
    try:
        with open("/proc/stat") as stat:
            return [int(field) for field in stat.readline().split()[1:]]
    except (OSError, ValueError):
        return []


def steal_percent(before: list[int], after: list[int]) -> float:
    """Share (%) of the machine's CPU time between two :func:`cpu_ticks` that the host took.

    The 8th counter is "steal": time a virtual CPU was runnable while the hypervisor ran
    something else: on a shared VM, one reason why a run's tail latencies differ from
    another's. NaN where the counters are missing.
    """
    if len(before) < 8 or len(after) < 8:
        return float("nan")
    total = sum(after[:8]) - sum(before[:8])  # user nice system idle iowait irq softirq steal
    return 100.0 * (after[7] - before[7]) / total if total > 0 else float("nan")


def _voided_text(meta: dict) -> str:
    """The sentences on the settle and on void rounds; empty for a report without the rule."""
    rule, voided = meta.get("void_rule"), meta.get("voided_rounds")
    if rule is None or voided is None:  # a report from before the rule
        return ""
    settled = meta.get("settled", [])
    waits = ", ".join(f"part {entry['part']} {entry['waited_s']:.0f} s" for entry in settled)
    loud = [entry["part"] for entry in settled if not entry["quiet"]]
    text = (f" Measured once no node had joined or left the ROS graph for {rule['settle_s']:.0f} s"
            + (f" (waited {waits})" if waits else "")
            + (f", except in part {', '.join(loud)}: the graph was never quiet that long and "
               "the part was measured anyway" if loud else "")
            + f". A round in which a publish of the driver took more than "
            f"{rule['driver_publish_ms']:.0f} ms, or the graph changed, is void and run again: ")
    if not voided:
        return text + "none was."
    rounds: dict[str, list[dict]] = {}
    for entry in voided:  # attempts, grouped by round in the order they happened
        rounds.setdefault(entry["label"], []).append(entry)
    described = []
    for label, attempts in rounds.items():
        reasons = "; ".join(dict.fromkeys(entry["why"] for entry in attempts))
        outcome = ("counted although void on every attempt" if attempts[-1]["counted"]
                   else "measured again")
        described.append(f"{label}: {len(attempts)} void attempt"
                         f"{'s' if len(attempts) > 1 else ''} ({reasons}), {outcome}")
    return text + f"{len(rounds)} round{'s' if len(rounds) > 1 else ''} ({'; '.join(described)})."


def markdown(report: dict) -> str:
    """The report as markdown tables."""
    meta = report["meta"]
    lines = [f"# raw path / isolation bench {meta['date']}", "",
             f"{meta['machine']}; load average before {meta['load_before']}, after "
             f"{meta['load_after']}; CPU time stolen by the host "
             f"{meta.get('steal_pct', float('nan')):.1f} %; sleep-loop lateness p50/p99/max "
             f"{meta['sleep']['p50_us']:.0f}/{meta['sleep']['p99_us']:.0f}/"
             f"{meta['sleep']['max_us']:.0f} µs; {meta['rounds']} alternating rounds of "
             f"{meta['per_round']} messages at {meta.get('rate_hz', 1000):.0f} Hz"
             + (f"; driver and servers at SCHED_FIFO {meta['realtime_priority']}, the FD "
                "client at SCHED_OTHER" if meta.get("realtime_priority") else "")
             + (f"; the stream's nodes with {', '.join(meta['node_parameters'])}"
                if meta.get("node_parameters") else "")
             + (f" (part B: after {ISOLATION_WARMUP_ROUNDS} warm-up round not counted)"
                if "isolation" in report else "") + "." + _voided_text(meta), ""]
    node = report.get("node")
    if node:
        lines += ["## N. Target 2: dynamics_node (raw_transport on / off) vs the typed echo, "
                  "Panda ~/gravity", ""] + _cost_table(node)
        lines += ["", "| target 2 | measured | result |", "|---|---|---|"]
        lines += [f"| {target} | {measured} | {'PASS' if passed else 'FAIL'} |"
                  for target, measured, passed in target2(node)]
        lines.append("")
    interleaved = report.get("node_interleaved")
    if interleaved:
        ratios = [raw["cpu_us_per_output"] / echo["cpu_us_per_output"] for raw, echo in zip(
            interleaved["node-raw"]["rounds"], interleaved["echo"]["rounds"], strict=True)]
        lines += ["## N2. Target 2 with the node's and the echo's messages interleaved", "",
                  "The same two servers, one stream each at the full rate, one server's message "
                  "half a period after the other's (each goes first in half of the rounds): "
                  "both measured over the same seconds of the host. CPU per answered message, "
                  "node / echo, per round: " + ", ".join(f"{r:.2f}×" for r in ratios)
                  + f" (median {float(np.median(ratios)):.2f}×, mean "
                  + _mean_interval(ratios) + ").", ""]
        lines += _cost_table(interleaved)
        lines += ["", "| target 2, interleaved | measured | result |", "|---|---|---|"]
        lines += [f"| {target} | {measured} | {'PASS' if passed else 'FAIL'} |"
                  for target, measured, passed in target2(interleaved)]
        lines.append("")
    cost = report.get("cost")
    if cost:
        lines += ["## A. joint_states → ~/gravity, Panda, cost per message", ""]
        lines += _cost_table(cost)
    micro = report.get("micro")
    if micro:
        lines += ["", "## C. In process, no DDS: µs per joint_states message (min of 7×2000)",
                  "", "| stage | µs |", "|---|---|"]
        lines += [f"| {name} | {value:.1f} |" for name, value in micro.items()]
    fd_micro_result = report.get("fd_micro")
    if fd_micro_result:
        lines += ["", f"## C2. In process, no DDS: ms per {FD_POINTS}-point FD request "
                  "(min of 5)", "", "| stage | ms |", "|---|---|"]
        lines += [f"| {name} | {value:.2f} |" for name, value in fd_micro_result.items()]
    probe = report.get("gil_probe")
    if probe:
        lines += ["", f"C3. A 0.5 ms ticker thread woke {probe['ticks_during']} times during a "
                  f"{probe['points']}-point forward_dynamics_batch of {probe['batch_s']:.2f} s "
                  f"(~{probe['ticks_if_released']:.0f} if the GIL were released)."]
    isolation = report.get("isolation")
    if isolation:
        lines += ["", f"## B. gravity stream while one {FD_POINTS}-point FD request is "
                  "always outstanding", "",
                  "| FD served by | idle p50/p99/max µs | loaded p50/p99/max µs | loaded loss "
                  "(rounds) | p99 loaded/idle | FD points/s loaded / alone |",
                  "|---|---|---|---|---|---|"]
        for value in isolation.values():
            idle, loaded = value["idle"], value["loaded"]
            per = ", ".join(f"{r['loss_pct']:.1f}" for r in value["rounds_loaded"])
            fd = value["fd_points_per_s"]
            lines.append(
                f"| {value['label']} | {idle['rtt_p50_us']:.0f}/{idle['rtt_p99_us']:.0f}/"
                f"{idle['rtt_max_us']:.0f} | {loaded['rtt_p50_us']:.0f}/"
                f"{loaded['rtt_p99_us']:.0f}/{loaded['rtt_max_us']:.0f} | "
                f"{loaded['loss_pct']:.1f} % ({per}) | "
                f"{loaded['rtt_p99_us'] / idle['rtt_p99_us']:.1f}× | "
                f"{fd['loaded']:.0f} / {fd['alone']:.0f} |")
        if report.get("target1"):
            lines += ["", "### Issue 12 target 1 (loss ≤ 0.5 %, p99 ≤ 2× idle or ≤ 3 ms, "
                      "throughput ≥ 80 % of alone)", "",
                      "| FD served by | idle loss | loaded loss | p99 loaded / idle µs | "
                      "throughput share | verdict |", "|---|---|---|---|---|---|"]
            for value in isolation.values():
                verdict = target1_verdict(value)
                checks = verdict["checks"]
                word = {True: "PASS", False: "FAIL"}
                lines.append(
                    f"| {value['label']} | {value['idle']['loss_pct']:.2f} % | "
                    f"{value['loaded']['loss_pct']:.2f} % "
                    f"{word[checks['loss']]} | {value['loaded']['rtt_p99_us']:.0f} / "
                    f"{value['idle']['rtt_p99_us']:.0f} {word[checks['p99']]} | "
                    f"{verdict['throughput_share']:.0%} {word[checks['throughput']]} | "
                    f"**{word[verdict['pass']]}** |")
        if all("steal_pct" in r for value in isolation.values()
               for r in value["rounds_loaded"]):
            lines += ["", "Per round, p99 µs idle / loaded (CPU time the host stole during "
                      "each stream, %):", "", "| FD served by | "
                      + " | ".join(f"round {i + 1}" for i in range(len(
                          next(iter(isolation.values()))["rounds_loaded"]))) + " |",
                      "|---|" + "---|" * len(next(iter(isolation.values()))["rounds_loaded"])]
            for value in isolation.values():
                cells = [f"{idle['rtt_p99_us']:.0f} ({idle['steal_pct']:.1f}) / "
                         f"{loaded['rtt_p99_us']:.0f} ({loaded['steal_pct']:.1f})"
                         for idle, loaded in zip(value["rounds_idle"],
                                                 value["rounds_loaded"], strict=True)]
                lines.append(f"| {value['label']} | " + " | ".join(cells) + " |")
        if any("big_request" in value for value in isolation.values()):
            lines += ["", f"## B2. one {BIG_POINTS}-point FD request sent 0.5 s into a 4 s "
                      "stream", "",
                      "| FD served by | loss | p50/p99/max µs | FD response after s |",
                      "|---|---|---|---|"]
            for value in isolation.values():
                big = value.get("big_request")
                if big:
                    lines.append(f"| {value['label']} | {big['loss_pct']:.1f} % | "
                                 f"{big['rtt_p50_us']:.0f}/{big['rtt_p99_us']:.0f}/"
                                 f"{big['rtt_max_us']:.0f} | {big['fd_response_s']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the bench (or, with ``--serve``, one server process)."""
    argv = sys.argv if argv is None else argv
    if "--serve" in argv:
        return serve(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--rate", type=float, default=1000.0, help="joint_states rate, Hz")
    parser.add_argument("--rounds", type=int)
    parser.add_argument("--per-round", type=int)
    parser.add_argument("--skip", nargs="*", default=[],
                        choices=("node", "cost", "isolation", "big", "micro"))
    parser.add_argument("--target1", action="store_true",
                        help="only part B on the node itself, forward_dynamics.worker true "
                        "vs false, with target 1's PASS/FAIL")
    parser.add_argument("--only", nargs="*", default=[], metavar="GROUP",
                        help="run only these server groups of each part (e.g. node-worker)")
    parser.add_argument("--realtime", type=int, default=0, metavar="PRIORITY",
                        help="run the driver and every server at SCHED_FIFO PRIORITY (1-99), "
                        "as a ros2_control deployment runs its control loop (chrt -f); the "
                        "forward-dynamics client stays at SCHED_OTHER and the node's worker "
                        "drops itself to SCHED_BATCH. Needs CAP_SYS_NICE or an rtprio limit")
    parser.add_argument("--node-parameter", action="append", default=[],
                        metavar="NAME:=VALUE", help="with --target1: one more parameter of "
                        "the nodes that serve the stream (e.g. realtime_priority:=50)")
    parser.add_argument("--output", type=Path, default=BENCH_DIR / "results" / "local")
    options = parser.parse_args(argv[1:])
    if options.realtime:  # before any thread: DDS's threads and every server inherit it
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(options.realtime))
    if options.target1:
        options.skip = ["node", "cost", "big", "micro"]
    import run_bench as bench

    RATE[0] = options.rate
    ONLY[:] = options.only
    VOIDED.clear()
    SETTLED.clear()
    NODE_PARAMETERS[:] = options.node_parameter

    rounds = options.rounds or (2 if options.quick else 4)
    per_round = options.per_round or (1500 if options.quick else 3000)
    log_dir = Path(tempfile.mkdtemp(prefix="raw-path-bench-"))
    report = {"meta": {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python "
                   f"{platform.python_version()}, RMW "
                   f"{os.environ.get('RMW_IMPLEMENTATION', 'default (Fast DDS)')}",
        "load_before": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "cpu_ticks_before": cpu_ticks(),
        "rounds": rounds, "per_round": per_round, "rate_hz": options.rate,
        "realtime_priority": options.realtime,
        "node_parameters": options.node_parameter}}
    print(f"[raw-path] logs in {log_dir}", flush=True)
    report["meta"]["sleep"] = bench.sleep_lateness(2000)
    message = bench.joint_state_message("panda")
    if "micro" not in options.skip:
        print("[raw-path] C: in-process stages ...", flush=True)
        report["micro"] = part_micro(message)
        report["micro"].update(node_micro(message))
        report["fd_micro"] = fd_micro()
        report["gil_probe"] = gil_probe()
    driver = raw_driver(bench)
    try:
        if "node" not in options.skip:
            print("[raw-path] N: node raw / node typed / echo ...", flush=True)
            report["node"], report["node_interleaved"] = part_cost(
                bench, driver, message, rounds, per_round, log_dir, "node", INTERLEAVED)
        if "cost" not in options.skip:
            print("[raw-path] A: typed / raw / echo ...", flush=True)
            report["cost"], _ = part_cost(bench, driver, message, rounds, per_round, log_dir)
        if "isolation" not in options.skip:
            print("[raw-path] B: isolation ...", flush=True)
            report["isolation"] = part_isolation(
                bench, driver, message, rounds, per_round, log_dir, "big" not in options.skip,
                "target1" if options.target1 else "isolation")
            report["target1"] = options.target1
    finally:
        driver.close()
    report["meta"]["voided_rounds"] = list(VOIDED)
    report["meta"]["settled"] = list(SETTLED)
    report["meta"]["void_rule"] = {"settle_s": bench.DISCOVERY_SETTLE_S,
                                   "driver_publish_ms": bench.DRIVER_STALL_MS}
    report["meta"]["load_after"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    report["meta"]["steal_pct"] = steal_percent(report["meta"].pop("cpu_ticks_before"),
                                                cpu_ticks())
    options.output.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S")
    for name in ("raw_path", f"raw_path-{stamp}"):
        (options.output / f"{name}.json").write_text(json.dumps(report, indent=1) + "\n")
        (options.output / f"{name}.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
