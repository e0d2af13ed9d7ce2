"""Every executable stops with status 0 on SIGINT and on SIGTERM, repeatedly, also under launch.

Each run waits until the node is on the graph (so the signal reaches the spinning node, not
the interpreter start-up), sends one signal to the process alone (as ``ros2 launch`` does) and
requires exit status 0 within :data:`STOP_BOUND`. ``SHUTDOWN_REPEATS`` (default 2) sets the
number of runs per case; ``SHUTDOWN_REPEATS=10`` is the stress run of the report.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

import pytest
import ros2_cli
import ros_test_utils

pytestmark = [pytest.mark.ros, pytest.mark.timeout(600)]

REPEATS = int(os.environ.get("SHUTDOWN_REPEATS", "2"))
STOP_BOUND = 10.0  # s from the signal to the exit (measured: < 1 s when it works)
STARTUP = 60.0
EXECUTABLES = {
    "dynamics_node": ["-p", "robot:=ur5"],
    "lifecycle_dynamics_node": ["-p", "robot:=ur5"],
    # Lockstep with no controller: the tick waits for commands and then for command_timeout.
    "sim_node": ["-p", "robot:=ur5", "-p", "lockstep:=true", "-p", "wait_for_command:=false",
                 "-p", "command_timeout:=0.5"],
}
NODE_NAMES = {"dynamics_node": "/robot_dynamics", "lifecycle_dynamics_node": "/robot_dynamics",
              "sim_node": "/robot_sim"}


@pytest.fixture
def came_up():
    """:func:`ros_test_utils.wait_until_node_is_up` (a new participant per wait)."""
    return ros_test_utils.wait_until_node_is_up


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM],
                         ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("executable", sorted(EXECUTABLES))
def test_executable_stops_on_signal(executable, signal_number, came_up, ros_env, tmp_path):
    command = [str(Path(sys.executable).parent / executable), "--ros-args",
               *EXECUTABLES[executable]]
    for run in range(REPEATS):
        log = tmp_path / f"{executable}-{run}.log"
        process = ros_test_utils.start_in_session(command, ros_env, log)
        try:
            came_up(NODE_NAMES[executable], STARTUP,
                    lambda log=log: f"{executable} did not come up:\n{log.read_text()}")
            time.sleep(0.5)  # well inside the spin loop, timers running
            sent = time.monotonic()
            process.send_signal(signal_number)  # the process alone, as ros2 launch does
            try:
                status = process.wait(timeout=STOP_BOUND)
            except subprocess.TimeoutExpired:
                pytest.fail(f"run {run}: {executable} ignored {signal_number.name} for "
                            f"{STOP_BOUND} s:\n{log.read_text()}")
            assert status == 0, f"run {run}: exit {status}\n{log.read_text()}"
            assert time.monotonic() - sent < STOP_BOUND
        finally:
            ros_test_utils.kill_process_group(process)


#: Libraries a process maps while the console script imports its module (not before: the
#: interpreter's start-up and the rclpy wheels' re-exec load neither), earliest first.
IMPORT_STAGES = ("_multiarray_umath", "libpinocchio")


def wait_until_mapped(process: subprocess.Popen, library: str, timeout: float = STARTUP) -> None:
    """Return once ``process`` has ``library`` mapped (it is importing the package by then)."""
    deadline = time.monotonic() + timeout
    maps = Path(f"/proc/{process.pid}/maps")
    while time.monotonic() < deadline and process.poll() is None:
        try:
            if library in maps.read_text():
                return
        except (FileNotFoundError, ProcessLookupError):
            break
        time.sleep(0.002)
    pytest.fail(f"{library} never mapped (exit {process.poll()})")


@pytest.mark.parametrize("stage", IMPORT_STAGES)
@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM],
                         ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("executable", sorted(EXECUTABLES))
def test_a_signal_during_the_imports_stops_the_executable_quietly(executable, signal_number,
                                                                   stage, ros_env, tmp_path):
    """Ctrl-C (or SIGTERM) while the node's libraries load: exit 0, no traceback.

    The console script imports rclpy, numpy and Pinocchio before a line of the node runs
    (~0.5 s). A Ctrl-C then printed a 15-40 line ``KeyboardInterrupt`` traceback and the
    process died by the signal (-2); a SIGTERM killed it (-15), which ``ros2 launch`` reports
    as a crash. The signal goes out as soon as ``stage`` is mapped, so it lands inside the
    imports, not in the spin loop the test above covers.
    """
    command = [str(Path(sys.executable).parent / executable), "--ros-args",
               *EXECUTABLES[executable]]
    log = tmp_path / f"{executable}.log"
    process = ros_test_utils.start_in_session(command, ros_env, log)
    try:
        wait_until_mapped(process, stage)
        process.send_signal(signal_number)
        try:
            status = process.wait(timeout=STOP_BOUND)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{executable} ignored {signal_number.name} during its imports:\n"
                        f"{log.read_text()}")
    finally:
        ros_test_utils.kill_process_group(process)
    output = log.read_text()
    assert "Traceback" not in output, output
    assert status == 0, f"exit {status}\n{output}"
    assert "[INFO]" not in output, f"the signal came after the start-up:\n{output}"


#: A module whose import turns the interrupt into another exception, as numpy's did in CI
#: (``ImportError: PyCapsule_Import could not import module "datetime"`` from a SIGTERM during
#: the import of ``_multiarray_umath``: a traceback instead of a quiet stop, 1 run in ~40).
CONVERTING_MODULE = """
import os, signal, time
try:
    os.kill(os.getpid(), signal.{signal_name})
    time.sleep(5)
