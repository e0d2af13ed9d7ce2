"""``identify --offsets --scales -o`` writes what a real DynamicsNode then serves (issue 14).

A UR5 carrying 4 kg on ``tool0`` whose drives scale the joint torque by 0.9-1.1 and add an
offset per joint holds 40 still poses; its efforts (the truth written out here as
``s * τ + o`` with ``τ`` the nominal UR5's inverse dynamics with the payload, plus N(0, 0.05²)
noise) are recorded to a real rosbag2 (MCAP, ``core.recording.write_rosbag``). The real CLI
``robot-dynamics identify ur5 BAG --frame tool0 --offsets --scales -o params.yaml`` fits them;
a DynamicsNode is started with ``config/ur5.yaml`` and that file, and 30 other still poses of
the same robot (held out: never seen by the fit) arrive on ``joint_states``:

* with the file, ``~/residual`` is the sensor noise (per-joint RMS <= 2 × 0.05 N m);
* ``shoulder_pan_joint``'s axis is vertical: its torque at rest is 0 in every pose, so its scale
  is not identifiable; the file holds the neutral 1 for it (and says so), which changes no
  prediction at rest;
* a scale of 0 at runtime is refused with the reason and the identified scales stay (the next
  residual is bitwise the one before);
* with ``torque_scales`` cleared at runtime the residual of each message grows by exactly
  ``(s − 1) ⊙ τ`` (up to rounding: 1e-9 N m on torques below 200 N m), the scale error;
* with the payload, offsets and scales all cleared (the node without the file) the residual is
  tens of times the noise.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
import ros_test_utils
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.core.recording import write_rosbag
from robot_dynamics_ros.tools import cli

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
NOISE = 0.05  # N m, effort sensor noise of the simulated drives
PAYLOAD = Payload(4.0, (0.04, -0.05, 0.07), frame="tool0")
#: The drives' torque scales; shoulder_pan_joint's is not identifiable at rest (see above).
DRIVE_SCALES = np.array([1.1, 0.92, 1.08, 0.9, 1.1, 0.9])
DRIVE_OFFSETS = np.array([0.4, -0.5, 0.3, -0.3, 0.2, -0.25])  # N m
SAME_DOUBLES = 1e-9  # N m: two residuals of the same message differ by (s − 1) τ, rounding


def _still_poses(dynamics, count, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.5, 2.5, (count, dynamics.dof))


@pytest.fixture(scope="module")
def identified_ur5(tmp_path_factory):
    """(params.yaml, CLI report, held-out rows (q, q̇ = 0, measured), true joint torques)."""
    carrying = RobotDynamics(load_model(robot="ur5"))
    carrying.set_payload(PAYLOAD)
    names = carrying.joint_names
    rng = np.random.default_rng(7)

    def measured_at(q):
        still = np.zeros_like(q)
        joint_torques = carrying.inverse_dynamics_batch(q, still, still)
        efforts = DRIVE_SCALES * joint_torques + DRIVE_OFFSETS  # the drives, written out
        return efforts + rng.normal(0.0, NOISE, efforts.shape), joint_torques

    poses = np.repeat(_still_poses(carrying, 40, seed=1), 8, axis=0)  # 8 samples per pose
    efforts, _ = measured_at(poses)
    directory = tmp_path_factory.mktemp("ur5_scales")
    stamps = np.round((100.0 + np.arange(len(poses)) / 50.0) * 1e9)
    bag = write_rosbag(directory / "still_bag", names, stamps, poses, np.zeros_like(poses),
                       efforts, storage="mcap")
    params = directory / "params.yaml"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = cli.main(["identify", "ur5", str(bag), "--frame", "tool0", "--offsets",
                           "--scales", "-o", str(params)])
    assert status == 0, stdout.getvalue()
    held_out = _still_poses(carrying, 30, seed=2)
    measured, joint_torques = measured_at(held_out)
    rows = list(zip(held_out, np.zeros_like(held_out), measured, strict=True))
    return params, stdout.getvalue(), rows, joint_torques


def _rms(residuals):
    return np.sqrt(np.mean(residuals ** 2, axis=0))


def test_identified_scales_and_offsets_take_the_residual_to_the_noise(identified_ur5, ros_rig):
    params, report, rows, joint_torques = identified_ur5
    written = yaml.safe_load(params.read_text())["robot_dynamics"]["ros__parameters"]
    scales, offsets = np.array(written["torque_scales"]), np.array(written["torque_offsets"])
    # shoulder_pan_joint: not identifiable, written as the neutral 1, and said so
    assert scales[0] == 1.0
    assert "not identifiable, written as 1.0: shoulder_pan_joint" in params.read_text()
    assert ("torque_scales: not identifiable for shoulder_pan_joint: written as 1 (no "
            "correction)") in report
    # ~320 samples at 0.05 N m noise on torques of 1-100 N m: std of a scale <= ~0.003 (wrist
    # joints), of an offset ~0.005 N m; the bounds are > 5 sigma.
    np.testing.assert_allclose(scales[1:], DRIVE_SCALES[1:], rtol=0, atol=0.015)
    np.testing.assert_allclose(offsets, DRIVE_OFFSETS, rtol=0, atol=0.03)
    assert written["payload"]["mass"] == pytest.approx(PAYLOAD.mass, abs=0.05)

    rig = ros_rig([ROOT / "config" / "ur5.yaml", params], rig_type=ros_test_utils.ResidualRig)
    dynamics = rig.node.serving_model.dynamics
    np.testing.assert_array_equal(dynamics.torque_scales, scales)  # as written, in order
    np.testing.assert_array_equal(dynamics.torque_offsets, offsets)

    with_file = rig.residuals_of(rows)
    rms_with = _rms(with_file)
    assert (rms_with <= 2.0 * NOISE).all(), rms_with

    # A scale of 0 at runtime: refused with the reason, the identified scales stay in force.
    refused = rig.set("torque_scales", [1.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    assert not refused.successful
    assert "torque_scales values must be > 0" in refused.reason, refused.reason
    np.testing.assert_array_equal(rig.node.get_parameter("torque_scales").value, scales)
    np.testing.assert_array_equal(rig.residual_of(*rows[0]), with_file[0])

    # Scales cleared: each residual grows by exactly the scale error (s − 1) ⊙ τ, where τ is
    # the served model's joint torque (payload included) at the message's state.
    assert rig.set("torque_scales", []).successful
    without_scales = rig.residuals_of(rows)
    unscaled = rig.node.serving_model.dynamics  # the model rebuilt with s = 1: g(q) + o
    served_torques = np.array([unscaled.holding_torques(q) - offsets for q, _, _ in rows])
    assert np.abs(served_torques).max() < 200.0  # the premise of SAME_DOUBLES
    np.testing.assert_allclose(without_scales - with_file, (scales - 1.0) * served_torques,
                               rtol=0, atol=SAME_DOUBLES)
    rms_without_scales = _rms(without_scales)
    assert (rms_without_scales[1:] >= 3.0 * rms_with[1:]).all(), (rms_without_scales, rms_with)
    # (the true joint torques agree: the fit's payload is the robot's, within its std)
    np.testing.assert_allclose(served_torques, joint_torques, rtol=0, atol=0.1)

    # Without the file (payload, offsets and scales all cleared): far from the noise.
    assert rig.set("torque_offsets", []).successful
    assert rig.set("payload.mass", 0.0, Parameter.Type.DOUBLE).successful
    without_file = rig.residuals_of(rows)
    rms_without_file = _rms(without_file)
    assert (rms_without_file[1:] >= 10.0 * rms_with[1:]).all(), (rms_without_file, rms_with)
    print("residual RMS per joint [N m]: with the file", np.round(rms_with, 4),
          "scales cleared", np.round(rms_without_scales, 4),
          "without the file", np.round(rms_without_file, 4))
