"""Benchmark of the dynamics node against raw rclpy baselines measured in the same run.

``make bench`` (``BENCH_ARGS=--quick`` for a short run, ``--peers`` to install and time the peer
libraries) runs, with every figure side by side with its baseline:

1. joint_states → ``~/gravity`` (and → ``~/inverse_dynamics``) at 1 kHz for Panda and Talos
   reduced: RTT p50/p99/max, loss and the server process's CPU per message, against the raw
   echo (``bench/echo_node.py``, same executor and QoS, same message sizes). Node and echo are
   alive at once in different namespaces and measured in alternating rounds, so the machine's
   noise hits both alike.
2. the highest joint_states rate sustained without loss, node vs echo (Panda, gravity).
3. batch forward dynamics with 1, 100 and 10 000 points per request: end-to-end points/s
   against the echo of the same JointTrajectory, and the node's own stage
   (msg→numpy→dynamics→msg, in-process) against a raw Python ``pin.aba`` loop.
4. start-up time (process spawn → first ``~/gravity``) and RSS.
5. the peers' compute cost per call on the same URDF (``bench/peers.py``).

Results go to ``out/bench/bench.json`` and ``out/bench/bench.md`` (ignored by git; ``make
bench-record`` writes the tracked ``bench/results/`` instead); the targets of issue 4 are
printed as PASS/FAIL. Nothing here is a test: no assertion, only reports.

Every rclpy process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
``ROS_DOMAIN_ID`` of the environment (77 if unset, like the Makefile).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import datetime
import gc
import json
import os
from pathlib import Path
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "77")

import numpy as np  # noqa: E402
import psutil  # noqa: E402

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
BIN = Path(sys.executable).parent
sys.path.insert(0, str(REPO))

#: Robots of figure 1 and the joints they lock (like config/panda.yaml: fingers at 0.02 m).
LOCKED_JOINTS = {"panda": {"panda_finger_joint1": 0.02}, "talos_reduced": {}}
ROBOT_PARAMETERS = {
    robot: ["-p", f"robot:={robot}"] + ([
        "-p", f"locked_joints:=[{','.join(locked)}]",
        "-p", f"locked_positions:=[{','.join(str(float(x)) for x in locked.values())}]",
    ] if locked else [])
    for robot, locked in LOCKED_JOINTS.items()
}


# ---------------------------------------------------------------------------------- processes
@dataclass
class Server:
    """One benchmarked server process (node or echo) in its own namespace."""

    label: str
    namespace: str
    command: list[str]
    process: subprocess.Popen | None = None
    spawned: float = 0.0
    log: Path | None = None

    def start(self, log_dir: Path) -> None:
        """Spawn the process (own session, so the whole group can be signalled)."""
        self.log = log_dir / f"{self.namespace.strip('/')}.log"
        with open(self.log, "w") as log:
            self.spawned = time.monotonic()
            self.process = subprocess.Popen(
                self.command + ["-r", f"__ns:={self.namespace}"], stdout=log,
                stderr=subprocess.STDOUT, env=dict(os.environ), start_new_session=True)

    @property
    def psutil_process(self) -> psutil.Process:
        """The process that really runs (the .pth bootstrapper execs: same pid, checked)."""
        process = psutil.Process(self.process.pid)
        return process

    def cpu_seconds(self) -> float:
        """CPU time of the process and its children (running or ended), s.

        :func:`process_cpu_seconds` for the process and each running child; ended children
        are in ``/proc``'s ``children_*`` times (ticks) once reaped. A running child (the
        dynamics node's forward-dynamics worker) is counted too: its CPU is the node's.
        """
        times = self.psutil_process.cpu_times()
        running = 0.0
        for child in self.psutil_process.children(recursive=True):
            try:
                running += process_cpu_seconds(child.pid)
            except (OSError, psutil.Error):  # ended meanwhile: in children_* once reaped
                continue
        return (process_cpu_seconds(self.psutil_process.pid) + times.children_user
                + times.children_system + running)

    def rss_mib(self) -> float:
        """Resident set size, MiB."""
        return self.psutil_process.memory_info().rss / 2**20

    def stop(self) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL the process group; the exit status."""
        if self.process is None:
            return None
        for number, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0),
                             (signal.SIGKILL, 3.0)):
            if self.process.poll() is not None:
                break
            try:
                os.killpg(self.process.pid, number)
            except ProcessLookupError:
                break
            try:
                self.process.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        return self.process.poll()


def process_cpu_seconds(pid: int) -> float:
    """CPU time of process ``pid`` (all its threads, also the ended ones), s, to the ns.

    The kernel's per-process CPU clock (``clock_gettime`` on the id ``(~pid << 3) | 2``,
    CPUCLOCK_SCHED, what ``clock_getcpuclockid`` returns), not ``/proc``'s user + system
    times: those count in ticks of 10 ms, ±3 % of a 3000-message round at 100 µs per message.
    Off Linux: psutil's user + system.
    """
    if sys.platform.startswith("linux"):
        return time.clock_gettime_ns((~pid << 3) | 2) / 1e9
    times = psutil.Process(pid).cpu_times()
    return times.user + times.system


def node_server(namespace: str, robot: str, executor: str, extra=()) -> Server:
    """The dynamics node with default outputs (gravity; inverse dynamics once referenced)."""
    # The driver's stamps are sequence numbers (sec = segment), not times: no stamp age check.
    return Server(f"node {robot}", namespace,
                  [str(BIN / "dynamics_node"), "--executor", executor, "--ros-args",
                   *ROBOT_PARAMETERS[robot], "-p", "reference_timeout:=0.0",
                   "-p", "stamp_check:=false", *extra])