except KeyboardInterrupt:
    raise ImportError('PyCapsule_Import could not import module "datetime"') from None


def main():
    return 7
"""


def run_entry_point(runner: str, module_text: str, directory: Path):
    """``entry_points.<runner>`` of a module with ``module_text``, in a fresh interpreter."""
    (directory / "signalled.py").write_text(module_text)
    script = (f"import sys; sys.path.insert(0, {str(directory)!r})\n"
              "from robot_dynamics_ros.tools import entry_points\n"
              f"sys.exit(entry_points.{runner}('signalled'))\n")
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize("runner, signal_name, status", [
    ("_run_node", "SIGTERM", 0), ("_run_node", "SIGINT", 0), ("_run_cli", "SIGINT", -2)])
def test_an_interrupt_an_import_turns_into_another_exception_still_stops_quietly(
        runner, signal_name, status, tmp_path):
    """A stop request decides, not the type of the exception it became."""
    result = run_entry_point(runner, CONVERTING_MODULE.format(signal_name=signal_name),
                             tmp_path)
    assert result.returncode == status, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    if runner == "_run_cli":
        assert result.stderr.strip() == "robot-dynamics: interrupted", result.stderr


#: A module whose import swallows the interrupt, as a weakref callback of importlib's module
#: locks did in CI ("Exception ignored in: <function _get_module_lock.<locals>.cb>": the
#: KeyboardInterrupt was printed and dropped, and lifecycle_dynamics_node then started and
#: ran, deaf to that Ctrl-C, 1 run in ~100).
SWALLOWING_MODULE = """
import os, signal, time
try:
    os.kill(os.getpid(), signal.{signal_name})
    time.sleep(5)
except KeyboardInterrupt:
    pass


def main():
    print("main ran", flush=True)
    return 7
"""


#: A module whose import gets the interrupt inside a weakref callback, where Python cannot
#: raise it (as in importlib's module locks): the interpreter printed "Exception ignored in:
#: <function on_collected ...>" with a KeyboardInterrupt traceback (CI, 3.12, 1 run in ~100).
UNRAISABLE_MODULE = """
import os, signal, weakref


class Referent:
    pass


def on_collected(reference):
    os.kill(os.getpid(), signal.{signal_name})  # the handler runs as this returns


referent = Referent()
reference = weakref.ref(referent, on_collected)
del referent


def main():
    print("main ran", flush=True)
    return 7
