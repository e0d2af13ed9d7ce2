"""Rigid-body dynamics of a fixed-base robot: ``τ = s ⊙ (M q̈ + c + g + τ_f + Jᵀ F) + o``.

Pure Python + Pinocchio (no rclpy). Every method takes and returns joint-space vectors with one
entry per independent joint, in :attr:`RobotDynamics.joint_names` order:

* positions ``q`` in rad (revolute, continuous) or m (prismatic),
* velocities ``q̇`` in rad/s or m/s, accelerations ``q̈`` in rad/s² or m/s²,
* generalised forces ``τ`` in N·m (revolute) or N (prismatic).

Frames follow REP-103; the world frame is the URDF root link and gravity is a vector in it
(default ``(0, 0, −9.81)`` m/s²). Terms, as in the lecture notes (``τ = M(θ)θ̈ + h(θ, θ̇)``):

* ``M(q)`` mass matrix (CRBA, rotor inertia/armature on the diagonal),
* ``c(q, q̇)`` Coriolis and centrifugal torques, ``g(q)`` gravity torques, ``h = c + g`` (bias),
* ``τ_f`` viscous and Coulomb joint friction (:mod:`robot_dynamics_ros.core.friction`),
* ``F_tip`` the wrench the end-effector applies to the environment, expressed in a named frame at
  its origin, ``[fx, fy, fz, τx, τy, τz]`` (N, N·m): the robot must supply ``J(q)ᵀ F_tip`` more,
* ``s`` torque scales and ``o`` torque offsets per joint (dimensionless and N·m / N,
  :meth:`RobotDynamics.set_torque_scales`, :meth:`RobotDynamics.set_torque_offsets`): the
  drive's effort convention, ``effort = s ⊙ joint torque + o``, as identified by
  ``robot-dynamics identify`` (the scale and offset columns of
  :mod:`robot_dynamics_ros.core.identification` and
  :mod:`robot_dynamics_ros.core.base_parameters`); ``s = 1`` and ``o = 0`` unless set.

``τ_f`` and ``Jᵀ F_tip`` (every joint torque beyond the rigid-body ``M q̈ + h``) are summed in
ONE place, :meth:`RobotDynamics._extra_torques`; ``s`` and ``o`` are applied in ONE place on the
independent joints, :meth:`RobotDynamics.efforts_of_joint_torques` (inverse dynamics, holding
torques) and its inverse :meth:`RobotDynamics.joint_torques_of_efforts` (forward dynamics:
``q̈ = M⁻¹((τ − o) / s − h − τ_f − Jᵀ F)``). Inverse and forward dynamics, single and batched,
with and without mimic joints all take them from there, so a new joint-torque term is one edit.

Inverse dynamics is the recursive Newton–Euler algorithm; forward dynamics is the
articulated-body algorithm (never an explicit ``inv(M)``); models with mimic joints solve the
reduced system ``(GᵀMG) q̈ = Gᵀ(τ_full…)`` by Cholesky instead.

The examples are the lecture notes' planar 2R (Example 3: 1 kg point masses at the ends of two
1 m links, moving in the vertical plane, :func:`~robot_dynamics_ros.core.example_models.
planar_2r_urdf`), so every number can be checked by hand against the notes' closed form. They
run as doctests (``test/test_doctests.py``) with ``np`` (numpy), ``load_model``
(:mod:`~robot_dynamics_ros.core.model_loading`) and ``planar_2r_urdf`` in scope.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import pinocchio as pin

from robot_dynamics_ros.core.friction import JointFriction
from robot_dynamics_ros.core.joint_mapping import JointLayout
from robot_dynamics_ros.core.model_loading import JointLimits, LoadedModel
from robot_dynamics_ros.core.payload import Payload, PayloadError

DEFAULT_GRAVITY = (0.0, 0.0, -9.81)


class DynamicsError(ValueError):
    """A dynamics query cannot be answered (singular mass matrix, unknown frame, bad shape)."""


@dataclass(frozen=True)
class TipWrench:
    """Wrench ``[fx, fy, fz, τx, τy, τz]`` (N, N·m) applied BY the robot TO the environment.

    Expressed in the axes of model frame ``frame`` and applied at that frame's origin.
    """

    frame: str
    wrench: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class JointLimitArrays:
    """URDF limits of the independent joints, each array in ``RobotDynamics.joint_names`` order.

    ``inf`` means no limit: continuous joints have ``position_lower = −inf`` and
    ``position_upper = +inf``; a URDF without an effort or velocity limit (or with 0) gives
    ``inf``. The arrays are read-only.

    :ivar position_lower: lowest position, rad (revolute) or m (prismatic).
    :ivar position_upper: highest position, rad or m.
    :ivar velocity: largest speed ``|q̇|``, rad/s or m/s.
    :ivar effort: largest effort ``|τ|``, N·m or N.
    """

    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class RobotDynamics:
    """Dynamics of one loaded robot model, with gravity, payload, friction and armature.

    Not thread-safe: one instance owns one Pinocchio ``Data``. Use one instance per thread, or
    swap whole instances (the node replaces its instance atomically on a new model).

    :param loaded: the model from :func:`robot_dynamics_ros.core.model_loading.load_model`.
    :param gravity: gravity vector in the world frame, m/s².

    Example (the planar 2R of the module docstring; joint limits from its URDF)::

        >>> from robot_dynamics_ros.core.example_models import planar_2r_urdf
        >>> from robot_dynamics_ros.core.model_loading import load_model
        >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
        >>> dyn.joint_names, dyn.dof, dyn.nq, dyn.nv
        (('joint1', 'joint2'), 2, 2, 2)
        >>> dyn.joint_limits.position_upper.tolist(), dyn.joint_limits.effort.tolist()
        ([3.0, 3.0], [100.0, 100.0])
    """

    def __init__(self, loaded: LoadedModel, gravity=DEFAULT_GRAVITY):
        self.loaded = loaded
        self.model: pin.Model = pin.Model(loaded.model)
        self.data: pin.Data = self.model.createData()
        self.layout = JointLayout(loaded)
        self.joint_names: tuple[str, ...] = self.layout.joint_names
        self.dof: int = self.layout.dof
        #: Joint vectors are Pinocchio's q and v as they are (no mimic, no continuous joint).
        self._plain_coordinates = (self.layout.is_identity and not self.layout.has_continuous
                                   and self.model.nq == self.model.nv)
        self._base_inertias = [pin.Inertia(inertia) for inertia in self.model.inertias]
        velocity_names = self.model.names[1:]
        self.friction = JointFriction(
            [loaded.urdf_damping.get(name, 0.0) for name in velocity_names],
            [loaded.urdf_friction.get(name, 0.0) for name in velocity_names],
        )
        #: Torque offsets ``o`` and scales ``s`` of the independent joints (read-only arrays),
        #: and whether either differs from 0 / 1 (see efforts_of_joint_torques).
        self._torque_offsets = np.zeros(self.dof)
        self._torque_offsets.setflags(write=False)
        self._torque_scales = np.ones(self.dof)
        self._torque_scales.setflags(write=False)
        self._has_offsets = self._has_scales = False
        #: URDF joint limits in :attr:`joint_names` order.
        self.joint_limits: JointLimitArrays = _joint_limit_arrays(loaded, self.joint_names)
        #: Effort limits (N·m / N, inf = none), the same array as ``joint_limits.effort``.
        self.effort_limits: np.ndarray = self.joint_limits.effort
        #: Attached payloads with their weights, see :meth:`set_payloads`.
        self.payloads: tuple[tuple[Payload, float], ...] = ()
        self._pool: pin.ModelPool | None = None
        #: Bumped by every change of the model's gravity, inertias (payloads) or armature, so a
        #: copy of the model (:class:`~robot_dynamics_ros.core.base_motion.MovingBaseDynamics`)
        #: knows when to take them over again. Friction is read at each call, not counted.
        self.revision = 0
        self.set_gravity(gravity)

    # ------------------------------------------------------------------ model facts
    @property
    def nq(self) -> int:
        """Size of Pinocchio's configuration ``q`` (2 per continuous joint, mimic followers in)."""
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        """Size of Pinocchio's velocity ``v`` (1 per movable joint, mimic followers included)."""
        return int(self.model.nv)

    def has_frame(self, name: str) -> bool:
        """Whether ``name`` is a frame of the model (link, joint or fixed frame).

        >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
        >>> dyn.has_frame("tool"), dyn.has_frame("no_such_link")
        (True, False)
        """
        return bool(name) and bool(self.model.existFrame(name))

    def frame_names(self) -> list[str]:
        """Names of all model frames (links, joints, fixed frames) usable for wrenches/payloads."""
        return [frame.name for frame in self.model.frames]

    # ------------------------------------------------------------------ inertial parameters
    @property
    def body_count(self) -> int:
        """Moving rigid bodies: one per Pinocchio joint (mimic followers included)."""
        return int(self.model.njoints) - 1

    def body_links(self) -> tuple[str, ...]:
        """URDF link of each moving body, bodies in Pinocchio joint order (``1 … body_count``).

        Body ``i`` is the child link of Pinocchio joint ``i`` plus every link welded to it by a
        fixed or locked joint; the name is the link whose frame is the joint frame.

        :raises DynamicsError: a joint that carries no link.

        >>> RobotDynamics(load_model(urdf_xml=planar_2r_urdf())).body_links()
        ('link1', 'link2')
        """
        model = self.model
        body = pin.FrameType.BODY
        links = []
        for joint_id in range(1, model.njoints):
            joint_frame = model.getFrameId(model.names[joint_id])
            carried = [frame for frame in model.frames
                       if frame.type == body and frame.parentJoint == joint_id]
            own = [frame for frame in carried if frame.parentFrame == joint_frame]
            if not carried:
                raise DynamicsError(f"joint {model.names[joint_id]!r} carries no link")
            links.append((own or carried)[0].name)
        return tuple(links)

    def link_placement(self, link: str) -> np.ndarray:
        """4×4 homogeneous transform (m) of ``link``'s frame in the frame of the joint moving it.

        ``p_joint = T · p_link``: the identity for the links of :meth:`body_links`, the fixed
        offset for a link welded to one of them.

        :raises DynamicsError: no link of that name.

        Example (the 2R's massless ``tool`` link is welded 1 m along link 2)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.link_placement("tool")[:3, 3].round(6).tolist()
            [1.0, 0.0, 0.0]
        """
        if not self.model.existFrame(link, pin.FrameType.BODY):
            raise DynamicsError(f"{link!r} is not a link of the model")
        frame = self.model.frames[self.model.getFrameId(link, pin.FrameType.BODY)]
        return np.array(frame.placement.homogeneous)

    def body_inertial_parameters(self) -> np.ndarray:
        """(body_count, 10) inertial parameters of the moving bodies (:meth:`body_links` order).

        Each row is one body about the origin of its joint frame, in its axes, in Pinocchio's
        ``Inertia.toDynamicParameters`` order ``(m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz,
        Izz)`` (kg, kg·m, kg·m²), with ``I`` about the joint-frame origin. Attached payloads
        (:meth:`set_payloads`) are included; armature is not (see :attr:`armature`).

        Example (2R: link 2 is 1 kg at 1 m along x, so ``m·cx = 1`` and ``Iyy = Izz = m·1²``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.body_inertial_parameters()[1].round(6).tolist()
            [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]
        """
        return np.array([self.model.inertias[joint_id].toDynamicParameters()
                         for joint_id in range(1, self.model.njoints)]).reshape(-1, 10)

    @property
    def armature(self) -> np.ndarray:
        """Rotor inertia per Pinocchio velocity coordinate (nv,), kg·m² (kg for prismatic)."""
        return np.array(self.model.armature, dtype=float)

    def joint_torque_regressor(self, q, v, a) -> np.ndarray:
        """Rigid-body regressor ``Y(q, q̇, q̈)`` (dof × 10·body_count), N·m per parameter unit.

        ``M q̈ + c + g = Y · π`` with ``π = body_inertial_parameters().reshape(-1)``: the
        rigid-body torques are linear in the bodies' inertial parameters. Friction, armature
        and tip wrenches are not in ``Y`` (each is linear in its own coefficient: columns
        ``q̇``, ``sign q̇``, ``q̈``). Inputs and rows are the independent joints, as everywhere
        here: mimic followers are folded onto their leaders (rows ``Gᵀ·Y``), continuous joints
        take angles.

        :param q: positions (rad / m); :param v: velocities; :param a: accelerations.

        Example (2R straight, joint 1 accelerating at 1 rad/s²: ``Y·π`` is the inverse
        dynamics ``[34.43, 11.81]``; the column of link 2's mass is what 1 kg at link 2's
        frame origin (the elbow, 1 m out) costs: gravity ``1·9.81`` plus ``1·1²·q̈1``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> regressor = dyn.joint_torque_regressor([0.0, 0.0], [0.0, 0.0], [1.0, 0.0])
            >>> regressor.shape
            (2, 20)
            >>> (regressor @ dyn.body_inertial_parameters().reshape(-1)).round(6).tolist()
            [34.43, 11.81]
            >>> regressor[:, 10].round(6).tolist()
            [10.81, 0.0]
        """
        q_full, v_full = self._state(q, v)
        a_full = self.layout.full_velocities(self.check_joint_vector(a, "accelerations"))
        full = np.array(pin.computeJointTorqueRegressor(self.model, self.data, q_full, v_full,
                                                        a_full))
        return full if self.layout.is_identity else self.layout.coupling.T @ full

    # ------------------------------------------------------------------ configuration
    @property
    def gravity(self) -> np.ndarray:
        """Gravity vector in the world frame (m/s²)."""
        return np.array(self.model.gravity.linear)

    def set_gravity(self, gravity) -> None:
        """Set the world-frame gravity vector (3 finite values, m/s²)."""
        vector = np.asarray(gravity, dtype=float)
        if vector.shape != (3,) or not np.isfinite(vector).all():
            raise DynamicsError(f"gravity must be 3 finite values in m/s², got {gravity!r}")
        self.model.gravity = pin.Motion(vector, np.zeros(3))
        self._pool = None
        self.revision += 1

    def velocity_index(self, joint_name: str) -> int:
        """Pinocchio velocity index of a joint of the model (mimic followers included)."""
        if not self.model.existJointName(joint_name):
            raise DynamicsError(f"unknown joint {joint_name!r}")
        return self.model.joints[self.model.getJointId(joint_name)].idx_v

    def set_friction(self, joint_name: str, viscous=None, coulomb=None) -> None:
        """Override viscous (N·m·s/rad) and/or Coulomb (N·m) friction of one joint."""
        for value in (viscous, coulomb):
            if value is not None and (not math.isfinite(value) or value < 0.0):
                raise DynamicsError(f"friction of {joint_name!r} must be finite and >= 0")
        self.friction.set(self.velocity_index(joint_name), viscous, coulomb)

    def set_armature(self, joint_name: str, armature: float) -> None:
        """Set the reflected rotor inertia (kg·m², or kg for prismatic) of one joint."""
        if not math.isfinite(armature) or armature < 0.0:
            raise DynamicsError(f"armature of {joint_name!r} must be finite and >= 0")
        self.model.armature[self.velocity_index(joint_name)] = armature
        self._pool = None
        self.revision += 1

    @property
    def torque_offsets(self) -> np.ndarray:
        """Constant torque offsets ``o`` (N·m / N), (dof,) :attr:`joint_names` order; read-only."""
        return self._torque_offsets

    def set_torque_offsets(self, offsets) -> None:
        """Set the constant torque offset ``o_j`` of every independent joint (N·m / N).

        ``o`` is the offset column of the identification model (``τ = Y·π + τ_f + o``,
        :mod:`robot_dynamics_ros.core.base_parameters`): a torque that does not depend on the
        state, which the joint needs (or its effort reading shows) on top of the rigid body and
        friction. It goes through the effort seam :meth:`efforts_of_joint_torques`, after the
        torque scales (``s ⊙ τ + o``): inverse dynamics adds it, forward dynamics takes it off
        the effort (``q̈ = M⁻¹((τ − o) / s − h − τ_f)``), single and batched, with or without
        mimic joints. Being state-independent it is also part of the torque that holds the
        robot still, :meth:`holding_torques` ``= s ⊙ g(q) + o``; :meth:`gravity_torques` stays
        ``g(q)``. Mimic followers have no offset of their own: ``o_j`` acts on the independent
        joint ``j``.

        :param offsets: ``dof`` finite values in :attr:`joint_names` order; empty = all 0.
        :raises DynamicsError: another length, or a value that is not finite.

        Example (planar 2R: an offset of 0.5 N·m on joint 1 is added to every torque and
        taken off the effort before the accelerations are solved for)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.set_torque_offsets([0.5, 0.0])
            >>> dyn.inverse_dynamics([0.0, 0.0], [0.0, 0.0], [1.0, 0.0]).round(6).tolist()
            [34.93, 11.81]
            >>> dyn.holding_torques([0.0, 0.0]).round(6).tolist()
            [29.93, 9.81]
            >>> dyn.forward_dynamics([0.0, 0.0], [0.0, 0.0], [34.93, 11.81]).round(6).tolist()
            [1.0, 0.0]
        """
        values = np.array(offsets, dtype=float).reshape(-1)
        if values.size == 0:
            values = np.zeros(self.dof)
        if values.shape != (self.dof,):
            raise DynamicsError(f"torque offsets must have {self.dof} values (one per joint: "
                                f"{', '.join(self.joint_names)}), got {values.size}")
        if not np.isfinite(values).all():
            raise DynamicsError(f"torque offsets must be finite, got {values.tolist()}")
        values.setflags(write=False)
        self._torque_offsets = values
        self._has_offsets = bool(values.any())

    @property
    def torque_scales(self) -> np.ndarray:
        """Torque scales ``s`` (dimensionless, 1 = none), (dof,) :attr:`joint_names`; read-only."""
        return self._torque_scales

    def set_torque_scales(self, scales) -> None:
        """Set the torque scale ``s_j > 0`` of every independent joint (dimensionless).

        ``s = 1 + δ`` is the scale of the payload identification
        (``τ_meas = s ⊙ (τ_model + Y·π) + o``, :mod:`robot_dynamics_ros.core.identification`): a
        drive whose torque constant (or torque-sensor gain) is off by the factor ``s_j``
        reports, and needs as command, ``s_j`` times the joint torque. ``s`` multiplies the
        WHOLE joint torque the model predicts, ``M q̈ + c + g + τ_f + Jᵀ F_tip`` (payloads and
        armature are in ``M``, ``c``, ``g``; friction and the tip wrench are joint torques the
        motor supplies like the rest), and the torque offsets are added after it:
        ``effort = s ⊙ τ + o`` (:meth:`efforts_of_joint_torques`). Forward dynamics inverts
        it, ``q̈ = M⁻¹((τ − o) / s − h − τ_f − Jᵀ F)``; :meth:`holding_torques` is
        ``s ⊙ g(q) + o``; :meth:`gravity_torques`, :meth:`coriolis_torques`,
        :meth:`mass_matrix` and :meth:`friction_torques` stay the rigid body's terms.

        :param scales: ``dof`` finite values > 0 in :attr:`joint_names` order; empty = all 1.
        :raises DynamicsError: another length, or a value that is not finite or not > 0.

        Example (planar 2R: joint 1's drive needs 10 % more effort than the joint torque)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.set_torque_scales([1.1, 1.0])
            >>> dyn.inverse_dynamics([0.0, 0.0], [0.0, 0.0], [1.0, 0.0]).round(6).tolist()
            [37.873, 11.81]
            >>> dyn.forward_dynamics([0.0, 0.0], [0.0, 0.0], [37.873, 11.81]).round(6).tolist()
            [1.0, 0.0]
        """
        values = np.array(scales, dtype=float).reshape(-1)
        if values.size == 0:
            values = np.ones(self.dof)
        if values.shape != (self.dof,):
            raise DynamicsError(f"torque scales must have {self.dof} values (one per joint: "
                                f"{', '.join(self.joint_names)}), got {values.size}")
        if not np.isfinite(values).all():
            raise DynamicsError(f"torque scales must be finite, got {values.tolist()}")
        if (values <= 0.0).any():
            raise DynamicsError(f"torque scales must be > 0, got {values.tolist()}")
        values.setflags(write=False)
        self._torque_scales = values
        self._has_scales = bool((values != 1.0).any())

    def efforts_of_joint_torques(self, torques: np.ndarray) -> np.ndarray:
        """The drive efforts ``s ⊙ τ + o`` (N·m / N) of joint torques ``τ``: THE effort seam.

        ``τ`` is what the rigid body, friction and tip wrench need (``M q̈ + h + τ_f + Jᵀ F``,
        folded onto the independent joints), (dof,) or (N, dof) in :attr:`joint_names` order;
        ``s`` = :attr:`torque_scales`, ``o`` = :attr:`torque_offsets`. Every model torque
        leaves through here (inverse dynamics single and batched, :meth:`holding_torques`,
        the moving base), and :meth:`joint_torques_of_efforts` is its inverse for forward
        dynamics. With ``s = 1`` and ``o = 0`` it returns ``torques`` itself (bitwise).
        """
        if self._has_scales:
            torques = torques * self._torque_scales
        if self._has_offsets:
            torques = torques + self._torque_offsets
        return torques

    def joint_torques_of_efforts(self, efforts: np.ndarray) -> np.ndarray:
        """The joint torques ``(τ − o) / s`` (N·m / N) behind drive efforts ``τ``.

        The inverse of :meth:`efforts_of_joint_torques` (same shapes), used by forward
        dynamics before the accelerations are solved for. ``efforts`` itself when ``s = 1``
        and ``o = 0``.
        """
        if self._has_offsets:
            efforts = efforts - self._torque_offsets
        if self._has_scales:
            efforts = efforts / self._torque_scales
        return efforts

    def set_payload(self, payload: Payload | None, scale: float = 1.0) -> None:
        """Attach ``payload`` (``scale`` ∈ [0, 1] of its mass and inertia) or remove it (None).

        :raises PayloadError: invalid payload; :raises DynamicsError: unknown frame.
        """
        self.set_payloads(() if payload is None else ((payload, scale),))

    def set_payloads(self, weighted_payloads) -> None:
        """Attach several payloads, each scaled by a weight ∈ [0, 1]; replaces earlier ones.

        Blending ``((old, 1 − α), (new, α))`` for α from 0 to 1 ramps one payload into another
        without a step in the torques (inertia is linear in mass and mass-weighted terms).

        :raises PayloadError: invalid payload or weight; :raises DynamicsError: unknown frame.
        """
        weighted_payloads = tuple(weighted_payloads)
        for payload, weight in weighted_payloads:
            payload.validate()
            if not self.has_frame(payload.frame):
                raise DynamicsError(f"payload frame {payload.frame!r} is not a frame of the model")
            if not 0.0 <= weight <= 1.0:
                raise PayloadError(f"payload weight must be in [0, 1], got {weight}")
        for joint_id, inertia in enumerate(self._base_inertias):
            self.model.inertias[joint_id] = inertia
        for payload, weight in weighted_payloads:
            if payload.mass <= 0.0 or weight <= 0.0:
                continue
            frame = self.model.frames[self.model.getFrameId(payload.frame)]
            body = pin.Inertia(
                weight * payload.mass,
                np.asarray(payload.com, dtype=float),
                weight * payload.inertia_about_com(),
            )
            self.model.inertias[frame.parentJoint] = (
                self.model.inertias[frame.parentJoint] + frame.placement.act(body)
            )
        self.payloads = weighted_payloads
        self._pool = None
        self.revision += 1

    # ------------------------------------------------------------------ conversions
    def check_joint_vector(self, values, label: str = "values") -> np.ndarray:
        """``values`` as a float array of shape ``(dof,)`` (one entry per joint of joint_names).

        :param label: what the values are, for the error message (e.g. ``"positions"``).
        :raises DynamicsError: any other shape. Finiteness is not checked here.

        >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
        >>> dyn.check_joint_vector([0, 1], "positions")
        array([0., 1.])
        >>> try:
        ...     dyn.check_joint_vector([0, 1, 2], "positions")
        ... except DynamicsError as error:
        ...     print(error)
        positions must have 2 values, got shape (3,)
        """
        array = np.asarray(values, dtype=float)
        if array.shape != (self.dof,):
            raise DynamicsError(f"{label} must have {self.dof} values, got shape {array.shape}")
        return array

    def _state(self, q, v=None):
        layout = self.layout
        q_full = layout.configuration(self.check_joint_vector(q, "positions"))
        if v is None:
            return q_full, None
        return q_full, layout.full_velocities(self.check_joint_vector(v, "velocities"))

    def _extra_torques(self, q_full: np.ndarray | None, v_full: np.ndarray,
                       tip_wrench: TipWrench | None = None) -> np.ndarray | None:
        """Every joint torque beyond the rigid-body terms, in Pinocchio velocity coordinates.

        ``τ_extra = τ_f(q̇) + J(q)ᵀ F_tip`` (N·m / N): the torque the motors supply on top of
        ``M q̈ + h``. THE one place for such terms: inverse dynamics adds it, forward dynamics
        subtracts it, single and batched, with or without mimic joints (the callers fold it onto
        the independent joints with the rest of the generalised forces). Armature is not here:
        it is inertia, so it lives in ``model.armature`` where RNEA, CRBA and ABA all see it.
        Torque scales and offsets are not here either: they map the whole joint torque to the
        drive's effort, after the folding (:meth:`efforts_of_joint_torques`).

        :param q_full: Pinocchio configuration (nq,), only needed with a tip wrench.
        :param v_full: Pinocchio velocities, (nv,) for one state or (N, nv) for a batch.
        :param tip_wrench: single states only (the batch API takes none).
        :return: (nv,) or (N, nv) torques, or None when every term is zero (the fast paths
            then skip the addition).
        """
        extra = None if self.friction.is_zero else self.friction.torques(v_full)
        if tip_wrench is not None:
            tip = self._tip_forces(q_full, tip_wrench)
            extra = tip if extra is None else extra + tip
        return extra

    def checked_tip_wrench(self, tip_wrench: TipWrench) -> np.ndarray:
        """The wrench of ``tip_wrench`` as a (6,) array, or :class:`DynamicsError` saying why.

        :raises DynamicsError: the frame is not a model frame, or not 6 finite values.
        """
        if not self.has_frame(tip_wrench.frame):
            raise DynamicsError(
                f"tip wrench frame {tip_wrench.frame!r} is not a frame of the model"
            )
        wrench = np.asarray(tip_wrench.wrench, dtype=float)
        if wrench.shape != (6,) or not np.isfinite(wrench).all():
            raise DynamicsError("tip wrench must be 6 finite values [fx fy fz tx ty tz]")
        return wrench

    def _tip_forces(self, q_full: np.ndarray, tip_wrench: TipWrench) -> np.ndarray:
        wrench = self.checked_tip_wrench(tip_wrench)
        jacobian = pin.computeFrameJacobian(
            self.model, self.data, q_full, self.model.getFrameId(tip_wrench.frame), pin.LOCAL
        )
        return jacobian.T @ wrench

    # ------------------------------------------------------------------ dynamics terms
    def gravity_torques(self, q) -> np.ndarray:
        """Gravity torques ``g(q)`` (N·m / N): the torques that hold the robot still at ``q``.

        :param q: positions (rad / m), :attr:`joint_names` order.
        :return: ``g(q)``, same order.

        Example (planar 2R, arm horizontal: ``g = [(m1 + m2) L1 g + m2 g L2, m2 g L2]``; then
        link 2 pointing straight up, so it loads neither joint)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.gravity_torques([0.0, 0.0]).round(6).tolist()
            [29.43, 9.81]
            >>> dyn.gravity_torques([0.0, np.pi / 2]).round(6).tolist()
            [19.62, 0.0]
        """
        if self._plain_coordinates:  # q is Pinocchio's q: no mapping, one copy of data.g
            q = np.asarray(q, dtype=float)
            if q.shape != (self.dof,):
                raise DynamicsError(f"positions must have {self.dof} values, got shape {q.shape}")
            return pin.computeGeneralizedGravity(self.model, self.data, q).copy()
        q_full = self.layout.configuration(self.check_joint_vector(q, "positions"))
        gravity_full = pin.computeGeneralizedGravity(self.model, self.data, q_full)
        gravity = self.layout.project_forces(gravity_full)
        # data.g itself (no coupling) must not leave; a folded one is a new array already
        return gravity.copy() if gravity is gravity_full else gravity

    def holding_torques(self, q) -> np.ndarray:
        """Efforts (N·m / N) the model predicts hold the robot still at ``q``: ``s ⊙ g(q) + o``.

        That is :meth:`inverse_dynamics` at ``q̇ = q̈ = 0`` without a tip wrench (friction is 0
        at rest, ``sign(0) = 0``), and what the node publishes on ``~/gravity``. The torque
        scales ``s`` and offsets ``o`` (:meth:`set_torque_scales`,
        :meth:`set_torque_offsets`) are in it because the identification model predicts
        ``s ⊙ g(q) + o`` for a robot at rest. Without them it is :meth:`gravity_torques`
        itself (the same array values).

        Example (planar 2R straight, 0.5 N·m offset on joint 2)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.set_torque_offsets([0.0, 0.5])
            >>> dyn.holding_torques([0.0, 0.0]).round(6).tolist()
            [29.43, 10.31]
        """
        gravity = self.gravity_torques(q)
        if self._has_scales or self._has_offsets:  # the 1 kHz path: no call without them
            return self.efforts_of_joint_torques(gravity)
        return gravity

    def holding_torque_list(self, q: np.ndarray) -> list[float]:
        """:meth:`holding_torques` as a list of Python floats, for the 1 kHz torque path.

        :param q: a float64 vector of :attr:`dof` positions (rad / m), :attr:`joint_names`
            order; not checked (the caller's own, e.g. the merged state's positions).

        With Pinocchio's own coordinates and no torque scales or offsets this is one
        Pinocchio call and one ``tolist``: the floats are the copy of ``data.g``, so neither
        ``asarray`` nor ``copy`` runs (about 13 µs of a 1 kHz callback's CPU cold, issue 12).
        Otherwise it is ``holding_torques(q).tolist()``. The values are those of
        :meth:`holding_torques`, bit for bit.

        Example (planar 2R straight)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> [round(value, 6) for value in dyn.holding_torque_list(np.zeros(2))]
            [29.43, 9.81]
        """
        if self._plain_coordinates and not (self._has_scales or self._has_offsets):
            return pin.computeGeneralizedGravity(self.model, self.data, q).tolist()
        return self.holding_torques(q).tolist()

    def coriolis_torques(self, q, v) -> np.ndarray:
        """Coriolis and centrifugal torques ``c(q, q̇) = C(q, q̇) q̇`` (N·m / N).

        Example (planar 2R at ``θ2 = 90°``, ``θ̇ = [1, 1]`` rad/s: the notes'
        ``c = [−m2 L1 L2 sin θ2 (2 θ̇1 θ̇2 + θ̇2²), m2 L1 L2 θ̇1² sin θ2] = [−3, 1]``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.coriolis_torques([0.0, np.pi / 2], [1.0, 1.0]).round(6).tolist()
            [-3.0, 1.0]
        """
        q_full, v_full = self._state(q, v)
        bias_full = np.array(pin.nonLinearEffects(self.model, self.data, q_full, v_full))
        bias_full -= pin.computeGeneralizedGravity(self.model, self.data, q_full)
        return np.array(self.layout.project_forces(bias_full))

    def bias_torques(self, q, v) -> np.ndarray:
        """Bias ``h(q, q̇) = c(q, q̇) + g(q)`` (N·m / N), friction not included.

        Example (the Coriolis example's state: ``c = [−3, 1]`` plus ``g = [19.62, 0]``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.bias_torques([0.0, np.pi / 2], [1.0, 1.0]).round(6).tolist()
            [16.62, 1.0]
        """
        q_full, v_full = self._state(q, v)
        bias_full = pin.nonLinearEffects(self.model, self.data, q_full, v_full)
        return np.array(self.layout.project_forces(bias_full))

    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space mass matrix ``M(q)`` (dof × dof, kg·m² / kg), symmetric positive definite.

        Pinocchio's CRBA fills only the upper triangle; the lower one is mirrored here.

        Example (planar 2R: ``M11 = m1 L1² + m2 (L1² + 2 L1 L2 cos θ2 + L2²)``,
        ``M12 = m2 (L1 L2 cos θ2 + L2²)``, ``M22 = m2 L2²``; straight, then bent 90°)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.mass_matrix([0.0, 0.0]).round(6).tolist()
            [[5.0, 2.0], [2.0, 1.0]]
            >>> dyn.mass_matrix([0.0, np.pi / 2]).round(6).tolist()
            [[3.0, 1.0], [1.0, 1.0]]
        """
        q_full, _ = self._state(q)
        return self._mass_matrix_full_to_independent(q_full)

    def _mass_matrix_full_to_independent(self, q_full: np.ndarray) -> np.ndarray:
        upper = pin.crba(self.model, self.data, q_full)
        mass = np.triu(upper) + np.triu(upper, 1).T
        if self.layout.is_identity:
            return mass
        coupling = self.layout.coupling
        return coupling.T @ mass @ coupling

    def friction_torques(self, v) -> np.ndarray:
        """Joint friction ``τ_f(q̇)`` (N·m / N), see :mod:`robot_dynamics_ros.core.friction`.

        Example (``b = 0.5`` N·m·s/rad and ``f_c = 2`` N·m on joint 1 only)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.set_friction("joint1", viscous=0.5, coulomb=2.0)
            >>> dyn.friction_torques([-0.1, 0.3]).round(6).tolist()
            [-2.05, 0.0]
        """
        v_full = self.layout.full_velocities(self.check_joint_vector(v, "velocities"))
        return np.array(self.layout.project_forces(self.friction.torques(v_full)))

    def kinetic_energy(self, q, v) -> float:
        """Kinetic energy ``½ q̇ᵀ M q̇`` (J): links plus rotors (``½ armature·q̇²``, as in M).

        Example (planar 2R straight, joint 1 at 1 rad/s: ``½ · M11 · 1² = ½ · 5``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> round(dyn.kinetic_energy([0.0, 0.0], [1.0, 0.0]), 6)
            2.5
        """
        q_full, v_full = self._state(q, v)
        return float(pin.computeKineticEnergy(self.model, self.data, q_full, v_full))

    def potential_energy(self, q) -> float:
        """Gravitational potential energy ``−Σ m_i g·c_i`` (J) of the links at ``q``.

        ``c_i`` are the link centres of mass in the world frame (payloads included), so the
        value is relative to masses at the world origin: only differences are meaningful.

        Example (planar 2R pointing straight up: masses at 1 m and 2 m, ``9.81 · (1 + 2)``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> round(dyn.potential_energy([np.pi / 2, 0.0]), 6)
            29.43
        """
        q_full, _ = self._state(q)
        return float(pin.computePotentialEnergy(self.model, self.data, q_full))

    def inverse_dynamics(self, q, v, a, tip_wrench: TipWrench | None = None) -> np.ndarray:
        """Joint efforts ``τ = s ⊙ (M q̈ + c + g + τ_f + Jᵀ F_tip) + o`` (N·m / N) by RNEA.

        :param q: positions (rad / m); :param v: velocities; :param a: accelerations.
        :param tip_wrench: optional wrench the robot applies to the environment.

        Example (planar 2R straight: accelerating joint 1 at 1 rad/s² costs the first column of
        ``M`` on top of gravity; pressing 10 N down on a surface at the 2 m tip takes
        ``Jᵀ F = [−20, −10]`` N·m, which the weight of the arm partly supplies)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.inverse_dynamics([0.0, 0.0], [0.0, 0.0], [1.0, 0.0]).round(6).tolist()
            [34.43, 11.81]
            >>> press = TipWrench("tool", (0.0, 0.0, -10.0, 0.0, 0.0, 0.0))
            >>> dyn.inverse_dynamics([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], press).round(6).tolist()
            [9.43, -0.19]
        """
        q_full, v_full = self._state(q, v)
        a_full = self.layout.full_velocities(self.check_joint_vector(a, "accelerations"))
        tau_full = np.array(pin.rnea(self.model, self.data, q_full, v_full, a_full))
        extra = self._extra_torques(q_full, v_full, tip_wrench)
        if extra is not None:
            tau_full += extra
        return self.efforts_of_joint_torques(np.array(self.layout.project_forces(tau_full)))

    def forward_dynamics(self, q, v, tau, tip_wrench: TipWrench | None = None) -> np.ndarray:
        """Joint accelerations ``q̈ = M⁻¹((τ − o) / s − h − τ_f − Jᵀ F_tip)`` (rad/s² / m/s²).

        Articulated-body algorithm (ABA) for models without mimic joints.

        :param q: positions (rad / m); :param v: velocities; :param tau: applied efforts.
        :param tip_wrench: optional wrench the robot applies to the environment.
        :raises DynamicsError: when the mass matrix is singular (e.g. a massless chain).

        Example (planar 2R released from straight and still: ``q̈ = −M⁻¹ g`` with
        ``M⁻¹ = [[1, −2], [−2, 5]]``; the torques of the inverse-dynamics example give back
        ``q̈ = [1, 0]``)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> dyn.forward_dynamics([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]).round(6).tolist()
            [-9.81, 9.81]
            >>> dyn.forward_dynamics([0.0, 0.0], [0.0, 0.0], [34.43, 11.81]).round(6).tolist()
            [1.0, 0.0]
        """
        q_full, v_full = self._state(q, v)
        efforts = self.check_joint_vector(tau, "efforts")
        tau = self.joint_torques_of_efforts(efforts)
        extra = self._extra_torques(q_full, v_full, tip_wrench)
        if self.layout.is_identity:
            effective = tau if extra is None else tau - extra
            accelerations = np.array(pin.aba(self.model, self.data, q_full, v_full, effective))
            if not np.isfinite(accelerations).all():
                raise DynamicsError(self._singular_reason(q, v, efforts))
            return accelerations
        bias_full = np.array(pin.nonLinearEffects(self.model, self.data, q_full, v_full))
        if extra is not None:
            bias_full += extra
        mass = self._mass_matrix_full_to_independent(q_full)
        return self._solve_spd(mass, tau - self.layout.project_forces(bias_full), q, v, efforts)

    def _solve_spd(self, mass: np.ndarray, rhs: np.ndarray, *inputs) -> np.ndarray:
        """Solve ``mass · x = rhs`` for one (n, n) system or a stack (N, n, n).

        Cholesky proves each matrix positive definite (a tiny pivot relative to the largest
        means singular: a massless chain); the solve itself is one batched LAPACK call.
        ``inputs`` (positions, velocities, efforts) only explain a non-finite solution.
        """
        try:
            lower = np.linalg.cholesky(mass)
        except np.linalg.LinAlgError as error:
            raise DynamicsError(self._singular_reason()) from error
        diagonal = np.diagonal(lower, axis1=-2, axis2=-1)
        if (diagonal.min(axis=-1) <= 1e-9 * np.maximum(1.0, diagonal.max(axis=-1))).any():
            raise DynamicsError(self._singular_reason())
        solution = np.linalg.solve(mass, rhs[..., None])[..., 0]
        if not np.isfinite(solution).all():
            raise DynamicsError(self._singular_reason(*inputs))
        return solution

    def _singular_reason(self, positions=None, *inputs) -> str:
        """Why forward dynamics has no finite answer: the inputs, or a singular ``M(q)``.

        ``positions`` ((dof,) or (N, dof)) and ``inputs`` (velocities, efforts) are the call's.
        Non-finite inputs, or finite ones too large for float64 (e.g. q̇ = 1e308: c(q, q̇) is
        quadratic in q̇) while ``M(q)`` is positive definite at every point, are reported as
        such, not as a singular mass matrix.
        """
        if positions is not None:
            arrays = [np.asarray(array, dtype=float) for array in (positions, *inputs)]
            if not all(np.isfinite(array).all() for array in arrays):
                return "forward dynamics input is not finite (NaN or inf)"
            largest = max(float(np.abs(array).max(initial=0.0)) for array in arrays)
            try:
                for point in np.atleast_2d(arrays[0]):
                    self._solve_spd(self.mass_matrix(point), np.zeros(self.dof))
            except DynamicsError:
                pass  # M(q) singular at some point: said below
            else:
                return (
                    "forward dynamics result is not finite: an input is too large for float64 "
                    f"arithmetic (largest |value| {largest:.3g}); M(q) is positive definite"
                )
        massless = [
            self.model.names[joint_id]
            for joint_id in range(1, self.model.njoints)
            if self.model.inertias[joint_id].mass <= 0.0
        ]
        detail = f" (joints carrying no mass: {', '.join(massless)})" if massless else ""
        return "mass matrix is singular: forward dynamics is undefined" + detail

    # ------------------------------------------------------------------ batches
    def _model_pool(self, threads: int) -> pin.ModelPool:
        if self._pool is None or self._pool.size() != threads:
            self._pool = pin.ModelPool(self.model, threads)
            # Single-state calls use the pool's first Data: one Data per thread, not one more
            # (each holds 32·nv³ bytes of derivative tensors, see model_loading.MAX_JOINTS).
            self.data = self._pool.getData(0)
        return self._pool

    def forward_dynamics_batch(self, positions, velocities, efforts, threads: int = 1):
        """Forward dynamics of N states at once: (N, dof) arrays in, (N, dof) accelerations out.

        Uses Pinocchio's compiled ``abaInParallel`` (no Python loop) when the model has no mimic
        joints; with mimic joints, CRBA and the bias per point, then the reduced systems
        ``GᵀMG q̈ = (τ − o) / s − Gᵀ(h + τ_f)`` solved all at once by batched Cholesky.

        :raises DynamicsError: wrong shapes, or a singular mass matrix at any point.

        Example (the planar 2R released from rest with link 1 horizontal, link 2 straight or
        bent 90°: either way both point masses fall freely, ``θ̈1 = −g / L1``, and link 2 keeps
        its world orientation, ``θ̈2 = −θ̈1``; each row is :meth:`forward_dynamics` of that row)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> q, still = [[0.0, 0.0], [0.0, np.pi / 2]], np.zeros((2, 2))
            >>> dyn.forward_dynamics_batch(q, still, still).round(6).tolist()
            [[-9.81, 9.81], [-9.81, 9.81]]
        """
        positions, velocities, efforts = self._batch(positions, velocities, efforts)
        shape = positions.shape
        if shape[0] == 0:
            return np.zeros(shape)
        torques = self.joint_torques_of_efforts(efforts)
        if not self.layout.is_identity:
            return self._forward_dynamics_batch_coupled(positions, velocities, torques, efforts)
        extra = self._extra_torques(None, velocities)  # identity layout: v_full is velocities
        effective = torques if extra is None else torques - extra
        accelerations = pin.abaInParallel(
            threads,
            self._model_pool(threads),
            self.layout.configurations(positions),
            np.ascontiguousarray(velocities.T),
            np.ascontiguousarray(effective.T),
        ).reshape(self.model.nv, shape[0]).T
        if not np.isfinite(accelerations).all():
            raise DynamicsError(self._singular_reason(positions, velocities, efforts))
        return accelerations

    def _batch(self, *arrays) -> list[np.ndarray]:
        arrays = [np.asarray(array, dtype=float) for array in arrays]
        shape = (arrays[0].shape[0] if arrays[0].ndim else 0, self.dof)
        if arrays[0].ndim != 2 or any(array.shape != shape for array in arrays):
            raise DynamicsError(f"batch arrays must all have shape (N, {self.dof})")
        return arrays

    def _forward_dynamics_batch_coupled(self, positions, velocities, torques,
                                        efforts) -> np.ndarray:
        layout, model, data = self.layout, self.model, self.data
        count, nv = positions.shape[0], model.nv
        configurations = layout.configurations(positions)
        velocities_full = layout.full_velocities(velocities)
        mass = np.empty((count, nv, nv))
        bias = np.empty((count, nv))
        for index in range(count):  # two compiled calls per point; the algebra is batched
            q_full = configurations[:, index]
            mass[index] = pin.crba(model, data, q_full)
            bias[index] = pin.nonLinearEffects(model, data, q_full, velocities_full[index])
        mass = np.triu(mass) + np.swapaxes(np.triu(mass, 1), 1, 2)
        extra = self._extra_torques(None, velocities_full)
        if extra is not None:
            bias += extra
        coupling = layout.coupling
        rhs = torques - bias @ coupling
        return self._solve_spd(coupling.T @ mass @ coupling, rhs, positions, velocities, efforts)

    def inverse_dynamics_batch(self, positions, velocities, accelerations, threads: int = 1):
        """Inverse dynamics of N states: (N, dof) arrays in, (N, dof) torques (N·m / N) out.

        Friction, torque scales and offsets included, no tip wrench; each row is
        :meth:`inverse_dynamics` of that row.

        Example (planar 2R straight: holding still, then accelerating joint 1 at 1 rad/s²)::

            >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
            >>> q, v, a = np.zeros((2, 2)), np.zeros((2, 2)), [[0.0, 0.0], [1.0, 0.0]]
            >>> dyn.inverse_dynamics_batch(q, v, a).round(6).tolist()
            [[29.43, 9.81], [34.43, 11.81]]
        """
        positions, velocities, accelerations = self._batch(positions, velocities, accelerations)
        shape = positions.shape
        if shape[0] == 0:
            return np.zeros(shape)
        layout = self.layout
        # mimic followers: full-model RNEA, then the generalised forces folded by Gᵀ
        velocities_full = layout.full_velocities(velocities)
        accelerations_full = layout.full_velocities(accelerations)
        torques = pin.rneaInParallel(
            threads,
            self._model_pool(threads),
            layout.configurations(positions),
            np.ascontiguousarray(velocities_full.T),
            np.ascontiguousarray(accelerations_full.T),
        ).reshape(self.model.nv, shape[0]).T
        extra = self._extra_torques(None, velocities_full)
        if extra is not None:
            torques = torques + extra
        return self.efforts_of_joint_torques(
            np.array(torques if layout.is_identity else torques @ layout.coupling))


def _joint_limit_arrays(loaded: LoadedModel, joint_names) -> JointLimitArrays:
    """Read-only limit arrays of ``joint_names`` from the URDF limits (continuous: ±inf)."""
    rows = [loaded.limits.get(name, JointLimits()) for name in joint_names]
    lower, upper, velocity, effort = (
        np.array([getattr(row, field) for row in rows], dtype=float)
        for field in ("lower", "upper", "velocity", "effort"))
    continuous = [loaded.joint_types.get(name) == "continuous" for name in joint_names]
    lower[continuous], upper[continuous] = -math.inf, math.inf
    for array in (lower, upper, velocity, effort):
        array.setflags(write=False)
    return JointLimitArrays(lower, upper, velocity, effort)


def clamp_to_limits(torques: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clamp ``torques`` to ``±limits`` (N·m / N; inf = unlimited).

    :return: (clamped torques, boolean mask of saturated joints).
    """
    saturated = np.abs(torques) > limits
    if not saturated.any():
        return torques, saturated
    return np.clip(torques, -limits, limits), saturated