def echo_server(namespace: str, executor: str, outputs: int) -> Server:
    """The raw echo with ``outputs`` JointState outputs."""
    return Server(f"echo x{outputs}", namespace,
                  [sys.executable, str(BENCH_DIR / "echo_node.py"), "--executor", executor,
                   "--outputs", str(outputs), "--ros-args"])


# ---------------------------------------------------------------------------------- driver
class Driver:
    """In-process rclpy node that publishes inputs and timestamps the outputs (one context).

    joint_states carry a sequence number in ``header.stamp`` (``sec`` = segment, ``nanosec`` =
    index + 1), which both servers copy into their outputs, so every output is matched to its
    input. A publisher thread paces the inputs on absolute deadlines; the main thread spins
    the executor and records receive times (``time.perf_counter_ns``).
    """

    def __init__(self):
        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=_no_signals())
        self.node = rclpy.create_node("bench_driver", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                   reliability=ReliabilityPolicy.RELIABLE)
        self._publishers: dict[tuple[str, type], object] = {}
        self._subscribed: set[str] = set()
        self.segment = 0
        self.receive_ns: dict[str, np.ndarray] = {}
        self.last_output: dict[str, object] = {}

    def publisher(self, topic: str, message_type, qos=None):
        """A cached publisher (reliable depth 10 unless ``qos``)."""
        key = (topic, message_type)
        if key not in self._publishers:
            self._publishers[key] = self.node.create_publisher(message_type, topic,
                                                               qos or self.reliable)
        return self._publishers[key]

    def watch(self, topic: str, message_type, qos=None) -> None:
        """Subscribe to an output topic; its receive times go to ``receive_ns[topic]``."""
        if topic in self._subscribed:
            return
        self._subscribed.add(topic)

        def callback(message, topic=topic):
            now = time.perf_counter_ns()
            self.last_output[topic] = message
            stamp = message.header.stamp
            times = self.receive_ns.get(topic)
            if times is not None and stamp.sec == self.segment:
                index = stamp.nanosec - 1
                if 0 <= index < times.size and times[index] < 0:
                    times[index] = now

        self.node.create_subscription(message_type, topic, callback, qos or self.reliable)

    def spin_until(self, condition, timeout: float) -> bool:
        """Spin until ``condition()`` or ``timeout`` s; whether the condition held."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def outgoing(self, message, segment: int):
        """``index -> what to publish``: ``message`` stamped (``segment``, ``index + 1``)."""
        message.header.stamp.sec = segment

        def at(index: int):
            message.header.stamp.nanosec = index + 1
            return message
        return at

    def stream(self, server: Server, message, topics: list[str], count: int, rate: float,
               measure_cpu: bool = True) -> dict:
        """Publish ``count`` joint_states at ``rate`` Hz to ``server``; RTT, loss and CPU."""
        return self.stream_interleaved([server], message, [topics], count, rate,
                                       measure_cpu)[0]

    def stream_interleaved(self, servers: list, message, topics: list[list[str]], count: int,
                           rate: float, measure_cpu: bool = True) -> list[dict]:
        """:meth:`stream` to several servers at once, their messages interleaved in time.

        Each server gets ``count`` joint_states at ``rate`` Hz; server ``k`` of ``n`` is sent
        its message ``k / n`` of a period after server 0's, so the servers' messages alternate
        (at 1 kHz, two servers: one every 0.5 ms, each 1 ms after its last) and each one's
        CPU is measured over the same window. Alternating *rounds* of a few seconds compare
        servers at different moments of a host whose speed moved 2x within one run here;
        alternating *messages* put both under the same host. ``topics[k]``: server ``k``'s
        outputs. :return: one result per server, as :meth:`stream`'s (the driver's longest
        publish call is over all servers).
        """
        self.segment += 1
        segment = self.segment
        send_ns = [np.full(count, -1, dtype=np.int64) for _ in servers]
        publish_ns = np.zeros(count * len(servers), dtype=np.int64)  # each publish call
        for server_topics in topics:
            for topic in server_topics:
                self.receive_ns[topic] = np.full(count, -1, dtype=np.int64)
        publishers = [self.publisher(f"{server.namespace}/joint_states", type(message),
                                     self.best_effort) for server in servers]
        period_ns = int(1e9 / rate)
        offsets_ns = [k * period_ns // len(servers) for k in range(len(servers))]
        done = threading.Event()

        outgoing = self.outgoing(message, segment)

        def publish_all():
            start = time.perf_counter_ns() + 20_000_000
            call = 0
            for index in range(count):
                data = outgoing(index)
                for k, publisher in enumerate(publishers):
                    deadline = start + index * period_ns + offsets_ns[k]
                    # Sleep to the deadline, never spin: a busy wait over the last 0.2 ms
                    # before each send was 20 % of a core at 1 kHz, taken from the servers
                    # measured on a 2-core machine. A send is then late by the sleep's
                    # overshoot (~0.06-0.1 ms); the RTT is measured from the real send time,
                    # and the deadlines are absolute, so the rate stays the rate.
                    remaining = deadline - time.perf_counter_ns()
                    if remaining > 0:
                        time.sleep(remaining * 1e-9)
                    sent = send_ns[k][index] = time.perf_counter_ns()
                    publisher.publish(data)
                    publish_ns[call] = time.perf_counter_ns() - sent
                    call += 1
            done.set()

        cpu_before = [server.cpu_seconds() if measure_cpu else 0.0 for server in servers]
        wall_before = time.perf_counter()
        thread = threading.Thread(target=publish_all, daemon=True)
        # No collection in the driver while it sends and timestamps: a full one took 10-32 ms
        # here (2026-12-24), in either server's round. It runs between the rounds instead.
        collecting = gc.isenabled()
        gc.disable()
        try:
            thread.start()
            self.spin_until(done.is_set, count / rate * 3 + 30)
            first, last = send_ns[0][0], send_ns[0][-1]
            sent_seconds = (last - first) * 1e-9 if count > 1 else 0.0
            every = [t for server_topics in topics for t in server_topics]
            self.spin_until(lambda: all((self.receive_ns[t] >= 0).all() for t in every), 0.5)
            cpu = [server.cpu_seconds() - before if measure_cpu else float("nan")
                   for server, before in zip(servers, cpu_before, strict=True)]
            wall = time.perf_counter() - wall_before
            thread.join(5.0)
        finally:
            if collecting:
                gc.enable()
        gc.collect()
        results = []
        for k, server_topics in enumerate(topics):
            result = {"messages": count, "rate_hz": rate,
                      "achieved_rate_hz": (count - 1) / sent_seconds if sent_seconds else rate,
                      "cpu_s": cpu[k], "wall_s": wall, "topics": {},
                      "driver_publish_max_ms": float(publish_ns.max()) / 1e6}
            for topic in server_topics:
                received = self.receive_ns.pop(topic)
                ok = received >= 0
                result["topics"][topic.rsplit("/", 1)[-1] if "inverse" in topic
                                 else "gravity"] = {
                    "received": int(ok.sum()),
                    "rtt_us": ((received[ok] - send_ns[k][ok]) / 1e3).tolist(),
                }
            results.append(result)
        return results

    def close(self) -> None:
        """Tear down executor, node and context from this thread."""
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)


#: A round in which one ``publish`` call of the driver took this long measured the driver, not
#: the server: it is run again (:func:`checked_stream`). A publish takes 0.02-0.2 ms here, up
#: to ~5 ms when the scheduler runs a server first; the block seen is 333 ms, Fast DDS 2.14's
#: shared-memory transport checking a peer's port (see DISCOVERY_SETTLE_S). Only the publish
#: call is judged, not how late the driver's thread sent (a thread kept off the CPU by the
#: servers or their load is part of what a loaded round measures, and re-running on it would
#: keep the calmest of several rounds).
DRIVER_STALL_MS = 20.0
#: Rounds of one stream run again at most; the last attempt counts even if it stalled too
#: (the report says so).
DRIVER_STALL_RERUNS = 2
#: Seconds without a node joining or leaving the ROS graph before the first stream that
#: counts. Fast DDS 2.14's shared-memory transport can block every publisher of a process for
#: ~333 ms when it first opens a peer's port (eProsima/Fast-DDS#6535): on a participant's first
#: periodic announcement (~3 s after it starts) and when a participant joins. Measured here
#: (2026-12-24 15:08-15:40): 6 of 17 runs lost 315-662 messages in the first round (the
#: driver's publish blocked 333 ms, one or two times, then it sent its backlog at once into
#: the server's best-effort depth-10 queue; 0 of the 11 earlier runs that day). The servers'
#: forward-dynamics workers and the FD load clients join seconds after the servers start:
#: the quiet period is counted from the last change the driver sees in the graph.
DISCOVERY_SETTLE_S = 10.0
#: Longest wait for the graph to be quiet for DISCOVERY_SETTLE_S, s.
DISCOVERY_SETTLE_LIMIT_S = 60.0


def graph_nodes(driver: Driver) -> tuple:
    """The ``(namespace, name)`` of every node the driver sees, sorted, duplicates kept.

    Duplicates matter: the bench's FD load clients share one name, and a restarted worker has
    its predecessor's until the dead one's lease runs out.
    """
    return tuple(sorted((namespace, name) for name, namespace
                        in driver.node.get_node_names_and_namespaces()))


def settle_discovery(driver: Driver, quiet: float = DISCOVERY_SETTLE_S,
                     limit: float = DISCOVERY_SETTLE_LIMIT_S, clock=time.monotonic) -> dict:
    """Spin the driver until no node joined or left the graph for ``quiet`` s (at most ``limit``).

    :return: ``{"quiet": whether the graph was quiet that long (False: ``limit`` passed
        first), "waited_s": how long this took}``, for the report.
    """
    nodes, changed = graph_nodes(driver), clock()
    started, deadline = changed, changed + limit
    while clock() - changed < quiet:
        if clock() >= deadline:
            return {"quiet": False, "waited_s": clock() - started}
        driver.spin_until(lambda: False, 0.1)
        now = graph_nodes(driver)
        if now != nodes:
            nodes, changed = now, clock()
    return {"quiet": True, "waited_s": clock() - started}


def checked_stream(driver: Driver, server, voided: list, *arguments, label: str = "",
                   before=None, **options) -> dict:
    """:meth:`Driver.stream`, run again (at most DRIVER_STALL_RERUNS times) if it was void.

    A round is void when a ``publish`` of the driver took more than DRIVER_STALL_MS or a node
    joined or left the graph during it (a worker restarted, a peer started). Each void
    attempt is appended to ``voided`` as a dict (``label``, ``why``, ``counted``: the last
    attempt, kept although void). ``before()``, if given, runs before each attempt (part B
    restarts its throughput window there).
    """
    return _checked(driver, voided, label or server.label, before,
                    lambda: driver.stream(server, *arguments, **options),
                    lambda result: result["driver_publish_max_ms"])


def checked_interleaved(driver: Driver, servers: list, voided: list, *arguments,
                        label: str, before=None, **options) -> list[dict]:
    """:meth:`Driver.stream_interleaved` under :func:`checked_stream`'s rule (one round, all)."""
    return _checked(driver, voided, label, before,
                    lambda: driver.stream_interleaved(servers, *arguments, **options),
                    lambda results: results[0]["driver_publish_max_ms"])


