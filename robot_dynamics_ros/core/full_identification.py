r"""Identify a whole arm from one recording: base parameters, friction, a physical model (no ROS).

Pipeline of :func:`identify_arm`, on a :class:`~robot_dynamics_ros.core.recording.JointRecording`
(positions, velocities, measured efforts in the model's joint order):

1. **Samples.** ``q̈`` from the velocities (central differences + centred moving average,
   :func:`~robot_dynamics_ros.core.identification.estimate_accelerations`). Samples within
   ``reversal_guard`` samples of a velocity sign change of any joint (or of a time step longer
   than 1.5 × the median: a dropped message) are dropped: at a reversal Coulomb
   friction flips, the true ``q̈`` jumps by ``2·f_c/M`` and the smoothed estimate, which
   straddles the jump, is wrong by up to half of it (measured on the UR5 under a tracking
   controller: torque errors of 1–2 N·m at reversals, 0.03 N·m elsewhere). The last
   ``validation_fraction`` of the recording (by time) is held out: never fitted, only predicted.
2. **Regressor.** ``τ = Y_b(q, q̇, q̈)·β`` with the numerical base parameters ``β = B·π`` of
   :mod:`robot_dynamics_ros.core.base_parameters` (rigid bodies, viscous and Coulomb friction,
   armature, optional torque offsets).
3. **Identifiability.** The fit rows' base regressor, columns scaled to unit norm, must have
   every singular value above ``rcond`` times the largest; otherwise the recording is refused
   (:attr:`ArmIdentification.problems`) and the report names the base parameters that dominate
   the weak directions (:attr:`ArmIdentification.weak_directions`). Fewer fit rows than
   ``3·rank`` are refused too.
4. **Weighted least squares.** Ordinary least squares first (fit samples with a residual
   beyond 5 robust standard deviations on any joint are dropped as outliers and the fit
   repeated, :attr:`ArmIdentification.samples_outliers`); its residuals give a noise
   estimate per joint, ``σ_j² = Σ_k r_kj² / (N − rank/dof)``; then rows are weighted by
   ``1/σ_j`` and solved again: ``β̂``, covariance ``C = (Y_bᵀ·W·Y_b)⁻¹`` with
   ``W = diag(1/σ_j²)``, standard deviation ``sqrt(C_kk)`` per base parameter.
5. **Physical consistency.** The unconstrained ``β̂`` may belong to no real robot (negative
   masses, an inertia that breaks the triangle inequality), and it says nothing about the
   directions the data cannot see. The calibrated model is therefore fitted over physically
   parametrised bodies: each Pinocchio body is its main URDF link — whose 10 parameters are the
   log-Cholesky map of θ (:mod:`robot_dynamics_ros.core.physical_parameters`) — plus the links
   welded to it, kept nominal. Viscous, Coulomb friction and armature are kept ``≥ 0`` (what the
   node accepts) by an active set: a coefficient that comes out negative is fixed at 0 and the
   fit repeated. The cost is the data's own quadratic form plus a weak prior towards the
   nominal model::

       (B·π(x) − β̂)ᵀ·C⁻¹·(B·π(x) − β̂)  +  Σ_k ((x_k − x_k,nominal) / s_k)²

   with prior widths ``s = prior_scale × (1 for α and d (log mass, log size), 0.1 m for s and t
   (shape, centre of mass), 10 N·m·s/rad, 10 N·m, 1 kg·m², 10 N·m for viscous, Coulomb,
   armature, offset)``. The data term weighs ``~N/σ²`` per identified direction, so the prior
   only decides what the data cannot (which combination of an Izz and an armature, the mass
   of a link turning about a vertical axis through its centre of mass, say). It is weak: such
   unidentifiable values are where the iterations stopped, near but not at nominal; they
   change no torque. Tighter widths pin them closer but slow the iterations down 3–5 times.
   Minimised by Levenberg–Marquardt in numpy (Marquardt's diagonal scaling), starting from the
   least-change model that reproduces ``β̂`` with each main link projected onto the physical
   set. The physical solution's excess cost over ``β̂``
   (:attr:`ArmIdentification.consistency_cost`, a χ² in units of the noise) says how far the
   constraint had to pull.
6. **Validation.** RMS per joint of measured − predicted torque on the held-out segment, for the
   nominal and the calibrated model.

Units: SI throughout (N·m, kg, m, kg·m², rad/s); prismatic joints N, m/s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from robot_dynamics_ros.core.base_parameters import (
    ArmRegressor,
    BaseParameters,
    base_parameters,
)
from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics
from robot_dynamics_ros.core.identification import estimate_accelerations
from robot_dynamics_ros.core.physical_parameters import (
    inertia_about_com,
    log_cholesky_from_parameters,
    log_cholesky_jacobian,
    parameters_from_inertia_about_com,
    parameters_from_log_cholesky,
    parameters_from_pseudo_inertia,
    physical_violations,
    pseudo_inertia,
    transformed_parameters,
)
from robot_dynamics_ros.core.recording import JointRecording
from robot_dynamics_ros.core.urdf_writer import calibrated_urdf, link_inertial

_NONNEGATIVE = ("viscous", "coulomb", "armature")
_PRIOR_WIDTH = {"viscous": 10.0, "coulomb": 10.0, "armature": 1.0, "offset": 10.0}
_LOG_CHOLESKY_WIDTH = np.array([1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])


@dataclass(frozen=True)
class ArmIdentificationOptions:
    """Options of :func:`identify_arm`.

    :param fit_offsets: fit a torque offset per joint (N·m).
    :param coulomb_velocity_scale: ε of a smoothed Coulomb column ``tanh(q̇/ε)``, rad/s
        (0 = ``sign(q̇)``, the node's friction model).
    :param validation_fraction: last fraction of the recording (by time) held out, in [0, 0.9].
    :param acceleration_window: moving-average samples of the ``q̈`` estimate.
    :param rcond: smallest relative singular value (unit-norm base columns) accepted.
    :param prior_scale: multiplies every prior width (larger = weaker pull to nominal).
    :param physical: fit a physically consistent model (False: the calibrated model is the
        nominal one moved by the least change that reproduces ``β̂``; may be unphysical).
    :param seed: seed of the random states of the base-parameter reduction.
    :param reversal_guard: samples dropped on each side of a velocity sign change of any
        joint (None: ``acceleration_window // 2 + 2``); see the module docstring, step 1.
    """

    fit_offsets: bool = False
    coulomb_velocity_scale: float = 0.0
    validation_fraction: float = 0.25
    acceleration_window: int = 5
    rcond: float = 1e-4
    prior_scale: float = 1.0
    physical: bool = True
    seed: int = 0
    reversal_guard: int | None = None


@dataclass
class ArmIdentification:
    """Outcome of :func:`identify_arm`. ``problems`` non-empty: nothing was identified.

    Arrays over base parameters have ``rank`` entries, over full parameters ``P``
    (:attr:`ArmRegressor.names`), over joints ``dof``.
    """

    regressor: ArmRegressor
    basis: BaseParameters
    joint_names: tuple[str, ...]
    samples_total: int
    samples_fit: int
    samples_validation: int
    condition_number: float
    relative_singular_values: np.ndarray
    samples_excluded: int = 0
    samples_outliers: int = 0
    problems: list[str] = field(default_factory=list)
    weak_directions: list[str] = field(default_factory=list)
    base_estimates: np.ndarray | None = None
    base_std: np.ndarray | None = None
    noise_std: np.ndarray | None = None
    nominal: np.ndarray | None = None
    parameters: np.ndarray | None = None
    consistency_cost: float = math.nan
    clamped_to_zero: list[str] = field(default_factory=list)
    link_problems: dict[str, list[str]] = field(default_factory=dict)
    rms_fit_nominal: np.ndarray | None = None
    rms_fit_calibrated: np.ndarray | None = None
    rms_validation_nominal: np.ndarray | None = None
    rms_validation_calibrated: np.ndarray | None = None
    validation_times: np.ndarray | None = None
    validation_measured: np.ndarray | None = None
    validation_nominal: np.ndarray | None = None
    validation_calibrated: np.ndarray | None = None
    main_links: tuple[str, ...] = ()
    main_link_parameters: np.ndarray | None = None

    @property
    def identified(self) -> bool:
        """True when a calibrated model was fitted (no refusal)."""
        return not self.problems and self.parameters is not None

    def joint_parameter(self, joint: str, suffix: str) -> float:
        """Calibrated viscous / coulomb / armature / offset of one joint."""
        index = self.regressor.joint_column(self.joint_names.index(joint), suffix)
        return float(self.parameters[index])

    def summary(self) -> dict:
        """JSON-ready dictionary of the numbers (no arrays of samples)."""
        def listed(array):
            return None if array is None else [float(x) for x in array]

        report = {
            "identified": self.identified,
            "problems": self.problems,
            "weak_directions": self.weak_directions,
            "joint_names": list(self.joint_names),
            "samples_total": self.samples_total,
            "samples_fit": self.samples_fit,
            "samples_validation": self.samples_validation,
            "samples_excluded": self.samples_excluded,
            "samples_outliers": self.samples_outliers,
            "parameter_count": self.regressor.count,
            "rank": self.basis.rank,
            "condition_number": (self.condition_number if math.isfinite(self.condition_number)
                                 else "inf"),
            "noise_std": listed(self.noise_std),
            "rms_fit_nominal": listed(self.rms_fit_nominal),
            "rms_fit_calibrated": listed(self.rms_fit_calibrated),
            "rms_validation_nominal": listed(self.rms_validation_nominal),
            "rms_validation_calibrated": listed(self.rms_validation_calibrated),
            "consistency_cost": self.consistency_cost,
            "clamped_to_zero": self.clamped_to_zero,
            "link_problems": self.link_problems,
        }
        if self.base_estimates is not None:
            report["base_parameters"] = [
                {"name": name, "value": float(value), "std": float(std)}
                for name, value, std in zip(self.basis.names(), self.base_estimates,
                                            self.base_std, strict=True)]
            report["joints"] = {
                joint: {suffix: self.joint_parameter(joint, suffix)
                        for suffix in self.regressor.joint_parameters}
                for joint in self.joint_names}
        return report


# ---------------------------------------------------------------------- model structure
class _BodyModel:
    """Each Pinocchio body = main link (fitted) + welded links (nominal), about the joint frame."""

    def __init__(self, dynamics: RobotDynamics, links: tuple[str, ...]):
        self.links = links
        self.placements = []  # joint frame <- link frame, 4×4
        self.main_nominal = []
        self.welded = []
        totals = dynamics.body_inertial_parameters()
        for body, link in enumerate(links):
            placement = dynamics.link_placement(link)
            in_link = parameters_from_inertia_about_com(
                *link_inertial(dynamics.loaded.urdf_xml, link))
            main = transformed_parameters(in_link, placement)
            self.placements.append(placement)
            self.main_nominal.append(main)
            self.welded.append(totals[body] - main)

    def start(self, body: int) -> np.ndarray:
        """θ of the nominal main link, or of a small physical body when that is not physical."""
        nominal = self.main_nominal[body]
        try:
            return log_cholesky_from_parameters(nominal)
        except ValueError:
            mass = max(float(nominal[0]), 1e-2)
            com = nominal[1:4] / nominal[0] if nominal[0] > 0.0 else np.zeros(3)
            return log_cholesky_from_parameters(
                parameters_from_inertia_about_com(mass, com, mass * 1e-4 * np.eye(3)))

    def link_frame_inertial(self, body: int, parameters: np.ndarray):
        """(mass, com, inertia about com) of the main link in its own frame."""
        in_link = transformed_parameters(parameters, np.linalg.inv(self.placements[body]))
        if in_link[0] == 0.0:  # a massless link: no centre of mass, inertia about the origin
            ixx, ixy, iyy, ixz, iyz, izz = in_link[4:]
            return 0.0, np.zeros(3), np.array([[ixx, ixy, ixz], [ixy, iyy, iyz],
                                               [ixz, iyz, izz]])
        return inertia_about_com(in_link)


# ---------------------------------------------------------------------- fitting
def _rms(residuals: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(residuals ** 2, axis=0))


def _least_squares(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Full-rank least squares by the column-scaled normal equations (see identify_arm)."""
    scale = np.linalg.norm(matrix, axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    gram = matrix.T @ matrix / np.outer(scale, scale)
    return np.linalg.solve(gram, (matrix.T @ rhs) / scale) / scale


def _weak_directions(vt: np.ndarray, relative: np.ndarray, rcond: float,
                     names: list[str], limit: int = 6) -> list[str]:
    lines = []
    for index in np.flatnonzero(relative < rcond)[:limit]:
        vector = vt[index]
        top = np.argsort(-np.abs(vector))[:3]
        terms = " ".join(f"{vector[k]:+.2f}·[{names[k]}]" for k in top)
        lines.append(f"relative singular value {relative[index]:.2e}: {terms}")
    return lines


def near_reversals(velocities: np.ndarray, guard: int) -> np.ndarray:
    """(N,) True for samples within ``guard`` samples of a sign change of any joint's q̇."""
    signs = np.sign(velocities)
    flips = np.flatnonzero((signs[1:] != signs[:-1]).any(axis=1))  # between k and k+1
    mask = np.zeros(velocities.shape[0], dtype=bool)
    if guard <= 0 or flips.size == 0:
        return mask
    marks = np.zeros(velocities.shape[0] + 1, dtype=int)
    np.add.at(marks, np.clip(flips - guard + 1, 0, None), 1)
    np.add.at(marks, np.clip(flips + guard + 1, None, velocities.shape[0]), -1)
    return np.cumsum(marks[:-1]) > 0


def near_gaps(times: np.ndarray, guard: int, factor: float = 1.5) -> np.ndarray:
    """(N,) True within ``guard`` samples of a time step longer than ``factor`` × the median.

    A dropped message leaves a gap that the ``q̈`` estimate straddles, like a reversal.
    """
    steps = np.diff(times)
    mask = np.zeros(times.size, dtype=bool)
    if steps.size == 0 or guard <= 0:
        return mask
    for gap in np.flatnonzero(steps > factor * np.median(steps)):
        mask[max(gap - guard + 1, 0):gap + guard + 1] = True
    return mask


def identify_arm(dynamics: RobotDynamics, recording: JointRecording,
                 options: ArmIdentificationOptions = ArmIdentificationOptions(),
                 basis: BaseParameters | None = None) -> ArmIdentification:
    """Identify the arm's dynamics from ``recording`` (see the module docstring).

    :param dynamics: the nominal model (its URDF friction and armature are the nominal values).
    :param basis: base parameters of the same regressor, to skip recomputing them.
    :raises DynamicsError: the recording's joints differ from the model's, or bad options.
    """
    if tuple(recording.joint_names) != tuple(dynamics.joint_names):
        raise DynamicsError("recording joints differ from the model's: "
                            f"{recording.joint_names} vs {dynamics.joint_names}")
    if not 0.0 <= options.validation_fraction <= 0.9:
        raise DynamicsError("validation_fraction must be in [0, 0.9]")
    regressor = ArmRegressor(dynamics, options.fit_offsets, options.coulomb_velocity_scale)
    basis = basis or base_parameters(regressor, seed=options.seed)
    dof = dynamics.dof
    accelerations = estimate_accelerations(recording.times, recording.velocities,
                                           options.acceleration_window)
    count_total = recording.count
    guard = (options.reversal_guard if options.reversal_guard is not None
             else max(int(options.acceleration_window), 1) // 2 + 2)
    keep = ~(near_reversals(recording.velocities, guard)
             | near_gaps(recording.times, guard))
    times = recording.times[keep]
    positions, velocities = recording.positions[keep], recording.velocities[keep]
    accelerations, efforts = accelerations[keep], recording.efforts[keep]
    count = int(keep.sum())
    split = count
    if options.validation_fraction > 0.0 and count_total > 1:
        start, end = recording.times[0], recording.times[-1]
        cut_time = start + (1.0 - options.validation_fraction) * (end - start)
        split = int(np.searchsorted(times, cut_time, side="right"))
    result = ArmIdentification(regressor, basis, tuple(dynamics.joint_names), count_total,
                               split, count - split, math.inf, np.zeros(0),
                               samples_excluded=count_total - count)
    names = basis.names(digits=2)
    if split * dof < 3 * basis.rank:
        result.problems.append(
            f"{split} fit samples x {dof} joints = {split * dof} equations for {basis.rank} "
            f"base parameters: record at least {3 * basis.rank // dof + 1} samples before the "
            "validation segment")
        return result
    stacked = regressor.stacked(positions, velocities, accelerations)
    base = stacked[:, basis.base_columns]
    fit_rows = slice(0, split * dof)
    fit_matrix, fit_efforts = base[fit_rows], efforts[:split].reshape(-1)
    # Everything below works on Gram matrices (rank × rank): a tall SVD or QR is ~100 times
    # slower under a multithreaded BLAS on a busy machine. With unit-norm columns and a
    # condition number ≤ 1/rcond = 1e4 the Gram's is ≤ 1e8, leaving ~8 correct digits.
    norms = np.linalg.norm(fit_matrix, axis=0)
    norms = np.where(norms > 0.0, norms, 1.0)
    gram = fit_matrix.T @ fit_matrix / np.outer(norms, norms)
    eigenvalues, eigenvectors = np.linalg.eigh(gram)
    singular = np.sqrt(np.clip(eigenvalues[::-1], 0.0, None))
    vt = eigenvectors[:, ::-1].T
    relative = singular / singular[0] if singular[0] > 0.0 else np.zeros_like(singular)
    result.relative_singular_values = relative
    result.condition_number = float(1.0 / relative[-1]) if relative[-1] > 0.0 else math.inf
    if relative[-1] < options.rcond:
        weak = int((relative < options.rcond).sum())
        result.weak_directions = _weak_directions(vt, relative, options.rcond, names)
        still = [name for name, moved in zip(dynamics.joint_names,
                                             np.ptp(positions[:split], axis=0) > 1e-3,
                                             strict=True) if not moved]
        hint = f"; joints that never move: {', '.join(still)}" if still else ""
        result.problems.append(
            f"the recording does not excite {weak} of the {basis.rank} base parameters "
            f"(condition number {result.condition_number:.3g} > 1/rcond = "
            f"{1.0 / options.rcond:.3g}){hint}: record an excitation trajectory "
            "(robot-dynamics excite)")
        return result

    # ordinary, then weighted least squares
    ordinary = _least_squares(fit_matrix, fit_efforts)
    residual = (fit_efforts - fit_matrix @ ordinary).reshape(split, dof)
    # Outliers (a glitch in the recording: a torque spike, a stalled drive): samples with a
    # residual beyond 5 robust standard deviations (1.4826 × median |r|) on any joint are
    # dropped and the ordinary fit repeated. Gaussian noise alone exceeds 5σ once in ~3e6.
    robust = 1.4826 * np.median(np.abs(residual), axis=0)
    inliers = ~(np.abs(residual) > 5.0 * np.maximum(robust, 1e-12)).any(axis=1)
    used = int(inliers.sum())
    if used < split and used * dof >= 3 * basis.rank:
        rows = np.repeat(inliers, dof)
        fit_matrix, fit_efforts = fit_matrix[rows], fit_efforts[rows]
        ordinary = _least_squares(fit_matrix, fit_efforts)
        residual = (fit_efforts - fit_matrix @ ordinary).reshape(used, dof)
        result.samples_outliers = split - used
    else:
        used = split
    dof_left = max(used - basis.rank / dof, 1.0)
    noise = np.sqrt((residual ** 2).sum(axis=0) / dof_left)
    noise = np.maximum(noise, 1e-9 * max(noise.max(), 1e-12))
    row_weights = np.tile(1.0 / noise, used)
    weighted = fit_matrix * row_weights[:, None]
    estimate = _least_squares(weighted, fit_efforts * row_weights)
    information = weighted.T @ weighted
    covariance = np.linalg.inv(information)
    result.noise_std = noise
    result.base_estimates = estimate
    result.base_std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))

    nominal = regressor.nominal_parameters()
    result.nominal = nominal
    bodies = _BodyModel(dynamics, regressor.links)
    result.main_links = regressor.links
    if options.physical:
        parameters, cost, clamped = _physical_fit(regressor, basis, bodies, nominal, estimate,
                                                  information, options.prior_scale)
        result.clamped_to_zero = clamped
    else:
        parameters = basis.to_full(estimate, nominal)
        cost = 0.0
    result.parameters = parameters
    gap = basis.combination @ parameters - estimate
    result.consistency_cost = float(gap @ information @ gap) if options.physical else cost
    main = np.array([parameters[10 * b:10 * b + 10] - bodies.welded[b]
                     for b in range(regressor.body_count)])
    result.main_link_parameters = main
    for link, values in zip(regressor.links, main, strict=True):
        problems = physical_violations(values, tolerance=1e-9)
        if problems:
            result.link_problems[link] = problems

    # torques: nominal and calibrated, fit and validation
    measured = efforts
    predicted_nominal = (stacked @ nominal).reshape(count, dof)
    predicted = (stacked @ parameters).reshape(count, dof)
    result.rms_fit_nominal = _rms(measured[:split] - predicted_nominal[:split])
    result.rms_fit_calibrated = _rms(measured[:split] - predicted[:split])
    if split < count:
        result.rms_validation_nominal = _rms(measured[split:] - predicted_nominal[split:])
        result.rms_validation_calibrated = _rms(measured[split:] - predicted[split:])
        result.validation_times = times[split:]
        result.validation_measured = measured[split:]
        result.validation_nominal = predicted_nominal[split:]
        result.validation_calibrated = predicted[split:]
    return result


def _physical_fit(regressor: ArmRegressor, basis: BaseParameters, bodies: _BodyModel,
                  nominal: np.ndarray, estimate: np.ndarray, information: np.ndarray,
                  prior_scale: float):
    """Levenberg–Marquardt over (θ per body, joint parameters); see the module docstring.

    :return: (full parameters π, data cost, names of coefficients clamped to 0).
    """
    body_count = regressor.body_count
    inertial = regressor.inertial_count
    # Prior centre: the nominal model. Start: the least-change model reproducing β̂, each main
    # link projected onto the physical set (pseudo-inertia eigenvalues floored), so the
    # iterations begin next to the optimum instead of at the far-off nominal.
    prior_centre = np.concatenate([np.concatenate([bodies.start(b) for b in range(body_count)]),
                                   nominal[inertial:]])
    unconstrained = basis.to_full(estimate, nominal)
    start = np.concatenate([
        np.concatenate([_projected_theta(unconstrained[10 * b:10 * b + 10] - bodies.welded[b],
                                         prior_centre[10 * b:10 * b + 10])
                        for b in range(body_count)]),
        unconstrained[inertial:]])
    per_joint = len(regressor.joint_parameters)
    suffixes = [regressor.joint_parameters[k % per_joint]
                for k in range(regressor.count - inertial)]
    widths = prior_scale * np.concatenate([np.tile(_LOG_CHOLESKY_WIDTH, body_count),
                                           [_PRIOR_WIDTH[s] for s in suffixes]])
    lower_cholesky = np.linalg.cholesky(information)  # information = L·Lᵀ
    data_map = lower_cholesky.T @ basis.combination  # whitened β residual per unit π
    data_target = lower_cholesky.T @ estimate
    welded = np.concatenate(bodies.welded)

    def full_parameters(x):
        values = np.empty(regressor.count)
        for body in range(body_count):
            values[10 * body:10 * body + 10] = parameters_from_log_cholesky(
                x[10 * body:10 * body + 10])
        values[:inertial] += welded
        values[inertial:] = x[10 * body_count:]
        return values

    def residuals(x):
        data = data_map @ full_parameters(x) - data_target
        return np.concatenate([data, (x - prior_centre) / widths])

    def jacobian(x):
        derivative = np.zeros((regressor.count, x.size))
        for body in range(body_count):
            block = slice(10 * body, 10 * body + 10)
            derivative[block, block] = log_cholesky_jacobian(x[block])
        joints = np.arange(inertial, regressor.count)
        derivative[joints, 10 * body_count + joints - inertial] = 1.0
        return np.vstack([data_map @ derivative,
                          np.diag(1.0 / widths)])

    free = np.ones(start.size, dtype=bool)
    nonnegative = np.zeros(start.size, dtype=bool)
    nonnegative[10 * body_count:] = [s in _NONNEGATIVE for s in suffixes]
    x = start.copy()
    x[nonnegative] = np.maximum(x[nonnegative], 0.0)
    for _ in range(regressor.count):  # active set: at most one pass per coefficient
        x = _levenberg_marquardt(residuals, jacobian, x, free)
        negative = nonnegative & free & (x < 0.0)
        if not negative.any():
            break
        x[negative] = 0.0
        free &= ~negative
    clamped = [regressor.names[inertial + k - 10 * body_count]
               for k in np.flatnonzero(~free)]
    values = full_parameters(x)
    gap = basis.combination @ values - estimate
    return values, float(gap @ information @ gap), clamped


def _projected_theta(parameters: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """θ of the body nearest to π among physical ones (pseudo-inertia eigenvalues floored)."""
    eigenvalues, vectors = np.linalg.eigh(pseudo_inertia(parameters))
    if not np.isfinite(eigenvalues).all() or eigenvalues[-1] <= 0.0:
        return fallback
    floored = np.maximum(eigenvalues, 1e-6 * eigenvalues[-1])
    try:
        return log_cholesky_from_parameters(
            parameters_from_pseudo_inertia(vectors @ np.diag(floored) @ vectors.T))
    except ValueError:
        return fallback


def _levenberg_marquardt(residuals, jacobian, x, free, iterations: int = 200):
    """Minimise ``|r(x)|²`` over the ``free`` entries of x (Marquardt scaling, adaptive λ).

    The residuals are whitened (noise units), so the cost is a χ²: iterations stop once one
    improves it by less than 1e-3, far below what the data can distinguish (after ~10–30
    iterations; the tail that follows creeps along flat, prior-only directions).
    """
    x = x.copy()
    r = residuals(x)
    cost = float(r @ r)
    damping = 1e-3
    for _ in range(iterations):
        jac = jacobian(x)[:, free]
        normal = jac.T @ jac
        gradient = jac.T @ r
        diagonal = np.maximum(np.diag(normal), 1e-12 * max(np.diag(normal).max(), 1e-300))
        improved = False
        for _ in range(30):
            step = np.linalg.solve(normal + damping * np.diag(diagonal), -gradient)
            candidate = x.copy()
            candidate[free] += step
            r_new = residuals(candidate)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new < cost:
                improved = True
                break
            damping *= 10.0
        if not improved:
            break
        decrease = cost - cost_new
        x, r, cost = candidate, r_new, cost_new
        damping = max(damping / 10.0, 1e-12)
        if decrease <= 1e-3:  # χ² in noise units: 1e-3 is statistically nothing

            break
    return x


# ---------------------------------------------------------------------- outputs
def calibrated_model_urdf(dynamics: RobotDynamics, result: ArmIdentification) -> str:
    """The nominal URDF with every main link's inertial and every joint's friction calibrated.

    Friction goes into ``<dynamics damping friction>`` of the independent joints (mimic
    followers get 0: the leader carries the effective value). Armature and offsets have no URDF
    element: they go into the params YAML (:func:`node_parameters`).
    """
    if not result.identified:
        raise DynamicsError("no calibrated model: " + "; ".join(result.problems))
    bodies = _BodyModel(dynamics, result.main_links)
    inertials = {}
    for body, link in enumerate(result.main_links):
        inertials[link] = bodies.link_frame_inertial(body, result.main_link_parameters[body])
    joint_dynamics = {joint: (result.joint_parameter(joint, "viscous"),
                              result.joint_parameter(joint, "coulomb"))
                      for joint in result.joint_names}
    for mimic in dynamics.loaded.mimic_joints:
        joint_dynamics[mimic.name] = (0.0, 0.0)
    return calibrated_urdf(dynamics.loaded.urdf_xml, inertials, joint_dynamics)


def node_parameters(result: ArmIdentification) -> dict[str, list[float]]:
    """Node parameters of the calibration, one value per joint in model order (SI units).

    Keys: ``friction.viscous``, ``friction.coulomb``, ``armature`` and ``torque_offsets``
    (zeros when offsets were not fitted), each a node parameter of the same name.
    """
    values = {
        "friction.viscous": [result.joint_parameter(j, "viscous") for j in result.joint_names],
        "friction.coulomb": [result.joint_parameter(j, "coulomb") for j in result.joint_names],
        "armature": [result.joint_parameter(j, "armature") for j in result.joint_names],
    }
    values["torque_offsets"] = ([result.joint_parameter(j, "offset") for j in result.joint_names]
                                if "offset" in result.regressor.joint_parameters
                                else [0.0] * len(result.joint_names))
    return values


def link_report(result: ArmIdentification, dynamics: RobotDynamics) -> list[dict]:
    """Per main link: nominal and calibrated mass (kg), com (m, link frame), principal moments."""
    bodies = _BodyModel(dynamics, result.main_links)
    rows = []
    for body, link in enumerate(result.main_links):
        nominal = bodies.link_frame_inertial(body, bodies.main_nominal[body])
        calibrated = bodies.link_frame_inertial(body, result.main_link_parameters[body])
        rows.append({
            "link": link,
            "mass_nominal": nominal[0], "mass": calibrated[0],
            "com_nominal": nominal[1].tolist(), "com": calibrated[1].tolist(),
            "principal_moments": np.linalg.eigvalsh(calibrated[2]).tolist(),
            "physical": not result.link_problems.get(link),
        })
    return rows

