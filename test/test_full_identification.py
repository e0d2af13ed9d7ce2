"""Full-arm identification: regressor, base parameters, physical fit, excitation, calibrated URDF.

The end-to-end tests build a "true" robot (the nominal URDF with link masses ±15 %, centres of
mass ±2 cm, inertias ±30 % and rotated, viscous and Coulomb friction added:
:func:`robot_dynamics_ros.tools.true_robot.perturbed_urdf`), drive it along an optimised
excitation trajectory (exact inverse dynamics of the true model, or the core simulator under a
tracking controller), add Gaussian noise to the measured efforts, identify from the nominal
model, and predict the held-out last quarter of the recording.
"""

import json
import math
from pathlib import Path
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
import reference_dynamics as rd
import urdf_factory as uf
import yaml

from robot_dynamics_ros.core.base_parameters import ArmRegressor, base_parameters, random_states
from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.excitation import (
    ExcitationOptions,
    check_limits,
    design_excitation,
    sample_trajectory,
)
from robot_dynamics_ros.core.full_identification import (
    ArmIdentificationOptions,
    calibrated_model_urdf,
    identify_arm,
    node_parameters,
)
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.physical_parameters import (
    inertia_about_com,
    log_cholesky_from_parameters,
    log_cholesky_jacobian,
    parameters_from_inertia_about_com,
    parameters_from_log_cholesky,
    physical_violations,
    transformed_parameters,
)
from robot_dynamics_ros.core.recording import JointRecording
from robot_dynamics_ros.core.simulation import SimState, Simulator
from robot_dynamics_ros.server.settings import settings_from_values
from robot_dynamics_ros.tools import cli
from robot_dynamics_ros.tools.full_identification_cli import flat_parameters
from robot_dynamics_ros.tools.true_robot import perturbed_urdf

ROOT = Path(__file__).resolve().parents[1]
PANDA_LOCK = {"panda_finger_joint1": 0.02}
#: Robot, locked joints, injected effort noise (N m): Kinova is the lightest arm, so its
#: nominal-model error is smaller and the noise of its (better) sensors too.
ROBOTS = {"ur5": ({}, 0.1), "panda": (PANDA_LOCK, 0.1), "kinova": ({}, 0.05)}
FAST_EXCITATION = ExcitationOptions(candidates=8, iterations=40, seed=1)


def _overall(rms):
    return float(np.sqrt(np.mean(np.asarray(rms) ** 2)))


@pytest.fixture(scope="module")
def robots():
    """Name -> (nominal dynamics, true dynamics, excitation), built once."""
    built = {}
    for name, (lock, _) in ROBOTS.items():
        nominal = load_model(robot=name, locked_joints=lock)
        true = load_model(urdf_xml=perturbed_urdf(nominal.urdf_xml, seed=3), locked_joints=lock)
        dynamics = RobotDynamics(nominal)
        built[name] = (dynamics, RobotDynamics(true), design_excitation(dynamics,
                                                                        FAST_EXCITATION))
    return built


def synthetic_recording(nominal, truth, excitation, noise, rate=100.0, seed=5):
    """Exact true torques along the trajectory (q, qd exact), effort noise N(0, noise^2)."""
    times, q, v, a = sample_trajectory(excitation.trajectory, rate)
    efforts = truth.inverse_dynamics_batch(q, v, a)
    efforts = efforts + np.random.default_rng(seed).normal(0.0, noise, efforts.shape)
    return JointRecording(times, nominal.joint_names, q, v, efforts, True, 0, "synthetic")


# ---------------------------------------------------------------------- regressor
@pytest.mark.parametrize("name, lock", [("ur5", {}), ("panda", {}), ("panda", PANDA_LOCK),
                                        ("kinova", {})])
def test_regressor_times_parameters_is_inverse_dynamics(name, lock):
    # panda without locking has a mimic finger (folded by G^T), kinova continuous joints.
    dynamics = RobotDynamics(load_model(robot=name, locked_joints=lock))
    for joint, value in zip(dynamics.joint_names, np.linspace(0.01, 0.2, dynamics.dof),
                            strict=True):
        dynamics.set_friction(joint, viscous=10 * value, coulomb=5 * value)
        dynamics.set_armature(joint, value)
    regressor = ArmRegressor(dynamics)
    parameters = regressor.nominal_parameters()
    for q, v, a in zip(*random_states(dynamics, 5, seed=7), strict=True):
        # Same rigid-body algebra in two arrangements: agreement to rounding of ~100 N m.
        np.testing.assert_allclose(regressor.regressor(q, v, a) @ parameters,
                                   dynamics.inverse_dynamics(q, v, a), rtol=0, atol=1e-10)