def _checked(driver: Driver, voided: list, label: str, before, stream, publish_max_ms):
    """Run ``stream()`` until it is not void, at most DRIVER_STALL_RERUNS + 1 times."""
    for attempt in range(DRIVER_STALL_RERUNS + 1):
        if before is not None:
            before()
        nodes = graph_nodes(driver)
        result = stream()
        why = []
        if publish_max_ms(result) > DRIVER_STALL_MS:
            why.append(f"a publish of the driver took {publish_max_ms(result):.0f} ms")
        if graph_nodes(driver) != nodes:
            why.append("a node joined or left the graph")
        if not why:
            break
        voided.append({"label": label, "why": "; ".join(why),
                       "counted": attempt == DRIVER_STALL_RERUNS})
    return result


def _no_signals():
    from rclpy.signals import SignalHandlerOptions

    return SignalHandlerOptions.NO


def joint_state_message(robot: str, seed: int = 4):
    """A joint_states message with every movable joint of ``robot`` at a random in-limit pose."""
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.core.model_loading import load_model

    loaded = load_model(robot=robot)
    names = list(loaded.independent_joint_names) + [m.name for m in loaded.mimic_joints]
    generator = np.random.default_rng(seed)
    message = JointState()
    message.name = names
    low, high = [], []
    for name in names:
        limit = loaded.limits.get(name)
        lower = getattr(limit, "lower", -1.0) if limit else -1.0
        upper = getattr(limit, "upper", 1.0) if limit else 1.0
        if not (np.isfinite(lower) and np.isfinite(upper)) or upper <= lower:
            lower, upper = -1.0, 1.0
        low.append(lower)
        high.append(upper)
    message.position = generator.uniform(low, high).tolist()
    message.velocity = generator.uniform(-0.5, 0.5, len(names)).tolist()
    return message


