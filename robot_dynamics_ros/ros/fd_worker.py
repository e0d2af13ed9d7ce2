"""Forward dynamics and ``~/trajectory`` efforts in a supervised worker process (issue 12).

A batch holds the GIL for its whole compute (``docs/performance-design.md`` C3), so in the
node's process every 1000-point request stalls the 1 kHz torque path. With
``forward_dynamics.worker`` the node starts this module as a second process of the same
package (:data:`WORKER_BOOTSTRAP`: the node's ``sys.path``, then
``robot_dynamics_ros.ros.fd_worker_process``, which sets the process up before the heavy
imports and runs :func:`main`). It owns an rclpy node
(``<node>_fd_worker``, same namespace) that subscribes *raw* to the node's resolved
``~/forward_dynamics/request`` and ``~/trajectory`` and publishes ``~/forward_dynamics/response``,
``~/forward_dynamics/error`` and ``~/trajectory_with_effort`` itself, with
:mod:`~robot_dynamics_ros.ros.raw_requests`: the big messages never pass through the node's
process. Peers see the same topics as before.

The two processes talk over a socket pair (``multiprocessing.connection.Connection``: framed,
pickled tuples):

* node → worker: ``("state", ServingState)``
  (:class:`~robot_dynamics_ros.server.mirror.ServingState`: parameter values, the URDF text
  of the served model, the lifecycle gate) at start and after every change (settings, model
  swap from parameters or ``robot_description``, activate/deactivate; also checked at each
  look of the node at its worker);
  the worker's :class:`~robot_dynamics_ros.server.mirror.ServerMirror` follows it. A request
  that arrives before a change reached the worker is answered with the model of before, as
  in process a request is answered with the model of the moment.
* worker → node: ``("ready", pid)`` once subscribed; ``("stats", {...})`` (its request and
  error counts, rejections by reason) when they change, for ``/diagnostics``.

:class:`WorkerSupervisor` (in the node) starts the worker, restarts it with a backoff (0.5 s
doubling to 10 s, reset after 30 s of running) when it exits, logs each exit and reports the
worker in ``/diagnostics`` (WARN while it is down after an exit; its first start is part of
the node's). The worker never outlives the node: the node sends SIGTERM when it stops, the
worker exits when the socket closes (checked every second while idle) and it asks
the kernel for SIGTERM when the node's process dies (``prctl(PR_SET_PDEATHSIG)``; strictly, when
the thread that started it ends: the node starts it from its executor's thread). It inherits
the node's environment with ``ROS_DOMAIN_ID`` set to the node's domain, so
``ROS_AUTOMATIC_DISCOVERY_RANGE`` and the domain are the node's, and it lowers its own priority
(``nice`` +10 for the process and for its session's autogroup, ``SCHED_BATCH``:
``fd_worker_process.lower_priority``): the torque path should win when the two compete for a
core.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
import fcntl
import json
from multiprocessing.connection import Connection
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from robot_dynamics_ros.ros import raw_requests, scheduling
from robot_dynamics_ros.server.mirror import ServerMirror, ServingState

#: Restart delays after an exit: first, factor, largest (s); reset after RESET_AFTER s up.
BACKOFF_FIRST, BACKOFF_FACTOR, BACKOFF_MAX, RESET_AFTER = 0.5, 2.0, 10.0, 30.0
#: How often the node looks at its worker (exit, messages, a state still to send), s: BUSY
#: while something is under way (the worker starting, a restart due, a state not written
#: whole), STEADY while it runs (an exit is then noticed within 1 s). Each look is an executor
#: wake-up of the node (~0.1 ms CPU on the benchmark machine: at 10 Hz, 1 % of the 1 kHz
#: torque path's CPU, issue 12 target 2). Changes are sent when they are made (``push``).
BUSY_POLL_PERIOD, STEADY_POLL_PERIOD = 0.1, 1.0
#: The worker's counts the node adds to its own in its diagnostics.
COUNTED = ("forward_dynamics_requests", "forward_dynamics_errors", "answers_sent_unmatched")
#: How long the worker waits for its first state before giving up, s.
FIRST_STATE_TIMEOUT = 60.0
#: The worker says it is alive this often, s (its only timer: also its look at the node's
#: states and at its node's end); silent for longer than SILENT_AFTER s (three beats missed),
#: it is reported (WARN): busy with a long batch (which holds its GIL), stopped, or hung.
HEARTBEAT_PERIOD, SILENT_AFTER = 1.0, 3.0


#: The worker's ``python -P -c`` program: this process's ``sys.path``, then
#: ``fd_worker_process``. ``python -m`` would put the current folder first, and a node started
#: in a source checkout (``cd src/robot_dynamics_ros``) would have a worker running the code
#: there instead of its own (an installed build, perhaps of another version); ``-c`` alone
#: too, for the bootstrap's own ``import json`` (a hostile review's ``json.py``).
WORKER_PATH_VARIABLE = "ROBOT_DYNAMICS_WORKER_PATH"
WORKER_BOOTSTRAP = (
    f"import json, os, sys; sys.path[:] = json.loads(os.environ.pop({WORKER_PATH_VARIABLE!r}));"
    " from robot_dynamics_ros.ros.fd_worker_process import main; sys.exit(main())")


def frame(message) -> bytes:
    """``message`` as one frame of ``multiprocessing.connection.Connection`` (what it reads)."""
    payload = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    if len(payload) > 0x7FFFFFFF:
        return struct.pack("!i", -1) + struct.pack("!Q", len(payload)) + payload
    return struct.pack("!i", len(payload)) + payload


class StateSender:
    """Frames that never block their writer; only the newest is kept.

    Node → worker states, and worker → node counts and heartbeats. The socket is written
    without blocking (``O_NONBLOCK`` only around the write: the same
    descriptor is read blocking-free by ``Connection.poll``/``recv`` in the same thread). A
    frame that the socket did not take whole is finished first; a state that finds another
    one still waiting replaces it. So a worker that does not read (a long batch, stopped,
    hung) leaves at most one frame in flight and one waiting, and the node goes on serving;
    a node that does not read leaves its worker answering (and stoppable).
    """

    def __init__(self, fd: int):
        self._fd = fd
        self._partial = memoryview(b"")  # the rest of a frame already started
        self._waiting: bytes | None = None  # the newest frame not started yet

    def send(self, message) -> None:
        """Queue ``message`` (replacing any waiting one) and write what the socket takes.

        :raises OSError: the worker's end is closed.
        """
        self._waiting = frame(message)
        self.flush()

    @property
    def pending(self) -> bool:
        """True while some state has not been written yet."""
        return bool(self._partial) or self._waiting is not None

    def flush(self) -> None:
        """Write as much as the socket takes now. :raises OSError: the worker's end is closed."""
        flags = fcntl.fcntl(self._fd, fcntl.F_GETFL)
        fcntl.fcntl(self._fd, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        try:
            while True:
                if not self._partial:
                    if self._waiting is None:
                        return
                    self._partial, self._waiting = memoryview(self._waiting), None
                try:
                    written = os.write(self._fd, self._partial)
                except BlockingIOError:
                    return
                self._partial = self._partial[written:]
        finally:
            fcntl.fcntl(self._fd, fcntl.F_SETFL, flags)


class FrameReader:
    """Worker → node messages read without ever blocking the node's executor.

    ``Connection.recv`` blocks until a whole frame has arrived, and the worker runs at
    ``nice`` +10: on a busy machine it can be preempted in the middle of writing a frame, and
    a ``recv`` that started on its first bytes would hold the node's executor (and the 1 kHz
    torque path) until the worker runs again. This reads whatever the socket holds now
    (``O_NONBLOCK`` only around the read, as :class:`StateSender` writes) and returns the
    complete frames; a partial one waits for the next call.
    """

    def __init__(self, fd: int):
        self._fd = fd
        self._buffer = bytearray()

    def read(self) -> list:
        """The messages complete now, oldest first.

        :raises EOFError: the worker's end closed (the frames before the end were returned
            by an earlier call).
        """
        flags = fcntl.fcntl(self._fd, fcntl.F_GETFL)
        fcntl.fcntl(self._fd, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        closed = False
        try:
            while True:
                try:
                    chunk = os.read(self._fd, 1 << 16)
                except BlockingIOError:
                    break
                if not chunk:
                    closed = True
                    break
                self._buffer += chunk
        finally:
            fcntl.fcntl(self._fd, fcntl.F_SETFL, flags)
        messages = []
        buffer = self._buffer
        while len(buffer) >= 4:
            (size,) = struct.unpack_from("!i", buffer)
            start = 4
            if size == -1:
                if len(buffer) < 12:
                    break
                (size,) = struct.unpack_from("!Q", buffer, 4)
                start = 12
            if len(buffer) < start + size:
                break
            payload = bytes(buffer[start:start + size])
            del buffer[:start + size]  # a frame that does not unpickle is not read again
            messages.append(pickle.loads(payload))
        if closed and not messages:
            raise EOFError("the worker closed its end")
        return messages


class WorkerSupervisor:
    """Starts, watches and restarts the worker process of one node (lives in the node).

    :param node: the serving node (its name, namespace, domain and topic names are used).
    :param state: returns the current :class:`ServingState` (called when it may have changed).
    :param changed: returns a cheap tuple of objects; when one of them is not the same object
        as at the last send, ``state()`` may differ and is sent again.
    """

    def __init__(self, node: Node, state, changed):
        self._node, self._logger = node, node.get_logger()
        self._state, self._changed = state, changed
        self._topics = raw_requests.BatchTopics().resolved(node)
        self._process: subprocess.Popen | None = None
        self._connection: Connection | None = None
        self._sender: StateSender | None = None
        self._heard_at = 0.0  # monotonic time of the worker's last message
        self._sent_token = None
        self._started_at = 0.0
        self._restart_at: float | None = None
        self._backoff = BACKOFF_FIRST
        self.restarts = 0
        self.ready = False
        self.last_exit = ""
        self.stats: dict = {}
        #: The summed counts of the workers that exited (a new one counts from zero).
        self._previous: dict = {}
        self._closed = False
        self._timer = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._start()
        self._schedule()

    @property
    def pid(self) -> int | None:
        """The worker's process id (None while none runs)."""
        return None if self._process is None else self._process.pid

    def _start(self) -> None:
        parent, child = socket.socketpair()
        node = self._node
        environment = dict(os.environ)
        environment["ROS_DOMAIN_ID"] = str(node.context.get_domain_id())
        environment[WORKER_PATH_VARIABLE] = json.dumps(
            [entry for entry in sys.path if isinstance(entry, str)])
        # -P: not even the bootstrap's own imports (json) from the current folder.
        command = [sys.executable, "-P", "-c", WORKER_BOOTSTRAP,
                   "--fd", str(child.fileno()), "--parent", str(os.getpid()),
                   "--name", f"{node.get_name()}_fd_worker",
                   "--namespace", node.get_namespace(),
                   "--hardware-id", node.get_fully_qualified_name(),
                   "--topics", json.dumps(asdict(self._topics))]
        # A session of its own: Ctrl-C in a terminal signals the foreground process group,
        # and the worker's lifetime is the node's (SIGTERM from close(), PDEATHSIG, EOF).
        # Not at the node's real-time priority, even while it starts up (realtime_priority,
        # chrt): it lowers itself to SCHED_BATCH only once its interpreter runs.
        with scheduling.normal_policy(self._logger.warning):
            self._process = subprocess.Popen(command, env=environment,
                                             pass_fds=(child.fileno(),),
                                             start_new_session=True)
        child.close()
        self._connection = Connection(parent.detach())
        self._sender = StateSender(self._connection.fileno())
        self._reader = FrameReader(self._connection.fileno())
        self._started_at, self.ready, self.stats = time.monotonic(), False, {}
        self._heard_at = self._started_at
        self._sent_token = None
        self._send_state()
        self._logger.info(f"forward-dynamics worker started (pid {self._process.pid})")

    def _send_state(self) -> None:
        token = self._changed()
        try:
            self._sender.send(("state", self._state()))
        except OSError:  # the worker is gone; poll() notices the exit and restarts it
            return
        self._sent_token = token

    def _schedule(self) -> None:
        """(Re)create the poll timer at the period the worker's condition calls for."""
        busy = (self._process is None or not self.ready
                or (self._sender is not None and self._sender.pending))
        period = BUSY_POLL_PERIOD if busy else STEADY_POLL_PERIOD
        if self._timer is not None and self._timer.timer_period_ns == round(period * 1e9):
            return
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
        # The steady clock: with use_sim_time and /clock paused or absent, a ROS-clock
        # timer never ran, and an exited worker was never noticed nor restarted.
        self._timer = self._node.create_timer(period, self.poll, clock=self._steady)

    @property
    def poll_period(self) -> float:
        """The period of the poll timer now, s (BUSY_POLL_PERIOD or STEADY_POLL_PERIOD)."""
        return self._timer.timer_period_ns / 1e9

    def poll(self) -> None:
        """Timer: read the worker's messages, notice its exit, restart, send a new state."""
        if self._closed:
            return
        try:
            self._poll()
        finally:
            if not self._closed:
                self._schedule()

    def _poll(self) -> None:
        now = time.monotonic()
        if self._process is None:
            if self._restart_at is not None and now >= self._restart_at:
                self._restart_at = None
                self.restarts += 1
                try:
                    self._start()
                except OSError as error:  # e.g. out of processes: try again later
                    self._logger.error(f"forward-dynamics worker not started: {error}")
                    self._restart_at = now + self._backoff
                    self._backoff = min(BACKOFF_MAX, self._backoff * BACKOFF_FACTOR)
            return
        self._read()
        code = self._process.poll()
        if code is not None:
            self._exited(code, now)
            return
        if self._sender.pending:
            try:
                self._sender.flush()
            except OSError:
                pass  # gone: the next poll sees the exit
        self.push()

    def push(self) -> None:
        """Send the state now if it may have changed.

        Called right after a change, so that the worker has it before any request that is
        sent after the change.
        """
        if self._process is None or self._closed:
            return
        token = self._changed()
        if self._sent_token is None or any(
                new is not old for new, old in zip(token, self._sent_token, strict=True)):
            self._send_state()
            self._schedule()  # a state the socket did not take whole: looked at every 0.1 s

    def counts(self) -> dict:
        """The worker's counts (of every worker so far): requests, errors, rejections.

        Reads what the worker has sent first. The worker sends its counts before it
        publishes an answer, so once an answer has arrived its counts are included.
        """
        if self._connection is not None and not self._closed:
            self._read()
        total = {key: 0 for key in COUNTED}
        total["rejected"] = {}
        for stats in (self._previous, self.stats):
            for key in COUNTED:
                total[key] += int(stats.get(key, 0))
            for reason, count in stats.get("rejected", {}).items():
                total["rejected"][reason] = total["rejected"].get(reason, 0) + count
        return total

    def _read(self) -> None:
        try:
            for kind, value in self._reader.read():
                self._heard_at = time.monotonic()
                if kind == "ready":
                    self.ready = True
                elif kind == "stats":
                    self.stats = value
        except (EOFError, OSError):
            pass  # it exited; the process poll says how
        except pickle.UnpicklingError as error:  # never from our worker; never into the executor
            self._logger.error(f"forward-dynamics worker sent a frame that is not a message: "
                               f"{error}")

    def _exited(self, code: int, now: float) -> None:
        how = f"killed by signal {-code}" if code < 0 else f"exit status {code}"
        self.last_exit = how
        self._read()  # its last counts
        self._previous, self.stats = self.counts(), {}
        if now - self._started_at > RESET_AFTER:
            self._backoff = BACKOFF_FIRST
        self._restart_at = now + self._backoff
        self._logger.error(f"forward-dynamics worker (pid {self._process.pid}) stopped: {how}; "
                           f"restarting in {self._backoff:.1f} s")
        self._backoff = min(BACKOFF_MAX, self._backoff * BACKOFF_FACTOR)
        self._connection.close()
        self._process = self._connection = None
        self.ready = False

    def decorate(self, status: DiagnosticStatus) -> None:
        """Add the worker's counts and state to the node's DiagnosticStatus.

        ``forward_dynamics_requests``, ``forward_dynamics_errors``,
        ``answers_sent_unmatched`` and ``rejected.<reason>`` become the node's plus the
        worker's (the worker answers the requests).
        """
        running = self._process is not None and self.ready
        counts = self.counts()
        silent = time.monotonic() - self._heard_at if running else 0.0
        values = {kv.key: kv.value for kv in status.values}
        for key in COUNTED:
            values[key] = str(int(values.get(key, 0)) + counts[key])
        for reason, count in sorted(counts["rejected"].items()):
            key = f"rejected.{reason}"
            values[key] = str(int(values.get(key, 0)) + count)
        values.update({
            "forward_dynamics_worker": "running" if running else
            ("starting" if self._process is not None else "restarting"),
            "forward_dynamics_worker_pid": str(self.pid or ""),
            "forward_dynamics_worker_restarts": str(self.restarts),
            "forward_dynamics_worker_last_exit": self.last_exit,
            "forward_dynamics_worker_silent_s": f"{silent:.1f}"})
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        if silent > SILENT_AFTER:
            if status.level == DiagnosticStatus.OK:
                status.level = DiagnosticStatus.WARN
            status.message = (f"{status.message}; forward-dynamics worker silent for "
                              f"{silent:.1f} s (a long batch, stopped or hung)")
        if not running and (self._process is None or self.restarts):
            # down after an exit: forward dynamics is not served meanwhile (the first start
            # is part of the node's start, like waiting for the first joint_states)
            if status.level == DiagnosticStatus.OK:
                status.level = DiagnosticStatus.WARN
            status.message = f"{status.message}; forward-dynamics worker not running"

    def close(self, timeout: float = 3.0) -> None:
        """Stop the worker (socket closed and SIGTERM, then SIGKILL) and wait for it.

        SIGTERM at once: a worker that is still starting would notice the closed socket only
        once it spins, and the node's own stop must not wait for that.
        """
        if self._closed:
            return
        self._closed = True
        self._timer.cancel()
        process, connection = self._process, self._connection
        self._process = self._connection = None
        if connection is not None:
            connection.close()
        if process is None:
            return
        for stop, wait in ((signal.SIGTERM, timeout), (signal.SIGKILL, timeout)):
            try:
                process.send_signal(stop)
            except ProcessLookupError:
                return
            try:
                process.wait(wait)
                return
            except subprocess.TimeoutExpired:
                continue


# ---------------------------------------------------------------------------- the worker side
class _WorkerNode(Node):
    """The worker's node: batch topics answered by the mirror's server."""

    def __init__(self, options, connection: Connection, first: ServingState):
        super().__init__(options.name, namespace=options.namespace)
        # SIGINT stays ignored (fd_worker_process; run_node keeps an ignored signal ignored);
        # SIGTERM stops it cleanly.
        self.connection, self.parent = connection, options.parent
        self.parent_gone = False
        log = self._log
        self.mirror = ServerMirror(first, log)
        self.batch = raw_requests.BatchRequestBytes(
            self, self.mirror.server, options.hardware_id,
            topics=raw_requests.BatchTopics(**json.loads(options.topics)),
            on_receive=self.before_request, on_answered=self.send_stats)
        self._sent_stats = None
        try:
            connection.send(("ready", os.getpid()))  # the first frame: the socket is empty
        except OSError:  # the node stopped while this worker was starting
            self.parent_gone = True
        # Counts and heartbeats never block (a node that does not read, e.g. stopped, would
        # hold this worker inside a send, deaf to SIGTERM); the newest frame replaces one
        # still waiting, and every frame says "alive" (the node notes any frame it reads).
        self._sender = StateSender(connection.fileno())

    def _log(self, level: str, text: str) -> None:
        logger = self.get_logger()
        if level == "warning":
            logger.warning(text)
        elif level == "error":
            logger.error(text)
        else:
            logger.info(text)

    def poll(self) -> bool:
        """Apply new states, notice that the node is gone, say alive (with the counts).

        Called by ``run_node``'s watchdog as its ``done`` check, every HEARTBEAT_PERIOD
        (1 s): returns ``parent_gone`` (True ends the spin). It is the idle worker's only
        wake-up besides the spin's backstop; each is ~0.1 ms of CPU on the benchmark machine,
        and at 10 Hz they were a third of the node's CPU beyond the typed echo's (issue 12
        target 2). Nothing waits on this period: a state that matters to a request is read
        before the request is served (``before_request``); the node's end arrives as SIGTERM
        (its ``close``, or ``PR_SET_PDEATHSIG`` if it dies), which ends the spin at once
        (``spinning.signals_wake``), and the closed socket is seen here as a backstop. The
        counts are also sent with each answer (``on_answered``).
        """
        self.read_states()
        self.send_stats(heartbeat=True)
        self._check_parent()
        return self.parent_gone

    def _check_parent(self) -> None:
        """``parent_gone`` once this process is no longer its node's child."""
        if os.getppid() != self.parent:
            self.parent_gone = True

    def before_request(self) -> bool:
        """Apply the node's newest state; False when the node is gone (drop the request).

        A worker that outlived its node for a moment (it notices in its poll or on SIGTERM)
        must not answer for it: a client of a dead node times out, as without a worker.
        """
        self.read_states()
        self._check_parent()
        return not self.parent_gone

    def read_states(self) -> None:
        """Apply every state the node has sent.

        Also called before each request: a change the node made before the request was sent
        is then in force for it.
        """
        try:
            while self.connection.poll():
                kind, value = self.connection.recv()
                if kind == "state":
                    reason = self.mirror.apply(value)
                    if reason is not None:
                        self.get_logger().error(f"state from the node refused: {reason}")
        except (EOFError, OSError):
            self.parent_gone = True

    def send_stats(self, heartbeat: bool = False) -> None:
        """Send the counts if they changed, or always as the ``heartbeat``.

        Also called before an answer goes out, so that a peer that has the answer finds the
        counts in the node (see :meth:`WorkerSupervisor.counts`): the frame is written at
        once unless the node has stopped reading, and then the newest counts go first when
        it reads again.
        """
        stats = self.stats()
        if stats == self._sent_stats and not heartbeat:
            return
        try:
            self._sender.send(("stats", stats))
        except OSError:
            self.parent_gone = True
            return
        self._sent_stats = stats

    def stats(self) -> dict:
        """The worker's counts: requests, errors, answers sent unmatched, rejections by reason."""
        server = self.mirror.server
        requests, errors = server.forward_dynamics_counts
        return {"forward_dynamics_requests": requests, "forward_dynamics_errors": errors,
                "answers_sent_unmatched": self.batch.answers.sent_unmatched,
                "rejected": server.rejection_counts}


def main(argv: list[str] | None = None) -> int:
    """Run the worker (started by :class:`WorkerSupervisor` through ``fd_worker_process``)."""
    from robot_dynamics_ros.ros.spinning import run_node

    parser = argparse.ArgumentParser(prog="fd_worker")
    for option in ("--name", "--namespace", "--hardware-id", "--topics"):
        parser.add_argument(option, required=True)
    parser.add_argument("--fd", type=int, required=True)
    parser.add_argument("--parent", type=int, required=True)
    options = parser.parse_args(argv)
    if os.getppid() != options.parent:
        return 0  # the node died before the kernel could be asked to tell us
    connection = Connection(options.fd)
    try:
        if not connection.poll(FIRST_STATE_TIMEOUT):
            return 1
        kind, first = connection.recv()
    except (EOFError, OSError):
        return 0
    if kind != "state":
        return 1
    return run_node(lambda: _WorkerNode(options, connection, first), "events", ["fd_worker"],
                    done=_WorkerNode.poll, done_period=HEARTBEAT_PERIOD,
                    logger_name="fd_worker")
