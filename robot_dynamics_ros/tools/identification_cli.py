r"""``robot-dynamics identify``: fit a payload to recorded joint states and write node params.

::

    robot-dynamics identify panda calib.mcap --lock panda_finger_joint1=0.02 \
        --frame panda_hand [--topic /joint_states] [--offsets] [--scales] [--inertia] \
        [-o payload.yaml] [--json]

Reads the recording (rosbag2 sqlite3/MCAP or CSV, :mod:`robot_dynamics_ros.core.recording`),
fits by :func:`robot_dynamics_ros.core.identification.identify_payload`, prints the report
(samples used, rank, condition number, every parameter with its standard deviation or "not
identifiable", residual RMS per joint before and after the fit) and, when the payload was
identified, writes ``-o`` in the node's params-file format::

    robot_dynamics:
      ros__parameters:
        payload:
          mass: 1.5
          com: [0.02, -0.01, 0.09]
          inertia: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
          frame: "panda_hand"

so ``dynamics_node --ros-args --params-file config/panda.yaml --params-file payload.yaml``
serves the identified payload. Without ``--inertia`` the payload is a point mass (inertia 0).
With ``--offsets`` / ``--scales`` the file also holds ``torque_offsets`` / ``torque_scales``
(one value per joint in model order, under ``ros__parameters``), which the node applies as
``s ⊙ τ + o`` on every model torque, the model of the fit. A joint whose offset or scale the
data did not identify is written as the neutral value (offset 0, scale 1: no correction, what
the node does without the parameter), named in a comment on that line and in the report.

Exit status: 0 identified, 3 the data did not identify the payload (nothing written; the
report names the parameters it could not identify), 2 bad input.
"""

from __future__ import annotations

import json
import math

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.identification import (
    IdentificationOptions,
    IdentificationResult,
    identify_payload,
)
from robot_dynamics_ros.core.recording import read_recording
from robot_dynamics_ros.tools.cli_common import (
    add_lock_argument,
    in_directory,
    load_robot,
    make_parent,
    output_argument,
    print_table,
    print_unused_samples,
    write_text_atomically,
)
from robot_dynamics_ros.tools.full_identification_cli import add_full_arguments, run_full_identify

NOT_IDENTIFIED_EXIT = 3
#: The params file's name when ``-o`` names a directory.
PAYLOAD_FILE = "payload.yaml"

_UNITS = {"mass": "kg", "first_moment": "kg m", "inertia_origin": "kg m^2", "offset": "N m",
          "scale": "1"}


def add_identify_parser(commands) -> None:
    """Add the ``identify`` subcommand to ``robot-dynamics``'s subparsers."""
    defaults = IdentificationOptions()
    parser = commands.add_parser(
        "identify", help="fit a payload (and offsets/scales) to recorded joint states",
        description=__doc__.split("\n\n")[0])
    parser.add_argument("robot", help="example-robot-data name (panda, ur5, ...) or URDF path")
    parser.add_argument("recording", help="rosbag2 directory, .mcap, .db3, or CSV file")
    parser.add_argument("--frame", help="model frame carrying the payload (payload model)")
    parser.add_argument("--topic", default="/joint_states", help="JointState topic in the bag")
    parser.add_argument("--offsets", action="store_true", help="fit a torque offset per joint")
    parser.add_argument("--scales", action="store_true",
                        help="fit a scale of the model torque per joint")
    parser.add_argument("--inertia", action="store_true",
                        help="fit the inertia too (uses all samples, needs rich motion)")
    parser.add_argument("-o", "--output", type=output_argument,
                        help="write the payload as a node params YAML (a directory, out/ or "
                             f"one that exists, gets {PAYLOAD_FILE} inside it)")
    parser.add_argument("--json", action="store_true", help="machine-readable report")
    add_lock_argument(parser)
    parser.add_argument("--gravity", type=float, nargs=3, default=(0.0, 0.0, -9.81),
                        metavar=("GX", "GY", "GZ"), help="world gravity, m/s^2")
    parser.add_argument("--max-velocity", type=float, default=defaults.max_velocity,
                        help="quasi-static limit on |qd|, rad/s (default %(default)s)")
    parser.add_argument("--max-acceleration", type=float, default=defaults.max_acceleration,
                        help="quasi-static limit on |qdd|, rad/s^2 (default %(default)s)")
    parser.add_argument("--acceleration-window", type=int,
                        default=defaults.acceleration_window,
                        help="moving-average samples of the qdd estimate (default %(default)s)")
    parser.add_argument("--rcond", type=float, default=defaults.rcond,
                        help="relative singular value below which data does not identify "
                             "(default %(default)s)")
    add_full_arguments(parser)


def _number(value: float | None, digits: int = 6) -> str:
    if value is None:
        return "not identifiable"
    return "inf" if math.isinf(value) else f"{value:.{digits}g}"


def _yaml_float(value: float) -> str:
    """A float YAML (and rcl) read back as a double: always a dot, never an exponent."""
    text = f"{value:.12f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def drive_parameters(result: IdentificationResult) -> dict[str, tuple[list[float], list[str]]]:
    """``torque_offsets`` / ``torque_scales`` of the fit, for the node (only those fitted).

    Each value is (one number per joint in ``result.joint_names`` order, the joints written as
    the neutral value because the data did not identify them: offset 0, scale 1).
    """
    parameters = {}
    for name, fitted, neutral in (("torque_offsets", result.offsets, 0.0),
                                  ("torque_scales", result.scales, 1.0)):
        if fitted:
            values = [fitted[joint] for joint in result.joint_names]
            parameters[name] = ([neutral if value is None else value for value in values],
                                [joint for joint, value in zip(result.joint_names, values,
                                                               strict=True) if value is None])
    return parameters