def reference_message(names: list[str], accelerations):
    """A one-point ``~/reference`` with accelerations (rad/s²) for the measured mode."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    point = JointTrajectoryPoint(positions=[0.0] * len(names), velocities=[0.0] * len(names),
                                 accelerations=list(accelerations))
    return JointTrajectory(joint_names=names, points=[point])


def trajectory_request(names: list[str], count: int, seed: int = 5):
    """A forward-dynamics request with ``count`` points of ``names`` (rad, rad/s, N·m).

    Zero accelerations are included, so the node's response has exactly the request's size.
    """
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from robot_dynamics_ros.ros.messages import set_point_field

    generator = np.random.default_rng(seed)
    width = len(names)
    message = JointTrajectory(joint_names=names)
    message.points = [JointTrajectoryPoint() for _ in range(count)]
    set_point_field(message.points, "positions", generator.uniform(-1.5, 1.5, (count, width)))
    set_point_field(message.points, "velocities", generator.uniform(-1, 1, (count, width)))
    set_point_field(message.points, "accelerations", np.zeros((count, width)))
    set_point_field(message.points, "effort", generator.uniform(-5, 5, (count, width)))
    return message


# ---------------------------------------------------------------------------------- statistics
def summarise_stream(runs: list[dict], topic: str) -> dict:
    """Pool the rounds of one server: RTT percentiles (µs), loss, CPU per message (µs)."""
    rtts = np.concatenate([np.asarray(run["topics"][topic]["rtt_us"]) for run in runs])
    sent = sum(run["messages"] for run in runs)
    received = sum(run["topics"][topic]["received"] for run in runs)
    cpu = sum(run["cpu_s"] for run in runs)
    wall = sum(run["wall_s"] for run in runs)
    summary = {"sent": sent, "received": received, "lost": sent - received,
               "loss_pct": 100.0 * (sent - received) / sent,
               "cpu_us_per_msg": cpu / sent * 1e6, "cpu_pct_of_core": 100.0 * cpu / wall}
    for name, value in (("p50", 50), ("p99", 99)):
        summary[f"rtt_{name}_us"] = float(np.percentile(rtts, value)) if rtts.size else None
    summary["rtt_max_us"] = float(rtts.max()) if rtts.size else None
    return summary


def sleep_lateness(count: int, period: float = 0.001) -> dict:
    """Lateness (µs) of a bare 1 kHz sleep loop: the machine's own jitter in this run."""
    lateness = np.empty(count)
    start = time.perf_counter()
    for index in range(count):
        deadline = start + (index + 1) * period
        remaining = deadline - time.perf_counter()
        if remaining > 0:
            time.sleep(remaining)
        lateness[index] = time.perf_counter() - deadline
    return {"samples": count, "p50_us": float(np.percentile(lateness, 50) * 1e6),
            "p99_us": float(np.percentile(lateness, 99) * 1e6),
            "max_us": float(lateness.max() * 1e6)}


# ---------------------------------------------------------------------------------- figures
def wait_for_first_output(driver: Driver, server: Server, message, topic: str,
                          timeout: float = 60.0) -> float | None:
    """Publish joint_states at 100 Hz until ``topic`` delivers; s since the spawn (or None)."""
    publisher = driver.publisher(f"{server.namespace}/joint_states", type(message),
                                 driver.best_effort)
    driver.segment += 1
    message.header.stamp.sec, message.header.stamp.nanosec = driver.segment, 1
    driver.last_output.pop(topic, None)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publisher.publish(message)
        message.header.stamp.nanosec += 1
        if driver.spin_until(lambda: topic in driver.last_output, 0.01):
            return time.monotonic() - server.spawned
        if server.process.poll() is not None:
            return None
    return None


