"""Payload identification: a known payload is recovered from real rosbag2 recordings.

Joint states are synthesised on the Panda (fingers locked) with a known payload on panda_hand:
30 still poses (0.4 s each at 50 Hz) joined by quintic moves (true q, qd, qdd), efforts =
inverse dynamics of the robot WITH the payload, computed by the independent numpy oracle
(``reference_dynamics``) on the URDF with the payload welded to the hand as a link
(``urdf_factory.attach_payload``), never by the package under test, then noise (position
1e-4 rad, velocity 1e-3 rad/s, effort 0.05 N m, a typical joint-torque sensor). The messages
are written as real rosbag2 files (sqlite3 and MCAP, ``rosbags.rosbag2.Writer``) and
``robot-dynamics identify`` runs on them.
"""

import json
from pathlib import Path
import subprocess

import numpy as np
import pytest
import reference_dynamics as rd
import ros_test_utils
from urdf_factory import attach_payload
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.identification import (
    IdentificationOptions,
    identify_payload,
    payload_parameters,
    payload_regressor,
)
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.core.recording import (
    JointRecording,
    RecordingError,
    read_recording,
    write_rosbag,
)
from robot_dynamics_ros.server.settings import settings_from_values
from robot_dynamics_ros.tools import cli

ROOT = Path(__file__).resolve().parents[1]
LOCK = ["--lock", "panda_finger_joint1=0.02"]
FRAME = "panda_hand"
TRUE_PAYLOAD = Payload(1.5, (0.02, -0.01, 0.09), (0.004, 0.0, 0.0, 0.005, 0.0, 0.003), FRAME)
EFFORT_NOISE = 0.05  # N m
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
LOCKED = {"panda_finger_joint1": 0.02}


def oracle(loaded, payload: Payload | None = None) -> rd.ReferenceRobot:
    """The numpy RNEA of the raw Panda URDF (fingers locked), ``payload`` welded on as a link."""
    urdf = loaded.urdf_xml if payload is None else attach_payload(
        loaded.urdf_xml, payload.frame, payload.mass, payload.com, payload.inertia)
    reference = rd.ReferenceRobot.from_urdf(urdf, mimic=True, locked_joints=LOCKED)
    assert tuple(reference.joint_names) == RobotDynamics(loaded).joint_names
    return reference


@pytest.fixture(scope="module")
def panda():
    return load_model(robot="panda", locked_joints=LOCKED)


def synthesise(loaded, poses, hold=20, move=25, rate=50.0, offsets=0.0, seed=1):
    """(t, q, qd, effort) with noise, the robot carrying TRUE_PAYLOAD; arrays (N, 7)."""
    rng = np.random.default_rng(seed)
    truth = oracle(loaded, TRUE_PAYLOAD)
    q_rows, v_rows, a_rows = [], [], []
    duration = move / rate
    for index, pose in enumerate(poses):
        q_rows += [pose] * hold
        v_rows += [np.zeros(7)] * hold
        a_rows += [np.zeros(7)] * hold
        if index + 1 < len(poses):
            step = poses[index + 1] - pose
            for s in np.arange(1, move) / move:  # quintic: rest to rest
                q_rows.append(pose + step * (10 * s**3 - 15 * s**4 + 6 * s**5))
                v_rows.append(step * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration)
                a_rows.append(step * (60 * s - 180 * s**2 + 120 * s**3) / duration**2)
    q, v, a = np.array(q_rows), np.array(v_rows), np.array(a_rows)
    effort = truth.inverse_dynamics_batch(q, v, a) + truth.friction_torques(v) + offsets
    times = np.arange(len(q)) / rate
    return (times, q + rng.normal(0, 1e-4, q.shape), v + rng.normal(0, 1e-3, v.shape),
            effort + rng.normal(0, EFFORT_NOISE, effort.shape))


def random_poses(loaded, count, seed=2):
    names = RobotDynamics(loaded).joint_names
    lower = np.array([loaded.limits[n].lower for n in names])
    upper = np.array([loaded.limits[n].upper for n in names])
    margin = 0.1 * (upper - lower)
    return np.random.default_rng(seed).uniform(lower + margin, upper - margin, (count, 7))


