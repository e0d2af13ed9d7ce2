"""``dynamics_node``: the ROS 2 node ``robot_dynamics`` (topics, parameters, diagnostics).

A thin transport: :class:`DynamicsTransport` converts messages and parameters
(:mod:`~robot_dynamics_ros.ros.messages`, :mod:`~robot_dynamics_ros.ros.parameters`), calls the
ROS-free :class:`~robot_dynamics_ros.server.dynamics_server.DynamicsServer` (every serving rule
lives there) and publishes what it returns from the table :data:`OUTPUTS`. Interface (``~`` =
``/robot_dynamics`` by default; every name can be remapped):

Subscriptions
    ``joint_states`` (sensor_msgs/JointState, sensor-data QoS: best effort, so reliable and
    best-effort publishers both reach it; taken as serialized CDR unless ``raw_transport`` is
    false, see :mod:`~robot_dynamics_ros.ros.raw_transport`), ``~/reference`` and ``~/trajectory``
    (trajectory_msgs/JointTrajectory), ``~/tip_wrench`` (geometry_msgs/WrenchStamped),
    ``~/forward_dynamics/request`` (JointTrajectory, reliable keep-all),
    ``~/base_imu`` (sensor_msgs/Imu of the IMU on ``base_motion.imu_frame``) and
    ``~/gravity_vector`` (geometry_msgs/Vector3Stamped, m/s² in a model frame), sensor-data QoS,
    ``robot_description`` (std_msgs/String, transient local) when no parameter names a model.
Publications
    :data:`OUTPUTS` (``~/gravity``, ``~/inverse_dynamics``, ``~/coriolis``, ``~/residual``:
    JointState ``effort`` in N·m / N; ``~/gravity/command``, ``~/inverse_dynamics/command``:
    Float64MultiArray in ``command_joints`` order; ``~/gravity/command/<group>``,
    ``~/inverse_dynamics/command/<group>``: one per ``command_groups.<group>``, in its order;
    ``~/mass_matrix``: 2-D Float64MultiArray; published as CDR bytes unless ``raw_transport``
    is false),
    ``~/trajectory_with_effort`` and ``~/forward_dynamics/response`` (JointTrajectory),
    ``~/forward_dynamics/error`` (DiagnosticStatus), ``/diagnostics`` (DiagnosticArray).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import functools
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from robot_dynamics_ros.core.listing import listed
from robot_dynamics_ros.ros import messages, scheduling
from robot_dynamics_ros.ros.answer_gate import AnswerGate
from robot_dynamics_ros.ros.fd_worker import WorkerSupervisor
from robot_dynamics_ros.ros.messages import RequestError, stamp_ns, trajectory_arrays
from robot_dynamics_ros.ros.parameters import (
    AcceptsUntypedOverrides,
    declare_parameters,
    declare_user_named,
    parameter_values,
    take_overrides,
    user_named_values,
    warn_params_files_not_applying,
)
from robot_dynamics_ros.ros.qos import (
    joint_states_qos,
    request_qos,
    robot_description_qos,
    stream_qos,
)
from robot_dynamics_ros.ros.raw_requests import BatchRequestBytes
from robot_dynamics_ros.ros.raw_transport import (
    ArrayOutput,
    JointStateInput,
    MatrixOutput,
    OutputTable,
    TorqueOutput,
    joint_state_refusal,
    typed_to_decoded,
)
from robot_dynamics_ros.ros.spinning import StartupError, destroyed_on_error, main_with_executor
from robot_dynamics_ros.server.dynamics_server import (
    DynamicsServer,
    Outputs,
    Rejection,
    batch_threads,
    stale_check_period,
)
from robot_dynamics_ros.server.lifecycle import ACTIVATION_RAMP
from robot_dynamics_ros.server.mirror import ServingState, serving_state
from robot_dynamics_ros.server.settings import (
    PARAMETERS,
    SPEC_BY_NAME,
    SettingsError,
    settings_from_values,
)

NODE_NAME = "robot_dynamics"


@dataclass(frozen=True)
class Output:
    """One published output: the :class:`Outputs` field, topic and publisher kind.

    All are reliable keep-last ``qos.depth``, published as CDR bytes or typed messages
    (``raw_transport``). Whether one is computed is the server's rule (``publish.*`` or a
    subscriber: it asks ``listening(field)``). ``kind``: :class:`TorqueOutput`
    (sensor_msgs/JointState, ``effort``), :class:`ArrayOutput` or :class:`MatrixOutput`
    (std_msgs/Float64MultiArray). ``names``: the Outputs field with per-message joint names
    (else the model's joint names, set once per model).
    """

    field: str
    topic: str
    kind: type
    names: str | None = None
    #: True: the field is a dict group → values, one topic per group (``{group}`` in topic).
    per_group: bool = False


OUTPUTS = (
    Output("gravity", "~/gravity", TorqueOutput),
    Output("gravity_command", "~/gravity/command", ArrayOutput),
    Output("inverse_dynamics", "~/inverse_dynamics", TorqueOutput),
    Output("inverse_dynamics_command", "~/inverse_dynamics/command", ArrayOutput),
    Output("gravity_groups", "~/gravity/command/{group}", ArrayOutput, per_group=True),
    Output("inverse_dynamics_groups", "~/inverse_dynamics/command/{group}", ArrayOutput,
           per_group=True),
    Output("coriolis", "~/coriolis", TorqueOutput),
    Output("residual", "~/residual", TorqueOutput, "residual_names"),
    Output("mass_matrix", "~/mass_matrix", MatrixOutput),
)


def guarded(callback):
    """Last resort: an unexpected exception in a callback is counted (``internal_error``).

    Known bad input is refused with a reason; this keeps a bug from taking the node (and the
    torque loop) down. A forward-dynamics request still gets an error response.
    """
    @functools.wraps(callback)
    def wrapper(self, *arguments):
        try:
            return callback(self, *arguments)
        except Exception as error:  # noqa: BLE001 - the node must keep serving
            what = f"{type(error).__name__}: {error}"
            self.server.reject("internal_error", f"{callback.__name__}: {what}",
                               time.monotonic())
            if callback.__name__ == "forward_dynamics_callback":
                self._answer_error(arguments[0], f"internal error: {what}")
    return wrapper


class DynamicsTransport:
    """The dynamics node's parameters, topics and timers on any rclpy node, around one server.

    :param node: a plain ``Node`` or a ``LifecycleNode``.
    :param active: torque outputs on from the start (a lifecycle node: off until activate).
    :param configured: load the model the parameters name now (a lifecycle node: on configure).
    :param extra_specs: more parameters to declare (``activation_ramp``).
    :raises SettingsError: invalid start-up parameters.
    :raises StartupError: the model the parameters name cannot be served (the reason names the
        parameter). Either way the node must not run: :func:`main` exits 1 with one FATAL line.
    """

    def __init__(self, node: Node, active: bool = True, configured: bool = True,
                 extra_specs=()):
        self.node, self._logger = node, node.get_logger()
        self._clock = node.get_clock()
        #: Whether sim time drives the node's clock: rclpy's TimeSource changes it when
        #: ``use_sim_time`` is set, before this node's post-set callback reads it again (and
        #: the stale watchdog reads it each period).
        self._sim_time = self._clock.ros_time_is_active
        overrides = take_overrides(node)  # see there: the public way to the overrides
        declare_parameters(node, (*PARAMETERS, *extra_specs))
        extra_names = {spec.name for spec in extra_specs}
        unknown = declare_user_named(node, {name: parameter for name, parameter
                                            in overrides.items()
                                            if name not in SPEC_BY_NAME
                                            and name not in extra_names})
        if ACTIVATION_RAMP.name in unknown:  # a params file shared with the lifecycle node
            self._logger.info(f"{ACTIVATION_RAMP.name} is a parameter of "
                              "lifecycle_dynamics_node: not used by this node")
            unknown.remove(ACTIVATION_RAMP.name)
        if unknown:
            self._logger.warning("parameters that this node does not have are ignored: "
                                 + listed(unknown))
        warn_params_files_not_applying(node)
        settings = settings_from_values(self._parameter_values())  # SettingsError: no start
        self.server = DynamicsServer(settings, self._log, active, time.monotonic())
        self.server.loading = configured
        #: Hooks of the lifecycle node: after a parameter change, before a status goes out.
        self.on_parameters_applied: Callable[[list], None] = lambda parameters: None
        self.decorate_status: Callable[[DiagnosticStatus], None] = lambda status: None
        self._create_entities(settings.qos_depth, settings.raw_transport)
        self._set_realtime_priority(settings.realtime_priority,
                                    settings.forward_dynamics_worker)  # the worker drops it
        if configured and not self.server.load_initial(time.monotonic()) \
                and settings.has_model_source:
            raise StartupError(self.server.model_error)
        self._worker = None  # forward dynamics in a worker process: see fd_worker
        if settings.forward_dynamics_worker:
            self._worker = WorkerSupervisor(node, self._worker_state, lambda: (
                self.server.serving, self.server.active, self.server.settings))
        try:
            # Like robot_state_publisher: parameter callbacks only after the initial setup.
            node.add_on_set_parameters_callback(self.validate_parameters_callback)
            node.add_post_set_parameters_callback(self.apply_parameters_callback)
            # Watchdogs on the steady clock: with use_sim_time a paused or dead simulator
            # stops the ROS clock, and staleness must still be detected.
            self._steady_clock = steady = Clock(clock_type=ClockType.STEADY_TIME)
            self._stale_timer = node.create_timer(
                stale_check_period(settings.stale_timeout), self.stale_check_callback,
                clock=steady)
            self.plan_stale_check()
            node.create_timer(settings.diagnostics_period, self.diagnostics_callback,
                              clock=steady)
        except BaseException:
            self.close()  # a worker already started must not outlive a node not made
            raise

    def _set_realtime_priority(self, priority: int, worker: bool) -> None:
        """Every thread of the process at ``SCHED_FIFO`` ``priority`` (0: left as started).

        After the entities: the middleware's threads exist by then. Refused, the node warns
        once and runs on (as ros2_control's controller manager does). Set, it warns where
        the setting may take the CPU from what it should not: the control loop it feeds (a
        priority not below ros2_control's default 50), or every core but one for a whole
        batch (forward dynamics in this process).
        """
        self._scheduling_refused = ""  # appended to /diagnostics' scheduling value
        if not priority:
            return
        refusal = scheduling.set_fifo_priority(priority)
        if refusal is None:
            self._logger.info(f"realtime_priority: every thread at SCHED_FIFO {priority}")
            if priority >= 50:
                self._logger.warning(
                    f"realtime_priority {priority} is not below 50, ros2_control's default "
                    "thread_priority (and the kernel's threaded interrupts on PREEMPT_RT): "
                    "this node may delay the control loop it feeds")
            if not worker:
                self._logger.warning(
                    f"realtime_priority with forward_dynamics.worker false: a batch runs "
                    f"at SCHED_FIFO {priority} in this process, on "
                    f"{batch_threads(self.server.settings.forward_dynamics_threads)} "
                    "thread(s), each holding a core until the batch ends")
            return
        self._scheduling_refused = f"; realtime_priority {priority} refused: {refusal}"
        self._logger.warning(
            f"realtime_priority {priority} refused ({refusal}): running at "
            f"{scheduling.summary()}. Grant CAP_SYS_NICE or an rtprio limit of at least "
            f"{priority} (/etc/security/limits.conf: '@realtime - rtprio 99' for a group "
            "'realtime' the user is in, then log in again; systemd: LimitRTPRIO=99; docker: "
            "--cap-add SYS_NICE --ulimit rtprio=99), or set realtime_priority: 0. See "
            "docs/ros2_control.md")

    def plan_stale_check(self, now: float | None = None) -> None:
        """Run the stale watchdog next when the server says (``next_check_delay``).

        After each check, a parameter change (``stale_timeout``) and a lifecycle transition.
        One timer, its period set and restarted each time: under a stream the watchdog wakes
        about twice per ``stale_timeout`` instead of at a fixed tenth of it (issue 12).
        """
        delay = self.server.next_check_delay(time.monotonic() if now is None else now)
        self._stale_timer.timer_period_ns = max(1, round(delay * 1e9))
        self._stale_timer.reset()

    def _create_entities(self, depth: int, raw: bool) -> None:
        node, keep_all = self.node, request_qos()
        groups = tuple(self.server.settings.command_groups)  # fixed: read-only parameters
        self._outputs = OutputTable(node, OUTPUTS, stream_qos(depth), groups, raw)
        self._listening = self._outputs.listening
        settings = self.server.settings
        in_process = not settings.forward_dynamics_worker  # else the worker subscribes
        # The answer topics have one publisher, whoever serves the requests: with the worker
        # an idle one of the node's own would make a client that waits for the answer
        # publishers (ForwardDynamicsClient.server_is_ready) send before the worker's matched.
        self._trajectory_pub = self._fd_response_pub = self._fd_error_pub = None
        if in_process:
            self._trajectory_pub, self._fd_response_pub = (
                node.create_publisher(JointTrajectory, topic, keep_all)
                for topic in ("~/trajectory_with_effort", "~/forward_dynamics/response"))
            self._fd_error_pub = node.create_publisher(
                DiagnosticStatus, "~/forward_dynamics/error", keep_all)
        self._diagnostics_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._joint_states = JointStateInput(
            node, "joint_states", self.joint_state_message_callback, joint_states_qos(depth),
            raw, self._joint_states_refused, self.server.settings.max_joint_names,
            steady=self.steady_joint_state_callback,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        raw_requests = in_process and settings.forward_dynamics_raw_requests
        self._fd_requests = None
        if in_process and not raw_requests:  # typed: the reference path
            node.create_subscription(JointTrajectory, "~/trajectory", self.trajectory_callback,
                                     keep_all)
            self._fd_requests = node.create_subscription(
                JointTrajectory, "~/forward_dynamics/request", self.forward_dynamics_callback,
                keep_all)
        for message_type, topic, callback, qos in (
                (JointTrajectory, "~/reference", self.reference_callback, stream_qos(depth)),
                (WrenchStamped, "~/tip_wrench", self.tip_wrench_callback, stream_qos(depth)),
                (Imu, "~/base_imu", self.base_imu_callback, joint_states_qos(depth)),
                (Vector3Stamped, "~/gravity_vector", self.gravity_vector_callback,
                 joint_states_qos(depth)),
                (String, "robot_description", self.robot_description_callback,
                 robot_description_qos())):
            node.create_subscription(message_type, topic, callback, qos)
        # Answers wait for their requester's reader (answer_gate: DDS matches the request
        # and the answer topic apart); the typed path's and BatchRequestBytes' alike.
        self._answers = None if not in_process else AnswerGate(node, node.get_logger().warning)
        if raw_requests:  # bytes in, bytes out: see raw_requests
            self._batch_requests = BatchRequestBytes(
                node, self.server, node.get_fully_qualified_name(),
                (self._fd_response_pub, self._fd_error_pub, self._trajectory_pub),
                answers=self._answers)
            # The typed callbacks stay callable (tests, DynamicsFacade): same requesters.
            self._fd_requests = self._batch_requests.subscriptions[0]

    def _worker_state(self) -> ServingState:
        return serving_state(self.server, self._parameter_values())

    def state_changed(self) -> None:
        """Tell the forward-dynamics worker now (model, settings or gate may have changed)."""
        if self._worker is not None:
            self._worker.push()

    def rejection_counts(self) -> dict[str, int]:
        """Rejected inputs by reason code: this process's and its worker's."""
        counts = self.server.rejection_counts
        if self._worker is not None:
            for reason, count in self._worker.counts()["rejected"].items():
                counts[reason] = counts.get(reason, 0) + count
        return counts

    def close(self) -> None:
        """Send held answers; stop the forward-dynamics worker (before the node is destroyed)."""
        if getattr(self, "_answers", None) is not None:
            self._answers.close()
        if self._worker is not None:
            self._worker.close()

    def _log(self, level: str, text: str) -> None:
        # One call site per severity: rclpy's logger refuses two severities from one site.
        if level == "warning":
            self._logger.warning(text)
        elif level == "error":
            self._logger.error(text)
        else:
            self._logger.info(text)

    def publish(self, outputs: Outputs, stamp) -> None:
        """Publish every output that is not None, stamped ``stamp``, in table order.

        ``stamp``: anything with ``sec`` and ``nanosec`` (a ``builtin_interfaces/Time``, a
        decoded JointState). ``listening(field)`` (the server asks it per message) is the
        topic's subscriber count as of its last matched event, so that a new subscriber gets
        the next output after the node learnt of it.
        """
        self._outputs.publish(outputs, stamp.sec, stamp.nanosec)

    def _parameter_values(self) -> dict:
        """Every parameter of the table and the user-named ones: name → Python value."""
        values = parameter_values(self.node, PARAMETERS)
        values.update(user_named_values(self.node))
        return values

    # ------------------------------------------------------------------ parameters
    def validate_parameters_callback(self, parameters) -> SetParametersResult:
        """Refuse a parameter change (with the reason) unless the result is fully valid."""
        try:
            values = self._parameter_values()
            values.update({parameter.name: parameter.value for parameter in parameters})
            reason = self.server.prepare(settings_from_values(values),
                                         {parameter.name for parameter in parameters},
                                         time.monotonic())
        except SettingsError as error:
            reason = str(error)
        except Exception as error:  # noqa: BLE001 - any peer may set parameters: never exit
            reason = f"internal error: {type(error).__name__}: {error}"
        if reason is not None:
            self._logger.warning(f"parameter change refused: {reason}")
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def apply_parameters_callback(self, parameters) -> None:
        """Apply what :meth:`validate_parameters_callback` accepted."""
        names = ", ".join(p.name for p in parameters)
        try:
            self._sim_time = self._clock.ros_time_is_active
            self.server.commit()
            self._joint_states.decoder.max_names = self.server.settings.max_joint_names
            self.plan_stale_check()
            self.on_parameters_applied(parameters)
            self.state_changed()
        except Exception as error:  # noqa: BLE001 - logged; the node keeps serving
            self._logger.error(f"applying parameters {names} failed: "
                               f"{type(error).__name__}: {error}")
            return
        self._logger.info(f"parameters applied: {names}")

    @guarded
    def robot_description_callback(self, message: String) -> None:
        """Serve a new URDF from the topic, or keep the old model (the server logs why)."""
        self.server.set_robot_description(message.data, time.monotonic())
        self.state_changed()

    # ------------------------------------------------------------------ inputs
    @guarded
    def joint_state_message_callback(self, message) -> None:
        """Merge a decoded joint_states message; publish g(q) (and τ_ff in measured mode).

        ``message``: a :class:`~robot_dynamics_ros.ros.cdr.JointStateMessage` (raw or typed).
        """
        started = time.perf_counter()
        # Lists of floats: the merger's finiteness check sums them with the builtin sum, which
        # is ~10 us slower over numpy views (one numpy scalar per value).
        # The ROS clock (sim time with use_sim_time) judges the header stamp's age.
        outputs = self.server.on_joint_state(
            message.names, message.position.tolist(), message.velocity.tolist(),
            message.effort.tolist(), message.stamp_ns, time.monotonic(), self._listening,
            self._stamp_check_clock_ns())
        if type(outputs) is Outputs:
            self._outputs.publish(outputs, message.sec, message.nanosec)
            self.server.record_compute_latency(time.perf_counter() - started)

    @guarded
    def steady_joint_state_callback(self, names, values, columns, sec: int, nanosec: int):
        """The raw lane: a message laid out as the last one, straight from its bytes.

        :return: True when the server took it; False when not (then it is decoded and goes
            to :meth:`joint_state_message_callback`, as after an exception here); see
            :meth:`~robot_dynamics_ros.server.dynamics_server.DynamicsServer.on_steady_joint_state`.
        """
        started = time.perf_counter()
        outputs = self.server.on_steady_joint_state(
            names, values, columns, sec * 1_000_000_000 + nanosec, time.monotonic(),
            self._listening, self._stamp_check_clock_ns())
        if outputs is None:
            return False
        if type(outputs) is Outputs:
            self._outputs.publish(outputs, sec, nanosec)
            self.server.record_compute_latency(time.perf_counter() - started)
        return True

    def _stamp_check_clock_ns(self) -> int:
        """The clock the server judges header stamps by (ns), or 0 with ``stamp_check`` off.

        That is the node's ROS clock: the system time unless sim time drives it. Without sim
        time, ROS time is the system time (``CLOCK_REALTIME``), which ``time.time_ns()``
        reads in 0.2 us; ``Clock.now()`` builds a Time object (~10 us), and even asking the
        clock ``ros_time_is_active`` cost ~10 us per 1 kHz message (five cold Python calls
        and one into rcl), hence :attr:`_sim_time`.
        """
        if not self.server.settings.stamp_check:
            return 0
        return self._clock.now().nanoseconds if self._sim_time else time.time_ns()

    def joint_states_callback(self, message: JointState) -> None:
        """Handle a typed sensor_msgs/JointState (what the typed subscription receives)."""
        self.joint_state_message_callback(typed_to_decoded(message))

    def _joint_states_refused(self, error: Exception) -> None:
        """Count and log (throttled) joint_states bytes that could not be decoded."""
        self.server.reject(*joint_state_refusal(error), time.monotonic())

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
        q, v, a = (request.arrays[field][0] for field in messages.STATE_FIELDS)
        outputs = self.server.set_reference(serving, q, v, a, request.mask, now)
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
        torques = self.server.trajectory_efforts(
            serving, *(request.arrays[field] for field in messages.STATE_FIELDS), now)
        if not isinstance(torques, Rejection):
            messages.set_joint_columns(message, "effort", torques, request)
            self._answers.publish(self._trajectory_pub, message)  # any reader: a pipeline

    @guarded
    def base_imu_callback(self, message: Imu) -> None:
        """Take an IMU reading of the base (frames and units: :func:`messages.imu_values`)."""
        self.server.on_base_imu(*messages.imu_values(message), stamp_ns(message.header.stamp),
                                time.monotonic())

    @guarded
    def gravity_vector_callback(self, message: Vector3Stamped) -> None:
        """Take gravity (m/s²) in the model frame ``header.frame_id`` ("" = the root)."""
        self.server.on_gravity_vector(message.header.frame_id,
                                      messages.vector3_values(message.vector), time.monotonic())

    @guarded
    def tip_wrench_callback(self, message: WrenchStamped) -> None:
        """Store the wrench the end-effector applies to the environment (frame in header)."""
        self.server.set_tip_wrench(message.header.frame_id,
                                   messages.wrench_values(message.wrench), time.monotonic())

    @guarded
    def forward_dynamics_callback(self, message: JointTrajectory) -> None:
        """Answer one request: the request with every point's accelerations, or an error.

        On error the response has the request's header (``frame_id`` = request id) and no
        points, and ``~/forward_dynamics/error`` gets the reason (name = request id).
        """
        try:
            response = self.forward_dynamics_response(message)
        except RequestError as error:
            self._answer_error(message, str(error))
            return
        self._answers.publish(self._fd_response_pub, response, self._fd_requests)

    def forward_dynamics_response(self, message: JointTrajectory) -> JointTrajectory:
        """The request itself with every point's ``accelerations`` (rad/s² / m/s²) filled.

        :raises RequestError: no model, inactive, too many points, bad names or fields, or the
            dynamics cannot answer (e.g. a singular mass matrix).
        """
        now = time.monotonic()
        serving = self.server.admit("forward_dynamics", len(message.points), now)
        if isinstance(serving, Rejection):  # from here on one model answers the whole request
            raise RequestError(serving.detail)
        request = trajectory_arrays(message, serving, True, effort_required=True,
                                    fields=messages.REQUEST_FIELDS)
        accelerations = self.server.forward_dynamics(
            serving, *(request.arrays[field] for field in messages.REQUEST_FIELDS), now)
        if isinstance(accelerations, Rejection):
            raise RequestError(accelerations.detail)
        messages.set_joint_columns(message, "accelerations", accelerations, request, serving)
        return message

    def _answer_error(self, message: JointTrajectory, reason: str) -> None:
        request_id = message.header.frame_id
        self.server.forward_dynamics_failed(request_id, reason, time.monotonic())
        self._answers.publish(self._fd_response_pub, JointTrajectory(
            header=message.header, joint_names=message.joint_names), self._fd_requests)
        self._answers.publish(self._fd_error_pub, messages.request_error_status(
            request_id, reason, self.node.get_fully_qualified_name()), self._fd_requests)

    # ------------------------------------------------------------------ timers
    def _clock_stamp(self):
        return self.node.get_clock().now().to_msg()

    @guarded
    def stale_check_callback(self) -> None:
        """Stop torque outputs (or publish zeros once) when joint_states stop arriving."""
        # Also after a parameter set that rclpy's TimeSource took and a later callback refused
        # (rclpy then switches the clock without a post-set callback): at most one period late.
        self._sim_time = self._clock.ros_time_is_active
        now = time.monotonic()
        try:
            outputs = self.server.tick(now)
        finally:  # planned again even if the tick failed: never left at a 1 ms period
            self.plan_stale_check(now)
        if outputs is not None:
            self.publish(outputs, self._clock_stamp())

    def diagnostics_status(self) -> DiagnosticStatus:
        """The node's DiagnosticStatus: model, rates, latency, staleness, rejections."""
        status = messages.diagnostic_status(self.server.diagnostics(time.monotonic()),
                                            f"{self.node.get_name()}: dynamics")
        status.values.append(KeyValue(key="scheduling", value=scheduling.summary()
                                      + self._scheduling_refused))
        # Answers that went out before their requesters could be seen to hear them (at the
        # gate's limit or past its cap): each may have been lost (answer_gate).
        status.values.append(KeyValue(key="answers_sent_unmatched", value=str(
            self._answers.sent_unmatched if self._answers is not None else 0)))
        if self._worker is not None:
            self._worker.decorate(status)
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

    serving_model = property(lambda self: self.transport.server.serving,
                             doc="The model being served (None while waiting for one).")
    rejection_counts = property(lambda self: self.transport.rejection_counts(),
                                doc="Rejected inputs counted by reason code (with the "
                                "forward-dynamics worker's).")
    stale = property(lambda self: self.transport.server.stale,
                     doc="True while joint_states are older than ``stale_timeout``.")
    model_error = property(lambda self: self.transport.server.model_error,
                           doc="Why no model is served, or why a description was refused.")

    def diagnostics_status(self) -> DiagnosticStatus:
        """See :meth:`DynamicsTransport.diagnostics_status`."""
        return self.transport.diagnostics_status()

    def destroy_node(self):
        """Stop the forward-dynamics worker process, then destroy the node."""
        self.transport.close()
        return super().destroy_node()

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
              "tip_wrench_callback", "forward_dynamics_callback", "base_imu_callback",
              "gravity_vector_callback"):
    setattr(DynamicsFacade, _name, _forwarded(_name))


class DynamicsNode(DynamicsFacade, AcceptsUntypedOverrides, Node):
    """Publishes gravity and inverse-dynamics torques and serves forward dynamics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        # the overrides declared, so the transport can read the user-named ones (tools.*,
        # command_groups.*) through the public API: see parameters.take_overrides
        kwargs.setdefault("automatically_declare_parameters_from_overrides", True)
        super().__init__(node_name, **kwargs)
        with destroyed_on_error(self):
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
