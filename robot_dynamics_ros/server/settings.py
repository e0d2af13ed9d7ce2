"""Settings of the dynamics node: one table of parameter specs, and `Settings` built from it.

The table :data:`PARAMETERS` is the single source of truth. Each :class:`ParamSpec` says the
parameter's name, default, type, description (with units) and constraints (range, choices,
array length, non-negative, unique entries); from it

* :class:`Settings` is generated: one field per parameter, named like the parameter with
  ``.`` → ``_`` (``payload.mass`` → ``payload_mass``), plus the values derived from several
  parameters (``locked``, ``payload``);
* :func:`settings_from_values` validates a name → value mapping field by field with the
  spec's constraints, then the rules that combine parameters (:meth:`Settings.__post_init__`),
  raising :class:`SettingsError` with a reason a user can act on;
* the ROS layer (:mod:`robot_dynamics_ros.ros.parameters`) declares the parameters with
  descriptors, and ``scripts/param_table.py`` writes the README's table.

So a new parameter is one row here (plus its use). Checks that need the robot model (joint
names, frames) live in :func:`check_against_model`. No rclpy import: plain pytest uses this.

Example::

    >>> settings_from_values({"robot": "ur5", "gravity": [0.0, 0.0, -1.62]}).gravity
    (0.0, 0.0, -1.62)
"""

from __future__ import annotations

from dataclasses import dataclass, make_dataclass
from dataclasses import field as dataclass_field
from enum import Enum
import math
from typing import Any

import numpy as np

from robot_dynamics_ros.core.command_groups import CommandGroupError, parse_command_groups
from robot_dynamics_ros.core.listing import listed, shown
from robot_dynamics_ros.core.payload import Payload, PayloadError
from robot_dynamics_ros.core.tool_presets import (
    ToolPresetError,
    parse_tool_presets,
    resolve_tool,
)

#: Most values an array parameter may hold. The longest that means anything is one value or
#: name per joint (MAX_JOINTS = 150 movable joints); 4096 is ``max_joint_names``' default. A
#: longer one is refused from its length, before it is converted or listed: 10^6 values for
#: ``friction.viscous`` held the node's executor for 0.4 s, and stopped the 1 kHz torques
#: past ``stale_timeout`` (found by a hostile review).
MAX_ARRAY_VALUES = 4096


class ParamType(Enum):
    """Parameter types; names and values equal rcl's ``ParameterType`` (and rclpy's enum)."""

    BOOL = 1
    INTEGER = 2
    DOUBLE = 3
    STRING = 4
    BYTE_ARRAY = 5
    BOOL_ARRAY = 6
    INTEGER_ARRAY = 7
    DOUBLE_ARRAY = 8
    STRING_ARRAY = 9


