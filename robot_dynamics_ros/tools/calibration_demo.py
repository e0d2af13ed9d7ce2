r"""Calibration demo over ROS: true robot in sim_node -> excitation -> rosbag2 -> identify.

A "true" robot in ``sim_node`` plays an excitation, is recorded to rosbag2 with effort noise,
and is identified from the bag by ``robot-dynamics identify --model full``.

::

    python -m robot_dynamics_ros.tools.calibration_demo ur5 -o calibration_demo/ \
        [--noise 0.1] [--period 10] [--seed 3]           (make calibrate-demo ROBOT=ur5)

Steps (every process it starts stops by itself; DDS stays on this machine):

1. ``true.urdf``: the nominal URDF with perturbed masses, centres of mass, inertias and added
   friction (:func:`robot_dynamics_ros.tools.true_robot.perturbed_urdf`).
2. An excitation designed on the NOMINAL model (:func:`design_excitation`), written like
   ``robot-dynamics excite`` does (``excitation.yaml/.csv/_fourier.yaml``).
3. ``sim_node`` simulates ``true.urdf`` (1 kHz, joint_states at 200 Hz (``--publish-rate``),
   lockstep, starting at rest at the trajectory's start). An in-process player answers every
   joint_states with a computed-torque command on the nominal model plus PD (ω = 20 rad/s,
   ζ = 1) along the trajectory, on ``/robot_sim/effort_command``. The effort in a
   joint_states is the torque held over the step before it (zero-order hold), so the rate
   matters: at 100 Hz the torque–state mismatch (~5 ms × dτ/dt) reaches 0.1–0.3 N·m on the
   UR5; at 200 Hz it stays well below a 0.1 N·m noise.
4. Every joint_states of the run is written to ``bag/`` (rosbag2, MCAP, ``rosbags``) with
   N(0, ``noise``²) added to the efforts: the torque sensor.
5. ``robot-dynamics identify ROBOT bag --model full -o calibration/`` (a subprocess, the CLI).
6. ``summary.json`` and a verdict: the calibrated model's held-out RMS must be at most 2× the
   noise on every joint and the nominal model's at least 10× the calibrated one (overall).
   Also the torque residual the dynamics node publishes on ``~/residual`` (measured − model,
   :func:`node_residual_rms`: the model built from the node's parameters, nominal or with the
   calibration params file, ``q̈`` from the node's causal filter) on the held-out segment.

Exit status 0 when the verdict passes, 1 when not, 2 when a step failed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.excitation import ExcitationOptions, design_excitation
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.recording import write_rosbag
from robot_dynamics_ros.tools import entry_points
from robot_dynamics_ros.tools.full_identification_cli import flat_parameters
from robot_dynamics_ros.tools.node_processes import local_ros_environment, start_node, stop_node
from robot_dynamics_ros.tools.true_robot import perturbed_urdf

REPO = Path(__file__).resolve().parents[2]
LOCKS = {"panda": {"panda_finger_joint1": 0.02}}
PUBLISH_RATE = 200.0  # Hz, joint_states of the simulator = control and recording rate
STIFFNESS, DAMPING = 400.0, 40.0  # 1/s², 1/s: ω = 20 rad/s, ζ = 1 in acceleration space
STARTUP_TIMEOUT = 30.0  # s


class ExcitationPlayer:
    """Answers each joint_states with a tracking command; keeps every sample (noisy effort)."""

    def __init__(self, context, nominal: RobotDynamics, trajectory, noise: float, seed: int,
                 publish_rate: float = PUBLISH_RATE):
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.node = Node("excitation_player", context=context)
        self.nominal = nominal
        self.trajectory = trajectory
        self.noise = noise
        self.period = 1.0 / publish_rate
        self._rng = np.random.default_rng(seed)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self._message_type = Float64MultiArray
        self._command_pub = self.node.create_publisher(Float64MultiArray,
                                                       "/robot_sim/effort_command", qos)
        self.node.create_subscription(JointState, "joint_states", self.joint_states_callback,
                                      qos)
        self.started = False
        self.done = False
        self.start_ns: int | None = None
        #: (stamp ns, q, q̇, measured effort with noise), model joint order.
        self.samples: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []

    def joint_states_callback(self, message) -> None:
        """Record the state (once running), then command the next step."""
        names = tuple(message.name)
        if names != self.nominal.joint_names or self.done:
            return
        q = np.array(message.position)
        v = np.array(message.velocity)
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        effort = np.array(message.effort)
        # The simulator publishes its frozen start state (effort exactly 0) until our first
        # command arrives, and some of those messages may still be queued after it: recording
        # starts with the first message that carries a command, in stamp order only.
        # Later, an all-zero effort means the simulator's command_timeout fired under load
        # (a stalled player): that step is not what the player commanded. It is left out;
        # the identification then skips the samples around the gap.
        running = self.started and np.any(effort != 0.0)
        if running and (not self.samples or stamp > self.samples[-1][0]):
            if self.start_ns is None:
                self.start_ns = stamp - round(1e9 * self.period)
            self.samples.append((stamp, q, v, effort + self._rng.normal(0.0, self.noise,
                                                                         effort.shape)))
        elapsed = (stamp - self.start_ns) * 1e-9 if self.start_ns is not None else 0.0
        if elapsed >= self.trajectory.period:
            self.done = True
            return
        q_d, v_d, a_d = (x[0] for x in self.trajectory.evaluate([elapsed + self.period]))
        command = a_d + STIFFNESS * (q_d - q) + DAMPING * (v_d - v)
        torque = self.nominal.inverse_dynamics(q, v, command)
        self._command_pub.publish(self._message_type(data=[float(x) for x in torque]))
        self.started = True


def record(robot: str, directory: Path, noise: float, period: float, seed: int,
           env: dict, publish_rate: float = PUBLISH_RATE) -> dict:
    """Steps 1–4: true URDF, excitation, simulation through the topics, bag. Returns info."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from robot_dynamics_ros.tools.excitation_cli import write_csv

    locks = LOCKS.get(robot, {})
    nominal_model = load_model(robot=robot, locked_joints=locks)
    nominal = RobotDynamics(nominal_model)
    true_path = directory / "true.urdf"
    true_path.write_text(perturbed_urdf(nominal_model.urdf_xml, seed=seed), encoding="utf-8")
    excitation = design_excitation(nominal, ExcitationOptions(period=period, candidates=8,
                                                              iterations=40, seed=seed))
    trajectory = excitation.trajectory
    (directory / "excitation_fourier.yaml").write_text(yaml.safe_dump(trajectory.to_dict()))
    write_csv(directory / "excitation.csv", excitation, 100.0, 1)
    sim = {"urdf_path": str(true_path), "initial_positions": trajectory.start.tolist(),
           "rate": 1000.0, "publish_rate": publish_rate, "lockstep": True,
           "wait_for_command": True, "command_timeout": 2.0, "integrator": "semi_implicit"}
    if locks:
        sim["locked_joints"] = list(locks)
        sim["locked_positions"] = [float(x) for x in locks.values()]
    params = directory / "sim_params.yaml"
    params.write_text(yaml.safe_dump({"robot_sim": {"ros__parameters": sim}},
                                     default_flow_style=None))
    process = start_node("sim_node", params, directory / "sim.log", env)
    context = rclpy.Context()
    started = time.monotonic()
    try:
        rclpy.init(context=context)
        player = ExcitationPlayer(context, nominal, trajectory, noise, seed + 100,
                                  publish_rate)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(player.node)
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while not player.started:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline or process.poll() is not None:
                raise RuntimeError("sim_node did not start: "
                                   + (directory / "sim.log").read_text(errors="replace")[-2000:])
        deadline = time.monotonic() + 20.0 * period + 30.0  # lockstep: slower when busy
        while not player.done and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not player.done:
            raise RuntimeError(f"the excitation did not finish within {20 * period + 30:.0f} s")
        executor.shutdown()
        player.node.destroy_node()
    finally:
        stop_node(process)
        rclpy.try_shutdown(context=context)
    stamps, q, v, effort = zip(*player.samples, strict=True)
    bag = write_rosbag(directory / "bag", nominal.joint_names, stamps, q, v, effort)
    positions = np.array([s[1] for s in player.samples])
    desired = trajectory.evaluate((np.array([s[0] for s in player.samples]) - player.start_ns)
                                  * 1e-9)[0]
    return {"robot": robot, "locks": locks, "bag": str(bag), "true_urdf": str(true_path),
            "samples": len(player.samples), "wall_time_s": time.monotonic() - started,
            "tracking_rms_rad": float(np.sqrt(np.mean((positions - desired) ** 2))),
            "excitation_condition_number": excitation.condition_number}


