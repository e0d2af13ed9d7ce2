"""Property-based tests: arbitrary names, lengths and floats never break a callback.

Hypothesis builds joint_states messages, trajectories and forward-dynamics requests with
arbitrary names (model joints, other names, duplicates), arbitrary lengths and arbitrary floats
(NaN, ±inf, huge, subnormal). Each message goes through the real callback of one long-lived
:class:`DynamicsNode` and everything the node publishes is received over DDS. Properties:

* no exception escapes a callback (the ``guarded`` last resort counts ``internal_error``; it
  must never be needed);
* no published number is non-finite, and torques respect the effort limits;
* every forward-dynamics request gets exactly one response with its id.
"""

from __future__ import annotations

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.ros.messages import stack_point_field, to_float_array

pytestmark = pytest.mark.ros

PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
NAMES = st.one_of(st.sampled_from(PANDA_JOINTS + ["panda_finger_joint2"]),
                  st.text(max_size=12))
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
HYPOTHESIS = settings(max_examples=60, deadline=None, derandomize=True,
                      suppress_health_check=[HealthCheck.function_scoped_fixture,
                                             HealthCheck.too_slow])


class Rig(ros_test_utils.RosRig):
    """The shared rig; one node for all examples (a node per example costs ~0.1 s each)."""

    def __init__(self, context):
        super().__init__(context, ros_test_utils.dynamics_node(
            context, robot="panda", locked_joints=["panda_finger_joint1"],
            locked_positions=[0.02], command_joints=["panda_joint3", "panda_joint1"],
            publish__coriolis=True, publish__mass_matrix=True, stale_timeout=0.0,
            # No expiry: on a loaded machine the few accepted references aged past the default
            # 1 s before a complete joint_states came, and ~/inverse_dynamics went unexercised.
            reference_timeout=0.0, forward_dynamics__max_points=64), "property_probe")
        self.received: dict[str, list] = {}
        #: Messages checked per topic over the whole module (proves the examples had output).
        self.checked: dict[str, int] = {}
        for topic, message_type in (("gravity", JointState), ("inverse_dynamics", JointState),
                                    ("coriolis", JointState),
                                    ("gravity/command", Float64MultiArray),
                                    ("inverse_dynamics/command", Float64MultiArray),
                                    ("mass_matrix", Float64MultiArray),
                                    ("trajectory_with_effort", JointTrajectory),
                                    ("forward_dynamics/response", JointTrajectory)):
            self.received[topic] = []
            self.probe.create_subscription(message_type, f"/robot_dynamics/{topic}",
                                           self.received[topic].append, KEEP_ALL)
        self.limits = self.node.serving_model.effort_limits
        assert self.spin_until(lambda: all(
            self.node.count_subscribers(f"/robot_dynamics/{topic}") >= 1
            for topic in self.received))

    def spin_until(self, predicate, timeout: float = 10.0) -> bool:
        return super().spin_until(predicate, timeout, step=0.01)

    def drain(self) -> None:
        """Deliver what is in flight (a reliable local hop; bounded)."""
        for _ in range(5):
            self.executor.spin_once(timeout_sec=0.005)

    def check_outputs(self) -> None:
        """Every number received since the last check is finite and within the limits."""
        for topic, messages in self.received.items():
            self.checked[topic] = self.checked.get(topic, 0) + len(messages)
            for message in messages:
                if isinstance(message, JointState):
                    values = np.asarray(message.effort)
                    assert values.size == len(self.limits), topic
                    assert np.isfinite(values).all(), topic
                    if topic != "coriolis":  # coriolis is a diagnostic, not a command
                        assert (np.abs(values) <= self.limits).all(), topic
                elif isinstance(message, Float64MultiArray):
                    assert np.isfinite(np.asarray(message.data)).all(), topic
                else:
                    for field in ("effort", "accelerations"):
                        for point in message.points:
                            assert np.isfinite(np.asarray(getattr(point, field))).all(), topic
            messages.clear()
        assert "internal_error" not in self.node.rejection_counts, self.node.rejection_counts


@pytest.fixture(scope="module")
def rig():
    context = rclpy.Context()
    rclpy.init(context=context)
    created = Rig(context)
    yield created
    created.close()
    rclpy.try_shutdown(context=context)


@st.composite
def joint_state_messages(draw):
    names = draw(st.lists(NAMES, max_size=10))
    if draw(st.booleans()):  # often a full, plausible message, so outputs really happen
        names = draw(st.permutations(PANDA_JOINTS))
    count = len(names)
    length = st.sampled_from([count, count, count, 0, max(count - 1, 0), count + 1])
    positions = draw(st.lists(st.one_of(FLOATS, st.floats(-3, 3)), min_size=0, max_size=12))
    positions = (positions + [0.5] * count)[:draw(length)]
    velocities = [draw(FLOATS) for _ in range(draw(length))]
    efforts = [draw(FLOATS) for _ in range(draw(length))]
    message = JointState(name=names, position=positions, velocity=velocities, effort=efforts)
    # Half unstamped (no ordering check), else any stamp (often "backwards").
    message.header.stamp.sec = draw(st.one_of(st.just(0), st.integers(0, 2**31 - 1)))
    message.header.stamp.nanosec = draw(st.integers(0, 999_999_999))
    return message


