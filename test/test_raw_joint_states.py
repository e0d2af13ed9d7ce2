"""joint_states taken as serialized CDR and torques published as CDR (issue 12 target 2, 11.7).

Real DynamicsNodes in this process, on one executor with a probe node:

* **Oracle**: a node with ``raw_transport: true`` and one with ``false`` (the typed rclpy path)
  get the same sequence of joint_states (reordered names, other robots' names, locked and mimic
  names, missing velocities, NaN, wrong lengths, duplicates, an empty message, stamps going
  backwards, efforts with NaN, a velocity of 1e308). Every output topic of the two must carry
  the same messages bit for bit (the raw path only changes how bytes become arrays and arrays
  bytes; both give the server the same doubles), and the rejection counts must be equal.
* **Garbage**: bytes that are not a JointState (truncated, random, another encapsulation,
  counts larger than the buffer, a name that is not UTF-8) are refused, counted under
  ``malformed_joint_state`` and logged at most once per second; the node keeps answering.
* **1e6 names under RELIABLE QoS**: refused by the count read from the bytes
  (``too_many_names``, the typed path's reason and text) before any name is decoded, while a
  good 100 Hz stream keeps being answered.

joint_states are sent reliable (the subscription's QoS is overridden with
``qos_overrides.<topic>.subscription.reliability: reliable``) so that both nodes see every
message: the counts can then be compared exactly.
"""

from __future__ import annotations

import math
from pathlib import Path
import struct
import subprocess
import sys
import threading
import time

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros import cdr

pytestmark = pytest.mark.ros

ARM = tuple(f"panda_joint{i}" for i in range(1, 8))
HUGE_SENDER = Path(__file__).with_name("_huge_joint_state_process.py")
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")  # locked, and its mimic follower
OTHER_ROBOT = ("ur_shoulder_pan_joint", "ur_elbow_joint")
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: Every output, all forced on (``publish.*``) so that neither node depends on discovery.
JOINT_STATE_OUTPUTS = ("gravity", "inverse_dynamics", "coriolis", "residual")
ARRAY_OUTPUTS = ("gravity/command", "inverse_dynamics/command", "gravity/command/wrist",
                 "inverse_dynamics/command/wrist", "mass_matrix")
PANDA = {
    "qos.depth": 1000,  # every message of a burst is kept (reliable, keep last depth)
    "robot": "panda", "locked_joints": ["panda_finger_joint1"], "locked_positions": [0.02],
    # synthetic stamps (sec = 1, 2, ...) and no expiry: nothing depends on the wall clock
    "stamp_check": False, "stale_timeout": 0.0, "reference_timeout": 0.0,
    "command_joints": list(ARM[::-1]), "command_groups.wrist": list(ARM[4:]),
    "publish.coriolis": True, "publish.mass_matrix": True, "publish.residual": True,
    "residual.acceleration_filter": True,
}


def make_node(context, namespace: str, **parameters):
    """A DynamicsNode in ``namespace`` with reliable joint_states and ``parameters``."""
    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    values = {f"qos_overrides.{namespace}/joint_states.subscription.reliability": "reliable",
              **parameters}
    return DynamicsNode(context=context, namespace=namespace, parameter_overrides=[
        Parameter(name, value=value) for name, value in values.items()])


def joint_states_subscription(node):
    """The node's joint_states subscription (to see whether it takes serialized bytes)."""
    return next(each for each in node.subscriptions
                if each.topic_name.endswith("/joint_states"))


def joint_state(sec: int, names, position, velocity=(), effort=()) -> JointState:
    message = JointState(name=list(names), position=[float(x) for x in position],
                         velocity=[float(x) for x in velocity],
                         effort=[float(x) for x in effort])
    message.header.stamp = Time(sec=sec, nanosec=500_000_000)
    return message


def bits(values) -> bytes:
    return np.asarray(values, dtype="<f8").tobytes()


def joint_state_key(message: JointState):
    """Everything a JointState carries, floats as their bits."""
    return (message.header.stamp.sec, message.header.stamp.nanosec, message.header.frame_id,
            tuple(message.name), bits(message.position), bits(message.velocity),
            bits(message.effort))


def array_key(message: Float64MultiArray):
    return (tuple((d.label, d.size, d.stride) for d in message.layout.dim),
            message.layout.data_offset, bits(message.data))


