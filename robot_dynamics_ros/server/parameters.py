"""Parameters of the dynamics node: one table of specs, and validation into :class:`Settings`.

The table :data:`PARAMETERS` is the single source of truth: the node declares from it (with
descriptors: type, range, description, read-only), ``config/*.yaml`` and the README document
it. :func:`settings_from_values` turns a name → value mapping into a validated, immutable
:class:`Settings`, raising :class:`SettingsError` with a reason a user can act on. Checks that
need the robot model (joint names, frames) live in :func:`check_against_model`.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter

from robot_dynamics_ros.core.payload import Payload, PayloadError

T = Parameter.Type


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: name, default, type, description (with units), constraints."""

    name: str
    default: Any
    type: Parameter.Type
    description: str
    read_only: bool = False
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    choices: tuple[str, ...] | None = None
    model_source: bool = False  # changing it reloads the robot model

    def descriptor(self) -> ParameterDescriptor:
        """The rcl ``ParameterDescriptor`` (``step=0.0``: no snapping of float values)."""
        descriptor = ParameterDescriptor(
            name=self.name, type=self.type.value, description=self.description,
            read_only=self.read_only,
        )
        if self.float_range is not None:
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=self.float_range[0], to_value=self.float_range[1],
                                   step=0.0)
            ]
        if self.int_range is not None:
            descriptor.integer_range = [
                IntegerRange(from_value=self.int_range[0], to_value=self.int_range[1], step=1)
            ]
        if self.choices is not None:
            descriptor.additional_constraints = "one of: " + ", ".join(self.choices)
        return descriptor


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
              model_source=True),
    ParamSpec("locked_positions", [], T.DOUBLE_ARRAY,
              "Position of each locked joint, rad or m; empty means all 0.", model_source=True),
    ParamSpec("gravity", [0.0, 0.0, -9.81], T.DOUBLE_ARRAY,
              "Gravity vector in the world (URDF root) frame, m/s^2, 3 finite values."),
    ParamSpec("payload.mass", 0.0, T.DOUBLE, "Payload mass, kg (0 = no payload).",
              float_range=(0.0, 1000.0)),
    ParamSpec("payload.com", [0.0, 0.0, 0.0], T.DOUBLE_ARRAY,
              "Payload centre of mass in payload.frame, m."),
    ParamSpec("payload.inertia", [0.0] * 6, T.DOUBLE_ARRAY,
              "Payload inertia about its centre of mass, axes of payload.frame, kg m^2: "
              "ixx ixy ixz iyy iyz izz (symmetric positive semi-definite)."),
    ParamSpec("payload.frame", "", T.STRING, "Model frame (link) carrying the payload."),
    ParamSpec("payload.transition_time", 0.0, T.DOUBLE,
              "Payload changes are ramped linearly over this time, s (0 = step).",
              float_range=(0.0, 60.0)),
    ParamSpec("friction.viscous", [], T.DOUBLE_ARRAY,
              "Viscous friction per joint (output joint order), N m s/rad or N s/m; "
              "empty = URDF <dynamics damping>."),
    ParamSpec("friction.coulomb", [], T.DOUBLE_ARRAY,
              "Coulomb friction per joint, N m or N; empty = URDF <dynamics friction>."),
    ParamSpec("armature", [], T.DOUBLE_ARRAY,
              "Rotor inertia reflected to each joint, kg m^2 or kg; empty = 0."),
    ParamSpec("command_joints", [], T.STRING_ARRAY,
              "If set: publish ~/gravity/command and ~/inverse_dynamics/command as "
              "Float64MultiArray in exactly this joint order (for a JointGroupEffortController)."),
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
              "diagnostics report ERROR, s (0 = disabled).", float_range=(0.0, 60.0)),
    ParamSpec("on_stale", "stop", T.STRING,
              "What torque outputs do when stale: 'stop' publishing, or publish 'zero' once.",
              choices=("stop", "zero")),
    ParamSpec("forward_dynamics.max_points", 100000, T.INTEGER,
              "Largest accepted forward-dynamics request, points.", int_range=(1, 10_000_000)),
    ParamSpec("forward_dynamics.threads", 2, T.INTEGER,
              "Threads of the batch forward/inverse dynamics (Pinocchio abaInParallel over a "
              "ModelPool); a 10 000-point batch takes ~25 ms on 1 thread, ~13 ms on 2.",
              int_range=(1, 64)),
    ParamSpec("qos.depth", 10, T.INTEGER,
              "Queue depth of subscriptions and publishers.", read_only=True,
              int_range=(1, 10000)),
    ParamSpec("max_joint_names", 4096, T.INTEGER,
              "joint_states messages with more names are refused unread.",
              int_range=(1, 1_000_000)),
    ParamSpec("diagnostics_period", 1.0, T.DOUBLE,
              "Period of /diagnostics, s.", read_only=True, float_range=(0.05, 60.0)),
)