"""


@pytest.mark.parametrize("module", ["swallowing", "unraisable"])
@pytest.mark.parametrize("runner, signal_name, status", [
    ("_run_node", "SIGTERM", 0), ("_run_node", "SIGINT", 0), ("_run_cli", "SIGINT", -2)])
def test_an_interrupt_an_import_swallowed_still_stops_before_main(runner, signal_name, status,
                                                                   module, tmp_path):
    """The stop request is looked at once the imports are done: ``main`` never starts.

    Swallowed by an ``except`` or by the interpreter (a weakref callback): either way no
    traceback and no "Exception ignored" (that one printed before the unraisable hook).
    """
    text = {"swallowing": SWALLOWING_MODULE, "unraisable": UNRAISABLE_MODULE}[module]
    result = run_entry_point(runner, text.format(signal_name=signal_name), tmp_path)
    assert result.returncode == status, (result.returncode, result.stdout, result.stderr)
    assert "main ran" not in result.stdout, result.stdout
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, \
        result.stderr


def test_an_unraisable_error_that_is_not_a_stop_is_still_printed(tmp_path):
    """The hook keeps only the stop's interrupt quiet: a real error in a callback prints."""
    module = UNRAISABLE_MODULE.replace(
        "    os.kill(os.getpid(), signal.{signal_name})  # the handler runs as this returns\n",
        "    raise ValueError('broken')\n")
    assert "ValueError" in module
    result = run_entry_point("_run_node", module, tmp_path)
    assert result.returncode == 7, (result.returncode, result.stderr)
    assert "main ran" in result.stdout
    assert "Exception ignored" in result.stderr and "ValueError: broken" in result.stderr


def test_a_stop_swallowed_before_run_node_took_over_still_stops_the_node(ros_env):
    """A stop that ``entry_points`` took and something then swallowed: the node stops at once.

    The window is after the imports and before ``run_node`` installs its own handler.
    """
    script = ("import sys\n"
              "from robot_dynamics_ros.tools import entry_points\n"
              "entry_points._stop_requested = True  # taken, then swallowed\n"
              "from rclpy.node import Node\n"
              "from robot_dynamics_ros.ros.spinning import run_node\n"
              "sys.exit(run_node(lambda: Node('swallowed_stop')))\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            env=ros_env, timeout=20)  # it spun for good before
    assert result.returncode == 0, (result.returncode, result.stderr)


#: The two ways the package's programs start: the console script, and the module that the
#: package's own launchers (``tools/node_processes``) run with ``python -m``.
STARTS = {"console script": lambda name: [str(Path(sys.executable).parent / name)],
          "python -m": lambda name: [sys.executable, "-m",
                                     "robot_dynamics_ros.tools.entry_points", name]}


@pytest.mark.parametrize("start", sorted(STARTS))
@pytest.mark.parametrize("stage", IMPORT_STAGES)
def test_ctrl_c_stops_the_cli_with_one_line_and_dies_by_sigint(stage, start, tmp_path):
    """``robot-dynamics``: Ctrl-C in its imports or its work is one line on stderr, no traceback.

    It then dies by SIGINT (a shell sees 130), as Python does on its own: a shell loop that
    runs it for several robots stops too (an exit status of 130 would let bash go on).
    """
    # excite takes ~4 s after its imports: the signal lands in them or in the work.
    command = STARTS[start]("robot-dynamics") + ["excite", "ur5",
                                                 "-o", str(tmp_path / "excitation")]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    try:
        wait_until_mapped(process, stage)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=STOP_BOUND)
    finally:
        ros_test_utils.kill_process_group(process)
    assert "Traceback" not in err, err
    assert process.returncode == -signal.SIGINT, (process.returncode, out, err)
    assert err.strip().splitlines()[-1] == "robot-dynamics: interrupted", err


def test_the_entry_points_module_names_what_it_runs():
    process = subprocess.run([sys.executable, "-m", "robot_dynamics_ros.tools.entry_points",
                              "no_such_node"], capture_output=True, text=True, timeout=60)
    assert process.returncode == 2
    assert "dynamics_node" in process.stderr and "robot-dynamics" in process.stderr


