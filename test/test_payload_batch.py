"""Batched dynamics with a payload, in the core, against the numpy oracle.

:meth:`RobotDynamics.forward_dynamics_batch` and ``inverse_dynamics_batch`` run on a pool of
model copies (``pin.ModelPool``); a payload changes the model's inertias, so the batch must see
it (and see its removal). The oracle (``reference_dynamics``) gets the payload as a link welded
to the payload frame (``urdf_factory.attach_payload``), and its forward dynamics solves with its
own ``M`` and ``h``. UR5 (``abaInParallel`` path) and the Panda with its mimic finger (coupled
path). Tolerances as in ``test_reference_rnea``: torques ``1e-9 (1 + |τ|)``, accelerations
``1e-12 cond(M) (1 + |q̈|)``.
"""

import numpy as np
import pytest
import reference_dynamics as rd
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload

CASES = {
    "ur5": Payload(2.5, (0.01, 0.02, 0.06), (0.006, 0.0005, 0.0, 0.007, 0.0, 0.004), "tool0"),
    "panda": Payload(1.5, (0.02, -0.01, 0.09), (0.004, 0.0, 0.0, 0.005, 0.0, 0.003),
                     "panda_hand"),
}
POINTS = 6


def oracle(loaded, payload: Payload | None) -> rd.ReferenceRobot:
    urdf = loaded.urdf_xml if payload is None else uf.attach_payload(
        loaded.urdf_xml, payload.frame, payload.mass, payload.com, payload.inertia)
    return rd.ReferenceRobot.from_urdf(urdf, mimic=True)


def check_batches(dynamics: RobotDynamics, reference: rd.ReferenceRobot, q, v, tau, threads):
    assert list(dynamics.joint_names) == reference.joint_names
    accelerations = dynamics.forward_dynamics_batch(q, v, tau, threads)
    for row in range(len(q)):
        expected = reference.forward_dynamics(q[row], v[row], tau[row])
        cond = np.linalg.cond(reference.mass_matrix(q[row]))
        np.testing.assert_allclose(accelerations[row], expected, rtol=0,
                                   atol=1e-12 * cond * (1.0 + np.abs(expected).max()))
    torques = dynamics.inverse_dynamics_batch(q, v, accelerations, threads)
    expected_torques = (reference.inverse_dynamics_batch(q, v, accelerations)
                        + reference.friction_torques(v))
    np.testing.assert_allclose(torques, expected_torques, rtol=0,
                               atol=1e-9 * (1.0 + np.abs(expected_torques).max()))
    np.testing.assert_allclose(torques, tau, rtol=0, atol=1e-8 * (1.0 + np.abs(tau).max()))


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("robot", sorted(CASES))
def test_batches_carry_the_payload_and_lose_it_when_removed(robot, threads):
    loaded = load_model(robot=robot)
    payload = CASES[robot]
    dynamics = RobotDynamics(loaded)
    rng = np.random.default_rng(31)
    dof = dynamics.dof
    q, v = rng.uniform(-1.5, 1.5, (POINTS, dof)), rng.uniform(-1.0, 1.0, (POINTS, dof))
    tau = rng.uniform(-10.0, 10.0, (POINTS, dof))
    without, with_payload = oracle(loaded, None), oracle(loaded, payload)
    check_batches(dynamics, without, q, v, tau, threads)  # builds the batch model pool
    dynamics.set_payload(payload)
    check_batches(dynamics, with_payload, q, v, tau, threads)
    difference = (with_payload.forward_dynamics(q[0], v[0], tau[0])
                  - without.forward_dynamics(q[0], v[0], tau[0]))
    assert np.abs(difference).max() > 0.1  # the payload is visible in the accelerations
    dynamics.set_payload(None)
    check_batches(dynamics, without, q, v, tau, threads)
