"""Time ``forward_dynamics_batch`` and ``inverse_dynamics_batch`` per point (no ROS, no asserts).

Usage: ``.venv/bin/python bench/batch_dynamics.py [--repeats 15] [--threads 1]``.

Cases: the Panda with its fingers locked at 0.02 m (7 joints, the ABA fast path), the UR5
(6 joints), and the Panda with free fingers (mimic follower: the coupled CRBA + Cholesky path),
each with the URDF's own friction and with viscous + Coulomb friction on every joint. States
are seeded uniform draws (positions in ±1 rad, velocities and accelerations in ±1); torques for
forward dynamics are the model's own inverse dynamics of those states. Each figure is the
smallest over ``--repeats`` calls of the process CPU time / points, in µs per point: on a shared
machine the CPU time of a single-threaded call is not inflated by waiting for a core, and the
minimum drops the calls that other processes' cache traffic slowed down (``timeit``'s advice).
With ``--threads`` above 1 the CPU time is summed over the threads.
"""

from __future__ import annotations

import argparse
from functools import partial
import time

import numpy as np

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model

CASES = {
    "panda (fingers locked)": dict(robot="panda", locked_joints={"panda_finger_joint1": 0.02}),
    "ur5": dict(robot="ur5"),
    "panda (mimic fingers)": dict(robot="panda"),
}
SIZES = (1000, 10000)


def _best_us_per_point(call, points: int, repeats: int) -> float:
    call()  # warm-up: model pool, caches
    samples = []
    for _ in range(repeats):
        start = time.process_time()
        call()
        samples.append((time.process_time() - start) / points * 1e6)
    return min(samples)


def main() -> None:
    """Print one table row per case, friction setting and batch size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    print(f"{'case':26s} {'friction':9s} {'points':>6s} {'FD µs/pt':>9s} {'ID µs/pt':>9s}")
    for label, kwargs in CASES.items():
        for friction in ("urdf", "all"):
            dynamics = RobotDynamics(load_model(**kwargs))
            if friction == "all":
                for name in dynamics.joint_names:
                    dynamics.set_friction(name, viscous=0.3, coulomb=0.5)
            rng = np.random.default_rng(0)
            for points in SIZES:
                q, v, a = (rng.uniform(-1.0, 1.0, (points, dynamics.dof)) for _ in range(3))
                tau = dynamics.inverse_dynamics_batch(q, v, a)
                fd = _best_us_per_point(
                    partial(dynamics.forward_dynamics_batch, q, v, tau, args.threads),
                    points, args.repeats)
                inverse = _best_us_per_point(
                    partial(dynamics.inverse_dynamics_batch, q, v, a, args.threads),
                    points, args.repeats)
                print(f"{label:26s} {friction:9s} {points:6d} {fd:9.3f} {inverse:9.3f}")


if __name__ == "__main__":
    main()
