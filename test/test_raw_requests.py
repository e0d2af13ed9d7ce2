"""Forward-dynamics requests and ``~/trajectory`` from serialized CDR against the typed oracle.

Two real :class:`DynamicsNode` s on one executor serve the same robot: ``fd_raw`` with
``forward_dynamics.raw_requests`` (the default: bytes in, bytes out) and ``fd_typed`` without
it (rclpy messages, the reference path). The probe sends the very same serialized request to
both and compares what comes back. Accelerations and efforts must be *bitwise* equal: both
paths hand the same float64 values, in the same layout, to the same batch ABA / RNEA, so any
difference would be a difference in what the paths read or write, not rounding.
"""

from __future__ import annotations

import json
from pathlib import Path
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
import ros_test_utils
from sensor_msgs.msg import JointState
from test_forward_dynamics_errors import MAX_POINTS, bad_requests, make_request, random_states
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from urdf_factory import serial_chain

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros import cdr
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

pytestmark = pytest.mark.ros

LOCKED = {"panda_finger_joint1": 0.02}
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
BIG_REQUEST = Path(__file__).with_name("_big_request_process.py")
#: Longest pause of the 200 Hz torque stream allowed while a 200 MB request is refused, s:
#: in process (rclpy's take of the bytes holds the GIL: ~1.3 s measured) and with the worker
#: taking them (then only scheduling: the sender and the DDS threads shipping 200 MB hold the
#: two cores; 0.55 s seen once with another suite running beside this one). That the bytes
#: never reach the node's process with the worker is asserted on the graph, not timed.
MAX_GAP_IN_PROCESS, MAX_GAP_WORKER = 3.0, 1.0


def node_named(context, name: str, namespace: str, raw: bool, **parameters) -> DynamicsNode:
    overrides = [Parameter(key.replace("__", "."), value=value)
                 for key, value in parameters.items()]
    overrides.append(Parameter("forward_dynamics.raw_requests", value=raw))
    return DynamicsNode(name, context=context, namespace=namespace,
                        parameter_overrides=overrides)


#: The two nodes of a :class:`Pair`: (name, parameters of its own). ``worker`` is spelled
#: out: its default is true, and without it the "in process" pair ran two workers (the
#: in-process raw path went untested, and the writers below were not the answers' writers).
RAW_AND_TYPED = (("fd_raw", {"forward_dynamics.raw_requests": True,
                             "forward_dynamics.worker": False}),
                 ("fd_typed", {"forward_dynamics.raw_requests": False,
                               "forward_dynamics.worker": False}))
#: The same, the first node's requests served by its worker process (fd_worker).
WORKER_AND_TYPED = (("fd_raw", {"forward_dynamics.raw_requests": True,
                                "forward_dynamics.worker": True}),
                    ("fd_typed", {"forward_dynamics.raw_requests": False,
                                  "forward_dynamics.worker": False}))


