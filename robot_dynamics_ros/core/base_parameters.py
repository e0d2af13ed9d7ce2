r"""The whole arm's dynamic-parameter regressor and its numerical base parameters (no ROS).

**Regressor.** Inverse dynamics with joint friction, armature and a torque offset is linear in the
parameters (Pinocchio's ``computeJointTorqueRegressor`` for the rigid bodies)::

    τ = Y(q, q̇, q̈) · π,      π = (π_1 … π_n,  φ_1 … φ_dof)

* ``π_i`` (10 values) is the rigid body carried by Pinocchio joint ``i`` (its URDF child link
  plus every link welded to it by fixed or locked joints), about the origin of the **joint
  frame**, in its axes, in Pinocchio's ``Inertia.toDynamicParameters`` order::

      (m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz)     kg, kg·m, kg·m²

  ``I`` is the inertia about the joint-frame origin, ``I = I_c + m(|c|²·1 − c·cᵀ)``.
* ``φ_j`` per independent joint ``j``: viscous friction ``b_j`` (column ``q̇_j``, N·m·s/rad),
  Coulomb friction ``f_j`` (column ``sign(q̇_j)``, or ``tanh(q̇_j/ε)`` with
  ``coulomb_velocity_scale = ε > 0``; N·m), armature ``r_j`` (column ``q̈_j``, kg·m²) and,
  optionally, a torque offset ``o_j`` (column 1, N·m). Prismatic joints: N, kg, m/s.

Mimic followers are folded onto their leaders (rows ``Gᵀ·Y``, :class:`JointLayout`); locked
joints were merged into their parent body by the loader, so they need nothing here. Continuous
joints are ordinary angles (``cos/sin`` only inside Pinocchio's q). ``Y·π_nominal`` equals
:meth:`RobotDynamics.inverse_dynamics` of the nominal model (friction included) to rounding.

**Base parameters.** Many columns of ``Y`` are zero (the mass of a link that rotates about a
vertical axis through its frame never loads a joint) or linear combinations of others, for every
state. :func:`base_parameters` stacks ``Y`` over random states (positions uniform in the limits,
continuous joints in ±π, velocities and accelerations uniform in ±``velocity_scale`` /
±``acceleration_scale``), scales the columns to unit norm and factorises it by QR with column
pivoting (Businger–Golub, Householder; numpy has no pivoted QR, so it is here, on the small
triangular factor of an unpivoted QR). The rank is the number of diagonal entries
``|R_kk| > rank_tolerance · |R_00|`` (``rank_tolerance = 1e-4``). Structural dependencies
leave ``|R_kk|/|R_00| ≈ 1e-15``; genuine base columns of random data stay above 0.1 on UR5,
Panda, xArm7 and Kinova. In between sit combinations seen only through a URDF's micrometre
offsets (xArm7 3.5e-6, Kinova 2.9e-10): numerically there, but a torque 1e-5 of the largest
is far below any sensor's noise, so they count as dependent. The first
``rank`` pivoted columns are the base columns; the others are combinations
``Y_d = Y_b · K`` with ``K = R₁₁⁻¹R₁₂`` (undone column scaling), so::

    Y = Y_b · B,     β = B · π,     B = [1  K] (columns permuted back)

``β`` are the base parameters: what torque data can ever identify. :meth:`BaseParameters.names`
writes each as the combination it stands for, e.g. ``shoulder_link.Izz + 1·shoulder_pan.armature``.

Example (the planar 2R of :func:`~robot_dynamics_ros.core.example_models.planar_2r_urdf`, with
friction on joint 1: 2 × 10 inertial + 2 × 3 joint columns, and ``Y·π`` is the inverse dynamics,
friction included; ``robot="ur5"`` gives 60 + 18 columns and rank 52 the same way)::

    >>> from robot_dynamics_ros.core.dynamics import RobotDynamics
    >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
    >>> dyn.set_friction("joint1", viscous=0.5, coulomb=2.0)
    >>> regressor = ArmRegressor(dyn)
    >>> regressor.count, regressor.names[10], regressor.names[-1]
    (26, 'link2.m', 'joint2.armature')
    >>> state = ([0.3, -0.5], [0.2, 1.0], [0.5, -1.0])
    >>> (regressor.regressor(*state) @ regressor.nominal_parameters()).round(6).tolist()
    [31.629351, 9.534067]
    >>> dyn.inverse_dynamics(*state).round(6).tolist()
    [31.629351, 9.534067]

Its 11 base parameters are the textbook ones: ``link1.Iyy + m2·L1² + joint1.armature`` (all
three only ever multiply ``q̈1``), ``link1.mcx + m2·L1``, ``link1.mcz``, ``link2.mcx``,
``link2.mcz``, ``link2.Iyy``, both joints' viscous and Coulomb friction and ``joint2.armature``.
Which column of a dependent set is the representative depends on the random states; the torques
``Y_b·β`` do not::

    >>> basis = base_parameters(regressor)
    >>> basis.rank
    11
    >>> base_values = basis.combination @ regressor.nominal_parameters()
    >>> (regressor.regressor(*state)[:, basis.base_columns] @ base_values).round(6).tolist()
    [31.629351, 9.534067]
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from robot_dynamics_ros.core.dynamics import RobotDynamics

#: Suffixes of the 10 body parameters (Pinocchio order, about the joint frame origin).
BODY_PARAMETERS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
BODY_UNITS = ("kg", "kg m", "kg m", "kg m", "kg m^2", "kg m^2", "kg m^2", "kg m^2", "kg m^2",
              "kg m^2")
#: Suffixes of the per-joint parameters, in column order (offset only when fitted).
JOINT_PARAMETERS = ("viscous", "coulomb", "armature", "offset")
JOINT_UNITS = {"viscous": "N m s/rad", "coulomb": "N m", "armature": "kg m^2", "offset": "N m"}
DEFAULT_RANK_TOLERANCE = 1e-4


class ArmRegressor:
    """Builds ``Y(q, q̇, q̈)`` (dof × P) of a robot; see the module docstring for the columns.

    :param dynamics: the robot (kinematics and gravity are used; its inertias only for
        :meth:`nominal_parameters`).
    :param fit_offsets: add a torque-offset column per joint.
    :param coulomb_velocity_scale: ε of the smoothed Coulomb column ``tanh(q̇/ε)``, rad/s;
        0 (default) is ``sign(q̇)``, the node's and the simulator's friction model.
    """

    def __init__(self, dynamics: RobotDynamics, fit_offsets: bool = False,
                 coulomb_velocity_scale: float = 0.0):
        if not math.isfinite(coulomb_velocity_scale) or coulomb_velocity_scale < 0.0:
            raise ValueError("coulomb_velocity_scale must be finite and >= 0")
        self.dynamics = dynamics
        self.fit_offsets = bool(fit_offsets)
        self.coulomb_velocity_scale = float(coulomb_velocity_scale)
        self.links = dynamics.body_links()
        self.body_count = len(self.links)
        self.dof = dynamics.dof
        self.joint_parameters = JOINT_PARAMETERS if fit_offsets else JOINT_PARAMETERS[:3]
        names = [f"{link}.{suffix}" for link in self.links for suffix in BODY_PARAMETERS]
        names += [f"{joint}.{suffix}" for joint in dynamics.joint_names
                  for suffix in self.joint_parameters]
        #: Column names, ``<link>.<m|mcx|…|Izz>`` then ``<joint>.<viscous|coulomb|…>``.
        self.names: tuple[str, ...] = tuple(names)
        self.units: tuple[str, ...] = tuple(
            [unit for _ in self.links for unit in BODY_UNITS]
            + [JOINT_UNITS[suffix] for _ in dynamics.joint_names
               for suffix in self.joint_parameters])
        self.inertial_count = 10 * self.body_count
        self.count = len(names)

    def joint_column(self, joint_index: int, suffix: str) -> int:
        """Column of parameter ``suffix`` (viscous, coulomb, armature, offset) of a joint."""
        per_joint = len(self.joint_parameters)
        return self.inertial_count + per_joint * joint_index + self.joint_parameters.index(suffix)

    def coulomb_column(self, velocities: np.ndarray) -> np.ndarray:
        """``sign(q̇)`` or ``tanh(q̇/ε)`` (dimensionless), any shape."""
        if self.coulomb_velocity_scale > 0.0:
            return np.tanh(velocities / self.coulomb_velocity_scale)
        return np.sign(velocities)

    def regressor(self, q, v, a) -> np.ndarray:
        """``Y`` (dof × P) at one state (independent joints, rad, rad/s, rad/s²)."""
        dynamics = self.dynamics
        q = dynamics.check_joint_vector(q, "positions")
        v = dynamics.check_joint_vector(v, "velocities")
        a = dynamics.check_joint_vector(a, "accelerations")
        rows = np.zeros((self.dof, self.count))
        rows[:, :self.inertial_count] = dynamics.joint_torque_regressor(q, v, a)
        per_joint = len(self.joint_parameters)
        joints = np.arange(self.dof)
        base = self.inertial_count + per_joint * joints
        rows[joints, base] = v
        rows[joints, base + 1] = self.coulomb_column(v)
        rows[joints, base + 2] = a
        if self.fit_offsets:
            rows[joints, base + 3] = 1.0
        return rows

    def stacked(self, positions, velocities, accelerations) -> np.ndarray:
        """``Y`` of N states stacked sample-major: (N·dof × P), row ``k·dof + j``."""
        positions = np.asarray(positions, dtype=float)
        velocities = np.asarray(velocities, dtype=float)
        accelerations = np.asarray(accelerations, dtype=float)
        rows = np.empty((positions.shape[0] * self.dof, self.count))
        for index in range(positions.shape[0]):
            rows[index * self.dof:(index + 1) * self.dof] = self.regressor(
                positions[index], velocities[index], accelerations[index])
        return rows

    def nominal_parameters(self) -> np.ndarray:
        """π of the model as loaded (its inertias, URDF friction, armature; offsets 0).

        With mimic followers the per-joint friction and armature are the effective values on
        the leader's coordinate (``Σ multiplier²·value`` over the leader and its followers).
        """
        dynamics = self.dynamics
        values = np.zeros(self.count)
        values[:self.inertial_count] = dynamics.body_inertial_parameters().reshape(-1)
        coupling_squared = dynamics.layout.coupling ** 2  # (nv, dof)
        viscous = coupling_squared.T @ dynamics.friction.viscous
        coulomb = np.abs(dynamics.layout.coupling).T @ dynamics.friction.coulomb
        armature = coupling_squared.T @ dynamics.armature
        for joint in range(self.dof):
            values[self.joint_column(joint, "viscous")] = viscous[joint]
            values[self.joint_column(joint, "coulomb")] = coulomb[joint]
            values[self.joint_column(joint, "armature")] = armature[joint]
        return values


def random_states(dynamics: RobotDynamics, count: int, seed: int = 0,
                  velocity_scale: float = 2.0, acceleration_scale: float = 5.0):
    """(q, q̇, q̈), each (count, dof): q uniform in the limits (±π where unlimited)."""
    rng = np.random.default_rng(seed)
    lower, upper = position_bounds(dynamics)
    q = rng.uniform(lower, upper, (count, dynamics.dof))
    v = rng.uniform(-velocity_scale, velocity_scale, (count, dynamics.dof))
    a = rng.uniform(-acceleration_scale, acceleration_scale, (count, dynamics.dof))
    return q, v, a


def position_bounds(dynamics: RobotDynamics) -> tuple[np.ndarray, np.ndarray]:
    """URDF position limits of the independent joints (rad / m); ±π where there are none."""
    limits = dynamics.joint_limits
    lower, upper = limits.position_lower, limits.position_upper
    return (np.where(np.isfinite(lower), lower, -math.pi),
            np.where(np.isfinite(upper), upper, math.pi))


def pivoted_qr(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder QR with column pivoting: ``matrix[:, pivot] = Q·R``; returns (R, pivot).

    At step k the remaining column of largest norm is swapped in (Businger & Golub 1965), so
    ``|R_00| ≥ |R_11| ≥ …`` and the leading columns are the best-conditioned independent set.
    """
    work = np.array(matrix, dtype=float)
    rows, cols = work.shape
    pivot = np.arange(cols)
    for k in range(min(rows, cols)):
        norms = np.einsum("ij,ij->j", work[k:, k:], work[k:, k:])
        best = k + int(np.argmax(norms))
        if best != k:
            work[:, [k, best]] = work[:, [best, k]]
            pivot[[k, best]] = pivot[[best, k]]
        column = work[k:, k]
        norm = np.linalg.norm(column)
        if norm == 0.0:
            continue
        reflector = column.copy()
        reflector[0] += math.copysign(norm, column[0])
        reflector /= np.linalg.norm(reflector)
        work[k:, k:] -= 2.0 * np.outer(reflector, reflector @ work[k:, k:])
        work[k + 1:, k] = 0.0
    return np.triu(work[:min(rows, cols)]), pivot


