"""End to end through ROS: sim_node plays the excitation, rosbag2, ``identify --model full``.

One robot (UR5, 6 s excitation, joint_states at 200 Hz in lockstep) to keep the run short;
``make calibrate-demo ROBOT=...`` runs the same on any robot. The demo's own verdict is checked
and its outputs are read back independently (bag, calibrated URDF, params file).
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import ros_test_utils

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.recording import read_recording
from robot_dynamics_ros.tools.full_identification_cli import flat_parameters

pytestmark = pytest.mark.ros

NOISE = 0.1  # N m, added to every recorded effort by the demo's recorder


@pytest.mark.timeout(300)  # ~20 s of CPU; lockstep stretches it on a busy machine
def test_calibration_demo_identifies_the_true_ur5_from_a_bag(tmp_path, ros_env):
    process, out, err = ros_test_utils.communicate_in_session(
        [sys.executable, "-m", "robot_dynamics_ros.tools.calibration_demo", "ur5", "-o",
         str(tmp_path), "--period", "6", "--noise", str(NOISE)],
        ros_env, 280, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.returncode == 0, out + err
    summary = json.loads((tmp_path / "summary.json").read_text())
    calibrated = np.array(summary["residual_rms_calibrated"])
    nominal = np.array(summary["residual_rms_nominal"])
    # The criteria: held-out RMS <= 2 x noise per joint, nominal >= 10 x worse.
    assert (calibrated <= 2 * NOISE).all(), calibrated
    assert np.sqrt(np.mean(nominal ** 2)) >= 10 * np.sqrt(np.mean(calibrated ** 2))
    # The noise the fit estimates is the noise the recorder added (plus the small
    # zero-order-hold mismatch of a 5 ms step): within -20 % / +60 %.
    assert all(0.8 * NOISE <= s <= 1.6 * NOISE for s in summary["noise_estimate"])

    # The bag holds the run: 6 s at 200 Hz, every joint, noisy efforts.
    names = RobotDynamics(load_model(robot="ur5")).joint_names
    recording = read_recording(tmp_path / "bag", names)
    assert recording.count == summary["samples"] >= 0.95 * 6 * 200
    assert recording.velocities_recorded
    # The calibrated URDF loads; the params file names it and has one value per joint.
    calibrated_model = load_model(urdf_path=tmp_path / "calibration" / "ur5_calibrated.urdf")
    assert calibrated_model.independent_joint_names == names
    values = flat_parameters((tmp_path / "calibration" / "calibration.yaml").read_text())
    assert values["urdf_path"].endswith("ur5_calibrated.urdf")
    for key in ("friction.viscous", "friction.coulomb", "armature", "torque_offsets"):
        assert len(values[key]) == len(names)
    # The true friction is in true.urdf: the calibrated URDF carries it within 10 %.
    true_model = load_model(urdf_path=tmp_path / "true.urdf")
    for joint in names:
        assert calibrated_model.urdf_damping[joint] == pytest.approx(
            true_model.urdf_damping[joint], rel=0.1)
        assert calibrated_model.urdf_friction[joint] == pytest.approx(
            true_model.urdf_friction[joint], rel=0.1)
