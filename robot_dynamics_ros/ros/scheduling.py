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

from collections import Counter
from collections.abc import Callable, Iterator
import contextlib
import os
import threading

#: Names of the Linux scheduling policies, for logs and diagnostics.
POLICY_NAMES = {getattr(os, name): name for name in (
    "SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_FIFO", "SCHED_RR")
    if hasattr(os, name)}
_REALTIME = {getattr(os, name) for name in ("SCHED_FIFO", "SCHED_RR") if hasattr(os, name)}
#: The flag ``chrt -R`` adds to a policy (children start at the normal policy); not a policy.
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def thread_ids() -> list[int]:
    """The kernel thread ids of this process (``/proc/self/task``; ``[0]`` where absent)."""
    try:
        return sorted(int(entry) for entry in os.listdir("/proc/self/task"))
    except OSError:
        return [0]  # 0 = the calling thread


def fifo_allowed(priority: int = 1) -> bool:
    """Whether a thread of this process may go from the normal policy to ``SCHED_FIFO``.

    Tried at ``priority`` on a throwaway thread. The probe first drops to ``SCHED_OTHER``
    (always allowed): a process that inherited a real-time policy may keep it without the
    right to take it again, and that right is what :func:`normal_policy` and
    :func:`set_fifo_priority` need. No other thread changes.
    """
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return False
    allowed = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            allowed.append(True)
        except OSError:
            allowed.append(False)
    thread = threading.Thread(target=probe, name="fifo_probe")
    thread.start()
    thread.join()
    return allowed[0]


def set_fifo_priority(priority: int) -> str | None:
    """Every thread of this process at ``SCHED_FIFO`` ``priority`` (1-99).

    A thread's ``SCHED_RESET_ON_FORK`` flag (``chrt -R``) is kept: without ``CAP_SYS_NICE``
    the kernel refuses to clear it.

    :returns: None when every thread took it, else why not (``"Operation not permitted"``,
        or that this platform has no ``SCHED_FIFO``); the threads are then as they were: those
        taken before the refusal are set back to their own policy, and any that cannot be
        (one lowered from a higher inherited priority, without the right to raise it again)
        are named in the reason. A thread that ends meanwhile is skipped.
    """
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return "this platform has no SCHED_FIFO"
    done = []  # (thread, its policy and parameters before)
    for thread in thread_ids():
        try:
            policy, parameters = os.sched_getscheduler(thread), os.sched_getparam(thread)
            os.sched_setscheduler(thread, os.SCHED_FIFO | (policy & _RESET_ON_FORK),
                                  os.sched_param(priority))
        except ProcessLookupError:  # the thread ended since the listing
            continue
        except OSError as error:
            reason = error.strerror or str(error)
            stuck = []
            for taken, policy, parameters in done:
                try:
                    os.sched_setscheduler(taken, policy, parameters)
                except ProcessLookupError:
                    continue
                except OSError:
                    stuck.append(str(taken))
            if stuck:
                reason += (f"; threads {', '.join(stuck)} stay at SCHED_FIFO {priority}: "
                           "not allowed back to their policy")
            return reason
        done.append((thread, policy, parameters))
    return None


def describe(thread: int = 0) -> str:
    """The policy and priority of ``thread`` (0: the caller), e.g. ``"SCHED_FIFO 50"``."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    return describe_policy(os.sched_getscheduler(thread), os.sched_getparam(thread))


def describe_policy(policy: int, parameters: os.sched_param) -> str:
    """``"SCHED_FIFO 50"``, ``"SCHED_OTHER"``: a policy (its reset-on-fork flag ignored)."""
    policy &= ~_RESET_ON_FORK
    name = POLICY_NAMES.get(policy, str(policy))
    return f"{name} {parameters.sched_priority}" if policy in _REALTIME else name


def summary() -> str:
    """The policies of all threads of this process, for ``/diagnostics``.

    ``"SCHED_FIFO 40 (all 18 threads)"`` when they agree, else each policy with its count,
    most threads first (``"SCHED_OTHER: 17 threads, SCHED_FIFO 40: 1 thread"``: e.g. after
    ``chrt -p`` on the process id, which changes its main thread only).
    """
    counts: Counter[str] = Counter()
    for thread in thread_ids():
        try:
            counts[describe(thread)] += 1
        except OSError:  # the thread ended since the listing
            continue
    if len(counts) == 1:
        (policy, count), = counts.items()
        return f"{policy} (all {count} threads)" if count > 1 else policy
    return ", ".join(f"{policy}: {count} thread{'s' if count > 1 else ''}"
                     for policy, count in counts.most_common())


@contextlib.contextmanager
def normal_policy(warn: Callable[[str], object] = lambda text: None) -> Iterator[None]:
    """The calling thread at ``SCHED_OTHER`` inside the block, then as before.

    A process inherits the policy of the thread that forks it: a child started in this block
    does not start at a real-time priority. The block runs unchanged outside a real-time
    policy; with ``SCHED_RESET_ON_FORK`` set (children start at the normal policy anyway);
    and where the thread could not take its policy back afterwards: a process that
    inherited ``SCHED_FIFO`` (``chrt``, then privileges dropped) without the right to set
    it. Its thread keeps the policy; the child then starts at it (a forward-dynamics worker
    lowers itself within ~50 ms). Should the policy still not come back (the right taken
    away meanwhile), ``warn`` is called with what happened.
    """
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    if policy not in _REALTIME:  # the normal policy, or a real-time one reset on fork
        yield
        return
    parameters = os.sched_getparam(0)
    if not fifo_allowed(parameters.sched_priority):
        yield
        return
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        yield
    finally:
        try:
            os.sched_setscheduler(0, policy, parameters)
        except OSError as error:
            warn(f"this thread stays at SCHED_OTHER: its {describe_policy(policy, parameters)} "
                 f"could not be set again ({error.strerror or error})")
