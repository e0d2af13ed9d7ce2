"""``sim_node``: the ROS 2 node ``robot_sim``, a torque-driven simulation of one URDF robot.

It integrates the forward dynamics of the model (:mod:`robot_dynamics_ros.core.simulation`, fixed
step ``1/rate``, 1 kHz by default) under the effort commands it receives, and publishes the
state. It stands in for a robot with effort-controlled joints (what an
``effort_controllers/JointGroupEffortController`` drives), for demos and tests.

Subscriptions
    ``~/effort_command`` (std_msgs/Float64MultiArray, reliable): applied torques (N·m / N), one
    per ``command_joints`` entry in that order (joints not listed get 0), or one per model
    joint in model order when ``command_joints`` is empty. A command with the wrong length or
    a non-finite value is refused (warning with the reason, counted in ``/diagnostics``) and
    the previous command stays. A command older than ``command_timeout`` is replaced by zero
    effort. Commands are clamped to the URDF effort limits (``clamp_to_effort_limits``).
Publications
    ``joint_states`` (sensor_msgs/JointState, reliable, like joint_state_broadcaster) at
    ``publish_rate``: every independent joint in model order, ``position`` (rad / m),
    ``velocity`` (rad/s / m/s), ``effort`` = the torque applied over the last step (N·m / N;
    the extra ``damping`` is a property of the simulated joint and not part of it); header
    stamp = the simulated time of the state (node clock at the start + simulated seconds; the
    node clock while frozen). ``/clock`` (rosgraph_msgs/Clock) with the same time before each
    joint_states when ``publish_clock`` is set: run the consumers with ``use_sim_time:=true``
    and they judge the stamps' age by simulated time, which a lockstep or lagging simulation
    lets fall behind the wall clock. ``/diagnostics`` at 1 Hz.

Timing: each ``publish_rate`` tick advances the simulation by as many fixed steps as wall time
has elapsed since the start (at most 50 ms worth; if the machine falls further behind, the
simulation slows down instead of taking huge steps, and the lag is reported). The command is
sampled once per tick (zero-order hold). With ``lockstep`` a tick advances one publish period
only once a command newer than the last joint_states has arrived (or ``command_timeout`` has
passed, then with zero effort): the controller then acts without delay on every state, as a
discrete-time controller at ``publish_rate``, and a busy machine slows the simulation down
instead of destabilising the loop. With ``wait_for_command`` the simulation stays frozen at
``initial_positions`` (still publishing) until the first valid command, so a controller that
starts late does not find the arm already fallen.
"""

from __future__ import annotations

from dataclasses import replace
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, clamp_to_limits
from robot_dynamics_ros.core.model_loading import ModelLoadError
from robot_dynamics_ros.core.simulation import INTEGRATORS, SimState, Simulator
from robot_dynamics_ros.ros.messages import to_float_array
from robot_dynamics_ros.ros.parameters import declare_from_spec, warn_params_files_not_applying
from robot_dynamics_ros.ros.spinning import destroyed_on_error, main_with_executor
from robot_dynamics_ros.server.runtime_stats import RejectionLog
from robot_dynamics_ros.server.serving import load_from_settings
from robot_dynamics_ros.server.settings import (
    SPEC_BY_NAME,
    ParamSpec,
    SettingsError,
    T,
    check_against_model,
    settings_from_values,
)

NODE_NAME = "robot_sim"
#: Longest stretch of simulated time one tick may catch up, s.
MAX_CATCH_UP = 0.05

#: The model parameters shared with the dynamics node (same names, types and meaning).
_SHARED = ("robot_description", "urdf_path", "robot", "locked_joints", "locked_positions",
           "gravity")

#: Descriptions that differ from the dynamics node's for the shared parameters.
_SIM_DESCRIPTIONS = {
    "robot_description": "URDF XML of the robot. First of robot_description, urdf_path, robot "
                         "that is set wins; one of them is required (no topic fallback).",
}

