"""Forward dynamics served by the supervised worker process (``forward_dynamics.worker``).

Answers equal to the in-process ones are checked in ``test_raw_requests.py`` (every test
there runs with the worker too). Here: the mirror that keeps the worker's server in the node's
state (plain pytest), and with real nodes: a killed worker is restarted and reported, model
swaps, parameter changes and the lifecycle gate reach it, and it never outlives its node.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import psutil
import pytest
from rclpy.clock import ClockType
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_forward_dynamics_errors import make_request
from trajectory_msgs.msg import JointTrajectory
from urdf_factory import serial_chain

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.example_models import planar_2r_urdf
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros import fd_worker, fd_worker_process
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode
from robot_dynamics_ros.ros.lifecycle_dynamics_node import LifecycleDynamicsNode
from robot_dynamics_ros.server.dynamics_server import DynamicsServer
from robot_dynamics_ros.server.mirror import ServerMirror, ServingState, serving_state
from robot_dynamics_ros.server.settings import PARAMETERS, settings_from_values

KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: s: a worker's start (a Python with rclpy and Pinocchio) on the shared 2-core machine.
WORKER_START = 30.0
REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ the mirror (plain pytest)
def _values(**changes) -> dict:
    values = {spec.name: spec.default for spec in PARAMETERS}
    values.update(changes)
    return values


def _fd(server: DynamicsServer, q, v, tau) -> np.ndarray:
    serving = server.admit("forward_dynamics", len(q), 0.0)
    assert not isinstance(serving, tuple) and serving is not None
    return server.forward_dynamics(serving, q, v, tau, 0.0)


def test_the_mirror_serves_what_the_main_server_serves_through_every_change():
    rng = np.random.default_rng(0)
    values = _values(robot_description=planar_2r_urdf())
    main = DynamicsServer(settings_from_values(values))
    assert main.load_initial(0.0)
    mirror = ServerMirror(serving_state(main, values), now=0.0)
    q, v, tau = (rng.uniform(-1, 1, (5, 2)) for _ in range(3))
    # Same model, same settings, same ABA: the same bits.
    np.testing.assert_array_equal(_fd(mirror.server, q, v, tau), _fd(main, q, v, tau))
    # A parameter that matters for forward dynamics (gravity).
    values = {**values, "gravity": [0.0, -9.81, 0.0]}
    assert main.apply(settings_from_values(values), {"gravity"}, 0.0) is None
    assert mirror.apply(serving_state(main, values), 0.0) is None
    np.testing.assert_array_equal(_fd(mirror.server, q, v, tau), _fd(main, q, v, tau))
    # A new model named by a parameter (another URDF): the mirror gets its text.
    chain = serial_chain(np.random.default_rng(4), ("revolute",) * 3)
    values = {**values, "robot_description": chain}
    assert main.apply(settings_from_values(values), {"robot_description"}, 0.0) is None
    assert mirror.apply(serving_state(main, values), 0.0) is None
    assert mirror.server.serving.joint_names == main.serving.joint_names
    assert len(main.serving.joint_names) == 3
    q3, v3, tau3 = (rng.uniform(-1, 1, (4, 3)) for _ in range(3))
    np.testing.assert_array_equal(_fd(mirror.server, q3, v3, tau3), _fd(main, q3, v3, tau3))
    # The lifecycle gate.
    main.deactivate()
    mirror.apply(serving_state(main, values), 0.0)
    refusal = mirror.server.admit("forward_dynamics", 1, 0.0)
    assert refusal.reason == "inactive"
    # No model any more (lifecycle cleanup).
    main.release()
    mirror.apply(serving_state(main, values), 0.0)
    assert mirror.server.serving is None


def test_the_mirror_takes_a_new_robot_with_its_per_joint_arrays_as_one_change():
    """``robot: ur5`` with six ``torque_offsets`` and ``friction.viscous``, set at once.

    Valid only as a whole: each half is refused against the other half's old state. The
    mirror applied the settings, then the URDF, each refused, and kept serving panda for good
    (found by a hostile review: ur5 requests answered "unknown joint names", panda ones with
    panda accelerations).
    """
    values = _values(**{"robot": "panda", "torque_offsets": [0.0] * 8,
                        "friction.viscous": [0.1] * 8})
    main = DynamicsServer(settings_from_values(values))
    assert main.load_initial(0.0)
    mirror = ServerMirror(serving_state(main, values), now=0.0)
    values = {**values, "robot": "ur5", "torque_offsets": [0.0, 0.5, 0.0, 0.0, 0.0, 0.0],
              "friction.viscous": [0.2] * 6}
    changed = {"robot", "torque_offsets", "friction.viscous"}
    assert main.apply(settings_from_values(values), changed, 0.0) is None
    assert mirror.apply(serving_state(main, values), 0.0) is None
    assert mirror.server.serving.joint_names == main.serving.joint_names
    assert len(main.serving.joint_names) == 6
    rng = np.random.default_rng(1)
    q, v, tau = (rng.uniform(-1, 1, (3, 6)) for _ in range(3))
    np.testing.assert_array_equal(_fd(mirror.server, q, v, tau), _fd(main, q, v, tau))


def test_a_refused_state_is_tried_again_whole_with_the_next_one():
    """A state the mirror refuses (it cannot build it) leaves it as it was; the next, whole."""
    values = _values(robot_description=planar_2r_urdf())
    main = DynamicsServer(settings_from_values(values))
    assert main.load_initial(0.0)
    mirror = ServerMirror(serving_state(main, values), now=0.0)
    chain = serial_chain(np.random.default_rng(4), ("revolute",) * 3)
    bad = serving_state(main, {**values, "torque_offsets": [0.0] * 3})  # 2R URDF, 3 offsets
    assert "torque_offsets" in mirror.apply(bad, 0.0)
    assert len(mirror.server.serving.joint_names) == 2  # unchanged
    values = {**values, "robot_description": chain, "torque_offsets": [0.0, 0.1, 0.0]}
    assert main.apply(settings_from_values(values), {"robot_description", "torque_offsets"},
                      0.0) is None
    assert mirror.apply(serving_state(main, values), 0.0) is None
    assert mirror.server.serving.joint_names == main.serving.joint_names


# ------------------------------------------------------------------ real nodes
class WorkerRig(ros_test_utils.RosRig):
    """A node with its worker; the probe sends requests and collects answers by id."""

    def __init__(self, context, node):
        super().__init__(context, node, "fd_worker_probe")
        base = node.get_fully_qualified_name()
        self.responses: dict[str, JointTrajectory] = {}
        self.errors: dict[str, DiagnosticStatus] = {}
        self.requests = self.probe.create_publisher(
            JointTrajectory, f"{base}/forward_dynamics/request", KEEP_ALL)
        self.probe.create_subscription(
            JointTrajectory, f"{base}/forward_dynamics/response",
            lambda m: self.responses.__setitem__(m.header.frame_id, m), KEEP_ALL)
        self.probe.create_subscription(
            DiagnosticStatus, f"{base}/forward_dynamics/error",
            lambda m: self.errors.__setitem__(m.name, m), KEEP_ALL)
        self.base = base
        self.wait_for_worker()

    def diagnostics(self) -> dict[str, str]:
        return {kv.key: kv.value for kv in self.node.diagnostics_status().values}

    def endpoints(self) -> set[bytes]:
        """The gids of the request subscriptions and response publishers in the graph."""
        topics = (self.probe.get_subscriptions_info_by_topic(f"{self.base}/forward_dynamics/"
                                                             "request"),
                  self.probe.get_publishers_info_by_topic(f"{self.base}/forward_dynamics/"
                                                          "response"))
        return {bytes(info.endpoint_gid) for infos in topics for info in infos}

    def wait_for_worker(self, old: set[bytes] = frozenset()) -> None:
        """Until the worker runs and two endpoints that are not in ``old`` are in the graph.

        A killed worker's endpoints stay in the graph until its DDS lease runs out, so after
        a restart the new worker is recognised by endpoints that were not there before.
        """
        assert self.spin_until(lambda: (
            self.diagnostics().get("forward_dynamics_worker") == "running"
            and len(self.endpoints() - old) >= 2  # the worker's subscription and publisher
            and self.requests.get_subscription_count() >= 1),
            timeout=WORKER_START), self.diagnostics()
        self.spin_for(0.2)  # the matching on the probe's side

    def ask(self, request_id: str, names, q, v, tau, timeout: float = 10.0):
        request = make_request(names, q, v, tau)
        request.header.frame_id = request_id
        self.requests.publish(request)
        # A refusal is a response without points, then the error (a separate topic).
        assert self.spin_until(lambda: request_id in self.responses and (
            self.responses[request_id].points or request_id in self.errors), timeout=timeout)
        return self.responses[request_id], self.errors.get(request_id)


def accelerations(response) -> np.ndarray:
    return np.array([point.accelerations for point in response.points])


def worker_node(context, node_type=DynamicsNode, **parameters):
    return ros_test_utils.dynamics_node(context, node_type, forward_dynamics__worker=True,
                                        **parameters)


@pytest.fixture(scope="module")
def ur5() -> RobotDynamics:
    return RobotDynamics(load_model(robot="ur5"), (0.0, 0.0, -9.81))


def test_only_the_worker_publishes_the_answer_topics(ros_context, ros_rig):
    """With the worker, the node itself must not keep publishers on the answer topics.

    It kept idle ones on ``~/forward_dynamics/response``, ``~/forward_dynamics/error`` and
    ``~/trajectory_with_effort``: a client that waits for the answer topics' publishers
    (``ForwardDynamicsClient.server_is_ready``, ``ros2 topic info``) saw them matched before
    the worker's own publishers were, and its first request could be answered before the
    answer could reach it. Each topic must have exactly one publisher, the worker's.
    """
    rig = ros_rig(worker_node(ros_context, robot="ur5"), rig_type=WorkerRig)
    node_name = rig.node.get_name()
    for topic in ("forward_dynamics/response", "forward_dynamics/error",
                  "trajectory_with_effort"):
        assert rig.spin_until(lambda topic=topic: len(
            rig.probe.get_publishers_info_by_topic(f"{rig.base}/{topic}")) >= 1, timeout=10.0)
        publishers = [info.node_name for info in
                      rig.probe.get_publishers_info_by_topic(f"{rig.base}/{topic}")]
        assert node_name not in publishers, (topic, publishers)
        assert len(publishers) == 1, (topic, publishers)


def test_a_killed_worker_is_restarted_and_reported(ros_context, ros_rig, ur5):
    """Also: the node looks at a running worker once a second, at a starting one 10 times.

    Each look is a wake-up of the node's executor (~0.1 ms CPU, issue 12 target 2): at 10 Hz
    for a worker that runs steady they were 1 % of the 1 kHz torque path's CPU.
    """
    rig = ros_rig(worker_node(ros_context, robot="ur5"), rig_type=WorkerRig)
    supervisor = rig.node.transport._worker
    assert rig.spin_until(lambda: supervisor.poll_period == fd_worker.STEADY_POLL_PERIOD)
    # On the steady clock: with use_sim_time and no /clock a ROS-clock timer never runs.
    assert supervisor._timer.clock.clock_type == ClockType.STEADY_TIME
    rng = np.random.default_rng(1)
    q, v, tau = (rng.uniform(-1, 1, (3, ur5.dof)) for _ in range(3))
    response, error = rig.ask("before", ur5.joint_names, q, v, tau)
    assert error is None
    np.testing.assert_allclose(accelerations(response), ur5.forward_dynamics_batch(q, v, tau),
                               rtol=1e-9, atol=1e-9)
    first = rig.diagnostics()
    pid = int(first["forward_dynamics_worker_pid"])
    assert first["forward_dynamics_worker_restarts"] == "0"
    before = rig.endpoints()
    os.kill(pid, signal.SIGKILL)
    assert rig.spin_until(lambda: rig.diagnostics()["forward_dynamics_worker"] != "running")
    assert supervisor.poll_period == fd_worker.BUSY_POLL_PERIOD  # the restart is under way
    down = rig.node.diagnostics_status()
    assert down.level == DiagnosticStatus.WARN
    assert "worker not running" in down.message
    rig.wait_for_worker(before)
    after = rig.diagnostics()
    assert after["forward_dynamics_worker_restarts"] == "1"
    assert after["forward_dynamics_worker_last_exit"] == "killed by signal 9"
    assert int(after["forward_dynamics_worker_pid"]) != pid
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    again, error = rig.ask("after", ur5.joint_names, q, v, tau)
    assert error is None
    np.testing.assert_array_equal(accelerations(again), accelerations(response))
    assert "worker not running" not in rig.node.diagnostics_status().message
    assert rig.spin_until(lambda: supervisor.poll_period == fd_worker.STEADY_POLL_PERIOD)


def test_an_idle_worker_keeps_saying_it_is_alive(ros_context, ros_rig, ur5):
    """Without requests the worker's poll (``run_node``'s watchdog asks it) sends heartbeats.

    Silent for SILENT_AFTER = 3 s, the node would report "worker silent". Heartbeats come
    every HEARTBEAT_PERIOD = 1 s (the poll's period), so over 3.5 s idle the silence stays
    near 1 s (the node reads the socket when asked for its diagnostics); 2.5 s leaves room
    for a loaded CI machine.
    """
    rig = ros_rig(worker_node(ros_context, robot="ur5"), rig_type=WorkerRig)
    rng = np.random.default_rng(4)
    q, v, tau = (rng.uniform(-1, 1, (1, ur5.dof)) for _ in range(3))
    assert rig.ask("ready", ur5.joint_names, q, v, tau)[1] is None
    longest = 0.0
    deadline = time.monotonic() + 3.5
    while time.monotonic() < deadline:
        rig.spin_for(0.1)
        longest = max(longest, float(rig.diagnostics()["forward_dynamics_worker_silent_s"]))
    assert longest < 2.5, longest
    assert "worker silent" not in rig.node.diagnostics_status().message


def until_answered(rig: WorkerRig, prefix: str, names, q, v, tau, accepted,
                   timeout: float = 10.0):
    """Ask again (ids ``prefix-0``, ``prefix-1``, ...) until ``accepted(response, error)``.

    A change reaches the worker before its next request is served (or within its 1 s poll);
    a request that arrives before the change was sent is answered with the state of before,
    as in process a request is answered with the model of the moment. Returns the accepted
    (response, error).
    """
    deadline = time.monotonic() + timeout
    for attempt in range(1000):
        response, error = rig.ask(f"{prefix}-{attempt}", names, q, v, tau)
        if accepted(response, error):
            return response, error
        assert time.monotonic() < deadline, (prefix, error.message if error else response)
    raise AssertionError(prefix)


def test_model_swaps_and_parameter_changes_reach_the_worker(ros_context, ros_rig):
    rig = ros_rig(worker_node(ros_context), rig_type=WorkerRig)  # waits for robot_description
    description = rig.probe.create_publisher(String, "/robot_description", LATCHED)
    rng = np.random.default_rng(2)
    for index, urdf in enumerate((planar_2r_urdf(), serial_chain(np.random.default_rng(5),
                                                                 ("revolute",) * 3))):
        description.publish(String(data=urdf))
        core = RobotDynamics(load_model(urdf_xml=urdf), (0.0, 0.0, -9.81))
        assert rig.spin_until(lambda core=core: rig.node.serving_model is not None
                              and rig.node.serving_model.joint_names == core.joint_names)
        q, v, tau = (rng.uniform(-1, 1, (4, core.dof)) for _ in range(3))
        response, _ = until_answered(rig, f"model-{index}", core.joint_names, q, v, tau,
                                     lambda response, error: error is None)
        np.testing.assert_allclose(accelerations(response),
                                   core.forward_dynamics_batch(q, v, tau), rtol=1e-9, atol=1e-9)
    # A runtime parameter that changes forward dynamics: gravity along -y.
    result = rig.node.set_parameters([Parameter("gravity", value=[0.0, -9.81, 0.0])])
    assert result[0].successful, result[0].reason
    sideways = RobotDynamics(load_model(urdf_xml=urdf), (0.0, -9.81, 0.0))
    expected = sideways.forward_dynamics_batch(q, v, tau)
    until_answered(rig, "gravity", core.joint_names, q, v, tau, lambda response, error: (
        np.allclose(accelerations(response), expected, rtol=1e-9, atol=1e-9)))
    # The calibrated drive model (issue 14): q̈ = M⁻¹((τ − o)/s − h) in the worker too.
    offsets, scales = [0.3, -0.2, 0.1], [0.9, 1.1, 1.05]
    result = rig.node.set_parameters([Parameter("torque_offsets", value=offsets),
                                      Parameter("torque_scales", value=scales)])
    assert result[0].successful and result[1].successful
    plain = expected
    sideways.set_torque_offsets(np.array(offsets))
    sideways.set_torque_scales(np.array(scales))
    expected = sideways.forward_dynamics_batch(q, v, tau)
    assert not np.allclose(expected, plain, rtol=1e-3)  # the check below can tell them apart
    until_answered(rig, "drive", core.joint_names, q, v, tau, lambda response, error: (
        np.allclose(accelerations(response), expected, rtol=1e-9, atol=1e-9)))


def test_the_lifecycle_gate_reaches_the_worker(ros_context, ros_rig, ur5):
    node = worker_node(ros_context, LifecycleDynamicsNode, robot="ur5")
    rig = ros_rig(node, rig_type=WorkerRig)
    q = np.zeros((1, ur5.dof))
    _, error = rig.ask("unconfigured", ur5.joint_names, q, q, q)
    assert "no robot model loaded" in error.message
    assert node.trigger_configure().success and node.trigger_activate().success
    until_answered(rig, "active", ur5.joint_names, q, q, q,
                   lambda response, error: error is None)
    assert node.trigger_deactivate().success
    until_answered(rig, "inactive", ur5.joint_names, q, q, q,
                   lambda response, error: error is not None and "not active" in error.message)


def _gone(process: psutil.Process, timeout: float) -> bool:
    try:
        process.wait(timeout)
    except psutil.TimeoutExpired:
        return False
    return True


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_the_worker_never_outlives_its_node(ros_env, venv_bin, tmp_path, ros_namespace, stop):
    script = venv_bin / "dynamics_node"
    command = ([str(script)] if script.exists()
               else [sys.executable, "-m", "robot_dynamics_ros.ros.dynamics_node"])
    command += ["--ros-args", "-p", "robot:=ur5", "-p", "forward_dynamics.worker:=true",
                "-r", f"__ns:={ros_namespace}"]
    node = ros_test_utils.start_in_session(command, ros_env, tmp_path / "node.log", cwd=REPO)
    try:
        worker = ros_test_utils.worker_of(psutil.Process(node.pid), WORKER_START)
        # It runs on the node's network settings.
        environment = worker.environ()
        assert environment["ROS_DOMAIN_ID"] == ros_env["ROS_DOMAIN_ID"]
        assert environment["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        time.sleep(1.0)  # let both finish starting (a signal during start-up is another test)
        node.send_signal(stop)
        status = node.wait(15.0)
        assert _gone(worker, 10.0), (tmp_path / "node.log").read_text(errors="replace")
        if stop == signal.SIGINT:
            assert status == 0, (tmp_path / "node.log").read_text(errors="replace")
            assert "forward-dynamics worker" in (tmp_path / "node.log").read_text()
    finally:
        ros_test_utils.kill_process_group(node)


def test_the_worker_imports_what_its_node_imports(ros_env, venv_bin, tmp_path, ros_namespace):
    """A node started in a folder that holds another ``robot_dynamics_ros`` (a source tree).

    The worker was ``python -m ...``, which puts the current folder first on ``sys.path``:
    started in a checkout (``cd src/robot_dynamics_ros; ros2 run ...``) it ran the code
    there, not the node's (an installed build, maybe another version: another protocol).
    Here that folder's package would write a marker and refuse to import; the worker must
    run the node's code and answer.
    """
    decoy = tmp_path / "cwd" / "robot_dynamics_ros"
    decoy.mkdir(parents=True)
    marker = tmp_path / "decoy_imported"
    (decoy / "__init__.py").write_text(
        f"open({str(marker)!r}, 'w').close()\n"
        "raise ImportError('the decoy package of the current folder was imported')\n")
    # The bootstrap's own first import too (a hostile review: -c alone put '' first).
    (decoy.parent / "json.py").write_text(
        f"open({str(marker)!r}, 'w').close()\n"
        "raise ImportError('the decoy json.py of the current folder was imported')\n")
    script = venv_bin / "dynamics_node"
    if not script.exists():
        pytest.skip(f"console script not installed at {script} (run `make venv`)")
    command = [str(script), "--ros-args", "-p", "robot:=ur5",
               "-p", "forward_dynamics.worker:=true", "-r", f"__ns:={ros_namespace}"]
    log = tmp_path / "node.log"
    node = ros_test_utils.start_in_session(command, ros_env, log, cwd=tmp_path / "cwd")
    try:
        worker = ros_test_utils.worker_of(psutil.Process(node.pid), WORKER_START)
        # The package is the first import of the worker's interpreter, well within 5 s.
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not marker.exists():
            time.sleep(0.1)
        assert not marker.exists(), log.read_text(errors="replace")
        assert worker.is_running() and worker.status() != psutil.STATUS_ZOMBIE, \
            log.read_text(errors="replace")
        assert "stopped:" not in log.read_text(errors="replace")
    finally:
        ros_test_utils.kill_process_group(node)


@pytest.mark.parametrize("when", ["worker_starting", "running"])
def test_ctrl_c_to_the_process_group_stops_node_and_worker_quietly(
        ros_env, venv_bin, tmp_path, ros_namespace, when):
    """Ctrl-C in a terminal signals the whole foreground group: the worker gets SIGINT too.

    Its lifetime is the node's (SIGTERM, parent death, the socket's end), so it ignores SIGINT:
    no KeyboardInterrupt traceback while it is still importing (seen in CI when the group was
    signalled 0.5 s after start), and no "worker stopped; restarting" from a node that is
    itself stopping.
    """
    script = venv_bin / "dynamics_node"
    command = ([str(script)] if script.exists()
               else [sys.executable, "-m", "robot_dynamics_ros.ros.dynamics_node"])
    command += ["--ros-args", "-p", "robot:=ur5", "-p", "forward_dynamics.worker:=true",
                "-r", f"__ns:={ros_namespace}"]
    log = tmp_path / "node.log"
    node = ros_test_utils.start_in_session(command, ros_env, log, cwd=REPO)
    try:
        worker = ros_test_utils.worker_of(psutil.Process(node.pid), WORKER_START)
        if when == "running":
            time.sleep(5.0)  # its imports and model load take 1-3 s here
        os.killpg(node.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        status = node.wait(15.0)
        assert _gone(worker, 10.0)
        text = log.read_text(errors="replace")
        assert status == 0, text
        assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
        assert "restarting in" not in text, text
    finally:
        ros_test_utils.kill_process_group(node)


DEFAULT_AUTOGROUP = ("(the default autogroup)", 0)


def parse_autogroup(text: str) -> tuple[str, int]:
    """(name, nice value) from the text of ``/proc/<pid>/autogroup``: "/autogroup-7 nice 0".

    A process whose sessions never called ``setsid`` since boot (PID 1 and the children it
    starts without one: a CI runner's job) is in the kernel's default autogroup, the root
    task group, and the file is empty: it competes at nice 0.
    """
    if not text.strip():
        return DEFAULT_AUTOGROUP
    name, _, nice = text.split()
    return name, int(nice)


@pytest.mark.parametrize("text, nice", [("", 0), ("/autogroup-7 nice 5\n", 5),
                                        ("/autogroup-9 nice -3\n", -3)])
def test_a_node_in_the_default_autogroup_reads_as_nice_0(monkeypatch, tmp_path, text, nice):
    """CI runs its jobs as children of PID 1 without ``setsid``: the default autogroup.

    Its ``/proc/<pid>/autogroup`` is empty. ``test_the_worker_yields_the_cpu_to_...``
    failed in CI on that (its helper read the empty file as "no autogroups"); the worker
    itself reads it as nice 0 and sets its own group to +10, which is right: the default
    group is the root task group, where the node's threads compete at their own weights.
    """
    assert parse_autogroup(text) == (DEFAULT_AUTOGROUP if not text else (text.split()[0], nice))
    fake = tmp_path / "autogroup"
    fake.write_text(text)
    real_open = open
    monkeypatch.setattr(fd_worker_process, "open",
                        lambda path, *a, **k: real_open(fake, *a, **k), raising=False)
    assert fd_worker_process.autogroup_nice(1234) == nice


def _autogroup(pid: int) -> tuple[str, int] | None:
    """``pid``'s autogroup (name, nice value), or None where the kernel has no autogroups."""
    try:
        enabled = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
        text = Path(f"/proc/{pid}/autogroup").read_text()
    except OSError:
        return None
    return parse_autogroup(text) if enabled else None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling knobs")
def test_the_worker_yields_the_cpu_to_every_other_process(ros_context, ros_rig):
    """The worker's batch must never outrank the torque path, in its session or outside it.

    It runs in a session of its own, and with autogroups (on by default here) a process nice
    value only orders the processes of one session: the worker's +10 had no effect against
    the node's session (on the 2-core machine its batch then cost the 1 kHz stream a loaded
    p99 of up to 9.6 ms, 3.3-3.8 ms with the autogroup at +10 too). Its policy is
    SCHED_BATCH, which also drops a real-time policy inherited from a node run with ``chrt``.
    """
    rig = ros_rig(worker_node(ros_context, robot="ur5"), rig_type=WorkerRig)
    pid = int(rig.diagnostics()["forward_dynamics_worker_pid"])
    assert os.getpriority(os.PRIO_PROCESS, pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0)
                                                       + 10)
    assert os.sched_getscheduler(pid) == os.SCHED_BATCH
    worker_group, node_group = _autogroup(pid), _autogroup(os.getpid())
    if worker_group is None:
        pytest.skip("no autogroups on this kernel: the process nice value is all there is")
    assert worker_group[0] != node_group[0], "the worker has a session and autogroup of its own"
    assert worker_group[1] == min(19, node_group[1] + 10), (worker_group, node_group)


