"""Run a node with the executor chosen on the command line, stopping cleanly on SIGINT/SIGTERM.

Two executors, chosen by measurement (``bench/run_bench.py``, README "Performance"):

``events`` (default)
    ``rclpy.experimental.EventsExecutor``: on the benchmark machine it costs well under half the
    CPU per message of the SingleThreadedExecutor and sustains higher rates. In rclpy 7.1 it has
    traps this module works around: after rclpy's own SIGINT/SIGTERM handler shuts the context
    down, ``spin()`` neither returns nor sleeps (it busy-loops at 100 % CPU), ``shutdown`` from
    another thread deadlocks, and ``spin_until_future_complete`` without a timeout never runs a
    callback.
``single``
    ``rclpy.executors.SingleThreadedExecutor``.

Both run the same way: rclpy is initialised WITHOUT its signal handlers, SIGINT/SIGTERM only
set a flag (a Python handler, run by the main thread between two bytecodes), the main thread
spins (the EventsExecutor in one ``spin_until_future_complete`` call that the signal
ends at once, see :class:`StopRequest` and :func:`spin_events_until`; the other in
``spin_once(timeout_sec=0.1)`` slices) and checks the flag, and the executor, node and
context are torn down from that same thread, in order. With rclpy's own handlers (the former
``single`` path) the context is shut down from rclpy's signal thread at any moment: a signal
that arrived while the node was being built made the executor's construction fail
("the given context is not valid", exit 1; test/test_shutdown.py reproduced it for
lifecycle_dynamics_node and sim_node), and a shutdown racing the node's own teardown is the
likely cause of the rare ``sim_node`` under ``ros2 launch`` that ignored SIGINT and SIGTERM.
With the flag there is nothing to race: a signal during start-up lets the construction
finish, skips the loop and tears down; the stop takes at most one slice plus the teardown.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from contextlib import contextmanager
import gc
import os
import re
import signal
import sys
import threading
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

#: Executor names accepted by :func:`run_node` (the first is the default).
EXECUTORS = ("events", "single")
#: The ``single`` executor's ``spin_once`` slice (s), and how often ``run_node`` asks ``done``.
SPIN_SLICE = 0.1
#: Longest time (s) one ``spin_until_future_complete`` call of :func:`spin_events_until` lasts
#: when nothing completes it: a backstop only. Each return from the C++ spin and re-entry is
#: an executor wake-up (~0.1 ms CPU of an idle process here); at SPIN_SLICE these were a
#: third of an idle worker's wake-ups.
SPIN_BACKSTOP = 1.0


class StartupError(RuntimeError):
    """The node cannot start with its parameters; the message names the parameter and why."""


#: Always "cannot start" (exit 1, one FATAL line): ours, and rclpy's refusal of a start-up
#: parameter override (out of range, wrong type) while the node declares it.
#: rcl's refusal of the command line's ROS arguments: a params file that cannot be opened or
#: parsed, a malformed ``-p`` or ``-r`` (raised by ``rclpy.init`` and ``remove_ros_args``).
InvalidRosArguments = rclpy_implementation.RCLInvalidROSArgsError
STARTUP_ERRORS = (StartupError, ParameterException, InvalidRosArguments)


def cannot_start(logger_name: str, error: BaseException) -> int:
    """Log why the program cannot start as one FATAL line; return its exit status, 1.

    rcl's texts end in the C source locations that raised them (``, at /project/src/...:271``):
    they are left out, the reason stays (``Couldn't parse params file: '--params-file x.yaml'.
    Error: Error opening YAML file``). An integer given for a double parameter (``-p
    payload.mass:=5``, a YAML ``mass: 5``) gets the fix appended.
    """
    reason = " ".join(str(error).split())
    if isinstance(error, InvalidRosArguments):
        reason = re.sub(r", at \S+:\d+", "", reason)
    if re.search(r"'INTEGER', expecting type 'DOUBLE'|'INTEGER_ARRAY', expecting type "
                 r"'DOUBLE_ARRAY'", reason):
        reason += ("; write it with a decimal point (5.0, [1.0, 2.0]): ROS 2 parameters do not "
                   "turn integers into doubles")
    rclpy.logging.get_logger(logger_name).fatal(f"cannot start: {reason}")
    return 1


def run_node(make_node: Callable[[], Node], executor: str = "events",
             args: list[str] | None = None, *,
             done: Callable[[Node], bool] | None = None, done_period: float = SPIN_SLICE,
             linger: float = 0.0,
             setup_errors: tuple[type[BaseException], ...] = (),
             logger_name: str = "robot_dynamics_ros") -> int:
    """Initialise rclpy, build the node with ``make_node()`` and spin until SIGINT/SIGTERM.

    :param make_node: builds the node (called after ``rclpy.init``).
    :param executor: ``"events"`` or ``"single"``, see the module docstring.
    :param args: command-line arguments for ``rclpy.init`` (None = ``sys.argv``).
    :param done: also stop once ``done(node)`` is True (e.g. a finalized lifecycle node).
    :param done_period: how often ``done`` is asked, s (a steady-clock timer of the node).
    :param linger: after ``done``, keep spinning this long (s) so that replies still go out.
    :param setup_errors: exceptions of ``make_node`` that mean "cannot start" (besides
        :data:`STARTUP_ERRORS`): one FATAL line with the message, and the exit status is 1.
    :param logger_name: the logger of that line (the executable's name).
    :return: the process exit status: 0 after a signal, an external shutdown or ``done``.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    stop = StopRequest()
    if executor == "events":
        from rclpy.experimental import EventsExecutor as spinner_type
    else:
        spinner_type = SingleThreadedExecutor
    # A signal the parent ignores stays ignored: a bring-up script's background job (the
    # shell ignores SIGINT there) must not stop on a Ctrl-C meant for the foreground.
    previous = {number: signal.signal(number, lambda *_: stop.set())
                for number in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(number) is not signal.SIG_IGN}
    if stop_taken_before():
        stop.set()
    node = spinner = None
    initialised = False  # a failed init must not shut down a context it did not make
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        initialised = True
        node = make_node()
        spinner = spinner_type()
        spinner.add_node(node)
        freeze_startup_heap()

        def should_stop() -> bool:
            return stop.is_set() or not rclpy.ok() or (done is not None and done(node))

        if executor == "events":
            with signals_wake(stop, tuple(previous)):
                spin_events_until(spinner, node, stop,
                                  None if done is None else (lambda: done(node)), done_period)
        else:
            while not should_stop():
                spinner.spin_once(timeout_sec=SPIN_SLICE)
        deadline = time.monotonic() + linger
        while not stop.is_set() and rclpy.ok() and time.monotonic() < deadline:
            spinner.spin_once(timeout_sec=0.05)
    except (*STARTUP_ERRORS, *setup_errors) as error:
        return cannot_start(logger_name, error)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if spinner is not None and node is not None:
            spinner.remove_node(node)
        if node is not None:
            node.destroy_node()
        if spinner is not None:
            spinner.shutdown()
        if initialised:
            rclpy.try_shutdown()
        for number, handler in previous.items():
            signal.signal(number, handler)
    return 0


@contextmanager
def signals_wake(stop: StopRequest, numbers: tuple[int, ...]):
    """While the block runs, ``numbers`` (SIGINT, SIGTERM) set ``stop`` from a thread at once.

    A Python signal handler runs only when the main thread runs Python, and inside
    ``spin_until_future_complete`` the EventsExecutor's main thread waits in C++ (the GIL
    released) until a callback comes: with no timer to run (the idle worker's is 1 s), a
    SIGTERM waited up to SPIN_BACKSTOP (0.1-0.8 s measured by a hostile review, 0.01-0.09 s
    with the former 10 Hz poll). ``signal.set_wakeup_fd`` makes the C-level handler write
    the signal's number to a pipe, where a thread that blocks on it (no CPU while it waits)
    sets ``stop``; ``stop.set`` ends the spin from any thread. Only in the main thread (the
    wake-up fd is the process's), and the previous one is put back.
    """
    if threading.current_thread() is not threading.main_thread() or not numbers:
        yield
        return
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    previous = signal.set_wakeup_fd(write_end)

    def wait_for_signals() -> None:
        while True:
            try:
                data = os.read(read_end, 64)
            except OSError:
                return
            if not data:
                return  # the write end closed: the block ended
            if any(number in numbers for number in data):
                stop.set()

    thread = threading.Thread(target=wait_for_signals, name="signals_wake", daemon=True)
    thread.start()
    try:
        yield
    finally:
        signal.set_wakeup_fd(previous)
        os.close(write_end)
        thread.join(1.0)
        os.close(read_end)


@contextmanager
def destroyed_on_error(node: Node, release: Callable[[], None] | None = None):
    """Destroy ``node`` (rclpy's ``Node.destroy_node``) if the block raises, then re-raise.

    For the set-up in a node's ``__init__`` after ``super().__init__``: the rcl node exists
    from there on, and a constructor that raises leaves it on the graph for as long as
    anything references it (the exception's traceback): a peer sees the node's name up
    while no such node runs. rclpy's own ``destroy_node``, not the class's (which may need
    what the set-up did not make); ``release()`` first, for what the set-up did make (a
    worker process).
    """
    try:
        yield
    except BaseException:
        if release is not None:
            release()
        Node.destroy_node(node)
        raise


def stop_taken_before() -> bool:
    """Whether the console script's handler took a stop signal before :func:`run_node`'s.

    ``tools.entry_points`` raises ``KeyboardInterrupt`` on a stop signal until this module's
    handler replaces its own; something may swallow that interrupt (a weakref callback
    drops it, and ``entry_points`` keeps Python from printing it), and the request would be
    lost. It is remembered there, and honoured here. False when the program did not start
    through it.
    """
    entry_points = sys.modules.get("robot_dynamics_ros.tools.entry_points")
    return bool(getattr(entry_points, "_stop_requested", False))


class StopRequest:
    """The stop flag, and the future that ends an EventsExecutor's spin: a signal sets both.

    The SIGINT/SIGTERM handler runs in the main thread between two bytecodes of whatever runs
    there, usually a callback inside the executor's spin. It marks the request and calls the
    done callbacks that ``spin_until_future_complete`` registered (rclpy's: stop the event
    queue), so the spin ends after the callback that was running, however long the queue of
    events behind it is (a node that has fallen behind a stream: the queue only grows).
    Neither ``threading.Event`` nor rclpy's ``Future`` may be used from such a handler: both
    take a non-reentrant lock, which the interrupted code (the same thread) may hold.
    :meth:`set` calls every registered callback each time (stopping a stopped queue is
    harmless), so that the watchdog of :func:`spin_events_until` also covers a callback that
    was registered while a handler ran.
    """

    def __init__(self):
        self._requested = False
        self._callbacks: list = []

    def set(self) -> None:
        """Request the stop; end the spin that waits on this request (idempotent)."""
        self._requested = True
        for callback in tuple(self._callbacks):
            callback(self)

    def is_set(self) -> bool:
        """Whether a stop was requested."""
        return self._requested

    # What spin_until_future_complete uses of a future:
    def done(self) -> bool:
        """Like a future's: the request is its result."""
        return self._requested

    def add_done_callback(self, callback) -> None:
        """Call ``callback(self)`` on :meth:`set`, or now if it was set already."""
        self._callbacks.append(callback)
        if self._requested:
            callback(self)

    def remove_done_callback(self, callback) -> bool:
        """Forget ``callback``; False if it was not registered."""
        try:
            self._callbacks.remove(callback)
        except ValueError:
            return False
        return True


def spin_events_until(spinner, node: Node, stop: StopRequest,
                      done: Callable[[], bool] | None = None,
                      done_period: float = SPIN_SLICE) -> None:
    """Spin an EventsExecutor in one call until ``stop`` is set (or ``done()`` holds).

    ``spin_once`` slices returned to Python after every event: at 1 kHz joint_states that loop
    (its checks, the C++ spin's set-up and tear-down) cost ~7 us of the process per message
    (A/B, issue 12). Here ``spin_until_future_complete(stop)`` runs every event in C++. A
    signal ends it at once (:class:`StopRequest`), and so does a shutdown of the node's
    context from anywhere (``Context.on_shutdown`` sets ``stop``): neither is polled. Only
    ``done`` (e.g. the worker's "my node is gone") is asked, by a steady-clock timer of the
    node every ``done_period`` s, independent of sim time; without ``done`` there is no timer.
    Each timer expiry is an executor wake-up, ~0.1 ms CPU of the process on the benchmark
    machine: the 10 Hz poll of the stop reasons was ~1 % of the 1 kHz torque path's CPU, in
    every process (issue 12). The call's own timeout, SPIN_BACKSTOP, only bounds a stop that
    was missed: rclpy 7.1's event queue looks at the deadline only when it is empty
    (``test_shutdown::test_a_node_under_a_joint_states_flood_stops_on_sigterm``). Once
    ``stop`` is set the loop ends, whatever ``done()`` says later; it also ends, with ``stop``
    set, when the context is shut down.
    """
    def check() -> None:
        if done():
            stop.set()

    # A bound method: the context keeps a weak reference (dropped with ``stop``). A context
    # shut down already calls it at once.
    node.context.on_shutdown(stop.set)
    watchdog = None if done is None else node.create_timer(
        done_period, check, clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        while not stop.is_set() and node.context.ok() and not (done is not None and done()):
            spinner.spin_until_future_complete(stop, timeout_sec=SPIN_BACKSTOP)
    except ExternalShutdownException:  # the shutdown came during a spin: a stop like any
        stop.set()
    finally:
        if watchdog is not None:
            node.destroy_timer(watchdog)


def freeze_startup_heap() -> int:
    """Move every object alive now out of the garbage collector's reach; return their number.

    The start-up heap (rclpy, Pinocchio, numpy, the model: ~45 000 tracked objects for the
    Panda node) never becomes garbage, but a full (generation 2) collection traverses all of
    it, and it runs at an unpredictable moment on the message path: ~70 ms per collection on
    the 2-core benchmark machine (``bench/gc_pause.py``), against ~0.01 ms after the freeze
    (only objects made later are traversed). Called once the node is built. Objects made by
    a later model swap stay collectable: the only cost is that their collection is not free.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def main_with_executor(make_node: Callable[[], Node], prog: str, args: list[str] | None = None,
                       default: str = EXECUTORS[0], **options) -> int:
    """A console script's ``main``: ``--executor`` (before ``--ros-args``), then :func:`run_node`.

    :param prog: the executable's name, for ``--help``.
    :param default: the executor used without ``--executor``.
    :param options: passed on to :func:`run_node` (``done``, ``linger``, ``setup_errors``).
    """
    try:
        argv = remove_ros_args(sys.argv if args is None else args)[1:]
    except InvalidRosArguments as error:  # e.g. --params-file of a file that is not there
        return cannot_start(prog, error)
    parser = argparse.ArgumentParser(
        prog=prog, usage=f"%(prog)s [--executor {{{','.join(EXECUTORS)}}}] "
        "[--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r FROM:=TO] ...]",
        epilog="ROS arguments come after --ros-args, as for any ROS 2 node: e.g. "
        f"{prog} --ros-args -p robot:=panda, or --params-file FILE. The parameters and "
        "topics are listed in the docs/ of robot_dynamics_ros (parameters.md, interface.md, "
        "simulator.md).")
    parser.add_argument("--executor", choices=EXECUTORS, default=default,
                        help="rclpy executor (default: %(default)s)")
    chosen = parser.parse_args(argv).executor
    return run_node(make_node, chosen, args, logger_name=prog, **options)