class Pair(ros_test_utils.RosRig):
    """Two nodes side by side (raw and typed); the probe sends bytes to both and collects.

    ``NODES`` are their names; ``node`` is the first, ``typed`` the second.
    """

    def __init__(self, context, namespace: str, variants=RAW_AND_TYPED, **parameters):
        self.NODES = tuple(name for name, _ in variants)
        self.worker = bool(variants[0][1].get("forward_dynamics.worker"))
        first, second = (
            node_named(context, name, namespace, own["forward_dynamics.raw_requests"],
                       **parameters, **{key.replace(".", "__"): value
                                        for key, value in own.items()
                                        if key != "forward_dynamics.raw_requests"})
            for name, own in variants)
        super().__init__(context, first, "raw_request_probe")
        self.typed = second
        self.executor.add_node(self.typed)
        self._nodes.append(self.typed)
        self.base = {name: f"{namespace}/{name}" for name in self.NODES}
        self.responses = {name: {} for name in self.NODES}
        self.errors = {name: {} for name in self.NODES}
        self.trajectories = {name: [] for name in self.NODES}
        self._requests, self._trajectory_inputs = {}, {}
        self._answer_subscriptions = []
        for name, base in self.base.items():
            self._requests[name] = self.probe.create_publisher(
                JointTrajectory, f"{base}/forward_dynamics/request", KEEP_ALL)
            self._trajectory_inputs[name] = self.probe.create_publisher(
                JointTrajectory, f"{base}/trajectory", KEEP_ALL)
            answers = self._answer_subscriptions
            answers.append(self.probe.create_subscription(
                JointTrajectory, f"{base}/forward_dynamics/response",
                lambda m, n=name: self.responses[n].__setitem__(m.header.frame_id, m),
                KEEP_ALL))
            answers.append(self.probe.create_subscription(
                DiagnosticStatus, f"{base}/forward_dynamics/error",
                lambda m, n=name: self.errors[n].__setitem__(m.name, m), KEEP_ALL))
            answers.append(self.probe.create_subscription(
                JointTrajectory, f"{base}/trajectory_with_effort",
                self.trajectories[name].append, KEEP_ALL))
        publishers = [*self._requests.values(), *self._trajectory_inputs.values()]
        assert self.spin_until(lambda: all(p.get_subscription_count() >= 1
                                           for p in publishers), timeout=30.0)
        # One publisher per answer topic: the node's, or its worker's.
        wanted = {name: 1 for name, _ in variants}
        assert self.spin_until(lambda: all(
            self.probe.count_publishers(f"{base}/{topic}") >= wanted[name]
            for name, base in self.base.items()
            for topic in ("forward_dynamics/response", "forward_dynamics/error",
                          "trajectory_with_effort")), timeout=30.0)
        # An answer goes out once, to the readers its writer has matched by then: the graph
        # listing the answer publishers is not that (an in-process trajectory answer was
        # lost once in CI, the test waited 10 s for it). Wait for every probe reader to
        # have matched its writer too.
        assert self.spin_until(lambda: all(subscription.get_publisher_count() >= 1
                                           for subscription in self._answer_subscriptions),
                               timeout=30.0)
        # And the other side of each match: a writer sends only to the readers that it has
        # matched (the reader's match is not the writer's; an in-process answer was lost
        # again in a full run). Visible for the nodes in this process; a worker's writers
        # are in its own process.
        answer_topics = {f"{base}/{topic}" for base in self.base.values()
                         for topic in ("forward_dynamics/response", "forward_dynamics/error",
                                       "trajectory_with_effort")}
        writers = [publisher for node in (self.node, self.typed) for publisher in node.publishers
                   if publisher.topic_name in answer_topics]
        in_process = sum(not own.get("forward_dynamics.worker") for _, own in variants)
        assert len(writers) == 3 * in_process, [w.topic_name for w in writers]
        assert self.spin_until(lambda: all(writer.get_subscription_count() >= 1
                                           for writer in writers), timeout=30.0)

    def send(self, request_id: str, data: bytes, topic: str = "request") -> None:
        """Publish the same bytes to both nodes (``topic``: ``request`` or ``trajectory``)."""
        publishers = self._requests if topic == "request" else self._trajectory_inputs
        for publisher in publishers.values():
            publisher.publish(data)

    def answered(self, request_ids) -> bool:
        return all(set(request_ids) <= set(self.responses[name]) for name in self.NODES)


def first_rejections(pair: Pair) -> dict[str, int]:
    """Rejections counted for the first node's requests (with its worker's, if it has one)."""
    return pair.node.rejection_counts


def assert_rejections(pair: Pair, expected: dict[str, int]) -> None:
    """Both nodes counted ``expected`` (a worker's counts come over its pipe: waited for)."""
    assert pair.typed.rejection_counts == expected
    assert pair.spin_until(lambda: first_rejections(pair) == expected, timeout=5.0), \
        first_rejections(pair)


def content(message: JointTrajectory) -> tuple:
    """Everything a JointTrajectory holds, floats as their bytes (so == is bitwise)."""
    return (message.header.stamp.sec, message.header.stamp.nanosec, message.header.frame_id,
            tuple(message.joint_names),
            tuple((bytes(p.positions), bytes(p.velocities), bytes(p.accelerations),
                   bytes(p.effort), p.time_from_start.sec, p.time_from_start.nanosec)
                  for p in message.points))


def serialized(request: JointTrajectory, request_id: str) -> bytes:
    request.header.frame_id = request_id
    request.header.stamp.sec, request.header.stamp.nanosec = 1234, 5678
    return serialize_message(request)


@pytest.fixture(scope="module")
def panda_core() -> RobotDynamics:
    return RobotDynamics(load_model(robot="panda", locked_joints=LOCKED), (0.0, 0.0, -9.81))


@pytest.fixture(params=["in_process", "worker"])
def variants(request):
    """The first node of a pair serves in its own process, or from its worker process."""
    return RAW_AND_TYPED if request.param == "in_process" else WORKER_AND_TYPED


@pytest.fixture
def pair(ros_context, ros_rig, ros_namespace, variants):
    return ros_rig(ros_namespace, variants, robot="panda", locked_joints=list(LOCKED),
                   locked_positions=list(LOCKED.values()),
                   forward_dynamics__max_points=MAX_POINTS, rig_type=Pair)


