r"""``robot-dynamics identify ROBOT RECORDING --model full``: calibrate the whole arm.

::

    robot-dynamics identify ur5 excitation.mcap --model full -o calibration/ \
        [--offsets] [--validation-fraction 0.25] [--topic /joint_states] [--json]

Fits the base parameters of every link, viscous and Coulomb friction and armature per joint
(optionally torque offsets) to the recording by
:func:`robot_dynamics_ros.core.full_identification.identify_arm` (weighted least squares, then a
physically consistent model), holding out the last ``--validation-fraction`` of the recording.
With ``-o DIR`` it writes:

* ``DIR/<robot>_calibrated.urdf``: the input URDF with calibrated ``<inertial>`` of every moving
  link and ``<dynamics damping friction>`` of every joint (loads in the node, the CLI and
  Pinocchio);
* ``DIR/calibration.yaml``: node params (``urdf_path`` of that URDF, ``friction.viscous``,
  ``friction.coulomb``, ``armature`` and ``torque_offsets``; zeros without ``--offsets``)::

      dynamics_node --ros-args --params-file config/ur5.yaml --params-file DIR/calibration.yaml

* ``DIR/report.md`` with ``DIR/validation.png`` (measured vs predicted torque per joint on the
  held-out segment, nominal and calibrated) and ``DIR/rms.png``; ``DIR/identification.json``.

Exit status: 0 calibrated, 3 the recording cannot identify the model (the reason is printed,
nothing is written), 2 bad input.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.full_identification import (
    ArmIdentification,
    ArmIdentificationOptions,
    calibrated_model_urdf,
    identify_arm,
    link_report,
    node_parameters,
)
from robot_dynamics_ros.core.recording import read_recording
from robot_dynamics_ros.tools.cli_common import (
    OutputSet,
    load_robot,
    make_parent,
    print_unused_samples,
)

NOT_IDENTIFIED_EXIT = 3


def add_full_arguments(parser) -> None:
    """Add the ``--model full`` options to the ``identify`` parser."""
    defaults = ArmIdentificationOptions()
    parser.add_argument("--model", dest="identified_model", choices=("payload", "full"),
                        default="payload",
                        help="payload (default): a payload on --frame; full: every link's "
                             "inertia, friction and armature, a calibrated URDF (-o is then a "
                             "directory)")
    parser.add_argument("--validation-fraction", type=float,
                        default=defaults.validation_fraction,
                        help="full: last fraction of the recording held out for validation "
                             "(default %(default)s)")
    parser.add_argument("--coulomb-velocity-scale", type=float,
                        default=defaults.coulomb_velocity_scale,
                        help="full: Coulomb column tanh(qd/eps) with this eps in rad/s "
                             "(default 0: sign(qd), the node's model)")
    parser.add_argument("--no-physical", action="store_true",
                        help="full: skip the physically consistent fit (report only)")


def _yaml_float(value: float) -> str:
    """A float YAML (and rcl) reads back as a double: a dot, no exponent."""
    text = f"{value:.12f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def calibration_yaml(result: ArmIdentification, urdf_path: Path, source: str) -> str:
    """The node params-file text of the calibration (see the module docstring).

    Nested like the node's other params files (``friction: {viscous: [...]}``); read back
    flat (:func:`flat_parameters`) the names are the node's ``friction.viscous`` etc.
    """
    values = node_parameters(result)
    lines = [
        f"# Calibrated by robot-dynamics identify --model full from {source}",
        f"# {result.samples_fit} fit samples, {result.basis.rank} base parameters, condition "
        f"number {result.condition_number:.4g}; joint order: {', '.join(result.joint_names)}",
        "robot_dynamics:",
        "  ros__parameters:",
        f"    urdf_path: \"{urdf_path.resolve()}\"",
    ]
    def line(key, indent):
        unit = {"viscous": "N m s/rad", "coulomb": "N m", "armature": "kg m^2",
                "torque_offsets": "N m"}[key.split(".")[-1]]
        array = ", ".join(_yaml_float(x) for x in values[key])
        return f"{indent}{key.split('.')[-1]}: [{array}]  # {unit}"

    lines += ["    friction:", line("friction.viscous", "      "),
              line("friction.coulomb", "      "), line("armature", "    "),
              line("torque_offsets", "    ")]
    return "\n".join(lines) + "\n"


def flat_parameters(params_text: str, node: str = "robot_dynamics") -> dict:
    """A params file's ``ros__parameters`` of ``node`` as ``{"a.b": value}`` (like rcl)."""
    import yaml

    def flatten(tree, prefix=""):
        for key, value in tree.items():
            if isinstance(value, dict):
                yield from flatten(value, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}", value

    return dict(flatten(yaml.safe_load(params_text)[node]["ros__parameters"]))


