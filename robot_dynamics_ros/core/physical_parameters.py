r"""Physically consistent rigid-body parameters: pseudo-inertia and its log-Cholesky form (no ROS).

A rigid body's 10 parameters ``π = (m, h, I)`` (mass kg, first moment ``h = m·c`` kg·m, inertia
``I`` about the frame origin kg·m², Pinocchio order, see
:mod:`robot_dynamics_ros.core.base_parameters`) are those of a real mass distribution exactly when
its **pseudo-inertia**

    J = [[Σ, h], [hᵀ, m]],     Σ = ½·tr(I)·1 − I   (= ∫ r rᵀ dm)

is positive definite (Wensing, Kim & Slotine 2017): then ``m > 0``, the inertia about the centre
of mass is positive definite and its principal moments obey the triangle inequality
``I₁ + I₂ > I₃`` — the density-realisability conditions, and nothing less.

**Log-Cholesky parametrisation** (Rucker & Wensing 2022): every ``J ≻ 0`` is ``J = U·Uᵀ`` with

    U = e^α · [[e^d₁, s₁₂, s₁₃, t₁],
               [0,    e^d₂, s₂₃, t₂],
               [0,    0,    e^d₃, t₃],
               [0,    0,    0,    1 ]]

and θ = (α, d₁, d₂, d₃, s₁₂, s₂₃, s₁₃, t₁, t₂, t₃) ∈ ℝ¹⁰ is unconstrained: any θ gives a
physically consistent body, so a least-squares fit over θ is consistent by construction. The
meaning of θ: ``m = e^{2α}``, ``t = c`` (the centre of mass, m) and ``S·Sᵀ = Σ_c/m`` (S the upper
3×3 block, in m): α and d are logarithms, s and t lengths.

Example (2 kg at (0.1, 0, 0) m: as a small sphere of radius 1 cm, ``I_c = ⅖·m·r² = 8e-5`` kg·m²
about each axis, it is a real body; as a point mass, ``Σ = m·c·cᵀ`` is singular and there is no θ;
a body whose principal moments are (1, 1, 3) kg·m² breaks the triangle inequality)::

    >>> sphere = parameters_from_inertia_about_com(2.0, [0.1, 0.0, 0.0], 8e-5 * np.eye(3))
    >>> sphere.round(6).tolist()  # (m, m·c, I about the origin: Iyy = Izz = 8e-5 + 2·0.1²)
    [2.0, 0.2, 0.0, 0.0, 8e-05, 0.0, 0.02008, 0.0, 0.0, 0.02008]
    >>> theta = log_cholesky_from_parameters(sphere)
    >>> theta[:4].round(4).tolist()  # α = ln √2, d = ln(r/√5) = ln 0.004472
    [0.3466, -5.4099, -5.4099, -5.4099]
    >>> theta[7:].round(6).tolist()  # t = the centre of mass
    [0.1, 0.0, 0.0]
    >>> np.allclose(parameters_from_log_cholesky(theta), sphere)
    True
    >>> point = parameters_from_inertia_about_com(2.0, [0.1, 0.0, 0.0], np.zeros((3, 3)))
    >>> try:
    ...     log_cholesky_from_parameters(point)
    ... except ValueError as error:
    ...     print(error)
    pseudo-inertia is not positive definite: parameters not physical
    >>> physical_violations(sphere)
    []
    >>> physical_violations(parameters_from_inertia_about_com(1.0, [0, 0, 0], np.diag([1, 1, 3])))
    ['principal moments violate the triangle inequality (1 + 1 < 3 kg m^2)']

Moving the sphere's frame (a frame B whose origin is 0.5 m along z of frame A) moves its centre
of mass and nothing else::

    >>> a_from_b = np.eye(4)
    >>> a_from_b[:3, 3] = (0.0, 0.0, 0.5)
    >>> mass, com, inertia = inertia_about_com(transformed_parameters(sphere, a_from_b))
    >>> mass, com.round(6).tolist(), np.allclose(inertia, 8e-5 * np.eye(3))
    (2.0, [0.1, 0.0, 0.5], True)
"""

from __future__ import annotations

import numpy as np


def pseudo_inertia(parameters) -> np.ndarray:
    """4×4 pseudo-inertia ``J`` (kg, kg·m, kg·m²) of the 10 parameters π (Pinocchio order)."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = np.asarray(parameters, dtype=float)
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    matrix = np.empty((4, 4))
    matrix[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    matrix[:3, 3] = matrix[3, :3] = (hx, hy, hz)
    matrix[3, 3] = m
    return matrix


def parameters_from_pseudo_inertia(matrix: np.ndarray) -> np.ndarray:
    """The 10 parameters π of a pseudo-inertia (inverse of :func:`pseudo_inertia`)."""
    second_moment = matrix[:3, :3]
    inertia = np.trace(second_moment) * np.eye(3) - second_moment
    return np.array([matrix[3, 3], *matrix[:3, 3], inertia[0, 0], inertia[0, 1], inertia[1, 1],
                     inertia[0, 2], inertia[1, 2], inertia[2, 2]])


def parameters_from_log_cholesky(theta) -> np.ndarray:
    """π of θ (always physically consistent); see the module docstring for θ's order."""
    upper = _upper_factor(theta)
    return _parameters_from_pseudo_inertias((upper @ upper.T)[None])[0]


