"""The node applies the calibration's ``torque_offsets`` (issue 14), on a real DynamicsNode.

A simulated UR5 whose drives report a constant offset per joint on top of the "true" robot's
torques (the nominal URDF with perturbed inertias and added friction,
:func:`robot_dynamics_ros.tools.true_robot.perturbed_urdf`) is recorded along an excitation
(exact true torques + offsets + N(0, 0.1²) noise, CSV) and calibrated by the real CLI
(``robot-dynamics identify ur5 rec.csv --model full --offsets -o DIR``). The node is started
with ``config/ur5.yaml`` and the written ``DIR/calibration.yaml``; the same robot's held-out
states then arrive on ``joint_states`` and ``~/residual`` is read:

* with the calibration's ``torque_offsets`` the residual is the sensor noise (per-joint RMS
  <= 2 × 0.1 N·m, the issue's criterion for calibrated predictions);
* with ``torque_offsets`` cleared at runtime (``[]`` = 0) it is the offset (the identified
  value exactly, per message: the same efforts are sent again, so the difference of the two
  residuals is ``o`` up to rounding, 1e-9 N·m on torques below 100 N·m);
* wrong length and NaN are refused at runtime with the reason; the old values stay in force
  (the next residual is bitwise the one before).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest
import ros_test_utils

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.excitation import (
    ExcitationOptions,
    design_excitation,
    sample_trajectory,
)
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.tools import cli
from robot_dynamics_ros.tools.full_identification_cli import flat_parameters
from robot_dynamics_ros.tools.true_robot import perturbed_urdf

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
NOISE = 0.1  # N m, effort sensor noise of the simulated drives
#: The drives' constant offsets (N m): each >= 4 × NOISE, so a residual without them is not noise.
DRIVE_OFFSETS = np.array([0.6, -0.5, 0.4, -0.4, 0.5, -0.6])
SAME_DOUBLES = 1e-9  # N m: two residuals of the same message differ by o, up to rounding


@pytest.fixture(scope="module")
def calibrated_ur5(tmp_path_factory):
    """(calibration dir, held-out (q, q̇, measured effort) rows) of the simulated UR5."""
    nominal = load_model(robot="ur5")
    truth = RobotDynamics(load_model(urdf_xml=perturbed_urdf(nominal.urdf_xml, seed=3)))
    names = truth.joint_names
    excitation = design_excitation(RobotDynamics(nominal),
                                   ExcitationOptions(candidates=8, iterations=40, seed=1))
    times, q, v, a = sample_trajectory(excitation.trajectory, 100.0)
    rng = np.random.default_rng(5)
    efforts = truth.inverse_dynamics_batch(q, v, a) + DRIVE_OFFSETS  # the drives' offsets
    efforts += rng.normal(0.0, NOISE, efforts.shape)
    directory = tmp_path_factory.mktemp("ur5_offsets")
    header = ["t"] + [f"{n}.{k}" for n in names for k in ("position", "velocity", "effort")]
    columns = [times] + [x[:, j] for j in range(len(names)) for x in (q, v, efforts)]
    np.savetxt(directory / "rec.csv", np.column_stack(columns), delimiter=",",
               header=",".join(header), comments="")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = cli.main(["identify", "ur5", str(directory / "rec.csv"), "--model", "full",
                           "--offsets", "-o", str(directory / "calibration")])
    assert status == 0, stdout.getvalue()
    # Held-out states (the last quarter of the excitation, which the fit did not see), every
    # 4th sample, reported by the drives at that q, q̇ with q̈ = 0 (the node's residual takes
    # q̈ = 0 without residual.acceleration_filter): true torque + offset + noise.
    held_out = slice(int(0.75 * len(times)), None, 4)
    q_held, v_held = q[held_out], v[held_out]
    measured = truth.inverse_dynamics_batch(q_held, v_held, np.zeros_like(q_held))
    measured += DRIVE_OFFSETS + rng.normal(0.0, NOISE, measured.shape)
    return directory / "calibration", list(zip(q_held, v_held, measured, strict=True))


def test_calibration_offsets_take_the_residual_to_the_noise(calibrated_ur5, ros_rig):
    directory, rows = calibrated_ur5
    identified = np.array(flat_parameters(
        (directory / "calibration.yaml").read_text())["torque_offsets"])
    # The fit found the drives' offsets (std ~0.01 N m from ~600 samples at 0.1 N m noise).
    np.testing.assert_allclose(identified, DRIVE_OFFSETS, rtol=0, atol=0.05)
    rig = ros_rig([ROOT / "config" / "ur5.yaml", directory / "calibration.yaml"],
                  rig_type=ros_test_utils.ResidualRig)
    dynamics = rig.node.serving_model.dynamics
    assert dynamics.loaded.source == str(directory / "ur5_calibrated.urdf")
    np.testing.assert_array_equal(dynamics.torque_offsets, identified)  # as written, in order

    with_offsets = rig.residuals_of(rows)
    rms_with = np.sqrt(np.mean(with_offsets ** 2, axis=0))
    assert (rms_with <= 2.0 * NOISE).all(), rms_with

    # Bad values at runtime: refused with the reason, the calibration stays in force.
    refused = rig.set("torque_offsets", [0.1] * 5)
    assert not refused.successful
    assert "torque_offsets needs 6 values" in refused.reason, refused.reason
    refused = rig.set("torque_offsets", [0.1, float("nan"), 0.0, 0.0, 0.0, 0.0])
    assert not refused.successful
    assert "torque_offsets must be finite" in refused.reason, refused.reason
    np.testing.assert_array_equal(rig.node.get_parameter("torque_offsets").value, identified)
    np.testing.assert_array_equal(rig.residual_of(*rows[0]), with_offsets[0])

    # Cleared at runtime: the residual is the offset again, not the noise.
    assert rig.set("torque_offsets", []).successful
    without_offsets = rig.residuals_of(rows)
    np.testing.assert_allclose(without_offsets - with_offsets, np.tile(identified, (len(rows), 1)),
                               rtol=0, atol=SAME_DOUBLES)
    rms_without = np.sqrt(np.mean(without_offsets ** 2, axis=0))
    assert (rms_without >= 0.8 * np.abs(DRIVE_OFFSETS)).all(), rms_without
    assert (rms_without >= 3.0 * rms_with).all(), (rms_without, rms_with)