def write_bag(path, names, samples, storage):
    """A real rosbag2 of sensor_msgs/JointState on /joint_states (fingers in every message)."""
    times, q, v, effort = samples
    rows = len(q)
    return write_rosbag(path, [*names, *FINGERS], np.round((100.0 + times) * 1e9),
                        np.hstack([q, np.full((rows, 2), 0.02)]),
                        np.hstack([v, np.zeros((rows, 2))]),
                        np.hstack([effort, np.zeros((rows, 2))]), storage=storage)


@pytest.fixture(scope="module")
def recorded(panda, tmp_path_factory):
    """Bags of the 30-pose recording, keyed by storage, and the single-pose bag."""
    names = RobotDynamics(panda).joint_names
    directory = tmp_path_factory.mktemp("bags")
    poses = random_poses(panda, 30)
    samples = synthesise(panda, poses)
    bags = {storage: write_bag(directory / storage, names, samples, storage)
            for storage in ("sqlite3", "mcap")}
    bags["single_pose"] = write_bag(directory / "single", names,
                                    synthesise(panda, poses[:1], hold=300, seed=3), "mcap")
    return bags


def run_cli(capsys, *argv):
    status = cli.main(["identify", "panda", *map(str, argv), *LOCK, "--json"])
    return status, json.loads(capsys.readouterr().out)


def test_regressor_equals_the_torque_difference_the_payload_makes(panda):
    plain = RobotDynamics(panda)
    without, with_payload = oracle(panda), oracle(panda, TRUE_PAYLOAD)
    rng = np.random.default_rng(4)
    parameters = payload_parameters(TRUE_PAYLOAD)
    for _ in range(5):
        q, v, a = rng.uniform(-1.5, 1.5, (3, 7))
        difference = with_payload.inverse_dynamics(q, v, a) - without.inverse_dynamics(q, v, a)
        assert np.abs(difference).max() > 1.0  # 1.5 kg on the hand: visible
        # Regressor (pinocchio) and oracle (numpy RNEA): exact algorithms, agreement to
        # rounding (torques ~10 N m).
        np.testing.assert_allclose(payload_regressor(plain, FRAME, q, v, a) @ parameters,
                                   difference, rtol=0, atol=1e-10)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_identify_recovers_the_payload_from_a_rosbag(storage, recorded, tmp_path, capsys):
    output = tmp_path / "payload.yaml"
    status, report = run_cli(capsys, recorded[storage], "--frame", FRAME, "-o", output)
    assert status == 0, report["problems"]
    assert report["unidentifiable"] == []
    # Only still samples pass the quasi-static test (moves reach > 1 rad/s): of the 30 x 20,
    # those within ~3 samples of a move see its qdd through the 5-sample smoothing.
    assert 300 <= report["samples_used"] <= 600 < report["samples_total"]
    mass = report["parameters"]["mass"]
    # Noise 0.05 N m over ~400 x 7 torques, gravity lever arms ~0.3 m: sigma_m ~ 1e-3 kg. The
    # fit's own std must say so, and the error must be within 5 std (and 0.01 kg absolutely).
    assert 0 < mass["std"] < 5e-3
    assert abs(report["mass"] - TRUE_PAYLOAD.mass) < min(5 * mass["std"] + 1e-4, 0.01)
    # sigma(m c) ~ 4e-4 kg m -> com std ~0.3 mm; 2 mm is > 5 sigma.
    np.testing.assert_allclose(report["com"], TRUE_PAYLOAD.com, rtol=0, atol=2e-3)
    before, after = np.array(report["rms_before"]), np.array(report["rms_after"])
    # Without the payload the model is clearly wrong on joints 2-7 (joint 1's axis is vertical:
    # gravity never loads it); the least loaded, joint 7, sees m g |c_xy| <= 0.33 N m.
    assert (before[1:] > 3 * after[1:]).all() and before[1:4].min() > 10 * EFFORT_NOISE
    # After the fit only the noise is left: RMS of ~400 N(0, 0.05^2) values is 0.05 within
    # ~4 % (1 std); 25 % allows for the selection and position-noise effects.
    np.testing.assert_allclose(after, EFFORT_NOISE, rtol=0.25)

    settings = settings_from_values(_flat(output))
    assert settings.payload.frame == FRAME
    assert settings.payload.mass == pytest.approx(report["mass"], abs=1e-9)
    np.testing.assert_allclose(settings.payload.com, report["com"], atol=1e-9)
    assert settings.payload.inertia == (0.0,) * 6  # point mass: inertia was not fitted


