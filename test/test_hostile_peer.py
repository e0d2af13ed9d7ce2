"""A hostile peer on the graph while a good 200 Hz Panda stream runs (issue 11, "Done when").

The node runs as users run it (the ``dynamics_node`` console script, ``--ros-args
--params-file config/panda.yaml``; only ``forward_dynamics.max_points`` is lowered to 100 so
that "too many points" costs a 101-point request: a request is deserialized in full before it
is refused, and 1001 points already hold the single-threaded executor for ~85 ms here, more
than the 50 ms joint_states queue; cheap refusal of oversized input is issue 11 item 7).
This process publishes the good stream (every message a new random
``q`` inside the URDF limits, stamped with this process's ROS clock: same machine, so the node's
clock agrees) and, from a second node, a mix of everything a careless or hostile peer sends.

``qos.depth`` is raised to 100 (500 ms at 200 Hz): this machine runs several test suites on
two cores and the node was seen descheduled for up to 140 ms, which overflows the default
depth-10 queue (50 ms) through no fault of the node, and for ~0.4 s (25 good messages lost in
a row beyond a depth of 50, twice) while ``test_ros2_cli`` started its ``ros2`` processes on
the other xdist worker; on a robot the node has its core.

Asserted: the node is alive; at least 99 % of the good messages are answered (best effort on
loopback loses nothing in transit, so a loss means the node refused good data or was busy for
longer than its queue lasts; 1 % of 1600 = 16 messages is one such 80 ms hiccup); every answer to a
good message equals the core's ``g(q)`` of that message to 1e-9 N·m (same RNEA on the same doubles,
float64 fields round-trip exactly); every torque published is finite and within the effort limits;
the node's resident memory grows by less than 50 MB (the node's own tables are bounded: 64 cached
name tuples, 10 000 warned names, a 2048-sample latency ring; 50 MB is far below what an unbounded
queue of 1600 messages or models would take, and far above allocator noise); each fault is counted
in ``/diagnostics`` under its reason, and the level is WARN while this robot's joint_states are
refused for their stamp.
"""

from __future__ import annotations

import math
from pathlib import Path
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
import numpy as np
import psutil
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from urdf_factory import inertial_xml, joint_xml, link_xml, robot_xml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
RATE_HZ = 200.0
STREAM_S = 8.0  # s of good stream
EXACT = 1e-9  # N·m
ANSWERED = 0.99
RSS_GROWTH = 50e6  # bytes
HOUR_NS = 3600 * 10**9
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


def node_rss(pid: int) -> int:
    """Largest RSS (bytes) of the process and its children (the venv bootstrap re-execs)."""
    process = psutil.Process(pid)
    return max(each.memory_info().rss for each in [process, *process.children(recursive=True)])


def negative_mass_urdf() -> str:
    return robot_xml("bad", [link_xml("base"), link_xml("arm", inertial_xml(-1.0)),
                             joint_xml("j1", "revolute", "base", "arm")])


def double_parameter(name: str, value) -> Parameter:
    if isinstance(value, str):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                         string_value=value))
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                     double_value=float(value)))


def joint_state(names, positions, stamp=None, velocity=()) -> JointState:
    message = JointState(name=list(names), position=[float(x) for x in positions],
                         velocity=[float(x) for x in velocity])
    if stamp is not None:
        message.header.stamp = stamp
    return message


def trajectory(names, rows, fields=("positions",), frame_id="") -> JointTrajectory:
    message = JointTrajectory(joint_names=list(names))
    message.header.frame_id = frame_id
    for row in rows:
        point = JointTrajectoryPoint()
        for field in fields:
            setattr(point, field, [float(x) for x in row])
        message.points.append(point)
    return message


