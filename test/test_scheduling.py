"""``realtime_priority``: every thread of the node at SCHED_FIFO, its worker not.

The threads' policies are read from the kernel (``sched_getscheduler`` on each thread id),
in separate processes: a real-time policy is never set on the test process. Where this user
may not set SCHED_FIFO (no ``CAP_SYS_NICE``, an ``rtprio`` limit of 0) those tests skip; the
refusal path is tested everywhere with the calls recorded instead of made.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import psutil
import pytest
import ros_test_utils

from robot_dynamics_ros.ros import scheduling

REPO = Path(__file__).resolve().parents[1]
PRIORITY = 7  # low: below the kernel's threaded IRQs (50) and any real-time task here


needs_fifo = pytest.mark.skipif(
    not scheduling.fifo_allowed(PRIORITY),
    reason="this user may not set SCHED_FIFO (needs CAP_SYS_NICE or an rtprio limit >= 1)")

_THREADS_SCRIPT = f"""
import json, os, subprocess, sys, threading
from robot_dynamics_ros.ros import scheduling
CHILD = [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"]
stop = threading.Event()
waiting = [threading.Thread(target=stop.wait) for _ in range(2)]
for thread in waiting:
    thread.start()
refusal = scheduling.set_fifo_priority({PRIORITY})
threads = [scheduling.describe(tid) for tid in scheduling.thread_ids()]
later = []
thread = threading.Thread(target=lambda: later.append(scheduling.describe()))
thread.start(); thread.join()
with scheduling.normal_policy():
    inside = scheduling.describe()
    child_inside = int(subprocess.run(CHILD, capture_output=True, text=True).stdout)
after = scheduling.describe()
child_outside = int(subprocess.run(CHILD, capture_output=True, text=True).stdout)
stop.set()
print(json.dumps(dict(refusal=refusal, threads=threads, later=later[0], inside=inside,
                      after=after, child_inside=child_inside, child_outside=child_outside)))
"""


@needs_fifo
def test_every_thread_takes_the_priority_and_a_child_started_aside_does_not():
    """Threads that exist get it, threads started later inherit it, a child in the block not.

    ``sched_setscheduler`` on a process id changes one thread (Linux): the middleware's
    threads, which deliver the samples, would have stayed behind with a call on the main
    thread alone.
    """
    run = subprocess.run([sys.executable, "-c", _THREADS_SCRIPT], capture_output=True,
                         text=True, cwd=REPO, timeout=60)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["refusal"] is None
    assert len(result["threads"]) >= 3  # main and the two waiting threads
    assert set(result["threads"]) == {f"SCHED_FIFO {PRIORITY}"}, result
    assert result["later"] == f"SCHED_FIFO {PRIORITY}"
    assert result["inside"] == "SCHED_OTHER"
    assert result["child_inside"] == os.SCHED_OTHER
    assert result["after"] == f"SCHED_FIFO {PRIORITY}"
    assert result["child_outside"] == os.SCHED_FIFO  # what the block is there to prevent


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO on this platform")
def test_a_refusal_is_reported_and_the_threads_already_set_are_set_back(monkeypatch):
    """EPERM on the third thread: the first is set back; a thread that ended is skipped."""
    calls = []

    def fake_setscheduler(thread, policy, parameters):
        calls.append((thread, policy, parameters.sched_priority))
        if thread == 13 and policy == os.SCHED_FIFO:
            raise PermissionError(1, "Operation not permitted")
        if thread == 12:
            raise ProcessLookupError(3, "No such process")

    monkeypatch.setattr(scheduling, "thread_ids", lambda: [11, 12, 13, 14])
    monkeypatch.setattr(scheduling.os, "sched_setscheduler", fake_setscheduler)
    monkeypatch.setattr(scheduling.os, "sched_getscheduler", lambda thread: os.SCHED_OTHER)
    monkeypatch.setattr(scheduling.os, "sched_getparam", lambda thread: os.sched_param(0))
    assert scheduling.set_fifo_priority(30) == "Operation not permitted"
    assert calls == [(11, os.SCHED_FIFO, 30), (12, os.SCHED_FIFO, 30),
                     (13, os.SCHED_FIFO, 30), (11, os.SCHED_OTHER, 0)]


@pytest.mark.parametrize("policies, expected", [
    (["SCHED_FIFO 40"] * 3, "SCHED_FIFO 40 (all 3 threads)"),
    (["SCHED_OTHER"], "SCHED_OTHER"),
    (["SCHED_FIFO 40"] + ["SCHED_OTHER"] * 17, "SCHED_OTHER: 17 threads, SCHED_FIFO 40: 1 thread"),
])
def test_the_summary_counts_every_thread(monkeypatch, policies, expected):
    """``chrt -p PID`` changes the main thread only: one policy per thread would hide that."""
    monkeypatch.setattr(scheduling, "thread_ids", lambda: list(range(len(policies))))
    monkeypatch.setattr(scheduling, "describe", lambda thread: policies[thread])
    assert scheduling.summary() == expected


def test_a_chrt_on_the_process_id_shows_as_mixed_threads():
    """The real thing: ``chrt -f -p`` on a process with threads moves its main thread alone."""
    if not scheduling.fifo_allowed(PRIORITY) or shutil.which("chrt") is None:
        pytest.skip("needs chrt and the right to SCHED_FIFO")
    script = ("import sys, threading, time\n"
              "from robot_dynamics_ros.ros import scheduling\n"
              "stop = threading.Event()\n"
              "for _ in range(2): threading.Thread(target=stop.wait).start()\n"
              "print('ready', flush=True); sys.stdin.readline()\n"
              "print(scheduling.summary(), flush=True); stop.set()\n")
    child = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert child.stdout.readline().strip() == "ready"
        subprocess.run(["chrt", "-f", "-p", str(PRIORITY), str(child.pid)], check=True)
        child.stdin.write("\n")
        child.stdin.flush()
        assert child.stdout.readline().strip() == (
            f"SCHED_OTHER: 2 threads, SCHED_FIFO {PRIORITY}: 1 thread")
    finally:
        child.kill()
        child.wait()


def test_a_rollback_that_is_refused_names_the_threads(monkeypatch):
    """A thread lowered from an inherited priority may not go back up: said, not hidden."""
    reset = getattr(os, "SCHED_RESET_ON_FORK", 0)

    def fake_setscheduler(thread, policy, parameters):
        if thread == 12 or (thread == 11 and parameters.sched_priority == 30):
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(scheduling, "thread_ids", lambda: [11, 12])
    monkeypatch.setattr(scheduling.os, "sched_setscheduler", fake_setscheduler)
    monkeypatch.setattr(scheduling.os, "sched_getscheduler", lambda thread: os.SCHED_FIFO | reset)
    monkeypatch.setattr(scheduling.os, "sched_getparam", lambda thread: os.sched_param(30))
    assert scheduling.set_fifo_priority(7) == (
        "Operation not permitted; threads 11 stay at SCHED_FIFO 7: not allowed back to their "
        "policy")


@pytest.mark.skipif(not hasattr(os, "SCHED_RESET_ON_FORK"), reason="Linux only")
def test_reset_on_fork_is_kept_and_needs_no_drop(monkeypatch):
    """``chrt -R``: children start at SCHED_OTHER anyway, and the flag cannot be cleared.

    Without CAP_SYS_NICE the kernel refuses to clear it: normal_policy used to try (found by
    review), and set_fifo_priority now asks for SCHED_FIFO with the flag kept.
    """
    flagged = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    calls = []
    monkeypatch.setattr(scheduling, "thread_ids", lambda: [21])
    monkeypatch.setattr(scheduling.os, "sched_getscheduler", lambda thread: flagged)
    monkeypatch.setattr(scheduling.os, "sched_getparam", lambda thread: os.sched_param(30))
    monkeypatch.setattr(scheduling.os, "sched_setscheduler",
                        lambda thread, policy, parameters: calls.append(
                            (thread, policy, parameters.sched_priority)))
    with scheduling.normal_policy():
        pass
    assert calls == []
    assert scheduling.describe() == "SCHED_FIFO 30"
    assert scheduling.set_fifo_priority(20) is None
    assert calls == [(21, flagged, 20)]


def _policies(process: psutil.Process) -> set[str]:
    policies = set()
    for thread in process.threads():
        try:
            policies.add(scheduling.describe(thread.id))
        except OSError:  # it ended since the listing (a probe thread, a worker's start)
            continue
    return policies


def _node_command(venv_bin: Path, namespace: str, *prefix: str) -> list[str]:
    script = venv_bin / "dynamics_node"
    command = ([str(script)] if script.exists()
               else [sys.executable, "-m", "robot_dynamics_ros.ros.dynamics_node"])
    return [*prefix, *command, "--ros-args", "-p", "robot:=ur5",
            "-p", f"realtime_priority:={PRIORITY}", "-p", "diagnostics_period:=0.2",
            "-r", f"__ns:={namespace}"]


def _reported_scheduling(context, log: Path) -> str:
    """The ``scheduling`` value of the node's /diagnostics once its worker runs."""
    import rclpy

    probe = rclpy.create_node("scheduling_probe", context=context)
    executor = ros_test_utils.executor_with(context, probe)
    statuses = ros_test_utils.collect(probe, DiagnosticArray, "/diagnostics", 10)

    def reported():
        for array in statuses:
            for status in array.status:
                values = {value.key: value.value for value in status.values}
                if (status.name.endswith(": dynamics")
                        and values.get("forward_dynamics_worker") == "running"):
                    return values["scheduling"]
        return None
    try:
        return ros_test_utils.spin_until_or_fail(
            executor, reported, 60.0, lambda: log.read_text(errors="replace"))
    finally:
        ros_test_utils.shutdown(executor, probe)


@needs_fifo
def test_the_node_runs_at_the_priority_and_its_worker_at_sched_batch(
        ros_env, venv_bin, tmp_path, ros_namespace, ros_context):
    """``dynamics_node -p realtime_priority:=7`` as users run it.

    Every thread of the node (executor and middleware) is at SCHED_FIFO 7 and
    ``/diagnostics`` says so; every thread of its forward-dynamics worker is at SCHED_BATCH
    (a batch at the node's priority would take a core from the torque path).
    """
    log = tmp_path / "node.log"
    node = ros_test_utils.start_in_session(_node_command(venv_bin, ros_namespace), ros_env,
                                           log, cwd=REPO)
    try:
        process = psutil.Process(node.pid)
        worker = ros_test_utils.worker_of(process, 30.0)
        reported = _reported_scheduling(ros_context, log)
        assert reported.startswith(f"SCHED_FIFO {PRIORITY} (all "), reported
        assert _policies(process) == {f"SCHED_FIFO {PRIORITY}"}, log.read_text()
        assert _policies(worker) == {"SCHED_BATCH"}
        text = log.read_text()
        assert f"every thread at SCHED_FIFO {PRIORITY}" in text
    finally:
        ros_test_utils.kill_process_group(node)


def _without_realtime_rights() -> list[str] | None:
    """A command prefix under which SCHED_FIFO is refused (None: none found here)."""
    if not sys.platform.startswith("linux"):
        return None
    if not scheduling.fifo_allowed():
        return []  # refused as things are
    prlimit, setpriv = shutil.which("prlimit"), shutil.which("setpriv")
    if prlimit is None or setpriv is None:
        return None
    # No rtprio allowance, and no CAP_SYS_NICE (which overrides it) after the exec.
    return [prlimit, "--rtprio=0", "--", setpriv, "--bounding-set=-sys_nice",
            "--inh-caps=-sys_nice"]


def test_a_refused_priority_is_a_warning_and_the_node_runs_on(
        ros_env, venv_bin, tmp_path, ros_namespace, ros_context):
    """Without the right to SCHED_FIFO the node says how to grant it and serves as started."""
    prefix = _without_realtime_rights()
    if prefix is None:
        pytest.skip("neither refused here nor prlimit and setpriv to take the right away")
    log = tmp_path / "node.log"
    node = ros_test_utils.start_in_session(_node_command(venv_bin, ros_namespace, *prefix),
                                           ros_env, log, cwd=REPO)
    try:
        process = psutil.Process(node.pid)
        reported = _reported_scheduling(ros_context, log)
        assert reported.startswith("SCHED_OTHER (all "), reported
        assert reported.endswith(
            f"; realtime_priority {PRIORITY} refused: Operation not permitted"), reported
        assert _policies(process) == {"SCHED_OTHER"}
        text = log.read_text()
        assert (f"realtime_priority {PRIORITY} refused (Operation not permitted): running at "
                "SCHED_OTHER") in text, text
        assert "rtprio" in text and "Traceback" not in text
    finally:
        ros_test_utils.kill_process_group(node)


_INHERITED_SCRIPT = """
from robot_dynamics_ros.ros import scheduling
print(scheduling.describe(), scheduling.fifo_allowed(), flush=True)
with scheduling.normal_policy():
    pass
print(scheduling.describe(), flush=True)
"""


def test_a_policy_inherited_without_the_right_to_it_is_kept():
    """``chrt -f 30`` by root, then the right dropped (a service manager's way to start it).

    The thread may keep SCHED_FIFO 30 but not take it again: normal_policy used to drop it
    to SCHED_OTHER around the worker's start and fail, silently, to restore it (found by
    review). fifo_allowed now answers for taking the policy, not for keeping it, and
    ``chrt -R`` (reset on fork) is read as the policy it flags. The node's own threads under
    the same prefix: :func:`test_an_inherited_policy_survives_the_worker_start`.
    """
    prefix = _without_realtime_rights()
    if not prefix or not scheduling.fifo_allowed(30) or shutil.which("chrt") is None:
        pytest.skip("needs chrt, prlimit and setpriv, and the right to SCHED_FIFO 30")
    for flags, policy in ((["-f"], "SCHED_FIFO 30"), (["-R", "-f"], "SCHED_FIFO 30")):
        run = subprocess.run(["chrt", *flags, "30", *prefix, sys.executable, "-c",
                              _INHERITED_SCRIPT], capture_output=True, text=True, cwd=REPO,
                             timeout=60)
        assert run.returncode == 0, run.stderr
        assert run.stdout.split("\n")[:2] == [f"{policy} False", policy], (flags, run.stdout)


@pytest.mark.parametrize("priority", [0, PRIORITY], ids=["as_started", "lowered"])
def test_an_inherited_policy_survives_the_worker_start(
        ros_env, venv_bin, tmp_path, ros_namespace, ros_context, priority):
    """The node under ``chrt -f 30`` without the right to SCHED_FIFO: its threads keep it.

    Before the fix the executor's thread was at SCHED_OTHER after the worker started, as
    were the threads it started later, and /diagnostics said SCHED_OTHER.
    """
    prefix = _without_realtime_rights()
    if not prefix or not scheduling.fifo_allowed(30) or shutil.which("chrt") is None:
        pytest.skip("needs chrt, prlimit and setpriv, and the right to SCHED_FIFO 30")
    command = _node_command(venv_bin, ros_namespace, "chrt", "-f", "30", *prefix)
    command[command.index(f"realtime_priority:={PRIORITY}")] = f"realtime_priority:={priority}"
    log = tmp_path / "node.log"
    node = ros_test_utils.start_in_session(command, ros_env, log, cwd=REPO)
    expected = f"SCHED_FIFO {priority or 30}"
    try:
        process = psutil.Process(node.pid)
        worker = ros_test_utils.worker_of(process, 30.0)
        reported = _reported_scheduling(ros_context, log)
        assert reported.startswith(f"{expected} (all "), reported
        assert _policies(process) == {expected}, log.read_text()
        assert _policies(worker) == {"SCHED_BATCH"}
    finally:
        ros_test_utils.kill_process_group(node)


@pytest.mark.skipif(not scheduling.fifo_allowed(50), reason="needs the right to SCHED_FIFO 50")
def test_a_priority_that_can_take_the_cpu_from_the_loop_is_warned_about(
        ros_env, venv_bin, tmp_path, ros_namespace):
    """At 50 (ros2_control's default loop priority) and with the batch in process: warnings."""
    command = _node_command(venv_bin, ros_namespace)
    command[command.index(f"realtime_priority:={PRIORITY}")] = "realtime_priority:=50"
    command += ["-p", "forward_dynamics.worker:=false", "-p", "forward_dynamics.threads:=1"]
    log = tmp_path / "node.log"
    node = ros_test_utils.start_in_session(command, ros_env, log, cwd=REPO)
    try:
        deadline = time.monotonic() + 30.0
        while "thread(s), each holding a core" not in log.read_text():
            assert node.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        text = log.read_text()
        assert "realtime_priority 50 is not below 50, ros2_control's default" in text
        assert ("a batch runs at SCHED_FIFO 50 in this process, on 1 thread(s)") in text
        assert _policies(psutil.Process(node.pid)) == {"SCHED_FIFO 50"}
    finally:
        ros_test_utils.kill_process_group(node)