def test_a_node_started_with_sigint_ignored_keeps_ignoring_it(came_up, ros_env, tmp_path):
    """A bring-up script's background job inherits an ignored SIGINT: a Ctrl-C is not for it.

    ``run_node`` used to install its stop handler for SIGINT whatever the parent had set, so
    the Ctrl-C that stopped the foreground tool also stopped the gravity-compensation node.
    SIGTERM still stops it with status 0.
    """
    command = [str(Path(sys.executable).parent / "dynamics_node"), "--ros-args",
               *EXECUTABLES["dynamics_node"]]
    log = tmp_path / "node.log"
    process = ros_test_utils.start_in_session(
        command, ros_env, log, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        came_up(NODE_NAMES["dynamics_node"], STARTUP,
                lambda: f"dynamics_node did not come up:\n{log.read_text()}")
        process.send_signal(signal.SIGINT)
        time.sleep(2.0)  # a stop takes < 1 s (test_executable_stops_on_signal)
        assert process.poll() is None, f"stopped on an ignored SIGINT:\n{log.read_text()}"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=STOP_BOUND) == 0, log.read_text()
    finally:
        ros_test_utils.kill_process_group(process)

LIFECYCLE_LAUNCH = """
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    return LaunchDescription([Node(package="robot_dynamics_ros",
                                   executable="lifecycle_dynamics_node",
                                   parameters=[{"robot": "ur5"}], output="screen")])
"""


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM],
                         ids=["SIGINT", "SIGTERM"])
def test_nodes_stop_under_ros2_launch(signal_number, came_up, ros_env, tmp_path):
    """demo.launch.py (sim_node + dynamics_node in lockstep) and a lifecycle node, stopped.

    SIGINT goes to ``ros2 launch`` (Ctrl-C), which forwards it to its nodes. SIGTERM goes to
    the nodes themselves (what launch escalates to after 5 s, and what a system shutdown
    sends): ``ros2 launch`` itself has no SIGTERM handler in this version and would just die.
    Either way every node must end cleanly (launch logs "process has finished cleanly") and
    launch must exit 0 (after SIGTERM it ends by itself: nothing is left to run).
    """
    import psutil

    ros2 = ros2_cli.ros2_executable(need_launch=True)
    env = ros2_cli.cli_env(ros_env, ros2)
    lifecycle_file = tmp_path / "lifecycle.launch.py"
    lifecycle_file.write_text(LIFECYCLE_LAUNCH)
    cases = [(["launch", "robot_dynamics_ros", "demo.launch.py"],
              ["/robot_sim", "/robot_dynamics"]),
             (["launch", str(lifecycle_file)], ["/robot_dynamics"])]
    for run in range(REPEATS):
        for arguments, names in cases:
            log = tmp_path / f"launch-{run}-{len(arguments)}.log"
            process = ros_test_utils.start_in_session([ros2, *arguments], env, log,
                                                      cwd=ros2_cli.REPO)
            try:
                for name in names:
                    came_up(name, STARTUP, lambda log=log, name=name:
                            f"{name} did not come up:\n{log.read_text()}")
                time.sleep(1.0)
                if signal_number == signal.SIGINT:
                    process.send_signal(signal.SIGINT)
                else:
                    children = [child for child in
                                psutil.Process(process.pid).children(recursive=True)
                                if any(Path(part).name in EXECUTABLES
                                       for part in child.cmdline())]
                    assert len(children) == len(names), children
                    for child in children:
                        child.send_signal(signal.SIGTERM)
                    # launch ends by itself once none of its processes is left
                try:
                    status = process.wait(timeout=2 * STOP_BOUND)
                except subprocess.TimeoutExpired:
                    pytest.fail(f"run {run}: ros2 launch did not stop:\n{log.read_text()}")
            finally:
                ros2_cli.stop_tree(process)
            text = log.read_text()
            assert status == 0, f"run {run}: ros2 launch exit {status}\n{text}"
            assert text.count("process has finished cleanly") == len(names), text
            assert "process has died" not in text, text
            # The next case's nodes have the same names: came_up asks a new participant each
            # time, so "up" is never read off these ones' graph entries (a rerun in make test
            # once signalled a lifecycle node still importing Pinocchio, seen up by the demo's
            # /robot_dynamics that had just ended).

FLOOD_S = 20.0  # s: the flood's length, well beyond STOP_BOUND
PROMPT_STOP = 3.0  # s from SIGTERM to the exit under the flood (< 1 s measured when it works)