def bench_streams(driver: Driver, robot: str, executor: str, messages: int, rounds: int,
                  log_dir: Path, sustain_rates: list[float], sustain_seconds: float) -> dict:
    """Figures 1, 2 and 4 for one robot: four servers alive, measured in alternating rounds."""
    from sensor_msgs.msg import JointState

    message = joint_state_message(robot)
    names = list(message.name)
    servers = {
        "echo": echo_server("/echo1", executor, 1),
        "node": node_server("/node_g", robot, executor),
        "echo_x2": echo_server("/echo2", executor, 2),
        "node_id": node_server("/node_id", robot, executor),
    }
    result = {"robot": robot, "joint_state_names": len(names)}
    try:
        for server in servers.values():
            server.start(log_dir)
        topics = {}
        for key, server in servers.items():
            gravity = f"{server.namespace}/robot_dynamics/gravity"
            inverse = f"{server.namespace}/robot_dynamics/inverse_dynamics"
            driver.watch(gravity, JointState)
            topics[key] = [gravity]
            if key in ("echo_x2", "node_id"):
                driver.watch(inverse, JointState)
                topics[key].append(inverse)
        startup = {}
        for key, server in servers.items():
            startup[key] = wait_for_first_output(driver, server, message, topics[key][0])
            if startup[key] is None:
                raise RuntimeError(f"{server.label} ({server.namespace}) never answered; see "
                                   f"{server.log}")
        from robot_dynamics_ros.core.model_loading import load_model

        model_joints = list(load_model(robot=robot, locked_joints=LOCKED_JOINTS[robot])
                            .independent_joint_names)
        reference = reference_message(model_joints, np.linspace(-1.0, 1.0, len(model_joints)))
        reference_publisher = driver.publisher("/node_id/robot_dynamics/reference",
                                               type(reference))
        driver.spin_until(lambda: reference_publisher.get_subscription_count() > 0, 10.0)
        reference_publisher.publish(reference)
        if not driver.spin_until(lambda: _answers(driver, servers["node_id"], message,
                                                  topics["node_id"][1]), 10.0):
            raise RuntimeError("node_id never published ~/inverse_dynamics")
        result["startup_s"] = {"echo": startup["echo"], "node": startup["node"]}
        settle_discovery(driver)
        # Warm-up: one second each, not recorded.
        for key, server in servers.items():
            driver.stream(server, message, topics[key], 1000, 1000.0, measure_cpu=False)
            if server.process.poll() is not None:
                raise RuntimeError(f"{server.label} exited; see {server.log}")
        runs = {key: [] for key in servers}
        per_round = messages // rounds
        for round_index in range(rounds):
            order = list(servers) if round_index % 2 == 0 else list(reversed(servers))
            for key in order:
                runs[key].append(driver.stream(servers[key], message, topics[key], per_round,
                                               1000.0))
        result["gravity"] = {key: summarise_stream(runs[key], "gravity")
                             for key in ("echo", "node")}
        result["gravity_with_inverse"] = {key: summarise_stream(runs[key], "gravity")
                                          for key in ("echo_x2", "node_id")}
        result["inverse_dynamics"] = {key: summarise_stream(runs[key], "inverse_dynamics")
                                      for key in ("echo_x2", "node_id")}
        if sustain_rates:
            result["sustained"] = bench_sustained(driver, servers, topics, message,
                                                  sustain_rates, sustain_seconds)
        result["rss_mib"] = {key: servers[key].rss_mib() for key in servers}
        result["pid_check"] = {key: _pid_check(servers[key]) for key in servers}
    finally:
        result["exit_status"] = {key: server.stop() for key, server in servers.items()}
    return result


def _answers(driver: Driver, server: Server, message, topic: str) -> bool:
    driver.last_output.pop(topic, None)
    driver.publisher(f"{server.namespace}/joint_states", type(message),
                     driver.best_effort).publish(message)
    return driver.spin_until(lambda: topic in driver.last_output, 0.1)


def _pid_check(server: Server) -> str:
    process = server.psutil_process
    return f"pid {process.pid}: {' '.join(process.cmdline()[:3])}"


def bench_sustained(driver: Driver, servers: dict, topics: dict, message, rates: list[float],
                    seconds: float) -> dict:
    """Figure 2: loss at increasing rates (echo and node alternating, gravity only)."""
    ladder = []
    for rate in rates:
        step = {"rate_hz": rate}
        for key in ("echo", "node"):
            run = driver.stream(servers[key], message, topics[key], int(rate * seconds), rate)
            received = run["topics"]["gravity"]["received"]
            step[key] = {"achieved_rate_hz": run["achieved_rate_hz"],
                         "lost": run["messages"] - received,
                         "cpu_us_per_msg": run["cpu_s"] / run["messages"] * 1e6}
        ladder.append(step)
        if step["echo"]["lost"] and step["node"]["lost"]:
            break

    def highest(key):
        clean = [s["rate_hz"] for s in ladder
                 if s[key]["lost"] == 0 and s[key]["achieved_rate_hz"] >= 0.95 * s["rate_hz"]]
        best = 0.0
        for step in ladder:  # the highest rate below which every step was loss-free
            if step["rate_hz"] not in clean:
                break
            best = step["rate_hz"]
        return best

    return {"seconds_per_step": seconds, "ladder": ladder,
            "echo_hz": highest("echo"), "node_hz": highest("node")}