SPEC_BY_NAME = {spec.name: spec for spec in PARAMETERS}
MODEL_SOURCE_PARAMETERS = frozenset(spec.name for spec in PARAMETERS if spec.model_source)


class SettingsError(ValueError):
    """A parameter value (or combination) is refused; the message is the reason."""


@dataclass(frozen=True)
class Settings:
    """Validated parameter values of the node (see :data:`PARAMETERS` for meaning and units)."""

    robot_description: str
    urdf_path: str
    robot: str
    locked: dict
    gravity: tuple[float, float, float]
    payload: Payload | None
    payload_transition_time: float
    friction_viscous: tuple[float, ...]
    friction_coulomb: tuple[float, ...]
    armature: tuple[float, ...]
    command_joints: tuple[str, ...]
    subtract_gravity: bool
    feedforward_state: str
    reference_timeout: float
    tip_wrench_timeout: float
    publish_coriolis: bool
    publish_mass_matrix: bool
    publish_residual: bool
    residual_acceleration_filter: bool
    residual_filter_time_constant: float
    residual_rms_window: int
    clamp_to_effort_limits: bool
    stale_timeout: float
    on_stale: str
    forward_dynamics_max_points: int
    forward_dynamics_threads: int
    qos_depth: int
    max_joint_names: int
    diagnostics_period: float

    @property
    def has_model_source(self) -> bool:
        """True when a parameter names the robot model (else the topic is used)."""
        return bool(self.robot_description or self.urdf_path or self.robot)


def _finite_list(values, name: str, length: int | None = None) -> tuple[float, ...]:
    array = np.asarray(list(values), dtype=float)
    if length is not None and array.size != length:
        raise SettingsError(f"{name} needs {length} values, got {array.size}")
    if not np.isfinite(array).all():
        raise SettingsError(f"{name} must be finite, got {list(values)}")
    return tuple(float(x) for x in array)


