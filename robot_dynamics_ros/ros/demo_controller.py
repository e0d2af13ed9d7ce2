"""The demo's controller node: gravity hold, fall, computed-torque tracking (``make demo``).

An rclpy node that closes the loop between the simulator ``robot_sim``
(:mod:`robot_dynamics_ros.ros.sim_node`) and the dynamics node ``robot_dynamics``:

1. **hold**: forwards ``/robot_dynamics/gravity/command`` (g(q) of the measured state) to
   ``/robot_sim/effort_command``;
2. **fall**: sends zero torque;
3. **track**: publishes ``/robot_dynamics/reference`` from a quintic from the fallen state back
   to the start pose, and sends ``~/inverse_dynamics/command`` (M q̈_d + c + g, measured mode)
   plus a small joint PD.

The orchestration (starting the nodes, evaluating the phases, the plot) is
:mod:`robot_dynamics_ros.tools.demo`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

#: Default (unscaled) phase durations, s.
HOLD_TIME, FALL_TIME, MOVE_TIME, SETTLE_TIME = 3.0, 0.8, 3.0, 1.0
STATE_PERIOD = 1.0 / 250.0  # s, simulated time between two joint_states (publish_rate)


@dataclass
class RobotSetup:
    """What the two nodes need for one robot: params sections and the start pose."""

    name: str
    joint_names: tuple[str, ...]
    start: np.ndarray
    locked_joints: list[str] = field(default_factory=list)
    locked_positions: list[float] = field(default_factory=list)
    dynamics_params: dict = field(default_factory=dict)


def quintic(start: np.ndarray, start_velocity: np.ndarray, goal: np.ndarray,
            duration: float, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration of a quintic at time ``t`` (s).

    It goes from (``start``, ``start_velocity``, zero acceleration) to (``goal``, 0, 0) in
    ``duration`` s and holds the goal afterwards.
    """
    if t >= duration:
        zeros = np.zeros_like(goal)
        return goal.copy(), zeros, zeros
    t = max(t, 0.0)
    T = duration  # noqa: N806 - the usual symbol
    q0, v0, d = start, start_velocity, goal - start
    # q(t) = q0 + v0 t + c3 t^3 + c4 t^4 + c5 t^5 with q(T) = goal, q'(T) = 0, q''(T) = 0.
    c3 = (10 * d - 6 * v0 * T) / T ** 3
    c4 = (-15 * d + 8 * v0 * T) / T ** 4
    c5 = (6 * d - 3 * v0 * T) / T ** 5
    position = q0 + v0 * t + c3 * t ** 3 + c4 * t ** 4 + c5 * t ** 5
    velocity = v0 + 3 * c3 * t ** 2 + 4 * c4 * t ** 3 + 5 * c5 * t ** 4
    acceleration = 6 * c3 * t + 12 * c4 * t ** 2 + 20 * c5 * t ** 3
    return position, velocity, acceleration