def node_residual_rms(robot: str, locks: dict, extra_params: dict, bag: str,
                      validation_fraction: float = 0.25,
                      time_constant: float = 0.02) -> tuple[list[str], np.ndarray]:
    """Per-joint RMS of the node's ``~/residual`` on the bag's held-out segment.

    The model is built the way the dynamics node builds it from its parameters (``robot``,
    ``locked_joints``/``locked_positions`` and ``extra_params``, e.g. the calibration params
    file: ``urdf_path``, ``friction.*``, ``armature``, ``torque_offsets``), and the residual
    is the node's: measured effort − inverse dynamics at ``q̈`` from the node's causal filter
    (``residual.acceleration_filter: true``, ``residual.filter_time_constant``), fed from the
    start of the recording; the RMS is taken over the last ``validation_fraction``.
    """
    from robot_dynamics_ros.core.identification import AccelerationFilter
    from robot_dynamics_ros.core.recording import read_recording
    from robot_dynamics_ros.server.serving import build_serving_model, load_from_settings
    from robot_dynamics_ros.server.settings import settings_from_values

    values = {"robot": robot, "locked_joints": list(locks),
              "locked_positions": [float(x) for x in locks.values()]}
    values.update(extra_params)
    settings = settings_from_values(values)
    dynamics = build_serving_model(load_from_settings(settings), settings).dynamics
    recording = read_recording(bag, dynamics.joint_names)
    accelerations = AccelerationFilter(dynamics.dof, time_constant)
    cut = recording.times[0] + (1.0 - validation_fraction) * (recording.times[-1]
                                                              - recording.times[0])
    squares, count = np.zeros(dynamics.dof), 0
    for t, q, v, effort in zip(recording.times, recording.positions, recording.velocities,
                               recording.efforts, strict=True):
        estimate = accelerations.update(t, v)
        if t > cut:
            squares += (effort - dynamics.inverse_dynamics(q, v, estimate)) ** 2
            count += 1
    return list(dynamics.joint_names), np.sqrt(squares / max(count, 1))


