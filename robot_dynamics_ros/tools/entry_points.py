"""The console scripts: a stop request is honoured quietly from the package's first line on.

A console script imports the module of its ``main`` before a line of it runs, and for the
nodes that is rclpy, numpy and Pinocchio: ~0.5 s on the benchmark machine. Pointed at the
nodes' modules directly, a Ctrl-C in that time printed a 15-40 line ``KeyboardInterrupt``
traceback and the process died by the signal (status -2), and a SIGTERM killed it (-15), which
``ros2 launch`` reports as a crash (``test_shutdown.py::test_a_signal_during_the_imports_*``).
These entry points import nothing heavy: they make SIGTERM raise ``KeyboardInterrupt`` like
SIGINT, import the node's module, and call its ``main``, which replaces both handlers with its
stop flag (:func:`robot_dynamics_ros.ros.spinning.run_node`) before it starts anything, so a
``KeyboardInterrupt`` that reaches this module means that nothing is running yet: exit 0, as
after a stop of the running node. The handler also remembers the request, because an
extension module's import may turn the interrupt into an exception of its own (numpy's into
``ImportError``): after a stop request any exception of the import ends the program quietly.
Once ``main`` has returned, both signals are ignored for the moment the interpreter needs to
exit (``ros2 launch`` sends SIGTERM 5 s after SIGINT, and one arriving then raised in atexit:
a traceback). A signal the parent ignored stays ignored, here and in ``run_node`` (a
bring-up script's background job, which a Ctrl-C meant for the foreground must not stop).
``robot-dynamics`` prints one line on Ctrl-C and then dies by SIGINT (status 130 in a
shell), so that a shell loop around it stops too.

The interpreter's own start-up (``site``, the rclpy wheels' re-exec, the first ~0.1 s) runs
before any code of this package; a signal that early is handled by Python. The nodes' and the
CLI's ``python -m <module>`` import their module before any of this can run: programs of the
package start them as ``python -m robot_dynamics_ros.tools.entry_points <executable> ...``,
which runs the same entry points.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys

#: Signals that stop a node.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: A stop signal arrived while this module's handler was in place.
_stop_requested = False


def _request_stop(signal_number, frame) -> None:
    global _stop_requested
    _stop_requested = True
    raise KeyboardInterrupt


def _install_stop_handler(numbers=STOP_SIGNALS) -> None:
    """Raise ``KeyboardInterrupt`` (and remember the request) on these signals.

    Only where Python's default is in force: a signal the parent ignored stays ignored. The
    interrupt can land where Python cannot raise it, in a weakref callback of importlib's
    module locks: the interpreter then printed "Exception ignored in: ... KeyboardInterrupt"
    with a traceback (CI, 3.12). :func:`_quiet_unraisable` keeps that one quiet; the request
    is remembered and honoured once the imports are done.
    """
    global _previous_unraisablehook
    for number in numbers:
        if signal.getsignal(number) in (signal.SIG_DFL, signal.default_int_handler):
            signal.signal(number, _request_stop)
    if _previous_unraisablehook is None:  # once: a second call must not chain it to itself
        _previous_unraisablehook = sys.unraisablehook
        sys.unraisablehook = _quiet_unraisable


#: The ``sys.unraisablehook`` that :func:`_quiet_unraisable` passes everything else on to,
#: while it is installed (None: not installed).
_previous_unraisablehook = None


def _quiet_unraisable(unraisable) -> None:
    """``sys.unraisablehook`` while this module's handler is in place.

    Once a stop was requested, a ``KeyboardInterrupt`` that Python could not raise (the
    handler's, in all likelihood) is not printed; everything else is passed on.
    """
    if _stop_requested and isinstance(unraisable.exc_value, KeyboardInterrupt):
        return
    (_previous_unraisablehook or sys.__unraisablehook__)(unraisable)


def _restore_unraisablehook() -> None:
    """Put back the hook :func:`_install_stop_handler` replaced (once the program is done)."""
    global _previous_unraisablehook
    if _previous_unraisablehook is not None:
        if sys.unraisablehook is _quiet_unraisable:
            sys.unraisablehook = _previous_unraisablehook
        _previous_unraisablehook = None


def _ignore_stop_signals() -> None:
    """The program has ended: the interpreter exits without a signal interrupting that."""
    for number in STOP_SIGNALS:
        signal.signal(number, signal.SIG_IGN)


def _run_node(module: str) -> int:
    """Import ``module`` and return its ``main()``; 0 when a signal stops it outside the spin.

    Whatever the interrupt became: an extension module's import can turn it into another
    exception (numpy's: ``ImportError: PyCapsule_Import could not import module
    "datetime"``, a traceback seen in CI), so a stop request decides, not the exception type.
    An import can also swallow it (a weakref callback of importlib's module locks printed
    "Exception ignored ... KeyboardInterrupt" and the node then ran, deaf to that Ctrl-C):
    the request is looked at again once the imports are done.
    """
    _install_stop_handler()
    try:
        program = importlib.import_module(module)
        if _stop_requested:  # an interrupt that the import swallowed: main never starts
            return 0
        return program.main()
    except BaseException:
        if _stop_requested:
            return 0
        raise
    finally:
        _ignore_stop_signals()
        _restore_unraisablehook()


def dynamics_node() -> int:
    """``dynamics_node``: :mod:`robot_dynamics_ros.ros.dynamics_node`."""
    return _run_node("robot_dynamics_ros.ros.dynamics_node")


def lifecycle_dynamics_node() -> int:
    """``lifecycle_dynamics_node``: :mod:`robot_dynamics_ros.ros.lifecycle_dynamics_node`."""
    return _run_node("robot_dynamics_ros.ros.lifecycle_dynamics_node")


def sim_node() -> int:
    """``sim_node``: :mod:`robot_dynamics_ros.ros.sim_node`."""
    return _run_node("robot_dynamics_ros.ros.sim_node")


def robot_dynamics() -> int:
    """``robot-dynamics``: :func:`robot_dynamics_ros.tools.cli.main`; Ctrl-C: one line, SIGINT."""
    return _run_cli("robot_dynamics_ros.tools.cli")


def _run_cli(module: str) -> int:
    """``module.main()``; after a Ctrl-C: one line, then death by SIGINT.

    Whatever the interrupt became (see :func:`_run_node`).
    """
    _install_stop_handler((signal.SIGINT,))
    status = None
    try:
        program = importlib.import_module(module)
        if not _stop_requested:  # see _run_node: an interrupt the import swallowed
            status = program.main()
    except BaseException:
        if not _stop_requested:
            raise
    finally:
        _restore_unraisablehook()  # the handler stays: a Ctrl-C after main still ends here
    if not _stop_requested:
        return status
    print("robot-dynamics: interrupted", file=sys.stderr, flush=True)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGINT)  # die by it, as Python would (the shell sees 130)
    raise KeyboardInterrupt  # not reached


def command(executable: str) -> list[str]:
    """The command line that runs the package's ``executable`` with this interpreter.

    ``python -m robot_dynamics_ros.tools.entry_points EXECUTABLE``: what the package's own
    launchers start (no console script needed on PATH); append the program's arguments.
    """
    return [sys.executable, "-m", __spec__.name, executable]


#: Executable name -> entry point (the console scripts of setup.py).
ENTRY_POINTS = {"dynamics_node": dynamics_node, "lifecycle_dynamics_node": lifecycle_dynamics_node,
                "sim_node": sim_node, "robot-dynamics": robot_dynamics}


def main() -> int:
    """``python -m robot_dynamics_ros.tools.entry_points EXECUTABLE [ARGS...]``: run it."""
    if len(sys.argv) < 2 or sys.argv[1] not in ENTRY_POINTS:
        print(f"usage: python -m {__spec__.name} {{{','.join(ENTRY_POINTS)}}} [ARGS...]",
              file=sys.stderr)
        return 2
    sys.argv[0:2] = [sys.argv[1]]  # what the executable would see: its name, its arguments
    return ENTRY_POINTS[sys.argv[0]]()


if __name__ == "__main__":
    sys.exit(main())
