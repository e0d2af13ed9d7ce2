"""The model a node serves: dynamics, joint-state merger and index maps, built in one piece.

A :class:`ServingModel` is built completely (and validated) before the node swaps it in, so a
new robot description or parameter change replaces everything at once, and every callback that
took a reference to the old one finishes with the old one: no answer mixes two models.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
import sys

import numpy as np

from robot_dynamics_ros.core.base_motion import BaseMotionError, ImuMount, MovingBaseDynamics
from robot_dynamics_ros.core.command_groups import CommandGroupError, CommandGroups
from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.joint_mapping import tuple_getter
from robot_dynamics_ros.core.joint_state_merger import JointStateMerger
from robot_dynamics_ros.core.model_loading import LoadedModel, load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.server.settings import Settings, SettingsError, check_against_model


def load_from_settings(settings: Settings, robot_description: str | None = None) -> LoadedModel:
    """Load the model named by the settings (or the ``robot_description`` topic's URDF)."""
    if robot_description is not None and not settings.has_model_source:
        return load_model(urdf_xml=robot_description, locked_joints=settings.locked)
    return load_model(
        urdf_xml=settings.robot_description or None,
        urdf_path=settings.urdf_path or None,
        robot=settings.robot or None,
        locked_joints=settings.locked,
    )


@dataclass
class PayloadRamp:
    """Linear blend from the payloads attached at ``start`` to ``target`` over ``duration`` s."""

    start_payloads: tuple[tuple[Payload, float], ...]
    target: Payload | None
    start_time: float
    duration: float

    def payloads_at(self, now: float) -> tuple[tuple[tuple[Payload, float], ...], bool]:
        """Weighted payloads at time ``now`` (s), and whether the ramp is finished."""
        alpha = 1.0 if self.duration <= 0.0 else min(1.0, (now - self.start_time) / self.duration)
        alpha = max(alpha, 0.0)
        target = () if self.target is None else ((self.target, 1.0),)
        if alpha >= 1.0:
            return target, True
        blended = tuple((p, w * (1.0 - alpha)) for p, w in self.start_payloads if w > 0.0)
        if self.target is not None:
            blended += ((self.target, alpha),)
        return blended, False


@dataclass
class ServingModel:
    """Everything derived from one (model, settings) pair that the callbacks need."""

    loaded: LoadedModel
    settings: Settings
    dynamics: RobotDynamics
    merger: JointStateMerger
    command_index: np.ndarray | None
    effort_limits: np.ndarray
    ramp: PayloadRamp | None = None
    saturation_counts: np.ndarray = field(default=None)
    #: The ``command_groups.<group>`` outputs checked against this model (None: no groups).
    command_groups: CommandGroups | None = None
    #: The dynamics on a moving base (built with the model when ``base_motion.imu_frame`` is
    #: set, else on the first ``~/gravity_vector``: see :meth:`moving_base`).
    moving: MovingBaseDynamics | None = None
    #: ``command_pick(values)``: the ``command_joints`` of a sequence in model order, as a
    #: tuple (one ``itemgetter`` call; None without ``command_joints``).
    command_pick: Callable[[Sequence[float]], tuple] | None = None
    #: Pose of ``base_motion.imu_frame`` on the root link (None without an IMU frame).
    imu_mount: ImuMount | None = None

    def __post_init__(self):
        """The effort limits as ``(−limit, limit)`` Python floats, inf as the largest float."""
        #: ``all_within(τ, effort_bounds)`` holds for finite torques within their limits and
        #: fails for NaN, ±inf and a τ_i beyond its limit: the 1 kHz torque check, no numpy.
        self.effort_bounds = tuple((-bound, bound) for bound in (
            min(limit, sys.float_info.max) for limit in self.effort_limits.tolist()))

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Independent joint names: the order of every torque output."""
        return self.dynamics.joint_names

    @property
    def index_of(self) -> dict[str, int]:
        """Independent joint name → its index in :attr:`joint_names`."""
        return self.merger.index_of

    @property
    def ignored_names(self) -> frozenset[str]:
        """Names known but not independent (mimic followers, locked joints): never an error."""
        return self.merger.ignored_names

    def moving_base(self) -> MovingBaseDynamics:
        """:attr:`moving`, built on first use (one per served ``RobotDynamics``)."""
        if self.moving is None:
            self.moving = MovingBaseDynamics(self.dynamics)
        return self.moving

    def advance_payload_ramp(self, now: float) -> None:
        """Update the attached payload blend for time ``now`` (s) while a ramp is running."""
        if self.ramp is None:
            return
        payloads, finished = self.ramp.payloads_at(now)
        self.dynamics.set_payloads(payloads)
        if finished:
            self.ramp = None


def build_serving_model(
    loaded: LoadedModel,
    settings: Settings,
    previous: ServingModel | None = None,
    now: float = 0.0,
) -> ServingModel:
    """Build and validate a :class:`ServingModel`.

    With ``previous`` (same joints), the joint state already merged is carried over, and a
    payload change ramps from the previously attached payloads over
    ``settings.payload_transition_time`` starting at ``now`` (s). A first model gets its payload
    at once.

    :raises SettingsError: settings that do not fit the model (joint names, frames, lengths).
    """
    dynamics = RobotDynamics(loaded, gravity=settings.gravity)
    check_against_model(settings, dynamics.joint_names, dynamics.frame_names())
    for index, name in enumerate(dynamics.joint_names):
        dynamics.set_friction(
            name,
            viscous=settings.friction_viscous[index] if settings.friction_viscous else None,
            coulomb=settings.friction_coulomb[index] if settings.friction_coulomb else None,
        )
        if settings.armature:
            dynamics.set_armature(name, settings.armature[index])
    dynamics.set_torque_offsets(settings.torque_offsets)  # empty = 0; length checked above
    dynamics.set_torque_scales(settings.torque_scales)  # empty = 1; > 0 checked by Settings
    ignored = tuple(m.name for m in loaded.mimic_joints) + tuple(loaded.removed_joints)
    merger = JointStateMerger(dynamics.joint_names, ignored, settings.max_joint_names)
    ramp = None
    same_model = previous is not None and previous.loaded is loaded
    if previous is not None and previous.joint_names == dynamics.joint_names:
        merger.copy_state_from(previous.merger)
    if same_model and previous.settings.payload != settings.payload:
        ramp = PayloadRamp(previous.dynamics.payloads, settings.payload, now,
                           settings.payload_transition_time)
    elif same_model and previous.ramp is not None:
        ramp = previous.ramp
    if ramp is not None:
        dynamics.set_payloads(ramp.payloads_at(now)[0])
    elif settings.payload is not None:
        try:
            dynamics.set_payload(settings.payload)
        except ValueError as error:
            raise SettingsError(str(error)) from error
    command_index = None
    if settings.command_joints:
        index_of = {name: i for i, name in enumerate(dynamics.joint_names)}
        command_index = np.array([index_of[name] for name in settings.command_joints],
                                 dtype=np.intp)
    command_groups = None
    if settings.command_groups:
        try:
            command_groups = CommandGroups.for_model(settings.command_groups, loaded)
        except CommandGroupError as error:
            raise SettingsError(f"command_groups: {error}") from error
    moving = imu_mount = None
    if settings.base_motion_imu_frame:
        moving = MovingBaseDynamics(dynamics)
        try:
            imu_mount = moving.imu_mount(settings.base_motion_imu_frame)
        except BaseMotionError as error:
            raise SettingsError(f"base_motion.imu_frame: {error}") from error
    limits = dynamics.effort_limits
    return ServingModel(
        loaded=loaded,
        settings=settings,
        dynamics=dynamics,
        merger=merger,
        command_index=command_index,
        effort_limits=limits,
        ramp=ramp,
        saturation_counts=(previous.saturation_counts.copy()
                           if previous is not None and previous.joint_names == dynamics.joint_names
                           else np.zeros(dynamics.dof, dtype=np.int64)),
        command_groups=command_groups,
        moving=moving,
        imu_mount=imu_mount,
        command_pick=None if command_index is None else tuple_getter(command_index.tolist()),
    )
