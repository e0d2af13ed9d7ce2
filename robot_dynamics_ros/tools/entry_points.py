"""The console scripts: a stop request is honoured quietly from the package's first line on.

A console script imports the module of its ``main`` before a line of it runs, and for the
nodes that is rclpy, numpy and Pinocchio: ~0.5 s on the benchmark machine. Pointed at the
nodes' modules directly, a Ctrl-C in that time printed a 15-40 line ``KeyboardInterrupt``
traceback and the process died by the signal (status -2), and a SIGTERM killed it (-15), which
``ros2 launch`` reports as a crash (``test_shutdown.py::test_a_signal_during_the_imports_*``).
These entry points import nothing heavy: they make SIGTERM raise ``KeyboardInterrupt`` like
SIGINT, import the node's module, and call its ``main``, which replaces both handlers with its
stop flag (:func:`robot_dynamics_ros.ros.spinning.run_node`) before it starts anything, so a
``KeyboardInterrupt`` that reaches this module means that nothing is running yet (or any
more): exit 0, as after a stop of the running node. ``robot-dynamics`` exits 130 on Ctrl-C
with one line, like other command-line tools.

The interpreter's own start-up (``site``, the rclpy wheels' re-exec, the first ~0.1 s) runs
before any code of this package; a signal that early is handled by Python.
"""

from __future__ import annotations

import importlib
import signal
import sys

#: ``robot-dynamics``'s status after Ctrl-C (128 + SIGINT, the shell's convention).
INTERRUPTED_EXIT = 130


def _raise_interrupt(signal_number, frame) -> None:
    raise KeyboardInterrupt


def _run_node(module: str) -> int:
    """Import ``module`` and return its ``main()``; 0 when a signal stops it outside the spin."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:  # an ignored SIGTERM stays ignored
        signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        return importlib.import_module(module).main()
    except KeyboardInterrupt:
        return 0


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
    """``robot-dynamics``: :func:`robot_dynamics_ros.tools.cli.main`; 130 after Ctrl-C."""
    try:
        return importlib.import_module("robot_dynamics_ros.tools.cli").main()
    except KeyboardInterrupt:
        print("robot-dynamics: interrupted", file=sys.stderr)
        return INTERRUPTED_EXIT
