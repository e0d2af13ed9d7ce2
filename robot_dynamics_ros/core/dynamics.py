"""Rigid-body dynamics of a fixed-base robot: ``τ = M(q) q̈ + c(q, q̇) + g(q) + τ_f(q̇) + Jᵀ F_tip``.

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
  its origin, ``[fx, fy, fz, τx, τy, τz]`` (N, N·m): the robot must supply ``J(q)ᵀ F_tip`` more.

Inverse dynamics is the recursive Newton–Euler algorithm; forward dynamics is the
articulated-body algorithm (never an explicit ``inv(M)``); models with mimic joints solve the
reduced system ``(GᵀMG) q̈ = Gᵀ(τ_full…)`` by Cholesky instead.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import pinocchio as pin

from robot_dynamics_ros.core.friction import JointFriction
from robot_dynamics_ros.core.joint_mapping import JointLayout
from robot_dynamics_ros.core.model_loading import LoadedModel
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


class RobotDynamics:
    """Dynamics of one loaded robot model, with gravity, payload, friction and armature.

    Not thread-safe: one instance owns one Pinocchio ``Data``. Use one instance per thread, or
    swap whole instances (the node replaces its instance atomically on a new model).

    :param loaded: the model from :func:`robot_dynamics_ros.core.model_loading.load_model`.
    :param gravity: gravity vector in the world frame, m/s².

    Example (UR5 stretched out horizontally along its base x axis; the shoulder carries the most)::

        >>> dyn = RobotDynamics(load_model(robot="ur5"))
        >>> tau_g = dyn.gravity_torques(np.array([0, -np.pi / 2, 0, 0, 0, 0]))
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
        self.effort_limits = np.array(
            [loaded.limits[name].effort if name in loaded.limits else math.inf
             for name in self.joint_names]
        )
        #: Attached payloads with their weights, see :meth:`set_payloads`.
        self.payloads: tuple[tuple[Payload, float], ...] = ()
        self._pool: pin.ModelPool | None = None
        self.set_gravity(gravity)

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
            if not payload.frame or not self.model.existFrame(payload.frame):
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

    def frame_names(self) -> list[str]:
        """Names of all model frames (links, joints, fixed frames) usable for wrenches/payloads."""
        return [frame.name for frame in self.model.frames]

    # ------------------------------------------------------------------ conversions
    def _check(self, vector, label: str) -> np.ndarray:
        array = np.asarray(vector, dtype=float)
        if array.shape != (self.dof,):
            raise DynamicsError(f"{label} must have {self.dof} values, got shape {array.shape}")
        return array

    def _state(self, q, v=None):
        layout = self.layout
        q_full = layout.configuration(self._check(q, "positions"))
        if v is None:
            return q_full, None
        return q_full, layout.full_velocities(self._check(v, "velocities"))

    def _tip_forces(self, q_full: np.ndarray, tip_wrench: TipWrench) -> np.ndarray:
        if not self.model.existFrame(tip_wrench.frame):
            raise DynamicsError(
                f"tip wrench frame {tip_wrench.frame!r} is not a frame of the model"
            )
        wrench = np.asarray(tip_wrench.wrench, dtype=float)
        if wrench.shape != (6,) or not np.isfinite(wrench).all():
            raise DynamicsError("tip wrench must be 6 finite values [fx fy fz tx ty tz]")
        jacobian = pin.computeFrameJacobian(
            self.model, self.data, q_full, self.model.getFrameId(tip_wrench.frame), pin.LOCAL
        )
        return jacobian.T @ wrench

    # ------------------------------------------------------------------ dynamics terms
    def gravity_torques(self, q) -> np.ndarray:
        """Gravity torques ``g(q)`` (N·m / N): the torques that hold the robot still at ``q``.

        Example: a point mass m at distance L on a horizontal revolute arm gives ``m·9.81·L``.
        """
        if self._plain_coordinates:  # q is Pinocchio's q: no mapping, one copy of data.g
            q = np.asarray(q, dtype=float)
            if q.shape != (self.dof,):
                raise DynamicsError(f"positions must have {self.dof} values, got shape {q.shape}")
            return pin.computeGeneralizedGravity(self.model, self.data, q).copy()
        q_full, _ = self._state(q)
        gravity_full = pin.computeGeneralizedGravity(self.model, self.data, q_full)
        return np.array(self.layout.project_forces(gravity_full))

    def coriolis_torques(self, q, v) -> np.ndarray:
        """Coriolis and centrifugal torques ``c(q, q̇) = C(q, q̇) q̇`` (N·m / N)."""
        q_full, v_full = self._state(q, v)
        bias_full = np.array(pin.nonLinearEffects(self.model, self.data, q_full, v_full))
        bias_full -= pin.computeGeneralizedGravity(self.model, self.data, q_full)
        return np.array(self.layout.project_forces(bias_full))

    def bias_torques(self, q, v) -> np.ndarray:
        """Bias ``h(q, q̇) = c(q, q̇) + g(q)`` (N·m / N), friction not included."""
        q_full, v_full = self._state(q, v)
        bias_full = pin.nonLinearEffects(self.model, self.data, q_full, v_full)
        return np.array(self.layout.project_forces(bias_full))

    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space mass matrix ``M(q)`` (dof × dof, kg·m² / kg), symmetric positive definite.

        Pinocchio's CRBA fills only the upper triangle; the lower one is mirrored here.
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
        """Joint friction ``τ_f(q̇)`` (N·m / N), see :mod:`robot_dynamics_ros.core.friction`."""
        v_full = self.layout.full_velocities(self._check(v, "velocities"))
        return np.array(self.layout.project_forces(self.friction.torques(v_full)))

    def kinetic_energy(self, q, v) -> float:
        """Kinetic energy ``½ q̇ᵀ M q̇`` (J): links plus rotors (``½ armature·q̇²``, as in M)."""
        q_full, v_full = self._state(q, v)
        return float(pin.computeKineticEnergy(self.model, self.data, q_full, v_full))

    def inverse_dynamics(self, q, v, a, tip_wrench: TipWrench | None = None) -> np.ndarray:
        """Joint torques ``τ = M q̈ + c + g + τ_f + Jᵀ F_tip`` (N·m / N) by recursive Newton–Euler.

        :param q: positions (rad / m); :param v: velocities; :param a: accelerations.
        :param tip_wrench: optional wrench the robot applies to the environment.
        """
        q_full, v_full = self._state(q, v)
        a_full = self.layout.full_velocities(self._check(a, "accelerations"))
        tau_full = np.array(pin.rnea(self.model, self.data, q_full, v_full, a_full))
        if not self.friction.is_zero:
            tau_full += self.friction.torques(v_full)
        if tip_wrench is not None:
            tau_full += self._tip_forces(q_full, tip_wrench)
        return np.array(self.layout.project_forces(tau_full))

    def forward_dynamics(self, q, v, tau, tip_wrench: TipWrench | None = None) -> np.ndarray:
        """Joint accelerations ``q̈ = M⁻¹(τ − h − τ_f − Jᵀ F_tip)`` (rad/s² / m/s²).

        Articulated-body algorithm (ABA) for models without mimic joints.

        :raises DynamicsError: when the mass matrix is singular (e.g. a massless chain).
        """
        q_full, v_full = self._state(q, v)
        tau = self._check(tau, "efforts")
        if self.layout.is_identity:
            effective = tau - self.friction.torques(v_full) if not self.friction.is_zero else tau
            if tip_wrench is not None:
                effective = effective - self._tip_forces(q_full, tip_wrench)
            accelerations = np.array(pin.aba(self.model, self.data, q_full, v_full, effective))
            if not np.isfinite(accelerations).all():
                raise DynamicsError(self._singular_reason(q, v, tau))
            return accelerations
        bias_full = np.array(pin.nonLinearEffects(self.model, self.data, q_full, v_full))
        bias_full += self.friction.torques(v_full)
        if tip_wrench is not None:
            bias_full += self._tip_forces(q_full, tip_wrench)
        mass = self._mass_matrix_full_to_independent(q_full)
        return self._solve_spd(mass, tau - self.layout.project_forces(bias_full), q, v, tau)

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
        ``GᵀMG q̈ = τ − Gᵀ(h + τ_f)`` solved all at once by batched Cholesky.

        :raises DynamicsError: wrong shapes, or a singular mass matrix at any point.
        """
        positions, velocities, efforts = self._batch(positions, velocities, efforts)
        shape = positions.shape
        if shape[0] == 0:
            return np.zeros(shape)
        if not self.layout.is_identity:
            return self._forward_dynamics_batch_coupled(positions, velocities, efforts)
        effective = efforts - self.friction.torques(velocities) if not self.friction.is_zero \
            else efforts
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

    def _forward_dynamics_batch_coupled(self, positions, velocities, efforts) -> np.ndarray:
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
        coupling = layout.coupling
        rhs = efforts - (bias + self.friction.torques(velocities_full)) @ coupling
        return self._solve_spd(coupling.T @ mass @ coupling, rhs, positions, velocities, efforts)

    def inverse_dynamics_batch(self, positions, velocities, accelerations, threads: int = 1):
        """Inverse dynamics of N states: (N, dof) arrays in, (N, dof) torques (N·m / N) out."""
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
        if not self.friction.is_zero:
            torques = torques + self.friction.torques(velocities_full)
        return np.array(torques if layout.is_identity else torques @ layout.coupling)


def clamp_to_limits(torques: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clamp ``torques`` to ``±limits`` (N·m / N; inf = unlimited).

    :return: (clamped torques, boolean mask of saturated joints).
    """
    saturated = np.abs(torques) > limits
    if not saturated.any():
        return torques, saturated
    return np.clip(torques, -limits, limits), saturated
