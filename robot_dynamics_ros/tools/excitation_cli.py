r"""``robot-dynamics excite ROBOT``: design an excitation trajectory for ``identify --model full``.

::

    robot-dynamics excite ur5 -o excitation [--period 10] [--harmonics 5] [--margin 0.1] \
        [--max-acceleration 4] [--cycles 1] [--lead-in 3] [--rate 100] [--seed 0] [--json]

Optimises a finite Fourier series per joint for the conditioning of the base-parameter regressor
within the URDF position and velocity limits and ``--max-acceleration``, each kept with
``--margin`` (:mod:`robot_dynamics_ros.core.excitation`), and writes

* ``<prefix>.yaml``: a ``trajectory_msgs/msg/JointTrajectory`` (joint_names, points with
  positions, velocities, accelerations and time_from_start) that a JointTrajectoryController can
  play, e.g. ``ros2 action send_goal /joint_trajectory_controller/follow_joint_trajectory
  control_msgs/action/FollowJointTrajectory "{trajectory: $(cat excitation.yaml)}"`` or
  ``ros2 topic pub --once /joint_trajectory_controller/joint_trajectory
  trajectory_msgs/msg/JointTrajectory "$(cat excitation.yaml)"``. The first point is the start
  pose at rest ``--lead-in`` seconds in (the controller moves there from wherever the arm is);
  then the excitation, ``--cycles`` periods at ``--rate`` points per second; it ends at rest at
  the start pose.
* ``<prefix>.csv``: ``t,<joint>.position,<joint>.velocity,<joint>.acceleration,...`` (lead-in
  excluded, t from the start of the excitation), at ``--rate``.
* ``<prefix>_fourier.yaml``: the coefficients (period, centres, sine, cosine), to regenerate it.
* ``<prefix>.png``: a preview of q, q̇, q̈ per joint with the limits.

Record joint_states (with efforts) while it plays, then ``robot-dynamics identify ROBOT
BAG --model full -o DIR``. Deterministic for a given ``--seed``. Exit status 0, 2 on bad input.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.excitation import (
    Excitation,
    ExcitationOptions,
    check_limits,
    design_excitation,
    sample_trajectory,
)
from robot_dynamics_ros.tools.cli_common import (
    OutputSet,
    add_lock_argument,
    in_directory,
    load_robot,
    make_parent,
    output_argument,
)

#: The file name prefix of ``excite``'s outputs when ``-o`` is omitted or names a directory.
DEFAULT_PREFIX = "excitation"


def add_excite_parser(commands) -> None:
    """Add the ``excite`` subcommand to ``robot-dynamics``'s subparsers."""
    defaults = ExcitationOptions()
    parser = commands.add_parser(
        "excite", help="design an excitation trajectory for identify --model full",
        description=__doc__.split("\n\n")[0])
    parser.add_argument("robot", help="example-robot-data name (panda, ur5, ...) or URDF path")
    parser.add_argument("-o", "--output", default=DEFAULT_PREFIX, type=output_argument,
                        help="output prefix (default %(default)s): .yaml .csv .png "
                             "_fourier.yaml; a directory (out/, or one that exists) gets "
                             f"{DEFAULT_PREFIX}.* inside it")
    add_lock_argument(parser)
    parser.add_argument("--gravity", type=float, nargs=3, default=(0.0, 0.0, -9.81),
                        metavar=("GX", "GY", "GZ"), help="world gravity, m/s^2")
    parser.add_argument("--period", type=float, default=defaults.period,
                        help="Fourier period, s (default %(default)s)")
    parser.add_argument("--harmonics", type=int, default=defaults.harmonics,
                        help="harmonics per joint (default %(default)s)")
    parser.add_argument("--margin", type=float, default=defaults.margin,
                        help="fraction of every limit kept free (default %(default)s)")
    parser.add_argument("--max-acceleration", type=float, default=defaults.max_acceleration,
                        help="acceleration limit of every joint, rad/s^2 (default %(default)s)")
    parser.add_argument("--max-half-range", type=float, default=defaults.max_half_range,
                        help="largest excursion from the middle of a joint's range, rad "
                             "(default %(default).4g)")
    parser.add_argument("--candidates", type=int, default=defaults.candidates,
                        help="random starts of the search (default %(default)s)")
    parser.add_argument("--iterations", type=int, default=defaults.iterations,
                        help="coordinate-descent steps (default %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="random seed")
    parser.add_argument("--cycles", type=int, default=1, help="periods to play (default 1)")
    parser.add_argument("--lead-in", type=float, default=3.0,
                        help="time to reach the start pose, s (default %(default)s)")
    parser.add_argument("--rate", type=float, default=100.0,
                        help="trajectory points per second (default %(default)s)")
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG preview")
    parser.add_argument("--json", action="store_true", help="machine-readable summary")


def _duration(seconds: float) -> dict:
    nanoseconds = int(round(seconds * 1e9))
    return {"sec": nanoseconds // 1_000_000_000, "nanosec": nanoseconds % 1_000_000_000}


def joint_trajectory_message(excitation: Excitation, rate: float, cycles: int,
                             lead_in: float) -> dict:
    """The JointTrajectory as plain data (ROS message YAML layout)."""
    trajectory = excitation.trajectory
    times, q, v, a = sample_trajectory(trajectory, rate, cycles)
    points = [{"positions": trajectory.start.tolist(), "velocities": [0.0] * q.shape[1],
               "accelerations": [0.0] * q.shape[1], "time_from_start": _duration(lead_in)}]
    for t, row_q, row_v, row_a in zip(times[1:], q[1:], v[1:], a[1:], strict=True):
        points.append({"positions": row_q.tolist(), "velocities": row_v.tolist(),
                       "accelerations": row_a.tolist(),
                       "time_from_start": _duration(lead_in + float(t))})
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
            "joint_names": list(trajectory.joint_names), "points": points}


def write_csv(path: Path, excitation: Excitation, rate: float, cycles: int) -> None:
    """t, then position/velocity/acceleration per joint (SI units)."""
    times, q, v, a = sample_trajectory(excitation.trajectory, rate, cycles)
    names = excitation.trajectory.joint_names
    header = ["t"] + [f"{n}.{kind}" for n in names
                      for kind in ("position", "velocity", "acceleration")]
    columns = [times] + [array[:, j] for j in range(len(names)) for array in (q, v, a)]
    np.savetxt(path, np.column_stack(columns), delimiter=",", header=",".join(header),
               comments="", fmt="%.9g")


def write_preview(path: Path, excitation: Excitation) -> None:
    """q, q̇, q̈ of one period per joint, limits dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trajectory = excitation.trajectory
    times = np.linspace(0.0, trajectory.period, 1001)
    q, v, a = trajectory.evaluate(times)
    figure, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for j, name in enumerate(trajectory.joint_names):
        for axis, values in zip(axes, (q, v, a), strict=True):
            axis.plot(times, values[:, j], lw=1.0, label=name)
    for j in range(len(trajectory.joint_names)):
        axes[1].axhline(excitation.velocity_limit[j], color="0.8", ls="--", lw=0.6)
        axes[1].axhline(-excitation.velocity_limit[j], color="0.8", ls="--", lw=0.6)
    axes[2].axhline(excitation.acceleration_limit[0], color="0.5", ls="--", lw=0.8)
    axes[2].axhline(-excitation.acceleration_limit[0], color="0.5", ls="--", lw=0.8)
    axes[0].set_ylabel("q [rad]")
    axes[1].set_ylabel("qd [rad/s]")
    axes[2].set_ylabel("qdd [rad/s^2]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=6, ncol=4, loc="upper right")
    axes[0].set_title(f"excitation: period {trajectory.period:g} s, condition number "
                      f"{excitation.condition_number:.3g}")
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def run_excite(args) -> int:
    """Run ``robot-dynamics excite``; return the exit status."""
    loaded = load_robot(args)
    dynamics = RobotDynamics(loaded, gravity=args.gravity)
    if args.rate <= 0.0 or args.cycles < 1 or args.lead_in < 0.0:
        raise ValueError("--rate must be > 0, --cycles >= 1, --lead-in >= 0")
    options = ExcitationOptions(period=args.period, harmonics=args.harmonics,
                                margin=args.margin, max_acceleration=args.max_acceleration,
                                max_half_range=args.max_half_range, candidates=args.candidates,
                                iterations=args.iterations, seed=args.seed)
    excitation = design_excitation(dynamics, options)
    problems = check_limits(excitation.trajectory, excitation.lower, excitation.upper,
                            excitation.velocity_limit, excitation.acceleration_limit)
    if problems:  # cannot happen by construction; refuse rather than write a bad trajectory
        raise ValueError("designed trajectory violates limits: " + "; ".join(problems))
    prefix = in_directory(args.output, DEFAULT_PREFIX)
    make_parent(prefix)
    outputs = {"trajectory": prefix.with_name(prefix.name + ".yaml"),
               "csv": prefix.with_name(prefix.name + ".csv"),
               "fourier": prefix.with_name(prefix.name + "_fourier.yaml")}
    message = joint_trajectory_message(excitation, args.rate, args.cycles, args.lead_in)
    with OutputSet() as files:  # all of them or none: see OutputSet
        files.write_text(outputs["trajectory"], yaml.safe_dump(
            message, sort_keys=False, default_flow_style=None))
        write_csv(files.temporary(outputs["csv"]), excitation, args.rate, args.cycles)
        files.write_text(outputs["fourier"], yaml.safe_dump(excitation.trajectory.to_dict(),
                                                            sort_keys=False))
        if not args.no_plot:
            outputs["preview"] = prefix.with_name(prefix.name + ".png")
            write_preview(files.temporary(outputs["preview"]), excitation)
    summary = {"robot": loaded.name, "joint_names": list(dynamics.joint_names),
               "period": options.period, "cycles": args.cycles, "lead_in": args.lead_in,
               "duration": args.lead_in + args.cycles * options.period,
               "condition_number": excitation.condition_number,
               "initial_condition_number": excitation.initial_condition_number,
               "evaluations": excitation.evaluations,
               "start": excitation.trajectory.start.tolist(),
               "written": {key: str(path) for key, path in outputs.items()}}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"excite {loaded.name}: period {options.period:g} s x {args.cycles}, "
              f"{options.harmonics} harmonics; condition number "
              f"{excitation.initial_condition_number:.4g} (best random start) -> "
              f"{excitation.condition_number:.4g} after {excitation.evaluations} evaluations")
        for path in outputs.values():
            print(f"wrote {path}")
    return 0
