"""Forward dynamics of huge or non-finite inputs says so, not "singular mass matrix" (issue 11).

A velocity of 1e308 overflows ``c(q, q̇)`` (quadratic in q̇) while ``M(q)`` is positive definite:
the error must name the input, for the ABA path (UR5) and the reduced Cholesky path of a model
with a mimic joint (Panda), single and batched.
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model


@pytest.mark.parametrize("robot", ["ur5", "panda"])  # ABA path, and the mimic (Cholesky) path
def test_a_huge_velocity_is_not_reported_as_a_singular_mass_matrix(robot):
    dynamics = RobotDynamics(load_model(robot=robot))
    q = np.full(dynamics.dof, 0.3)
    v = np.full(dynamics.dof, 1e308)
    with pytest.raises(DynamicsError) as error:
        dynamics.forward_dynamics(q, v, np.zeros(dynamics.dof))
    message = str(error.value)
    assert "singular" not in message
    assert "not finite" in message and "1e+308" in message
    with pytest.raises(DynamicsError) as batch_error:
        dynamics.forward_dynamics_batch(q[None], v[None], np.zeros((1, dynamics.dof)))
    assert "singular" not in str(batch_error.value) and "not finite" in str(batch_error.value)
    # a regular state still gives finite accelerations (the model is fine)
    assert np.isfinite(dynamics.forward_dynamics(q, np.zeros(dynamics.dof),
                                                 np.zeros(dynamics.dof))).all()


def test_a_nan_velocity_is_reported_as_a_non_finite_input():
    dynamics = RobotDynamics(load_model(robot="ur5"))
    v = np.zeros(dynamics.dof)
    v[2] = np.nan
    with pytest.raises(DynamicsError, match=r"input is not finite \(NaN or inf\)"):
        dynamics.forward_dynamics(np.zeros(dynamics.dof), v, np.zeros(dynamics.dof))