def joint_parameter_std(result: ArmIdentification, joint: str, suffix: str) -> float | None:
    """Standard deviation of a joint coefficient when it is a base parameter on its own."""
    column = result.regressor.joint_column(result.joint_names.index(joint), suffix)
    rows = np.flatnonzero(result.basis.base_columns == column)
    if rows.size == 0:
        return None
    row = result.basis.combination[rows[0]]
    if np.count_nonzero(np.abs(row) > 1e-6) != 1:  # numerical dust of K = R11⁻¹R12 aside
        return None
    return float(result.base_std[rows[0]])


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return f"{value:.{digits}g}"


def report_markdown(result: ArmIdentification, dynamics: RobotDynamics, robot: str,
                    source: str) -> str:
    """The markdown report (tables of RMS, links, joints, base parameters)."""
    lines = [f"# Calibration of {robot}", "",
             f"Recording: `{source}`: {result.samples_total} samples, {result.samples_fit} "
             f"fitted, {result.samples_validation} held out for validation (the last part).",
             f"Base parameters: {result.basis.rank} of {result.regressor.count} (numerical "
             "reduction), condition number of the unit-column base regressor "
             f"{result.condition_number:.4g}.", ""]
    rms_nominal = result.rms_validation_nominal
    rms_calibrated = result.rms_validation_calibrated
    lines += ["## Torque RMS per joint, validation segment (measured - predicted)", "",
              "| joint | noise std [N m] | nominal [N m] | calibrated [N m] |",
              "|---|---|---|---|"]
    for j, joint in enumerate(result.joint_names):
        lines.append(f"| {joint} | {_fmt(result.noise_std[j])} | "
                     f"{_fmt(None if rms_nominal is None else rms_nominal[j])} | "
                     f"{_fmt(None if rms_calibrated is None else rms_calibrated[j])} |")
    if rms_nominal is not None:
        lines += ["", f"Overall: nominal {_fmt(float(np.sqrt(np.mean(rms_nominal ** 2))))} N m, "
                  f"calibrated {_fmt(float(np.sqrt(np.mean(rms_calibrated ** 2))))} N m.", "",
                  "![measured vs predicted](validation.png)", "", "![RMS](rms.png)"]
    lines += ["", "## Joints", "",
              "| joint | viscous [N m s/rad] | Coulomb [N m] | armature [kg m^2] "
              "| offset [N m] |", "|---|---|---|---|---|"]
    for joint in result.joint_names:
        cells = []
        for suffix in ("viscous", "coulomb", "armature", "offset"):
            if suffix not in result.regressor.joint_parameters:
                cells.append("not fitted")
                continue
            std = joint_parameter_std(result, joint, suffix)
            value = _fmt(result.joint_parameter(joint, suffix))
            cells.append(f"{value} ± {_fmt(std, 2)}" if std is not None
                         else f"{value} (in a combination)")
        lines.append(f"| {joint} | " + " | ".join(cells) + " |")
    if result.clamped_to_zero:
        lines += ["", "Held at 0 (the fit wanted them negative): "
                  + ", ".join(result.clamped_to_zero) + "."]
    lines += ["", "## Links (physically consistent fit, link frames)", "",
              "| link | mass nominal [kg] | mass [kg] | com [m] | principal moments [kg m^2] "
              "| physical |", "|---|---|---|---|---|---|"]
    for row in link_report(result, dynamics):
        com = ", ".join(f"{x:.4f}" for x in row["com"])
        moments = ", ".join(f"{x:.3g}" for x in row["principal_moments"])
        lines.append(f"| {row['link']} | {row['mass_nominal']:.4g} | {row['mass']:.4g} | "
                     f"({com}) | {moments} | {'yes' if row['physical'] else 'NO'} |")
    combination = result.basis.combination
    unseen = [name for name, column in zip(result.regressor.names, combination.T, strict=True)
              if not np.any(np.abs(column) > 1e-6)]
    combined = [name for k, name in enumerate(result.regressor.names)
                if name not in unseen and k not in set(result.basis.base_columns.tolist())]
    lines += ["", "## Identifiability", "",
              f"- rank {result.basis.rank} of {result.regressor.count} parameters; condition "
              f"number of this recording's base regressor {result.condition_number:.4g}",
              f"- no torque depends on ({len(unseen)}): " + (", ".join(unseen) or "none"),
              f"- identifiable only in the combinations below ({len(combined)}): "
              + (", ".join(combined) or "none"),
              f"- samples not used: {result.samples_excluded} near velocity reversals or time "
              f"gaps, {result.samples_outliers} outliers (> 5 robust std)"]
    lines += ["", f"Excess cost of the physical model over the unconstrained fit: "
              f"{result.consistency_cost:.3g} (chi-square, in noise units; about the number "
              "of base parameters or less means the constraint cost nothing).", "",
              "## Base parameters (weighted least squares)", "",
              "| # | combination | value | std | relative std |", "|---|---|---|---|---|"]
    for k, (name, value, std) in enumerate(zip(result.basis.names(digits=3),
                                               result.base_estimates, result.base_std,
                                               strict=True)):
        relative = abs(std / value) if value else math.inf
        lines.append(f"| {k} | `{name}` | {value:.6g} | {std:.2g} | {relative:.1%} |")
    return "\n".join(lines) + "\n"