@pytest.mark.parametrize("existing", [False, True], ids=["trailing slash", "existing directory"])
def test_identify_output_naming_a_directory_writes_payload_yaml_into_it(
        recorded, tmp_path, capsys, existing):
    """``-o out/`` is a directory: ``out/payload.yaml`` (it gave an error after the fit)."""
    directory = tmp_path / "out"
    if existing:
        directory.mkdir()
    output = str(directory) + ("" if existing else "/")
    status, report = run_cli(capsys, recorded["sqlite3"], "--frame", FRAME, "-o", output)
    assert status == 0, report["problems"]
    assert report["written"] == str(directory / "payload.yaml")
    assert settings_from_values(_flat(directory / "payload.yaml")).payload.frame == FRAME
    assert sorted(path.name for path in directory.iterdir()) == ["payload.yaml"]


def _flat(path):
    """The params file as a name -> value dict (``payload.mass`` ...), like rcl reads it."""
    tree = yaml.safe_load(Path(path).read_text())["robot_dynamics"]["ros__parameters"]
    return {f"payload.{key}": value for key, value in tree["payload"].items()}


def test_single_pose_reports_what_it_cannot_identify(recorded, tmp_path, capsys):
    output = tmp_path / "payload.yaml"
    status, report = run_cli(capsys, recorded["single_pose"], "--frame", FRAME, "-o", output)
    assert status == 3
    assert not output.exists()
    # One pose: gravity's direction in the hand frame never changes, so m*c along it cannot be
    # seen; the mass (the force along gravity) still can.
    unidentifiable = set(report["unidentifiable"])
    assert unidentifiable and unidentifiable <= {"first_moment.x", "first_moment.y",
                                                 "first_moment.z"}
    for name in unidentifiable:
        assert report["parameters"][name]["value"] is None
    assert None in report["com"]
    assert report["mass"] == pytest.approx(TRUE_PAYLOAD.mass, abs=0.05)
    assert report["payload_identified"] is False and report["problems"]