def settings_from_values(values: dict[str, Any]) -> Settings:
    """Validate parameter values (name → Python value) into :class:`Settings`.

    :raises SettingsError: with the reason, for the first bad value found.
    """
    def get(name):
        return values.get(name, SPEC_BY_NAME[name].default)

    for spec in PARAMETERS:
        value = get(spec.name)
        if spec.choices is not None and value not in spec.choices:
            raise SettingsError(f"{spec.name} must be one of {', '.join(spec.choices)}, "
                                f"got {value!r}")
        if spec.float_range is not None and not (
            math.isfinite(value) and spec.float_range[0] <= value <= spec.float_range[1]
        ):
            raise SettingsError(f"{spec.name} must be in [{spec.float_range[0]}, "
                                f"{spec.float_range[1]}], got {value}")
    locked_names = list(get("locked_joints"))
    locked_positions = _finite_list(get("locked_positions"), "locked_positions")
    if locked_positions and len(locked_positions) != len(locked_names):
        raise SettingsError(f"locked_positions has {len(locked_positions)} values for "
                            f"{len(locked_names)} locked_joints")
    if len(set(locked_names)) != len(locked_names):
        raise SettingsError("locked_joints has duplicates")
    locked = {name: (locked_positions[i] if locked_positions else 0.0)
              for i, name in enumerate(locked_names)}
    gravity = _finite_list(get("gravity"), "gravity", 3)
    payload = Payload(
        mass=float(get("payload.mass")),
        com=_finite_list(get("payload.com"), "payload.com", 3),
        inertia=_finite_list(get("payload.inertia"), "payload.inertia", 6),
        frame=get("payload.frame"),
    )
    try:
        payload.validate()
    except PayloadError as error:
        raise SettingsError(str(error)) from error
    if payload.mass == 0.0:
        payload = None
    elif not payload.frame:
        raise SettingsError("payload.frame must name the frame carrying the payload")
    friction_viscous = _finite_list(get("friction.viscous"), "friction.viscous")
    friction_coulomb = _finite_list(get("friction.coulomb"), "friction.coulomb")
    armature = _finite_list(get("armature"), "armature")
    for name, array in (("friction.viscous", friction_viscous),
                        ("friction.coulomb", friction_coulomb), ("armature", armature)):
        if any(x < 0.0 for x in array):
            raise SettingsError(f"{name} values must be >= 0")
    command_joints = tuple(get("command_joints"))
    if len(set(command_joints)) != len(command_joints):
        raise SettingsError("command_joints has duplicates")
    return Settings(
        robot_description=get("robot_description"),
        urdf_path=get("urdf_path"),
        robot=get("robot"),
        locked=locked,
        gravity=gravity,
        payload=payload,
        payload_transition_time=float(get("payload.transition_time")),
        friction_viscous=friction_viscous,
        friction_coulomb=friction_coulomb,
        armature=armature,
        command_joints=command_joints,
        subtract_gravity=bool(get("subtract_gravity")),
        feedforward_state=get("feedforward.state"),
        reference_timeout=float(get("reference_timeout")),
        tip_wrench_timeout=float(get("tip_wrench.timeout")),
        publish_coriolis=bool(get("publish.coriolis")),
        publish_mass_matrix=bool(get("publish.mass_matrix")),
        publish_residual=bool(get("publish.residual")),
        residual_acceleration_filter=bool(get("residual.acceleration_filter")),
        residual_filter_time_constant=float(get("residual.filter_time_constant")),
        residual_rms_window=int(get("residual.rms_window")),
        clamp_to_effort_limits=bool(get("clamp_to_effort_limits")),
        stale_timeout=float(get("stale_timeout")),
        on_stale=get("on_stale"),
        forward_dynamics_max_points=int(get("forward_dynamics.max_points")),
        forward_dynamics_threads=int(get("forward_dynamics.threads")),
        qos_depth=int(get("qos.depth")),
        max_joint_names=int(get("max_joint_names")),
        diagnostics_period=float(get("diagnostics_period")),
    )


def check_against_model(settings: Settings, joint_names: tuple[str, ...],
                        frame_names: list[str]) -> None:
    """Raise :class:`SettingsError` if ``settings`` do not fit the model's joints and frames."""
    dof = len(joint_names)
    for name, array in (("friction.viscous", settings.friction_viscous),
                        ("friction.coulomb", settings.friction_coulomb),
                        ("armature", settings.armature)):
        if array and len(array) != dof:
            raise SettingsError(f"{name} needs {dof} values (one per joint: "
                                f"{', '.join(joint_names)}) or none, got {len(array)}")
    unknown = [name for name in settings.command_joints if name not in joint_names]
    if unknown:
        raise SettingsError(f"command_joints not in the model: {', '.join(unknown)} "
                            f"(model joints: {', '.join(joint_names)})")
    if settings.payload is not None and settings.payload.frame not in frame_names:
        raise SettingsError(f"payload.frame {settings.payload.frame!r} is not a frame of the "
                            "model")
