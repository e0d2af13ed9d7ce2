"""The serving core: every rule that decides which torque goes out, without ROS.

:class:`DynamicsServer` takes plain data (names, float sequences, numpy arrays, stamps in ns,
monotonic times in s) and returns what to publish (:class:`Outputs`), a :class:`Rejection`
with a reason code, or None (nothing to say). It owns

* the served model (:class:`~robot_dynamics_ros.server.serving.ServingModel`, swapped whole),
  its settings, the last robot description and why a model was refused;
* the joint-state merger, freshness and staleness (``stale_timeout``, ``on_stale``), the stamp
  ordering reset after a stale period;
* the stored reference and tip wrench with their expiry; the payload ramp; the residual filter;
* the base's motion (``~/base_imu`` through an
  :class:`~robot_dynamics_ros.core.base_motion.ImuBaseMotion`, ``~/gravity_vector``), its
  freshness (``base_motion.timeout``) and what stale base motion does (``base_motion.on_stale``);
* the output gate and gain (a lifecycle node's inactive state and activation ramp), effort
  clamping with saturation counts, refusal of non-finite torques;
* rejection counts by reason code (with throttled log lines), rates, latency, and the values
  diagnostics report (:class:`Diagnostics`).

Time is always passed in (``now``: monotonic s); nothing here reads a clock, so tests drive
it deterministically. Log lines go to the ``log(level, text)`` callable given at construction
(``level`` is ``"debug"``, ``"info"``, ``"warning"`` or ``"error"``). Torques are in N·m (N for
prismatic joints), in model joint order (:attr:`ServingModel.joint_names`) unless said.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
import math
import os

import numpy as np

from robot_dynamics_ros.core.base_motion import (
    BaseMotion,
    BaseMotionError,
    ImuBaseMotion,
    ImuMount,
)
from robot_dynamics_ros.core.dynamics import DynamicsError, TipWrench, clamp_to_limits
from robot_dynamics_ros.core.identification import AccelerationFilter, ResidualRms
from robot_dynamics_ros.core.joint_mapping import tuple_getter
from robot_dynamics_ros.core.model_loading import ModelLoadError
from robot_dynamics_ros.server.runtime_stats import LatencyWindow, RateMeter, RejectionLog
from robot_dynamics_ros.server.serving import ServingModel, build_serving_model, load_from_settings
from robot_dynamics_ros.server.settings import (
    MODEL_SOURCE_PARAMETERS,
    SPEC_BY_NAME,
    Settings,
    SettingsError,
)

#: Diagnostic levels (the values of diagnostic_msgs/DiagnosticStatus).
OK, WARN, ERROR = 0, 1, 2
#: Errors that mean "this model or these settings cannot be served" (never a bug).
MODEL_ERRORS = (ModelLoadError, SettingsError, DynamicsError, ValueError)
#: The stamp ordering never locks out good data for long: once otherwise valid joint_states
#: have been refused as ``stamp_backwards`` without a break (no accepted message of this
#: model's joints in between) for ORDERING_RESET_AFTER_S and at least
#: ORDERING_RESET_AFTER_MESSAGES messages, the ordering is reset and the message accepted
#: (warning). A reordered message (best effort, two paths) is one or two refusals between
#: accepted ones, never a run; a run means the newest stamp itself is wrong (a source stamped
#: ahead, a clock stepped back). 0.1 s is 1/5 of the default stale_timeout (outputs pause for
#: less than a stale period would stop them) and 5 periods of a 50 Hz source; the count keeps a
#: 10 Hz source from resetting on one late message.
ORDERING_RESET_AFTER_S = 0.1
ORDERING_RESET_AFTER_MESSAGES = 3
#: Refusals of this robot's joint_states for their stamp alone: diagnostics WARN meanwhile.
STAMP_REJECTIONS = frozenset({"stamp_backwards", "too_old", "future_stamp"})
#: stale_timeout for the stall check when it is 0 (disabled): see stale_check_period.
STALL_THRESHOLD_WITHOUT_TIMEOUT = 0.5


def batch_threads(configured: int) -> int:
    """Threads of a batch: ``forward_dynamics.threads``, or for 0 the usable CPUs less one.

    On the 2-core benchmark machine 0 means 1: under a 1 kHz torque stream a 2-thread batch
    is no faster (113 000 vs 109 000 points/s) and takes the stream's core (issue 12).
    """
    if configured > 0:
        return configured
    return max(1, len(os.sched_getaffinity(0)) - 1)


def floats_within(values, bounds) -> bool:
    """Whether every value (a sequence of Python floats) lies in its ``(low, high)`` bound.

    NaN lies in none. Example: ``floats_within((0.5, 2.0), ((0, 1), (0, 1)))`` is False.
    """
    for value, (low, high) in zip(values, bounds, strict=True):
        if not low <= value <= high:
            return False
    return True


def all_within(values: np.ndarray, bounds) -> bool:
    """Whether every value of an array lies in its ``(low, high)`` bound (NaN lies in none).

    Python floats: for a handful of joints one ``tolist()`` and a loop cost less than the
    four numpy calls of a vectorised check, when a callback runs once per millisecond with
    cold caches (issue 12). Example: ``all_within(np.array([0.5, 2.0]), ((0, 1), (0, 1)))``
    is False.
    """
    return floats_within(values.tolist(), bounds)


def _left_out(suppressed: int) -> str:
    """`` (N more since the last report)`` for a throttled log line, or nothing."""
    return f" ({suppressed} more since the last report)" if suppressed else ""


def stale_check_period(stale_timeout: float) -> float:
    """The longest interval between two calls of :meth:`DynamicsServer.tick` by the node, s.

    ``stale_timeout`` / 2, at least STALE_CHECK_MIN_INTERVAL (with the timeout disabled,
    0 s: STALL_THRESHOLD_WITHOUT_TIMEOUT / 2). The node calls ``tick`` sooner when the newest
    joint_states would go stale sooner (:meth:`DynamicsServer.next_check_delay`), so
    staleness is seen STALE_CHECK_MARGIN after the timeout, however long this period (but
    never sooner than STALE_CHECK_MIN_INTERVAL after the previous tick). Each
    tick is an executor wake-up of ~0.1 ms CPU on the benchmark machine: the 20 Hz of a fixed
    period of timeout / 10 were 2 % of the 1 kHz torque path's CPU (issue 12); under a
    stream the node now ticks about twice per ``stale_timeout``. A tick later than planned
    by more than this period is a stall (:meth:`DynamicsServer.tick`). Example: the default
    0.5 s gives 0.25 s.
    """
    return max(STALE_CHECK_MIN_INTERVAL,
               (stale_timeout or STALL_THRESHOLD_WITHOUT_TIMEOUT) / 2.0)


#: How long after the newest joint_states' stale moment the stale check is planned, s: the
#: check must find them older than ``stale_timeout``, not equal.
STALE_CHECK_MARGIN = 0.001
#: The shortest interval between two stale checks, s: under a stream with a small
#: ``stale_timeout`` (10-40 ms) the stale moment is always that close, and planning at it
#: woke the node up to 100 times a second (a hostile review); the fixed tenth of the timeout
#: before had the same floor. Staleness is then seen up to 20 ms late for such timeouts.
STALE_CHECK_MIN_INTERVAL = 0.02


#: Parameter names, longest first: the one a refusal's text starts with is the one it is about.
_NAMES_LONGEST_FIRST = sorted(SPEC_BY_NAME, key=len, reverse=True)


def model_refusal(error: Exception, settings: Settings, source: str = "") -> str:
    """The reason a model (or settings change) was refused, naming the parameter it is about.

    Checks of the settings against the model already start with the parameter's name
    (``payload.frame 'x' is not a frame of the model``); a load error gets the model source's
    name in front (``robot: unknown robot name 'x'``; ``source`` overrides it, e.g. for the
    robot_description topic). Anything else is an internal error: reported with its type, so
    that it is refused like bad input instead of ending the node.

    >>> from robot_dynamics_ros.server.settings import PARAMETERS, settings_from_values
    >>> settings = settings_from_values({**{s.name: s.default for s in PARAMETERS},
    ...                                  "robot": "ur5"})
    >>> model_refusal(ModelLoadError("unknown robot name 'x'"), settings)
    "robot: unknown robot name 'x'"
    >>> model_refusal(RuntimeError("no home"), settings)
    'internal error while loading the model: RuntimeError: no home'
    """
    text = str(error).replace("\n", " ")
    if not isinstance(error, MODEL_ERRORS):
        return f"internal error while loading the model: {type(error).__name__}: {text}"
    if any(text.startswith(name) for name in _NAMES_LONGEST_FIRST):
        return text
    if isinstance(error, ModelLoadError):
        named = source or next((name for name in ("robot_description", "urdf_path", "robot")
                                if getattr(settings, name)), "robot_description")
        return f"{named}: {text}"
    return text


def _no_log(level: str, text: str) -> None:
    """Default log sink: drop the line."""


def _nobody_listens(output: str) -> bool:
    """Default ``listening``: no optional output has a subscriber."""
    return False


@dataclass(frozen=True)
class Rejection:
    """An input refused (counted under ``reason``, a short code); ``detail`` says why."""

    reason: str
    detail: str


@dataclass(slots=True)
class Outputs:
    """What to publish for one input; a field is None when that output is not to be published.

    Torques (N·m / N) are already gain-scaled and clamped. ``joint_names`` is the order of
    ``gravity``, ``inverse_dynamics`` and ``coriolis``; the ``*_command`` arrays are in
    ``command_joints`` order (None without ``command_joints``); the ``*_groups`` dicts hold one
    array per ``command_groups.<group>`` in that group's order (None without groups);
    ``residual`` holds only the
    joints in ``residual_names`` (those whose effort is known); ``mass_matrix`` is dof × dof
    (kg·m² / kg).
    """

    joint_names: tuple[str, ...]
    #: A float64 vector, or (the raw lane's ``~/gravity``) a list of Python floats.
    gravity: np.ndarray | list[float] | None = None
    #: Like ``gravity``; the lane's is a tuple of Python floats.
    gravity_command: np.ndarray | tuple[float, ...] | None = None
    inverse_dynamics: np.ndarray | None = None
    inverse_dynamics_command: np.ndarray | None = None
    gravity_groups: dict[str, np.ndarray] | None = None
    inverse_dynamics_groups: dict[str, np.ndarray] | None = None
    coriolis: np.ndarray | None = None
    residual: np.ndarray | None = None
    residual_names: list[str] | None = None
    mass_matrix: np.ndarray | None = None


@dataclass(frozen=True)
class Diagnostics:
    """The status to report: ``level`` (OK / WARN / ERROR), a message and key → value pairs."""

    level: int
    message: str
    hardware_id: str
    values: dict[str, object]


class DynamicsServer:
    """The serving state machine of the dynamics node (see the module docstring).

    :param settings: the validated start-up settings.
    :param log: ``log(level, text)`` sink for log lines.
    :param active: whether torque outputs start enabled (a lifecycle node starts inactive).
    """

    def __init__(self, settings: Settings, log: Callable[[str, str], None] = _no_log,
                 active: bool = True, now: float = 0.0):
        self._settings = settings
        self._log = log
        self._serving: ServingModel | None = None
        self._pending: tuple[Settings, ServingModel | None, bool] | None = None
        #: Why there is no model (or why the last description was refused); "" when serving.
        self.model_error = ""
        #: The latest URDF received on robot_description (None before the first).
        self.description: str | None = None
        #: The latest description was refused and is not served: a parameter change tries
        #: it again (the model it would replace keeps serving meanwhile).
        self._description_refused = False
        #: False: descriptions are stored and parameter changes validated, but no model is
        #: installed (an unconfigured lifecycle node).
        self.loading = True
        self._ignored_description_logged = False
        self._unconfigured_logged = False
        self._rejections = RejectionLog(period=1.0)
        #: Throttle of the stale / fresh-again log lines (see _go_stale).
        self._transitions = RejectionLog(period=1.0)
        self._warned_unknown: set[str] = set()
        self._input_rate, self._output_rate = RateMeter(now), RateMeter(now)
        self._compute_latency = LatencyWindow()
        self._last_joint_state_time: float | None = None
        self._stale = False
        #: (receive time, positions, velocities, accelerations, mask of joints given)
        self._reference: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._tip_wrench: tuple[float, TipWrench] | None = None
        self._residual_state: tuple[ServingModel, AccelerationFilter, ResidualRms] | None = None
        self._forward_dynamics_requests = self._forward_dynamics_errors = 0
        #: (receive time of the first, count) of the current run of stamp_backwards refusals.
        self._backwards_run: tuple[float, int] | None = None
        #: (time, reason, detail) of the last rejection; the last stall (time, seconds).
        self._last_rejection: tuple[float, str, str] | None = None
        self._last_stamp_rejection: tuple[float, str, str] | None = None
        self._last_tick: float | None = None
        #: When the node planned its next tick for (next_check_delay), or None.
        self._tick_due: float | None = None
        self._stalls, self._longest_stall, self._last_stall = 0, 0.0, None
        #: (model, lower, upper, counts, last warning time) of the URDF position-limit check.
        self._limits_state: tuple | None = None
        #: on_steady_joint_state's plan for the last names and layout (see _steady_lane).
        self._lane: list | None = None
        self._active = active
        self._activated_at: float | None = None
        self._ramp = 0.0
        #: (what it was built for, the IMU's base motion, receive time and filter time of the
        #: newest reading), see :meth:`on_base_imu`.
        self._imu: tuple[tuple, ImuBaseMotion] | None = None
        self._imu_received: float | None = None
        self._imu_time = 0.0
        #: (receive time, frame, vector in that frame) of the newest ~/gravity_vector, and the
        #: vector in the root frame for the model it was converted for.
        self._gravity_vector: tuple[float, str, np.ndarray] | None = None
        self._gravity_in_base: tuple[object, np.ndarray] | None = None
        self._base_source = "fixed"

    # ------------------------------------------------------------------ state
    @property
    def settings(self) -> Settings:
        """The settings in force."""
        return self._settings

    @property
    def serving(self) -> ServingModel | None:
        """The model being served (None while waiting for one)."""
        return self._serving

    @property
    def stale(self) -> bool:
        """True while joint_states are older than ``stale_timeout``."""
        return self._stale

    @property
    def forward_dynamics_counts(self) -> tuple[int, int]:
        """(requests, refused requests) of forward dynamics since the start.

        The two counts :meth:`diagnostics` reports, without building the rest of it (rates
        and latency percentiles): the worker sends them with its heartbeat.
        """
        return self._forward_dynamics_requests, self._forward_dynamics_errors

    @property
    def rejection_counts(self) -> dict[str, int]:
        """Rejected inputs counted by reason (the keys are the reason codes)."""
        return dict(self._rejections.counts)

    def reject(self, reason: str, detail: str, now: float) -> Rejection:
        """Count a rejection; log it (throttled per reason: 1 line/s, with the count skipped)."""
        suppressed = self._rejections.reject(reason, now)
        self._last_rejection = (now, reason, detail)
        if reason in STAMP_REJECTIONS:
            self._last_stamp_rejection = self._last_rejection
        if suppressed is not None:
            self._log("warning", f"rejected {reason}: {detail}{_left_out(suppressed)}")
        return Rejection(reason, detail)

    def record_compute_latency(self, seconds: float) -> None:
        """Add the measured cost of one joint_states message (convert, compute, publish), s."""
        self._compute_latency.record(seconds)

    # ------------------------------------------------------------------ gate and gain
    @property
    def active(self) -> bool:
        """Whether torque outputs are published at all (the lifecycle gate)."""
        return self._active

    def activate(self, now: float, ramp: float = 0.0) -> None:
        """Enable the outputs; they ramp linearly from 0 to full over ``ramp`` s from ``now``."""
        self._active, self._activated_at, self._ramp = True, now, ramp

    def set_ramp(self, ramp: float) -> None:
        """Change the activation ramp duration (s); applies to a ramp in progress too."""
        self._ramp = ramp

    def deactivate(self) -> None:
        """Disable every torque output (joint states are still merged)."""
        self._active, self._activated_at = False, None

    def output_gain(self, now: float) -> float:
        """Factor applied to every torque output at ``now``: ``min(1, (now - t_on) / ramp)``."""
        if not self._active:
            return 0.0
        if self._activated_at is None or self._ramp <= 0.0:
            return 1.0
        return min(1.0, max(0.0, (now - self._activated_at) / self._ramp))

    # ------------------------------------------------------------------ models and settings
    def load_initial(self, now: float) -> bool:
        """Load the model the settings name; False (reason in :attr:`model_error`) on failure."""
        settings = self._settings
        if not settings.has_model_source:
            self._log("info", "no robot model parameter set: waiting for robot_description")
            return False
        try:
            self._install(build_serving_model(load_from_settings(settings), settings, None, now))
        except Exception as error:  # noqa: BLE001 - refused with the reason, never raised
            self.model_error = model_refusal(error, settings)  # the caller reports it
            return False
        return True

    def set_robot_description(self, urdf: str, now: float) -> str | None:
        """Serve the URDF of the robot_description topic; the reason when it is refused.

        The URDF is kept in every case (a later parameter change is tried against it). It is
        ignored while a parameter names the model, and only stored while not :attr:`loading`.
        """
        self.description = urdf
        settings = self._settings
        if settings.has_model_source:
            if not self._ignored_description_logged:
                self._ignored_description_logged = True
                self._log("info", "robot_description received but a parameter names the "
                          "model; ignored")
            return None
        if not self.loading:
            return None
        try:
            serving = build_serving_model(load_from_settings(settings, urdf), settings,
                                          self._serving, now)
        except Exception as error:  # noqa: BLE001 - refused with the reason, never raised
            reason = model_refusal(error, settings, "robot_description topic")
            self.model_error = f"robot_description refused: {reason}"
            self._description_refused = True
            keeps = "the previous model keeps serving" if self._serving else "no model yet"
            self._log("error", f"robot_description refused ({keeps}): {reason}")
            return reason
        self._description_refused = False
        self._install(serving)
        return None

    def prepare(self, settings: Settings, changed: Collection[str], now: float) -> str | None:
        """Validate a settings change as a whole (model rebuilt if needed); None or the reason.

        Nothing changes until :meth:`commit`; a refused change leaves the old state in force.
        ``changed``: the names of the parameters that change (model-source ones reload).
        """
        serving = self._serving
        reload = any(name in MODEL_SOURCE_PARAMETERS for name in changed)
        # The last robot_description was refused with the old settings: try it with the new
        # ones (robot_state_publisher latches it once; without this the node would wait for
        # ever, or serve the robot before it until restarted). Still refused, the change
        # applies to what serves (or to no model): a change that is not about the description
        # (stale_timeout) must not be refused for it. Not while unconfigured: nothing would
        # be installed, and the stored description is not the model the node will be
        # configured with.
        retry = (self.loading and not settings.has_model_source
                 and self.description is not None
                 and (serving is None or self._description_refused))
        from_description = False
        try:
            candidate = None
            if retry:
                try:
                    candidate = build_serving_model(
                        load_from_settings(settings, self.description), settings, serving, now)
                    from_description = True
                except Exception:  # noqa: BLE001 - still refused: model_error says why
                    candidate = None
            if candidate is not None:
                pass
            elif reload and settings.has_model_source:
                candidate = build_serving_model(load_from_settings(settings), settings,
                                                serving, now)
            elif reload and serving is not None:
                loaded = load_from_settings(settings, serving.loaded.urdf_xml)
                candidate = build_serving_model(loaded, settings, serving, now)
            elif serving is not None:
                candidate = build_serving_model(serving.loaded, settings, serving, now)
        except Exception as error:  # noqa: BLE001 - refused with the reason, never raised
            return model_refusal(error, settings)
        self._pending = (settings, candidate, from_description)
        return None

    def commit(self) -> None:
        """Apply what :meth:`prepare` accepted (no-op without one)."""
        if self._pending is None:
            return
        settings, candidate, from_description = self._pending
        self._pending = None
        self._settings = settings
        if candidate is None or not self.loading:
            return
        if from_description:
            self._description_refused = False
            self._log("info", "the robot_description refused before is served now")
        if self._serving is None or candidate.loaded is not self._serving.loaded:
            self._install(candidate)
        else:
            self._serving = candidate

    def apply(self, settings: Settings, changed: Collection[str], now: float) -> str | None:
        """:meth:`prepare` and :meth:`commit` in one (all-or-nothing); None or the reason."""
        reason = self.prepare(settings, changed, now)
        if reason is None:
            self.commit()
        return reason

    def release(self) -> None:
        """Drop the model and every stored input (lifecycle cleanup); outputs off."""
        self.deactivate()
        self._serving = self._pending = self._reference = self._tip_wrench = None
        self._imu = self._imu_received = self._gravity_vector = self._gravity_in_base = None
        self._last_joint_state_time = None
        self._stale = False
        self._unconfigured_logged = False  # said again once the node is unconfigured again

    def _install(self, serving: ServingModel) -> None:
        previous = self._serving
        self._serving = serving
        self.model_error = ""
        # A reference or tip wrench was given for the previous model's joints and frames: it
        # must not be applied to another robot (different joints, or same count, other meaning).
        if previous is not None and (self._reference is not None or self._tip_wrench is not None):
            self._log("warning", "new robot model: the stored ~/reference and ~/tip_wrench are "
                      "dropped; send them again for the new model")
        self._reference = self._tip_wrench = None
        dynamics = serving.dynamics
        self._log("info", f"serving {serving.loaded.name} ({serving.loaded.source}): "
                  f"{dynamics.dof} joints, nq={dynamics.nq}, nv={dynamics.nv}")
        for warning in serving.loaded.warnings:
            self._log("warning", f"model: {warning}")

    # ------------------------------------------------------------------ joint states
    def on_joint_state(self, names: Sequence[str], positions: Sequence[float],
                       velocities: Sequence[float], efforts: Sequence[float], stamp_ns: int,
                       now: float, listening: Callable[[str], bool] = _nobody_listens,
                       clock_ns: int = 0) -> Outputs | Rejection | None:
        """Merge one joint_states message; return the torques to publish.

        :param names: joint names; ``positions`` (rad / m) the same length; ``velocities``
            (rad/s / m/s) and ``efforts`` (N·m / N) empty or the same length.
        :param stamp_ns: header stamp, ns (0 = unstamped: no ordering or age check).
        :param now: receive time, monotonic s.
        :param listening: ``listening(output)`` says whether ``"coriolis"``,
            ``"mass_matrix"`` or ``"residual"`` has a subscriber (asked only when the
            ``publish.*`` setting does not force it).
        :param clock_ns: the node's ROS clock at processing time, ns (0 = unknown). Clock
            assumption: the publisher's clock and this one agree (same machine, or synchronised;
            with ``use_sim_time`` both are sim time). A stamp more than ``stale_timeout`` older
            than it is refused (``too_old``: data that old must not become a torque, e.g. after
            this node stalled), and so is one more than ``stale_timeout`` newer
            (``future_stamp``: it would poison the ordering).
        :return: the outputs; a :class:`Rejection`; or None when there is nothing to publish
            (only other robots' joints, or outputs disabled).
        """
        serving = self._serving
        if serving is None and not self.loading:
            # An unconfigured lifecycle node: expected, counted, said once per state entry.
            self._rejections.counts["unconfigured"] += 1
            if not self._unconfigured_logged:
                self._unconfigured_logged = True
                self._log("info", "joint_states ignored while unconfigured (configure the "
                          "node to serve torques)")
            return Rejection("unconfigured", "the node is not configured (lifecycle)")
        if serving is None:
            return self.reject("no_model",
                               f"no robot model yet ({self.model_error or 'waiting'})", now)
        merger, timeout = serving.merger, self._settings.stale_timeout
        last = self._last_joint_state_time
        if timeout and last is not None and not self._stale and now - last > timeout:
            self._go_stale(now - last, None, now)  # a gap the tick has not seen (a stall)
        update = merger.update(names, positions, velocities, efforts, stamp_ns, now, clock_ns,
                               int(timeout * 1e9) if self._settings.stamp_check else 0)
        if not update.accepted and update.reason == "stamp_backwards":
            update = self._ordering_lockout(merger, update, names, positions, velocities,
                                            efforts, stamp_ns, now)
        if not update.accepted:
            return self.reject(update.reason, update.detail, now)
        self._input_rate.tick()
        if update.unknown_names:
            self._warn_unknown(update.unknown_names)
        if not update.matched:
            return None  # only other robots' joints: not fresh data about this one
        self._backwards_run = None
        self._last_joint_state_time = now
        if self._stale:
            self._stale = False
            suppressed = self._transitions.reject("fresh", now)
            if suppressed is not None:
                self._log("info", "joint_states fresh again: torque outputs resume"
                          + _left_out(suppressed))
        if not self._active:
            return None  # inactive (lifecycle): the state is kept up to date, nothing published
        if not merger.complete:
            return self.reject("incomplete", "waiting for joints never seen yet: "
                               + ", ".join(merger.missing_names()), now)
        return self._merged_outputs(serving, len(efforts) > 0, stamp_ns, now, listening)

    def on_steady_joint_state(self, names: tuple[str, ...], values: np.ndarray, columns,
                              stamp_ns: int, now: float,
                              listening: Callable[[str], bool] = _nobody_listens,
                              clock_ns: int = 0) -> Outputs | Rejection | None:
        """:meth:`on_joint_state` for the common message, when it can be taken whole.

        The steady state of a stream: every joint of the model named, every value finite,
        stamps in order, the node active and fresh. Then the message is merged with a few
        array operations (:meth:`JointStateMerger.update_all`) instead of a pass over its
        values, and the torques are computed by the same code as :meth:`on_joint_state`'s,
        with the same result and the same counts.

        :param names: the message's joint names; the same tuple object for the same names
            (the raw decoder's), so that the gather index is looked up by identity.
        :param values: the message's values, flat, as Python floats (a tuple, see
            :meth:`~robot_dynamics_ros.ros.cdr.JointStateDecoder.values_same_layout`):
            position, velocity and effort start at ``columns`` (None: the message has none),
            each ``len(names)`` long.
        :return: None: not taken, nothing changed; call :meth:`on_joint_state` with the
            message. Otherwise what :meth:`on_joint_state` would have returned.
        """
        serving = self._serving
        if serving is None or not self._active or self._stale:
            return None  # stale: on_joint_state makes it fresh again (and says so)
        timeout = self._settings.stale_timeout
        last = self._last_joint_state_time
        if timeout and (last is None or now - last > timeout):
            return None  # the first message, or after a gap: on_joint_state judges it
        lane = self._lane
        if lane is None or lane[0] is not serving or lane[1] is not names or lane[2] != columns:
            lane = self._lane = self._steady_lane(serving, names, columns)
        gather = lane[3]
        if gather is None:
            return None
        gathered = gather(values)  # Python floats in model order: no numpy call
        if not serving.merger.update_all(
                gathered, lane[5], lane[6], stamp_ns, now, clock_ns,
                int(timeout * 1e9) if self._settings.stamp_check else 0):
            return None
        has_effort, unknown, gravity_only = lane[6], lane[7], lane[8]
        self._input_rate.tick()
        if unknown:
            self._warn_unknown(unknown)
            lane[7] = ()  # warned: once is enough
        self._backwards_run = None
        self._last_joint_state_time = now
        if gravity_only:
            outputs = self._gravity_only_outputs(serving, now, listening, has_effort,
                                                 gathered[:lane[4]])
            if outputs is not None:
                return outputs
        return self._merged_outputs(serving, has_effort, stamp_ns, now, listening)

    def _gravity_only_outputs(self, serving: ServingModel, now: float,
                              listening: Callable[[str], bool], has_effort: bool,
                              positions) -> Outputs | None:
        """:meth:`_merged_outputs` when only ``~/gravity`` (and its command) is due, or None.

        The lane's common case in a few lines instead of the general tail's checks: the
        settings allow nothing else (``_steady_lane`` checked them), no reference or base
        motion is in force, nobody listens to the other outputs, the output gain is 1, every
        position is within its limits and every torque finite within its limit. None, with
        nothing changed, when any of that does not hold: the general tail then computes the
        same outputs (``test/test_steady_lane.py`` compares the two). ``positions``: the
        positions just merged, as Python floats (what the merger holds, without a numpy call).
        """
        if (self._gravity_vector is not None or serving.ramp is not None
                or (self._reference is not None
                    and serving.settings.feedforward_state == "measured"
                    and self._active_reference(now) is not None) or listening("coriolis")
                or listening("mass_matrix") or (has_effort and listening("residual"))):
            return None
        activated_at = self._activated_at
        if activated_at is not None and self._ramp > 0.0 and now - activated_at < self._ramp:
            return None  # ramping up: the gain is below 1
        timeout = self._settings.stale_timeout
        merger = serving.merger
        if timeout:
            merger.age_out(now, timeout)
        if not floats_within(positions, self._limits(serving)[5]):
            return None
        gravity = serving.dynamics.holding_torque_list(merger.positions)
        if not floats_within(gravity, serving.effort_bounds):
            return None
        outputs = Outputs(serving.joint_names, gravity)
        if serving.command_pick is not None:
            outputs.gravity_command = serving.command_pick(gravity)
        self._output_rate.tick()
        return outputs

    @staticmethod
    def _steady_lane(serving: ServingModel, names: tuple[str, ...], columns) -> list:
        """The lane of one name tuple and layout, a list (``unknown`` is emptied once warned).

        ``[serving, names, columns, gather, dof, has_velocity, has_effort, unknown,
        gravity_only]``; ``gather(values)`` picks a message's values in model order
        (positions, then velocities and efforts if present: one ``itemgetter`` call), None:
        messages with these names never take the steady lane; ``gravity_only``: the
        settings allow :meth:`_gravity_only_outputs`.
        """
        index = serving.merger.gather_index(names, columns)
        dof = len(serving.joint_names)
        if index is None:
            return [serving, names, columns, None, dof, False, False, (), False]
        gather = tuple_getter(index.ravel().tolist())
        unknown = serving.merger.unknown_names(names)
        settings = serving.settings
        gravity_only = not (settings.base_motion_imu_frame or settings.publish_coriolis
                            or settings.publish_residual or settings.publish_mass_matrix
                            or serving.command_groups is not None)
        return [serving, names, columns, gather, dof, columns[1] is not None,
                columns[2] is not None, unknown, gravity_only]

    def _merged_outputs(self, serving: ServingModel, has_efforts: bool, stamp_ns: int,
                        now: float, listening: Callable[[str], bool]) -> Outputs | Rejection:
        """After a complete state was merged while active: the outputs of this message."""
        timeout = self._settings.stale_timeout
        if timeout:
            serving.merger.age_out(now, timeout)
        self._check_position_limits(serving, now)
        if serving.ramp is not None:
            serving.advance_payload_ramp(now)
        return self._joint_state_outputs(serving, has_efforts, stamp_ns, now, listening)

    def _ordering_lockout(self, merger, update, names, positions, velocities, efforts,
                          stamp_ns: int, now: float):
        """Reset the stamp ordering after a stale period or a long run of refusals."""
        if self._stale:
            # Silent for longer than stale_timeout, now older stamps: a restarted source (or a
            # reset sim clock). Start the ordering afresh instead of refusing it forever.
            why = "after a stale period"
        else:
            first, count = self._backwards_run or (now, 0)
            self._backwards_run = (first, count + 1)
            if count + 1 < ORDERING_RESET_AFTER_MESSAGES or now - first < ORDERING_RESET_AFTER_S:
                return update
            why = (f"after {count + 1} messages refused over {now - first:.3f} s "
                   "(a stamp ahead of the others, or a clock stepped back)")
        self._log("warning", f"joint_states stamps restarted {why}: {update.detail}; "
                  "ordering reset")
        merger.reset_stamps()
        self._backwards_run = None
        return merger.update(names, positions, velocities, efforts, stamp_ns, now)

    def _limits(self, serving: ServingModel) -> list:
        """``[loaded, lower, upper, counts, last_warned, bounds]`` of the served model.

        ``bounds``: ``(lower, upper)`` per joint as Python floats (rad / m), for the 1 kHz
        check; ``counts``: messages with the joint outside them.
        """
        state = self._limits_state
        if state is None or state[0] is not serving.loaded:
            limits = serving.dynamics.joint_limits
            state = [serving.loaded, limits.position_lower, limits.position_upper,
                     np.zeros(serving.dynamics.dof, dtype=np.int64), -math.inf,
                     tuple(zip(limits.position_lower.tolist(),
                               limits.position_upper.tolist(), strict=True))]
            self._limits_state = state
        return state

    def _check_position_limits(self, serving: ServingModel, now: float) -> None:
        """Count (and warn, 1 line/s) positions outside the URDF limits; they are still served."""
        state = self._limits(serving)
        _, lower, upper, counts, last_warned, bounds = state
        q = serving.merger.positions
        if all_within(q, bounds):  # the 1 kHz answer, without numpy
            return
        outside = (q < lower) | (q > upper)
        if not outside.any():
            return
        counts[outside] += 1
        if now - last_warned >= 1.0:
            state[4] = now
            shown = ", ".join(f"{serving.joint_names[i]} = {q[i]:.4g} (limits [{lower[i]:.4g}, "
                              f"{upper[i]:.4g}])" for i in np.flatnonzero(outside)[:10])
            self._log("warning", f"joint position outside its URDF limits (torques still "
                      f"computed): {shown}")

    def _joint_state_outputs(self, serving: ServingModel, has_efforts: bool, stamp_ns: int,
                             now: float, listening: Callable[[str], bool]) -> Outputs:
        dynamics, settings = serving.dynamics, serving.settings
        q, v = serving.merger.positions, serving.merger.velocities
        base = None
        if settings.base_motion_imu_frame or self._gravity_vector is not None:
            base = self._base_motion(serving, now)
            if base is None and settings.base_motion_on_stale == "stop":
                return self.reject("base_motion_stale", "no fresh ~/base_imu or "
                                   "~/gravity_vector (base_motion.on_stale: stop): torque "
                                   "outputs stopped", now)
        outputs = Outputs(serving.joint_names)
        # ~/gravity: what the model predicts holds the robot still, s ⊙ g(q) + o
        gravity = (dynamics.holding_torques(q) if base is None
                   else serving.moving_base().holding_torques(q, base))
        self._finish_torques(serving, outputs, "gravity", gravity, now)
        if settings.feedforward_state == "measured":
            reference = self._active_reference(now)
            if reference is not None:
                self._finish_torques(serving, outputs, "inverse_dynamics", self._inverse_torques(
                    serving, q, v, reference[3], now, base), now)
        if settings.publish_coriolis or listening("coriolis"):
            coriolis = dynamics.coriolis_torques(q, v)
            if np.isfinite(coriolis).all():
                outputs.coriolis = coriolis
        if has_efforts and (settings.publish_residual or listening("residual")):
            self._residual(serving, outputs, stamp_ns, now, base)
        if settings.publish_mass_matrix or listening("mass_matrix"):
            mass = dynamics.mass_matrix(q)
            if np.isfinite(mass).all():
                outputs.mass_matrix = mass
        return outputs

    def _warn_unknown(self, unknown: tuple[str, ...]) -> None:
        new = [name for name in unknown if name not in self._warned_unknown]
        if new and len(self._warned_unknown) < 10_000:
            self._warned_unknown.update(new)
            shown = ", ".join(new[:10]) + (" ..." if len(new) > 10 else "")
            self._log("warning", f"joint_states names not in the model are ignored: {shown}")

    def _finish_torques(self, serving: ServingModel, outputs: Outputs, name: str,
                        torques: np.ndarray, now: float) -> None:
        """Gain, finiteness and clamping of one torque output; sets ``outputs.<name>``."""
        if not self._active:
            return
        gain = self.output_gain(now)
        if gain != 1.0:
            torques = torques * gain
        # No numpy reduction while every torque is finite and within its limit (the 1 kHz
        # case, see all_within). Otherwise the largest |τ_i| − limit_i is NaN or +inf exactly
        # when some τ_i is (an unlimited joint gives −inf, never +inf), and > 0 exactly when
        # some joint saturates.
        if all_within(torques, serving.effort_bounds):
            excess = -math.inf
        else:
            excess = float(np.subtract(np.abs(torques), serving.effort_limits).max())
        if excess != excess or excess == math.inf:
            self.reject("non_finite_output", f"{name.replace('_', ' ')} torques were not "
                        "finite; not published", now)
            return
        if excess > 0.0 and serving.settings.clamp_to_effort_limits:
            torques, saturated = clamp_to_limits(torques, serving.effort_limits)
            if saturated.any():
                serving.saturation_counts[saturated] += 1
        setattr(outputs, name, torques)
        if serving.command_index is not None:
            setattr(outputs, name + "_command", torques[serving.command_index])
        if serving.command_groups is not None:
            setattr(outputs, name + "_groups", serving.command_groups.split(torques))
        self._output_rate.tick()

    def _residual(self, serving: ServingModel, outputs: Outputs, stamp_ns: int,
                  now: float, base: BaseMotion | None = None) -> None:
        """``~/residual``: measured effort − model torque, for the joints with a known effort.

        Model torque = inverse dynamics of the served model (payload, friction, torque scales
        and offsets included, no tip wrench, no gravity subtraction, no clamping) at the measured
        ``q``, ``q̇`` and ``q̈ = 0``, or with ``residual.acceleration_filter`` the estimate of
        :class:`~robot_dynamics_ros.core.identification.AccelerationFilter` (backward
        difference of ``q̇`` between messages, header stamps as time, first-order low-pass with
        time constant ``residual.filter_time_constant``). Filter and RMS window restart with a
        new model or parameter change. With fresh base motion (``base``) the model torque is
        that of the arm on the moving base.
        """
        settings, merger, dof = serving.settings, serving.merger, serving.dynamics.dof
        state = self._residual_state
        if state is not None and state[0] is serving and state[1] is None:  # after a stale
            state = (serving, AccelerationFilter(dof, settings.residual_filter_time_constant),
                     state[2])
            self._residual_state = state
        if state is None or state[0] is not serving:
            state = (serving, AccelerationFilter(dof, settings.residual_filter_time_constant),
                     ResidualRms(dof, settings.residual_rms_window))
            self._residual_state = state
        _, acceleration_filter, rms = state
        v = merger.velocities
        if settings.residual_acceleration_filter:
            accelerations = acceleration_filter.update(stamp_ns * 1e-9 or now, v)
        else:
            accelerations = np.zeros(dof)
        if settings.stale_timeout:  # an effort field that stopped ages out like q̇ does
            merger.age_out_efforts(now, settings.stale_timeout)
        known = merger.efforts_known
        if base is None:
            model_torques = serving.dynamics.inverse_dynamics(merger.positions, v, accelerations)
        else:
            model_torques = serving.moving_base().inverse_dynamics(merger.positions, v,
                                                                   accelerations, base)
        residual = merger.efforts - model_torques
        if not np.isfinite(residual[known]).all():
            self.reject("non_finite_output", "residual not finite; not published", now)
            return
        rms.record(residual, known)
        outputs.residual = residual[known]
        outputs.residual_names = [name for name, has_effort
                                  in zip(serving.joint_names, known, strict=True) if has_effort]

    # ------------------------------------------------------------------ reference, wrench
    def _active_reference(self, now: float):
        reference = self._reference
        timeout = self._settings.reference_timeout
        if reference is None or (timeout and now - reference[0] > timeout):
            return None
        return reference

    def _active_tip_wrench(self, now: float) -> TipWrench | None:
        stored = self._tip_wrench
        timeout = self._settings.tip_wrench_timeout
        if stored is None or (timeout and now - stored[0] > timeout):
            return None
        return stored[1]

    def _inverse_torques(self, serving: ServingModel, q, v, a, now: float,
                         base: BaseMotion | None = None) -> np.ndarray:
        """``~/inverse_dynamics``: the model effort ``s ⊙ τ + o``, ``− g(q)`` if asked.

        ``subtract_gravity`` removes ``g(q)`` only (the rigid body's, unscaled): a drive that
        compensates gravity itself computes its own ``g(q)``; it does not supply this robot's
        torque offsets or scales, so they stay in the feed-forward.
        """
        if base is not None:
            moving = serving.moving_base()
            torques = moving.inverse_dynamics(q, v, a, base, self._active_tip_wrench(now))
            if serving.settings.subtract_gravity:
                torques -= moving.gravity_torques(q, base)
            return torques
        dynamics = serving.dynamics
        torques = dynamics.inverse_dynamics(q, v, a, self._active_tip_wrench(now))
        if serving.settings.subtract_gravity:
            torques -= dynamics.gravity_torques(q)
        return torques

    def set_reference(self, serving: ServingModel, positions: np.ndarray,
                      velocities: np.ndarray, accelerations: np.ndarray, mask: np.ndarray,
                      now: float) -> Outputs | None:
        """Store the desired state (model order, rad / rad/s / rad/s²; ``mask``: joints given).

        In ``feedforward.state: reference`` (and not stale) the feed-forward torque of this
        state is returned at once; in measured mode only its accelerations are used, with the
        next joint_states. ``serving``: the model the arrays were converted for.
        """
        self._reference = (now, positions, velocities, accelerations, mask)
        if serving.settings.feedforward_state != "reference" or self._stale:
            return None
        serving.advance_payload_ramp(now)  # also without joint_states
        base = None
        if serving.settings.base_motion_imu_frame or self._gravity_vector is not None:
            base = self._base_motion(serving, now)
            if base is None and serving.settings.base_motion_on_stale == "stop":
                self.reject("base_motion_stale", "no fresh base motion: ~/reference "
                            "feed-forward not published", now)
                return None
        outputs = Outputs(serving.joint_names)
        self._finish_torques(serving, outputs, "inverse_dynamics", self._inverse_torques(
            serving, positions, velocities, accelerations, now, base), now)
        return outputs

    # ------------------------------------------------------------------ base motion
    def on_base_imu(self, orientation_xyzw: Sequence[float] | None,
                    angular_velocity: Sequence[float], linear_acceleration: Sequence[float],
                    stamp_ns: int, now: float) -> Rejection | None:
        """Take one ``~/base_imu`` reading (sensor_msgs/Imu values, in the IMU's frame).

        :param orientation_xyzw: quaternion of the IMU in the world, or None when the IMU has
            none (the torques do not depend on it, see ``BaseMotion.from_imu``).
        :param angular_velocity: rad/s; :param linear_acceleration: specific force, m/s²
            (+9.81 along z for a still, level IMU).
        :param stamp_ns: header stamp, ns: the time base of the ω̇ filter (0: ``now``).
        :param now: receive time, monotonic s: freshness is judged on it
            (``base_motion.timeout``), like joint_states.
        """
        serving = self._serving
        if not self._settings.base_motion_imu_frame:
            return self.reject("base_imu_unused", "~/base_imu received but "
                               "base_motion.imu_frame is empty: ignored", now)
        if serving is None or serving.imu_mount is None:
            return self.reject("no_model", "~/base_imu received before a robot model", now)
        imu = self._imu_for(serving)
        time_s = stamp_ns * 1e-9 if stamp_ns else now
        try:
            imu.update(time_s, orientation_xyzw, angular_velocity, linear_acceleration)
        except BaseMotionError as error:
            return self.reject("bad_base_imu", f"~/base_imu: {error}", now)
        self._imu_received, self._imu_time = now, time_s
        return None

    def _imu_for(self, serving: ServingModel) -> ImuBaseMotion:
        """The IMU state for the served model and settings (rebuilt when one of them changes)."""
        settings = serving.settings
        key = (serving.loaded, settings.base_motion_imu_frame, settings.base_motion_timeout,
               settings.base_motion_angular_acceleration_time_constant, settings.gravity)
        if self._imu is None or self._imu[0] != key:
            self._imu = (key, ImuBaseMotion(
                serving.imu_mount, settings.gravity,
                settings.base_motion_angular_acceleration_time_constant,
                settings.base_motion_timeout))
            self._imu_received = None
        return self._imu[1]

    def on_gravity_vector(self, frame: str, vector: Sequence[float], now: float
                          ) -> Rejection | None:
        """Take one ``~/gravity_vector``: gravity (m/s², direction and magnitude) in ``frame``.

        ``frame`` must be a model frame rigidly attached to the root link ("" = the root);
        while fresh (``base_motion.timeout``) and no fresh IMU reading is there, the torques
        are those of a still base feeling exactly this gravity.
        """
        serving = self._serving
        if serving is None:
            return self.reject("no_model", "~/gravity_vector received before a robot model",
                               now)
        values = np.array(vector, dtype=float)
        if values.shape != (3,) or not np.isfinite(values).all():
            return self.reject("bad_gravity_vector", "~/gravity_vector must be 3 finite "
                               f"values, got {list(vector)}", now)
        try:
            in_base = self._gravity_to_base(serving, frame, values)
        except BaseMotionError as error:
            return self.reject("bad_gravity_vector", f"~/gravity_vector: {error}", now)
        self._gravity_vector = (now, frame, values)
        self._gravity_in_base = (serving.loaded, in_base)
        return None

    @staticmethod
    def _gravity_to_base(serving: ServingModel, frame: str, vector: np.ndarray) -> np.ndarray:
        mount = serving.moving_base().imu_mount(frame) if frame else ImuMount("")
        return mount.rotation @ vector

    def _base_motion(self, serving: ServingModel, now: float) -> BaseMotion | None:
        """The base's motion to use at ``now``, or None (fixed base / stale); sets the source.

        A fresh IMU reading wins, then a fresh gravity vector; else ``"fallback"`` (the gravity
        parameter) or ``"stale"`` (outputs stop) per ``base_motion.on_stale``.
        """
        settings = serving.settings
        timeout = settings.base_motion_timeout
        source = "fixed"
        motion = None
        if settings.base_motion_imu_frame:
            received = self._imu_received
            if received is not None and now - received <= timeout and self._imu is not None:
                motion = self._imu_for(serving).base_motion(self._imu_time)
                source = "imu" if motion is not None else source
        stored = self._gravity_vector
        if motion is None and stored is not None and now - stored[0] <= timeout:
            converted = self._gravity_in_base
            if converted is None or converted[0] is not serving.loaded:
                try:
                    converted = (serving.loaded,
                                 self._gravity_to_base(serving, stored[1], stored[2]))
                except BaseMotionError:  # the frame is not in the new model
                    converted = None
                self._gravity_in_base = converted
            if converted is not None:
                # a still base whose specific force is −g_B: a − Rᵀg_W = −g_B with R = 1
                motion = BaseMotion(linear_acceleration=serving.dynamics.gravity - converted[1])
                source = "gravity_vector"
        if motion is None and (settings.base_motion_imu_frame or stored is not None):
            source = "fallback" if settings.base_motion_on_stale == "fall_back" else "stale"
        if source != self._base_source:
            level = "warning" if source in ("fallback", "stale") else "info"
            self._log(level, f"base motion: {self._base_source} -> {source}")
            self._base_source = source
        return motion

    def set_tip_wrench(self, frame: str, wrench: Sequence[float], now: float) -> Rejection | None:
        """Store the wrench ``[fx fy fz τx τy τz]`` (N, N·m) the tip applies, in ``frame``."""
        serving = self._serving
        if serving is None or not serving.dynamics.has_frame(frame):
            return self.reject("bad_tip_wrench",
                               f"~/tip_wrench frame {frame!r} is not a model frame", now)
        if not all(math.isfinite(value) for value in wrench):
            return self.reject("bad_tip_wrench", "~/tip_wrench has non-finite values", now)
        self._tip_wrench = (now, TipWrench(frame, tuple(float(x) for x in wrench)))
        return None

    # ------------------------------------------------------------------ batches
    def admit(self, kind: str, point_count: int, now: float) -> ServingModel | Rejection:
        """The model that answers a batch of ``point_count`` points, or why it is refused.

        ``kind``: ``"forward_dynamics"`` (counted as a request; reason
        ``bad_forward_dynamics_request`` is counted by :meth:`forward_dynamics_failed`) or
        ``"trajectory"`` (reason ``no_model`` / ``bad_trajectory``).
        """
        serving = self._serving
        if kind == "forward_dynamics":
            self._forward_dynamics_requests += 1
            if serving is None:
                return Rejection("no_model",
                                 f"no robot model loaded ({self.model_error or 'waiting'})")
            if not self._active:
                return Rejection("inactive", "the node is not active (lifecycle): "
                                 "activate it first")
            limit = serving.settings.forward_dynamics_max_points
            if point_count > limit:
                return Rejection("too_many_points", f"{point_count} points, more than "
                                 f"forward_dynamics.max_points = {limit}")
            return serving
        if serving is None:
            return self.reject("no_model", "trajectory received before a robot model", now)
        if not self._active:
            return self.reject("bad_trajectory", "~/trajectory: the node is not active", now)
        if point_count > serving.settings.forward_dynamics_max_points:
            return self.reject("bad_trajectory", f"~/trajectory: {point_count} points (more "
                               "than forward_dynamics.max_points)", now)
        return serving

    def forward_dynamics(self, serving: ServingModel, positions: np.ndarray,
                         velocities: np.ndarray, efforts: np.ndarray,
                         now: float) -> np.ndarray | Rejection:
        """Accelerations (N, dof; rad/s² / m/s²) of N states in model order, or why not.

        ``serving`` is the model :meth:`admit` returned: one model answers the whole request.
        Errors are returned, not counted: the caller reports them with
        :meth:`forward_dynamics_failed`.
        """
        serving.advance_payload_ramp(now)
        try:
            accelerations = serving.dynamics.forward_dynamics_batch(
                positions, velocities, efforts,
                batch_threads(serving.settings.forward_dynamics_threads))
        except DynamicsError as error:
            return Rejection("dynamics", str(error))
        if not np.isfinite(accelerations).all():
            return Rejection("non_finite", "accelerations not finite (singular mass matrix?)")
        return accelerations

    def forward_dynamics_failed(self, request_id: str, reason: str, now: float) -> Rejection:
        """Count a refused forward-dynamics request (``bad_forward_dynamics_request``)."""
        self._forward_dynamics_errors += 1
        return self.reject("bad_forward_dynamics_request", f"request {request_id!r}: {reason}",
                           now)

    def trajectory_efforts(self, serving: ServingModel, positions: np.ndarray,
                           velocities: np.ndarray, accelerations: np.ndarray,
                           now: float) -> np.ndarray | Rejection:
        """Inverse dynamics (N, dof; N·m / N) of every trajectory point, or why not.

        With ``subtract_gravity`` the points' ``g(q)`` is removed (the torque scales and offsets
        stay, as on ``~/inverse_dynamics``). Not clamped, not gain-scaled (a planning output, not a
        command).
        """
        serving.advance_payload_ramp(now)
        settings = serving.settings
        threads = batch_threads(settings.forward_dynamics_threads)
        try:
            torques = serving.dynamics.inverse_dynamics_batch(
                positions, velocities, accelerations, threads)
            if settings.subtract_gravity:  # ID(q, 0, 0) = s ⊙ g(q) + o: friction(0) = 0
                rest = np.zeros_like(positions)
                at_rest = serving.dynamics.inverse_dynamics_batch(positions, rest, rest, threads)
                torques = torques - serving.dynamics.joint_torques_of_efforts(at_rest)
        except DynamicsError as error:
            return self.reject("bad_trajectory", f"~/trajectory: {error}", now)
        if not np.isfinite(torques).all():
            return self.reject("non_finite_output",
                               "trajectory torques not finite; not published", now)
        return torques

    # ------------------------------------------------------------------ time and diagnostics
    def next_check_delay(self, now: float) -> float:
        """Plan the next :meth:`tick`: the node calls it this many s after ``now``.

        While joint_states are fresh, just after the newest would go stale
        (``+ STALE_CHECK_MARGIN``); never later than :func:`stale_check_period`. The plan is
        what :meth:`tick` judges stalls by. Example: ``stale_timeout`` 0.5 s, the newest
        joint_states 0.2 s old: 0.301 s.
        """
        timeout = self._settings.stale_timeout
        period = stale_check_period(timeout)
        if not self._may_go_stale():
            delay = period
        else:
            delay = max(STALE_CHECK_MIN_INTERVAL, min(
                period, self._last_joint_state_time + timeout - now + STALE_CHECK_MARGIN))
        self._tick_due = now + delay
        return delay

    def _may_go_stale(self) -> bool:
        """Whether joint_states can go stale now: active, a timeout, fresh data received."""
        return (self._active and bool(self._settings.stale_timeout)
                and self._last_joint_state_time is not None and not self._stale)

    def tick(self, now: float) -> Outputs | None:
        """Stale detection at ``now``: on going stale, zeros once (``on_stale: zero``) or None.

        Only while active (an inactive node publishes nothing, not even zeros). The node
        calls it when :meth:`next_check_delay` planned. Later than planned by more than
        :func:`stale_check_period` is a stall of this node (counted, warned, in diagnostics,
        its length the lateness: the executor ran nothing, or was behind, for at least that
        long; the stall may have begun up to a period earlier). Every stall of
        ``stale_timeout`` or longer is one, since a tick was planned within its first half.
        Without a plan the tick was due a period after the previous one: a gap between two
        calls longer than ``stale_timeout``.
        """
        timeout = self._settings.stale_timeout
        period = stale_check_period(timeout)
        previous, self._last_tick = self._last_tick, now
        due, self._tick_due = self._tick_due, None
        if due is None and previous is not None:
            due = previous + period
        late = now - due if due is not None else 0.0
        if late > period:
            self._stalls += 1
            self._longest_stall = max(self._longest_stall, late)
            self._last_stall = (now, late)
            refused = ("; joint_states older than stale_timeout by their stamp are refused"
                       if timeout and self._settings.stamp_check else "")
            self._log("warning", f"this node stalled for at least {late:.3f} s (its stale "
                      f"check ran that much later than planned){refused}")
        if not self._may_go_stale():
            return None
        age = now - self._last_joint_state_time
        if age <= timeout:
            return None
        zero = self._go_stale(age, self._settings.on_stale == "zero", now)
        serving = self._serving
        if serving is None or not zero:
            return None
        zeros = np.zeros(serving.dynamics.dof)
        command = None if serving.command_index is None else zeros[serving.command_index]
        groups = None if serving.command_groups is None else serving.command_groups.split(zeros)
        self._output_rate.tick(2)
        return Outputs(serving.joint_names, gravity=zeros, gravity_command=command,
                       inverse_dynamics=zeros, inverse_dynamics_command=command,
                       gravity_groups=groups, inverse_dynamics_groups=groups)

    def _go_stale(self, age: float, zero: bool | None, now: float) -> bool:
        """Enter the stale state: every stored joint value is old (forgotten), log why.

        The stale and fresh-again lines are throttled (a line per second of each kind at
        most, with the number left out): a ``stale_timeout`` below the publisher's period
        flips the state at every message.
        """
        self._stale = True
        timeout = self._settings.stale_timeout
        what = {True: "zeroed", False: "stopped", None: "stopped until fresh data"}[zero]
        suppressed = self._transitions.reject("stale", now)
        if suppressed is not None:
            self._log("error", f"joint_states stale ({age:.3f} s > stale_timeout {timeout} s): "
                      f"torque outputs {what}{_left_out(suppressed)}")
        serving = self._serving
        if serving is not None:
            serving.merger.forget()
        if self._residual_state is not None:  # its last velocity is old: restart the filter
            self._residual_state = (self._residual_state[0], None, self._residual_state[2])
        return bool(zero)

    def diagnostics(self, now: float) -> Diagnostics:
        """Model, rates, latency, input age, staleness, rejections, saturations, residual RMS."""
        serving = self._serving
        last = self._last_joint_state_time
        age = now - last if last is not None else float("nan")
        if serving is None:
            level, message = ERROR, self.model_error or "waiting for a robot model"
        elif self._stale:
            level, message = ERROR, f"joint_states stale for {age:.2f} s: torque outputs stopped"
        elif last is None:
            level, message = WARN, "no joint_states yet"
        elif not serving.merger.complete:
            level, message = WARN, ("waiting for joints: "
                                    + ", ".join(serving.merger.missing_names()))
        else:
            level, message = OK, "publishing"
        base_source = "fixed"
        if serving is not None and (serving.settings.base_motion_imu_frame
                                    or self._gravity_vector is not None):
            self._base_motion(serving, now)
            base_source = self._base_source
            if base_source == "stale" and level < ERROR:
                level, message = ERROR, ("base motion stale (no fresh ~/base_imu or "
                                         "~/gravity_vector): torque outputs stopped")
            elif base_source == "fallback" and level == OK:
                level, message = WARN, ("base motion stale: publishing with the gravity "
                                        "parameter (fixed base)")
        # WARN just after a stall, and while this robot's joint_states are refused for their
        # stamp (good data may be among them): within the last two diagnostics periods, so
        # each report covers the time since the one before. Malformed messages are counted and
        # named in last_rejection but do not degrade the level (the good stream is served).
        window = 2.0 * self._settings.diagnostics_period
        rejection, stall = self._last_stamp_rejection, self._last_stall
        if level == OK and stall is not None and 0.0 <= now - stall[0] <= window:
            level, message = WARN, f"this node stalled for {stall[1]:.3f} s"
        if level == OK and rejection is not None and 0.0 <= now - rejection[0] <= window:
            level, message = WARN, f"publishing, but refusing {rejection[1]}: {rejection[2]}"
        rejection = self._last_rejection
        latency = self._compute_latency
        values: dict[str, object] = {
            "model": serving.loaded.name if serving else "",
            "dof": serving.dynamics.dof if serving else 0,
            "input_rate_hz": round(self._input_rate.rate(now), 2),
            "output_rate_hz": round(self._output_rate.rate(now), 2),
            "compute_latency_p50_us": round(latency.percentile(50) * 1e6, 1),
            "compute_latency_p99_us": round(latency.percentile(99) * 1e6, 1),
            "input_age_s": round(age, 4),
            "stale": self._stale,
            "forward_dynamics_requests": self._forward_dynamics_requests,
            "forward_dynamics_errors": self._forward_dynamics_errors,
            "base_motion": base_source,
            "stalls": self._stalls,
            "longest_stall_s": round(self._longest_stall, 4),
        }
        if rejection is not None:
            values["last_rejection"] = f"{rejection[1]}: {rejection[2]}"[:300]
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
            limits_state = self._limits_state
            if limits_state is not None and limits_state[0] is serving.loaded:
                for name, count in zip(serving.joint_names, limits_state[3], strict=True):
                    if count:
                        values[f"out_of_limits.{name}"] = int(count)
        return Diagnostics(level, message, serving.loaded.name if serving else "", values)