def log_cholesky_from_parameters(parameters) -> np.ndarray:
    """θ of a physically consistent π.

    :raises ValueError: the pseudo-inertia is not positive definite (no θ exists).
    """
    matrix = pseudo_inertia(parameters)
    flip = np.eye(4)[::-1]
    try:
        lower = np.linalg.cholesky(flip @ matrix @ flip)
    except np.linalg.LinAlgError as error:
        raise ValueError("pseudo-inertia is not positive definite: parameters not physical"
                         ) from error
    upper = flip @ lower @ flip  # J = U·Uᵀ, U upper triangular with positive diagonal
    scale = upper[3, 3]
    unit = upper / scale
    return np.array([np.log(scale), np.log(unit[0, 0]), np.log(unit[1, 1]), np.log(unit[2, 2]),
                     unit[0, 1], unit[1, 2], unit[0, 2], unit[0, 3], unit[1, 3], unit[2, 3]])


def _upper_factor(theta) -> np.ndarray:
    alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3 = np.asarray(theta, dtype=float)
    return np.exp(alpha) * np.array([[np.exp(d1), s12, s13, t1],
                                     [0.0, np.exp(d2), s23, t2],
                                     [0.0, 0.0, np.exp(d3), t3],
                                     [0.0, 0.0, 0.0, 1.0]])


def _parameters_from_pseudo_inertias(matrices: np.ndarray) -> np.ndarray:
    """(K, 10) parameters of (K, 4, 4) pseudo-inertias (linear map, batched)."""
    second = matrices[:, :3, :3]
    trace = np.trace(second, axis1=1, axis2=2)
    return np.column_stack([matrices[:, 3, 3], matrices[:, 0, 3], matrices[:, 1, 3],
                            matrices[:, 2, 3], trace - second[:, 0, 0], -second[:, 0, 1],
                            trace - second[:, 1, 1], -second[:, 0, 2], -second[:, 1, 2],
                            trace - second[:, 2, 2]])


#: (row, column) of U that each θ entry moves (α scales all of U).
_ENTRY = {1: (0, 0), 2: (1, 1), 3: (2, 2), 4: (0, 1), 5: (1, 2), 6: (0, 2), 7: (0, 3),
          8: (1, 3), 9: (2, 3)}


def log_cholesky_jacobian(theta) -> np.ndarray:
    """∂π/∂θ (10 × 10), analytic: ``∂J = ∂U·Uᵀ + U·∂Uᵀ`` and π is linear in J."""
    theta = np.asarray(theta, dtype=float)
    upper = _upper_factor(theta)
    scale = np.exp(theta[0])
    derivatives = np.zeros((10, 4, 4))
    derivatives[0] = upper
    for k, (row, column) in _ENTRY.items():
        derivatives[k, row, column] = scale * (np.exp(theta[k]) if k <= 3 else 1.0)
    products = derivatives @ upper.T
    return _parameters_from_pseudo_inertias(products + np.swapaxes(products, 1, 2)).T


def inertia_about_com(parameters) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, centre of mass m, 3×3 inertia about it kg·m²) of π; mass must be non-zero."""
    values = np.asarray(parameters, dtype=float)
    mass = float(values[0])
    com = values[1:4] / mass
    ixx, ixy, iyy, ixz, iyz, izz = values[4:10]
    about_origin = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return mass, com, about_origin - mass * (com @ com * np.eye(3) - np.outer(com, com))


def parameters_from_inertia_about_com(mass: float, com, inertia) -> np.ndarray:
    """π about the frame origin of a body: mass (kg), centre of mass ``c`` (m), inertia about it.

    All in one frame; ``inertia`` is 3×3 (kg·m²) about the centre of mass. The inverse of
    :func:`inertia_about_com`, by the parallel-axis theorem ``I = I_c + m(|c|²·1 − c·cᵀ)``.
    See the module docstring for an example.
    """
    com = np.asarray(com, dtype=float)
    about_origin = (np.asarray(inertia, dtype=float)
                    + mass * (com @ com * np.eye(3) - np.outer(com, com)))
    return np.array([mass, *(mass * com), about_origin[0, 0], about_origin[0, 1],
                     about_origin[1, 1], about_origin[0, 2], about_origin[1, 2],
                     about_origin[2, 2]])


def transformed_parameters(parameters, placement) -> np.ndarray:
    """π of a body in frame A, given its π in frame B and ``placement = ᴬT_B`` (4×4, m).

    The pseudo-inertia ``J = ∫ [r; 1][r; 1]ᵀ dm`` transforms as ``J_A = T·J_B·Tᵀ``; the inverse
    transform is ``np.linalg.inv(placement)``.
    """
    transform = np.asarray(placement, dtype=float)
    return parameters_from_pseudo_inertia(transform @ pseudo_inertia(parameters) @ transform.T)


def physical_violations(parameters, tolerance: float = 0.0) -> list[str]:
    """Why π is not a real body (empty list: it is): mass, positive inertia, triangle inequality.

    :param tolerance: relative slack on the inertia checks (0 = strict).
    """
    values = np.asarray(parameters, dtype=float)
    if not np.isfinite(values).all():
        return ["non-finite parameters"]
    if not values[0] > 0.0:
        return [f"mass {values[0]:.6g} kg is not positive"]
    _, _, inertia = inertia_about_com(values)
    moments = np.linalg.eigvalsh(inertia)
    slack = tolerance * max(abs(moments).max(), 1e-12)
    problems = []
    if moments[0] <= -slack:
        problems.append("inertia about the centre of mass is not positive definite "
                        f"(principal moments {', '.join(f'{x:.4g}' for x in moments)} kg m^2)")
    elif moments[0] + moments[1] < moments[2] - slack:
        problems.append("principal moments violate the triangle inequality "
                        f"({moments[0]:.4g} + {moments[1]:.4g} < {moments[2]:.4g} kg m^2)")
    return problems
