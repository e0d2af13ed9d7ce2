"""Real-time scheduling of the node's threads (``realtime_priority``); Linux only.

A ros2_control deployment runs its control loop at ``SCHED_FIFO`` (the controller manager's
``thread_priority``, 50 by default): a thread at a real-time priority runs as soon as it is
runnable, before every thread of the normal policy (``SCHED_OTHER``). A feedforward source for
that loop can ask for the same: :func:`set_fifo_priority` puts every thread of this process
(the executor's and those of the middleware, which deliver the samples) at one priority, and
the threads started later inherit it from the thread that starts them. The
forward-dynamics worker must not (a batch at that priority would take a core from the torque
path): :func:`normal_policy` drops the thread that starts it to ``SCHED_OTHER`` while it does,
and the worker then lowers itself to ``SCHED_BATCH`` (``fd_worker_process.lower_priority``).

Setting a real-time policy needs ``CAP_SYS_NICE`` or an ``rtprio`` limit at least as high as
the priority (``/etc/security/limits.conf``: ``@realtime - rtprio 99``, as ros2_control's
documentation sets up). Without either the kernel answers ``EPERM`` and the node runs on at
the policy it was started with, saying so once.
"""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import os
import threading

#: Names of the Linux scheduling policies, for logs and diagnostics.
POLICY_NAMES = {getattr(os, name): name for name in (
    "SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_FIFO", "SCHED_RR")
    if hasattr(os, name)}
_REALTIME = {getattr(os, name) for name in ("SCHED_FIFO", "SCHED_RR") if hasattr(os, name)}


def thread_ids() -> list[int]:
    """The kernel thread ids of this process (``/proc/self/task``; ``[0]`` where absent)."""
    try:
        return sorted(int(entry) for entry in os.listdir("/proc/self/task"))
    except OSError:
        return [0]  # 0 = the calling thread


def fifo_allowed() -> bool:
    """Whether this process may put a thread at ``SCHED_FIFO`` (tried on a throwaway thread).

    The probe thread takes priority 1 and ends; no other thread's policy changes.
    """
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return False
    allowed = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            allowed.append(True)
        except OSError:
            allowed.append(False)
    thread = threading.Thread(target=probe, name="fifo_probe")
    thread.start()
    thread.join()
    return allowed[0]


def set_fifo_priority(priority: int) -> str | None:
    """Every thread of this process at ``SCHED_FIFO`` ``priority`` (1-99).

    :returns: None when every thread took it, else why not (``"Operation not permitted"``,
        or that this platform has no ``SCHED_FIFO``); the threads are then as they were,
        except any taken before the refusal, which are set back to the calling thread's
        policy. A thread that ends meanwhile is skipped.
    """
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return "this platform has no SCHED_FIFO"
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    done = []
    for thread in thread_ids():
        try:
            os.sched_setscheduler(thread, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:  # the thread ended since the listing
            continue
        except OSError as error:
            for taken in done:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(taken, before[0], before[1])
            return error.strerror or str(error)
        done.append(thread)
    return None


def describe(thread: int = 0) -> str:
    """The policy and priority of ``thread`` (0: the caller), e.g. ``"SCHED_FIFO 50"``."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    policy = os.sched_getscheduler(thread)
    name = POLICY_NAMES.get(policy, str(policy))
    if policy in _REALTIME:
        return f"{name} {os.sched_getparam(thread).sched_priority}"
    return name


@contextlib.contextmanager
def normal_policy() -> Iterator[None]:
    """The calling thread at ``SCHED_OTHER`` inside the block, then as before.

    A process inherits the policy of the thread that forks it: a child started in this block
    does not start at a real-time priority. Outside a real-time policy (or where the policy
    cannot be changed) the block runs unchanged.
    """
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) not in _REALTIME:
        yield
        return
    policy, parameters = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        yield
        return
    try:
        yield
    finally:
        with contextlib.suppress(OSError):  # back up needs the same right that set it
            os.sched_setscheduler(0, policy, parameters)