def params_yaml(result: IdentificationResult, source: str) -> str:
    """The node params-file text of the identified payload (``result.payload`` must be set)."""
    payload = result.payload
    com = ", ".join(_yaml_float(x) for x in payload.com)
    inertia = ", ".join(_yaml_float(x) for x in payload.inertia)
    inertia_note = "identified" if result.inertia_fitted else "not fitted: point mass"
    return (
        f"# Payload identified by robot-dynamics identify from {source}\n"
        f"# {result.samples_used} samples, rank {result.rank}/{len(result.parameter_names)}, "
        f"condition number {result.condition_number:.4g}; inertia {inertia_note}.\n"
        "robot_dynamics:\n"
        "  ros__parameters:\n"
        "    payload:\n"
        f"      mass: {_yaml_float(payload.mass)}  # kg\n"
        f"      com: [{com}]  # m, in payload.frame\n"
        f"      inertia: [{inertia}]  # kg m^2 about the com\n"
        f"      frame: \"{payload.frame}\"\n"
    ) + "".join(
        f"    {name}: [{', '.join(_yaml_float(x) for x in values)}]  # "
        + ("N m" if name == "torque_offsets" else "1") + ", model joint order"
        + (f"; not identifiable, written as {_yaml_float(float(name == 'torque_scales'))}: "
           + ", ".join(neutral) if neutral else "") + "\n"
        for name, (values, neutral) in drive_parameters(result).items())


def _print_report(result: IdentificationResult, robot: str,
                  options: IdentificationOptions) -> None:
    mode = ("all samples, qdd estimated" if options.fit_inertia else
            f"quasi-static: |qd| <= {options.max_velocity} rad/s, |qdd| <= "
            f"{options.max_acceleration} rad/s^2")
    print(f"identify: {robot}, payload on {result.frame}: {result.samples_used} of "
          f"{result.samples_total} samples used ({mode})")
    print(f"fit: rank {result.rank} of {len(result.parameter_names)} parameters, condition "
          f"number {_number(result.condition_number, 4)} (unit-norm columns)")
    rows = []
    for name, value, std in zip(result.parameter_names, result.estimates,
                                result.standard_deviations, strict=True):
        unit = _UNITS[name.split(".")[0]]
        if name.startswith("scale.") and value is not None:
            value += 1.0
        rows.append([f"{name} [{unit}]", _number(value), _number(std, 2) if std is not None
                     else "-"])
    print_table(["parameter", "value", "std"], rows)
    print()
    print_table(["joint", "rms before [N m]", "rms after [N m]"],
                [[name, before, after] for name, before, after in
                 zip(result.joint_names, result.rms_before, result.rms_after,
                     strict=True)])
    print()
    if result.unidentifiable:
        print("not identifiable from this data: " + ", ".join(result.unidentifiable))
    if result.payload is not None:
        payload = result.payload
        inertia = (", ".join(f"{x:.6g}" for x in payload.inertia) if result.inertia_fitted
                   else "not fitted (point mass)")
        com = ", ".join(f"{x:.6g}" for x in payload.com)
        print(f"payload: mass {payload.mass:.6g} kg, com ({com}) m in {payload.frame}, "
              f"inertia about com: {inertia}")
    for problem in result.problems:
        print(f"payload not identified: {problem}")
    for name, (_, neutral) in drive_parameters(result).items():
        if neutral:
            value = "1 (no correction)" if name == "torque_scales" else "0 (no correction)"
            print(f"{name}: not identifiable for {', '.join(neutral)}: written as {value}")


def run_identify(args) -> int:
    """Run ``robot-dynamics identify``; return the exit status (see the module docstring)."""
    if args.identified_model == "full":
        if args.scales:
            raise ValueError("--scales is fitted by --model payload only: the full model has "
                             "no scale columns (its calibration.yaml holds torque_offsets, "
                             "no torque_scales)")
        return run_full_identify(args)
    if not args.frame:
        raise ValueError("identify --model payload needs --frame (the link carrying it)")
    loaded = load_robot(args)
    dynamics = RobotDynamics(loaded, gravity=args.gravity)
    recording = read_recording(args.recording, dynamics.joint_names, args.topic)
    options = IdentificationOptions(
        fit_inertia=args.inertia, fit_offsets=args.offsets, fit_scales=args.scales,
        max_velocity=args.max_velocity, max_acceleration=args.max_acceleration,
        acceleration_window=args.acceleration_window, rcond=args.rcond,
    )
    result = identify_payload(dynamics, args.frame, recording, options)
    written = None
    output = in_directory(args.output, PAYLOAD_FILE) if args.output else None
    if result.payload is not None and output is not None:
        make_parent(output)  # as excite does
        write_text_atomically(output, params_yaml(result, recording.source))
        written = str(output)
    if args.json:
        report = result.to_dict()
        report.update(robot=loaded.name, recording=recording.source,
                      skipped_messages=recording.skipped,
                      repeated_times=recording.repeated_times, written=written,
                      node_parameters={name: {"values": values, "written_neutral": neutral}
                                       for name, (values, neutral)
                                       in drive_parameters(result).items()})
        print(json.dumps(report, indent=2))
    else:
        _print_report(result, loaded.name, options)
        print_unused_samples(recording)
        if written:
            print(f"wrote {written}")
        elif args.output:
            print(f"{output} not written: the payload was not identified")
    return 0 if result.payload is not None else NOT_IDENTIFIED_EXIT