def test_regressor_with_perturbed_parameters_matches_the_independent_oracle():
    # The true robot's URDF (re-written inertials, rpy 0) through the numpy-only oracle:
    # Y(q, qd, qdd) . pi_true = reference RNEA of that URDF (no friction in the oracle).
    nominal = load_model(robot="ur5")
    urdf = perturbed_urdf(nominal.urdf_xml, seed=11)
    truth = RobotDynamics(load_model(urdf_xml=urdf))
    regressor = ArmRegressor(truth)
    inertial = regressor.nominal_parameters()[:regressor.inertial_count]
    oracle = rd.ReferenceRobot.from_urdf(urdf)
    to_oracle = [truth.joint_names.index(n) for n in oracle.joint_names]
    for q, v, a in zip(*random_states(truth, 4, seed=2), strict=True):
        rows = regressor.regressor(q, v, a)[:, :regressor.inertial_count]
        expected = oracle.inverse_dynamics(q[to_oracle], v[to_oracle], a[to_oracle])
        np.testing.assert_allclose((rows @ inertial)[to_oracle], expected, rtol=0, atol=1e-9)


def test_planar_2r_base_parameters_match_the_closed_form():
    # Notes, Example 3: point masses m1, m2 at the ends of links L1, L2, gravity in the plane.
    m1, m2, l1, l2 = 1.3, 0.7, 0.5, 0.4
    dynamics = RobotDynamics(load_model(urdf_xml=uf.planar_2r_point_masses(m1, m2, l1, l2)))
    regressor = ArmRegressor(dynamics)
    parameters = regressor.nominal_parameters()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v, a = rng.uniform(-2, 2, (3, 2))
        closed = uf.planar_2r_closed_form(m1, m2, l1, l2, q, v, a).tau
        np.testing.assert_allclose(regressor.regressor(q, v, a) @ parameters, closed,
                                   rtol=0, atol=1e-10)
    basis = base_parameters(regressor)
    # Planar 2R with gravity in the plane: per link the moment about the joint axis and the two
    # first moments in the plane (link 1's absorbing m2: ZZ1 + m2 L1^2, MX1 + m2 L1) = 6;
    # viscous + Coulomb per joint = 4; armature of joint 2 (joint 1's is one column with ZZ1R).
    assert basis.rank == 11
    q, v, a = random_states(dynamics, 40, seed=9)
    stacked = regressor.stacked(q, v, a)
    np.testing.assert_allclose(stacked[:, basis.base_columns] @ basis.combination, stacked,
                               rtol=0, atol=1e-9)
    # The base parameter holding joint 1's armature is Iyy1 + m2 L1^2 + ... (axis -y): the
    # combination evaluated at the true parameters reproduces the closed-form ZZ1R value.
    beta = basis.combination @ parameters
    predicted = stacked[:, basis.base_columns] @ beta
    np.testing.assert_allclose(predicted, stacked @ parameters, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name, lock", [("ur5", {}), ("panda", PANDA_LOCK), ("xarm7", {})])
def test_base_parameters_reproduce_the_full_regressor_on_new_states(name, lock):
    dynamics = RobotDynamics(load_model(robot=name, locked_joints=lock))
    regressor = ArmRegressor(dynamics, fit_offsets=True)
    basis = base_parameters(regressor, seed=0)
    assert 0 < basis.rank < regressor.count
    stacked = regressor.stacked(*random_states(dynamics, 30, seed=123))
    reconstructed = stacked[:, basis.base_columns] @ basis.combination
    # Exact dependencies reproduce to rounding; the xArm7's micrometre-offset combination
    # (relative pivot 3.5e-6, below the 1e-4 tolerance) leaves ~1e-5 of a column.
    scale = np.abs(stacked).max()
    assert np.abs(reconstructed - stacked).max() < 1e-4 * scale
    # Least change back to full parameters keeps B.pi = beta.
    nominal = regressor.nominal_parameters()
    beta = basis.combination @ nominal * 1.1
    np.testing.assert_allclose(basis.combination @ basis.to_full(beta, nominal), beta,
                               rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------- physical parameters
def test_log_cholesky_round_trip_and_jacobian():
    rng = np.random.default_rng(0)
    for _ in range(5):
        theta = rng.normal(scale=0.5, size=10)
        parameters = parameters_from_log_cholesky(theta)
        assert physical_violations(parameters) == []
        np.testing.assert_allclose(log_cholesky_from_parameters(parameters), theta, atol=1e-12)
        step = 1e-6
        numeric = np.column_stack([
            (parameters_from_log_cholesky(theta + step * e)
             - parameters_from_log_cholesky(theta - step * e)) / (2 * step)
            for e in np.eye(10)])
        # central differences: error ~ step^2 x third derivative ~ 1e-12 x O(10)
        np.testing.assert_allclose(log_cholesky_jacobian(theta), numeric, atol=1e-8)


def test_parameter_transforms_match_pinocchio():
    # The numpy pseudo-inertia transform replaced pin.Inertia / SE3.act in the identification
    # core: both are exact algebra, so they agree to rounding (values O(1): atol 1e-12).
    rng = np.random.default_rng(11)
    for _ in range(5):
        mass, com = rng.uniform(0.1, 3.0), rng.normal(size=3)
        factor = rng.normal(size=(3, 3))
        inertia = factor @ factor.T
        reference = pin.Inertia(mass, com, inertia)
        parameters = parameters_from_inertia_about_com(mass, com, inertia)
        np.testing.assert_allclose(parameters, reference.toDynamicParameters(), atol=1e-12)
        placement = pin.SE3.Random()
        np.testing.assert_allclose(
            transformed_parameters(parameters, placement.homogeneous),
            placement.act(reference).toDynamicParameters(), atol=1e-12)
        back = inertia_about_com(
            transformed_parameters(parameters, np.linalg.inv(placement.homogeneous)))
        local = placement.actInv(reference)
        np.testing.assert_allclose(back[0], local.mass, atol=1e-12)
        np.testing.assert_allclose(back[1], local.lever, atol=1e-12)
        np.testing.assert_allclose(back[2], local.inertia, atol=1e-12)


def test_robot_dynamics_regressor_faces_fold_mimic_joints():
    # panda unlocked: finger_joint2 mimics finger_joint1, so Pinocchio has one body more than
    # the independent joints; rows are G^T Y and Y pi is the rigid-body inverse dynamics.
    dynamics = RobotDynamics(load_model(robot="panda"))
    for joint in (*dynamics.joint_names, *(m.name for m in dynamics.loaded.mimic_joints)):
        dynamics.set_friction(joint, viscous=0.0, coulomb=0.0)  # URDF damping: not in Y
    assert dynamics.body_count == dynamics.nv == dynamics.dof + 1
    assert len(dynamics.body_links()) == dynamics.body_count
    parameters = dynamics.body_inertial_parameters().reshape(-1)
    for q, v, a in zip(*random_states(dynamics, 3, seed=1), strict=True):
        regressor = dynamics.joint_torque_regressor(q, v, a)
        assert regressor.shape == (dynamics.dof, 10 * dynamics.body_count)
        np.testing.assert_allclose(regressor @ parameters, dynamics.inverse_dynamics(q, v, a),
                                   rtol=0, atol=1e-10)


def test_physical_violations_name_the_broken_condition():
    def body(mass, moments):  # centre of mass at the origin: I about it = diag(moments)
        ixx, iyy, izz = moments
        return np.array([mass, 0.0, 0.0, 0.0, ixx, 0.0, iyy, 0.0, 0.0, izz])

    assert physical_violations(body(2.0, (0.1, 0.2, 0.25))) == []
    # principal moments 0.1 + 0.1 < 0.3: no mass distribution has them
    assert "triangle" in physical_violations(body(2.0, (0.1, 0.1, 0.3)))[0]
    assert "positive definite" in physical_violations(body(2.0, (-0.1, 0.2, 0.2)))[0]
    assert "mass" in physical_violations(body(-1.0, (0.1, 0.1, 0.1)))[0]
    with pytest.raises(ValueError):
        log_cholesky_from_parameters(body(2.0, (0.1, 0.1, 0.3)))


# ---------------------------------------------------------------------- excitation
def test_excitation_is_feasible_at_rest_deterministic_and_consistent(robots):
    dynamics, _, excitation = robots["kinova"]  # continuous joints: ±pi box
    trajectory = excitation.trajectory
    assert check_limits(trajectory, excitation.lower, excitation.upper,
                        excitation.velocity_limit, excitation.acceleration_limit) == []
    q, v, a = trajectory.evaluate([0.0, trajectory.period])
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    np.testing.assert_allclose(q[0], q[1], atol=1e-12)
    # derivatives are the exact ones: compare with central differences of q and qd
    times = np.linspace(1.0, 9.0, 801)
    q, v, a = trajectory.evaluate(times)
    np.testing.assert_allclose(np.gradient(q, times, axis=0)[1:-1], v[1:-1], atol=1e-3)
    np.testing.assert_allclose(np.gradient(v, times, axis=0)[1:-1], a[1:-1], atol=2e-3)
    assert excitation.condition_number <= excitation.initial_condition_number
    again = design_excitation(dynamics, FAST_EXCITATION)
    np.testing.assert_array_equal(again.trajectory.sine, trajectory.sine)
    np.testing.assert_array_equal(again.trajectory.centers, trajectory.centers)


# ---------------------------------------------------------------------- end to end
@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_calibrated_model_predicts_held_out_torques(name, robots):
    nominal, truth, excitation = robots[name]
    noise = ROBOTS[name][1]
    recording = synthetic_recording(nominal, truth, excitation, noise)
    result = identify_arm(nominal, recording)
    assert result.identified, result.problems
    assert result.samples_validation >= 0.15 * recording.count  # reversals excluded
    calibrated = result.rms_validation_calibrated
    nominal_rms = result.rms_validation_nominal
    # Held-out RMS = noise (std of ~250 samples: +-5 %) plus model error and the qdd estimate
    # (5-sample smoothing of exact velocities at 100 Hz): within 2x noise on every joint.
    assert (calibrated <= 2.0 * noise).all(), calibrated
    assert _overall(nominal_rms) >= 10.0 * _overall(calibrated), (nominal_rms, calibrated)
    # The per-joint noise estimate is the injected noise (OLS residual of ~750 samples).
    np.testing.assert_allclose(result.noise_std, noise, rtol=0.15)
    assert result.link_problems == {}
    # Friction is a base parameter of its own: recovered within 5 std (and std is small).
    regressor = result.regressor
    truth_parameters = ArmRegressor(truth).nominal_parameters()
    for joint in nominal.joint_names:
        for suffix in ("viscous", "coulomb"):
            column = regressor.joint_column(nominal.joint_names.index(joint), suffix)
            row = int(np.flatnonzero(result.basis.base_columns == column)[0])
            std = result.base_std[row]
            assert abs(result.base_estimates[row] - truth_parameters[column]) < 5 * std + 1e-6
            assert abs(result.parameters[column] - truth_parameters[column]) < 5 * std + 0.02
    # The calibrated URDF loads (loader and Pinocchio) and, with the armature of the params,
    # its inverse dynamics is the identified model's Y . pi.
    urdf = calibrated_model_urdf(nominal, result)
    pin.buildModelFromXML(urdf)
    reloaded = RobotDynamics(load_model(urdf_xml=urdf, locked_joints=ROBOTS[name][0]))
    for joint, armature in zip(nominal.joint_names, node_parameters(result)["armature"],
                               strict=True):
        reloaded.set_armature(joint, armature)
    for q, v, a in zip(*random_states(nominal, 3, seed=4), strict=True):
        np.testing.assert_allclose(reloaded.inverse_dynamics(q, v, a),
                                   regressor.regressor(q, v, a) @ result.parameters,
                                   rtol=0, atol=1e-7)


def test_simulated_tracking_with_offsets(robots):
    """UR5 in the core simulator under computed torque (nominal model) + PD, with offsets."""
    nominal, truth, excitation = robots["ur5"]
    noise, offsets = 0.1, np.array([0.4, -0.3, 0.2, 0.0, 0.1, -0.2])
    simulator = Simulator(truth, "semi_implicit")
    dt, record_every = 1e-3, 10
    trajectory = excitation.trajectory
    steps = int(round(trajectory.period / dt))
    state = SimState(trajectory.start.copy(), np.zeros(nominal.dof))
    rows = []
    rng = np.random.default_rng(8)
    for step in range(steps):
        q_d, v_d, a_d = (x[0] for x in trajectory.evaluate([step * dt]))
        command = a_d + 400.0 * (q_d - state.q) + 40.0 * (v_d - state.v)
        tau = nominal.inverse_dynamics(state.q, state.v, command)
        if step % record_every == 0:  # the drive reports its torque (minus its offset)
            rows.append((state.t, state.q.copy(), state.v.copy(), tau - offsets))
        state = simulator.step(state, tau, dt)
    times = np.array([r[0] for r in rows])
    efforts = np.array([r[3] for r in rows])
    recording = JointRecording(times, nominal.joint_names, np.array([r[1] for r in rows]),
                               np.array([r[2] for r in rows]),
                               efforts + rng.normal(0.0, noise, efforts.shape), True, 0, "sim")
    result = identify_arm(nominal, recording, ArmIdentificationOptions(fit_offsets=True))
    assert result.identified, result.problems
    # The recorded torque is the one applied over the next 10 steps (zero-order hold at
    # 1 kHz, recorded at 100 Hz): the state it is paired with starts that interval, so the
    # torque-state mismatch is ~0.5 ms x dtau/dt, well inside the 2x noise budget.
    assert (result.rms_validation_calibrated <= 2.0 * noise).all()
    assert _overall(result.rms_validation_nominal) >= 10 * _overall(
        result.rms_validation_calibrated)
    recovered = [result.joint_parameter(j, "offset") for j in nominal.joint_names]
    # Offsets sit in base combinations with gravity-free columns: ~1000 samples at 0.1 N m
    # give std ~0.01 N m; 0.1 N m is a loose bound that still tells a sign error apart.
    np.testing.assert_allclose(recovered, -offsets, atol=0.1)


def test_a_recording_that_cannot_identify_is_refused(robots, tmp_path, capsys):
    nominal, truth, excitation = robots["ur5"]
    times, q, v, a = sample_trajectory(excitation.trajectory, 100.0)
    q[:, 3] = q[0, 3]  # wrist 1 never moves: its friction and most of the wrist are unseen
    v[:, 3] = a[:, 3] = 0.0
    efforts = truth.inverse_dynamics_batch(q, v, a)
    result = identify_arm(nominal, JointRecording(times, nominal.joint_names, q, v, efforts,
                                                  True, 0, "still wrist"))
    assert not result.identified
    assert "wrist_1_joint" in result.problems[0]
    assert result.weak_directions
    # through the CLI: exit 3 and nothing written
    header = ["t"] + [f"{n}.{k}" for n in nominal.joint_names
                      for k in ("position", "velocity", "effort")]
    columns = [times] + [x[:, j] for j in range(nominal.dof) for x in (q, v, efforts)]
    path = tmp_path / "still.csv"
    np.savetxt(path, np.column_stack(columns), delimiter=",", header=",".join(header),
               comments="")
    output = tmp_path / "out"
    assert cli.main(["identify", "ur5", str(path), "--model", "full", "-o", str(output)]) == 3
    assert not output.exists()
    assert "never move: wrist_1_joint" in capsys.readouterr().out


# ---------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def panda_calibration(robots, tmp_path_factory):
    """``identify --model full`` on a CSV recording of the true Panda: (output dir, stdout)."""
    import contextlib
    import io

    nominal, truth, excitation = robots["panda"]
    recording = synthetic_recording(nominal, truth, excitation, 0.1)
    header = ["t"] + [f"{n}.{k}" for n in nominal.joint_names
                      for k in ("position", "velocity", "effort")]
    columns = [recording.times] + [x[:, j] for j in range(7) for x in
                                   (recording.positions, recording.velocities,
                                    recording.efforts)]
    directory = tmp_path_factory.mktemp("panda_calibration")
    path = directory / "rec.csv"
    np.savetxt(path, np.column_stack(columns), delimiter=",", header=",".join(header),
               comments="")
    output = directory / "calibration"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = cli.main(["identify", "panda", str(path), "--model", "full", "--lock",
                           "panda_finger_joint1=0.02", "-o", str(output)])
    assert status == 0, stdout.getvalue()
    return output, stdout.getvalue()


def test_cli_excite_then_identify_writes_a_calibration_the_node_accepts(panda_calibration,
                                                                        tmp_path, capsys):
    prefix = tmp_path / "exc" / "panda"
    status = cli.main(["excite", "panda", "--lock", "panda_finger_joint1=0.02", "-o",
                       str(prefix), "--candidates", "4", "--iterations", "8", "--rate", "50",
                       "--json"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    message = yaml.safe_load(prefix.with_suffix(".yaml").read_text())
    assert message["joint_names"] == [f"panda_joint{i}" for i in range(1, 8)]
    first, last = message["points"][0], message["points"][-1]
    assert first["time_from_start"] == {"sec": 3, "nanosec": 0}
    np.testing.assert_allclose(first["positions"], summary["start"])
    np.testing.assert_allclose(last["positions"], summary["start"], atol=1e-9)
    np.testing.assert_allclose(last["velocities"], 0.0, atol=1e-9)
    stamps = [p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"]
              for p in message["points"]]
    assert np.all(np.diff(stamps) > 0) and stamps[-1] == pytest.approx(13.0)
    assert prefix.with_suffix(".png").stat().st_size > 10_000
    table = np.loadtxt(prefix.with_suffix(".csv"), delimiter=",", skiprows=1)
    assert table.shape == (501, 1 + 3 * 7)

    # identify on a recording of the true Panda (CSV): see the panda_calibration fixture
    output, text = panda_calibration
    names = sorted(p.name for p in output.iterdir())
    assert names == ["calibration.yaml", "identification.json", "panda_calibrated.urdf",
                     "report.md", "rms.png", "validation.png"]
    values = flat_parameters((output / "calibration.yaml").read_text())
    assert Path(values["urdf_path"]) == (output / "panda_calibrated.urdf").resolve()
    assert len(values["torque_offsets"]) == 7
    known = {key: value for key, value in values.items() if key != "torque_offsets"}
    settings = settings_from_values({**known, "locked_joints": ["panda_finger_joint1"],
                                     "locked_positions": [0.02]})
    assert len(settings.friction_viscous) == 7 and min(settings.armature) >= 0.0
    report = (output / "report.md").read_text()
    assert "| panda_joint2 |" in report and "validation.png" in report
    summary = json.loads((output / "identification.json").read_text())
    assert summary["identified"] and max(summary["rms_validation_calibrated"]) < 0.2
    assert math.isfinite(summary["condition_number"])


def test_calibrated_urdf_keeps_the_structure_of_the_input(panda_calibration):
    nominal = load_model(robot="panda")
    calibrated_text = (panda_calibration[0] / "panda_calibrated.urdf").read_text()

    def outline(root):  # every element but the contents of <inertial> and <dynamics>
        return [(element.tag, element.get("name")) for element in root.iter()
                if element.tag not in ("origin", "mass", "inertia", "dynamics")]

    assert outline(ET.fromstring(calibrated_text)) == outline(ET.fromstring(nominal.urdf_xml))
    calibrated = load_model(urdf_xml=calibrated_text, locked_joints=PANDA_LOCK)
    # same kinematics: every joint placement and axis as in the input
    reference = load_model(robot="panda", locked_joints=PANDA_LOCK)
    for placement, expected in zip(calibrated.model.jointPlacements,
                                   reference.model.jointPlacements, strict=True):
        np.testing.assert_allclose(placement.homogeneous, expected.homogeneous, atol=1e-12)
    # what changed is dynamics: link masses differ from the nominal ones
    masses = [calibrated.model.inertias[i].mass for i in range(1, 8)]
    nominal_masses = [reference.model.inertias[i].mass for i in range(1, 8)]
    assert not np.allclose(masses, nominal_masses, rtol=1e-3)


@pytest.mark.ros
def test_the_node_serves_the_calibration_params_file(panda_calibration, ros_context):
    from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

    output = panda_calibration[0]
    values = flat_parameters((output / "calibration.yaml").read_text())
    node = DynamicsNode(context=ros_context, cli_args=[
        "--ros-args", "--params-file", str(ROOT / "config" / "panda.yaml"),
        "--params-file", str(output / "calibration.yaml")])
    try:
        served = node.serving_model
        assert served is not None, "the node refused the calibration params file"
        dynamics = served.dynamics
        assert dynamics.loaded.source == str(output / "panda_calibrated.urdf")
        velocity_index = [dynamics.velocity_index(name) for name in dynamics.joint_names]
        np.testing.assert_allclose(dynamics.friction.viscous[velocity_index],
                                   values["friction.viscous"], rtol=1e-9)
        np.testing.assert_allclose(dynamics.friction.coulomb[velocity_index],
                                   values["friction.coulomb"], rtol=1e-9)
        np.testing.assert_allclose(np.asarray(dynamics.model.armature)[velocity_index],
                                   values["armature"], rtol=1e-9, atol=1e-15)
    finally:
        node.destroy_node()