@dataclass(frozen=True)
class BaseParameters:
    """The identifiable combinations ``β = B·π`` of a regressor's parameters.

    :param full_names: names of π (the regressor's columns).
    :param base_columns: the ``rank`` columns of π kept as base columns (``Y_b = Y[:, cols]``).
    :param combination: ``B`` (rank × P): ``β = B·π`` and ``Y = Y_b·B`` for every state.
    :param rank: number of base parameters.
    :param tolerance: the rank tolerance used (relative, unit-norm columns).
    :param relative_pivots: ``|R_kk| / |R_00|`` of the pivoted QR (P' values, zero columns
        excluded), the gap at ``rank`` shows how clear the rank decision was.
    """

    full_names: tuple[str, ...]
    base_columns: np.ndarray
    combination: np.ndarray
    rank: int
    tolerance: float
    relative_pivots: np.ndarray

    def names(self, digits: int = 3, threshold: float = 1e-6) -> list[str]:
        """Each base parameter written as the combination of full parameters it stands for."""
        labels = []
        for row, column in zip(self.combination, self.base_columns, strict=True):
            terms = [self.full_names[column]]
            for other in np.flatnonzero(np.abs(row) > threshold):
                if other != column:
                    terms.append(f"{row[other]:+.{digits}g}·{self.full_names[other]}")
            labels.append(" ".join(terms))
        return labels

    def to_full(self, base_values: np.ndarray, reference: np.ndarray,
                metric: np.ndarray | None = None) -> np.ndarray:
        """Full π with ``B·π = β`` closest to ``reference`` (weighted least change).

        ``π = π_ref + D·Bᵀ(B·D·Bᵀ)⁻¹(β − B·π_ref)`` with ``D = diag(metric²)`` (default: unit
        metric): the directions the data cannot see keep their reference values.
        """
        weights = np.ones(len(self.full_names)) if metric is None else np.asarray(metric) ** 2
        scaled = self.combination * weights
        gap = np.asarray(base_values) - self.combination @ reference
        return reference + scaled.T @ np.linalg.solve(scaled @ self.combination.T, gap)


