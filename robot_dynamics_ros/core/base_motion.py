"""Dynamics of the arm on a moving base: a mobile platform, a ship, a tilted or wall mount.

Pure Python + Pinocchio (no rclpy). Frames and units (REP-103, SI):

* {W} the world frame, z up; the world gravity ``g_W`` is :attr:`RobotDynamics.gravity` (the
  node's ``gravity`` parameter, default ``(0, 0, −9.81)`` m/s²).
* {B} the base frame: the URDF root link, i.e. the frame :class:`RobotDynamics` calls "world".
  :class:`BaseMotion` holds the orientation ``R_WB`` of {B} in {W} and the base's angular
  velocity ``ω`` (rad/s), angular acceleration ``ω̇`` (rad/s²), linear velocity ``v`` (m/s) and
  classical linear acceleration ``a = p̈`` (m/s², the second time derivative of the origin of
  {B} in {W}), **all expressed in {B}**.
* {I} an IMU frame rigidly attached to {B} (a fixed frame of the URDF): :class:`ImuMount`.

Recursive Newton–Euler with the base's motion as the root's motion (lecture notes, "Recursive
Newton–Euler": the notes set ``V_0 = 0`` and ``V̇_0 = (0, −g)``; a moving base has)::

    V_0 = (ω, v),     V̇_0 = (ω̇, a − ω × v − Rᵀ_WB g_W)        (notes' (angular, linear) order)

``a − ω × v`` is the derivative of the body-frame linear velocity (notes, single rigid body:
``p̈ = v̇_b + ω × v_b`` at the origin). The linear velocity ``v`` drops out of the joint torques
(Galilean invariance: only accelerations are felt); it is accepted so a caller can pass what it
has. On a still base (``ω = ω̇ = a = 0``) this is exactly :class:`RobotDynamics` with gravity
``Rᵀ_WB g_W``; a non-rotating base accelerating at ``a`` equals gravity ``Rᵀ_WB g_W − a``.

An accelerometer measures the specific force ``f = a − g`` (a still, level IMU reads +9.81 m/s²
along its z): exactly the linear root term the recursion needs. :meth:`BaseMotion.from_imu`
turns one IMU reading into a :class:`BaseMotion`, moving the acceleration from the IMU point to
the base origin with the lever-arm terms ``ω̇ × r + ω × (ω × r)``; :class:`ImuBaseMotion` keeps the
latest reading with a filtered ``ω̇`` (:class:`AngularAccelerationFilter`) and a timeout, and
:meth:`BaseMotion.from_gravity_direction` turns a plain gravity vector into a still, tilted base.

Implementation: :class:`MovingBaseDynamics` appends the fixed-base Pinocchio model of a
:class:`RobotDynamics` (locked joints removed, payload inertias, armature) to a free-flyer root
joint and calls ``pin.rnea`` with the free-flyer's local velocity ``(v, ω)`` and acceleration
``(a − ω × v, ω̇)`` (Pinocchio puts the linear part first); the arm's joint torques are
``τ[6:]``, folded onto the independent joints like :class:`RobotDynamics` does (mimic coupling),
plus the same friction and tip-wrench terms, and the same torque scales and offsets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
import math

import numpy as np
import pinocchio as pin

from robot_dynamics_ros.core.dynamics import (
    DEFAULT_GRAVITY,
    DynamicsError,
    RobotDynamics,
    TipWrench,
)
from robot_dynamics_ros.core.identification import AccelerationFilter

#: Largest accepted deviation of a rotation matrix from orthonormality, ``max|RᵀR − 1|``, and of
#: a quaternion's norm from 1 (both values are normalised below that; above, it is refused).
ORTHONORMALITY_TOLERANCE = 1e-6
QUATERNION_NORM_TOLERANCE = 1e-3


_IDENTITY = np.eye(3)


class BaseMotionError(ValueError):
    """A base motion or IMU reading is not usable; the message says which value and why."""


def _vector(value, label: str) -> np.ndarray:
    array = np.array(value, dtype=float).reshape(-1)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise BaseMotionError(f"{label} must be 3 finite values, got {value!r}")
    return array


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` of two 3-vectors (``np.cross`` costs ~10× more on 3 values)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def rotation_from_quaternion(quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)`` (the ROS message order).

    A quaternion whose norm is within :data:`QUATERNION_NORM_TOLERANCE` of 1 is normalised.

    Example: ``(0, 0, sin(π/4), cos(π/4))`` is +90° about z: it maps x to y.

    :raises BaseMotionError: not 4 finite values, or a norm far from 1 (e.g. all zeros).
    """
    values = np.array(quaternion_xyzw, dtype=float).reshape(-1)
    if values.shape != (4,) or not np.isfinite(values).all():
        raise BaseMotionError(f"quaternion must be 4 finite values x y z w, got {values}")
    norm = float(np.linalg.norm(values))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise BaseMotionError(f"quaternion {values} is not a unit quaternion (norm {norm:.6g})")
    x, y, z, w = values / norm
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


