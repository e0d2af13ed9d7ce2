"""Entry point of the forward-dynamics worker process (``fd_worker.WORKER_BOOTSTRAP`` runs it).

First of all the worker ignores SIGINT: its lifetime is the node's (SIGTERM from the node,
the parent's death, the end of the socket). Before anything heavy is imported (rclpy,
Pinocchio: a second or more of CPU), the process asks the kernel for SIGTERM when its parent
dies (``prctl(PR_SET_PDEATHSIG)``, Linux) and lowers its priority by :data:`WORKER_NICE`, so
that even its start-up yields the CPU to the node's torque path (:func:`lower_priority`). Then
:func:`robot_dynamics_ros.ros.fd_worker.main` runs it.
"""

import ctypes
import os
import signal
import sys
import time

#: Priority increment of the worker (``os.nice``): the torque path wins a contended core.
WORKER_NICE = 10
_PR_SET_PDEATHSIG = 1
#: Writes of the autogroup's nice value before giving up (0.11 s apart).
AUTOGROUP_ATTEMPTS = 10


def die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent process dies (no-op where unsupported)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: the socket's EOF still stops the worker
        pass


def lower_priority(increment: int = WORKER_NICE) -> None:
    """``nice`` +``increment`` for this process, the same for its autogroup, ``SCHED_BATCH``.

    ``SCHED_BATCH`` (Linux) marks the worker as a CPU-bound batch job: its wake-ups do not
    preempt the node. It also replaces a real-time policy (``SCHED_FIFO``/``SCHED_RR``) that
    the worker would otherwise inherit from a node started with one (``chrt``): a batch at
    real-time priority would take a core from the torque path instead of yielding it.

    The worker runs in a session of its own (see ``WorkerSupervisor._start``). Where the
    kernel groups processes by session (``/proc/sys/kernel/sched_autogroup_enabled``, on by
    default in desktop and many server kernels), a nice value only orders the processes of
    one session: against the node's session the worker's group competed at full weight, as
    if it had no nice value at all. Its autogroup's nice (``/proc/self/autogroup``, a group
    of this process alone) is set to the same increment, so that the worker yields to every
    other process of the machine (its node's autogroup nice + the increment, so that it also
    yields to a node whose session was itself lowered). A caller without ``CAP_SYS_ADMIN`` may
    change an autogroup's nice once per 0.1 s machine-wide (the kernel answers ``EAGAIN``
    otherwise: several workers starting together); the write is tried again, up to
    :data:`AUTOGROUP_ATTEMPTS` times. Measured on the 2-core bench machine (issue 12 target 1,
    alternating rounds): the 1 kHz stream's loaded p99 3.3-3.8 ms per round with it, against
    3.8-9.6 ms with the process nice alone. Without autogroups (or not on Linux) the file is
    absent or has no effect, and the process nice value is all there is.
    """
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:  # not allowed here (a container's seccomp profile): nice still applies
            pass
    os.nice(increment)
    group_nice = min(19, autogroup_nice(os.getppid()) + increment)
    for _ in range(AUTOGROUP_ATTEMPTS):
        try:
            with open("/proc/self/autogroup", "w") as autogroup:
                autogroup.write(str(group_nice))
            return
        except BlockingIOError:  # EAGAIN: another autogroup changed in the last 0.1 s
            time.sleep(0.11)
        except OSError:  # no autogroups here: the process nice value applies machine-wide
            return
    print(f"fd_worker: its autogroup's nice value could not be set to {group_nice} "
          f"(EAGAIN {AUTOGROUP_ATTEMPTS} times): it competes with the node's session at "
          "full weight", file=sys.stderr, flush=True)


def autogroup_nice(pid: int) -> int:
    """The nice value of ``pid``'s autogroup (``/proc/<pid>/autogroup``: "/autogroup-7 nice 0").

    0 where there is none (not Linux, autogroups compiled out) or it cannot be read.
    """
    try:
        with open(f"/proc/{pid}/autogroup") as autogroup:
            return int(autogroup.read().split()[-1])
    except (OSError, ValueError, IndexError):
        return 0


def main() -> int:
    """Set up the process, then run the worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    lower_priority()
    from robot_dynamics_ros.ros.fd_worker import main as worker_main

    return worker_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
