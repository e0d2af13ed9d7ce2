"""The control-stack demo (``make demo``): gravity hold, fall, computed-torque tracking.

Starts two nodes as subprocesses, the simulator ``robot_sim``
(:mod:`robot_dynamics_ros.ros.sim_node`) and the dynamics node ``robot_dynamics``, both on the
same URDF, and runs the controller node (:mod:`robot_dynamics_ros.ros.demo_controller`) in this
process; it closes the loop through
``/robot_sim/effort_command``:

1. **hold**: forwards ``/robot_dynamics/gravity/command`` (``g(q)`` of the measured state) to
   the simulator. The arm must stay where it started: the printed drift (max over the phase and
   the joints of ``|q - q_start|``) is checked against :data:`HOLD_DRIFT_BOUND`.
2. **fall**: sends zero torque; the arm falls (onto its end stops) and the drift is printed.
3. **track**: publishes ``/robot_dynamics/reference`` from a quintic from the fallen state
   back to the start pose, and sends the dynamics node's ``~/inverse_dynamics/command``
   (``M(q) q̈_d + c(q, q̇) + g(q)``, measured mode) plus a small joint PD. The tracking error is
   checked against :data:`TRACK_ERROR_BOUND`.

It prints one line per phase with PASS/FAIL and writes a PNG (``out/demo.png`` by default):
actual and desired joint positions, the tracking error q - q_d, and the applied torques over
time, phases shaded. Every process it starts is stopped before it returns; each
wait has a deadline. Run: ``python -m robot_dynamics_ros.tools.demo [robot] [--duration-scale S]``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import ModelLoadError, load_model
from robot_dynamics_ros.ros.demo_controller import (  # noqa: F401 - quintic, pd_gains re-exported
    STATE_PERIOD,
    DemoController,
    RobotSetup,
    pd_gains,
    quintic,
)
from robot_dynamics_ros.tools.node_processes import local_ros_environment, start_node, stop_node

#: Max |q - q_start| over the hold phase, rad. The simulator integrates the very model the
#: dynamics node compensates, and the arm starts at rest, so τ = g(q) gives q̈ = 0 up to
#: rounding (~1e-12 rad/s² per step, ~1e-9 rad over seconds). Any modelling error (wrong
#: locked finger position, gravity vector, joint order) makes the Panda sag by far more than
#: 1 mrad within a second; a command gap longer than the simulator's timeout would too.
HOLD_DRIFT_BOUND = 1e-3
#: The fall must move the arm at least this much, rad (else compensation was still on).
FALL_MIN_DRIFT = 0.05
#: Max |q - q_d| over the tracking phase, rad. The feedforward uses the exact model and the
#: simulator runs in lockstep (no loop delay), so the error comes from the 4 ms zero-order hold
#: of the torque at 250 Hz: measured 8e-4 rad (3e-3 rad at --duration-scale 0.3). Without the
#: feedforward (the PD on top of g(q) only) an offline run of the same loop lags by 0.15 rad,
#: so the bound fails a missing or wrong feedforward.
TRACK_ERROR_BOUND = 0.05
#: Extra viscous damping of every simulated joint, N m s/rad. The dynamics node is told about
#: it (``friction.viscous`` = URDF damping + this), so its feedforward matches the simulator.
SIM_DAMPING = 0.5

STARTUP_TIMEOUT = 60.0  # s: both nodes up and the first gravity command seen

PANDA_READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # rad, the Panda's "ready" pose
REPO = Path(__file__).resolve().parents[2]


def robot_setup(robot: str) -> RobotSetup:
    """The demo configuration of ``robot``; the Panda uses ``config/panda.yaml`` (fingers locked).

    :raises robot_dynamics_ros.core.model_loading.ModelLoadError: unknown robot.
    """
    dynamics_params: dict = {"robot": robot}
    config = REPO / "config" / f"{robot}.yaml"
    if config.is_file():
        dynamics_params = dict(yaml.safe_load(config.read_text())["robot_dynamics"]
                               ["ros__parameters"])
    locked_names = list(dynamics_params.get("locked_joints", []))
    locked_values = list(dynamics_params.get("locked_positions", []))
    locked = {name: (locked_values[i] if locked_values else 0.0)
              for i, name in enumerate(locked_names)}
    dynamics = RobotDynamics(load_model(robot=robot, locked_joints=locked))
    names = dynamics.joint_names
    limits = dynamics.loaded.limits
    lower = np.array([limits[n].lower if n in limits else -np.inf for n in names])
    upper = np.array([limits[n].upper if n in limits else np.inf for n in names])
    start = np.array(PANDA_READY) if robot == "panda" else np.zeros(len(names))
    # Stay 0.1 rad inside the limits so the hold pose is not on an end stop.
    start = np.clip(start, lower + 0.1, upper - 0.1)
    dynamics_params.update({
        "robot": robot,
        "command_joints": list(names),
        "subtract_gravity": False,          # the simulated drives do not compensate gravity
        "feedforward.state": "measured",
        "stale_timeout": 0.5,
        # The lockstep simulator stamps simulated time (it slows down on a busy machine) and
        # publishes it on /clock: the stamps' age is judged on that clock.
        "use_sim_time": True,
        "reference_timeout": 5.0,           # s: survives a lockstep stall on a busy machine
        "clamp_to_effort_limits": True,
        "friction.viscous": [dynamics.loaded.urdf_damping.get(n, 0.0) + SIM_DAMPING
                             for n in names],
    })
    return RobotSetup(robot, names, start, locked_names, [float(x) for x in locked_values],
                      dynamics_params)


def params_file(setup: RobotSetup, directory: Path, integrator: str) -> Path:
    """Write one ROS params file with a section per node; return its path."""
    sim = {
        "robot": setup.name,
        "command_joints": list(setup.joint_names),
        "initial_positions": [float(x) for x in setup.start],
        "rate": 1000.0,
        "publish_rate": 1.0 / STATE_PERIOD,
        "integrator": integrator,
        "damping": [SIM_DAMPING],           # N m s/rad on every joint
        "command_timeout": 2.0,             # s: lockstep waits this long for a busy machine
        "wait_for_command": True,
        "lockstep": True,                   # one command per state: no loop delay
        "publish_clock": True,              # simulated time on /clock (use_sim_time above)
    }
    if setup.locked_joints:
        sim["locked_joints"] = setup.locked_joints
        if setup.locked_positions:
            sim["locked_positions"] = setup.locked_positions
    nested: dict = {}
    for key, value in setup.dynamics_params.items():
        node = nested
        *parents, leaf = key.split(".")
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = value
    content = {"robot_dynamics": {"ros__parameters": nested},
               "robot_sim": {"ros__parameters": sim}}
    path = directory / "demo_params.yaml"
    path.write_text(yaml.safe_dump(content, default_flow_style=None))
    return path


@dataclass
class PhaseResult:
    """One phase: name, start/end on the demo clock (s), the number checked, and the verdict."""

    name: str
    start: float
    end: float
    value: float = float("nan")
    passed: bool = False
    line: str = ""


def evaluate(controller: DemoController) -> list[PhaseResult]:
    """Per-phase numbers from the recorded samples (demo clock, rad)."""
    times = np.array([sample[0] for sample in controller.samples])
    positions = np.array([sample[1] for sample in controller.samples])
    starts = controller.phase_start
    end = times[-1] if times.size else 0.0
    results = []
    for name in ("hold", "fall", "track"):
        begin = starts.get(name, np.inf)
        finish = min([starts[n] for n in ("fall", "track", "done")
                      if n in starts and starts[n] > begin] or [end])
        results.append(PhaseResult(name, begin, finish))
    hold, fall, track = results
    in_hold = (times >= hold.start) & (times < hold.end)
    if in_hold.any():
        hold.value = float(np.abs(positions[in_hold] - controller.hold_pose).max())
        hold.passed = hold.value < HOLD_DRIFT_BOUND
    hold.line = (f"phase 1 hold  (τ = g(q), {hold.end - hold.start:4.1f} s): max drift "
                 f"{hold.value:.2e} rad   (bound {HOLD_DRIFT_BOUND:g} rad)")
    in_fall = (times >= fall.start) & (times < fall.end)
    if in_fall.any():
        fall.value = float(np.abs(positions[in_fall] - controller.hold_pose).max())
        fall.passed = fall.value > FALL_MIN_DRIFT
    fall.line = (f"phase 2 fall  (τ = 0,    {fall.end - fall.start:4.1f} s): max drift "
                 f"{fall.value:.2e} rad   (must exceed {FALL_MIN_DRIFT:g} rad)")
    if controller.desired:
        _, _, error = tracking_error(controller)
        errors = np.abs(error)
        track.value = float(errors.max()) if errors.size else float("nan")
        final = float(np.abs(positions[-1] - controller.setup.start).max())
        track.passed = bool(errors.size) and track.value < TRACK_ERROR_BOUND
        track.line = (f"phase 3 track (ID feedforward + PD, {track.end - track.start:4.1f} s): "
                      f"max |q - q_d| {track.value:.2e} rad (bound {TRACK_ERROR_BOUND:g} rad), "
                      f"final |q - q_start| {final:.1e} rad")
    else:
        track.line = "phase 3 track: no tracking samples"
    return results


def tracking_error(controller: DemoController) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t [s], q_d [rad], q - q_d [rad]) at every recorded state of the tracking phase.

    q_d at a state is the desired position the controller computed for that state's time.
    """
    if not controller.desired:
        empty = np.zeros((0, len(controller.setup.joint_names)))
        return np.zeros(0), empty, empty
    times = np.array([sample[0] for sample in controller.samples])
    positions = np.array([sample[1] for sample in controller.samples])
    desired_t = np.array([d[0] for d in controller.desired])
    desired_q = np.array([d[1] for d in controller.desired])
    in_track = (times >= desired_t[0]) & (times <= desired_t[-1])
    index = np.clip(np.searchsorted(desired_t, times[in_track]), 0, desired_t.size - 1)
    return times[in_track], desired_q[index], positions[in_track] - desired_q[index]


