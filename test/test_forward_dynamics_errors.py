"""Every bad forward-dynamics request gets an error response, correlated by its request id.

Requests go over DDS to a real :class:`DynamicsNode` on ``~/forward_dynamics/request``; the
probe checks ``~/forward_dynamics/response`` (same header, no points on error) and
``~/forward_dynamics/error`` (DiagnosticStatus, name = request id, message = reason), and that
the next good request is answered with the accelerations of the core's ABA.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import ros_test_utils
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from urdf_factory import singular_chain

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

pytestmark = pytest.mark.ros

LOCKED = {"panda_finger_joint1": 0.02}
MAX_POINTS = 50
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
# Same ABA on the same float64 inputs in the node and here; accelerations of the panda are
# O(10..1000) rad/s² for random torques, so 1e-8 relative covers summation-order differences.
RELATIVE_TOLERANCE = 1e-8


class Client(ros_test_utils.RosRig):
    """The shared rig; its probe sends requests and collects responses and errors by id."""

    def __init__(self, context, node: DynamicsNode):
        super().__init__(context, node, "fd_error_probe")
        self.responses: dict[str, JointTrajectory] = {}
        self.errors: dict[str, DiagnosticStatus] = {}
        self._publisher = self.probe.create_publisher(
            JointTrajectory, "/robot_dynamics/forward_dynamics/request", KEEP_ALL)
        self.probe.create_subscription(
            JointTrajectory, "/robot_dynamics/forward_dynamics/response",
            lambda m: self.responses.__setitem__(m.header.frame_id, m), KEEP_ALL)
        self.probe.create_subscription(
            DiagnosticStatus, "/robot_dynamics/forward_dynamics/error",
            lambda m: self.errors.__setitem__(m.name, m), KEEP_ALL)
        topics = ["/robot_dynamics/forward_dynamics/request",
                  "/robot_dynamics/forward_dynamics/response",
                  "/robot_dynamics/forward_dynamics/error"]
        assert self.spin_until(lambda: all(
            self.probe.count_publishers(t) + self.probe.count_subscribers(t) >= 2
            for t in topics))

    def send(self, request_id: str, request: JointTrajectory) -> None:
        request.header.frame_id = request_id
        request.header.stamp.sec = 1234
        self._publisher.publish(request)


def make_request(names, positions, velocities, efforts) -> JointTrajectory:
    return JointTrajectory(joint_names=list(names), points=[
        JointTrajectoryPoint(positions=[float(x) for x in q], velocities=[float(x) for x in v],
                             effort=[float(x) for x in tau])
        for q, v, tau in zip(positions, velocities, efforts, strict=True)])


@pytest.fixture(scope="module")
def panda_core() -> RobotDynamics:
    return RobotDynamics(load_model(robot="panda", locked_joints=LOCKED), (0.0, 0.0, -9.81))


@pytest.fixture
def client(ros_context, ros_rig):
    node = ros_test_utils.dynamics_node(
        ros_context, robot="panda", locked_joints=list(LOCKED),
        locked_positions=list(LOCKED.values()), forward_dynamics__max_points=MAX_POINTS)
    return ros_rig(node, rig_type=Client)


def random_states(core: RobotDynamics, count: int, seed: int):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-1, 1, (count, core.dof)), rng.uniform(-1, 1, (count, core.dof)),
            rng.uniform(-5, 5, (count, core.dof)))


def bad_requests(core: RobotDynamics) -> dict[str, tuple[JointTrajectory, str]]:
    """Case → (request, text the reason must contain)."""
    names = core.joint_names
    q, v, tau = random_states(core, 3, 0)

    def altered(point_index, field, values):
        request = make_request(names, q, v, tau)
        setattr(request.points[point_index], field, [float(x) for x in values])
        return request

    nan_effort = tau[1].copy()
    nan_effort[2] = float("nan")
    inf_position = q[2].copy()
    inf_position[0] = float("inf")
    many_q, many_v, many_tau = random_states(core, MAX_POINTS + 1, 1)
    return {
        "positions_shorter": (altered(1, "positions", q[1][:-1]),
                              "point 1: 6 positions values for 7 joint names"),
        "velocities_longer": (altered(0, "velocities", np.zeros(core.dof + 2)),
                              "point 0: 9 velocities values for 7 joint names"),
        "missing_effort": (altered(2, "effort", []), "point 2: 0 effort values"),
        "missing_effort_everywhere": (_without_effort(names, q, v),
                                      "point 0: 0 effort values for 7 joint names"),
        "nan_effort": (altered(1, "effort", nan_effort), "point 1: non-finite effort"),
        "inf_position": (altered(2, "positions", inf_position), "point 2: non-finite positions"),
        "unknown_joint_names": (make_request(names[:-1] + ("wrist_3_joint",), q, v, tau),
                                "unknown joint names: wrist_3_joint"),
        "missing_joint": (make_request(names[:-1], q[:, :-1], v[:, :-1], tau[:, :-1]),
                          "missing joints: panda_joint7"),
        "duplicate_joint_names": (make_request(names[:-1] + (names[0],), q, v, tau),
                                  "duplicate joint_names"),
        "no_points": (make_request(names, [], [], []), "no points"),
        "too_many_points": (make_request(names, many_q, many_v, many_tau),
                            f"{MAX_POINTS + 1} points, more than forward_dynamics.max_points"),
    }


def _without_effort(names, positions, velocities) -> JointTrajectory:
    return JointTrajectory(joint_names=list(names), points=[
        JointTrajectoryPoint(positions=[float(x) for x in q], velocities=[float(x) for x in v])
        for q, v in zip(positions, velocities, strict=True)])


def assert_answer(core, response, positions, velocities, efforts) -> None:
    assert len(response.points) == len(positions)
    for point, q, v, tau in zip(response.points, positions, velocities, efforts, strict=True):
        expected = core.forward_dynamics(q, v, tau)
        np.testing.assert_allclose(point.accelerations, expected, rtol=RELATIVE_TOLERANCE,
                                   atol=1e-9)
        # The response echoes the request's inputs unchanged.
        np.testing.assert_array_equal(point.positions, q)
        np.testing.assert_array_equal(point.effort, tau)


def test_every_bad_request_answered_with_its_reason_then_good_ones_served(client, panda_core):
    cases = bad_requests(panda_core)
    good = {f"good-{i}": random_states(panda_core, 4, 100 + i) for i in range(len(cases))}
    # Interleave: good-0, bad-0, good-1, bad-1, ... so every bad request is followed by a
    # good one that must be answered normally.
    for (case, (request, _)), (good_id, states) in zip(cases.items(), good.items(),
                                                      strict=True):
        client.send(good_id, make_request(panda_core.joint_names, *states))
        client.send(case, request)
    everything = set(cases) | set(good)
    assert client.spin_until(lambda: everything <= set(client.responses)
                             and set(cases) <= set(client.errors))
    for case, (_, reason) in cases.items():
        response = client.responses[case]
        assert list(response.points) == [], case
        assert response.header.stamp.sec == 1234  # same header as the request
        assert case in client.errors, case
        error = client.errors[case]
        assert error.level == DiagnosticStatus.ERROR
        assert reason in error.message, (case, error.message)
    for good_id, states in good.items():
        assert good_id not in client.errors
        assert_answer(panda_core, client.responses[good_id], *states)
    counts = client.node.rejection_counts
    assert counts == {"bad_forward_dynamics_request": len(cases)}
    values = {kv.key: kv.value for kv in client.node.diagnostics_status().values}
    assert values["forward_dynamics_requests"] == str(len(everything))
    assert values["forward_dynamics_errors"] == str(len(cases))


def test_request_at_the_point_limit_is_answered(client, panda_core):
    states = random_states(panda_core, MAX_POINTS, 7)
    client.send("at-limit", make_request(panda_core.joint_names, *states))
    assert client.spin_until(lambda: "at-limit" in client.responses)
    assert "at-limit" not in client.errors
    assert_answer(panda_core, client.responses["at-limit"], *states)


def test_singular_mass_matrix_answered_with_error_node_keeps_serving(ros_context, ros_rig):
    node = ros_test_utils.dynamics_node(ros_context, robot_description=singular_chain())
    client = ros_rig(node, rig_type=Client)
    assert node.serving_model is not None and node.serving_model.dynamics.dof == 2
    zeros = np.zeros((2, 2))
    for request_id in ("singular-1", "singular-2"):
        client.send(request_id, make_request(("j1", "j2"), zeros, zeros, np.ones((2, 2))))
    assert client.spin_until(lambda: {"singular-1", "singular-2"} <= set(client.errors))
    for request_id in ("singular-1", "singular-2"):
        assert "mass matrix is singular" in client.errors[request_id].message
        assert "j1" in client.errors[request_id].message
        assert list(client.responses[request_id].points) == []