def base_parameters(regressor: ArmRegressor, samples: int | None = None, seed: int = 0,
                    rank_tolerance: float = DEFAULT_RANK_TOLERANCE) -> BaseParameters:
    """Numerical base parameters of ``regressor`` from random states (see the module doc).

    :param samples: random states (default ``max(60, 3·P/dof)``); deterministic in ``seed``.
    :param rank_tolerance: relative pivot below which a column is dependent.
    """
    count = regressor.count
    samples = samples or max(60, 3 * count // max(regressor.dof, 1) + 1)
    stacked = regressor.stacked(*random_states(regressor.dynamics, samples, seed))
    norms = np.linalg.norm(stacked, axis=0)
    nonzero = np.flatnonzero(norms > 1e-12 * max(norms.max(), 1.0))
    scaled = stacked[:, nonzero] / norms[nonzero]
    triangular = np.linalg.qr(scaled, mode="r")  # same column geometry, P' × P'
    r_matrix, pivot = pivoted_qr(triangular)
    diagonal = np.abs(np.diag(r_matrix))
    relative = diagonal / diagonal[0]
    rank = int((relative > rank_tolerance).sum())
    dependence = np.linalg.solve(r_matrix[:rank, :rank], r_matrix[:rank, rank:])
    base_local, dependent_local = pivot[:rank], pivot[rank:]
    base_columns = nonzero[base_local]
    combination = np.zeros((rank, count))
    combination[np.arange(rank), base_columns] = 1.0
    dependent_columns = nonzero[dependent_local]
    # scaled: y_d/n_d = Σ K_bd y_b/n_b  ⇒  y_d = Σ (K_bd n_d / n_b) y_b
    combination[:, dependent_columns] = (dependence * norms[dependent_columns][None, :]
                                         / norms[base_columns][:, None])
    order = np.argsort(base_columns)  # base parameters in column order: readable reports
    return BaseParameters(regressor.names, base_columns[order], combination[order], rank,
                          rank_tolerance, relative)
