"""The ROS-free integrator (robot_dynamics_ros.core.simulation): invariants and closed forms."""

import math

import numpy as np
import pytest
from urdf_factory import inertial_xml, joint_xml, link_xml, robot_xml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.simulation import SimState, Simulator, apply_end_stops

G = 9.81
PANDA_POSE = np.array([0.3, -0.4, 0.2, -2.0, 0.4, 1.2, 0.5])  # rad, away from equilibrium


def pendulum_urdf(mass: float, length: float) -> str:
    """Point mass ``mass`` (kg) at ``length`` (m) on one revolute joint about world -y.

    ``theta`` is the angle of the rod above the horizontal: it hangs at ``-pi/2``.
    """
    return robot_xml('pendulum', [
        link_xml('base_link'),
        joint_xml('swing', 'revolute', 'base_link', 'rod', axis=(0.0, -1.0, 0.0)),
        link_xml('rod', inertial_xml(mass, (length, 0.0, 0.0))),
    ])


def frictionless_panda() -> RobotDynamics:
    dynamics = RobotDynamics(load_model(robot='panda',
                                        locked_joints={'panda_finger_joint1': 0.02}))
    for name in dynamics.joint_names:  # the URDF has 0.003 N m s/rad damping per joint
        dynamics.set_friction(name, viscous=0.0, coulomb=0.0)
    return dynamics


def max_energy_error(sim: Simulator, state: SimState, dt: float, duration: float) -> float:
    energy0 = sim.energy(state)
    worst = 0.0
    for _ in range(round(duration / dt)):
        state = sim.step(state, np.zeros(sim.dynamics.dof), dt)
        worst = max(worst, abs(sim.energy(state) - energy0))
    return worst