def valid_requests(core: RobotDynamics) -> dict[str, JointTrajectory]:
    """Requests of several shapes, all valid; name → message."""
    names = list(core.joint_names)
    rng = np.random.default_rng(5)
    q, v, tau = random_states(core, MAX_POINTS, 3)
    shuffled = rng.permutation(core.dof)
    timed = make_request(names, q[:20], v[:20], tau[:20])
    for index, point in enumerate(timed.points):
        point.time_from_start.sec, point.time_from_start.nanosec = index, 1000 * index
    without_velocities = make_request(names, q[:5], v[:5], tau[:5])
    for point in without_velocities.points:
        point.velocities = []
    # Accelerations in the request are replaced; their lengths may even differ per point,
    # which forces the decoder's per-point walk instead of the strided views.
    ragged = make_request(names, q[:6], v[:6], tau[:6])
    for index, point in enumerate(ragged.points):
        point.accelerations = [float(index)] * index
    return {
        "one_point": make_request(names, q[:1], v[:1], tau[:1]),
        "at_the_limit": make_request(names, q, v, tau),
        "timed": timed,
        "without_velocities": without_velocities,
        "ragged_accelerations": ragged,
        "shuffled_with_locked_name": make_request(
            [names[i] for i in shuffled] + ["panda_finger_joint1"],
            np.c_[q[:7, shuffled], np.full(7, 0.02)], np.c_[v[:7, shuffled], np.zeros(7)],
            np.c_[tau[:7, shuffled], np.zeros(7)]),
    }


def test_raw_and_typed_answers_are_bitwise_equal(pair, panda_core):
    requests = valid_requests(panda_core)
    for request_id, request in requests.items():
        pair.send(request_id, serialized(request, request_id))
    assert pair.spin_until(lambda: pair.answered(requests), timeout=20.0)
    for request_id, request in requests.items():
        raw, typed = (pair.responses[name][request_id] for name in pair.NODES)
        assert content(raw) == content(typed), request_id
        assert len(raw.points) == len(request.points), request_id
        assert not any(request_id in pair.errors[name] for name in pair.NODES)
    # And the answer is the dynamics (the typed oracle could share a bug with the raw path).
    one = pair.responses["fd_raw"]["one_point"].points[0]
    np.testing.assert_allclose(
        one.accelerations, panda_core.forward_dynamics(one.positions, one.velocities,
                                                       one.effort), rtol=1e-8, atol=1e-9)
    shuffled = pair.responses["fd_raw"]["shuffled_with_locked_name"]
    assert shuffled.points[0].accelerations[-1] == 0.0  # the locked joint does not move


def test_bad_requests_get_the_same_error_responses(pair, panda_core):
    cases = bad_requests(panda_core)
    for case, (request, _) in cases.items():
        pair.send(case, serialized(request, case))
    assert pair.spin_until(lambda: pair.answered(cases) and all(
        set(cases) <= set(pair.errors[name]) for name in pair.NODES), timeout=20.0)
    for case, (_, reason) in cases.items():
        raw, typed = (pair.errors[name][case] for name in pair.NODES)
        assert raw.message == typed.message, case
        assert reason in raw.message, (case, raw.message)
        assert (raw.level, raw.name) == (typed.level, typed.name) == (DiagnosticStatus.ERROR,
                                                                      case)
        assert content(pair.responses["fd_raw"][case]) == \
            content(pair.responses["fd_typed"][case])
        assert list(pair.responses["fd_raw"][case].points) == []
    assert_rejections(pair, {"bad_forward_dynamics_request": len(cases)})


def test_malformed_bytes_are_answered_with_the_reason(pair, panda_core):
    """Bytes the typed path never sees (rmw cannot deserialize them): only the raw node."""
    names = list(panda_core.joint_names)
    q, v, tau = random_states(panda_core, 3, 9)
    whole = serialized(make_request(names, q, v, tau), "truncated")
    claims = bytearray(serialized(make_request(names, q[:1], v[:1], tau[:1]), "claims"))
    head = cdr.read_trajectory_head(bytes(claims))
    claimed = MAX_POINTS - 1  # within the limit, but 24 bytes each do not fit in what is left
    claims[head.points_offset:head.points_offset + 4] = claimed.to_bytes(4, "little")
    raw = pair._requests["fd_raw"]
    raw.publish(whole[:len(whole) - 40])
    raw.publish(bytes(claims))
    raw.publish(whole[:20])  # not even the header: an error without a request id
    good = serialized(make_request(names, q, v, tau), "good-after")
    raw.publish(good)
    errors = pair.errors["fd_raw"]
    assert pair.spin_until(lambda: {"truncated", "claims", ""} <= set(errors)
                           and "good-after" in pair.responses["fd_raw"])
    assert errors["truncated"].message.startswith("malformed request: ")
    assert "points[2]" in errors["truncated"].message
    assert errors["claims"].message == (
        f"malformed request: {claimed} points claimed, only {len(claims) - head.points_offset - 4}"
        f" bytes remain ({cdr.MIN_POINT_SIZE} bytes per point at least)")
    assert errors[""].message.startswith("malformed request: ")
    for request_id in ("truncated", "claims"):
        assert list(pair.responses["fd_raw"][request_id].points) == []
    assert len(pair.responses["fd_raw"]["good-after"].points) == 3
    assert "good-after" not in errors