def plot(controller: DemoController, results: list[PhaseResult], path: Path) -> None:
    """Positions (actual, and desired while tracking), tracking error, torques; a small PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times = np.array([sample[0] for sample in controller.samples])
    positions = np.array([sample[1] for sample in controller.samples])
    efforts = np.array([sample[2] for sample in controller.samples])
    track_t, desired, error = tracking_error(controller)
    figure, (top, middle, bottom) = plt.subplots(
        3, 1, sharex=True, figsize=(8, 6.6), dpi=80, gridspec_kw={"height_ratios": [3, 1.6, 2]})
    for joint, name in enumerate(controller.setup.joint_names):
        label = name.replace(f"{controller.setup.name}_", "")
        line, = top.plot(times, positions[:, joint], linewidth=1.0, label=label)
        if track_t.size:
            top.plot(track_t, desired[:, joint], linewidth=1.0, linestyle="--",
                     color=line.get_color())
            middle.plot(track_t, error[:, joint] * 1e3, linewidth=0.8, color=line.get_color())
        bottom.plot(times, efforts[:, joint], linewidth=1.0)
    if track_t.size:
        top.plot([], [], color="grey", linestyle="--", label="desired q_d")
    colours = {"hold": "#d8ecd8", "fall": "#f4d8d8", "track": "#d8e0f4"}
    for result in results:
        if np.isfinite(result.start):
            for axis in (top, middle, bottom):
                axis.axvspan(result.start, result.end, color=colours[result.name], zorder=0)
            top.text((result.start + result.end) / 2, 1.02, result.name, ha="center",
                     va="bottom", transform=top.get_xaxis_transform())
    top.set_ylabel("position (rad)\nsolid q, dashed q_d")
    middle.set_ylabel("q - q_d (mrad)")
    bottom.set_ylabel("applied torque (N m)")
    bottom.set_xlabel("simulated time (s)")
    top.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    figure.suptitle(f"{controller.setup.name}: gravity hold, fall, ID feedforward + PD",
                    y=0.995)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=80)
    plt.close(figure)


def run(robot: str = "panda", scale: float = 1.0, plot_path: Path | None = None,
        integrator: str = "semi_implicit") -> tuple[list[PhaseResult], np.ndarray]:
    """Run the demo once: (phase results, loop latencies in s) for the caller to print."""
    setup = robot_setup(robot)
    env = local_ros_environment()
    processes: list[subprocess.Popen] = []
    context = rclpy.Context()
    with tempfile.TemporaryDirectory(prefix="robot_dynamics_demo_") as scratch:
        directory = Path(scratch)
        params = params_file(setup, directory, integrator)
        try:
            rclpy.init(context=context)
            controller = DemoController(context, setup, scale)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(controller.node)
            for executable, log in (("sim_node", "sim.log"), ("dynamics_node", "dynamics.log")):
                processes.append(start_node(executable, params, directory / log, env))
            deadline = time.monotonic() + STARTUP_TIMEOUT
            while controller.phase == "startup":
                executor.spin_once(timeout_sec=0.05)
                if time.monotonic() > deadline or any(p.poll() is not None for p in processes):
                    logs = "\n".join((directory / name).read_text(errors="replace")[-2000:]
                                     for name in ("sim.log", "dynamics.log"))
                    raise RuntimeError(f"the nodes did not start within {STARTUP_TIMEOUT} s:"
                                       f"\n{logs}")
            total = (controller.hold_time + controller.fall_time + controller.move_time
                     + controller.settle_time)
            deadline = time.monotonic() + total + 30.0
            while controller.phase != "done" and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            controller._send(np.zeros(controller.dof))
            executor.spin_once(timeout_sec=0.05)
        finally:
            for process in processes:
                stop_node(process)
            rclpy.try_shutdown(context=context)
    results = evaluate(controller)
    if plot_path is not None:
        plot(controller, results, plot_path)
    return results, np.array(controller.latencies)


def build_parser() -> argparse.ArgumentParser:
    """The demo's command line (``python -m robot_dynamics_ros.tools.demo --help``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", nargs="?", default="panda",
                        help="example-robot-data robot (default: panda, fingers locked)")
    parser.add_argument("--duration-scale", type=float, default=1.0,
                        help="multiply every phase duration (default 1: 3 + 0.8 + 4 s)")
    parser.add_argument("--plot", type=Path, default=Path("out") / "demo.png",
                        help="PNG to write (default out/demo.png; `make demo-docs` writes "
                             "the tracked docs/demo.png)")
    parser.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    parser.add_argument("--integrator", choices=("semi_implicit", "rk4"),
                        default="semi_implicit")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command line: run, print the summary, write the plot; 0 if every phase passed."""
    args = build_parser().parse_args(argv)
    started = time.monotonic()
    try:
        results, latencies = run(args.robot, args.duration_scale,
                                 None if args.no_plot else args.plot, args.integrator)
    except ModelLoadError as error:  # an unknown robot name: the loader's text lists them
        print(f"robot_dynamics demo: error: {error}", file=sys.stderr)
        return 2
    print(f"robot_dynamics demo: {args.robot}, simulator {args.integrator} at 1 kHz, "
          "joint_states at 250 Hz")
    for result in results:
        print(f"  {result.line}  {'PASS' if result.passed else 'FAIL'}")
    if not args.no_plot:
        print(f"  plot: {args.plot}")
    if latencies.size:
        print("  controller latency (joint_states in -> command out, wall clock) p50 "
              f"{np.percentile(latencies, 50) * 1e3:.1f} ms, p99 "
              f"{np.percentile(latencies, 99) * 1e3:.1f} ms, max {latencies.max() * 1e3:.1f} ms")
    print(f"  wall time {time.monotonic() - started:.1f} s")
    return 0 if all(result.passed for result in results) else 1


if __name__ == "__main__":
    sys.exit(main())