@st.composite
def trajectories(draw, effort: bool):
    names = draw(st.lists(NAMES, max_size=9))
    plausible = draw(st.booleans())  # often well-formed, so the answering paths run too
    if plausible:
        names = draw(st.permutations(PANDA_JOINTS))
    count = len(names)
    values = st.floats(-3, 3) if plausible else st.one_of(FLOATS, st.floats(-3, 3))
    widths = [count] * 30 + [0, count + 1] if plausible else [count, 0, count + 1]
    points = []
    for _ in range(draw(st.integers(0, 4))):
        point = JointTrajectoryPoint()
        for field in ("positions", "velocities", "accelerations", "effort"):
            if field == "effort" and not effort:
                continue
            width = draw(st.sampled_from(widths))
            setattr(point, field, [draw(values) for _ in range(width)])
        points.append(point)
    return JointTrajectory(joint_names=names, points=points)


@HYPOTHESIS
@given(messages=st.lists(joint_state_messages(), min_size=1, max_size=4))
def test_joint_states_never_raise_never_publish_non_finite(rig, messages):
    for message in messages:
        rig.node.joint_states_callback(message)
    rig.drain()
    rig.check_outputs()


#: A well-formed reference and complete, unstamped joint state: hypothesis runs this example
#: first, so ~/inverse_dynamics is exercised whatever the generated examples happen to hit.
GOOD_REFERENCE = JointTrajectory(joint_names=PANDA_JOINTS, points=[JointTrajectoryPoint(
    positions=[0.1] * 7, velocities=[0.2] * 7, accelerations=[0.3] * 7)])
GOOD_STATE = JointState(name=PANDA_JOINTS, position=[0.1, -0.5, 0.2, -2.0, 0.1, 1.5, 0.7],
                        velocity=[0.1] * 7)


@HYPOTHESIS
@given(reference=trajectories(effort=False), state=joint_state_messages())
@example(reference=GOOD_REFERENCE, state=GOOD_STATE)
def test_references_never_raise_never_publish_non_finite(rig, reference, state):
    rig.node.reference_callback(reference)
    rig.node.joint_states_callback(state)
    if reference is GOOD_REFERENCE:  # its answer must arrive, however loaded the machine
        assert rig.spin_until(lambda: rig.received["inverse_dynamics"])
    rig.drain()
    rig.check_outputs()


@HYPOTHESIS
@given(trajectory=trajectories(effort=False))
def test_trajectories_never_raise_never_publish_non_finite(rig, trajectory):
    rig.node.trajectory_callback(trajectory)
    rig.drain()
    rig.check_outputs()


@HYPOTHESIS
@given(requests=st.lists(trajectories(effort=True), min_size=1, max_size=3),
       # ROS strings are C strings: a NUL would cut the id on the wire (found by this test).
       ids=st.lists(st.text(st.characters(exclude_characters="\x00"), max_size=8),
                    min_size=3, max_size=3))
def test_forward_dynamics_requests_each_get_one_answer(rig, requests, ids):
    responses = rig.received["forward_dynamics/response"]
    responses.clear()
    tagged = []
    for index, request in enumerate(requests):
        request_id = f"{index}:{ids[index]}"  # unique within the batch
        request.header.frame_id = request_id
        tagged.append(request_id)
        rig.node.forward_dynamics_callback(request)
    assert rig.spin_until(lambda: len(responses) >= len(requests))
    rig.drain()
    assert [response.header.frame_id for response in responses] == tagged
    for request, response in zip(requests, responses, strict=True):
        # Either every point is answered or none (an error response).
        assert len(response.points) in (0, len(request.points))
        if response.points:
            rig.checked["answered_points"] = rig.checked.get("answered_points", 0) + 1
    rig.check_outputs()


def test_the_examples_above_exercised_the_publishing_paths(rig):
    """Guard against vacuous properties: real outputs were produced and checked."""
    for topic in ("gravity", "inverse_dynamics", "coriolis", "gravity/command", "mass_matrix",
                  "trajectory_with_effort", "forward_dynamics/response", "answered_points"):
        assert rig.checked.get(topic, 0) > 0, (topic, rig.checked)


@HYPOTHESIS
@given(rows=st.lists(st.lists(FLOATS, min_size=3, max_size=3), max_size=6),
       width=st.integers(0, 5), required=st.booleans())
def test_stack_point_field_returns_exact_rows_or_raises_value_error(rows, width, required):
    points = [JointTrajectoryPoint(effort=row[:width] if width <= 3 else row + [1.0] * 2)
              for row in rows]
    try:
        stacked = stack_point_field(points, "effort", width, required)
    except ValueError as error:
        assert "effort values" in str(error)
        return
    if stacked is None:
        assert not required and all(len(p.effort) == 0 for p in points)
        return
    assert stacked.shape == (len(points), width)
    for point, row in zip(points, stacked, strict=True):
        # Bitwise round trip, NaN payloads included.
        assert np.asarray(point.effort).tobytes() == row.tobytes()


@HYPOTHESIS
@given(values=st.lists(FLOATS, max_size=50))
def test_to_float_array_is_a_bitwise_round_trip(values):
    array = to_float_array(np.array(values, dtype=float))
    assert np.asarray(array).tobytes() == np.array(values, dtype=float).tobytes()