def write_plots(result: ArmIdentification, directory: Path, files: OutputSet) -> list[Path]:
    """validation.png (measured vs predicted per joint) and rms.png, as part of ``files``.

    Needs matplotlib. Returns the paths the plots will have once ``files`` is done.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if result.validation_times is not None:
        dof = len(result.joint_names)
        figure, axes = plt.subplots(dof, 1, figsize=(9, 1.8 * dof), sharex=True)
        axes = np.atleast_1d(axes)
        times = result.validation_times - result.validation_times[0]
        # samples left out (reversals, gaps) leave holes: break the lines there
        steps = np.diff(times)
        holes = np.flatnonzero(steps > 1.5 * np.median(steps)) + 1 if steps.size else []
        times = np.insert(times, holes, np.nan)

        def broken(values):
            return np.insert(values, holes, np.nan)

        for j, axis in enumerate(axes):
            axis.plot(times, broken(result.validation_measured[:, j]), color="0.6", lw=0.8,
                      label="measured")
            axis.plot(times, broken(result.validation_nominal[:, j]), "--", color="tab:red",
                      lw=1.0, label="nominal")
            axis.plot(times, broken(result.validation_calibrated[:, j]), color="tab:blue",
                      lw=1.0, label="calibrated")
            axis.set_ylabel(f"{result.joint_names[j]}\n[N m]", fontsize=7)
        axes[0].legend(loc="upper right", fontsize=7, ncol=3)
        axes[-1].set_xlabel("time in the validation segment [s] (gaps: samples near velocity "
                            "reversals, not used)")
        figure.tight_layout()
        path = directory / "validation.png"
        figure.savefig(files.temporary(path), dpi=90)
        plt.close(figure)
        written.append(path)
        figure, axis = plt.subplots(figsize=(8, 3))
        index = np.arange(dof)
        axis.bar(index - 0.2, result.rms_validation_nominal, 0.4, label="nominal",
                 color="tab:red")
        axis.bar(index + 0.2, result.rms_validation_calibrated, 0.4, label="calibrated",
                 color="tab:blue")
        axis.set_yscale("log")
        axis.set_xticks(index, result.joint_names, rotation=30, fontsize=7)
        axis.set_ylabel("validation RMS [N m]")
        axis.legend(fontsize=8)
        figure.tight_layout()
        path = directory / "rms.png"
        figure.savefig(files.temporary(path), dpi=90)
        plt.close(figure)
        written.append(path)
    return written


def _print_summary(result: ArmIdentification, robot: str) -> None:
    print(f"identify --model full: {robot}: {result.samples_fit} fit + "
          f"{result.samples_validation} validation samples; {result.basis.rank} base "
          f"parameters of {result.regressor.count}; condition number "
          f"{result.condition_number:.4g}")
    for problem in result.problems:
        print(f"not identified: {problem}")
    for line in result.weak_directions:
        print(f"  weak direction: {line}")
    if not result.identified:
        return
    print("joint                          noise     rms nominal  rms calibrated  [N m, "
          "validation]")
    for j, joint in enumerate(result.joint_names):
        nominal = (result.rms_validation_nominal[j] if result.rms_validation_nominal is not None
                   else math.nan)
        calibrated = (result.rms_validation_calibrated[j]
                      if result.rms_validation_calibrated is not None else math.nan)
        print(f"{joint:30s} {result.noise_std[j]:8.4g}  {nominal:11.4g}  {calibrated:14.4g}")
    for link, problems in result.link_problems.items():
        print(f"warning: link {link}: {'; '.join(problems)}")


def run_full_identify(args) -> int:
    """Run ``identify --model full``; return the exit status (see the module docstring)."""
    loaded = load_robot(args)
    dynamics = RobotDynamics(loaded, gravity=args.gravity)
    recording = read_recording(args.recording, dynamics.joint_names, args.topic)
    options = ArmIdentificationOptions(
        fit_offsets=args.offsets, coulomb_velocity_scale=args.coulomb_velocity_scale,
        validation_fraction=args.validation_fraction,
        acceleration_window=args.acceleration_window,
        physical=not args.no_physical)
    result = identify_arm(dynamics, recording, options)
    written = []
    if result.identified and args.output:
        directory = Path(args.output)
        urdf_path = directory / f"{loaded.name}_calibrated.urdf"
        params_path = directory / "calibration.yaml"
        make_parent(params_path)
        report_path = directory / "report.md"
        json_path = directory / "identification.json"
        # One set: an interrupted rerun must not leave a new URDF beside the old calibration.
        with OutputSet() as files:
            files.write_text(urdf_path, calibrated_model_urdf(dynamics, result))
            files.write_text(params_path, calibration_yaml(result, urdf_path, recording.source))
            files.write_text(report_path, report_markdown(result, dynamics, loaded.name,
                                                          recording.source))
            files.write_text(json_path, json.dumps(result.summary(), indent=2))
            written = [urdf_path, params_path, report_path, json_path,
                       *write_plots(result, directory, files)]
    if args.json:
        report = result.summary()
        report.update(robot=loaded.name, recording=recording.source,
                      skipped_messages=recording.skipped,
                      repeated_times=recording.repeated_times,
                      written=[str(p) for p in written])
        print(json.dumps(report, indent=2))
    else:
        _print_summary(result, loaded.name)
        print_unused_samples(recording)
        for path in written:
            print(f"wrote {path}")
        if args.output and not written:
            print(f"{args.output}: nothing written (not identified)")
    return 0 if result.identified else NOT_IDENTIFIED_EXIT