T = ParamType


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: name, default, type, description (with units), constraints.

    ``length``: exact number of values of an array; ``nonnegative``: every value >= 0;
    ``positive``: every value > 0; ``unique``: no duplicate entries. Double arrays must always
    be finite.
    """

    name: str
    default: Any
    type: ParamType
    description: str
    read_only: bool = False
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    choices: tuple[str, ...] | None = None
    model_source: bool = False  # changing it reloads the robot model
    length: int | None = None
    nonnegative: bool = False
    positive: bool = False
    unique: bool = False

    @property
    def field(self) -> str:
        """The :class:`Settings` field holding the value (``payload.mass`` → ``payload_mass``)."""
        return self.name.replace(".", "_")

    def convert(self, value: Any) -> Any:
        """Check ``value`` against the constraints and return it as the field's Python type.

        Arrays become tuples. :raises SettingsError: with the reason.
        """
        if self.type.name.endswith("_ARRAY") and len(value) > MAX_ARRAY_VALUES:
            raise SettingsError(f"{self.name} has {len(value)} values, more than "
                                f"MAX_ARRAY_VALUES = {MAX_ARRAY_VALUES}")
        if self.choices is not None and value not in self.choices:
            raise SettingsError(f"{self.name} must be one of {', '.join(self.choices)}, "
                                f"got {shown(value)}")
        if self.float_range is not None and not (
                math.isfinite(value) and self.float_range[0] <= value <= self.float_range[1]):
            raise SettingsError(f"{self.name} must be in [{self.float_range[0]}, "
                                f"{self.float_range[1]}], got {value}")
        if self.int_range is not None and not self.int_range[0] <= value <= self.int_range[1]:
            raise SettingsError(f"{self.name} must be in [{self.int_range[0]}, "
                                f"{self.int_range[1]}], got {value}")
        kind = self.type
        if kind is T.DOUBLE_ARRAY:
            return self._double_array(value)
        if kind is T.STRING_ARRAY:
            names = tuple(str(name) for name in value)
            if self.unique and len(set(names)) != len(names):
                raise SettingsError(f"{self.name} has duplicates")
            return names
        if kind in (T.BOOL_ARRAY, T.INTEGER_ARRAY, T.BYTE_ARRAY):
            return tuple(value)
        return {T.BOOL: bool, T.INTEGER: int, T.DOUBLE: float, T.STRING: str}[kind](value)

    def _double_array(self, values) -> tuple[float, ...]:
        array = np.asarray(list(values), dtype=float)
        if self.length is not None and array.size != self.length:
            raise SettingsError(f"{self.name} needs {self.length} values, got {array.size}")
        if not np.isfinite(array).all():
            raise SettingsError(f"{self.name} must be finite, got [{listed(array.tolist())}]")
        if self.nonnegative and (array < 0.0).any():
            raise SettingsError(f"{self.name} values must be >= 0")
        if self.positive and (array <= 0.0).any():
            raise SettingsError(f"{self.name} values must be > 0, got [{listed(array.tolist())}]")
        return tuple(array.tolist())


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("robot_description", "", T.STRING,
              "URDF XML of the robot. First of robot_description, urdf_path, robot that is set "
              "wins; if none is, the node waits for the robot_description topic.",
              model_source=True),
    ParamSpec("urdf_path", "", T.STRING, "Path of a URDF file.", model_source=True),
    ParamSpec("robot", "", T.STRING,
              "example-robot-data robot name (panda, ur5, xarm7, kinova, talos_reduced, ...).",
              model_source=True),
    ParamSpec("locked_joints", [], T.STRING_ARRAY,
              "Joints held fixed (removed from the model), e.g. gripper fingers.",
              model_source=True, unique=True),
    ParamSpec("locked_positions", [], T.DOUBLE_ARRAY,
              "Position of each locked joint, rad or m; empty means all 0.", model_source=True),
    ParamSpec("gravity", [0.0, 0.0, -9.81], T.DOUBLE_ARRAY,
              "Gravity vector in the world (URDF root) frame, m/s^2, 3 finite values.",
              length=3),
    ParamSpec("payload.mass", 0.0, T.DOUBLE, "Payload mass, kg (0 = no payload).",
              float_range=(0.0, 1000.0)),
    ParamSpec("payload.com", [0.0, 0.0, 0.0], T.DOUBLE_ARRAY,
              "Payload centre of mass in payload.frame, m.", length=3),
    ParamSpec("payload.inertia", [0.0] * 6, T.DOUBLE_ARRAY,
              "Payload inertia about its centre of mass, axes of payload.frame, kg m^2: "
              "ixx ixy ixz iyy iyz izz (symmetric positive semi-definite).", length=6),
    ParamSpec("payload.frame", "", T.STRING, "Model frame (link) carrying the payload."),
    ParamSpec("payload.transition_time", 0.0, T.DOUBLE,
              "Payload changes are ramped linearly over this time, s (0 = step).",
              float_range=(0.0, 60.0)),
    ParamSpec("friction.viscous", [], T.DOUBLE_ARRAY,
              "Viscous friction per joint (output joint order), N m s/rad or N s/m; "
              "empty = URDF <dynamics damping>.", nonnegative=True),
    ParamSpec("friction.coulomb", [], T.DOUBLE_ARRAY,
              "Coulomb friction per joint, N m or N; empty = URDF <dynamics friction>.",
              nonnegative=True),
    ParamSpec("armature", [], T.DOUBLE_ARRAY,
              "Rotor inertia reflected to each joint, kg m^2 or kg; empty = 0.",
              nonnegative=True),
    ParamSpec("torque_offsets", [], T.DOUBLE_ARRAY,
              "Constant torque offset per joint (output joint order), N m or N, as identified "
              "with the inertial parameters (calibration.yaml): added to every model torque "
              "(~/gravity, ~/inverse_dynamics, trajectory efforts, the residual's model "
              "torque) and taken off the effort in forward dynamics; empty = 0."),
    ParamSpec("torque_scales", [], T.DOUBLE_ARRAY,
              "Torque scale per joint (output joint order), dimensionless, > 0, as identified "
              "by robot-dynamics identify --scales: every model torque (rigid body, payload, "
              "friction, tip wrench) is multiplied by it before torque_offsets is added "
              "(s * tau + o, the same outputs as torque_offsets); forward dynamics uses "
              "(tau - o) / s; empty = all 1.", positive=True),
    ParamSpec("command_joints", [], T.STRING_ARRAY,
              "If set: publish ~/gravity/command and ~/inverse_dynamics/command as "
              "Float64MultiArray in exactly this joint order (for a JointGroupEffortController).",
              unique=True),
    # ---- issue 15: moving base, tool presets, command groups (one block; user-named
    # ``tools.<name>.*`` and ``command_groups.<group>`` are in Settings.user_named)
    ParamSpec("base_motion.imu_frame", "", T.STRING,
              "Model frame of the IMU publishing ~/base_imu, rigidly attached to the URDF root "
              "(its pose on the root from the URDF); empty = fixed base (~/base_imu ignored)."),
    ParamSpec("base_motion.timeout", 0.1, T.DOUBLE,
              "A ~/base_imu or ~/gravity_vector reading older than this is stale, s.",
              float_range=(0.001, 60.0)),
    ParamSpec("base_motion.on_stale", "fall_back", T.STRING,
              "Base motion stale or missing: 'fall_back' to the gravity parameter (fixed "
              "base), or 'stop' the torque outputs; diagnostics say which (base_motion key).",
              choices=("fall_back", "stop")),
    ParamSpec("base_motion.angular_acceleration_time_constant", 0.02, T.DOUBLE,
              "Time constant of the low-pass on the base's angular acceleration (backward "
              "difference of the IMU's angular velocity), s (0 = raw difference).",
              float_range=(0.0, 10.0)),
    ParamSpec("payload.tool", "", T.STRING,
              "Name of a tools.<name> preset (tools.<name>.mass kg, .com m, .inertia kg m^2, "
              ".frame) used as the payload instead of payload.mass/com/inertia, ramped over "
              "payload.transition_time; empty = the payload.* values. Unknown names are "
              "refused with the list."),
    ParamSpec("subtract_gravity", False, T.BOOL,
              "Remove g(q) from the inverse-dynamics outputs (drive compensates gravity)."),
    ParamSpec("feedforward.state", "measured", T.STRING,
              "State used by ~/inverse_dynamics: 'measured' (q, qd from joint_states, qdd from "
              "~/reference) or 'reference' (q, qd, qdd all from ~/reference).",
              choices=("measured", "reference")),
    ParamSpec("reference_timeout", 1.0, T.DOUBLE,
              "A ~/reference older than this is not used, s (0 = never expires).",
              float_range=(0.0, 3600.0)),
    ParamSpec("tip_wrench.timeout", 1.0, T.DOUBLE,
              "A ~/tip_wrench older than this is no longer applied, s (0 = never expires).",
              float_range=(0.0, 3600.0)),
    ParamSpec("publish.coriolis", False, T.BOOL,
              "Always compute ~/coriolis (else only while it has subscribers)."),
    ParamSpec("publish.mass_matrix", False, T.BOOL,
              "Always compute ~/mass_matrix (else only while it has subscribers)."),
    ParamSpec("publish.residual", False, T.BOOL,
              "Always compute ~/residual (measured effort - model torque) when joint_states "
              "carry efforts (else only while it has subscribers)."),
    ParamSpec("residual.acceleration_filter", False, T.BOOL,
              "Model torque of ~/residual uses qdd estimated from joint_states velocities "
              "(backward difference, first-order low-pass); false: qdd taken as 0."),
    ParamSpec("residual.filter_time_constant", 0.02, T.DOUBLE,
              "Time constant of the residual's qdd low-pass filter, s (0 = raw difference).",
              float_range=(0.0, 10.0)),
    ParamSpec("residual.rms_window", 1000, T.INTEGER,
              "Residual RMS in /diagnostics is over each joint's last this many samples.",
              int_range=(1, 10_000)),
    ParamSpec("clamp_to_effort_limits", True, T.BOOL,
              "Clamp torque outputs to the URDF effort limits; saturations are counted."),
    ParamSpec("stale_timeout", 0.5, T.DOUBLE,
              "joint_states older than this make the node stale: torque outputs stop, "
              "diagnostics report ERROR, s (0 = disabled). Checked 1 ms after the newest "
              "joint_states would go stale (at least 20 ms after the previous check), and "
              "at least every half of it.",
              float_range=(0.0, 60.0)),
    ParamSpec("on_stale", "stop", T.STRING,
              "What torque outputs do when stale: 'stop' publishing, or publish 'zero' once.",
              choices=("stop", "zero")),
    ParamSpec("forward_dynamics.max_points", 100000, T.INTEGER,
              "Largest accepted forward-dynamics request, points.", int_range=(1, 10_000_000)),
    ParamSpec("forward_dynamics.raw_requests", True, T.BOOL,
              "Take ~/forward_dynamics/request and ~/trajectory as serialized CDR: the points "
              "count is checked against forward_dynamics.max_points before any point is read, "
              "and the answers are written as CDR (false: typed messages, the reference path).",
              read_only=True),
    ParamSpec("forward_dynamics.worker", True, T.BOOL,
              "Serve ~/forward_dynamics/request and ~/trajectory from a supervised worker "
              "process (raw CDR, restarted when it exits), so that a big batch never stalls "
              "the torque outputs; false: in this process.", read_only=True),
    ParamSpec("forward_dynamics.threads", 0, T.INTEGER,
              "Threads of the batch forward/inverse dynamics (Pinocchio abaInParallel over a "
              "ModelPool); a 10 000-point batch takes ~25 ms on 1 thread, ~13 ms on 2. "
              "0: one less than the CPUs this process may use (at least 1), so that a batch "
              "leaves a core to the 1 kHz torque stream.",
              int_range=(0, 64)),
    ParamSpec("qos.depth", 10, T.INTEGER,
              "Queue depth of subscriptions and publishers.", read_only=True,
              int_range=(1, 10000)),
    ParamSpec("raw_transport", True, T.BOOL,
              "Take joint_states as serialized CDR and publish the torque outputs as CDR "
              "bytes, without Python message objects (the same validation; a message with "
              "more than max_joint_names names is refused by its count before any name is "
              "read); false: typed rclpy messages, for a middleware whose wire format is not "
              "little-endian plain CDR.", read_only=True),
    ParamSpec("max_joint_names", 4096, T.INTEGER,
              "joint_states messages with more names are refused unread.",
              int_range=(1, 1_000_000)),
    ParamSpec("realtime_priority", 0, T.INTEGER,
              "SCHED_FIFO priority (1-99) of every thread of the node's process, set once at "
              "start-up, as ros2_control's thread_priority runs its loop; keep it below that "
              "loop's. 0: the policy it was started with (e.g. by chrt). Needs CAP_SYS_NICE "
              "or an rtprio limit (limits.conf); refused, the node warns and runs on as "
              "started. The forward-dynamics worker lowers itself to SCHED_BATCH either way; "
              "with forward_dynamics.worker false a batch runs at this priority.",
              read_only=True, int_range=(0, 99)),
    ParamSpec("diagnostics_period", 1.0, T.DOUBLE,
              "Period of /diagnostics, s.", read_only=True, float_range=(0.05, 60.0)),
    ParamSpec("stamp_check", True, T.BOOL,
              "Refuse joint_states whose header stamp is more than stale_timeout older "
              "(too_old) or newer (future_stamp) than this node's ROS clock; needs the "
              "publisher's clock to agree (same machine, synchronised, or both sim time). "
              "false: clocks that disagree (staleness is then judged by arrival only)."),
)

#: The user-named parameters, documented by pattern (``<name>``, ``<group>``: the user's
#: words). Not Settings fields: the node declares them from its parameter overrides, and
#: ``Settings.user_named`` holds them (validated into ``tools`` and ``command_groups``).
USER_NAMED_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("tools.<name>.mass", 0.0, T.DOUBLE,
              "Mass of tool preset <name> (see payload.tool), kg; required for every tool."),
    ParamSpec("tools.<name>.com", [0.0, 0.0, 0.0], T.DOUBLE_ARRAY,
              "Centre of mass of tool <name> in its frame, m.", length=3),
    ParamSpec("tools.<name>.inertia", [0.0] * 6, T.DOUBLE_ARRAY,
              "Inertia of tool <name> about its centre of mass, kg m^2: ixx ixy ixz iyy iyz "
              "izz (or the 9 matrix entries); symmetric positive semi-definite."),
    ParamSpec("tools.<name>.frame", "", T.STRING,
              "Model frame carrying tool <name>; absent = payload.frame."),
    ParamSpec("command_groups.<group>", [], T.STRING_ARRAY,
              "Joints of one effort controller in its order: publishes "
              "~/gravity/command/<group> and ~/inverse_dynamics/command/<group> "
              "(Float64MultiArray) alongside the other outputs.", read_only=True, unique=True),
)
SPEC_BY_NAME = {spec.name: spec for spec in PARAMETERS}
#: Namespaces of the parameters whose names the user chooses (not in :data:`PARAMETERS`):
#: ``tools.<name>.mass|com|inertia|frame`` and ``command_groups.<group>`` (string arrays).
USER_NAMED_PREFIXES = ("tools", "command_groups")


def is_user_named(name: str) -> bool:
    """Whether ``name`` is in one of the :data:`USER_NAMED_PREFIXES` namespaces."""
    return any(name.startswith(prefix + ".") for prefix in USER_NAMED_PREFIXES)
MODEL_SOURCE_PARAMETERS = frozenset(spec.name for spec in PARAMETERS if spec.model_source)


class SettingsError(ValueError):
    """A parameter value (or combination) is refused; the message is the reason."""


class _CombinedSettings:
    """The rules that combine several parameters, and the values derived from them.

    Base of the generated :class:`Settings`: ``__post_init__`` runs on every construction (also
    ``dataclasses.replace``), so no Settings object exists that breaks these rules.
    """

    #: Locked joint name → position (rad / m), from ``locked_joints`` and ``locked_positions``.
    locked: dict[str, float]
    #: The payload in force: the ``payload.tool`` preset, else the ``payload.*`` parameters;
    #: None when its mass is 0.
    payload: Payload | None
    #: Tool name → payload, from the ``tools.<name>.*`` entries of :attr:`user_named`.
    tools: dict[str, Payload]
    #: Group name → joint names in command order, from ``command_groups.<group>``.
    command_groups: dict[str, tuple[str, ...]]

    def __post_init__(self) -> None:
        """Derive ``locked`` and ``payload``; :raises SettingsError: they do not fit together."""
        names, positions = self.locked_joints, self.locked_positions
        if positions and len(positions) != len(names):
            raise SettingsError(f"locked_positions has {len(positions)} values for "
                                f"{len(names)} locked_joints")
        object.__setattr__(self, "locked", {name: (positions[i] if positions else 0.0)
                                            for i, name in enumerate(names)})
        user_named = dict(self.user_named)
        try:
            tools = parse_tool_presets(user_named, default_frame=self.payload_frame)
            tool = resolve_tool(self.payload_tool, tools)
            groups = parse_command_groups(user_named)
        except (ToolPresetError, CommandGroupError) as error:
            raise SettingsError(str(error)) from error
        object.__setattr__(self, "tools", tools)
        object.__setattr__(self, "command_groups", groups)
        payload = Payload(mass=self.payload_mass, com=self.payload_com,
                          inertia=self.payload_inertia, frame=self.payload_frame)
        try:
            payload.validate()
        except PayloadError as error:
            raise SettingsError(str(error)) from error
        if tool is not None:
            payload = tool
        if payload.mass == 0.0:
            payload = None
        elif not payload.frame:
            raise SettingsError("payload.frame must name the frame carrying the payload")
        object.__setattr__(self, "payload", payload)

    @property
    def has_model_source(self) -> bool:
        """True when a parameter names the robot model (else the topic is used)."""
        return bool(self.robot_description or self.urdf_path or self.robot)


_FIELD_TYPES = {T.BOOL: bool, T.INTEGER: int, T.DOUBLE: float, T.STRING: str,
                T.DOUBLE_ARRAY: tuple[float, ...], T.STRING_ARRAY: tuple[str, ...]}

Settings = make_dataclass(
    "Settings", [(spec.field, _FIELD_TYPES[spec.type]) for spec in PARAMETERS]
    + [("user_named", tuple[tuple[str, Any], ...], dataclass_field(default=()))],
    bases=(_CombinedSettings,), frozen=True, namespace={"__module__": __name__})
Settings.__doc__ = (
    "Validated, immutable parameter values of the node: one field per entry of "
    ":data:`PARAMETERS` (``.`` → ``_``, see there for meaning and units), ``user_named`` (the "
    "sorted ``(name, value)`` pairs of the ``tools.*`` and ``command_groups.*`` parameters), "
    "plus ``locked``, ``payload``, ``tools`` and ``command_groups``. Build it with "
    ":func:`settings_from_values`.")


def settings_from_values(values: dict[str, Any]) -> Settings:
    """Validate parameter values (name → Python value; missing = default) into :class:`Settings`.

    Names under ``tools.`` and ``command_groups.`` are the user-named tool presets and command
    groups (:data:`USER_NAMED_PREFIXES`); other names not in :data:`PARAMETERS` are ignored.

    :raises SettingsError: with the reason, for the first bad value found.
    """
    fields = {}
    for spec in PARAMETERS:
        fields[spec.field] = spec.convert(values.get(spec.name, spec.default))
    fields["user_named"] = tuple(sorted(
        (name, value if isinstance(value, (str, bytes, bool, int, float)) else tuple(value))
        for name, value in values.items() if is_user_named(name)))
    return Settings(**fields)


def check_against_model(settings: Settings, joint_names: tuple[str, ...],
                        frame_names: list[str]) -> None:
    """Raise :class:`SettingsError` if ``settings`` do not fit the model's joints and frames."""
    dof = len(joint_names)
    for name, array in (("friction.viscous", settings.friction_viscous),
                        ("friction.coulomb", settings.friction_coulomb),
                        ("armature", settings.armature),
                        ("torque_offsets", settings.torque_offsets),
                        ("torque_scales", settings.torque_scales)):
        if array and len(array) != dof:
            raise SettingsError(f"{name} needs {dof} values (one per joint: "
                                f"{', '.join(joint_names)}) or none, got {len(array)}")
    unknown = [name for name in settings.command_joints if name not in joint_names]
    if unknown:
        raise SettingsError(f"command_joints not in the model: {listed(unknown)} "
                            f"(model joints: {', '.join(joint_names)})")
    if settings.payload is not None and settings.payload.frame not in frame_names:
        tool = settings.payload_tool
        which = f"tools.{tool}.frame" if tool else "payload.frame"
        raise SettingsError(f"{which} {settings.payload.frame!r} is not a frame of the model")
