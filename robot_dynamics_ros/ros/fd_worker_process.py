"""Entry point of the forward-dynamics worker process (``python -m`` of this module).

First of all the worker ignores SIGINT: its lifetime is the node's (SIGTERM from the node,
the parent's death, the end of the socket). Before anything heavy is imported (rclpy,
Pinocchio: a second or more of CPU), the process asks the kernel for SIGTERM when its parent
dies (``prctl(PR_SET_PDEATHSIG)``, Linux) and lowers its priority by :data:`WORKER_NICE`, so
that even its start-up yields the CPU to the node's torque path. Then
:func:`robot_dynamics_ros.ros.fd_worker.main` runs it.
"""

import ctypes
import os
import signal
import sys

#: Priority increment of the worker (``os.nice``): the torque path wins a contended core.
WORKER_NICE = 10
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent process dies (no-op where unsupported)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: the socket's EOF still stops the worker
        pass


def main() -> int:
    """Set up the process, then run the worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    os.nice(WORKER_NICE)
    from robot_dynamics_ros.ros.fd_worker import main as worker_main

    return worker_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
