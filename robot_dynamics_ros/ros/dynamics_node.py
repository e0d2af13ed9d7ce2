"""``dynamics_node``: the ROS 2 node ``robot_dynamics`` (topics, parameters, diagnostics).

A thin transport: :class:`DynamicsTransport` converts messages and parameters
(:mod:`robot_dynamics_ros.ros.messages`, :mod:`robot_dynamics_ros.ros.parameters`), calls the
ROS-free :class:`~robot_dynamics_ros.server.dynamics_server.DynamicsServer`, which owns every
serving rule, and publishes what it returns from the table :data:`OUTPUTS`. Interface (names
relative to the node, ``~`` = ``/robot_dynamics`` by default; every name can be remapped):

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
    joints whose effort joint_states carry), ``/diagnostics`` (DiagnosticArray).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import functools
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.ros.messages import (
    RequestError,
    matrix_message,
    set_joint_columns,
    stamp_ns,
    to_float_array,
    trajectory_arrays,
    wrench_values,
)
from robot_dynamics_ros.ros.parameters import declare_parameters, parameter_values
from robot_dynamics_ros.ros.qos import (
    joint_states_qos,
    request_qos,
    robot_description_qos,
    stream_qos,
)
from robot_dynamics_ros.ros.spinning import main_with_executor
from robot_dynamics_ros.server.dynamics_server import DynamicsServer, Outputs, Rejection
from robot_dynamics_ros.server.settings import PARAMETERS, SettingsError, settings_from_values

NODE_NAME = "robot_dynamics"
LEVELS = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)


def _joint_torques(message: JointState, values, outputs: Outputs, stamp) -> JointState:
    message.header.stamp = stamp
    message.effort = to_float_array(values)
    return message


def _residual(message: JointState, values, outputs: Outputs, stamp) -> JointState:
    message.name = outputs.residual_names
    return _joint_torques(message, values, outputs, stamp)


def _command(message: Float64MultiArray, values, outputs: Outputs, stamp) -> Float64MultiArray:
    message.data = to_float_array(values)
    return message


def _matrix(message, values, outputs: Outputs, stamp) -> Float64MultiArray:
    return matrix_message(values)


@dataclass(frozen=True)
class Output:
    """One row of the output table: ``Outputs`` field, topic, message type and how to fill it.

    Every output is reliable keep-last ``qos.depth``; whether it is computed at all is the
    server's rule (``publish.*`` settings or a subscriber, see ``listening``).
    """

    field: str
    topic: str
    message_type: type
    fill: Callable


OUTPUTS = (
    Output("gravity", "~/gravity", JointState, _joint_torques),
    Output("gravity_command", "~/gravity/command", Float64MultiArray, _command),
    Output("inverse_dynamics", "~/inverse_dynamics", JointState, _joint_torques),
    Output("inverse_dynamics_command", "~/inverse_dynamics/command", Float64MultiArray,
           _command),
    Output("coriolis", "~/coriolis", JointState, _joint_torques),
    Output("residual", "~/residual", JointState, _residual),
    Output("mass_matrix", "~/mass_matrix", Float64MultiArray, _matrix),
)


def guarded(callback):
    """Last-resort guard of a callback: an unexpected exception is counted and logged.

    Known bad input is handled with a reason; this only keeps a bug from taking the node (and
    the torque loop) down. A forward-dynamics request still gets an error response.
    """
    @functools.wraps(callback)
    def wrapper(self, message=None):
        try:
            return callback(self, message) if message is not None else callback(self)
        except Exception as error:  # noqa: BLE001 - the node must keep serving
            self.server.reject("internal_error", f"{callback.__name__}: "
                               f"{type(error).__name__}: {error}", time.monotonic())
            if callback.__name__ == "forward_dynamics_callback":
                self._answer_error(message, f"internal error: {type(error).__name__}: {error}")
    return wrapper


class DynamicsTransport:
    """The dynamics node's entities on any rclpy node (plain or lifecycle), around one server.

    :param node: the rclpy node to create parameters, topics and timers on.
    :param active: torque outputs enabled from the start (a lifecycle node: False).
    :param configured: load the model the parameters name now (a lifecycle node: False,
        it loads on configure).
    :param extra_specs: more parameters to declare (e.g. ``activation_ramp``).
    :raises SettingsError: invalid start-up parameters (logged as fatal).
    """

    def __init__(self, node: Node, active: bool = True, configured: bool = True,
                 extra_specs=()):
        self.node = node
        self._logger = node.get_logger()
        declare_parameters(node, (*PARAMETERS, *extra_specs))
        try:
            settings = settings_from_values(parameter_values(node, PARAMETERS))
        except SettingsError as error:
            self._logger.fatal(f"invalid parameters, not starting: {error}")
            raise
        self.server = DynamicsServer(settings, self._log, active, time.monotonic())
        self.server.loading = configured
        #: Called with the parameters after each accepted change (lifecycle: activation_ramp).
        self.on_parameters_applied: Callable[[list], None] = lambda parameters: None
        #: Called with each DiagnosticStatus before it goes out (lifecycle: the state).
        self.decorate_status: Callable[[DiagnosticStatus], None] = lambda status: None
        depth = settings.qos_depth
        keep_all = request_qos()
        self._publishers = {row.field: node.create_publisher(row.message_type, row.topic,
                                                             stream_qos(depth))
                            for row in OUTPUTS}
        self._rows = [(row.field, self._publishers[row.field], row.message_type(), row.fill)
                      for row in OUTPUTS]
        self._named_for: tuple[str, ...] | None = None
        self._trajectory_pub = node.create_publisher(JointTrajectory, "~/trajectory_with_effort",
                                                     keep_all)
        self._fd_response_pub = node.create_publisher(JointTrajectory,
                                                      "~/forward_dynamics/response", keep_all)
        self._fd_error_pub = node.create_publisher(DiagnosticStatus, "~/forward_dynamics/error",
                                                   keep_all)
        self._diagnostics_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        node.create_subscription(
            JointState, "joint_states", self.joint_states_callback, joint_states_qos(depth),
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        for message_type, topic, callback, qos in (
                (JointTrajectory, "~/reference", self.reference_callback, stream_qos(depth)),
                (JointTrajectory, "~/trajectory", self.trajectory_callback, keep_all),
                (WrenchStamped, "~/tip_wrench", self.tip_wrench_callback, stream_qos(depth)),
                (JointTrajectory, "~/forward_dynamics/request", self.forward_dynamics_callback,
                 keep_all),
                (String, "robot_description", self.robot_description_callback,
                 robot_description_qos())):
            node.create_subscription(message_type, topic, callback, qos)
        if configured:
            self.server.load_initial(time.monotonic())
        # Like robot_state_publisher: parameter callbacks only after the initial setup.
        node.add_on_set_parameters_callback(self.validate_parameters_callback)
        node.add_post_set_parameters_callback(self.apply_parameters_callback)
        node.create_timer(0.02, self.stale_check_callback)
        node.create_timer(settings.diagnostics_period, self.diagnostics_callback)

    def _log(self, level: str, text: str) -> None:
        # One call site per severity: rclpy's logger refuses two severities from one site.
        if level == "warning":
            self._logger.warning(text)
        elif level == "error":
            self._logger.error(text)
        elif level == "info":
            self._logger.info(text)
        else:
            self._logger.debug(text)

    def _listening(self, output: str) -> bool:
        # Asked of rcl per message (~1.5 us each) so that a new subscriber gets the very next
        # output; a cached answer would miss the messages right after it subscribes.
        return self._publishers[output].get_subscription_count() > 0

    def publish(self, outputs: Outputs, stamp) -> None:
        """Publish every output that is not None (header stamp ``stamp``), in table order."""
        if outputs.joint_names is not self._named_for:
            self._named_for = outputs.joint_names
            for _, _, message, fill in self._rows:
                if fill is _joint_torques:
                    message.name = list(outputs.joint_names)
        for field, publisher, message, fill in self._rows:
            values = getattr(outputs, field)
            if values is not None:
                publisher.publish(fill(message, values, outputs, stamp))

    # ------------------------------------------------------------------ parameters
    def validate_parameters_callback(self, parameters) -> SetParametersResult:
        """Refuse a parameter change (with the reason) unless the result is fully valid."""
        values = parameter_values(self.node, PARAMETERS)
        values.update({parameter.name: parameter.value for parameter in parameters})
        try:
            settings = settings_from_values(values)
        except SettingsError as error:
            reason = str(error)
        else:
            reason = self.server.prepare(settings, {parameter.name for parameter in parameters},
                                         time.monotonic())
        if reason is not None:
            self._logger.warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def apply_parameters_callback(self, parameters) -> None:
        """Apply what :meth:`validate_parameters_callback` accepted."""
        self.server.commit()
        self.on_parameters_applied(parameters)
        self._logger.info("parameters applied: " + ", ".join(p.name for p in parameters))

    @guarded
    def robot_description_callback(self, message: String) -> None:
        """Serve a new URDF from the topic, or keep the old model (the server logs why)."""
        self.server.set_robot_description(message.data, time.monotonic())

    # ------------------------------------------------------------------ inputs
    @guarded
    def joint_states_callback(self, message: JointState) -> None:
        """Merge a joint_states message; publish g(q) (and τ_ff in measured mode)."""
        started = time.perf_counter()
        stamp = message.header.stamp
        outputs = self.server.on_joint_state(message.name, message.position, message.velocity,
                                             message.effort, stamp_ns(stamp), time.monotonic(),
                                             self._listening)
        if type(outputs) is Outputs:
            self.publish(outputs, stamp)
            self.server.record_compute_latency(time.perf_counter() - started)

    @guarded
    def reference_callback(self, message: JointTrajectory) -> None:
        """Store the first point as the desired state; publish τ_ff at once in reference mode."""
        now, serving = time.monotonic(), self.server.serving
        if serving is None:
            self.server.reject("no_model", "reference received before a robot model", now)
            return
        try:
            first = JointTrajectory(header=message.header, joint_names=message.joint_names,
                                    points=message.points[:1])
            request = trajectory_arrays(first, serving,
                                        serving.settings.feedforward_state == "reference")
        except RequestError as error:
            self.server.reject("bad_reference", f"~/reference: {error}", now)
            return
        arrays = request.arrays
        outputs = self.server.set_reference(serving, arrays["positions"][0],
                                            arrays["velocities"][0], arrays["accelerations"][0],
                                            request.mask, now)
        if outputs is not None:
            stamp = message.header.stamp
            self.publish(outputs, stamp if stamp_ns(stamp) else self._clock_stamp())

    @guarded
    def trajectory_callback(self, message: JointTrajectory) -> None:
        """Fill every point's ``effort`` by inverse dynamics and publish the trajectory."""
        now = time.monotonic()
        serving = self.server.admit("trajectory", len(message.points), now)
        if isinstance(serving, Rejection):
            return
        try:
            request = trajectory_arrays(message, serving, True)
        except RequestError as error:
            self.server.reject("bad_trajectory", f"~/trajectory: {error}", now)
            return
        arrays = request.arrays
        torques = self.server.trajectory_efforts(serving, arrays["positions"],
                                                 arrays["velocities"], arrays["accelerations"],
                                                 now)
        if not isinstance(torques, Rejection):
            set_joint_columns(message, "effort", torques, request)
            self._trajectory_pub.publish(message)

    @guarded
    def tip_wrench_callback(self, message: WrenchStamped) -> None:
        """Store the wrench the end-effector applies to the environment (frame in header)."""
        self.server.set_tip_wrench(message.header.frame_id, wrench_values(message.wrench),
                                   time.monotonic())

    @guarded
    def forward_dynamics_callback(self, message: JointTrajectory) -> None:
        """Answer one forward-dynamics request: every point gets its accelerations, or an error.

        The response has the request's header (``frame_id`` = request id) and joint names; the
        points echo the inputs with ``accelerations`` filled. On error the response has no
        points and a DiagnosticStatus (name = request id, message = reason) goes to
        ``~/forward_dynamics/error``.
        """
        try:
            response = self.forward_dynamics_response(message)
        except RequestError as error:
            self._answer_error(message, str(error))
            return
        self._fd_response_pub.publish(response)

    def forward_dynamics_response(self, message: JointTrajectory) -> JointTrajectory:
        """The request itself with every point's ``accelerations`` (rad/s² / m/s²) filled.

        :raises RequestError: no model, inactive, too many points, bad names or fields, or the
            dynamics cannot answer (e.g. a singular mass matrix).
        """
        now = time.monotonic()
        serving = self.server.admit("forward_dynamics", len(message.points), now)
        if isinstance(serving, Rejection):  # one model for the whole request from here on
            raise RequestError(serving.detail)
        request = trajectory_arrays(message, serving, True, effort_required=True,
                                    fields=("positions", "velocities", "effort"))
        arrays = request.arrays
        accelerations = self.server.forward_dynamics(serving, arrays["positions"],
                                                     arrays["velocities"], arrays["effort"], now)
        if isinstance(accelerations, Rejection):
            raise RequestError(accelerations.detail)
        set_joint_columns(message, "accelerations", accelerations, request, serving)
        return message

    def _answer_error(self, message: JointTrajectory, reason: str) -> None:
        request_id = message.header.frame_id
        self.server.forward_dynamics_failed(request_id, reason, time.monotonic())
        self._fd_response_pub.publish(JointTrajectory(header=message.header,
                                                      joint_names=message.joint_names))
        self._fd_error_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.ERROR, name=request_id, message=reason,
            hardware_id=self.node.get_fully_qualified_name(),
            values=[KeyValue(key="request_id", value=request_id)]))

    # ------------------------------------------------------------------ timers
    def _clock_stamp(self):
        return self.node.get_clock().now().to_msg()

    @guarded
    def stale_check_callback(self) -> None:
        """Stop torque outputs (or publish zeros once) when joint_states stop arriving."""
        outputs = self.server.tick(time.monotonic())
        if outputs is not None:
            self.publish(outputs, self._clock_stamp())

    def diagnostics_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus: model, rates, latency, staleness, rejections."""
        report = self.server.diagnostics(time.monotonic())
        status = DiagnosticStatus(
            level=LEVELS[report.level], name=f"{self.node.get_name()}: dynamics",
            message=report.message, hardware_id=report.hardware_id,
            values=[KeyValue(key=key, value=str(value)) for key, value in report.values.items()])
        self.decorate_status(status)
        return status

    @guarded
    def diagnostics_callback(self) -> None:
        """Publish /diagnostics."""
        array = DiagnosticArray(status=[self.diagnostics_status()])
        array.header.stamp = self._clock_stamp()
        self._diagnostics_pub.publish(array)


class DynamicsFacade:
    """What tests and tools read of a dynamics node; forwarded to ``self.transport``."""

    transport: DynamicsTransport

    @property
    def serving_model(self):
        """The model being served (None while waiting for one)."""
        return self.transport.server.serving

    @property
    def rejection_counts(self) -> dict[str, int]:
        """Rejected inputs counted by reason (the keys are the reason codes)."""
        return self.transport.server.rejection_counts

    @property
    def stale(self) -> bool:
        """True while joint_states are older than ``stale_timeout``."""
        return self.transport.server.stale

    @property
    def model_error(self) -> str:
        """Why no model is served, or why the last robot_description was refused."""
        return self.transport.server.model_error

    def diagnostics_status(self) -> DiagnosticStatus:
        """See :meth:`DynamicsTransport.diagnostics_status`."""
        return self.transport.diagnostics_status()

    def forward_dynamics_response(self, message: JointTrajectory) -> JointTrajectory:
        """See :meth:`DynamicsTransport.forward_dynamics_response`."""
        return self.transport.forward_dynamics_response(message)


def _forwarded(name: str):
    def callback(self, message):
        getattr(self.transport, name)(message)
    callback.__name__ = name
    callback.__doc__ = f"Handle one message as ``{name}`` does on receipt (tests call it)."
    return callback


for _name in ("joint_states_callback", "reference_callback", "trajectory_callback",
              "tip_wrench_callback", "forward_dynamics_callback"):
    setattr(DynamicsFacade, _name, _forwarded(_name))


class DynamicsNode(DynamicsFacade, Node):
    """Publishes gravity and inverse-dynamics torques and serves forward dynamics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.transport = DynamicsTransport(self)


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM (``ros2 run robot_dynamics_ros dynamics_node``).

    ``--executor events`` (default) or ``--executor single`` before ``--ros-args`` chooses the
    executor (:mod:`robot_dynamics_ros.ros.spinning` says why events is the default).
    """
    return main_with_executor(DynamicsNode, "dynamics_node", args,
                              setup_errors=(SettingsError,))


if __name__ == "__main__":
    sys.exit(main())