def bench_batch(driver: Driver, executor: str, sizes: dict, log_dir: Path) -> dict:
    """Figure 3: forward-dynamics requests of each size, node vs echo, and the node's stage."""
    from trajectory_msgs.msg import JointTrajectory

    servers = {"echo": echo_server("/fd_echo", executor, 1),
               "node": node_server("/fd_node", "panda", executor)}
    names = [f"panda_joint{i}" for i in range(1, 8)]
    result = {"robot": "panda", "joints": len(names), "end_to_end": {}}
    try:
        for server in servers.values():
            server.start(log_dir)
        responses = {}

        def watch(key):
            topic = f"{servers[key].namespace}/robot_dynamics/forward_dynamics/response"

            def callback(message):
                responses[message.header.frame_id] = (time.perf_counter(), message)
            driver.node.create_subscription(JointTrajectory, topic, callback, driver.keep_all)
            return driver.publisher(
                f"{servers[key].namespace}/robot_dynamics/forward_dynamics/request",
                JointTrajectory, driver.keep_all)

        requesters = {key: watch(key) for key in servers}
        probe = trajectory_request(names, 1)
        for key, publisher in requesters.items():
            def answered(key=key, publisher=publisher):
                probe.header.frame_id = f"probe-{key}-{time.monotonic_ns()}"
                publisher.publish(probe)
                return driver.spin_until(lambda: probe.header.frame_id in responses, 0.2)
            if not driver.spin_until(answered, 60.0):
                raise RuntimeError(f"{servers[key].label} never answered a request; see "
                                   f"{servers[key].log}")
        for size, repeats in sizes.items():
            request = trajectory_request(names, size)
            timings = {key: [] for key in servers}
            for repeat in range(repeats + 1):  # the first round is a warm-up
                for key, publisher in requesters.items():
                    request_id = f"{key}-{size}-{repeat}"
                    request.header.frame_id = request_id
                    sent = time.perf_counter()
                    publisher.publish(request)
                    if not driver.spin_until(lambda rid=request_id: rid in responses, 60.0):
                        raise RuntimeError(f"no response to {request_id}")
                    received, response = responses.pop(request_id)
                    if len(response.points) != size:
                        raise RuntimeError(f"{request_id}: {len(response.points)} points back")
                    if repeat:
                        timings[key].append(received - sent)
            result["end_to_end"][size] = {
                key: {"requests": repeats, "median_rtt_ms": float(np.median(t) * 1e3),
                      "points_per_s": size * len(t) / float(np.sum(t))}
                for key, t in timings.items()}
        result["rss_mib"] = {key: server.rss_mib() for key, server in servers.items()}
    finally:
        result["exit_status"] = {key: server.stop() for key, server in servers.items()}
    result["stage"] = bench_stage(names, list(sizes))
    return result


def bench_stage(names: list[str], sizes: list[int], repeats: int = 5) -> dict:
    """The node's forward-dynamics stage in-process vs a raw Python ``pin.aba`` loop."""
    import pinocchio as pin
    import rclpy

    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode
    from robot_dynamics_ros.ros.messages import stack_point_field
    from robot_dynamics_ros.server.settings import PARAMETERS

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=_no_signals())
    results = {}
    try:
        overrides = [rclpy.parameter.Parameter("robot", value="panda"),
                     rclpy.parameter.Parameter("locked_joints", value=["panda_finger_joint1"]),
                     rclpy.parameter.Parameter("locked_positions", value=[0.02])]
        assert {p.name for p in overrides} <= {spec.name for spec in PARAMETERS}
        node = DynamicsNode("bench_stage", context=context, parameter_overrides=overrides)
        try:
            dynamics = node.serving_model.dynamics
            model = dynamics.model
            data = model.createData()
            for size in sizes:
                request = trajectory_request(names, size)
                q = np.ascontiguousarray(stack_point_field(request.points, "positions", 7, True))
                v = np.ascontiguousarray(stack_point_field(request.points, "velocities", 7, True))
                tau = np.ascontiguousarray(stack_point_field(request.points, "effort", 7, True))
                stage, raw = [], []
                for _ in range(repeats):
                    started = time.perf_counter()
                    response = node.forward_dynamics_response(request)
                    stage.append(time.perf_counter() - started)
                    started = time.perf_counter()
                    for index in range(size):
                        pin.aba(model, data, q[index], v[index], tau[index])
                    raw.append(time.perf_counter() - started)
                if len(response.points) != size:
                    raise RuntimeError("stage answered a different number of points")
                check = np.array(pin.aba(model, data, q[-1], v[-1], tau[-1]))
                got = np.array(response.points[-1].accelerations)
                results[size] = {
                    "node_stage_points_per_s": size / min(stage),
                    "raw_aba_loop_points_per_s": size / min(raw),
                    "node_stage_ms": min(stage) * 1e3, "raw_aba_loop_ms": min(raw) * 1e3,
                    "max_abs_difference": float(np.abs(check - got).max()),
                }
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return results


def bench_peers(install: bool) -> dict:
    """Figure 5 via ``bench/peers.py``: Pinocchio here, the others in ``.venv-bench-peers``."""
    import peers

    urdfs = peers.stripped_urdfs(Path(tempfile.mkdtemp(prefix="bench-peers-")))
    results = peers.measure_all(urdfs)  # this venv: Pinocchio (+ whatever else imports here)
    peers_venv = REPO / ".venv-bench-peers"
    python = peers_venv / "bin" / "python"
    if install:
        peers.install(peers_venv, BENCH_DIR / "requirements-peers.txt")
    if python.exists():
        command = [str(python), str(BENCH_DIR / "peers.py"), "--json"]
        for robot, path in urdfs.items():
            command += ["--urdf", f"{robot}={path}"]
        try:
            output = subprocess.run(command, capture_output=True, text=True, timeout=300,
                                    check=True).stdout
            for name, entry in json.loads(output).items():
                if name != "pinocchio" and (entry.get("available") or name not in results
                                            or not results[name].get("available")):
                    results[name] = entry
        except (subprocess.SubprocessError, json.JSONDecodeError) as error:
            for name in peers.PEERS:
                if name != "pinocchio" and not results.get(name, {}).get("available"):
                    results[name] = {"available": False,
                                     "reason": f"peers venv run failed: {error}"}
    else:
        for name in peers.PEERS:
            if name != "pinocchio" and not results.get(name, {}).get("available"):
                results[name]["reason"] += " (run `make bench BENCH_ARGS=--peers` to install)"
    return results


# ---------------------------------------------------------------------------------- report
def ratio(value, base):
    """The ratio ``value / base`` (NaN when either is missing)."""
    return value / base if value is not None and base else float("nan")


