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

        Checks: finite non-negative mass; finite 3-vector com; inertia symmetric, positive
        semi-definite and satisfying the triangle inequalities of principal moments
        (λ1 + λ2 ≥ λ3), which every real mass distribution does.
        """
        if not np.isfinite(self.mass) or self.mass < 0.0:
            raise PayloadError(f"payload mass must be finite and >= 0 kg, got {self.mass}")
        com = np.asarray(self.com, dtype=float)
        if com.shape != (3,) or not np.isfinite(com).all():
            raise PayloadError(f"payload com must be 3 finite values in m, got {list(self.com)}")
        inertia = self.inertia_about_com()
        if not np.isfinite(inertia).all():
            raise PayloadError("payload inertia has non-finite values")
        scale = max(1.0, float(np.abs(inertia).max()))
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * scale):
            raise PayloadError("payload inertia is not symmetric")
        moments = np.linalg.eigvalsh(inertia)
        tolerance = 1e-12 * scale
        if moments[0] < -tolerance:
            raise PayloadError(
                f"payload inertia is not positive semi-definite (eigenvalues {moments.round(9)})"
            )
        if moments[0] + moments[1] < moments[2] - tolerance:
            raise PayloadError(
                "payload inertia violates the triangle inequality of principal moments "
                f"({moments.round(9)}): no rigid body has it"
            )