def _rotation_between(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The smallest rotation R with ``R · source = target`` (unit vectors)."""
    cosine = float(source @ target)
    axis = _cross(source, target)
    if cosine > -1.0 + 1e-12:
        k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                      [-axis[1], axis[0], 0.0]])
        return np.eye(3) + k + k @ k / (1.0 + cosine)
    # opposite vectors: half a turn about any axis perpendicular to them
    helper = np.eye(3)[int(np.argmin(np.abs(source)))]
    perpendicular = _cross(source, helper)
    perpendicular /= np.linalg.norm(perpendicular)
    return 2.0 * np.outer(perpendicular, perpendicular) - np.eye(3)


def _rotation(value) -> np.ndarray:
    rotation = np.array(value, dtype=float)
    if rotation.shape == (4,):
        return rotation_from_quaternion(rotation)
    if rotation.shape != (3, 3) or not np.isfinite(rotation).all():
        raise BaseMotionError(
            f"orientation must be a 3x3 rotation matrix or a quaternion x y z w, got {value!r}"
        )
    deviation = float(np.abs(rotation.T @ rotation - _IDENTITY).max())
    determinant = float(rotation[:, 0] @ _cross(rotation[:, 1], rotation[:, 2]))
    if deviation > ORTHONORMALITY_TOLERANCE or determinant <= 0.0:
        raise BaseMotionError(
            f"orientation is not a rotation matrix (max |RᵀR − 1| = {deviation:.3g}, "
            f"det = {determinant:.6g})"
        )
    return rotation


@dataclass(frozen=True)
class ImuMount:
    """Pose of an IMU frame {I} on the base {B}: ``R_BI`` (IMU axes in {B}) and ``r`` (m, in {B}).

    Build it from the model with :meth:`from_model` (the IMU's fixed frame in the URDF).
    """

    frame: str
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        """Check and convert the rotation and position to float arrays."""
        object.__setattr__(self, "rotation", _rotation(self.rotation))
        object.__setattr__(self, "position", _vector(self.position, "IMU position"))

    @classmethod
    def from_model(cls, model: pin.Model, frame: str) -> ImuMount:
        """The mount of model frame ``frame``, which must be rigidly attached to the root link.

        :param model: a fixed-base model (``RobotDynamics.model``), whose universe is {B}.
        :param frame: name of the IMU's frame (e.g. the child link of a fixed ``imu_joint``).
        :raises BaseMotionError: unknown frame, or a frame that moves with a joint (an IMU on a
            moving link would need the arm's state to tell the base's motion).
        """
        rigid = [candidate.name for candidate in model.frames if candidate.parentJoint == 0]
        if not model.existFrame(frame):
            raise BaseMotionError(
                f"IMU frame {frame!r} is not a frame of the model; frames rigidly attached to "
                f"the base: {', '.join(rigid)}"
            )
        found = model.frames[model.getFrameId(frame)]
        if found.parentJoint != 0:
            raise BaseMotionError(
                f"IMU frame {frame!r} moves with joint {model.names[found.parentJoint]!r}; the "
                f"IMU must be rigidly attached to the base ({', '.join(rigid)})"
            )
        placement = found.placement
        return cls(frame, np.array(placement.rotation), np.array(placement.translation))


@dataclass(frozen=True)
class BaseMotion:
    """Motion of the base {B} in the world {W}; vectors in {B}, SI units (see module docstring).

    :param rotation: ``R_WB`` (3×3), or a quaternion ``(x, y, z, w)`` of {B} in {W}.
    :param angular_velocity: ``ω`` of {B}, rad/s, in {B}.
    :param angular_acceleration: ``ω̇``, rad/s², in {B} (the derivative of ω's {B} components,
        which equals the world derivative expressed in {B} since ``ω × ω = 0``).
    :param linear_acceleration: classical acceleration ``p̈`` of the origin of {B}, m/s², in {B}.
    :param linear_velocity: velocity of the origin of {B}, m/s, in {B}; no effect on torques.

    Example: a base pitched 10° (a rotation of 0.1746 rad about its y axis), otherwise
    still: gravity seen in {B} is ``R_WBᵀ g`` = 9.81·(sin 10°, 0, −cos 10°) m/s²::

        >>> base = BaseMotion(rotation=(0.0, math.sin(0.0873), 0.0, math.cos(0.0873)))
        >>> np.round(base.gravity_in_base((0.0, 0.0, -9.81)), 4)
        array([ 1.7041,  0.    , -9.6608])
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    linear_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    linear_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        """Check every value (finite, 3-vectors, a proper rotation) and store float arrays."""
        object.__setattr__(self, "rotation", _rotation(self.rotation))
        for name in ("angular_velocity", "angular_acceleration", "linear_acceleration",
                     "linear_velocity"):
            object.__setattr__(self, name, _vector(getattr(self, name), name))

    @classmethod
    def _checked_already(cls, rotation, angular_velocity, angular_acceleration,
                         linear_acceleration, linear_velocity) -> BaseMotion:
        """Build from float arrays that are already known valid, skipping the checks."""
        motion = object.__new__(cls)
        for name, value in (("rotation", rotation), ("angular_velocity", angular_velocity),
                            ("angular_acceleration", angular_acceleration),
                            ("linear_acceleration", linear_acceleration),
                            ("linear_velocity", linear_velocity)):
            object.__setattr__(motion, name, value)
        return motion

    def gravity_in_base(self, world_gravity=DEFAULT_GRAVITY) -> np.ndarray:
        """Gravity ``Rᵀ_WB g_W`` in {B} (m/s²)."""
        return self.rotation.T @ _vector(world_gravity, "gravity")

    def specific_force(self, world_gravity=DEFAULT_GRAVITY) -> np.ndarray:
        """What an accelerometer at the base origin with the axes of {B} reads: ``a − Rᵀ g``."""
        return self.linear_acceleration - self.gravity_in_base(world_gravity)

    @classmethod
    def from_imu(
        cls,
        mount: ImuMount,
        orientation_xyzw: Sequence[float] | None,
        angular_velocity: Sequence[float],
        linear_acceleration: Sequence[float],
        angular_acceleration: Sequence[float] = (0.0, 0.0, 0.0),
        world_gravity=DEFAULT_GRAVITY,
    ) -> BaseMotion:
        """Base motion from one IMU reading (sensor_msgs/Imu semantics, plain numbers).

        With ``R_BI``, ``r`` from ``mount`` and the reading in {I}:
        ``R_WB = R_WI R_BIᵀ``, ``ω_B = R_BI ω_I``, ``ω̇_B = R_BI ω̇_I``, the IMU point's acceleration
        ``a_I = R_BI f_I + R_WBᵀ g_W``, and the base origin's
        ``a = a_I − ω̇_B × r − ω_B × (ω_B × r)``.

        :param mount: where the IMU sits on the base (:meth:`ImuMount.from_model`).
        :param orientation_xyzw: quaternion of {I} in {W} (``Imu.orientation``), or None when the
            IMU gives none (``orientation_covariance[0] == −1``): then ``R_WB`` is taken as the
            identity. The torques do not depend on that choice: the recursion only uses
            ``a − R_WBᵀ g_W = R_BI f_I − lever-arm terms``, whatever ``R_WB`` is, as long as the
            dynamics use the same ``world_gravity`` (pass ``RobotDynamics.gravity``).
        :param angular_velocity: ``Imu.angular_velocity``, rad/s, in {I}.
        :param linear_acceleration: ``Imu.linear_acceleration``: the specific force
            ``f = a − g``, m/s², in {I} (+9.81 along z for a still, level IMU).
        :param angular_acceleration: ``ω̇`` in {I}, rad/s², e.g. from
            :class:`AngularAccelerationFilter` fed with ``angular_velocity``.
        :param world_gravity: ``g_W``, m/s²; must be the gravity the dynamics use.

        Example: an IMU 0.5 m along x of a base spinning at 2 rad/s about z, origin still, reads
        ``f = (−2.0, 0, 9.81)`` (centripetal ``−ω² r``); ``from_imu`` gives ``a = 0``.
        """
        rotation_base_imu = mount.rotation
        if orientation_xyzw is None:
            rotation_world_base = np.eye(3)
        else:
            rotation_world_base = rotation_from_quaternion(orientation_xyzw) @ rotation_base_imu.T
        omega = rotation_base_imu @ _vector(angular_velocity, "IMU angular_velocity")
        omega_dot = rotation_base_imu @ _vector(angular_acceleration, "IMU angular_acceleration")
        specific_force = rotation_base_imu @ _vector(linear_acceleration,
                                                     "IMU linear_acceleration")
        imu_acceleration = specific_force + rotation_world_base.T @ _vector(world_gravity,
                                                                            "gravity")
        lever = mount.position
        base_acceleration = (imu_acceleration - _cross(omega_dot, lever)
                             - _cross(omega, _cross(omega, lever)))
        if not np.isfinite(base_acceleration).all():  # e.g. an overflow in ω × (ω × r)
            raise BaseMotionError(f"IMU reading gives a non-finite acceleration "
                                  f"{base_acceleration}")
        return cls._checked_already(rotation_world_base, omega, omega_dot, base_acceleration,
                                    np.zeros(3))

    @classmethod
    def from_gravity_direction(cls, mount: ImuMount, gravity_vector: Sequence[float],
                               world_gravity=DEFAULT_GRAVITY) -> BaseMotion:
        """A still base whose gravity points along ``gravity_vector`` (given in ``mount``'s frame).

        For a plain gravity direction (``~/gravity_vector``, geometry_msgs/Vector3Stamped in a
        frame of the model): only the direction is used, the magnitude is ``|g_W|``. The
        orientation returned is the smallest rotation that turns ``g_W`` into that direction;
        the rotation about the vertical is arbitrary and does not change any torque.

        :param mount: the frame the vector is expressed in (:meth:`ImuMount.from_model`; an
            ``ImuMount(frame)`` with the defaults is the base frame itself).
        :param gravity_vector: gravity (or any vector along it, e.g. unit "down") in that frame.
        :raises BaseMotionError: a zero or non-finite vector.
        """
        direction_base = mount.rotation @ _vector(gravity_vector, "gravity vector")
        world = _vector(world_gravity, "gravity")
        norm_base, norm_world = np.linalg.norm(direction_base), np.linalg.norm(world)
        if norm_base < 1e-9 or norm_world == 0.0:
            raise BaseMotionError(f"gravity vector {list(gravity_vector)} has no direction")
        return cls(rotation=_rotation_between(direction_base / norm_base, world / norm_world))


class AngularAccelerationFilter(AccelerationFilter):
    """Online ``ω̇`` estimate (rad/s²): first-order low-pass of the backward difference of ``ω``.

    The discretisation of :class:`robot_dynamics_ros.core.identification.AccelerationFilter`
    (``α = Δt / (T + Δt)``, time constant ``T`` in s, 0 = raw difference), on the 3 components
    of ω in the frame they are given in (the IMU's). A first sample, or one whose time does not
    advance, keeps the previous estimate (0 at start). A gap longer than ``max_gap`` s (a lost
    IMU stream) restarts the filter: the difference across a gap is not a derivative.

    Example: ω ramping at 2 rad/s² about z sampled at 200 Hz converges to ``(0, 0, 2)``.
    """

    def __init__(self, time_constant: float, max_gap: float = math.inf):
        if not math.isfinite(time_constant) or time_constant < 0.0:
            raise BaseMotionError(f"filter time constant must be finite and >= 0 s, got "
                                  f"{time_constant}")
        if not max_gap > 0.0:
            raise BaseMotionError(f"filter max_gap must be > 0 s, got {max_gap}")
        super().__init__(3, time_constant)
        self.max_gap = float(max_gap)

    def update(self, time_s: float, angular_velocity) -> np.ndarray:
        """Feed one sample (time in s, ω in rad/s); return the estimate ω̇ (rad/s², a copy)."""
        omega = _vector(angular_velocity, "angular_velocity")
        if self._last_time is not None and time_s - self._last_time > self.max_gap:
            self.reset()
        return super().update(time_s, omega).copy()

    def reset(self) -> None:
        """Forget the history: the next sample starts again from ω̇ = 0."""
        self.accelerations = np.zeros(3)
        self._last_velocities = None
        self._last_time = None


class ImuBaseMotion:
    """The latest IMU reading as a :class:`BaseMotion`, with filtered ω̇ and a timeout.

    Feed every IMU message to :meth:`update`; ask :meth:`base_motion` when computing torques.
    It returns None when no reading arrived yet or the newest is older than ``timeout``: the
    caller then falls back to the fixed base (the ``gravity`` parameter) or stops, as it is
    configured. Times are in s on one clock (the node passes message stamps or its clock).

    :param mount: the IMU's pose on the base (:meth:`ImuMount.from_model`).
    :param world_gravity: ``g_W`` of the dynamics, m/s².
    :param filter_time_constant: low-pass time constant of ω̇, s (0 = raw difference).
    :param timeout: a reading older than this is stale, s (``inf``: never).
    """

    def __init__(self, mount: ImuMount, world_gravity=DEFAULT_GRAVITY,
                 filter_time_constant: float = 0.02, timeout: float = 0.1):
        if not timeout > 0.0:
            raise BaseMotionError(f"IMU timeout must be > 0 s, got {timeout}")
        self.mount = mount
        self.world_gravity = _vector(world_gravity, "gravity")
        self.timeout = float(timeout)
        self.angular_acceleration = AngularAccelerationFilter(filter_time_constant,
                                                              max_gap=self.timeout)
        self._latest: BaseMotion | None = None
        self._latest_time: float | None = None

    def update(self, time_s: float, orientation_xyzw: Sequence[float] | None,
               angular_velocity: Sequence[float],
               linear_acceleration: Sequence[float]) -> BaseMotion:
        """Take one reading (see :meth:`BaseMotion.from_imu` for the values and frames).

        A reading older than the newest one is refused (out of order).

        :raises BaseMotionError: a bad reading or a stamp going backwards; the state is kept.
        """
        if self._latest_time is not None and time_s < self._latest_time:
            raise BaseMotionError(
                f"IMU stamp {time_s} s is older than the last one ({self._latest_time} s)"
            )
        # check the whole reading before the filter sees it: a bad one leaves no trace
        omega = _vector(angular_velocity, "IMU angular_velocity")
        specific_force = _vector(linear_acceleration, "IMU linear_acceleration")
        if orientation_xyzw is not None:
            rotation_from_quaternion(orientation_xyzw)
        omega_dot = self.angular_acceleration.update(time_s, omega)
        motion = BaseMotion.from_imu(self.mount, orientation_xyzw, omega, specific_force,
                                     omega_dot, self.world_gravity)
        self._latest, self._latest_time = motion, float(time_s)
        return motion

    def age(self, now_s: float) -> float:
        """Seconds since the newest reading (``inf`` before the first)."""
        return math.inf if self._latest_time is None else now_s - self._latest_time

    def base_motion(self, now_s: float) -> BaseMotion | None:
        """The newest base motion, or None if there is none or it is stale at ``now_s``."""
        if self._latest is None or self.age(now_s) > self.timeout:
            return None
        return self._latest


class MovingBaseDynamics:
    """Inverse dynamics of a :class:`RobotDynamics` robot whose root link moves (see module doc).

    Uses the robot's current payloads, armature, friction and world gravity (re-read at every
    call, so a payload ramp or a friction change on ``dynamics`` applies here too). Joint
    vectors are those of ``dynamics`` (one entry per independent joint, ``joint_names`` order).
    Not thread-safe (one Pinocchio ``Data``), like :class:`RobotDynamics`.

    :param dynamics: the fixed-base dynamics of the robot.

    Example (UR5 on a base that accelerates forward at 2 m/s²)::

        >>> moving = MovingBaseDynamics(RobotDynamics(load_model(robot="ur5")))
        >>> tau = moving.gravity_torques(np.zeros(6), BaseMotion(linear_acceleration=(2, 0, 0)))
    """

    #: Velocity (and acceleration) coordinates of the free-flyer root in the Pinocchio model.
    ROOT_DOF = 6

    def __init__(self, dynamics: RobotDynamics):
        self.dynamics = dynamics
        fixed = dynamics.model
        root = pin.Model()
        root_joint = root.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(),
                                   "base_motion_free_flyer")
        root_frame = root.addFrame(pin.Frame("base_motion_root", root_joint, 0,
                                             pin.SE3.Identity(), pin.FrameType.BODY))
        self.model: pin.Model = pin.appendModel(root, fixed, root_frame, pin.SE3.Identity())
        names = tuple(self.model.names[2:])
        if names != tuple(fixed.names[1:]) or self.model.nv != fixed.nv + self.ROOT_DOF:
            raise RuntimeError(f"free-flyer model joints {names} differ from {fixed.names[1:]}")
        self.data: pin.Data = self.model.createData()
        self.joint_names = dynamics.joint_names
        self.dof = dynamics.dof
        self._root_configuration = pin.neutral(root)  # position 0, identity quaternion
        self._q = pin.neutral(self.model)
        self._v = np.zeros(self.model.nv)
        self._a = np.zeros(self.model.nv)
        self._revision: int | None = None  # RobotDynamics.revision copied last
        self._gravity_world = np.array(fixed.gravity.linear)

    @property
    def world_gravity(self) -> np.ndarray:
        """``g_W`` (m/s²): the ``RobotDynamics`` gravity, now read as a world-frame vector."""
        return self.dynamics.gravity

    def imu_mount(self, frame: str) -> ImuMount:
        """The :class:`ImuMount` of a model frame rigidly attached to the base."""
        return ImuMount.from_model(self.dynamics.model, frame)

    def _synchronise(self, base: BaseMotion) -> None:
        """Take over the robot's current inertias (payloads) and armature; gravity into {B}.

        ``RobotDynamics`` bumps :attr:`RobotDynamics.revision` whenever it changes its gravity,
        link inertias (``set_payloads``) or armature (``set_armature``): the copy (≈ 10 µs per
        link) runs only after such a change.
        """
        dynamics = self.dynamics
        fixed = dynamics.model
        if dynamics.revision != self._revision:
            for joint_id in range(1, fixed.njoints):
                self.model.inertias[joint_id + 1] = fixed.inertias[joint_id]
            full = np.zeros(self.model.nv)
            full[self.ROOT_DOF:] = fixed.armature
            self.model.armature = full
            self._gravity_world = np.array(fixed.gravity.linear)
            self._revision = dynamics.revision
        gravity = base.rotation.T @ self._gravity_world
        self.model.gravity = pin.Motion(gravity, np.zeros(3))

    def _joint_vector(self, value, label: str) -> np.ndarray:
        array = np.asarray(value, dtype=float)
        if array.shape != (self.dof,):
            raise DynamicsError(f"{label} must have {self.dof} values, got shape {array.shape}")
        return array

    def _fill(self, q, v, a, base: BaseMotion):
        dynamics = self.dynamics
        layout = dynamics.layout
        n = self.ROOT_DOF
        q_joints = layout.configuration(self._joint_vector(q, "positions"))
        v_joints = layout.full_velocities(self._joint_vector(v, "velocities"))
        a_joints = layout.full_velocities(self._joint_vector(a, "accelerations"))
        self._q[: n + 1] = self._root_configuration
        self._q[n + 1:] = q_joints
        self._v[:3] = base.linear_velocity
        self._v[3:n] = base.angular_velocity
        self._v[n:] = v_joints
        # Pinocchio's free-flyer acceleration is the derivative of the local twist (v, ω):
        # linear part p̈ − ω × v (the classical acceleration minus the transport term).
        self._a[:3] = base.linear_acceleration - _cross(base.angular_velocity,
                                                          base.linear_velocity)
        self._a[3:n] = base.angular_acceleration
        self._a[n:] = a_joints
        return v_joints

    def inverse_dynamics(self, q, v, a, base: BaseMotion,
                         tip_wrench: TipWrench | None = None) -> np.ndarray:
        """Joint torques (N·m / N) that move the arm with ``(q, q̇, q̈)`` while the base moves.

        ``τ = s ⊙ (RNEA(q, q̇, q̈; base) + τ_f(q̇) + Jᵀ F_tip) + o``, with ``τ_f``, ``F_tip``,
        the torque scales ``s`` and offsets ``o`` exactly as in
        :meth:`RobotDynamics.inverse_dynamics` (friction acts on the joints' velocities relative
        to their parent links; the tip wrench is applied by the robot to the environment).

        :param q: positions (rad / m); :param v: velocities; :param a: accelerations, all
            relative to the base, in ``joint_names`` order.
        :param base: the base's motion.
        :param tip_wrench: optional wrench ``[fx fy fz τx τy τz]`` in a model frame.
        :raises DynamicsError: wrong shapes, unknown tip frame or bad wrench.
        """
        return self.dynamics.efforts_of_joint_torques(
            self._rigid_body_and_friction(q, v, a, base, tip_wrench))

    def _rigid_body_and_friction(self, q, v, a, base: BaseMotion,
                                 tip_wrench: TipWrench | None = None) -> np.ndarray:
        """``RNEA(q, q̇, q̈; base) + τ_f(q̇) + Jᵀ F_tip`` on the independent joints (no s, o)."""
        self._synchronise(base)
        v_joints = self._fill(q, v, a, base)
        tau = np.array(pin.rnea(self.model, self.data, self._q, self._v, self._a)[self.ROOT_DOF:])
        friction = self.dynamics.friction
        if not friction.is_zero:
            tau += friction.torques(v_joints)
        if tip_wrench is not None:
            tau += self._tip_forces(tip_wrench)
        return np.array(self.dynamics.layout.project_forces(tau))

    def gravity_torques(self, q, base: BaseMotion) -> np.ndarray:
        """Gravity torques (N·m / N) of the arm still at ``q`` on the moving base.

        Gravity compensation generalised: gravity plus the inertial (d'Alembert) forces of the
        base's acceleration and rotation. Equals ``RobotDynamics.gravity_torques`` with gravity
        ``Rᵀ_WB g_W`` on a still base. The torque offsets are not in it (see
        :meth:`holding_torques`).
        """
        zeros = np.zeros(self.dof)
        return self._rigid_body_and_friction(q, zeros, zeros, base)

    def holding_torques(self, q, base: BaseMotion) -> np.ndarray:
        """Torques (N·m / N) the model predicts to hold the arm still at ``q`` on the base.

        ``s ⊙ gravity_torques(q, base) + o`` (the torque scales and offsets of the
        ``RobotDynamics``), that is
        :meth:`inverse_dynamics` at ``q̇ = q̈ = 0``: the moving-base counterpart of
        :meth:`RobotDynamics.holding_torques`, published on ``~/gravity``.
        """
        zeros = np.zeros(self.dof)
        return self.inverse_dynamics(q, zeros, zeros, base)

    def _tip_forces(self, tip_wrench: TipWrench) -> np.ndarray:
        # the same checks and the same J(q)ᵀ F (LOCAL frame) as RobotDynamics; the base's joint
        # columns are dropped: the joint columns do not depend on the base pose.
        wrench = self.dynamics.checked_tip_wrench(tip_wrench)
        jacobian = pin.computeFrameJacobian(
            self.model, self.data, self._q, self.model.getFrameId(tip_wrench.frame), pin.LOCAL
        )
        return jacobian[:, self.ROOT_DOF:].T @ wrench