def oracle_sequence(core: RobotDynamics):
    """The joint_states of the oracle test: good ones in every shape, and every kind of bad."""
    rng = np.random.default_rng(7)
    lower, upper = core.joint_limits.position_lower, core.joint_limits.position_upper
    messages, sec = [], 10

    def q():
        return rng.uniform(lower, upper)

    def add(names, position, velocity=(), effort=(), stamp=None):
        nonlocal sec
        sec += 1
        messages.append(joint_state(sec if stamp is None else stamp, names, position,
                                    velocity, effort))

    for _ in range(6):  # reordered, with the fingers and another robot, velocities, efforts
        order = rng.permutation(7)
        names = [ARM[i] for i in order] + list(FINGERS) + list(OTHER_ROBOT)
        add(names, [*q()[order], 0.02, 0.02, 0.1, 0.2], rng.normal(size=11),
            rng.normal(scale=5.0, size=11))
    add(ARM, q())  # model order, no velocities, no efforts
    add(ARM, q(), rng.normal(size=7))  # velocities, no efforts
    add(ARM, [math.nan, *q()[1:]])  # NaN position: non_finite
    add([*ARM, *OTHER_ROBOT], [*q(), math.nan, 0.0])  # NaN of another robot: accepted
    add(ARM, q(), [0.1] * 6)  # 6 velocities for 7 names: length_mismatch
    add(ARM, q()[:5])  # 5 positions for 7 names: length_mismatch
    add(ARM, q(), (), [1.0] * 8)  # 8 efforts: length_mismatch
    add(ARM, q(), stamp=5)  # older than the last accepted: stamp_backwards
    add([*ARM, ARM[2]], [*q(), 0.0])  # duplicate_names
    add((), ())  # empty
    add(OTHER_ROBOT, [0.1, 0.2])  # another robot only: nothing happens
    efforts = rng.normal(scale=5.0, size=7)
    efforts[[1, 4]] = math.nan  # those joints get no residual: residual names change
    add(ARM, q(), rng.normal(size=7), efforts)
    add(ARM, q(), [1e308] * 7, np.zeros(7))  # c(q, q̇) overflows: that output is not published
    add(ARM[::-1], upper[::-1] * 0.99, np.zeros(7))  # near the limits, reversed
    for _ in range(6):
        add(ARM, q(), rng.normal(size=7), rng.normal(scale=5.0, size=7))
    return messages