#: Every parameter of the simulator; all are read once at start (read-only).
SIM_PARAMETERS: tuple[ParamSpec, ...] = tuple(
    replace(SPEC_BY_NAME[name], read_only=True, model_source=False,
            description=_SIM_DESCRIPTIONS.get(name, SPEC_BY_NAME[name].description))
    for name in _SHARED
) + (
    replace(SPEC_BY_NAME["command_joints"], read_only=True,
            description="Order of the values in ~/effort_command (joints not listed get 0 "
                        "effort); empty = one value per model joint in model order."),
    replace(SPEC_BY_NAME["clamp_to_effort_limits"], read_only=True, default=True,
            description="Clamp commands to the URDF effort limits, as a drive would."),
    ParamSpec("rate", 1000.0, T.DOUBLE, "Integration rate (1 / fixed step), Hz.",
              read_only=True, float_range=(10.0, 100000.0)),
    ParamSpec("publish_rate", 250.0, T.DOUBLE,
              "Rate of joint_states (and of command sampling), Hz; at most rate.",
              read_only=True, float_range=(1.0, 10000.0)),
    ParamSpec("integrator", "semi_implicit", T.STRING,
              "Fixed-step integrator: semi_implicit (symplectic Euler) or rk4.",
              read_only=True, choices=INTEGRATORS),
    ParamSpec("damping", [], T.DOUBLE_ARRAY,
              "Extra viscous joint damping, N m s/rad (N s/m): empty = 0, one value = every "
              "joint, or one per model joint. Added to the URDF <dynamics damping>.",
              read_only=True),
    ParamSpec("initial_positions", [], T.DOUBLE_ARRAY,
              "Start positions in model joint order, rad / m; empty = 0 clipped into the "
              "joint limits.", read_only=True),
    ParamSpec("command_timeout", 0.2, T.DOUBLE,
              "A command older than this is replaced by zero effort, s (0 = never).",
              read_only=True, float_range=(0.0, 3600.0)),
    ParamSpec("wait_for_command", True, T.BOOL,
              "Stay frozen at initial_positions until the first valid command.",
              read_only=True),
    ParamSpec("lockstep", False, T.BOOL,
              "Advance one publish period only after a command newer than the last "
              "joint_states arrived (or command_timeout passed): no loop delay, at most real "
              "time; stamps are simulated time (see publish_clock).", read_only=True),
    ParamSpec("publish_clock", False, T.BOOL,
              "Publish the simulated time on /clock (before each joint_states), so that nodes "
              "run with use_sim_time:=true share it; then this node itself must not use "
              "sim time.", read_only=True),
    ParamSpec("position_limits", True, T.BOOL,
              "Inelastic end stops at the URDF position limits.", read_only=True),
)


class SimSetupError(ValueError):
    """The parameters do not give a model that can be simulated; the message is the reason."""