class HostilePeer:
    """Everything a careless or hostile peer sends, one action per call of :meth:`act`."""

    def __init__(self, node, core: RobotDynamics):
        self.node, self.core = node, core
        names = list(core.joint_names)
        self.joints = node.create_publisher(JointState, "joint_states", 10)
        self.description = node.create_publisher(String, "robot_description",
                                                 QoSProfile(depth=1))
        self.wrench = node.create_publisher(WrenchStamped, "/robot_dynamics/tip_wrench", 10)
        self.reference = node.create_publisher(JointTrajectory, "/robot_dynamics/reference", 10)
        self.request = node.create_publisher(JointTrajectory,
                                             "/robot_dynamics/forward_dynamics/request",
                                             RELIABLE_ALL)
        self.parameters = node.create_client(SetParametersAtomically,
                                             "/robot_dynamics/set_parameters_atomically")
        self.parameter_results: list = []
        self.other_robot = ["ur_shoulder_pan", "ur_shoulder_lift", "ur_elbow"]
        q = core.joint_limits.position_lower * 0.5 + core.joint_limits.position_upper * 0.5
        fd = [list(q) + list(np.zeros(7)) + list(np.zeros(7))]
        ok = [q, np.zeros(7), np.zeros(7)]
        self.one_shot = [
            lambda now: self.joints.publish(joint_state(names, [math.nan] + list(q[1:]))),
            lambda now: self.joints.publish(joint_state(names, q, velocity=[1e308] * 7)),
            lambda now: self.joints.publish(joint_state(names, q[:3])),
            lambda now: self.joints.publish(joint_state(names[:3] + names[:1], q[:4])),
            lambda now: self.joints.publish(joint_state(names + ["nosuch_joint"], [*q, 0.0])),
            lambda now: self.joints.publish(joint_state(names, q, self.stamp(now, HOUR_NS))),
            lambda now: self.joints.publish(joint_state([], [])),
            lambda now: self.set_parameter("payload.mass", -1.0),
            # with payload.mass 0 (panda.yaml) the frame carries nothing: set both at once
            lambda now: self.set_parameter("payload.frame", "no_such_frame",
                                           ("payload.mass", 1.0)),
            lambda now: self.set_parameter("urdf_path", "~nosuchuser/x.urdf"),
            lambda now: self.set_parameter("robot_description", negative_mass_urdf()),
            lambda now: self.description.publish(String(data=negative_mass_urdf())),
            lambda now: self.request.publish(trajectory(names, [q[:5]], frame_id="short")),
            lambda now: self.request.publish(trajectory(names, [[math.nan] * 7],
                                                        ("positions", "velocities", "effort"),
                                                        frame_id="nan")),
            lambda now: self.request.publish(trajectory(names, [ok[0]] * 101,
                                                        ("positions", "velocities", "effort"),
                                                        frame_id="too_many")),
            lambda now: self.send_wrench("no_such_frame"),
            lambda now: self.reference.publish(trajectory(names, [q[:4]])),
            lambda now: self.request.publish(trajectory(names[:1], [fd[0][:1]],
                                                        frame_id="few_joints")),
        ]

    def stamp(self, now_ns: int, offset_ns: int):
        from builtin_interfaces.msg import Time

        stamp_ns = now_ns + offset_ns
        return Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)

    def set_parameter(self, name: str, value, *more: tuple[str, object]) -> None:
        """One SetParametersAtomically request (all or nothing)."""
        pairs = [(name, value), *more]
        request = SetParametersAtomically.Request(
            parameters=[double_parameter(*pair) for pair in pairs])
        self.parameter_results.append((name, self.parameters.call_async(request)))

    def send_wrench(self, frame: str) -> None:
        message = WrenchStamped()
        message.header.frame_id = frame
        message.wrench.force.z = 10.0
        self.wrench.publish(message)

    def other_robots(self, now_ns: int, offset_ns: int) -> None:
        """Another robot's joint_states, stamped ahead of this clock by ``offset_ns``."""
        self.joints.publish(joint_state(self.other_robot, [0.1, 0.2, 0.3],
                                        self.stamp(now_ns, offset_ns)))