def targets(report: dict) -> list[tuple[str, str, bool]]:
    """(target, measured, passed) for every target of issue 4 (and issue 12 target 3)."""
    rows = []
    for robot in report["streams"]:
        g = robot["gravity"]
        label = robot["robot"]
        cpu = ratio(g["node"]["cpu_us_per_msg"], g["echo"]["cpu_us_per_msg"])
        rows.append((f"{label}: CPU/msg ≤ 1.15× echo (default outputs)", f"{cpu:.2f}×",
                     cpu <= 1.15))
        p50 = ratio(g["node"]["rtt_p50_us"], g["echo"]["rtt_p50_us"])
        rows.append((f"{label}: RTT p50 ≤ 1.10× echo", f"{p50:.2f}×", p50 <= 1.10))
        rows.append((f"{label}: loss ≤ echo's over {g['node']['sent']} msgs at 1 kHz",
                     f"{g['node']['lost']} vs {g['echo']['lost']}",
                     g["node"]["lost"] <= g["echo"]["lost"]))
        if "sustained" in robot:
            s = robot["sustained"]
            value = ratio(s["node_hz"], s["echo_hz"])
            rows.append((f"{label}: sustained rate ≥ 0.9× echo",
                         f"{s['node_hz']:.0f} vs {s['echo_hz']:.0f} Hz ({value:.2f}×)",
                         value >= 0.9))
        start = robot["startup_s"]["node"]
        rows.append((f"{label}: start-up to first output < 2 s", f"{start:.2f} s", start < 2.0))
        rss = robot["rss_mib"]["node"] * 2**20 / 1e6
        rows.append((f"{label}: RSS < 150 MB", f"{rss:.0f} MB", rss < 150.0))
    batch = report.get("batch")
    if batch:
        largest = max(batch["end_to_end"], key=int)
        e2e = batch["end_to_end"][largest]
        value = ratio(e2e["node"]["points_per_s"], e2e["echo"]["points_per_s"])
        rows.append((f"batch FD end to end at {int(largest)} points ≥ 0.8× echo",
                     f"{value:.2f}×", value >= 0.8))
        rows.append((f"issue 12 target 3: batch FD end to end at {int(largest)} points ≥ 1.2× "
                     "the typed trajectory echo (raw requests, worker)", f"{value:.2f}×",
                     value >= 1.2))
        stage = batch["stage"][largest]
        value = ratio(stage["node_stage_points_per_s"], stage["raw_aba_loop_points_per_s"])
        rows.append((f"batch FD node stage at {int(largest)} points ≥ 1.0× raw pin.aba loop",
                     f"{value:.2f}×", value >= 1.0))
    return rows