def test_trajectory_efforts_raw_and_typed_are_bitwise_equal(pair, panda_core):
    names = list(panda_core.joint_names)
    q, v, a = random_states(panda_core, 30, 11)
    plain = make_request(names, q, v, np.zeros_like(q))
    for point, acceleration in zip(plain.points, a, strict=True):
        point.accelerations, point.effort = [float(x) for x in acceleration], []
    shuffled = JointTrajectory(joint_names=names[::-1], points=[JointTrajectoryPoint(
        positions=[float(x) for x in row[::-1]]) for row in q[:4]])
    bad = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(positions=[0.0])])
    for index, message in enumerate((plain, shuffled, bad)):
        message.header.frame_id = f"trajectory-{index}"
        pair.send("", serialize_message(message), "trajectory")
    assert pair.spin_until(lambda: all(len(pair.trajectories[n]) >= 2 for n in pair.NODES)
                           and first_rejections(pair).get("bad_trajectory")
                           and pair.typed.rejection_counts.get("bad_trajectory"))
    pair.spin_for(0.3)  # nothing more may come (the bad one has no answer)
    raw, typed = (pair.trajectories[name] for name in pair.NODES)
    assert [content(m) for m in raw] == [content(m) for m in typed]
    assert [m.header.frame_id for m in raw] == ["trajectory-0", "trajectory-1"]
    expected = panda_core.inverse_dynamics(q[0], v[0], a[0])
    np.testing.assert_allclose(raw[0].points[0].effort, expected, rtol=1e-9, atol=1e-9)
    assert_rejections(pair, {"bad_trajectory": 1})


def test_mimic_followers_get_their_leaders_accelerations(ros_context, ros_rig, ros_namespace,
                                                        variants):
    urdf = serial_chain(np.random.default_rng(3), mimic=True)
    pair = ros_rig(ros_namespace, variants, robot_description=urdf, rig_type=Pair)
    serving = pair.node.serving_model
    assert serving.dynamics.layout.has_mimic
    names = [*serving.joint_names, *(m.name for m in serving.loaded.mimic_joints)]
    core = serving.dynamics
    q, v, tau = random_states(core, 4, 2)
    width = len(names) - core.dof
    request = make_request(names, np.c_[q, np.zeros((4, width))], np.c_[v, np.zeros((4, width))],
                           np.c_[tau, np.zeros((4, width))])
    pair.send("mimic", serialized(request, "mimic"))
    assert pair.spin_until(lambda: pair.answered(["mimic"]))
    raw, typed = (pair.responses[name]["mimic"] for name in pair.NODES)
    assert content(raw) == content(typed)
    mimic = serving.loaded.mimic_joints[0]
    leader = names.index(mimic.leader)
    follower = names.index(mimic.name)
    accelerations = np.array([p.accelerations for p in raw.points])
    np.testing.assert_array_equal(accelerations[:, follower],
                                  mimic.multiplier * accelerations[:, leader])


def _bytes_of_a_million_points(names) -> tuple[int, int]:
    """(serialized size of a 10⁶-point request, bytes per point after the first).

    Positions, velocities and effort of ``len(names)`` values, no accelerations, as the
    sender builds it; from the sizes of a 2- and a 3-point request (points after the first
    share one layout).
    """
    def size(count):
        zeros = np.zeros((count, len(names)))
        return len(cdr.encode_joint_trajectory(0, 0, "million", names, zeros, zeros,
                                               np.zeros((count, 0)), zeros))

    per_point = size(3) - size(2)
    return size(2) + (10**6 - 2) * per_point, per_point