@pytest.mark.needs_spare_cpu
def test_hostile_peer_while_a_good_200_hz_stream_runs(ros_env, ros_rig, tmp_path):
    core = RobotDynamics(load_model(robot="panda", locked_joints={"panda_finger_joint1": 0.02}))
    command = [str(Path(sys.executable).parent / "dynamics_node"), "--ros-args",
               "--params-file", "config/panda.yaml", "-p", "forward_dynamics.max_points:=100",
               "-p", "qos.depth:=100"]
    node_process = ros_test_utils.start_in_session(command, ros_env, tmp_path / "node.log",
                                                   cwd=REPO)

    def log() -> str:
        return (tmp_path / "node.log").read_text(errors="replace")

    try:
        rig = ros_rig(None, "good_stream")
        good_node, hostile_node = rig.probe, rig.add_node("hostile_peer")
        clock = good_node.get_clock()
        good = good_node.create_publisher(JointState, "joint_states", BEST_EFFORT)
        answers = rig.collect(JointState, "/robot_dynamics/gravity",
                              QoSProfile(depth=10000))
        diagnostics: list[DiagnosticArray] = rig.collect(DiagnosticArray, "/diagnostics")
        hostile = HostilePeer(hostile_node, core)
        rig.spin_until_or_fail(
            lambda: (node_process.poll() is not None
                     or (good_node.count_subscribers("joint_states") >= 1
                         and hostile.parameters.service_is_ready()
                         and good_node.count_publishers("/robot_dynamics/gravity") >= 1)),
            30.0, lambda: f"node did not come up:\n{log()}")
        assert node_process.poll() is None, log()
        # Warm-up: the first answer shows the model is served; RSS is measured from here.
        # Each attempt carries a fresh stamp: the first few can be lost while the node's
        # reader is still matching (best effort), and a copy of one stamped message is
        # refused as too_old once it is older than stale_timeout (0.5 s in panda.yaml). With
        # one stamp for all attempts, losing the first 0.5 s of them failed the test (seen in
        # CI and in make test: "rejected too_old ... 14.2 s older" until the 15 s timeout).
        def warm_up():
            good.publish(joint_state(core.joint_names, np.zeros(7), clock.now().to_msg()))
            return answers

        rig.spin_until_or_fail(warm_up, 15.0, lambda: f"no answer to the warm-up:\n{log()}",
                               step=0.02)
        rss_before = node_rss(node_process.pid)
        rng = np.random.default_rng(11)
        lower, upper = core.joint_limits.position_lower, core.joint_limits.position_upper
        sent: dict[tuple[int, int], np.ndarray] = {}
        start = time.monotonic()
        count = int(STREAM_S * RATE_HZ)
        shots = list(hostile.one_shot)
        next_other = start
        for index in range(count):
            due = start + index / RATE_HZ
            while (now := time.monotonic()) < due:
                rig.executor.spin_once(timeout_sec=max(0.0, min(0.002, due - now)))
            stamp = clock.now().to_msg()
            q = rng.uniform(lower, upper)
            sent[(stamp.sec, stamp.nanosec)] = q
            good.publish(joint_state(core.joint_names, q, stamp, np.zeros(7)))
            now_ns = clock.now().nanoseconds
            if time.monotonic() >= next_other:  # another robot at 20 Hz: 50 ms and 1 h ahead
                hostile.other_robots(now_ns, 50_000_000)
                hostile.other_robots(now_ns, HOUR_NS)
                next_other += 0.05
            if index % 80 == 40 and shots:  # one hostile one-shot every 0.4 s
                shots.pop(0)(now_ns)
        rig.spin_until(lambda: False, 1.5, step=0.02)  # the last answers and a diagnostics
        assert node_process.poll() is None, f"node died:\n{log()}"
        rss_after = node_rss(node_process.pid)
    finally:
        status = ros_test_utils.stop_process_group(node_process)
    assert status == 0, log()

    # Every torque published is finite and within the effort limits.
    limits = core.effort_limits
    for answer in answers:
        effort = np.array(answer.effort)
        assert np.isfinite(effort).all() and (np.abs(effort) <= limits).all(), effort
    # Every good message answered (>= 99 %), each answer g(q) of that message.
    answered = {(a.header.stamp.sec, a.header.stamp.nanosec): a for a in answers}
    good_answers = [key for key in sent if key in answered]
    ratio = len(good_answers) / len(sent)
    print(f"hostile peer: {len(sent)} good messages, {len(good_answers)} answered "
          f"({ratio:.2%}), RSS {rss_before / 1e6:.1f} -> {rss_after / 1e6:.1f} MB")
    missing = [index for index, key in enumerate(sent) if key not in answered]
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert ratio >= ANSWERED, (f"{len(good_answers)} of {len(sent)} answered; missing "
                               f"{missing}; diagnostics {values}")
    for key in good_answers:
        np.testing.assert_allclose(np.array(answered[key].effort),
                                   core.gravity_torques(sent[key]), rtol=0, atol=EXACT)
    assert rss_after - rss_before < RSS_GROWTH
    # Every bad parameter refused.
    for name, future in hostile.parameter_results:
        assert future.done(), name
        assert not future.result().result.successful, name
    # Each fault visible in /diagnostics.
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    for reason in ("non_finite", "length_mismatch", "duplicate_names", "future_stamp",
                   "empty", "bad_tip_wrench", "bad_reference", "bad_forward_dynamics_request"):
        assert int(values.get(f"rejected.{reason}", 0)) >= 1, (reason, values)
    assert "stamp_backwards" not in str(values), values  # other robots do not take part
    levels = [ord(array.status[0].level) for array in diagnostics]
    assert max(levels) >= ord(DiagnosticStatus.WARN), levels  # while future_stamp refused