def run(robot: str, directory: Path, noise: float, period: float, seed: int,
        publish_rate: float = PUBLISH_RATE) -> dict:
    """All steps; returns the summary (also written to ``summary.json``)."""
    env = local_ros_environment()
    directory.mkdir(parents=True, exist_ok=True)
    info = record(robot, directory, noise, period, seed, env, publish_rate)
    output = directory / "calibration"
    command = [*entry_points.command("robot-dynamics"), "identify", robot, info["bag"],
               "--model", "full", "-o", str(output)]
    for joint, value in info["locks"].items():
        command += ["--lock", f"{joint}={value}"]
    identify = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600,
                              cwd=str(REPO))
    (directory / "identify.log").write_text(identify.stdout + identify.stderr)
    summary = dict(info, noise=noise, identify_exit=identify.returncode)
    if identify.returncode != 0:
        summary["passed"] = False
        summary["reason"] = identify.stdout[-2000:] + identify.stderr[-2000:]
        return summary
    result = json.loads((output / "identification.json").read_text())
    calibrated = np.array(result["rms_validation_calibrated"])
    nominal = np.array(result["rms_validation_nominal"])
    overall_calibrated = float(np.sqrt(np.mean(calibrated ** 2)))
    overall_nominal = float(np.sqrt(np.mean(nominal ** 2)))
    summary.update(
        joint_names=result["joint_names"],
        residual_rms_nominal=nominal.tolist(), residual_rms_calibrated=calibrated.tolist(),
        overall_rms_nominal=overall_nominal, overall_rms_calibrated=overall_calibrated,
        noise_estimate=result["noise_std"], condition_number=result["condition_number"],
        samples_fit=result["samples_fit"], samples_validation=result["samples_validation"],
        samples_excluded=result["samples_excluded"],
        passed=bool((calibrated <= 2.0 * noise).all()
                    and overall_nominal >= 10.0 * overall_calibrated))
    calibration = flat_parameters((output / "calibration.yaml").read_text())
    _, node_nominal = node_residual_rms(robot, info["locks"], {}, info["bag"])
    _, node_calibrated = node_residual_rms(robot, info["locks"], calibration, info["bag"])
    summary.update(node_residual_rms_nominal=node_nominal.tolist(),
                   node_residual_rms_calibrated=node_calibrated.tolist())
    (directory / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", nargs="?", default="ur5",
                        help="example-robot-data robot (default ur5; panda: fingers locked)")
    parser.add_argument("-o", "--output", type=Path, default=Path("calibration_demo"),
                        help="directory for every output (default %(default)s)")
    parser.add_argument("--noise", type=float, default=0.1,
                        help="effort noise std added in the recording, N m (default 0.1)")
    parser.add_argument("--period", type=float, default=10.0,
                        help="excitation period, s (default 10)")
    parser.add_argument("--seed", type=int, default=3, help="seed of the true robot and noise")
    parser.add_argument("--publish-rate", type=float, default=PUBLISH_RATE,
                        help="joint_states (= control, recording) rate, Hz (default 200)")
    args = parser.parse_args(argv)
    try:
        summary = run(args.robot, args.output, args.noise, args.period, args.seed,
                      args.publish_rate)
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as error:
        print(f"calibration demo failed: {error}", file=sys.stderr)
        return 2
    print(f"calibration demo: {summary['robot']}, {summary['samples']} joint_states recorded "
          f"through sim_node in {summary['wall_time_s']:.1f} s (tracking RMS "
          f"{summary['tracking_rms_rad']:.3g} rad), effort noise {summary['noise']} N m")
    if summary.get("identify_exit"):
        print(f"identify refused (exit {summary['identify_exit']}):\n{summary['reason']}")
        return 1
    print("held-out segment, RMS [N m]:     identify (q̈ smoothed)       node ~/residual "
          "(causal q̈ filter)")
    print("  joint                          nominal  calibrated      nominal  calibrated")
    for name, before, after, node_before, node_after in zip(
            summary["joint_names"], summary["residual_rms_nominal"],
            summary["residual_rms_calibrated"], summary["node_residual_rms_nominal"],
            summary["node_residual_rms_calibrated"], strict=True):
        print(f"  {name:28s} {before:9.4g}  {after:10.4g}   {node_before:10.4g}  "
              f"{node_after:10.4g}")
    print(f"  overall {summary['overall_rms_nominal']:.4g} -> "
          f"{summary['overall_rms_calibrated']:.4g} N m; "
          f"{'PASS' if summary['passed'] else 'FAIL'} (calibrated <= 2 x noise per joint, "
          "nominal >= 10 x calibrated)")
    print(f"  outputs in {args.output}/ (calibration/report.md, summary.json)")
    return 0 if summary["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
