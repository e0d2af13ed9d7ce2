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
import math
import sys

import numpy as np

from robot_dynamics_ros.core.dynamics import DynamicsError, RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import LoadedModel, ModelLoadError, load_model
from robot_dynamics_ros.core.payload import Payload, PayloadError


def _load(args) -> LoadedModel:
    spec = args.robot
    locked = {}
    for item in args.lock or ():
        name, _, value = item.partition("=")
        locked[name] = float(value or 0.0)
    if "/" in spec or spec.endswith(".urdf"):
        return load_model(urdf_path=spec, locked_joints=locked)
    return load_model(robot=spec, locked_joints=locked)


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
            "lower": limits.lower if limits else None,
            "upper": limits.upper if limits else None,
            "velocity_limit": limits.velocity if limits else None,
            "effort_limit": limits.effort if limits else None,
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


def _print_table(headers: list[str], rows: list[list]) -> None:
    def fmt(value):
        if isinstance(value, float):
            return "inf" if math.isinf(value) else f"{value:.6g}"
        return "-" if value is None else str(value)

    cells = [[fmt(value) for value in row] for row in rows]
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(headers)]
    print("  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for row in cells:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)))


def _run(args) -> int:
    if args.command == "identify":
        from robot_dynamics_ros.tools.identification_cli import run_identify

        return run_identify(args)
    if args.command == "excite":
        from robot_dynamics_ros.tools.excitation_cli import run_excite

        return run_excite(args)
    loaded = _load(args)
    if args.command == "info":
        info = _info(loaded)
        if args.json:
            print(json.dumps(info, indent=2, default=str))
            return 0
        print(f"{info['robot']}  ({info['source']})")
        print(f"nq={info['nq']} nv={info['nv']} dof={info['dof']} "
              f"total mass={info['total_mass']:.4g} kg")
        _print_table(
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
    v = _vector(args.velocities, dof, "velocities")
    columns: dict[str, np.ndarray] = {"position": q}
    if args.command == "gravity":
        columns["gravity_torque"] = dynamics.gravity_torques(q)
    elif args.command == "inverse":
        a = _vector(args.accelerations, dof, "accelerations")
        tip = None
        if args.tip_frame:
            tip = TipWrench(args.tip_frame, tuple(args.tip_wrench))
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
        _print_table(["joint", *columns],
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
    common.add_argument("--lock", action="append", metavar="JOINT=VALUE",
                        help="lock a joint at a position (rad or m); repeatable")
    state = argparse.ArgumentParser(add_help=False)
    state.add_argument("-q", "--positions", type=float, nargs="+", help="rad / m, joint order")
    state.add_argument("-v", "--velocities", type=float, nargs="+", help="rad/s / m/s")
    state.add_argument("--gravity", type=float, nargs=3, default=(0.0, 0.0, -9.81),
                       metavar=("GX", "GY", "GZ"), help="world gravity, m/s^2")
    state.add_argument("--payload-mass", type=float, default=0.0, help="kg")
    state.add_argument("--payload-com", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                       help="centre of mass in the payload frame, m")
    state.add_argument("--payload-inertia", type=float, nargs=6, default=(0.0,) * 6,
                       metavar="I", help="ixx ixy ixz iyy iyz izz about the com, kg m^2")
    state.add_argument("--payload-frame", default="", help="frame carrying the payload")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("info", parents=[common], help="joints, nq/nv, masses, limits")
    commands.add_parser("gravity", parents=[common, state], help="gravity torques g(q)")
    inverse = commands.add_parser("inverse", parents=[common, state],
                                  help="inverse dynamics tau = M qdd + c + g (+ friction, tip)")
    inverse.add_argument("-a", "--accelerations", type=float, nargs="+", help="rad/s^2")
    inverse.add_argument("--tip-frame", default="", help="frame of the tip wrench")
    inverse.add_argument("--tip-wrench", type=float, nargs=6, default=(0.0,) * 6,
                         metavar="W", help="fx fy fz tx ty tz the robot applies, N and N m")
    forward = commands.add_parser("forward", parents=[common, state],
                                  help="forward dynamics qdd = M^-1 (tau - h)")
    forward.add_argument("-t", "--efforts", type=float, nargs="+", help="N m / N")
    try:
        from robot_dynamics_ros.tools.identification_cli import add_identify_parser
    except ImportError:
        add_identify_parser = None
    if add_identify_parser is not None:
        add_identify_parser(commands)
    from robot_dynamics_ros.tools.excitation_cli import add_excite_parser

    add_excite_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robot-dynamics``; returns the process exit code (2 on bad input)."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except (ModelLoadError, DynamicsError, PayloadError, ValueError, OSError) as error:
        print(f"robot-dynamics: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