class SimNode(Node):
    """Simulates the robot named by the parameters under ``~/effort_command``."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        with destroyed_on_error(self):  # a refused start leaves no node on the graph
            self._set_up()

    def _set_up(self) -> None:
        """The parameters, the model, the simulator and the entities (from ``__init__``)."""
        self._logger = self.get_logger()
        for spec in SIM_PARAMETERS:
            declare_from_spec(self, spec)
        warn_params_files_not_applying(self)
        values = {spec.name: self._parameter_value(spec) for spec in SIM_PARAMETERS}
        self._dynamics, self._simulator, state = self._build(values)
        self._state: SimState = state
        self._dt = 1.0 / values["rate"]
        self._command_timeout = float(values["command_timeout"])
        self._clamp = bool(values["clamp_to_effort_limits"])
        self._running = not values["wait_for_command"]
        dof = self._dynamics.dof
        names = self._dynamics.joint_names
        command_joints = list(values["command_joints"])
        self._command_index = np.array(
            [names.index(name) for name in command_joints] if command_joints else range(dof),
            dtype=np.intp)
        self._command = np.zeros(dof)  # latest accepted command, model order, N m / N
        self._command_time: float | None = None  # monotonic receive time of it
        self._timed_out = False
        self._applied = np.zeros(dof)
        self._rejections = RejectionLog(period=1.0)
        self._steps = 0
        self._lag = 0.0  # simulated time dropped because the machine fell behind, s
        self._lockstep = bool(values["lockstep"])
        publish_rate = min(values["publish_rate"], values["rate"])
        self._steps_per_tick = max(1, round(values["rate"] / publish_rate))
        self._published_at = -math.inf  # monotonic time of the last joint_states
        self._wall_start: float | None = None
        self._epoch_ns = 0  # ROS time of simulated t = 0, ns
        if self._running:
            self._start_running()

        self._joint_state = JointState(name=list(names))
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._clock_pub = None
        if values["publish_clock"]:
            if self.get_parameter("use_sim_time").value:
                raise SimSetupError("publish_clock: this node is the clock source, it cannot "
                                    "also run with use_sim_time:=true")
            self._clock_pub = self.create_publisher(Clock, "/clock", reliable)
        self._joint_state_pub = self.create_publisher(JointState, "joint_states", reliable)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Float64MultiArray, "~/effort_command",
                                 self.effort_command_callback, reliable)
        publish_period = 1.0 / publish_rate
        self._tick_timer = self.create_timer(publish_period, self.tick_callback)
        self._diagnostics_timer = self.create_timer(1.0, self.diagnostics_callback)
        self._logger.info(
            f"simulating {self._dynamics.loaded.name}: {dof} joints, {values['integrator']} at "
            f"{values['rate']:g} Hz, joint_states at {1.0 / publish_period:g} Hz"
            + (", frozen until the first command" if not self._running else ""))

    # ------------------------------------------------------------------ setup
    def _parameter_value(self, spec: ParamSpec):
        """The parameter's value; the (empty-list) default when it stayed unset.

        (declare_from_spec cannot fill in an empty typed list on a read-only parameter.)
        """
        try:
            return self.get_parameter(spec.name).value
        except ParameterUninitializedException:
            return spec.default

    def _build(self, values: dict) -> tuple[RobotDynamics, Simulator, SimState]:
        """Model, integrator and initial state from the parameter values.

        :raises SimSetupError: with the reason.
        """
        try:
            settings = settings_from_values({name: values[name] for name in
                                             (*_SHARED, "command_joints")})
            if not settings.has_model_source:
                raise SimSetupError("no model: set robot, urdf_path or robot_description")
            dynamics = RobotDynamics(load_from_settings(settings), gravity=settings.gravity)
            check_against_model(settings, dynamics.joint_names, dynamics.frame_names())
        except (SettingsError, ModelLoadError, DynamicsError) as error:
            raise SimSetupError(str(error)) from error
        dof = dynamics.dof
        damping = np.asarray(values["damping"], dtype=float)
        if damping.size not in (0, 1, dof):
            raise SimSetupError(f"damping needs 0, 1 or {dof} values, got {damping.size}")
        lower = dynamics.joint_limits.position_lower  # continuous joints: ±inf
        upper = dynamics.joint_limits.position_upper
        try:
            simulator = Simulator(dynamics, values["integrator"],
                                  damping if damping.size else 0.0,
                                  (lower, upper) if values["position_limits"] else None)
        except ValueError as error:
            raise SimSetupError(str(error)) from error
        initial = np.asarray(values["initial_positions"], dtype=float)
        if initial.size == 0:
            initial = np.clip(np.zeros(dof), lower, upper)
        elif initial.size != dof or not np.isfinite(initial).all():
            raise SimSetupError(f"initial_positions needs {dof} finite values (model order: "
                                f"{', '.join(dynamics.joint_names)}), got {initial.tolist()}")
        elif ((initial < lower) | (initial > upper)).any():
            raise SimSetupError("initial_positions outside the joint limits")
        return dynamics, simulator, SimState(initial.copy(), np.zeros(dof))

    def _start_running(self) -> None:
        self._running = True
        self._wall_start = time.monotonic()
        self._epoch_ns = self.get_clock().now().nanoseconds - round(self._state.t * 1e9)

    # ------------------------------------------------------------------ callbacks
    def effort_command_callback(self, message: Float64MultiArray) -> None:
        """Accept a command (held until the next one or the timeout), or refuse it with why."""
        values = np.asarray(message.data, dtype=float)
        expected = self._command_index.size
        if values.size != expected:
            self._reject("wrong_length", f"~/effort_command has {values.size} values, "
                         f"expected {expected} (command_joints order)")
            return
        if not np.isfinite(values).all():
            self._reject("non_finite", "~/effort_command has non-finite values")
            return
        command = np.zeros(self._dynamics.dof)
        command[self._command_index] = values
        self._command = command
        self._command_time = time.monotonic()
        if self._timed_out:
            self._timed_out = False
            self._logger.info("effort commands resumed")
        if not self._running:
            self._start_running()
            self._logger.info("first command received: simulation running")

    def _applied_torque(self, now: float) -> np.ndarray:
        if self._command_time is None:
            return np.zeros(self._dynamics.dof)
        if self._command_timeout and now - self._command_time > self._command_timeout:
            if not self._timed_out:
                self._timed_out = True
                self._logger.warning(f"no effort command for more than {self._command_timeout}"
                                     " s: applying zero effort")
            return np.zeros(self._dynamics.dof)
        if not self._clamp:
            return self._command
        return clamp_to_limits(self._command, self._dynamics.effort_limits)[0]

    def tick_callback(self) -> None:
        """Advance in fixed steps (to wall time, or one tick in lockstep); publish the state."""
        now = time.monotonic()
        if self._running:
            if self._lockstep:
                fresh = (self._command_time is not None
                         and self._command_time > self._published_at)
                if not fresh and not (self._command_timeout and now - self._published_at
                                      > self._command_timeout):
                    return  # wait for the controller's answer to the last state
                tau = self._applied_torque(now)
                due = self._steps_per_tick
            else:
                tau = self._applied_torque(now)
                due = int((now - self._wall_start) / self._dt) - self._steps
                limit = max(1, int(MAX_CATCH_UP / self._dt))
                if due > limit:
                    self._lag += (due - limit) * self._dt
                    self._wall_start += (due - limit) * self._dt
                    due = limit
            try:
                for _ in range(due):
                    self._state = self._simulator.step(self._state, tau, self._dt)
            except (DynamicsError, ValueError) as error:
                self._logger.error(f"simulation stopped: {error}")
                self._running = False
                self._wall_start = None
                return
            self._steps += due
            self._applied = tau
            stamp = Time(nanoseconds=self._epoch_ns + round(self._state.t * 1e9)).to_msg()
        else:
            stamp = self.get_clock().now().to_msg()
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=stamp))
        message = self._joint_state
        message.header.stamp = stamp
        message.position = to_float_array(self._state.q)
        message.velocity = to_float_array(self._state.v)
        message.effort = to_float_array(self._applied)
        self._joint_state_pub.publish(message)
        self._published_at = time.monotonic()

    def _reject(self, reason: str, detail: str) -> None:
        suppressed = self._rejections.reject(reason)
        if suppressed is not None:
            more = f" ({suppressed} more since the last report)" if suppressed else ""
            self._logger.warning(f"rejected {reason}: {detail}{more}")

    def diagnostics_callback(self) -> None:
        """Publish /diagnostics: simulated time, lag, command age, rejections."""
        now = time.monotonic()
        age = now - self._command_time if self._command_time is not None else math.nan
        status = DiagnosticStatus(name=f"{self.get_name()}: simulation",
                                  hardware_id=self._dynamics.loaded.name)
        if not self._running:
            status.level, status.message = DiagnosticStatus.WARN, "frozen: waiting for a command"
        elif self._timed_out:
            status.level, status.message = DiagnosticStatus.WARN, "command timed out: zero effort"
        else:
            status.level, status.message = DiagnosticStatus.OK, "running"
        values = {"sim_time_s": round(self._state.t, 4), "steps": self._steps,
                  "lag_s": round(self._lag, 4), "command_age_s": round(age, 4)}
        for reason, count in sorted(self._rejections.counts.items()):
            values[f"rejected.{reason}"] = count
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    @property
    def state(self) -> SimState:
        """The current simulated state (model joint order)."""
        return self._state

    @property
    def rejection_counts(self) -> dict[str, int]:
        """Refused commands counted by reason."""
        return dict(self._rejections.counts)


def main(args: list[str] | None = None) -> int:
    """Run the simulator until SIGINT/SIGTERM (``ros2 run robot_dynamics_ros sim_node``).

    Exit status 1 (reason on stderr) when the model or the parameters cannot be used.
    """
    return main_with_executor(SimNode, "sim_node", args, default="single",
                              setup_errors=(SimSetupError, SettingsError))


if __name__ == "__main__":
    sys.exit(main())
