"""``dynamics_node``: the ROS 2 node ``robot_dynamics`` (topics, parameters, diagnostics).

Thin layer: it converts messages and parameters and hands the numbers to the ROS-free core
(:mod:`robot_dynamics_ros.core.dynamics`). Interface (names relative to the node, ``~`` =
``/robot_dynamics`` by default; every name can be remapped):

Subscriptions
    ``joint_states`` (sensor_msgs/JointState, sensor-data QoS: best effort, so reliable and
    best-effort publishers both reach it), ``~/reference`` and ``~/trajectory``
    (trajectory_msgs/JointTrajectory), ``~/tip_wrench`` (geometry_msgs/WrenchStamped),
    ``~/forward_dynamics/request`` (JointTrajectory, reliable keep-all),
    ``robot_description`` (std_msgs/String, transient local) when no parameter names a model.
Publications
    ``~/gravity``, ``~/inverse_dynamics``, ``~/coriolis`` (JointState, ``effort`` in N·m / N),
    ``~/gravity/command``, ``~/inverse_dynamics/command`` (Float64MultiArray in
    ``command_joints`` order), ``~/mass_matrix`` (Float64MultiArray, 2-D layout),
    ``~/trajectory_with_effort`` (JointTrajectory), ``~/forward_dynamics/response``
    (JointTrajectory), ``~/forward_dynamics/error`` (diagnostic_msgs/DiagnosticStatus),
    ``~/residual`` (JointState, ``effort`` = measured effort − model torque, N·m / N, for the
    joints whose effort joint_states carry; see :meth:`DynamicsNode._publish_residual`),
    ``/diagnostics`` (DiagnosticArray).
"""

from __future__ import annotations

import functools
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.core.dynamics import DynamicsError, TipWrench, clamp_to_limits
from robot_dynamics_ros.core.identification import AccelerationFilter, ResidualRms
from robot_dynamics_ros.core.model_loading import ModelLoadError
from robot_dynamics_ros.ros.messages import (
    PointFieldError,
    matrix_message,
    set_point_field,
    stack_point_field,
    to_float_array,
)
from robot_dynamics_ros.ros.qos import (
    joint_states_qos,
    request_qos,
    robot_description_qos,
    stream_qos,
)
from robot_dynamics_ros.ros.spinning import main_with_executor
from robot_dynamics_ros.server.parameters import (
    MODEL_SOURCE_PARAMETERS,
    PARAMETERS,
    Settings,
    SettingsError,
    settings_from_values,
)
from robot_dynamics_ros.server.runtime_stats import LatencyWindow, RateMeter, RejectionLog
from robot_dynamics_ros.server.serving import ServingModel, build_serving_model, load_from_settings

NODE_NAME = "robot_dynamics"


class RequestError(ValueError):
    """A request or trajectory that cannot be answered; the message is the reason."""


def guarded(callback):
    """Last-resort guard of a callback: an unexpected exception is logged, never raised.

    Known bad input is handled inside the callbacks with a reason; this only keeps a bug from
    taking the node (and the torque loop) down. Forward-dynamics requests still get an error
    response.
    """
    @functools.wraps(callback)
    def wrapper(self, message=None):
        try:
            return callback(self, message) if message is not None else callback(self)
        except Exception as error:  # noqa: BLE001 - the node must keep serving
            self._reject("internal_error", f"{callback.__name__}: {type(error).__name__}: "
                         f"{error}")
            if callback.__name__ == "forward_dynamics_callback":
                self._answer_error(message, f"internal error: {type(error).__name__}: {error}")
    return wrapper