class Oracle:
    """A raw node and a typed node side by side, and the probe's view of all their outputs."""

    def __init__(self, ros_rig, context):
        self.nodes = {"raw": make_node(context, "/raw", raw_transport=True, **PANDA),
                      "typed": make_node(context, "/typed", raw_transport=False, **PANDA)}
        self.rig = ros_rig(None, "oracle_probe")
        for node in self.nodes.values():
            self.rig.adopt(node)
        probe = self.rig.probe
        self.joint_states = {key: probe.create_publisher(JointState, f"/{key}/joint_states",
                                                         RELIABLE) for key in self.nodes}
        self.references = {key: probe.create_publisher(
            JointTrajectory, f"/{key}/robot_dynamics/reference", RELIABLE) for key in self.nodes}
        self.received = {}
        self.subscriptions = []
        for key in self.nodes:
            for topic, message_type in ([(t, JointState) for t in JOINT_STATE_OUTPUTS]
                                        + [(t, Float64MultiArray) for t in ARRAY_OUTPUTS]):
                received = []
                self.received[key, topic] = received
                self.subscriptions.append(probe.create_subscription(
                    message_type, f"/{key}/robot_dynamics/{topic}", received.append,
                    RELIABLE_ALL))
        self.rig.spin_until_or_fail(
            lambda: all(p.get_subscription_count() for p in self.joint_states.values())
            and all(p.get_subscription_count() for p in self.references.values())
            and all(s.get_publisher_count() for s in self.subscriptions), 20.0, "discovery")

    def send(self, message) -> None:
        for publisher in self.joint_states.values():
            publisher.publish(message)

    def answered(self, sec: int) -> bool:
        """Both nodes published ~/gravity for the message stamped ``sec``."""
        return all(any(m.header.stamp.sec == sec for m in self.received[key, "gravity"])
                   for key in self.nodes)

    def quiesce(self, quiet: float = 0.5, timeout: float = 30.0) -> None:
        """Spin until no output arrived for ``quiet`` s (both nodes drained their queues)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            before = sum(len(received) for received in self.received.values())
            self.rig.spin_for(quiet)
            if sum(len(received) for received in self.received.values()) == before:
                return
        raise AssertionError(f"outputs still arriving after {timeout} s")

    def clear(self) -> None:
        for received in self.received.values():
            received.clear()


def test_raw_and_typed_nodes_publish_bitwise_equal_torques_and_count_equal_rejections(
        ros_rig, ros_context):
    core = RobotDynamics(load_model(robot="panda", locked_joints={"panda_finger_joint1": 0.02}))
    oracle = Oracle(ros_rig, ros_context)
    assert joint_states_subscription(oracle.nodes["raw"]).raw
    assert not joint_states_subscription(oracle.nodes["typed"]).raw
    # Warm-up: one partial message (incomplete), then the reference, then full states until
    # both nodes publish inverse dynamics (the reference arrives on another topic).
    oracle.send(joint_state(1, ARM[:3], [0.1, 0.2, 0.3]))
    reference = JointTrajectory(joint_names=list(ARM), points=[JointTrajectoryPoint(
        positions=[0.0] * 7, accelerations=[0.5, -0.25, 1.0, 0.0, 2.0, -1.0, 0.3])])
    for publisher in oracle.references.values():
        publisher.publish(reference)
    warm = joint_state(2, ARM, core.joint_limits.position_lower * 0.5, np.zeros(7))
    oracle.rig.spin_until_or_fail(
        lambda: (oracle.send(warm), all(oracle.received[key, "inverse_dynamics"]
                                        for key in oracle.nodes))[1],
        20.0, "inverse dynamics from both nodes", step=0.1)
    oracle.rig.spin_until_or_fail(lambda: oracle.answered(2), 10.0, "warm-up answers")
    oracle.quiesce()  # every warm-up copy still queued (a busy machine) answered: then clear
    oracle.clear()

    sequence = oracle_sequence(core)
    for message in sequence:
        oracle.send(message)
    marker = joint_state(10_000, ARM, np.zeros(7), np.zeros(7))
    oracle.send(marker)
    oracle.rig.spin_until_or_fail(lambda: oracle.answered(10_000), 30.0, "the marker")
    oracle.rig.spin_for(0.5)  # the other topics' last messages

    for topic in JOINT_STATE_OUTPUTS + ARRAY_OUTPUTS:
        raw, typed = oracle.received["raw", topic], oracle.received["typed", topic]
        assert raw, f"~/{topic}: nothing published"
        key = joint_state_key if topic in JOINT_STATE_OUTPUTS else array_key
        assert [key(m) for m in raw] == [key(m) for m in typed], topic
        for message in raw:
            values = message.effort if topic in JOINT_STATE_OUTPUTS else message.data
            assert np.isfinite(np.asarray(values)).all(), topic
    # 6 + 2 good ones, NaN of another robot, 8 after the bad ones, the marker; the overflowing
    # velocity still gives gravity (it needs no velocity)
    assert len(oracle.received["raw", "gravity"]) == 6 + 2 + 1 + 1 + 1 + 1 + 6 + 1
    assert len(oracle.received["raw", "coriolis"]) == len(
        oracle.received["raw", "gravity"]) - 1  # not for the overflowing velocity
    residual_names = {tuple(m.name) for m in oracle.received["raw", "residual"]}
    assert len(residual_names) == 2  # all seven, and five after the NaN efforts
    counts = {key: node.rejection_counts for key, node in oracle.nodes.items()}
    assert counts["raw"] == counts["typed"]
    for reason, count in (("incomplete", 1), ("non_finite", 1), ("length_mismatch", 3),
                          ("stamp_backwards", 1), ("duplicate_names", 1), ("empty", 1)):
        assert counts["raw"].get(reason) == count, (reason, counts["raw"])
    assert "non_finite_output" in counts["raw"]  # the overflowing c(q, q̇), never published


# ------------------------------------------------------------------ bytes, not a JointState
class RawHarness:
    """One raw node in ``namespace`` (reliable joint_states), a typed and a bytes publisher."""

    def __init__(self, ros_rig, context, namespace: str, **parameters):
        self.node = make_node(context, namespace, **{**PANDA, **parameters})
        self.rig = ros_rig(self.node, "raw_probe")
        probe = self.rig.probe
        self.topic = f"{namespace}/joint_states"
        self.publisher = probe.create_publisher(JointState, self.topic, RELIABLE)
        self.gravity: list[JointState] = []
        subscription = probe.create_subscription(
            JointState, f"{namespace}/robot_dynamics/gravity", self.gravity.append, RELIABLE_ALL)
        self.log: list[str] = []
        logger = f"{namespace.strip('/')}.robot_dynamics"
        probe.create_subscription(
            Log, "/rosout", lambda m: self.log.append(m.msg) if m.name == logger else None,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.rig.spin_until_or_fail(lambda: self.publisher.get_subscription_count()
                                    and subscription.get_publisher_count(), 20.0, "discovery")

    def answer(self, sec: int, q) -> JointState:
        """Publish a good state stamped ``sec`` (until answered); the answer."""
        message = joint_state(sec, ARM, q, np.zeros(7))
        self.publisher.publish(message)
        return self.rig.spin_until_or_fail(
            lambda: next((m for m in self.gravity if m.header.stamp.sec == sec), None), 10.0,
            f"the answer to {sec}")


def garbage_messages() -> dict[str, bytes]:
    """Serialized bytes that are not a valid JointState, and what is wrong with each."""
    good = cdr.encode_joint_state(3, 0, "", ARM, np.zeros(7), np.zeros(7))
    names_at = 4 + 8 + 8  # header, stamp, frame_id "" (length 1, NUL, padding): names count
    huge_position = bytearray(cdr.encode_joint_state(3, 0, "", ARM[:1], [0.0]))
    position_count_at = huge_position.index(struct.pack("<I", 1), names_at + 4 + 16)
    huge_position[position_count_at:position_count_at + 4] = struct.pack("<I", 2**31)
    not_utf8 = bytearray(cdr.encode_joint_state(3, 0, "", ["joint\u00e9"], [0.0]))
    accent = not_utf8.index("é".encode())
    not_utf8[accent:accent + 2] = b"\xff\xfe"
    return {
        "empty": b"",
        "shorter than the header": b"\x00\x01",
        "big-endian CDR": b"\x00\x00\x00\x00" + good[4:],
        "XCDR2": b"\x00\x07\x00\x00" + good[4:],
        "truncated in the names": good[:40],
        "truncated in the positions": good[:len(good) - 60],
        "random bytes": b"\x00\x01\x00\x00" + np.random.default_rng(3).bytes(200),
        "position count past the end": bytes(huge_position),
        "name not UTF-8": bytes(not_utf8),
        "name length past the end": good[:names_at + 4] + struct.pack("<I", 10**9)
        + good[names_at + 8:],
    }


def test_bytes_that_are_not_a_joint_state_are_refused_counted_and_logged_once(
        ros_rig, ros_context, ros_namespace):
    harness = RawHarness(ros_rig, ros_context, ros_namespace)
    q = np.array([0.1, -0.3, 0.2, -1.5, 0.4, 1.2, -0.6])
    before = harness.answer(1, q)
    garbage = garbage_messages()
    for data in garbage.values():
        harness.publisher.publish(data)  # bytes go onto the wire as they are
    count = len(garbage)
    harness.rig.spin_until_or_fail(
        lambda: harness.node.rejection_counts.get("malformed_joint_state", 0) >= count, 10.0,
        lambda: f"garbage not counted: {harness.node.rejection_counts}")
    after = harness.answer(2, q)  # the node keeps serving, with the state it had
    assert bits(after.effort) == bits(before.effort)
    assert harness.node.rejection_counts == {"malformed_joint_state": count}
    for message in harness.gravity:
        assert np.isfinite(np.asarray(message.effort)).all()
    harness.rig.spin_for(0.3)
    lines = [line for line in harness.log if "malformed_joint_state" in line]
    # one line, with the count of the others in the following one (1 line/s per reason)
    assert 1 <= len(lines) < count, harness.log
    assert "not a sensor_msgs/JointState" in lines[0] and "raw_transport" in lines[0], lines
    values = {kv.key: kv.value for kv in harness.node.diagnostics_status().values}
    assert values["rejected.malformed_joint_state"] == str(count)


def test_max_joint_names_changed_at_run_time_is_applied_to_the_count_in_the_bytes(
        ros_rig, ros_context, ros_namespace):
    """Seven names and truncated values: malformed under 4096, too_many_names under 3.

    Under the start-up limit the names are decoded and the truncation is found after them;
    once ``max_joint_names`` is 3 the count alone refuses the same bytes, before any name is
    read, so the limit in force is the one the decoder applies.
    """
    harness = RawHarness(ros_rig, ros_context, ros_namespace)
    truncated = garbage_messages()["truncated in the positions"]
    harness.publisher.publish(truncated)
    harness.rig.spin_until_or_fail(lambda: harness.node.rejection_counts, 10.0, "a refusal")
    assert harness.node.rejection_counts == {"malformed_joint_state": 1}
    result, = harness.node.set_parameters([Parameter("max_joint_names", value=3)])
    assert result.successful, result.reason
    harness.publisher.publish(truncated)
    harness.rig.spin_until_or_fail(lambda: len(harness.node.rejection_counts) == 2, 10.0,
                                   lambda: f"no second refusal: {harness.node.rejection_counts}")
    assert harness.node.rejection_counts == {"malformed_joint_state": 1, "too_many_names": 1}


def huge_joint_state(count: int) -> bytes:
    """A serialized JointState with ``count`` names ``n0000000`` ... and no values.

    Built with numpy (every name is 8 characters: a 4-byte length 9, the characters, the NUL
    and 3 bytes of padding, 16 bytes in all); checked against :func:`cdr.encode_joint_state`.
    """
    digits = np.char.zfill(np.arange(count).astype(str), 7)
    entries = np.zeros((count, 16), dtype=np.uint8)
    entries[:, :4] = np.frombuffer(struct.pack("<I", 9), dtype=np.uint8)
    entries[:, 4] = ord("n")
    entries[:, 5:12] = np.frombuffer("".join(digits).encode(), dtype=np.uint8).reshape(-1, 7)
    header = cdr.ENCAPSULATION + struct.pack("<iII", 7, 0, 1) + b"\0\0\0\0"
    return (header + struct.pack("<I", count) + entries.tobytes()
            + struct.pack("<III", 0, 0, 0))


def test_huge_joint_state_builder_matches_the_codec():
    assert huge_joint_state(3) == cdr.encode_joint_state(7, 0, "", ["n0000000", "n0000001",
                                                                    "n0000002"])


@pytest.mark.saturates_machine
def test_a_million_names_under_reliable_qos_are_refused_by_count_while_100_hz_is_answered(
        ros_rig, ros_context, ros_namespace, ros_env):
    """The 16 MB message is refused from its names count; the good stream keeps its answers.

    The huge message comes from another process (``_huge_joint_state_process.py``), so that
    building and sending it does not stall this one, which paces the good 100 Hz stream and
    hosts the node. The joint_states queue is 25 deep (``qos.depth``: 0.25 s at 100 Hz); the
    node must answer at least 95 % of the good messages sent from the huge one on. Measured
    here: raw 100 % in 3 of 3 runs (longest answer 54–274 ms); the typed path, whose take
    deserializes the million names first, 80–89 % in 3 of 3. That the decoder refuses before
    it builds a name is ``test_cdr``'s (traced memory).
    """
    harness = RawHarness(ros_rig, ros_context, ros_namespace, **{"qos.depth": 25})
    received_at: dict[int, float] = {}
    harness.rig.probe.create_subscription(
        JointState, f"{ros_namespace}/robot_dynamics/gravity",
        lambda m: received_at.setdefault(m.header.stamp.sec, time.monotonic()), RELIABLE_ALL)
    sender = subprocess.Popen(
        [sys.executable, str(HUGE_SENDER), harness.topic, "1000000"], env=ros_env,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        ready = []
        reader = threading.Thread(target=lambda: ready.append(sender.stdout.readline()),
                                  daemon=True)
        reader.start()
        harness.rig.spin_until_or_fail(lambda: ready, 60.0, "the sender never matched")
        assert ready[0].strip() == "ready", ready
        rng = np.random.default_rng(5)
        harness.answer(1, np.zeros(7))
        period, count, huge_at = 0.01, 400, 100
        sent_after_huge: list[int] = []
        sent_at: dict[int, float] = {}
        start = time.monotonic()
        for index in range(count):
            due = start + index * period
            while (now := time.monotonic()) < due:
                harness.rig.executor.spin_once(timeout_sec=max(0.0, min(0.002, due - now)))
            sec = 100 + index
            harness.publisher.publish(joint_state(sec, ARM, rng.uniform(-0.5, 0.5, 7),
                                                  np.zeros(7)))
            sent_at[sec] = time.monotonic()
            if index == huge_at:
                sender.stdin.write("go\n")
                sender.stdin.flush()
            if index >= huge_at:
                sent_after_huge.append(sec)
        harness.rig.spin_until(lambda: harness.node.rejection_counts, 10.0)  # 16 MB, reliable
        harness.rig.spin_for(0.5)
    finally:
        try:
            sender.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            sender.kill()
            sender.communicate()
    assert sender.returncode == 0
    assert harness.node.rejection_counts == {"too_many_names": 1}
    answered = {m.header.stamp.sec for m in harness.gravity}
    ratio = sum(sec in answered for sec in sent_after_huge) / len(sent_after_huge)
    latency = max(received_at[sec] - sent_at[sec] for sec in sent_after_huge
                  if sec in received_at)
    print(f"1e6 names: {ratio:.1%} of {len(sent_after_huge)} good messages answered, "
          f"longest answer {latency * 1e3:.0f} ms")
    assert ratio >= 0.95, f"{ratio:.1%} of the good messages after the huge one answered"
    lines = [line for line in harness.log if "too_many_names" in line]
    assert lines and "1000000 names (more than 4096)" in lines[0], harness.log


# ------------------------------------------------------------------ the stamp age check's clock
@pytest.mark.parametrize("switched_at_runtime", [False, True])
def test_stamp_age_is_judged_by_sim_time_when_it_drives_the_node_clock(
        ros_rig, ros_context, ros_namespace, switched_at_runtime):
    """With ``use_sim_time`` the stamp check compares with /clock, not the system time.

    /clock says 1000 s: a message stamped 1000.2 s is 0.2 s ahead (within ``stale_timeout``
    0.5 s) and answered; one stamped with the system time (decades ahead) is ``future_stamp``.
    Without sim time the node reads the system time directly (``test_hostile_peer`` stamps
    with it and is answered). ``use_sim_time`` set at runtime (``ros2 param set``) counts
    from then on, and back to false the system time again: the node keeps which clock
    drives it in an attribute (a ``ros_time_is_active`` read cost ~10 µs per message).
    """
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    harness = RawHarness(ros_rig, ros_context, ros_namespace,
                         use_sim_time=not switched_at_runtime, stamp_check=True,
                         stale_timeout=0.5)
    if switched_at_runtime:
        assert harness.node.set_parameters([Parameter("use_sim_time", value=True)])[0].successful
    clock = harness.rig.probe.create_publisher(Clock, "/clock", 10)
    sim_ns = 1000 * 10**9

    def sim_time_reached():
        clock.publish(Clock(clock=Time(sec=1000)))
        return harness.node.get_clock().now().nanoseconds == sim_ns

    harness.rig.spin_until_or_fail(sim_time_reached, 10.0, "the node on sim time", step=0.1)
    ahead = joint_state(1000, ARM, np.zeros(7), np.zeros(7))
    ahead.header.stamp.nanosec = 200_000_000
    harness.publisher.publish(ahead)
    harness.rig.spin_until_or_fail(lambda: harness.gravity, 10.0,
                                   lambda: f"no answer: {harness.node.rejection_counts}")
    now = joint_state(0, ARM, np.zeros(7), np.zeros(7))
    now.header.stamp.sec, now.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
    harness.publisher.publish(now)
    harness.rig.spin_until_or_fail(lambda: harness.node.rejection_counts, 10.0, "a refusal")
    assert harness.node.rejection_counts == {"future_stamp": 1}
    assert len(harness.gravity) == 1
    if switched_at_runtime:
        assert harness.node.set_parameters([Parameter("use_sim_time", value=False)])[0].successful
        now.header.stamp.sec, now.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        harness.publisher.publish(now)
        harness.rig.spin_until_or_fail(lambda: len(harness.gravity) == 2, 10.0,
                                       lambda: f"no answer: {harness.node.rejection_counts}")
        assert harness.node.rejection_counts == {"future_stamp": 1}
