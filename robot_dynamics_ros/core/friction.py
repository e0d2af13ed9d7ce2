"""Joint friction: viscous and Coulomb, per Pinocchio velocity coordinate.

``τ_f = b ⊙ q̇ + f_c ⊙ sign(q̇)`` with ``b`` in N·m·s/rad (N·s/m for prismatic joints) and ``f_c`` in
N·m (N). Defaults come from the URDF ``<dynamics damping="b" friction="f_c"/>``. The same
``τ_f`` enters inverse dynamics (``τ = M q̈ + h + τ_f``) and forward dynamics
(``q̈ = M⁻¹(τ − h − τ_f)``), so ``FD(ID(q, q̇, q̈)) = q̈`` holds with friction too.

``sign(0) = 0``: at rest Coulomb friction contributes nothing (static friction is not modelled).

Example: b = 0.5, f_c = 2, q̇ = −0.1 rad/s gives τ_f = −0.05 − 2 = −2.05 N·m.
"""

from __future__ import annotations

import numpy as np


class JointFriction:
    """Viscous (``viscous``) and Coulomb (``coulomb``) coefficients per velocity coordinate."""

    def __init__(self, viscous: np.ndarray, coulomb: np.ndarray):
        self.viscous = np.array(viscous, dtype=float)
        self.coulomb = np.array(coulomb, dtype=float)
        self._update_flags()

    def _update_flags(self) -> None:
        self.is_zero = not (self.viscous.any() or self.coulomb.any())

    def set(self, index: int, viscous: float | None = None, coulomb: float | None = None) -> None:
        """Override the coefficients of velocity coordinate ``index``."""
        if viscous is not None:
            self.viscous[index] = viscous
        if coulomb is not None:
            self.coulomb[index] = coulomb
        self._update_flags()

    def torques(self, velocities: np.ndarray) -> np.ndarray:
        """Friction torques (N·m / N) for velocities (rad/s / m/s); works on (nv,) or (N, nv)."""
        return self.viscous * velocities + self.coulomb * np.sign(velocities)