def test_console_script_identifies_offsets_from_mcap(panda, tmp_path, venv_bin, ros_env):
    names = RobotDynamics(panda).joint_names
    offsets = np.array([0.3, -0.5, 0.2, 0.4, -0.1, 0.25, -0.3])  # N m, drive zero errors
    samples = synthesise(panda, random_poses(panda, 20, seed=5), offsets=offsets, seed=6)
    bag = write_bag(tmp_path / "offsets", names, samples, "mcap")
    mcap_file = next(bag.glob("*.mcap"))  # a bare .mcap file is accepted too
    process, out, err = ros_test_utils.communicate_in_session(
        [str(venv_bin / "robot-dynamics"), "identify", "panda", str(mcap_file), "--frame",
         FRAME, "--offsets", "--json", *LOCK],
        ros_env, 60, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.returncode == 0, err
    report = json.loads(out)
    recovered = np.array([report["offsets"][name] for name in names])
    # ~200 samples per joint at 0.05 N m noise: offset std ~ 0.005 N m (mass correlation
    # raises it a little); 0.03 N m is > 5 sigma.
    np.testing.assert_allclose(recovered, offsets, rtol=0, atol=0.03)
    assert abs(report["mass"] - TRUE_PAYLOAD.mass) < 0.02
    np.testing.assert_allclose(report["com"], TRUE_PAYLOAD.com, rtol=0, atol=3e-3)


def test_inertia_from_dynamic_motion_in_a_csv(panda, tmp_path):
    names = RobotDynamics(panda).joint_names
    times, q, v, effort = synthesise(panda, random_poses(panda, 12, seed=8), hold=2,
                                     move=240, rate=200.0, seed=9)
    header = ["t"] + [f"{n}.{f}" for n in names for f in ("position", "velocity", "effort")]
    columns = [times] + [a[:, j] for j in range(7) for a in (q, v, effort)]
    path = tmp_path / "motion.csv"
    np.savetxt(path, np.column_stack(columns), delimiter=",", header=",".join(header),
               comments="")
    recording = read_recording(path, names)
    result = identify_payload(RobotDynamics(panda), FRAME, recording,
                              IdentificationOptions(fit_inertia=True))
    assert result.unidentifiable == [] and result.payload is not None, result.problems
    assert result.mass == pytest.approx(TRUE_PAYLOAD.mass, abs=0.01)
    np.testing.assert_allclose(result.com, TRUE_PAYLOAD.com, rtol=0, atol=2e-3)
    # qdd comes from differentiated noisy velocities (errors in variables, not in the std):
    # 0.1 m * 1.5 kg payloads have inertias ~5e-3 kg m^2; 1e-3 kg m^2 is what 200 Hz data
    # with 1e-3 rad/s velocity noise supports.
    np.testing.assert_allclose(result.inertia, TRUE_PAYLOAD.inertia, rtol=0, atol=1e-3)


def test_samples_that_repeat_a_time_are_dropped_and_counted(panda, tmp_path, capsys):
    """A repeated time (a republished message) keeps the first sample; the fit is unchanged.

    Two samples 0 s apart made ``numpy.gradient`` divide by zero: inf/nan velocities and
    accelerations, RuntimeWarnings on stderr, and a misleading verdict ("4 of 1296 samples
    used", or "0 fit samples: record at least 27 samples" with ``--model full``).
    """
    names = RobotDynamics(panda).joint_names
    times, q, v, effort = synthesise(panda, random_poses(panda, 12, seed=8), hold=2,
                                     move=240, rate=200.0, seed=9)
    rows = np.column_stack([times] + [a[:, j] for j in range(7) for a in (q, v, effort)])
    header = ",".join(["t"] + [f"{n}.{f}" for n in names
                               for f in ("position", "velocity", "effort")])
    clean, repeated = tmp_path / "clean.csv", tmp_path / "repeated.csv"
    np.savetxt(clean, rows, delimiter=",", header=header, comments="")
    copies = rows[::10].copy()
    copies[1::2, 1:] += 0.5  # every other repeat carries other values: the first one is kept
    # Each copy right after its sample, as a republished message comes.
    np.savetxt(repeated, np.insert(rows, np.arange(0, rows.shape[0], 10) + 1, copies, axis=0),
               delimiter=",", header=header, comments="")
    reference, recording = read_recording(clean, names), read_recording(repeated, names)
    assert recording.repeated_times == copies.shape[0] and reference.repeated_times == 0
    assert (np.diff(recording.times) > 0).all()
    for field in ("times", "positions", "velocities", "efforts"):
        np.testing.assert_array_equal(getattr(recording, field), getattr(reference, field))
    options = IdentificationOptions(fit_inertia=True)
    fitted = identify_payload(RobotDynamics(panda), FRAME, recording, options)
    expected = identify_payload(RobotDynamics(panda), FRAME, reference, options)
    assert fitted.payload is not None and fitted.mass == expected.mass
    status, report = run_cli(capsys, repeated, "--frame", FRAME, "--inertia")
    assert status == 0 and report["repeated_times"] == copies.shape[0]
    assert report["mass"] == expected.mass


def _motion_csv(panda, path, edit=None):
    """The dynamic-motion recording of the tests above as a CSV; ``edit(rows)`` first."""
    names = RobotDynamics(panda).joint_names
    times, q, v, effort = synthesise(panda, random_poses(panda, 12, seed=8), hold=2,
                                     move=240, rate=200.0, seed=9)
    rows = np.column_stack([times] + [a[:, j] for j in range(7) for a in (q, v, effort)])
    if edit is not None:
        rows = edit(rows)
    header = ",".join(["t"] + [f"{n}.{f}" for n in names
                               for f in ("position", "velocity", "effort")])
    np.savetxt(path, rows, delimiter=",", header=header, comments="")
    return names


def test_samples_a_rounding_error_apart_count_as_one_time(panda, tmp_path):
    """A copy 4.4e-16 s (or 1e-12 s) after its sample is the same time, not a 1e15 rad/s² step.

    Exact repeats were dropped, but a copy whose time differed by float rounding stayed:
    ``numpy.gradient`` over that step gave velocities of 8e15 rad/s and ``--model full``
    wrote a calibration worse than the nominal model, exit 0. Steps under
    ``MIN_STEP_FRACTION`` of the median step now count as the same time.
    """
    def near_copies(rows):
        copies = rows[::10].copy()
        copies[::2, 0] = np.nextafter(copies[::2, 0], np.inf)
        copies[1::2, 0] += 1e-12
        return np.insert(rows, np.arange(0, rows.shape[0], 10) + 1, copies, axis=0)
    names = _motion_csv(panda, tmp_path / "clean.csv")
    _motion_csv(panda, tmp_path / "near.csv", near_copies)
    reference = read_recording(tmp_path / "clean.csv", names)
    recording = read_recording(tmp_path / "near.csv", names)
    assert recording.repeated_times == reference.count // 10 + (reference.count % 10 > 0)
    for field in ("times", "positions", "velocities", "efforts"):
        np.testing.assert_array_equal(getattr(recording, field), getattr(reference, field))


def test_a_clock_that_jumps_back_is_refused(panda, tmp_path):
    """Times that go back by more than MAX_BACKWARD_STEPS median steps in the read order.

    Two recordings joined, or a clock reset: sorted by time, the samples of both interleave
    and every derivative crosses between them. Reversed rows (every step back by one) are
    only an order, and are read as before.
    """
    def jump_back(rows):
        rows = rows.copy()
        rows[500:, 0] -= 2.0
        return rows
    names = _motion_csv(panda, tmp_path / "back.csv", jump_back)
    with pytest.raises(RecordingError, match=r"time goes back by 1\.995 s at sample 500"):
        read_recording(tmp_path / "back.csv", names)
    _motion_csv(panda, tmp_path / "reversed.csv", lambda rows: rows[::-1])
    _motion_csv(panda, tmp_path / "clean.csv")
    reversed_read = read_recording(tmp_path / "reversed.csv", names)
    np.testing.assert_array_equal(reversed_read.times,
                                  read_recording(tmp_path / "clean.csv", names).times)


def test_still_poses_never_claim_an_inertia(panda):
    names = RobotDynamics(panda).joint_names
    times, q, v, effort = synthesise(panda, random_poses(panda, 8, seed=10), hold=20, move=1)
    still = JointRecording(times, names, q, np.zeros_like(v), effort, True, 0, "still")
    # Only still poses (qdd estimate 0 everywhere): gravity alone never shows an inertia, so
    # a request for the inertia gets the inertia listed as unidentifiable, and no payload.
    result = identify_payload(RobotDynamics(panda), FRAME, still,
                              IdentificationOptions(fit_inertia=True))
    assert {f"inertia_origin.{k}" for k in ("xx", "xy", "yy", "xz", "yz", "zz")} <= set(
        result.unidentifiable)
    assert result.inertia is None and result.payload is None
    assert result.mass == pytest.approx(TRUE_PAYLOAD.mass, abs=0.02)  # still identified


@pytest.mark.ros
def test_identified_yaml_is_a_params_file_the_node_serves(recorded, tmp_path, capsys,
                                                          ros_context):
    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    output = tmp_path / "payload.yaml"
    status, report = run_cli(capsys, recorded["mcap"], "--frame", FRAME, "-o", output)
    assert status == 0
    node = DynamicsNode(context=ros_context, cli_args=[
        "--ros-args", "--params-file", str(ROOT / "config" / "panda.yaml"),
        "--params-file", str(output)])
    try:
        served = node.serving_model
        assert served is not None and served.settings.payload is not None
        assert served.settings.payload.frame == FRAME
        assert served.settings.payload.mass == pytest.approx(report["mass"], abs=1e-9)
        np.testing.assert_allclose(served.settings.payload.com, report["com"], atol=1e-9)
        # The first model gets its payload at once (no ramp): the dynamics carries it.
        assert [p.mass for p, weight in served.dynamics.payloads if weight == 1.0] == [
            pytest.approx(report["mass"], abs=1e-9)]
    finally:
        node.destroy_node()