def crossing_times(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Upward zero crossings of ``values`` by linear interpolation, s."""
    index = np.nonzero((values[:-1] < 0.0) & (values[1:] >= 0.0))[0]
    fraction = -values[index] / (values[index + 1] - values[index])
    return times[index] + fraction * (times[index + 1] - times[index])


def test_rk4_conserves_energy_with_fourth_order_convergence():
    # Undamped, unforced Panda released from rest away from equilibrium: only gravity works on
    # it, so kinetic + potential energy is constant and every change is integration error.
    sim = Simulator(frictionless_panda(), 'rk4')
    start = SimState(PANDA_POSE.copy(), np.zeros(7))
    coarse = max_energy_error(sim, start, 2e-3, 0.5)
    fine = max_energy_error(sim, start, 1e-3, 0.5)
    # RK4's global error is O(dt^4): halving dt divides it by 2^4 = 16 (measured 16.0). The
    # band [8, 32] fails on a first- or second-order scheme (ratio 2 or 4) and on a bug.
    assert 8.0 < coarse / fine < 32.0
    # At the node's 1 kHz the drift is tiny next to the ~10 J that change form during the fall:
    # measured 1e-6 J over 1 s; 1e-4 J leaves room for other BLAS/CPU rounding.
    assert fine < 1e-4


def test_semi_implicit_energy_error_is_bounded_and_first_order():
    # Symplectic Euler on a constant-inertia pendulum: the energy error oscillates with
    # amplitude O(dt) and does not grow (no secular drift), unlike explicit Euler.
    sim = Simulator(RobotDynamics(load_model(urdf_xml=pendulum_urdf(1.0, 1.0))),
                    'semi_implicit')
    start = SimState(np.array([0.0]), np.zeros(1))  # horizontal: a large swing, E range 9.81 J
    first = max_energy_error(sim, start, 1e-3, 2.0)  # ~ 1 period
    longer = max_energy_error(sim, start, 1e-3, 10.0)  # ~ 5 periods
    half_step = max_energy_error(sim, start, 5e-4, 2.0)
    # Bounded: five times longer must not give (much) more error; explicit Euler would grow
    # roughly linearly in time (factor ~5).
    assert longer < 1.5 * first
    # First order: half the step halves the error amplitude (factor 2, allow 1.5..3).
    assert 1.5 < first / half_step < 3.0
    # O(g L dt ω)-sized: 9.81 J * 1e-3 * 3.13 rad/s = 0.03 J; well below the 9.81 J swing.
    assert first < 0.1


@pytest.mark.parametrize('integrator', ['semi_implicit', 'rk4'])
def test_gravity_torque_holds_the_arm_still(integrator):
    # With URDF damping (0.003 N m s/rad) left in: at rest friction is zero, so tau = g(q)
    # gives q̈ = M⁻¹(g - g) = 0 exactly up to rounding.
    dynamics = RobotDynamics(load_model(robot='panda',
                                        locked_joints={'panda_finger_joint1': 0.02}))
    sim = Simulator(dynamics, integrator, damping=0.5)
    tau = dynamics.gravity_torques(PANDA_POSE)
    assert np.abs(sim.acceleration(PANDA_POSE, np.zeros(7), tau)).max() < 1e-9
    state = sim.run(SimState(PANDA_POSE.copy(), np.zeros(7)), tau, 1e-3, 500)
    # Rounding of ~1e-12 rad/s^2 per step over 0.5 s: |Δq| ~ 1e-13 rad; 1e-9 is far above that
    # and far below the ~0.1 rad the arm falls in 0.5 s without the torque (checked below).
    assert np.abs(state.q - PANDA_POSE).max() < 1e-9
    assert state.t == pytest.approx(0.5)
    fallen = sim.run(SimState(PANDA_POSE.copy(), np.zeros(7)), np.zeros(7), 1e-3, 500)
    assert np.abs(fallen.q - PANDA_POSE).max() > 0.05


@pytest.mark.parametrize('integrator', ['semi_implicit', 'rk4'])
def test_small_angle_pendulum_period(integrator):
    length, mass = 0.8, 2.0
    sim = Simulator(RobotDynamics(load_model(urdf_xml=pendulum_urdf(mass, length))), integrator)
    amplitude = 0.01  # rad
    state = SimState(np.array([-math.pi / 2 + amplitude]), np.zeros(1))
    dt, times, angles = 1e-3, [0.0], [amplitude]
    for _ in range(round(4.0 / dt)):  # ~2.2 periods
        state = sim.step(state, np.zeros(1), dt)
        times.append(state.t)
        angles.append(state.q[0] + math.pi / 2)
    crossings = crossing_times(np.array(times), np.array(angles))
    assert len(crossings) >= 2
    period = crossings[1] - crossings[0]
    expected = 2.0 * math.pi * math.sqrt(length / G)  # 1.794 s
    # Deviations from 2π√(L/g): finite amplitude T0·θ0²/16 = 6e-6 relative; symplectic Euler's
    # phase error (ω dt)²/24 = 2e-7; linear interpolation at a zero crossing (where the
    # curvature vanishes) < 1e-8 s. A 1e-4 relative band holds all of them and fails a wrong
    # inertia (the point-mass mL² vs a rod's mL²/3 would be 42 % off) or a wrong g.
    assert period == pytest.approx(expected, rel=1e-4)


def test_damping_decay_rate_matches_closed_form():
    length, mass, damping = 1.0, 1.0, 0.2  # I = m L^2 = 1 kg m^2
    sim = Simulator(RobotDynamics(load_model(urdf_xml=pendulum_urdf(mass, length))), 'rk4',
                    damping=damping)
    state = SimState(np.array([-math.pi / 2 + 0.01]), np.zeros(1))
    dt, peaks, previous, times = 1e-3, [], None, []
    for _ in range(round(6.0 / dt)):
        state = sim.step(state, np.zeros(1), dt)
        if previous is not None and previous > 0.0 >= state.v[0]:
            peaks.append(state.q[0] + math.pi / 2)
            times.append(state.t)
        previous = state.v[0]
    assert len(peaks) >= 2
    # Linear damped oscillator I θ̈ + d θ̇ + m g L θ = 0: amplitude ∝ exp(-d t / (2 I)).
    measured_rate = math.log(peaks[0] / peaks[1]) / (times[1] - times[0])
    # The peak sampling error is a fraction dt/T of a period (5e-4) in time and O((ω dt)²) in
    # amplitude, so 1 % is ample; a damping applied twice or not at all is off by 100 %.
    assert measured_rate == pytest.approx(damping / (2.0 * mass * length ** 2), rel=1e-2)


def test_end_stops_hold_a_joint_on_its_limit():
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    q, v = apply_end_stops(np.array([1.2, 0.5]), np.array([2.0, -3.0]), lower, upper)
    np.testing.assert_array_equal(q, [1.0, 0.5])
    np.testing.assert_array_equal(v, [0.0, -3.0])  # the free joint keeps its velocity
    # Leaving the stop (velocity back into the range) is allowed.
    q, v = apply_end_stops(np.array([-1.1, 0.0]), np.array([0.4, 0.0]), lower, upper)
    np.testing.assert_array_equal(q, [-1.0, 0.0])
    np.testing.assert_array_equal(v, [0.4, 0.0])


def test_falling_pendulum_rests_on_its_end_stop():
    dynamics = RobotDynamics(load_model(urdf_xml=pendulum_urdf(1.0, 1.0)))
    limits = (np.array([-0.5]), np.array([0.5]))
    sim = Simulator(dynamics, 'semi_implicit', position_limits=limits)
    state = sim.run(SimState(np.array([0.3]), np.zeros(1)), np.zeros(1), 1e-3, 1000)
    # Gravity pulls it down (θ decreasing) into the lower stop, where it stays at rest.
    assert state.q[0] == pytest.approx(-0.5, abs=1e-12)
    assert abs(state.v[0]) < 0.01 + 1e-12  # at most one step of g/L·dt of fresh velocity


def test_bad_inputs_are_refused():
    dynamics = RobotDynamics(load_model(urdf_xml=pendulum_urdf(1.0, 1.0)))
    with pytest.raises(ValueError, match='integrator'):
        Simulator(dynamics, 'euler')
    with pytest.raises(ValueError, match='damping'):
        Simulator(dynamics, 'rk4', damping=-1.0)
    sim = Simulator(dynamics, 'rk4')
    state = SimState(np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match='tau'):
        sim.step(state, [math.nan], 1e-3)
    with pytest.raises(ValueError, match='tau'):
        sim.step(state, [1.0, 2.0], 1e-3)
