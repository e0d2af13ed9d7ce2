"""A rigid payload (tool, grasped object) attached to a frame of the robot.

The payload is a rigid body of mass ``m`` (kg) whose centre of mass ``c`` (m) is given in the
attachment frame {p}, and whose rotational inertia ``I_c`` (kg·m²) is taken about that centre of
mass with the axes of {p}. Attaching it adds its spatial inertia to the link that carries {p},
transformed by the frame placement — the notes' generalisation of Steiner's theorem
``G_a = [Ad_T_ba]ᵀ G_b [Ad_T_ba]`` (Pinocchio ``SE3.act(Inertia)``).

Example: a 1 kg point mass 0.1 m along z of the flange::

    >>> Payload(mass=1.0, com=(0, 0, 0.1), frame="panda_link8").validate()
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class PayloadError(ValueError):
    """The payload is not physically valid; the message says which property is wrong."""


def inertia_matrix(inertia) -> np.ndarray:
    """Return a 3×3 inertia matrix from 9 row-major values or 6 values (ixx ixy ixz iyy iyz izz).

    :raises PayloadError: for any other length.
    """
    values = np.asarray(inertia, dtype=float).ravel()
    if values.size == 9:
        return values.reshape(3, 3)
    if values.size == 6:
        ixx, ixy, ixz, iyy, iyz, izz = values
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    raise PayloadError(
        f"inertia needs 6 values (ixx ixy ixz iyy iyz izz) or 9 (row-major 3x3), got {values.size}"
    )


@dataclass
class Payload:
    """A payload of ``mass`` kg, centre of mass ``com`` (m, in ``frame``), ``inertia`` about it.

    ``inertia``: 6 values ``ixx ixy ixz iyy iyz izz`` or 9 row-major values, kg·m², about the
    centre of mass, axes of ``frame``. An empty ``frame`` means "not attached".
    """

    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, ...] = field(default_factory=lambda: (0.0,) * 6)
    frame: str = ""

    def inertia_about_com(self) -> np.ndarray:
        """3×3 rotational inertia about the centre of mass (kg·m²)."""
        return inertia_matrix(self.inertia)

    def validate(self) -> None:
        """Raise :class:`PayloadError` unless the payload is a physical rigid body.

        Checks: finite 3-vector com and the rigid-body checks of :func:`rigid_body_problem`
        (finite non-negative mass; inertia finite, symmetric, positive semi-definite and
        satisfying the triangle inequalities of principal moments λ1 + λ2 ≥ λ3, which every
        real mass distribution does).
        """
        problem = rigid_body_problem(self.mass, self.inertia_about_com())
        if problem is not None and problem[0] == "mass":
            raise PayloadError(f"payload {problem[1]}")
        com = np.asarray(self.com, dtype=float)
        if com.shape != (3,) or not np.isfinite(com).all():
            raise PayloadError(f"payload com must be 3 finite values in m, got {list(self.com)}")
        if problem is not None:
            raise PayloadError(f"payload {problem[1]}")


#: Rigid-body checks accept a smallest principal moment (or triangle sum λ1 + λ2 − λ3) this far
#: below zero, relative to the largest principal moment: inertias written with 5 significant
#: digits are off by at most ~1.5e-4 of it, while sign or unit mistakes are off by O(0.1–1).
#: Measured on the moving links of all 69 example-robot-data URDFs
#: (``bench/inertia_margins.py``): the negative PSD margins are either rounding noise (HyQ
#: −7e-17, iCub's 1e-20 kg·m² "zeros") or −0.050 (Romeo LAAS hips, refused), 500 times this.
INERTIA_RELATIVE_TOLERANCE = 1e-4
#: ... plus this absolute slack in kg·m² (1 g at 0.03 mm from its centre of mass), so that
#: "zero" moments written as 1e-20 (iCub) still count as a point mass.
INERTIA_ABSOLUTE_TOLERANCE = 1e-12


def principal_moment_margins(inertia) -> tuple[float, float]:
    """Return ``(λ1 / λ3, (λ1 + λ2 − λ3) / λ3)`` for principal moments λ1 ≤ λ2 ≤ λ3.

    The first is negative when the inertia is not positive semi-definite, the second when the
    triangle inequality is violated; both lie in [−1, 1] for a PSD inertia (−2 .. 1 otherwise).
    An all-zero inertia (point mass) gives ``(0, 0)``; ``inertia`` as for
    :func:`inertia_matrix`.
    """
    moments = np.linalg.eigvalsh(inertia_matrix(inertia))
    largest = float(np.abs(moments).max())
    if largest == 0.0:
        return 0.0, 0.0
    return (float(moments[0]) / largest,
            float(moments[0] + moments[1] - moments[2]) / largest)


def rigid_body_problem(mass: float, inertia) -> tuple[str, str] | None:
    """Return ``(kind, reason)`` for the first rigid-body law the body breaks, or None.

    The one physical check of a body's inertial parameters, for payloads and URDF links alike.
    ``mass`` in kg, ``inertia`` (kg·m², about the centre of mass, any axes: the checks are
    rotation invariant) as for :func:`inertia_matrix`. ``kind`` is one of ``"mass"``
    (negative or not finite), ``"non_finite_inertia"``, ``"asymmetric"``,
    ``"not_psd"`` (a principal moment < 0: the spatial inertia is indefinite and so can
    ``M(q)`` be) and ``"triangle"`` (λ1 + λ2 < λ3: no mass distribution has it, though
    ``M(q)`` stays positive semi-definite). Tolerance: :data:`INERTIA_RELATIVE_TOLERANCE` of
    the largest principal moment plus :data:`INERTIA_ABSOLUTE_TOLERANCE`.
    """
    if not np.isfinite(mass) or mass < 0.0:
        return "mass", f"mass must be finite and >= 0 kg, got {mass}"
    matrix = inertia_matrix(inertia)
    if not np.isfinite(matrix).all():
        return "non_finite_inertia", f"inertia has non-finite values {matrix.ravel().tolist()}"
    largest_entry = float(np.abs(matrix).max())
    tolerance = INERTIA_RELATIVE_TOLERANCE * largest_entry + INERTIA_ABSOLUTE_TOLERANCE
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=tolerance):
        return "asymmetric", "inertia is not symmetric"
    moments = np.linalg.eigvalsh(matrix)
    listed = ", ".join(f"{moment:.4g}" for moment in moments)
    tolerance = INERTIA_RELATIVE_TOLERANCE * float(np.abs(moments).max()) \
        + INERTIA_ABSOLUTE_TOLERANCE
    if moments[0] < -tolerance:
        return "not_psd", (
            f"inertia is not positive semi-definite (principal moments {listed} kg·m²)"
        )
    if moments[0] + moments[1] < moments[2] - tolerance:
        return "triangle", (
            "inertia violates the triangle inequality of principal moments "
            f"({listed} kg·m²): no rigid body has it"
        )
    return None