@pytest.mark.saturates_machine
@pytest.mark.parametrize("worker", [False, True], ids=["in_process", "worker"])
def test_a_million_point_request_is_refused_while_the_torque_stream_is_served(
        ros_context, ros_rig, ros_namespace, ros_env, panda_core, worker):
    """The request (200 MB for the Panda) is refused by its count; joint_states keep flowing.

    The node and a 200 Hz joint_states stream share this process's executor; the request
    comes from another process. The typed path deserialized 10⁶ points before refusing them
    (seconds of stall, issue 11 item 7); from the bytes the refusal costs one memcpy.
    """
    names = list(panda_core.joint_names)
    size, per_point = _bytes_of_a_million_points(names)
    # 3 × 7 doubles (168 B), 4 counts (16 B), time_from_start (8 B), 8 B of alignment padding
    assert per_point == 200  # 10⁶ points: 200 MB
    node = node_named(ros_context, "robot_dynamics", ros_namespace, True, robot="panda",
                      locked_joints=list(LOCKED), locked_positions=list(LOCKED.values()),
                      forward_dynamics__worker=worker)
    rig = ros_rig(node, "big_request_probe")
    rig.worker = worker
    gravity_times: list[float] = []
    rig.probe.create_subscription(JointState, f"{ros_namespace}/robot_dynamics/gravity",
                                  lambda m: gravity_times.append(time.monotonic()), 100)
    stream = rig.probe.create_publisher(JointState, f"{ros_namespace}/joint_states", 10)
    state = JointState(name=[*names, "panda_finger_joint1"],
                       position=[0.1] * len(names) + [0.02])

    def publish_state():
        state.header.stamp = rig.probe.get_clock().now().to_msg()
        stream.publish(state)

    rig.probe.create_timer(0.005, publish_state)
    assert rig.spin_until(lambda: len(gravity_times) > 50)
    spec = {"topic": f"{ros_namespace}/robot_dynamics", "id": "million", "names": names,
            "points": 10**6, "timeout": 90.0}
    outcome: dict = {}
    sender = subprocess.Popen([sys.executable, str(BIG_REQUEST), json.dumps(spec)],
                              env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    waiter = threading.Thread(target=lambda: outcome.update(out=sender.communicate(
        timeout=120)[0]))
    waiter.start()
    started = time.monotonic()
    try:
        assert rig.spin_until(lambda: not waiter.is_alive(), timeout=100.0, step=0.002)
    finally:
        if sender.poll() is None:
            sender.kill()
        waiter.join()
    finished = time.monotonic()
    rig.spin_for(0.3, step=0.002)
    report = outcome["out"].decode()
    assert sender.returncode == 0, report
    result = json.loads(report.strip().splitlines()[-1])
    assert result["bytes"] == size
    assert result["message"] == ("1000000 points, more than forward_dynamics.max_points = "
                                 "100000")
    during = [t for t in gravity_times if started <= t <= finished]
    gaps = np.diff([started, *during, finished])
    # 200 Hz for the whole send: answers keep coming, and the longest gap is bounded. In
    # process, rclpy's raw take of the 200 MB (a copy into bytes, with the GIL) still stalls
    # the executor for ~1.3 s on the shared 2-core machine; the 3 s bound leaves it its
    # hiccups. Typed, the same request stalled the stream for 36 s (609 answers in 36.5 s).
    # The forward-dynamics worker process (fd_worker) takes the bytes away from this process.
    # Sending 200 MB over loopback takes the sender and the DDS threads seconds of the two
    # cores, so not every input is answered (typed: 609 in 36.5 s, 8 % of 200 Hz).
    assert len(during) >= 0.25 * 200 * (finished - started), (len(during), finished - started)
    assert gaps.max() < (MAX_GAP_WORKER if worker else MAX_GAP_IN_PROCESS), gaps.max()
    # Who took the 200 MB: the worker's node alone, or the node itself. The probe's graph is
    # rebuilt from discovery, which the 200 MB on loopback delays: once (make test) it listed
    # no subscription at all 0.3 s after the answer; it is asked again until it settles.
    expected = {"robot_dynamics_fd_worker"} if worker else {"robot_dynamics"}

    def takers() -> set[str]:
        return {info.node_name for info in rig.probe.get_subscriptions_info_by_topic(
            f"{ros_namespace}/robot_dynamics/forward_dynamics/request")}
    assert rig.spin_until(lambda: takers() == expected, timeout=10.0), takers()
    # Counted once (joint_states that waited out a stall may add too_old: not asserted here).
    assert rig.spin_until(lambda: first_rejections(rig).get("bad_forward_dynamics_request")
                          == 1, timeout=5.0), first_rejections(rig)