class _AutogroupFile:
    """Stands in for ``/proc/self/autogroup``: the first ``refusals`` writes get EAGAIN."""

    def __init__(self, record: dict):
        self.record = record

    def __enter__(self):
        return self

    def write(self, text: str) -> None:
        self.record["written"].append(text)

    def __exit__(self, *exc):
        if self.record["refusals"] > 0:  # the kernel answers at close (a buffered write)
            self.record["refusals"] -= 1
            raise BlockingIOError(11, "Resource temporarily unavailable")
        return False


@pytest.mark.parametrize("refusals, settled", [(3, True), (100, False)])
def test_the_autogroup_nice_is_written_again_after_eagain(monkeypatch, capfd, refusals,
                                                          settled):
    """The kernel lets an unprivileged process change an autogroup's nice once per 0.1 s.

    Several workers starting together (a launch file with several nodes, a restart) got
    EAGAIN, which was swallowed: the later ones stayed at full weight against the node's
    session (found by review). Now the write is tried again; after
    ``AUTOGROUP_ATTEMPTS`` refusals it says so on stderr. The value is the node's autogroup
    nice + 10 (here 3 + 10). No real priority of this process is changed.
    """
    record = {"written": [], "refusals": refusals, "opened": []}

    def fake_open(path, mode="r", *args, **kwargs):
        record["opened"].append((path, mode))
        return _AutogroupFile(record)

    monkeypatch.setattr(fd_worker_process, "open", fake_open, raising=False)
    monkeypatch.setattr(fd_worker_process, "autogroup_nice", lambda pid: 3)
    monkeypatch.setattr(fd_worker_process.os, "nice", lambda increment: 0)
    monkeypatch.setattr(fd_worker_process.os, "sched_setscheduler", lambda *a: None)
    monkeypatch.setattr(fd_worker_process.time, "sleep", lambda seconds: None)
    fd_worker_process.lower_priority(10)
    attempts = min(refusals + 1, fd_worker_process.AUTOGROUP_ATTEMPTS)
    assert record["written"] == ["13"] * attempts
    assert all(entry == ("/proc/self/autogroup", "w") for entry in record["opened"])
    warned = "could not be set to 13" in capfd.readouterr().err
    assert warned is not settled


