"""``robot-dynamics``: offline dynamics of a robot model from the command line (no ROS needed).

Subcommands::

    robot-dynamics info panda                          # joints, nq/nv, masses, limits
    robot-dynamics gravity panda -q 0 -0.785 0 -2.356 0 1.571 0.785 0.02
    robot-dynamics inverse ur5 -q ... -v ... -a ... [--tip-frame tool0 --tip-wrench 0 0 10 0 0 0]
    robot-dynamics forward ur5 -q ... -v ... -t ...
    robot-dynamics identify recording.mcap --frame panda_link8 -o payload.yaml
    robot-dynamics excite ur5 -o excitation            # trajectory for --model full
    robot-dynamics identify ur5 bag --model full -o calibration/

The robot is an example-robot-data name or a URDF path (anything containing ``/`` or ending in
``.urdf``). Positions default to zero, velocities, accelerations and efforts too. ``--json``
prints machine-readable output.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import LoadedModel, ModelLoadError
from robot_dynamics_ros.core.payload import Payload, PayloadError
from robot_dynamics_ros.tools.cli_common import (
    add_lock_argument,
    check_limits,
    finite_or_none,
    load_robot,
    print_table,
)
from robot_dynamics_ros.tools.excitation_cli import add_excite_parser, run_excite
from robot_dynamics_ros.tools.identification_cli import add_identify_parser, run_identify

#: Exit status when stdout is closed early (``robot-dynamics ... | head``): 128 + SIGPIPE, what
#: the shell reports for a C filter killed by SIGPIPE.
BROKEN_PIPE_EXIT = 141


def _vector(values, dof: int, label: str) -> np.ndarray:
    if values is None:
        return np.zeros(dof)
    if len(values) != dof:
        raise DynamicsError(f"--{label} needs {dof} values (one per joint), got {len(values)}")
    array = np.array(values, dtype=float)
    if not np.isfinite(array).all():
        raise DynamicsError(f"--{label} must be finite, got {list(values)}")
    return array


def _dynamics(args, loaded: LoadedModel) -> RobotDynamics:
    dynamics = RobotDynamics(loaded, gravity=args.gravity)
    if args.payload_mass:
        dynamics.set_payload(
            Payload(args.payload_mass, tuple(args.payload_com), tuple(args.payload_inertia),
                    args.payload_frame)
        )
    return dynamics


def _info(loaded: LoadedModel) -> dict:
    model = loaded.model
    joints = []
    independent = set(loaded.independent_joint_names)
    mimic = {m.name: m for m in loaded.mimic_joints}
    for joint_id in range(1, model.njoints):
        name = model.names[joint_id]
        limits = loaded.limits.get(name)
        joints.append({
            "name": name,
            "type": loaded.joint_types.get(name, "?"),
            "independent": name in independent,
            "mimics": mimic[name].leader if name in mimic else None,
            # No limit (continuous joint, absent attribute) is null, never +-Infinity.
            "lower": finite_or_none(limits.lower) if limits else None,
            "upper": finite_or_none(limits.upper) if limits else None,
            "velocity_limit": finite_or_none(limits.velocity) if limits else None,
            "effort_limit": finite_or_none(limits.effort) if limits else None,
            "child_body_mass": float(model.inertias[joint_id].mass),
        })
    return {
        "robot": loaded.name,
        "source": loaded.source,
        "nq": model.nq,
        "nv": model.nv,
        "dof": len(independent),
        "total_mass": float(sum(inertia.mass for inertia in model.inertias)),
        "joints": joints,
        "locked_joints": loaded.locked_joints,
        "warnings": loaded.warnings,
    }


def _run(args) -> int:
    if args.command == "identify":
        return run_identify(args)
    if args.command == "excite":
        return run_excite(args)
    loaded = load_robot(args)
    if args.command == "info":
        info = _info(loaded)
        if args.json:
            print(json.dumps(info, indent=2, default=str, allow_nan=False))
            return 0
        print(f"{info['robot']}  ({info['source']})")
        print(f"nq={info['nq']} nv={info['nv']} dof={info['dof']} "
              f"total mass={info['total_mass']:.4g} kg")
        print_table(
            ["joint", "type", "mimics", "lower", "upper", "vel.lim", "eff.lim", "mass [kg]"],
            [[j["name"], j["type"], j["mimics"], j["lower"], j["upper"], j["velocity_limit"],
              j["effort_limit"], j["child_body_mass"]] for j in info["joints"]],
        )
        for warning in info["warnings"]:
            print(f"warning: {warning}")
        return 0

    dynamics = _dynamics(args, loaded)
    dof = dynamics.dof
    q = _vector(args.positions, dof, "positions")
    check_limits(loaded, dynamics.joint_names, q, "--positions", args.strict_limits)
    v = _vector(getattr(args, "velocities", None), dof, "velocities")
    columns: dict[str, np.ndarray] = {"position": q}
    if args.command == "gravity":
        columns["gravity_torque"] = dynamics.gravity_torques(q)
    elif args.command == "inverse":
        a = _vector(args.accelerations, dof, "accelerations")
        tip = None
        if args.tip_wrench is not None and not args.tip_frame:
            raise DynamicsError("--tip-wrench needs --tip-frame (the frame it is expressed in)")
        if args.tip_frame:
            tip = TipWrench(args.tip_frame, tuple(args.tip_wrench or (0.0,) * 6))
        columns.update(velocity=v, acceleration=a,
                       effort=dynamics.inverse_dynamics(q, v, a, tip))
    else:
        tau = _vector(args.efforts, dof, "efforts")
        columns.update(velocity=v, effort=tau,
                       acceleration=dynamics.forward_dynamics(q, v, tau))
    if args.json:
        print(json.dumps({
            "robot": loaded.name,
            "joint_names": list(dynamics.joint_names),
            "gravity": dynamics.gravity.tolist(),
            **{key: value.tolist() for key, value in columns.items()},
        }, indent=2))
    else:
        print_table(["joint", *columns],
                     [[name, *(float(col[i]) for col in columns.values())]
                      for i, name in enumerate(dynamics.joint_names)])
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``robot-dynamics`` (exposed for tests and docs)."""
    parser = argparse.ArgumentParser(
        prog="robot-dynamics", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("robot", help="example-robot-data name (panda, ur5, ...) or URDF path")
    common.add_argument("--json", action="store_true", help="machine-readable output")
    add_lock_argument(common)
    # gravity takes a pose only; inverse and forward take velocities too (so that
    # `gravity -v ...` is a usage error, not an ignored option).
    pose = argparse.ArgumentParser(add_help=False)
    pose.add_argument("-q", "--positions", type=float, nargs="+", help="rad / m, joint order")
    pose.add_argument("--gravity", type=float, nargs=3, default=(0.0, 0.0, -9.81),
                      metavar=("GX", "GY", "GZ"), help="world gravity, m/s^2")
    pose.add_argument("--payload-mass", type=float, default=0.0, help="kg")
    pose.add_argument("--payload-com", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                      help="centre of mass in the payload frame, m")
    pose.add_argument("--payload-inertia", type=float, nargs=6, default=(0.0,) * 6,
                      metavar="I", help="ixx ixy ixz iyy iyz izz about the com, kg m^2")
    pose.add_argument("--payload-frame", default="", help="frame carrying the payload")
    motion = argparse.ArgumentParser(add_help=False)
    motion.add_argument("-v", "--velocities", type=float, nargs="+", help="rad/s / m/s")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("info", parents=[common], help="joints, nq/nv, masses, limits")
    commands.add_parser("gravity", parents=[common, pose], help="gravity torques g(q)")
    inverse = commands.add_parser("inverse", parents=[common, pose, motion],
                                  help="inverse dynamics tau = M qdd + c + g (+ friction, tip)")
    inverse.add_argument("-a", "--accelerations", type=float, nargs="+", help="rad/s^2")
    inverse.add_argument("--tip-frame", default="", help="frame of the tip wrench")
    inverse.add_argument("--tip-wrench", type=float, nargs=6, default=None,
                         metavar="W", help="fx fy fz tx ty tz the robot applies, N and N m "
                                           "(needs --tip-frame)")
    forward = commands.add_parser("forward", parents=[common, pose, motion],
                                  help="forward dynamics qdd = M^-1 (tau - h)")
    forward.add_argument("-t", "--efforts", type=float, nargs="+", help="N m / N")
    add_identify_parser(commands)
    add_excite_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robot-dynamics``; returns the process exit code (2 on bad input)."""
    args = build_parser().parse_args(argv)
    try:
        status = _run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except BrokenPipeError:
        # The reader left (`| head`): not an error of ours. Point stdout at /dev/null so that
        # the interpreter's final flush does not print "Exception ignored ... Broken pipe".
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return BROKEN_PIPE_EXIT
    except (ModelLoadError, DynamicsError, PayloadError, ValueError, OSError) as error:
        print(f"robot-dynamics: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
