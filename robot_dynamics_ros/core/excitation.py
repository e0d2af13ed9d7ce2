r"""Excitation trajectories for dynamic identification: finite Fourier series (no ROS).

Per joint ``j`` (Swevers, Ganseman, Tükel, De Schutter & Van Brussel 1997), period ``T``,
``ω = 2π/T``, harmonics ``l = 1..L``::

    q_j(t)  = c_j + Σ_l  a_jl/(ωl)·sin(ωlt) − b_jl/(ωl)·cos(ωlt)
    q̇_j(t) = Σ_l  a_jl·cos(ωlt) + b_jl·sin(ωlt)
    q̈_j(t) = Σ_l −a_jl·ωl·sin(ωlt) + b_jl·ωl·cos(ωlt)

Periodic and band-limited (highest frequency ``L/T``), so it is smooth, repeatable, and its
derivatives are known exactly. It starts and ends **at rest**: the coefficients are projected
onto ``Σ_l a_jl = 0`` (``q̇(0) = 0``) and ``Σ_l l·b_jl = 0`` (``q̈(0) = 0``), so a controller can
move to ``q(0)`` and start it without a jump.

**Limits.** Each joint's shape is scaled and centred so that, on a grid of 400 points per period
of the highest harmonic, the position stays inside the URDF limits shrunk by ``margin`` of the
range on each side (and within ``max_half_range`` of the centre of the range; continuous joints
use ±π), and ``|q̇| ≤ (1 − margin)·velocity limit``, ``|q̈| ≤ (1 − margin)·max_acceleration``.
Every candidate is feasible by construction; the scale is the largest that keeps all three.

**Optimisation.** The criterion is the condition number of the base-parameter regressor
(:mod:`robot_dynamics_ros.core.base_parameters`, columns scaled to unit norm) stacked over
``condition_samples`` instants of one period: a small condition number means every base
parameter is seen well above the noise. It is minimised by a cheap, deterministic search:
``candidates`` random coefficient sets (normal, divided by ``l`` so energy falls with frequency),
then ``iterations`` steps of a random coordinate descent (perturb one joint's coefficients at a
time, keep the change only if the criterion drops; the step shrinks by 0.98 per step, grows
by 1.2 on success). Same seed, same trajectory.

Example (one joint, one harmonic, ``T = 2π`` s, ``c = 0.5``, ``a = 1``, ``b = 0``:
``q = 0.5 + sin t``, ``q̇ = cos t``, ``q̈ = −sin t``, at ``t = 0`` and ``π/2``)::

    >>> wave = FourierTrajectory(("joint1",), 2 * math.pi, np.array([0.5]), np.array([[1.0]]),
    ...                          np.array([[0.0]]))
    >>> [values.round(6).ravel().tolist() for values in wave.evaluate([0.0, math.pi / 2])]
    [[0.5, 1.5], [1.0, 0.0], [0.0, -1.0]]

Designed for the planar 2R (a short search: 4 random starts and 20 descent steps, 24
evaluations; the defaults make 144): the limits are the URDF's ±3 rad and 5 rad/s and the
4 rad/s² default, each with the 10 % margin; all hold, the trajectory starts and ends at rest,
and the search does no worse than its best random start::

    >>> dyn = RobotDynamics(load_model(urdf_xml=planar_2r_urdf()))
    >>> options = ExcitationOptions(period=4.0, harmonics=3, candidates=4, iterations=20,
    ...                             condition_samples=40, seed=1)
    >>> excitation = design_excitation(dyn, options)
    >>> limits = (excitation.lower, excitation.upper, excitation.velocity_limit,
    ...           excitation.acceleration_limit)
    >>> [limit.round(6).tolist() for limit in limits]
    [[-2.4, -2.4], [2.4, 2.4], [4.5, 4.5], [3.6, 3.6]]
    >>> check_limits(excitation.trajectory, *limits)
    []
    >>> q, v, a = excitation.trajectory.evaluate([0.0, options.period])
    >>> bool(np.abs(v).max() < 1e-9 and np.abs(a).max() < 1e-9)
    True
    >>> excitation.evaluations
    24
    >>> bool(excitation.condition_number <= excitation.initial_condition_number)
    True
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from robot_dynamics_ros.core.base_parameters import (
    ArmRegressor,
    BaseParameters,
    base_parameters,
    position_bounds,
)
from robot_dynamics_ros.core.dynamics import RobotDynamics


@dataclass(frozen=True)
class FourierTrajectory:
    """A finite Fourier series per joint; see the module docstring for the formula.

    :param joint_names: joint order of the rows.
    :param period: T, s.
    :param centers: (dof,) c_j, rad / m.
    :param sine: (dof, L) a_jl, rad/s (m/s).
    :param cosine: (dof, L) b_jl, rad/s (m/s).
    """

    joint_names: tuple[str, ...]
    period: float
    centers: np.ndarray
    sine: np.ndarray
    cosine: np.ndarray

    @property
    def harmonics(self) -> int:
        """L, the number of harmonics."""
        return int(self.sine.shape[1])

    def evaluate(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈) at ``times`` (s): three (N, dof) arrays, rad, rad/s, rad/s²."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        omega = 2.0 * math.pi / self.period
        orders = np.arange(1, self.harmonics + 1)
        phase = omega * times[:, None] * orders[None, :]  # (N, L)
        sin, cos = np.sin(phase), np.cos(phase)
        frequency = omega * orders
        q = self.centers + sin @ (self.sine / frequency).T - cos @ (self.cosine / frequency).T
        v = cos @ self.sine.T + sin @ self.cosine.T
        a = -sin @ (self.sine * frequency).T + cos @ (self.cosine * frequency).T
        return q, v, a

    @property
    def start(self) -> np.ndarray:
        """q(0) (= q(T)), where the trajectory starts and ends at rest."""
        return self.evaluate([0.0])[0][0]

    def to_dict(self) -> dict:
        """Plain-data form (lists), for YAML/JSON."""
        return {"joint_names": list(self.joint_names), "period": self.period,
                "centers": self.centers.tolist(), "sine": self.sine.tolist(),
                "cosine": self.cosine.tolist()}


@dataclass(frozen=True)
class ExcitationOptions:
    """Options of :func:`design_excitation` (see the module docstring).

    :param period: T, s. :param harmonics: L.
    :param margin: fraction of each limit kept free (0.1 = 10 %).
    :param max_acceleration: rad/s² (m/s²) for every joint (URDF has no acceleration limit).
    :param max_half_range: largest excursion from the centre of the range, rad (m).
    :param candidates: random starts. :param iterations: coordinate-descent steps.
    :param condition_samples: instants per period in the criterion.
    :param seed: seed of all random draws.
    """

    period: float = 10.0
    harmonics: int = 5
    margin: float = 0.1
    max_acceleration: float = 4.0
    max_half_range: float = math.pi
    candidates: int = 24
    iterations: int = 120
    condition_samples: int = 100
    seed: int = 0


@dataclass(frozen=True)
class Excitation:
    """A designed trajectory, its criterion and the limits it keeps (all (dof,) arrays)."""

    trajectory: FourierTrajectory
    condition_number: float
    initial_condition_number: float
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    evaluations: int


def excitation_limits(dynamics: RobotDynamics, options: ExcitationOptions):
    """(lower, upper, velocity, acceleration) limits with the margin applied (dof,) each."""
    lower, upper = position_bounds(dynamics)  # ±π where a joint has no position limit
    middle, half = 0.5 * (lower + upper), 0.5 * (upper - lower)
    half = np.minimum(half * (1.0 - 2.0 * options.margin), options.max_half_range)
    velocity = dynamics.joint_limits.velocity
    velocity = np.where(np.isfinite(velocity), velocity, 2.0) * (1.0 - options.margin)
    acceleration = np.full(dynamics.dof, options.max_acceleration * (1.0 - options.margin))
    return middle - half, middle + half, velocity, acceleration


def _rest_projection(sine: np.ndarray, cosine: np.ndarray):
    orders = np.arange(1, sine.shape[1] + 1, dtype=float)
    sine = sine - sine.mean(axis=1, keepdims=True)
    cosine = cosine - np.outer(cosine @ orders, orders) / (orders @ orders)
    return sine, cosine


def feasible_trajectory(names, options: ExcitationOptions, sine, cosine, lower, upper,
                        velocity_limit, acceleration_limit) -> FourierTrajectory:
    """Scale and centre the coefficients per joint so that every limit holds (rest at 0, T)."""
    sine, cosine = _rest_projection(np.asarray(sine, float), np.asarray(cosine, float))
    dof = len(names)
    shape = FourierTrajectory(tuple(names), options.period, np.zeros(dof), sine, cosine)
    grid = np.linspace(0.0, options.period, 400 * options.harmonics + 1)
    q, v, a = shape.evaluate(grid)
    spread = np.ptp(q, axis=0)
    tiny = 1e-12
    scale = np.min(np.vstack([(upper - lower) / np.maximum(spread, tiny),
                              velocity_limit / np.maximum(np.abs(v).max(axis=0), tiny),
                              acceleration_limit / np.maximum(np.abs(a).max(axis=0), tiny)]),
                   axis=0)
    scale *= 1.0 - 1e-3  # peaks between grid points: < 3e-5 relative for 400 points per cycle
    centers = 0.5 * (lower + upper) - scale * 0.5 * (q.max(axis=0) + q.min(axis=0))
    return FourierTrajectory(tuple(names), options.period, centers, sine * scale[:, None],
                             cosine * scale[:, None])


def regressor_condition(regressor: ArmRegressor, basis: BaseParameters,
                        trajectory: FourierTrajectory, samples: int) -> float:
    """Condition number of the unit-column base regressor over ``samples`` instants of a period."""
    times = (np.arange(samples) + 0.5) * trajectory.period / samples
    stacked = regressor.stacked(*trajectory.evaluate(times))[:, basis.base_columns]
    norms = np.linalg.norm(stacked, axis=0)
    if (norms <= 0.0).any():
        return math.inf
    scaled = stacked / norms
    eigenvalues = np.linalg.eigvalsh(scaled.T @ scaled)  # σ² of the scaled regressor
    if eigenvalues[0] <= 0.0:
        return math.inf
    return float(math.sqrt(eigenvalues[-1] / eigenvalues[0]))


def design_excitation(dynamics: RobotDynamics,
                      options: ExcitationOptions = ExcitationOptions(),
                      regressor: ArmRegressor | None = None,
                      basis: BaseParameters | None = None) -> Excitation:
    """Optimise a Fourier excitation for ``dynamics`` (deterministic in ``options.seed``)."""
    if options.period <= 0.0 or options.harmonics < 1:
        raise ValueError("period must be > 0 and harmonics >= 1")
    if not 0.0 <= options.margin < 0.5:
        raise ValueError("margin must be in [0, 0.5)")
    regressor = regressor or ArmRegressor(dynamics)
    basis = basis or base_parameters(regressor, seed=options.seed)
    names = dynamics.joint_names
    limits = excitation_limits(dynamics, options)
    rng = np.random.default_rng(options.seed)
    dof, harmonics = dynamics.dof, options.harmonics
    decay = 1.0 / np.arange(1, harmonics + 1)
    evaluations = 0

    def criterion(sine, cosine):
        nonlocal evaluations
        evaluations += 1
        trajectory = feasible_trajectory(names, options, sine, cosine, *limits)
        return regressor_condition(regressor, basis, trajectory,
                                   options.condition_samples), trajectory

    best = None
    for _ in range(max(options.candidates, 1)):
        sine = rng.normal(size=(dof, harmonics)) * decay
        cosine = rng.normal(size=(dof, harmonics)) * decay
        value, trajectory = criterion(sine, cosine)
        if best is None or value < best[0]:
            best = (value, sine, cosine, trajectory)
    initial = best[0]
    step = 0.5
    for iteration in range(options.iterations):
        joint = iteration % dof
        sine, cosine = best[1].copy(), best[2].copy()
        sine[joint] += step * rng.normal(size=harmonics) * decay
        cosine[joint] += step * rng.normal(size=harmonics) * decay
        value, trajectory = criterion(sine, cosine)
        if value < best[0]:
            best = (value, sine, cosine, trajectory)
            step *= 1.2
        else:
            step *= 0.98
    return Excitation(best[3], best[0], initial, *limits, evaluations)


def sample_trajectory(trajectory: FourierTrajectory, rate: float, cycles: int = 1):
    """(t, q, q̇, q̈) sampled at ``rate`` Hz over ``cycles`` periods, both ends included."""
    count = int(round(cycles * trajectory.period * rate))
    times = np.arange(count + 1) / rate
    return (times, *trajectory.evaluate(times))


def check_limits(trajectory: FourierTrajectory, lower, upper, velocity_limit,
                 acceleration_limit, samples: int = 4001) -> list[str]:
    """Violations of the limits on a fine grid (empty: all kept)."""
    q, v, a = trajectory.evaluate(np.linspace(0.0, trajectory.period, samples))
    problems = []
    for j, name in enumerate(trajectory.joint_names):
        if q[:, j].min() < lower[j] - 1e-9 or q[:, j].max() > upper[j] + 1e-9:
            problems.append(f"{name}: position leaves [{lower[j]:.4g}, {upper[j]:.4g}]")
        if np.abs(v[:, j]).max() > velocity_limit[j] * (1 + 1e-6):
            problems.append(f"{name}: velocity above {velocity_limit[j]:.4g}")
        if np.abs(a[:, j]).max() > acceleration_limit[j] * (1 + 1e-6):
            problems.append(f"{name}: acceleration above {acceleration_limit[j]:.4g}")
    return problems