def markdown(report: dict) -> str:
    """The report as markdown tables."""
    meta = report["meta"]
    lines = [f"# Benchmark {meta['date']}", "",
             f"`{meta['command']}` on {meta['machine']}; executor `{meta['executor']}`; "
             f"{meta['messages']} messages per server at 1 kHz; load average before "
             f"{meta['load_before']}.", "",
             f"Machine jitter in this run: bare 1 kHz sleep loop lateness p50 "
             f"{meta['sleep_lateness']['p50_us']:.0f} µs, p99 "
             f"{meta['sleep_lateness']['p99_us']:.0f} µs, max "
             f"{meta['sleep_lateness']['max_us']:.0f} µs.", "",
             "## 1. joint_states → outputs at 1 kHz (node vs raw echo, same executor and QoS)",
             "", "| robot | output | server | RTT p50 µs | p99 µs | max µs | lost | "
             "CPU µs/msg | CPU % core |", "|---|---|---|---|---|---|---|---|---|"]
    for robot in report["streams"]:
        for section, label in (("gravity", "~/gravity (default outputs)"),
                               ("gravity_with_inverse", "~/gravity, with ~/inverse_dynamics"),
                               ("inverse_dynamics", "~/inverse_dynamics")):
            for key, value in robot[section].items():
                server = {"echo": "raw echo", "node": "node", "echo_x2": "raw echo ×2 outputs",
                          "node_id": "node (gravity + ID)"}[key]
                lines.append(
                    f"| {robot['robot']} ({robot['joint_state_names']} names) | {label} | "
                    f"{server} | {value['rtt_p50_us']:.0f} | {value['rtt_p99_us']:.0f} | "
                    f"{value['rtt_max_us']:.0f} | {value['lost']}/{value['sent']} | "
                    f"{value['cpu_us_per_msg']:.0f} | {value['cpu_pct_of_core']:.0f} |")
    sustained = [r for r in report["streams"] if "sustained" in r]
    if sustained:
        lines += ["", "## 2. Highest joint_states rate without loss (~/gravity)", "",
                  "| robot | rate Hz | echo lost | echo µs/msg | node lost | node µs/msg |",
                  "|---|---|---|---|---|---|"]
        for robot in sustained:
            for step in robot["sustained"]["ladder"]:
                lines.append(
                    f"| {robot['robot']} | {step['rate_hz']:.0f} (sent "
                    f"{step['node']['achieved_rate_hz']:.0f}) | {step['echo']['lost']} | "
                    f"{step['echo']['cpu_us_per_msg']:.0f} | {step['node']['lost']} | "
                    f"{step['node']['cpu_us_per_msg']:.0f} |")
            best = robot["sustained"]
            lines.append(f"| {robot['robot']} | **sustained** | **{best['echo_hz']:.0f} Hz** | "
                         f"| **{best['node_hz']:.0f} Hz** | |")
    batch = report.get("batch")
    if batch:
        lines += ["", "## 3. Batch forward dynamics (Panda, 7 joints)", "",
                  "| points/request | echo RTT ms | echo points/s | node RTT ms | node points/s"
                  " | node stage points/s | raw pin.aba loop points/s |",
                  "|---|---|---|---|---|---|---|"]
        for size, e2e in batch["end_to_end"].items():
            stage = batch["stage"][size]
            lines.append(
                f"| {size} | {e2e['echo']['median_rtt_ms']:.2f} | "
                f"{e2e['echo']['points_per_s']:.0f} | {e2e['node']['median_rtt_ms']:.2f} | "
                f"{e2e['node']['points_per_s']:.0f} | {stage['node_stage_points_per_s']:.0f} | "
                f"{stage['raw_aba_loop_points_per_s']:.0f} |")
    lines += ["", "## 4. Start-up and memory", "",
              "| robot | node start-up to first ~/gravity s | echo start-up s | node RSS MiB | "
              "echo RSS MiB |", "|---|---|---|---|---|"]
    for robot in report["streams"]:
        lines.append(f"| {robot['robot']} | {robot['startup_s']['node']:.2f} | "
                     f"{robot['startup_s']['echo']:.2f} | {robot['rss_mib']['node']:.0f} | "
                     f"{robot['rss_mib']['echo']:.0f} |")
    peers_result = report.get("peers")
    if peers_result:
        lines += ["", "## 5. Peers: compute cost per call from Python (same URDF, no meshes)",
                  "", "| library | version | UR5 gravity µs | UR5 ID µs | Panda gravity µs | "
                  "Panda ID µs | note |", "|---|---|---|---|---|---|---|"]
        for name, entry in peers_result.items():
            if not entry.get("available"):
                lines.append(f"| {name} | — | — | — | — | — | not available: "
                             f"{entry.get('reason', '')} |")
                continue
            cells = []
            for robot in ("ur5", "panda"):
                for term in ("gravity_us", "inverse_dynamics_us"):
                    value = entry.get(robot, {}).get(term)
                    cells.append(f"{value:.1f}" if isinstance(value, float) else "—")
            lines.append(f"| {name} | {entry.get('version', '')} | {' | '.join(cells)} | "
                         f"{entry.get('note', '')} |")
    lines += ["", "## Targets (issue 4)", "", "| target | measured | result |", "|---|---|---|"]
    for target, measured, passed in report["targets"]:
        lines.append(f"| {target} | {measured} | {'PASS' if passed else 'FAIL'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; write ``<output>/bench.{json,md}``; print PASS/FAIL."""
    parser = argparse.ArgumentParser(description="robot_dynamics_ros benchmark (issue 4)")
    parser.add_argument("--quick", action="store_true",
                        help="short run (2 000 messages per server, fewer requests)")
    parser.add_argument("--messages", type=int, help="joint_states per server at 1 kHz")
    parser.add_argument("--executor", choices=("events", "single"), default="events",
                        help="executor of node and echo (default: %(default)s)")
    parser.add_argument("--robots", nargs="+", default=list(ROBOT_PARAMETERS),
                        choices=list(ROBOT_PARAMETERS))
    parser.add_argument("--peers", action="store_true",
                        help="install the peer libraries into .venv-bench-peers first")
    parser.add_argument("--skip", nargs="*", default=[],
                        choices=["streams", "sustained", "batch", "peers"])
    parser.add_argument("--output", type=Path, default=BENCH_DIR.parent / "out" / "bench",
                        help="results folder (default out/bench; bench/results is tracked)")
    options = parser.parse_args(argv)
    messages = options.messages or (2000 if options.quick else 10_000)
    rounds = 2 if messages >= 2000 else 1
    sustain_rates = [1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0, 8000.0]
    sizes = {1: 50, 100: 20, 10_000: 3} if options.quick else {1: 200, 100: 50, 10_000: 10}
    options.output.mkdir(parents=True, exist_ok=True)
    log_dir = Path(tempfile.mkdtemp(prefix="robot-dynamics-bench-"))
    started = time.monotonic()
    report = {"meta": {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": "bench/run_bench.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python "
                   f"{platform.python_version()}, RMW "
                   f"{os.environ.get('RMW_IMPLEMENTATION', 'default (Fast DDS)')}",
        "executor": options.executor, "messages": messages,
        "load_before": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "ros_domain_id": os.environ["ROS_DOMAIN_ID"],
    }}
    print(f"[bench] logs in {log_dir}; sleep-loop jitter...", flush=True)
    report["meta"]["sleep_lateness"] = sleep_lateness(2000 if options.quick else 5000)
    driver = Driver()
    report["streams"] = []
    try:
        if "streams" not in options.skip:
            for index, robot in enumerate(options.robots):
                print(f"[bench] {robot}: 1 kHz streams ({messages} messages per server)...",
                      flush=True)
                rates = (sustain_rates if index == 0 and "sustained" not in options.skip
                         else [])
                report["streams"].append(bench_streams(
                    driver, robot, options.executor, messages, rounds, log_dir, rates,
                    1.0 if options.quick else 2.0))
        if "batch" not in options.skip:
            print("[bench] batch forward dynamics...", flush=True)
            report["batch"] = bench_batch(driver, options.executor, sizes, log_dir)
    finally:
        driver.close()
    if "peers" not in options.skip:
        print("[bench] peers...", flush=True)
        report["peers"] = bench_peers(options.peers)
    report["targets"] = targets(report)
    report["meta"]["duration_s"] = round(time.monotonic() - started, 1)
    for robot in report["streams"]:  # keep the JSON small: the raw RTTs are summarised
        robot.pop("raw", None)
    json_path, md_path = options.output / "bench.json", options.output / "bench.md"
    json_path.write_text(json.dumps(report, indent=1, default=str) + "\n")
    md_path.write_text(markdown(report))
    print(markdown(report))
    print(f"[bench] wrote {json_path} and {md_path} in {report['meta']['duration_s']} s")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(BENCH_DIR))
    sys.exit(main())