def test_a_worker_that_does_not_read_never_blocks_the_node(ros_context, ros_rig, ur5):
    """Stopped worker (SIGSTOP: as a hung one, or one in a long batch that holds its GIL).

    The node sends its state after every parameter change. Each state (the URDF inside) is
    ~13 kB for the UR5; blocking sends filled the 208 kB socket after ~15 unread states and
    then froze the node's executor: no torques, no parameter answers, no diagnostics (found
    by a hostile review). Now: every change returns, joint_states keep being answered, the
    silence is reported, and once the worker reads again it serves the newest state.
    """
    rig = ros_rig(worker_node(ros_context, robot="ur5"), rig_type=WorkerRig)
    rng = np.random.default_rng(3)
    q, v, tau = (rng.uniform(-1, 1, (2, ur5.dof)) for _ in range(3))
    assert rig.ask("before", ur5.joint_names, q, v, tau)[1] is None
    pid = int(rig.diagnostics()["forward_dynamics_worker_pid"])
    gravity = rig.collect(JointState, "/robot_dynamics/gravity")
    states = rig.probe.create_publisher(JointState, "/joint_states", 10)
    os.kill(pid, signal.SIGSTOP)
    try:
        for index in range(40):  # far more than the socket holds
            value = [0.0, -9.81 * (1 + 0.01 * index), 0.0]
            result = rig.node.set_parameters([Parameter("gravity", value=value)])[0]
            assert result.successful, result.reason
            states.publish(JointState(name=list(ur5.joint_names),
                                      position=[0.1 * index] * ur5.dof))
            rig.spin_for(0.02)
        assert rig.spin_until(lambda: len(gravity) >= 30, timeout=5.0), len(gravity)
        assert rig.spin_until(lambda: float(rig.diagnostics()
                                            ["forward_dynamics_worker_silent_s"])
                              > fd_worker.SILENT_AFTER,
                              timeout=10.0)
        status = rig.node.diagnostics_status()
        assert status.level >= DiagnosticStatus.WARN and "worker silent" in status.message
    finally:
        os.kill(pid, signal.SIGCONT)
    newest = RobotDynamics(load_model(robot="ur5"), (0.0, -9.81 * 1.39, 0.0))
    expected = newest.forward_dynamics_batch(q, v, tau)
    until_answered(rig, "after", ur5.joint_names, q, v, tau, lambda response, error: (
        error is None and np.allclose(accelerations(response), expected, rtol=1e-9, atol=1e-9)))
    assert rig.spin_until(lambda: "worker silent" not in rig.node.diagnostics_status().message)