def pd_gains(joint_count: int, inertia_diagonal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Small joint PD: 1.5 Hz bandwidth, critically damped for each joint's own inertia.

    ``Kp = I ω²``, ``Kd = 2 I ω`` with ``ω = 2π·1.5 rad/s`` and ``I`` the diagonal of the mass
    matrix at the start pose: slow next to the loop delay (4 to 12 ms), so it stays stable, and
    it only corrects the residual of the feedforward.
    """
    omega = 2 * np.pi * 1.5
    inertia = np.maximum(inertia_diagonal, 1e-3)
    return inertia * omega ** 2, 2 * inertia * omega


class DemoController:
    """The demo's controller node ``demo_controller``; all logic runs in its callbacks.

    Subscribes ``joint_states`` (the simulator's), ``/robot_dynamics/gravity/command`` and
    ``/robot_dynamics/inverse_dynamics/command``; publishes ``/robot_sim/effort_command``
    (N m, ``setup.joint_names`` order) and ``/robot_dynamics/reference``. It records
    ``samples`` (t [s, simulated], q [rad], applied effort [N m]) and ``desired``
    (t, q_d) for the caller to evaluate and plot. ``node`` is the rclpy node to spin.
    """

    def __init__(self, context, setup: RobotSetup, scale: float):
        self.node = Node("demo_controller", context=context)
        self.setup = setup
        self.dof = len(setup.joint_names)
        locked = dict(zip(setup.locked_joints, setup.locked_positions or
                          [0.0] * len(setup.locked_joints), strict=True))
        dynamics = RobotDynamics(load_model(robot=setup.name, locked_joints=locked))
        self.kp, self.kd = pd_gains(self.dof, np.diag(dynamics.mass_matrix(setup.start)))
        self.hold_time, self.fall_time = HOLD_TIME * scale, FALL_TIME * scale
        self.move_time, self.settle_time = MOVE_TIME * scale, SETTLE_TIME * scale
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._effort_pub = self.node.create_publisher(Float64MultiArray,
                                                      "/robot_sim/effort_command", reliable)
        self._reference_pub = self.node.create_publisher(JointTrajectory,
                                                         "/robot_dynamics/reference", reliable)
        self.node.create_subscription(JointState, "joint_states", self.joint_states_callback,
                                      reliable)
        self.node.create_subscription(Float64MultiArray, "/robot_dynamics/gravity/command",
                                      self.gravity_callback, reliable)
        self.node.create_subscription(Float64MultiArray,
                                      "/robot_dynamics/inverse_dynamics/command",
                                      self.inverse_callback, reliable)
        self.phase = "startup"
        self.t0: int | None = None  # demo clock origin: stamp (ns) of the state held first
        self.q = self.v = None
        self.samples: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, q, applied effort)
        self.desired: list[tuple[float, np.ndarray]] = []  # (t, q_d) in the tracking phase
        self.phase_start: dict[str, float] = {}
        self.hold_pose: np.ndarray | None = None
        self.track_from: tuple[np.ndarray, np.ndarray] | None = None
        self.gravity_commands = 0
        self.first_track_state = False
        self.state_stamp_ns: int | None = None  # header stamp of the latest joint_states
        self.state_received: float | None = None  # monotonic receive time of that state
        self.latencies: list[float] = []  # wall s, from receiving a state to a command sent

    # ------------------------------------------------------------------ helpers
    def now(self) -> float:
        """Seconds on the demo clock: simulated time of the latest state since the hold began."""
        if self.t0 is None or self.state_stamp_ns is None:
            return 0.0
        return (self.state_stamp_ns - self.t0) * 1e-9

    def _send(self, torques) -> None:
        if self.state_received is not None:
            self.latencies.append(time.monotonic() - self.state_received)
        self._effort_pub.publish(Float64MultiArray(data=[float(x) for x in torques]))

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_start[phase] = self.now()

    def _advance(self) -> None:
        t = self.now()
        if self.phase == "hold" and t - self.phase_start["hold"] >= self.hold_time:
            self._enter("fall")
        elif self.phase == "fall" and t - self.phase_start["fall"] >= self.fall_time:
            self.track_from = (self.q.copy(), self.v.copy())
            self._enter("track")
            self.first_track_state = True
        elif self.phase == "track" and (t - self.phase_start["track"]
                                         >= self.move_time + self.settle_time):
            self._enter("done")

    def desired_state(self, ahead: float = 0.0):
        """(q_d, v_d, a_d) of the tracking trajectory at the latest state's time + ``ahead`` s."""
        start, start_velocity = self.track_from
        return quintic(start, start_velocity, self.setup.start, self.move_time,
                       self.now() + ahead - self.phase_start["track"])

    # ------------------------------------------------------------------ callbacks
    def joint_states_callback(self, message) -> None:
        """Record the state; in the fall phase send zeros, in tracking publish the reference.

        The reference is published one state period ahead (for the next state's time), so it
        is in the dynamics node before the state it belongs to: each ``~/inverse_dynamics``
        then answers a state with that state's q̈_d, and every state gets a command (the
        simulator runs in lockstep).
        """
        if len(message.position) != self.dof or list(message.name) != list(
                self.setup.joint_names):
            return
        self.q = np.array(message.position)
        self.state_received = time.monotonic()
        stamp = message.header.stamp
        self.state_stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        self.v = np.array(message.velocity)
        if self.t0 is None:
            return
        self.samples.append((self.now(), self.q.copy(), np.array(message.effort)))
        self._advance()
        if self.phase == "fall":
            self._send(np.zeros(self.dof))
        elif self.phase == "track":
            self.desired.append((self.now(), self.desired_state()[0]))
            q_d, v_d, a_d = self.desired_state(ahead=STATE_PERIOD)
            reference = JointTrajectory(joint_names=list(self.setup.joint_names))
            reference.points = [JointTrajectoryPoint(
                positions=[float(x) for x in q_d], velocities=[float(x) for x in v_d],
                accelerations=[float(x) for x in a_d])]
            self._reference_pub.publish(reference)

    def gravity_callback(self, message) -> None:
        """Hold phase (and startup): forward g(q) to the simulator."""
        self.gravity_commands += 1
        if self.phase == "startup" and self.q is not None:
            self.t0 = self.state_stamp_ns
            self.hold_pose = self.q.copy()
            self._enter("hold")
        if self.phase == "hold":
            self._send(message.data)
        elif self.phase == "track" and self.first_track_state:
            # No reference reached the dynamics node before this first tracking state, so no
            # ~/inverse_dynamics answers it: g(q) + PD once (q̈_d(0) = 0 anyway).
            self.first_track_state = False
            self._send(np.asarray(message.data) + self._feedback())

    def inverse_callback(self, message) -> None:
        """Tracking phase: feedforward M q̈_d + c + g plus the PD on the latest state."""
        if self.phase != "track" or self.q is None or self.first_track_state:
            return
        self._send(np.asarray(message.data) + self._feedback())

    def _feedback(self) -> np.ndarray:
        q_d, v_d, _ = self.desired_state()
        return self.kp * (q_d - self.q) + self.kd * (v_d - self.v)