@pytest.mark.saturates_machine  # a publisher thread at ~100 kHz and the node, for seconds
@pytest.mark.parametrize("flood_before_signal", [2.0, 8.0])
def test_a_node_under_a_joint_states_flood_stops_on_sigterm(came_up, ros_context, ros_env,
                                                           tmp_path, ros_namespace,
                                                           flood_before_signal):
    """joint_states faster than the node can serve them: SIGTERM still stops it at once.

    The node's loop checks its stop flag between executor slices. A slice that ran the
    EventsExecutor until a deadline (``spin_until_future_complete`` with a timeout) never
    returned while events kept coming: rclpy 7.1's event queue looks at the deadline only when
    it is empty, so under a backlog the flag was never read and the node stopped only when the
    flood did (found by review). A stop that waits its turn in that queue (a timer's event
    behind the backlog, which only grows while the node is behind) stops later the longer the
    flood has lasted (found by review): hence the two flood lengths and a bound of
    :data:`PROMPT_STOP` s. A publisher thread here sends the same 6-joint message as fast as it
    can (tens of kHz; the node serves a few kHz) for :data:`FLOOD_S` s.
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.core.dynamics import RobotDynamics
    from robot_dynamics_ros.core.model_loading import load_model

    names = list(RobotDynamics(load_model(robot="ur5")).joint_names)
    command = [str(Path(sys.executable).parent / "dynamics_node"), "--ros-args",
               "-p", "robot:=ur5", "-p", "stamp_check:=false", "-r", f"__ns:={ros_namespace}"]
    log = tmp_path / "node.log"
    process = ros_test_utils.start_in_session(command, ros_env, log)
    flooder = rclpy.create_node("joint_states_flood", context=ros_context)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    publisher = flooder.create_publisher(JointState, f"{ros_namespace}/joint_states",
                                         best_effort)
    data = serialize_message(JointState(name=names, position=[0.1] * len(names)))
    sent = [0]
    stop_flood = threading.Event()

    def flood() -> None:
        end = time.monotonic() + FLOOD_S
        while not stop_flood.is_set() and time.monotonic() < end:
            for _ in range(100):
                publisher.publish(data)
            sent[0] += 100

    thread = threading.Thread(target=flood, daemon=True)
    try:
        came_up(f"{ros_namespace}/robot_dynamics", STARTUP,
                lambda: f"dynamics_node did not come up:\n{log.read_text()}")
        thread.start()
        time.sleep(flood_before_signal)  # the backlog builds up
        assert thread.is_alive() and sent[0] > 10_000, sent[0]
        signalled = time.monotonic()
        process.send_signal(signal.SIGTERM)
        try:
            status = process.wait(timeout=STOP_BOUND)
        except subprocess.TimeoutExpired:
            pytest.fail(f"ignored SIGTERM for {STOP_BOUND} s under the flood "
                        f"({sent[0]} messages sent):\n{log.read_text()}")
        stopped_after = time.monotonic() - signalled
        assert status == 0, log.read_text()
        assert stopped_after < PROMPT_STOP, f"stopped {stopped_after:.1f} s after SIGTERM"
        assert thread.is_alive(), "the flood ended before the node stopped: nothing was shown"
    finally:
        stop_flood.set()
        thread.join(timeout=FLOOD_S)
        flooder.destroy_node()
        ros_test_utils.kill_process_group(process)


def test_the_unraisable_hook_is_installed_once_and_put_back(tmp_path):
    """Two installs do not chain the hook to itself; after the program it is Python's again."""
    (tmp_path / "plain.py").write_text("def main():\n    return 7\n")
    script = (f"import sys; sys.path.insert(0, {str(tmp_path)!r})\n"
              "from robot_dynamics_ros.tools import entry_points as e\n"
              "e._install_stop_handler(); e._install_stop_handler()\n"
              "print(sys.unraisablehook is e._quiet_unraisable,\n"
              "      e._previous_unraisablehook is sys.__unraisablehook__)\n"
              "e._restore_unraisablehook()\n"
              "status = e._run_node('plain')\n"
              "print(status, sys.unraisablehook is sys.__unraisablehook__)\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:2] == ["True True", "7 True"], result.stdout