def declare_from_spec(node: Node, spec) -> None:
    """Declare one parameter from its spec; empty-list defaults are declared with their type.

    (rclpy would type an empty-list default as BYTE_ARRAY and then refuse every string list.)
    """
    if isinstance(spec.default, list) and not spec.default:
        declared = node.declare_parameter(spec.name, spec.type, spec.descriptor())
        if declared.type_ == Parameter.Type.NOT_SET:
            node.set_parameters([Parameter(spec.name, spec.type, [])])
    else:
        node.declare_parameter(spec.name, spec.default, spec.descriptor())


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class DynamicsNode(Node):
    """Publishes gravity and inverse-dynamics torques and serves forward dynamics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._logger = self.get_logger()
        for spec in PARAMETERS:
            declare_from_spec(self, spec)
        self._rejections = RejectionLog(period=1.0)
        self._warned_unknown: set[str] = set()
        self._input_rate, self._output_rate = RateMeter(), RateMeter()
        self._compute_latency = LatencyWindow()
        self._serving: ServingModel | None = None
        self._model_error = ""
        self._pending: tuple[Settings, ServingModel | None] | None = None
        self._last_joint_state_time: float | None = None
        self._stale = False
        self._reference = None  # (receive time, positions, velocities, accelerations, mask)
        self._tip_wrench: tuple[float, TipWrench] | None = None
        #: The latest URDF received on robot_description (None before the first).
        self._description: str | None = getattr(self, "_description", None)
        self._fd_requests = self._fd_errors = 0
        #: (serving model, q̈ filter, residual RMS window) of ~/residual; new per serving model.
        self._residual_state: tuple[ServingModel, AccelerationFilter, ResidualRms] | None = None

        self._settings = self._initial_settings()
        depth = self._settings.qos_depth
        reliable, keep_all, sensor = stream_qos(depth), request_qos(), joint_states_qos(depth)

        self._gravity_pub = self.create_publisher(JointState, "~/gravity", reliable)
        self._inverse_pub = self.create_publisher(JointState, "~/inverse_dynamics", reliable)
        self._coriolis_pub = self.create_publisher(JointState, "~/coriolis", reliable)
        self._residual_pub = self.create_publisher(JointState, "~/residual", reliable)
        self._mass_matrix_pub = self.create_publisher(Float64MultiArray, "~/mass_matrix",
                                                      reliable)
        self._gravity_command_pub = self.create_publisher(Float64MultiArray,
                                                          "~/gravity/command", reliable)
        self._inverse_command_pub = self.create_publisher(Float64MultiArray,
                                                          "~/inverse_dynamics/command", reliable)
        self._trajectory_pub = self.create_publisher(JointTrajectory, "~/trajectory_with_effort",
                                                     keep_all)
        self._fd_response_pub = self.create_publisher(JointTrajectory,
                                                      "~/forward_dynamics/response", keep_all)
        self._fd_error_pub = self.create_publisher(DiagnosticStatus, "~/forward_dynamics/error",
                                                   keep_all)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

        self.create_subscription(
            JointState, "joint_states", self.joint_states_callback, sensor,
            qos_overriding_options=QoSOverridingOptions.with_default_policies(),
        )
        self.create_subscription(JointTrajectory, "~/reference", self.reference_callback,
                                 reliable)
        self.create_subscription(JointTrajectory, "~/trajectory", self.trajectory_callback,
                                 keep_all)
        self.create_subscription(WrenchStamped, "~/tip_wrench", self.tip_wrench_callback,
                                 reliable)
        self.create_subscription(JointTrajectory, "~/forward_dynamics/request",
                                 self.forward_dynamics_callback, keep_all)
        self.create_subscription(String, "robot_description", self.robot_description_callback,
                                 robot_description_qos())

        self._gravity_msg = JointState()
        self._inverse_msg = JointState()
        self._coriolis_msg = JointState()
        self._residual_msg = JointState()
        self._gravity_command_msg = Float64MultiArray()
        self._inverse_command_msg = Float64MultiArray()
        #: Torque outputs are published only while True (a lifecycle variant clears it when
        #: inactive); every torque output is multiplied by :meth:`output_gain`.
        self._outputs_enabled = True
        if self.load_model_at_start:
            self.load_initial_model()

        # Like robot_state_publisher: parameter callbacks only after the initial setup.
        self.add_on_set_parameters_callback(self.validate_parameters_callback)
        self.add_post_set_parameters_callback(self.apply_parameters_callback)
        self._stale_timer = self.create_timer(0.02, self.stale_check_callback)
        self._diagnostics_timer = self.create_timer(self._settings.diagnostics_period,
                                                    self.diagnostics_callback)

    #: Subclasses (the lifecycle node) set False and call :meth:`load_initial_model` later.
    load_model_at_start = True

    # ------------------------------------------------------------------ model and parameters
    def load_initial_model(self) -> bool:
        """Load the model the parameters name; False (with the reason logged) if that fails."""
        if not self._settings.has_model_source:
            self._logger.info("no robot model parameter set: waiting for robot_description")
            return False
        try:
            self._install(build_serving_model(load_from_settings(self._settings),
                                              self._settings))
        except (ModelLoadError, SettingsError, DynamicsError) as error:
            self._model_error = str(error)
            self._logger.error(f"cannot load the robot model: {error}; waiting for a valid "
                               "model on the robot_description topic or in the parameters")
            return False
        return True

    def output_gain(self, now: float) -> float:
        """Factor applied to every torque output at time ``now`` (s, monotonic); 1 here."""
        return 1.0

    def _parameter_values(self) -> dict:
        return {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}

    def _initial_settings(self) -> Settings:
        """The validated start-up parameters.

        :raises SettingsError: an invalid value; the node does not start (``main`` exits with
            status 1 and the reason) rather than serve with settings nobody asked for.
        """
        try:
            return settings_from_values(self._parameter_values())
        except SettingsError as error:
            self._logger.fatal(f"invalid parameters, not starting: {error}")
            raise

    def _install(self, serving: ServingModel) -> None:
        previous = self._serving
        self._serving = serving
        self._model_error = ""
        # A reference or tip wrench was given for the previous model's joints and frames: it
        # must not be applied to another robot (different joints, or same count, other meaning).
        if previous is not None and (self._reference is not None or self._tip_wrench is not None):
            self._logger.warning("new robot model: the stored ~/reference and ~/tip_wrench are "
                                 "dropped; send them again for the new model")
        self._reference = None
        self._tip_wrench = None
        self._set_output_names(serving)
        dynamics = serving.dynamics
        self._logger.info(
            f"serving {serving.loaded.name} ({serving.loaded.source}): {dynamics.dof} joints, "
            f"nq={dynamics.model.nq}, nv={dynamics.model.nv}"
        )
        for warning in serving.loaded.warnings:
            self._logger.warning(f"model: {warning}")

    def _set_output_names(self, serving: ServingModel) -> None:
        names = list(serving.joint_names)
        for message in (self._gravity_msg, self._inverse_msg, self._coriolis_msg):
            message.name = names

    @property
    def serving_model(self) -> ServingModel | None:
        """The model being served (None while waiting for one)."""
        return self._serving

    def validate_parameters_callback(self, parameters: list[Parameter]) -> SetParametersResult:
        """Refuse a parameter change (with the reason) unless the result is fully valid."""
        values = self._parameter_values()
        values.update({parameter.name: parameter.value for parameter in parameters})
        try:
            settings = settings_from_values(values)
            serving = self._serving
            candidate = None
            reload = any(parameter.name in MODEL_SOURCE_PARAMETERS for parameter in parameters)
            if reload and settings.has_model_source:
                candidate = build_serving_model(load_from_settings(settings), settings, serving,
                                                time.monotonic())
            elif reload and serving is not None:
                loaded = load_from_settings(settings, serving.loaded.urdf_xml)
                candidate = build_serving_model(loaded, settings, serving, time.monotonic())
            elif serving is not None:
                candidate = build_serving_model(serving.loaded, settings, serving,
                                                time.monotonic())
            elif not settings.has_model_source and self._description is not None:
                # No model yet because the last robot_description was refused with the old
                # settings: try it again with the new ones (robot_state_publisher latches it
                # once; without this the node would wait for ever).
                candidate = build_serving_model(
                    load_from_settings(settings, self._description), settings)
        except (SettingsError, ModelLoadError, DynamicsError, ValueError) as error:
            self._logger.warning(f"parameter change refused: {error}")
            return SetParametersResult(successful=False, reason=str(error))
        self._pending = (settings, candidate)
        return SetParametersResult(successful=True)

    def apply_parameters_callback(self, parameters: list[Parameter]) -> None:
        """Apply what :meth:`validate_parameters_callback` accepted."""
        if self._pending is None:
            return
        settings, candidate = self._pending
        self._pending = None
        self._settings = settings
        if candidate is not None:
            if self._serving is None or candidate.loaded is not self._serving.loaded:
                self._install(candidate)
            else:
                self._serving = candidate
        names = ", ".join(parameter.name for parameter in parameters)
        self._logger.info(f"parameters applied: {names}")

    @guarded
    def robot_description_callback(self, message: String) -> None:
        """Replace the model with a new URDF from the topic, or keep the old one and say why."""
        self._description = message.data  # kept: a later parameter fix can use it
        if self._settings.has_model_source:
            self._logger.info("robot_description received but a parameter names the model; "
                              "ignored", once=True)
            return
        try:
            loaded = load_from_settings(self._settings, message.data)
            serving = build_serving_model(loaded, self._settings, self._serving,
                                          time.monotonic())
        except (ModelLoadError, SettingsError, DynamicsError, ValueError) as error:
            self._model_error = f"robot_description refused: {error}"
            keeps = "the previous model keeps serving" if self._serving else "no model yet"
            self._logger.error(f"robot_description refused ({keeps}): {error}")
            return
        self._install(serving)

    # ------------------------------------------------------------------ helpers
    def _reject(self, reason: str, detail: str) -> None:
        suppressed = self._rejections.reject(reason)
        if suppressed is not None:
            more = f" ({suppressed} more since the last report)" if suppressed else ""
            self._logger.warning(f"rejected {reason}: {detail}{more}")

    def _finalise(self, serving: ServingModel, torques: np.ndarray, what: str):
        """Clamp to effort limits and refuse non-finite numbers; None means do not publish."""
        if not self._outputs_enabled:
            return None
        gain = self.output_gain(time.monotonic())
        if gain != 1.0:
            torques = torques * gain
        # One reduction on the 1 kHz path: max |τ| is NaN or inf exactly when some τ is, and
        # when it is within the smallest effort limit nothing can saturate.
        peak = float(np.abs(torques).max()) if torques.size else 0.0
        if not math.isfinite(peak):
            self._reject("non_finite_output", f"{what} torques were not finite; not published")
            return None
        if serving.settings.clamp_to_effort_limits and peak > serving.smallest_effort_limit:
            torques, saturated = clamp_to_limits(torques, serving.effort_limits)
            if saturated.any():
                serving.saturation_counts[saturated] += 1
        return torques

    def _publish_joint_torques(self, serving, message, publisher, command_publisher,
                               command_message, torques, stamp) -> None:
        message.header.stamp = stamp
        message.effort = to_float_array(torques)
        publisher.publish(message)
        if serving.command_index is not None:
            command_message.data = to_float_array(torques[serving.command_index])
            command_publisher.publish(command_message)
        self._output_rate.tick()

    def _active_tip_wrench(self, now: float) -> TipWrench | None:
        if self._tip_wrench is None:
            return None
        received, wrench = self._tip_wrench
        timeout = self._settings.tip_wrench_timeout
        if timeout and now - received > timeout:
            return None
        return wrench

    def _active_reference(self, now: float):
        if self._reference is None:
            return None
        timeout = self._settings.reference_timeout
        if timeout and now - self._reference[0] > timeout:
            return None
        return self._reference

    def _inverse_torques(self, serving: ServingModel, q, v, a, now: float) -> np.ndarray:
        dynamics = serving.dynamics
        torques = dynamics.inverse_dynamics(q, v, a, self._active_tip_wrench(now))
        if serving.settings.subtract_gravity:
            torques -= dynamics.gravity_torques(q)
        return torques

    # ------------------------------------------------------------------ joint states
    @guarded
    def joint_states_callback(self, message: JointState) -> None:
        """Merge a joint_states message and publish g(q) (and τ_ff in measured mode)."""
        serving = self._serving
        if serving is None:
            self._reject("no_model", f"no robot model yet ({self._model_error or 'waiting'})")
            return
        started = time.perf_counter()
        update = serving.merger.update(message.name, message.position, message.velocity,
                                       message.effort, _stamp_ns(message.header.stamp))
        if not update.accepted and update.reason == "stamp_backwards" and self._stale:
            # Silent for longer than stale_timeout, now older stamps: a restarted source (or a
            # reset sim clock). Start the ordering afresh instead of refusing it forever.
            self._logger.warning(f"joint_states stamps restarted after a stale period: "
                                 f"{update.detail}; ordering reset")
            serving.merger.reset_stamps()
            update = serving.merger.update(message.name, message.position, message.velocity,
                                           message.effort, _stamp_ns(message.header.stamp))
        if not update.accepted:
            self._reject(update.reason, update.detail)
            return
        self._input_rate.tick()
        now = time.monotonic()
        if update.unknown_names:
            new = [name for name in update.unknown_names if name not in self._warned_unknown]
            if new and len(self._warned_unknown) < 10_000:
                self._warned_unknown.update(new)
                shown = ", ".join(new[:10]) + (" ..." if len(new) > 10 else "")
                self._logger.warning(f"joint_states names not in the model are ignored: {shown}")
        if not update.matched:
            return  # only other robots' joints: not fresh data about this one, nothing to say
        self._last_joint_state_time = now
        if self._stale:
            self._stale = False
            self._logger.info("joint_states fresh again: torque outputs resume")
        if not self._outputs_enabled:
            return  # inactive (lifecycle): the state is kept up to date, nothing is published
        merger = serving.merger
        if not merger.complete:
            self._reject("incomplete", "waiting for joints never seen yet: "
                         + ", ".join(merger.missing_names()))
            return
        if serving.ramp is not None:
            serving.advance_payload_ramp(now)
        dynamics = serving.dynamics
        q, v = merger.positions, merger.velocities
        stamp = message.header.stamp
        gravity = self._finalise(serving, dynamics.gravity_torques(q), "gravity")
        if gravity is not None:
            self._publish_joint_torques(serving, self._gravity_msg, self._gravity_pub,
                                        self._gravity_command_pub, self._gravity_command_msg,
                                        gravity, stamp)
        settings = serving.settings
        if settings.feedforward_state == "measured":
            reference = self._active_reference(now)
            if reference is not None:
                self._publish_inverse(serving, q, v, reference[3], stamp, now)
        # Asked of rcl per message (~1.5 us each) so that a new subscriber gets the very next
        # output; a cached answer would miss the messages right after it subscribes.
        if settings.publish_coriolis or self._coriolis_pub.get_subscription_count():
            coriolis = dynamics.coriolis_torques(q, v)
            if np.isfinite(coriolis).all():
                self._coriolis_msg.header.stamp = stamp
                self._coriolis_msg.effort = to_float_array(coriolis)
                self._coriolis_pub.publish(self._coriolis_msg)
        if len(message.effort) and (settings.publish_residual
                                    or self._residual_pub.get_subscription_count()):
            self._publish_residual(serving, q, v, stamp, now)
        if settings.publish_mass_matrix or self._mass_matrix_pub.get_subscription_count():
            mass = dynamics.mass_matrix(q)
            if np.isfinite(mass).all():
                self._mass_matrix_pub.publish(matrix_message(mass))
        self._compute_latency.record(time.perf_counter() - started)

    def _publish_residual(self, serving: ServingModel, q, v, stamp, now: float) -> None:
        """Publish ``~/residual``: measured effort − model torque, for joints with a known effort.

        Model torque = inverse dynamics of the served model (payload and friction included, no
        tip wrench, no gravity subtraction, no clamping) at the measured ``q``, ``q̇`` and
        ``q̈ = 0``, or with ``residual.acceleration_filter`` the estimate of
        :class:`~robot_dynamics_ros.core.identification.AccelerationFilter` (backward difference of
        ``q̇`` between messages, header stamps as time, first-order low-pass with time constant
        ``residual.filter_time_constant``). Filter and RMS window restart with a new model or
        parameter change.
        """
        settings = serving.settings
        state = self._residual_state
        if state is None or state[0] is not serving:
            dof = serving.dynamics.dof
            state = (serving, AccelerationFilter(dof, settings.residual_filter_time_constant),
                     ResidualRms(dof, settings.residual_rms_window))
            self._residual_state = state
        _, acceleration_filter, rms = state
        if settings.residual_acceleration_filter:
            time_s = _stamp_ns(stamp) * 1e-9 or now
            accelerations = acceleration_filter.update(time_s, v)
        else:
            accelerations = np.zeros(serving.dynamics.dof)
        known = serving.merger.efforts_known
        residual = serving.merger.efforts - serving.dynamics.inverse_dynamics(q, v,
                                                                              accelerations)
        if not np.isfinite(residual[known]).all():
            self._reject("non_finite_output", "residual not finite; not published")
            return
        rms.record(residual, known)
        self._residual_msg.header.stamp = stamp
        self._residual_msg.name = [name for name, has_effort
                                   in zip(serving.joint_names, known, strict=True) if has_effort]
        self._residual_msg.effort = to_float_array(residual[known])
        self._residual_pub.publish(self._residual_msg)

    def _publish_inverse(self, serving, q, v, a, stamp, now) -> None:
        torques = self._finalise(serving, self._inverse_torques(serving, q, v, a, now),
                                 "inverse dynamics")
        if torques is not None:
            self._publish_joint_torques(serving, self._inverse_msg, self._inverse_pub,
                                        self._inverse_command_pub, self._inverse_command_msg,
                                        torques, stamp)

    # ------------------------------------------------------------------ reference & trajectory
    def _trajectory_arrays(self, serving: ServingModel, message: JointTrajectory,
                           require_all: bool, effort_required: bool = False,
                           fields=("positions", "velocities", "accelerations")):
        """Validate a JointTrajectory and stack the wanted point ``fields`` in model order.

        :return: ``(columns, targets, arrays, mask)``: message columns of model joints, their
            model indices, field → (N, dof) array (zeros for a field absent from every point
            and for joints the message lacks), and the mask of model joints present.
        :raises RequestError: with the reason.
        """
        points = message.points
        names = list(message.joint_names)
        if not points:
            raise RequestError("no points")
        if not names:
            raise RequestError("no joint_names")
        if len(set(names)) != len(names):
            raise RequestError("duplicate joint_names")
        index_of = serving.merger.index_of
        ignored = serving.merger.ignored_names
        unknown = [name for name in names if name not in index_of and name not in ignored]
        if unknown:
            raise RequestError("unknown joint names: " + ", ".join(unknown))
        columns = [i for i, name in enumerate(names) if name in index_of]
        targets = np.array([index_of[names[i]] for i in columns], dtype=np.intp)
        dof = serving.dynamics.dof
        mask = np.zeros(dof, dtype=bool)
        mask[targets] = True
        if require_all and not mask.all():
            missing = [n for n, known in zip(serving.joint_names, mask, strict=True) if not known]
            raise RequestError("missing joints: " + ", ".join(missing))
        width, count = len(names), len(points)
        # The common case: exactly the model's joints in the model's order. The stacked arrays
        # are then used as they are, without a reordering copy.
        model_order = width == dof and np.array_equal(targets, np.arange(dof))
        arrays = {}
        for field in fields:
            try:
                values = stack_point_field(points, field, width,
                                           field == "positions" or
                                           (field == "effort" and effort_required))
            except PointFieldError as error:
                raise RequestError(str(error)) from error
            if values is None:
                arrays[field] = np.zeros((count, dof))
                continue
            selected = values if model_order else values[:, columns]
            if not np.isfinite(selected).all():
                row = int(np.argwhere(~np.isfinite(selected))[0][0])
                raise RequestError(f"point {row}: non-finite {field}")
            if model_order:
                arrays[field] = selected
            else:
                arrays[field] = np.zeros((count, dof))
                arrays[field][:, targets] = selected
        return columns, targets, arrays, mask

    @guarded
    def reference_callback(self, message: JointTrajectory) -> None:
        """Store the first point as the desired state; publish τ_ff at once in reference mode."""
        serving = self._serving
        if serving is None:
            self._reject("no_model", "reference received before a robot model")
            return
        reference_mode = serving.settings.feedforward_state == "reference"
        try:
            first = JointTrajectory(header=message.header, joint_names=message.joint_names,
                                    points=message.points[:1])
            _, _, arrays, mask = self._trajectory_arrays(serving, first, reference_mode)
        except RequestError as error:
            self._reject("bad_reference", f"~/reference: {error}")
            return
        now = time.monotonic()
        self._reference = (now, arrays["positions"][0], arrays["velocities"][0],
                           arrays["accelerations"][0], mask)
        if reference_mode and not self._stale:
            stamp = message.header.stamp
            if _stamp_ns(stamp) == 0:
                stamp = self.get_clock().now().to_msg()
            serving.advance_payload_ramp(now)  # also without joint_states
            self._publish_inverse(serving, *self._reference[1:4], stamp, now)

    @guarded
    def trajectory_callback(self, message: JointTrajectory) -> None:
        """Fill every point's ``effort`` by inverse dynamics and publish the trajectory."""
        serving = self._serving
        if serving is None:
            self._reject("no_model", "trajectory received before a robot model")
            return
        try:
            if not self._outputs_enabled:
                raise RequestError("the node is not active")
            if len(message.points) > serving.settings.forward_dynamics_max_points:
                raise RequestError(f"{len(message.points)} points (more than "
                                   f"forward_dynamics.max_points)")
            columns, targets, arrays, _ = self._trajectory_arrays(serving, message, True)
            serving.advance_payload_ramp(time.monotonic())
            torques = serving.dynamics.inverse_dynamics_batch(
                arrays["positions"], arrays["velocities"], arrays["accelerations"],
                serving.settings.forward_dynamics_threads)
            if serving.settings.subtract_gravity:  # g(q) = ID(q, 0, 0), friction(0) = 0
                rest = np.zeros_like(arrays["positions"])
                torques = torques - serving.dynamics.inverse_dynamics_batch(
                    arrays["positions"], rest, rest, serving.settings.forward_dynamics_threads)
        except (RequestError, DynamicsError) as error:
            self._reject("bad_trajectory", f"~/trajectory: {error}")
            return
        if not np.isfinite(torques).all():
            self._reject("non_finite_output", "trajectory torques not finite; not published")
            return
        efforts = np.zeros((len(message.points), len(message.joint_names)))
        efforts[:, columns] = torques[:, targets]
        set_point_field(message.points, "effort", efforts)
        self._trajectory_pub.publish(message)

    @guarded
    def tip_wrench_callback(self, message: WrenchStamped) -> None:
        """Store the wrench the end-effector applies to the environment (frame in header)."""
        serving = self._serving
        force, torque = message.wrench.force, message.wrench.torque
        wrench = (force.x, force.y, force.z, torque.x, torque.y, torque.z)
        frame = message.header.frame_id
        if serving is None or not serving.dynamics.model.existFrame(frame):
            self._reject("bad_tip_wrench", f"~/tip_wrench frame {frame!r} is not a model frame")
            return
        if not all(math.isfinite(value) for value in wrench):
            self._reject("bad_tip_wrench", "~/tip_wrench has non-finite values")
            return
        self._tip_wrench = (time.monotonic(), TipWrench(frame, wrench))

    # ------------------------------------------------------------------ forward dynamics
    @guarded
    def forward_dynamics_callback(self, message: JointTrajectory) -> None:
        """Answer one forward-dynamics request: every point gets its accelerations, or an error.

        The response has the request's header (``frame_id`` = request id) and joint names; the
        points echo the inputs with ``accelerations`` filled. On error the response has no
        points and a DiagnosticStatus (name = request id, message = reason) goes to
        ``~/forward_dynamics/error``.
        """
        self._fd_requests += 1
        try:
            response = self.forward_dynamics_response(message)
        except (RequestError, DynamicsError) as error:
            self._answer_error(message, str(error))
            return
        self._fd_response_pub.publish(response)

    def forward_dynamics_response(self, message: JointTrajectory) -> JointTrajectory:
        """The response to a forward-dynamics request, without publishing it.

        msg→numpy (bulk), ABA over all points (compiled batch), numpy→msg (bulk): the request
        itself is returned with every point's ``accelerations`` (rad/s² / m/s²) filled.

        :raises RequestError: no model, too many points, bad names or fields, non-finite result.
        :raises DynamicsError: the dynamics cannot answer (e.g. singular mass matrix).
        """
        serving = self._serving  # one model for the whole request
        if serving is None:
            raise RequestError(f"no robot model loaded ({self._model_error or 'waiting'})")
        if not self._outputs_enabled:
            raise RequestError("the node is not active (lifecycle): activate it first")
        max_points = serving.settings.forward_dynamics_max_points
        if len(message.points) > max_points:
            raise RequestError(f"{len(message.points)} points, more than "
                               f"forward_dynamics.max_points = {max_points}")
        # The request's own accelerations (if any) are not read: the response overwrites them.
        columns, targets, arrays, _ = self._trajectory_arrays(
            serving, message, True, effort_required=True,
            fields=("positions", "velocities", "effort"))
        serving.advance_payload_ramp(time.monotonic())
        accelerations = serving.dynamics.forward_dynamics_batch(
            arrays["positions"], arrays["velocities"], arrays["effort"],
            serving.settings.forward_dynamics_threads)
        if not np.isfinite(accelerations).all():
            raise RequestError("accelerations not finite (singular mass matrix?)")
        layout = serving.dynamics.layout
        if len(columns) == len(message.joint_names) and np.array_equal(
                targets, np.arange(len(targets))):
            full = accelerations  # the request is in model order: no reordering copy
        else:
            full = np.zeros((len(message.points), len(message.joint_names)))
            full[:, columns] = accelerations[:, targets]
        if layout.has_mimic:
            names = list(message.joint_names)
            for mimic in serving.loaded.mimic_joints:
                if mimic.name in names:
                    leader = layout.index_of[mimic.leader]
                    full[:, names.index(mimic.name)] = mimic.multiplier * accelerations[:, leader]
        set_point_field(message.points, "accelerations", full)
        return message

    def _answer_error(self, message: JointTrajectory, reason: str) -> None:
        self._fd_errors += 1
        request_id = message.header.frame_id
        self._reject("bad_forward_dynamics_request", f"request {request_id!r}: {reason}")
        self._fd_response_pub.publish(JointTrajectory(header=message.header,
                                                      joint_names=message.joint_names))
        self._fd_error_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.ERROR, name=request_id, message=reason,
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key="request_id", value=request_id)],
        ))

    # ------------------------------------------------------------------ safety and diagnostics
    @guarded
    def stale_check_callback(self) -> None:
        """Stop torque outputs (or publish zeros once) when joint_states stop arriving."""
        timeout = self._settings.stale_timeout
        if not timeout or self._last_joint_state_time is None or self._stale:
            return
        age = time.monotonic() - self._last_joint_state_time
        if age <= timeout:
            return
        self._stale = True
        action = "zeroed" if self._settings.on_stale == "zero" else "stopped"
        self._logger.error(f"joint_states stale ({age:.3f} s > stale_timeout {timeout} s): "
                           f"torque outputs {action}")
        serving = self._serving
        if serving is not None and self._settings.on_stale == "zero":
            zeros = np.zeros(serving.dynamics.dof)
            stamp = self.get_clock().now().to_msg()
            self._publish_joint_torques(serving, self._gravity_msg, self._gravity_pub,
                                        self._gravity_command_pub, self._gravity_command_msg,
                                        zeros, stamp)
            self._publish_joint_torques(serving, self._inverse_msg, self._inverse_pub,
                                        self._inverse_command_pub, self._inverse_command_msg,
                                        zeros, stamp)

    @property
    def stale(self) -> bool:
        """True while joint_states are older than ``stale_timeout``."""
        return self._stale

    @property
    def rejection_counts(self) -> dict[str, int]:
        """Rejected inputs counted by reason (the keys are the reason codes)."""
        return dict(self._rejections.counts)

    def diagnostics_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus: model, rates, latency, staleness, rejections."""
        serving = self._serving
        status = DiagnosticStatus(name=f"{self.get_name()}: dynamics",
                                  hardware_id=serving.loaded.name if serving else "")
        age = (time.monotonic() - self._last_joint_state_time
               if self._last_joint_state_time is not None else float("nan"))
        if serving is None:
            status.level, status.message = DiagnosticStatus.ERROR, (
                self._model_error or "waiting for a robot model")
        elif self._stale:
            status.level, status.message = DiagnosticStatus.ERROR, (
                f"joint_states stale for {age:.2f} s: torque outputs stopped")
        elif self._last_joint_state_time is None:
            status.level, status.message = DiagnosticStatus.WARN, "no joint_states yet"
        elif not serving.merger.complete:
            status.level, status.message = DiagnosticStatus.WARN, (
                "waiting for joints: " + ", ".join(serving.merger.missing_names()))
        else:
            status.level, status.message = DiagnosticStatus.OK, "publishing"
        values = {
            "model": serving.loaded.name if serving else "",
            "dof": serving.dynamics.dof if serving else 0,
            "input_rate_hz": round(self._input_rate.rate(), 2),
            "output_rate_hz": round(self._output_rate.rate(), 2),
            "compute_latency_p50_us": round(self._compute_latency.percentile(50) * 1e6, 1),
            "compute_latency_p99_us": round(self._compute_latency.percentile(99) * 1e6, 1),
            "input_age_s": round(age, 4),
            "stale": self._stale,
            "forward_dynamics_requests": self._fd_requests,
            "forward_dynamics_errors": self._fd_errors,
        }
        for reason, count in sorted(self._rejections.counts.items()):
            values[f"rejected.{reason}"] = count
        if serving is not None:
            for name, count in zip(serving.joint_names, serving.saturation_counts, strict=True):
                if count:
                    values[f"saturated.{name}"] = int(count)
            residual_state = self._residual_state
            if residual_state is not None and residual_state[0] is serving:
                for name, rms in zip(serving.joint_names, residual_state[2].rms(), strict=True):
                    if math.isfinite(rms):  # N·m / N over the last residual.rms_window samples
                        values[f"residual_rms.{name}"] = round(float(rms), 6)
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        return status

    @guarded
    def diagnostics_callback(self) -> None:
        """Publish /diagnostics."""
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self.diagnostics_status()]
        self._diagnostics_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM (``ros2 run robot_dynamics_ros dynamics_node``).

    ``--executor events`` (default) or ``--executor single`` before ``--ros-args`` chooses the
    executor (:mod:`robot_dynamics_ros.ros.spinning` says why events is the default).
    """
    return main_with_executor(DynamicsNode, "dynamics_node", args,
                              setup_errors=(SettingsError,))


if __name__ == "__main__":
    sys.exit(main())