def test_a_node_that_does_not_read_never_blocks_its_worker(ros_env, tmp_path):
    """The worker's heartbeats and counts never block it: it still stops on SIGTERM.

    A node that stops reading (SIGSTOP, Ctrl-Z, a hang) let the socket fill up; the worker's
    blocking ``send`` of its next heartbeat then held it inside its poll, answering nothing,
    and a SIGTERM only set the stop flag (from a hostile review). The worker's end of the
    socket gets the smallest send buffer here (a few frames) so that this happens in
    seconds, not the ~2 minutes of the default buffer; the node side never reads.
    """
    import json
    from multiprocessing.connection import Connection
    import socket
    import subprocess

    parent, child = socket.socketpair()
    child.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1)
    topics = {"request": "/nr/fd/request", "response": "/nr/fd/response",
              "error": "/nr/fd/error", "trajectory": "/nr/trajectory",
              "trajectory_out": "/nr/trajectory_with_effort"}
    with open(tmp_path / "worker.log", "w") as log:
        worker = subprocess.Popen(
            [sys.executable, "-m", "robot_dynamics_ros.ros.fd_worker_process",
             "--fd", str(child.fileno()), "--parent", str(os.getpid()),
             "--name", "nr_fd_worker", "--namespace", "/nr", "--hardware-id", "/nr/node",
             "--topics", json.dumps(topics)],
            pass_fds=(child.fileno(),), env=ros_env, cwd=REPO, stdout=log,
            stderr=subprocess.STDOUT, start_new_session=True)
    child.close()
    connection = Connection(parent.detach())
    try:
        connection.send(("state", ServingState({"robot_description": planar_2r_urdf()},
                                               planar_2r_urdf(), True)))
        assert connection.poll(60.0) and connection.recv()[0] == "ready"
        # Not read from now on: at 2 heartbeats/s a few seconds fill the small buffer.
        time.sleep(8.0)
        assert worker.poll() is None, (tmp_path / "worker.log").read_text()
        worker.send_signal(signal.SIGTERM)
        try:
            status = worker.wait(5.0)
        except subprocess.TimeoutExpired:
            status = "still running 5 s after SIGTERM"
        assert status == 0, (status, (tmp_path / "worker.log").read_text())
    finally:
        if worker.poll() is None:
            worker.kill()
            worker.wait()
        connection.close()


def test_worker_messages_are_read_without_blocking_on_a_partial_frame():
    """The node reads the worker's socket without blocking (FrameReader).

    A frame the worker has only half written gives nothing now, instead of holding the
    node's executor until the rest arrives; the complete frames before it are returned, the
    rest of it later, in order; a closed end is EOFError. Frames are those of
    ``multiprocessing.connection`` (what the worker's ``Connection.send`` writes).
    """
    import socket

    from robot_dynamics_ros.ros.fd_worker import FrameReader, frame

    node_end, worker_end = socket.socketpair()
    try:
        reader = FrameReader(node_end.fileno())
        assert reader.read() == []  # nothing yet: returns at once
        first, second = frame(("alive", None)), frame(("stats", {"forward_dynamics_requests": 3}))
        worker_end.sendall(first + second[:5])
        started = time.monotonic()
        assert reader.read() == [("alive", None)]
        assert time.monotonic() - started < 0.5  # did not wait for the rest of the second
        assert reader.read() == []
        worker_end.sendall(second[5:])
        assert reader.read() == [("stats", {"forward_dynamics_requests": 3})]
        worker_end.close()
        with pytest.raises(EOFError):
            reader.read()
    finally:
        node_end.close()
