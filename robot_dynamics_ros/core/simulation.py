"""Fixed-step integration of the robot's forward dynamics (pure Python + numpy, no ROS).

The simulated robot obeys ``M(q) q̈ + h(q, q̇) + τ_f(q̇) + D q̇ = τ`` where ``τ`` is the applied
(motor) torque, held constant over a step (zero-order hold, like a drive between two commands),
``D = diag(damping)`` an extra viscous joint damping (N·m·s/rad or N·s/m) and everything else is
:meth:`robot_dynamics_ros.core.dynamics.RobotDynamics.forward_dynamics` (ABA, URDF friction
included).

State vectors are in :attr:`RobotDynamics.joint_names` order (independent joints): positions in
rad / m, velocities in rad/s / m/s; the step ``dt`` is in s. Two integrators:

* ``semi_implicit`` (symplectic Euler): ``q̇' = q̇ + dt·q̈(q, q̇)``, ``q' = q + dt·q̇'``. First order,
  but its energy error stays bounded (no drift) for conservative systems; one ABA per step.
* ``rk4``: classic fourth-order Runge–Kutta on ``(q, q̇)``, four ABA per step. Local error
  ``O(dt⁵)``, global ``O(dt⁴)``: at 1 kHz the energy of a swinging arm drifts by ~1e-9 relative
  per second.

The ROS node :mod:`robot_dynamics_ros.ros.sim_node` only feeds commands in and publishes the state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_dynamics_ros.core.dynamics import RobotDynamics

INTEGRATORS = ("semi_implicit", "rk4")


@dataclass
class SimState:
    """Joint positions ``q`` (rad / m), velocities ``v`` (rad/s / m/s), time ``t`` (s)."""

    q: np.ndarray
    v: np.ndarray
    t: float = 0.0

    def copy(self) -> SimState:
        """An independent copy (arrays copied)."""
        return SimState(self.q.copy(), self.v.copy(), self.t)


class Simulator:
    """Integrates one robot: ``step(state, tau, dt)`` advances by one fixed step.

    :param dynamics: the model (its gravity, payload and URDF friction apply).
    :param integrator: ``"semi_implicit"`` or ``"rk4"``.
    :param damping: extra viscous damping per joint, N·m·s/rad (scalar = all joints), >= 0.
    :param position_limits: ``(lower, upper)`` arrays (rad / m, ±inf = none). A joint that
        crosses a limit is put back on it and its velocity into the limit is removed (a
        perfectly inelastic end stop); None disables the stops.

    Example (the planar 2R of :mod:`robot_dynamics_ros.core.example_models` released from rest
    with both links horizontal and no torque: after 1 ms, ``q̇ ≈ dt·q̈ = 1e-3·[−9.81, 9.81]``
    rad/s (the free fall of :meth:`RobotDynamics.forward_dynamics_batch`); after 0.5 s of RK4 at
    1 kHz the energy has drifted by less than 1e-9 J)::

        >>> sim = Simulator(RobotDynamics(load_model(urdf_xml=planar_2r_urdf())), "rk4")
        >>> start = SimState(np.zeros(2), np.zeros(2))
        >>> sim.step(start, np.zeros(2), 1e-3).v.round(6).tolist()
        [-0.00981, 0.00981]
        >>> later = sim.run(start, np.zeros(2), 1e-3, 500)
        >>> abs(sim.energy(later) - sim.energy(start)) < 1e-9
        True
    """

    def __init__(self, dynamics: RobotDynamics, integrator: str = "semi_implicit",
                 damping=0.0, position_limits: tuple[np.ndarray, np.ndarray] | None = None):
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, "
                             f"got {integrator!r}")
        damping = np.broadcast_to(np.asarray(damping, dtype=float), (dynamics.dof,)).copy()
        if not np.isfinite(damping).all() or (damping < 0.0).any():
            raise ValueError(f"damping must be finite and >= 0, got {damping.tolist()}")
        self.dynamics = dynamics
        self.integrator = integrator
        self.damping = damping
        self.position_limits = position_limits

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``q̈`` (rad/s² / m/s²) under applied torque ``tau`` (N·m / N) and the damping."""
        return self.dynamics.forward_dynamics(q, v, tau - self.damping * v)

    def step(self, state: SimState, tau, dt: float) -> SimState:
        """Return the state one step ``dt`` (s) later, ``tau`` (N·m / N) held over the step.

        :raises robot_dynamics_ros.core.dynamics.DynamicsError: singular mass matrix.
        :raises ValueError: ``tau`` or the result is not finite.
        """
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.dynamics.dof,) or not np.isfinite(tau).all():
            raise ValueError(f"tau must be {self.dynamics.dof} finite values")
        q, v = state.q, state.v
        if self.integrator == "semi_implicit":
            v_next = v + dt * self.acceleration(q, v, tau)
            q_next = q + dt * v_next
        else:
            k1_q, k1_v = v, self.acceleration(q, v, tau)
            k2_q = v + 0.5 * dt * k1_v
            k2_v = self.acceleration(q + 0.5 * dt * k1_q, k2_q, tau)
            k3_q = v + 0.5 * dt * k2_v
            k3_v = self.acceleration(q + 0.5 * dt * k2_q, k3_q, tau)
            k4_q = v + dt * k3_v
            k4_v = self.acceleration(q + dt * k3_q, k4_q, tau)
            q_next = q + dt / 6.0 * (k1_q + 2.0 * k2_q + 2.0 * k3_q + k4_q)
            v_next = v + dt / 6.0 * (k1_v + 2.0 * k2_v + 2.0 * k3_v + k4_v)
        if not (np.isfinite(q_next).all() and np.isfinite(v_next).all()):
            raise ValueError("the simulation diverged (non-finite state)")
        if self.position_limits is not None:
            q_next, v_next = apply_end_stops(q_next, v_next, *self.position_limits)
        return SimState(q_next, v_next, state.t + dt)

    def run(self, state: SimState, tau, dt: float, steps: int) -> SimState:
        """``steps`` fixed steps with the same ``tau``; returns the final state."""
        for _ in range(steps):
            state = self.step(state, tau, dt)
        return state

    def energy(self, state: SimState) -> float:
        """Kinetic + gravitational potential energy (J), armature excluded.

        The potential is ``-Σ m_i g·c_i`` (link centres of mass ``c_i`` in the world frame), so
        only differences are meaningful.
        """
        return (self.dynamics.kinetic_energy(state.q, state.v)
                + self.dynamics.potential_energy(state.q))


def apply_end_stops(q: np.ndarray, v: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip ``q`` into ``[lower, upper]`` and zero the velocity of joints pushing past a limit.

    Velocities pointing back into the range are kept, so a joint can leave its stop.
    """
    below, above = q < lower, q > upper
    if not (below.any() or above.any()):
        return q, v
    q = np.clip(q, lower, upper)
    v = v.copy()
    v[(below & (v < 0.0)) | (above & (v > 0.0))] = 0.0
    return q, v
