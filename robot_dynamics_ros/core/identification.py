"""Model residuals and payload identification by linear least squares (no ROS).

**Payload regressor.** The joint torques a rigid payload adds are linear in its 10 inertial
parameters, written about the origin of the attachment frame {p} (axes of {p})::

    π = (m, m·cx, m·cy, m·cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz)       (kg, kg·m, kg·m²)

(Pinocchio's ``Inertia.toDynamicParameters`` order; ``I`` is the inertia about the frame origin,
``I = I_c + m(|c|²·1 − c·cᵀ)`` for the inertia ``I_c`` about the centre of mass ``c``)::

    τ_payload = Y(q, q̇, q̈)·π,    Y = J_p(q)ᵀ · B(v_p, a_p − g_p)        (dof × 10)

with ``J_p`` the frame Jacobian of {p} in its own axes (6 × nv, folded onto the independent
joints through the mimic coupling), ``v_p``, ``a_p`` the frame's spatial velocity and
acceleration in {p}, ``g_p`` gravity in {p} and ``B`` Pinocchio's 6 × 10 body regressor
(``pin.bodyRegressor``). :func:`payload_regressor` builds it; it equals
``inverse_dynamics(with payload) − inverse_dynamics(without)`` to rounding.

**Fit.** With the measured joint torques ``τ_meas`` and the model's ``τ_model`` (inverse dynamics
of the robot without the payload, friction included), the unknowns ``θ`` solve, in the least
squares sense over all selected samples and joints::

    τ_meas − τ_model = Y·π  [+ o_j]  [+ δ_j·τ_model,j]

``o_j`` is an optional per-joint torque offset (N·m) and ``s_j = 1 + δ_j`` an optional per-joint
scale of the model torque (a drive's torque-constant error). With scales the model is the one
the node serves (``torque_scales``, ``torque_offsets``: ``RobotDynamics.set_torque_scales``),
``τ_meas = s ⊙ (τ_model + Y·π) + o``: the scale multiplies the payload's torque too. That is
bilinear in ``(δ, π)``; the linear system above is its first-order form (``δ·Y·π`` left out),
and Gauss–Newton steps from that solution (the payload columns multiplied by ``s``, the scale
columns ``τ_model + Y·π``, the right-hand side plus ``δ·Y·π``: the same linear solve each time)
converge to the exact model's least-squares fit in a few iterations, since ``δ·Y·π`` is small.
Columns are scaled to unit norm, then a truncated SVD solves the
system: singular values below ``rcond`` (0.01) times the largest span the *numerical null
space*. A parameter whose unit direction has a component larger than ``null_tolerance`` (0.01)
in that null space is **not identifiable from this data**: the data cannot tell its value apart
from other values, so it gets no number (``None``), only its name in the report. (A scale is
also not identifiable when its standard deviation exceeds ``max_scale_std``.) The estimate is
the truncated-SVD solution, which has no component in the null space. Standard deviations are
``σ·sqrt(diag((AᵀA)⁺))`` with ``σ²`` the residual variance (rows − rank degrees of freedom).

**Samples.** Without inertia, only *quasi-static* samples are used (every ``|q̇| ≤ max_velocity``
and every estimated ``|q̈| ≤ max_acceleration``) and ``q̈`` is taken as zero: only gravity then
acts on the payload, which identifies ``m`` and ``m·c`` (never the inertia). With inertia, every
sample is used with ``q̈`` estimated from ``q̇`` by central differences smoothed with a centred
moving average (:func:`estimate_accelerations`) — that needs motion rich in accelerations.

**Live residuals** (used by the node): :class:`AccelerationFilter` (online ``q̈`` estimate) and
:class:`ResidualRms` (windowed per-joint RMS).

Example (the planar 2R of :mod:`robot_dynamics_ros.core.example_models`, with 0.5 kg at
``(0.1, 0, 0.05)`` m in its ``tool`` frame, held still at 20 poses; exact torques, so the fit is
exact. The arm moves in the x-z plane and ``y`` is along its joint axes, so gravity never acts
on ``m·c_y``: the data cannot tell it, and it comes out as ``None``)::

    >>> from robot_dynamics_ros.core.payload import Payload
    >>> robot = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
    >>> loaded = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
    >>> loaded.set_payload(Payload(0.5, (0.1, 0.0, 0.05), frame="tool"))
    >>> q = np.random.default_rng(0).uniform(-1.5, 1.5, (20, 2))
    >>> still = np.zeros_like(q)
    >>> recording = JointRecording(np.arange(20.0), robot.joint_names, q, still,
    ...                            loaded.inverse_dynamics_batch(q, still, still), True, 0, "")
    >>> result = identify_payload(robot, "tool", recording)
    >>> round(result.mass, 6), [None if c is None else round(c, 6) for c in result.com]
    (0.5, [0.1, None, 0.05])
    >>> result.unidentifiable
    ['first_moment.y']
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np
import pinocchio as pin

from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics
from robot_dynamics_ros.core.payload import Payload, PayloadError
from robot_dynamics_ros.core.recording import JointRecording, central_difference

#: Names of the 10 payload parameters π about the frame origin (SI units, see module doc).
PAYLOAD_PARAMETERS = (
    "mass", "first_moment.x", "first_moment.y", "first_moment.z",
    "inertia_origin.xx", "inertia_origin.xy", "inertia_origin.yy", "inertia_origin.xz",
    "inertia_origin.yz", "inertia_origin.zz",
)
STATIC_PARAMETER_COUNT = 4  # m and m·c: all that gravity alone can reveal


# ---------------------------------------------------------------------- regressor
def payload_regressor(dynamics: RobotDynamics, frame: str, q, v, a) -> np.ndarray:
    """Joint-torque regressor ``Y`` (dof × 10) of a payload on ``frame``: ``τ = Y·π``.

    :param dynamics: the robot (its own inertias do not matter; its gravity does).
    :param frame: model frame carrying the payload.
    :param q: positions (rad / m); :param v: velocities; :param a: accelerations.
    :raises DynamicsError: unknown frame or wrong vector lengths.

    Example: a 1 kg point mass on a horizontal arm 0.5 m out gives ``Y[:, 0] = 9.81·0.5``.
    """
    model, data, layout = dynamics.model, dynamics.data, dynamics.layout
    if not dynamics.has_frame(frame):
        raise DynamicsError(f"payload frame {frame!r} is not a frame of the model")
    frame_id = model.getFrameId(frame)
    q_full = layout.configuration(dynamics.check_joint_vector(q, "positions"))
    v_full = layout.full_velocities(dynamics.check_joint_vector(v, "velocities"))
    a_full = layout.full_velocities(dynamics.check_joint_vector(a, "accelerations"))
    pin.forwardKinematics(model, data, q_full, v_full, a_full)
    placement = pin.updateFramePlacement(model, data, frame_id)
    velocity = pin.getFrameVelocity(model, data, frame_id, pin.LOCAL)
    acceleration = pin.getFrameAcceleration(model, data, frame_id, pin.LOCAL)
    gravity_local = placement.rotation.T @ model.gravity.linear
    body = pin.bodyRegressor(velocity, pin.Motion(acceleration.linear - gravity_local,
                                                  acceleration.angular))
    jacobian = pin.computeFrameJacobian(model, data, q_full, frame_id, pin.LOCAL)
    return np.array(layout.project_forces(jacobian.T @ body))


def payload_parameters(payload: Payload) -> np.ndarray:
    """The 10 parameters π (about the frame origin) of ``payload``; see the module docstring."""
    return np.array(pin.Inertia(payload.mass, np.asarray(payload.com, dtype=float),
                                payload.inertia_about_com()).toDynamicParameters())


def payload_from_parameters(parameters, frame: str) -> Payload:
    """Payload (mass, com, inertia about the com) from π; 4 values mean a point mass.

    :raises PayloadError: mass ≤ 0 (no centre of mass exists).
    """
    values = np.asarray(parameters, dtype=float)
    mass = float(values[0])
    if not mass > 0.0:
        raise PayloadError(f"identified mass {mass:.6g} kg is not positive")
    com = values[1:4] / mass
    if values.size == STATIC_PARAMETER_COUNT:
        inertia = np.zeros(6)
    else:
        ixx, ixy, iyy, ixz, iyz, izz = values[4:10]
        about_origin = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        about_com = about_origin - mass * (com @ com * np.eye(3) - np.outer(com, com))
        inertia = about_com[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    return Payload(mass, tuple(float(x) for x in com), tuple(float(x) for x in inertia), frame)


# ---------------------------------------------------------------------- samples
def estimate_accelerations(times: np.ndarray, velocities: np.ndarray,
                           window: int = 5) -> np.ndarray:
    """Offline ``q̈`` (N, dof) from ``q̇``: central differences, then a centred moving average.

    :param times: (N,) s; :param velocities: (N, dof) rad/s.
    :param window: moving-average length in samples (odd; 1 = no smoothing). The average is
        non-causal, so it adds no lag; near the ends it shrinks to the samples available.
    """
    raw = central_difference(times, velocities)
    half = max(int(window), 1) // 2
    if half == 0 or raw.shape[0] < 2:
        return raw
    padded = np.cumsum(np.vstack([np.zeros((1, raw.shape[1])), raw]), axis=0)
    index = np.arange(raw.shape[0])
    low = np.clip(index - half, 0, raw.shape[0])
    high = np.clip(index + half + 1, 0, raw.shape[0])
    return (padded[high] - padded[low]) / (high - low)[:, None]


def quasi_static_mask(velocities: np.ndarray, accelerations: np.ndarray,
                      max_velocity: float, max_acceleration: float) -> np.ndarray:
    """(N,) True where every joint has ``|q̇| ≤ max_velocity`` and ``|q̈| ≤ max_acceleration``."""
    return ((np.abs(velocities) <= max_velocity).all(axis=1)
            & (np.abs(accelerations) <= max_acceleration).all(axis=1))


# ---------------------------------------------------------------------- fit
@dataclass(frozen=True)
class IdentificationOptions:
    """What to fit and how samples are chosen.

    :param fit_inertia: fit the 6 inertia parameters too (uses every sample, needs motion).
    :param fit_offsets: fit a torque offset per joint (N·m / N).
    :param fit_scales: fit a scale of the model torque per joint (dimensionless, 1 = none).
    :param max_velocity: quasi-static limit on every ``|q̇|``, rad/s (or m/s).
    :param max_acceleration: quasi-static limit on every estimated ``|q̈|``, rad/s².
    :param acceleration_window: samples of the moving average in :func:`estimate_accelerations`.
    :param rcond: singular values below ``rcond``·largest (unit-norm columns) are null.
    :param null_tolerance: a parameter whose unit direction has a larger null-space component
        is reported as not identifiable.
    :param max_scale_std: a scale whose standard deviation is larger is reported as not
        identifiable: its joint's model torque is too small next to the noise (column scaling
        makes a column of tiny torques look as well-conditioned as any other).
    :param max_scale_iterations: Gauss–Newton steps of the exact scale model at most (see the
        module docstring); they stop when no parameter changes by more than 1e-12 relative.
    """

    fit_inertia: bool = False
    fit_offsets: bool = False
    fit_scales: bool = False
    max_velocity: float = 0.05
    max_acceleration: float = 0.2
    acceleration_window: int = 5
    rcond: float = 1e-2
    null_tolerance: float = 1e-2
    max_scale_std: float = 0.1
    max_scale_iterations: int = 20


@dataclass
class IdentificationResult:
    """Outcome of :func:`identify_payload`; ``None`` marks a value the data did not determine.

    Torques in N·m (N for prismatic joints), lengths in m, masses in kg, inertias in kg·m².
    """

    frame: str
    joint_names: tuple[str, ...]
    parameter_names: tuple[str, ...]
    estimates: list[float | None]
    standard_deviations: list[float | None]
    identifiable: list[bool]
    relative_singular_values: list[float]
    rank: int
    condition_number: float
    samples_total: int
    samples_used: int
    rms_before: list[float]
    rms_after: list[float]
    mass: float | None = None
    com: tuple[float | None, float | None, float | None] = (None, None, None)
    inertia: tuple[float, ...] | None = None
    inertia_fitted: bool = False
    offsets: dict[str, float | None] = field(default_factory=dict)
    scales: dict[str, float | None] = field(default_factory=dict)
    payload: Payload | None = None
    problems: list[str] = field(default_factory=list)

    @property
    def unidentifiable(self) -> list[str]:
        """Names of the parameters this data could not identify."""
        pairs = zip(self.parameter_names, self.identifiable, strict=True)
        return [name for name, ok in pairs if not ok]

    @property
    def payload_identified(self) -> bool:
        """True when mass, com (and inertia if fitted) are identified and physical."""
        return self.payload is not None

    def to_dict(self) -> dict:
        """JSON-ready dictionary (None for values not identified; inf as the string "inf")."""
        def number(value):
            if value is None or (isinstance(value, float) and math.isfinite(value)):
                return value
            return str(value) if isinstance(value, float) else value

        return {
            "frame": self.frame,
            "joint_names": list(self.joint_names),
            "samples_total": self.samples_total,
            "samples_used": self.samples_used,
            "rank": self.rank,
            "parameter_count": len(self.parameter_names),
            "condition_number": number(self.condition_number),
            "relative_singular_values": self.relative_singular_values,
            "parameters": {
                name: {"value": value, "std": std, "identifiable": ok}
                for name, value, std, ok in zip(self.parameter_names, self.estimates,
                                                self.standard_deviations, self.identifiable,
                                                strict=True)
            },
            "unidentifiable": self.unidentifiable,
            "mass": self.mass,
            "com": list(self.com),
            "inertia": list(self.inertia) if self.inertia is not None else None,
            "inertia_fitted": self.inertia_fitted,
            "offsets": self.offsets,
            "scales": self.scales,
            "rms_before": self.rms_before,
            "rms_after": self.rms_after,
            "payload_identified": self.payload_identified,
            "problems": self.problems,
        }


def _solve(matrix: np.ndarray, rhs: np.ndarray, options: IdentificationOptions):
    """Column-scaled truncated-SVD least squares; see the module docstring."""
    scale = np.linalg.norm(matrix, axis=0)
    nonzero = scale > 0.0
    scale = np.where(nonzero, scale, 1.0)
    scaled = matrix / scale
    count = matrix.shape[1]
    padding = np.zeros((max(count - scaled.shape[0], 0), count))  # fewer rows than unknowns
    _, singular, vt = np.linalg.svd(np.vstack([scaled, padding]), full_matrices=False)
    largest = singular[0] if singular[0] > 0.0 else 1.0
    relative = singular / largest
    rank = int((relative > options.rcond).sum())
    kept = vt[:rank].T
    solution_scaled = kept @ ((vt[:rank] @ (scaled.T @ rhs)) / singular[:rank] ** 2)
    null = vt[rank:].T
    null_component = np.linalg.norm(null, axis=1) if null.size else np.zeros(count)
    identifiable = nonzero & (null_component <= options.null_tolerance)
    residual = rhs - scaled @ solution_scaled
    dof_left = max(rhs.size - rank, 1)
    variance = float(residual @ residual) / dof_left
    covariance_diag = (kept ** 2 / singular[:rank] ** 2).sum(axis=1) * variance
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0.0 else math.inf
    return (solution_scaled / scale, np.sqrt(covariance_diag) / scale, identifiable, relative,
            rank, condition, residual)


def identify_payload(dynamics: RobotDynamics, frame: str, recording: JointRecording,
                     options: IdentificationOptions = IdentificationOptions()
                     ) -> IdentificationResult:
    """Fit a payload on ``frame`` (and optional offsets and scales) to a recording.

    :param dynamics: the robot model WITHOUT the payload (friction as configured).
    :param frame: the model frame carrying the payload; com and inertia come out in its axes.
    :param recording: measured joint states in ``dynamics.joint_names`` order.
    :raises DynamicsError: unknown frame, joint order differing from the model, or no sample
        left after selection.
    """
    if tuple(recording.joint_names) != tuple(dynamics.joint_names):
        raise DynamicsError("recording joints differ from the model's: "
                            f"{recording.joint_names} vs {dynamics.joint_names}")
    if not dynamics.has_frame(frame):
        raise DynamicsError(f"payload frame {frame!r} is not a frame of the model; frames: "
                            + ", ".join(dynamics.frame_names()))
    accelerations = estimate_accelerations(recording.times, recording.velocities,
                                           options.acceleration_window)
    if options.fit_inertia:
        selected = np.ones(recording.count, dtype=bool)
        used_accelerations = accelerations
    else:
        selected = quasi_static_mask(recording.velocities, accelerations,
                                     options.max_velocity, options.max_acceleration)
        used_accelerations = np.zeros_like(accelerations)
    if not selected.any():
        raise DynamicsError(
            f"no quasi-static sample among {recording.count} (every |qd| <= "
            f"{options.max_velocity} rad/s and |qdd| <= {options.max_acceleration} rad/s^2): "
            "record still poses, or raise --max-velocity / --max-acceleration")
    positions = recording.positions[selected]
    velocities = recording.velocities[selected]
    accelerations = used_accelerations[selected]
    measured = recording.efforts[selected]
    count, dof = positions.shape
    model_torques = dynamics.inverse_dynamics_batch(positions, velocities, accelerations)
    payload_count = len(PAYLOAD_PARAMETERS) if options.fit_inertia else STATIC_PARAMETER_COUNT
    regressors = np.array([payload_regressor(dynamics, frame, q, v, a)[:, :payload_count]
                           for q, v, a in zip(positions, velocities, accelerations, strict=True)])
    blocks = [regressors]
    names = list(PAYLOAD_PARAMETERS[:payload_count])
    joint_names = dynamics.joint_names
    if options.fit_offsets:
        blocks.append(np.broadcast_to(np.eye(dof), (count, dof, dof)))
        names += [f"offset.{name}" for name in joint_names]
    if options.fit_scales:
        blocks.append(model_torques[:, :, None] * np.eye(dof)[None])
        names += [f"scale.{name}" for name in joint_names]
    matrix = np.concatenate(blocks, axis=2).reshape(count * dof, -1)
    before = measured - model_torques
    rhs = before.ravel()
    solution, deviation, identifiable, relative, rank, condition, _ = _solve(
        matrix, rhs, options)
    scale_start = payload_count + (dof if options.fit_offsets else 0)
    for _ in range(options.max_scale_iterations if options.fit_scales else 0):
        # Gauss–Newton on τ_meas = (1 + δ) ⊙ (τ_model + Y·π) + o, linearised at this solution
        payload_torques = regressors @ solution[:payload_count]  # (count, dof)
        scales = 1.0 + solution[scale_start:]
        blocks[0] = regressors * scales[None, :, None]
        blocks[-1] = (model_torques + payload_torques)[:, :, None] * np.eye(dof)[None]
        matrix = np.concatenate(blocks, axis=2).reshape(count * dof, -1)
        rhs = (before + (scales - 1.0) * payload_torques).ravel()
        previous = solution
        solution, deviation, identifiable, relative, rank, condition, _ = _solve(
            matrix, rhs, options)
        if np.abs(solution - previous).max() <= 1e-12 * (1.0 + np.abs(solution).max()):
            break
    if options.fit_scales:
        identifiable[scale_start:] &= deviation[scale_start:] <= options.max_scale_std
    # The truncated solution has no null-space component: A·θ is the fit of what is determined
    # (with scales, at convergence: τ_meas − ((1 + δ) ⊙ (τ_model + Y·π) + o)).
    after = (rhs - matrix @ solution).reshape(count, dof)

    def value(index):
        return float(solution[index]) if identifiable[index] else None

    def std(index):
        return float(deviation[index]) if identifiable[index] else None

    result = IdentificationResult(
        frame=frame, joint_names=tuple(joint_names), parameter_names=tuple(names),
        estimates=[value(i) for i in range(len(names))],
        standard_deviations=[std(i) for i in range(len(names))],
        identifiable=[bool(x) for x in identifiable],
        relative_singular_values=[float(x) for x in relative], rank=rank,
        condition_number=condition, samples_total=recording.count, samples_used=count,
        rms_before=[float(x) for x in np.sqrt((before ** 2).mean(axis=0))],
        rms_after=[float(x) for x in np.sqrt((after ** 2).mean(axis=0))],
        inertia_fitted=options.fit_inertia,
    )
    offset_start = payload_count
    if options.fit_offsets:
        result.offsets = {name: value(offset_start + j) for j, name in enumerate(joint_names)}
    if options.fit_scales:
        result.scales = {name: (None if value(scale_start + j) is None
                                else 1.0 + value(scale_start + j))
                         for j, name in enumerate(joint_names)}
    _derive_payload(result, solution[:payload_count], identifiable[:payload_count])
    return result


def _derive_payload(result: IdentificationResult, parameters: np.ndarray,
                    identifiable: np.ndarray) -> None:
    """Fill mass, com, inertia and the payload (only what the data determined)."""
    if not identifiable[0]:
        result.problems.append("mass not identifiable from this data")
        return
    mass = float(parameters[0])
    result.mass = mass
    if mass <= 0.0:
        result.problems.append(f"identified mass {mass:.6g} kg is not positive: no payload "
                               "(or a model heavier than the robot) on this frame")
        return
    result.com = tuple(float(parameters[1 + i] / mass) if identifiable[1 + i] else None
                       for i in range(3))
    missing = [axis for axis, c in zip("xyz", result.com, strict=True) if c is None]
    if missing:
        result.problems.append("centre of mass not identifiable along "
                               + ", ".join(missing) + ": excite more orientations of the frame")
        return
    if result.inertia_fitted and not identifiable.all():
        result.problems.append("inertia not identifiable from this data (needs accelerations "
                               "about every axis of the frame)")
        return
    try:
        payload = payload_from_parameters(parameters, result.frame)
        payload.validate()
    except PayloadError as error:
        result.problems.append(f"physically inconsistent estimate: {error}")
        return
    if result.inertia_fitted:
        result.inertia = tuple(payload.inertia)
    result.payload = payload


# ---------------------------------------------------------------------- live residuals
class AccelerationFilter:
    """Online ``q̈`` estimate: a first-order low-pass of the backward difference of ``q̇``.

    ``a_raw = (q̇_k − q̇_{k−1}) / Δt`` and ``a_k = a_{k−1} + α (a_raw − a_{k−1})`` with
    ``α = Δt / (T + Δt)`` (backward-Euler discretisation of ``T·ȧ + a = a_raw``); ``T`` is the
    time constant in s (0: the raw difference). The first sample, and a sample with ``Δt ≤ 0``,
    keep the previous estimate (0 at start).

    Example: q̇ ramping at 2 rad/s² sampled at 1 kHz converges to ``a = 2`` within a few ``T``.
    """

    def __init__(self, dof: int, time_constant: float):
        self.time_constant = float(time_constant)
        self.accelerations = np.zeros(dof)
        self._last_velocities: np.ndarray | None = None
        self._last_time: float | None = None

    def update(self, time_s: float, velocities: np.ndarray) -> np.ndarray:
        """Feed one sample (time in s, velocities in rad/s); return the estimate (rad/s²)."""
        if self._last_time is not None:
            step = time_s - self._last_time
            if step > 0.0:
                raw = (velocities - self._last_velocities) / step
                alpha = step / (self.time_constant + step)
                self.accelerations += alpha * (raw - self.accelerations)
        if self._last_time is None or time_s > self._last_time:
            self._last_time = time_s
            self._last_velocities = np.array(velocities, dtype=float)
        return self.accelerations


class ResidualRms:
    """Per-joint RMS of the last ``window`` residuals each joint had (N·m / N).

    O(dof) per sample with preallocated storage. A joint never given a residual reads NaN.
    """

    def __init__(self, dof: int, window: int = 1000):
        self._squares = np.zeros((max(int(window), 1), dof))
        self._next = np.zeros(dof, dtype=np.intp)
        self._count = np.zeros(dof, dtype=np.intp)
        self._columns = np.arange(dof)

    def record(self, residuals: np.ndarray, mask: np.ndarray) -> None:
        """Add ``residuals`` (dof,) for the joints where ``mask`` is True."""
        columns = self._columns[mask]
        size = self._squares.shape[0]
        with np.errstate(over="ignore"):  # |r| > 1.3e154 N m: its square, and the RMS, are inf
            self._squares[self._next[columns], columns] = residuals[mask] ** 2
        self._next[columns] = (self._next[columns] + 1) % size
        self._count[columns] = np.minimum(self._count[columns] + 1, size)

    def rms(self) -> np.ndarray:
        """(dof,) RMS over each joint's window; NaN where no residual was recorded."""
        size = self._squares.shape[0]
        filled = np.arange(size)[:, None] < self._count[None, :]
        totals = np.where(filled, self._squares, 0.0).sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self._count > 0, np.sqrt(totals / self._count), np.nan)
