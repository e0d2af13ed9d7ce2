#!/usr/bin/env python3
"""Mutation check: every listed deliberate bug must make its listed tests fail.

Each mutant names a file, an exact snippet of it (the *anchor*, which must occur exactly once)
and its replacement, and the tests that must kill it. For each mutant the repository's files
(``git ls-files``: tracked and untracked-but-not-ignored, as they are in the work tree now) are
copied to a temporary directory, the snippet is replaced there, and ``python -m pytest`` runs
the listed tests in that copy with ``PYTHONPATH`` on the copy, so the mutated package is what
the tests and their subprocesses import. The work tree is never modified.

Before the mutants, the union of their tests runs once on an unmutated copy: a test that fails
without a mutant proves nothing. A mutant is *killed* when pytest reports failed tests (exit
status 1), *survived* when they pass (0); any other status (collection error, timeout) is an
*error*. Every run takes its own ROS domain id (``test/conftest.py``), so mutants never meet.

Exit status: 0 when every mutant is killed, 1 when one survived or errored, 2 when an anchor
is missing or ambiguous, the baseline fails, or the ROS environment is unsafe.

Usage: ``make mutate`` or ``python scripts/mutate.py [--list] [--check] [--only NAME ...]``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    """One deliberate bug: ``original`` (exactly once in ``path``) becomes ``replacement``."""

    name: str
    path: str  # relative to the repository root
    original: str
    replacement: str
    tests: tuple[str, ...]  # pytest node ids or files, relative to the repository root
    why: str


TIMEOUTS = "test/test_timeouts_and_clamp.py"
SERVER = "test/test_dynamics_server.py"  # plain pytest, ~1 s a test: listed first (-x stops there)
MERGER = "test/test_joint_mapping.py"
DYNAMICS_SERVER = "robot_dynamics_ros/server/dynamics_server.py"
MESSAGES = "robot_dynamics_ros/ros/messages.py"
MERGER_CODE = "robot_dynamics_ros/core/joint_state_merger.py"

# ---------------------------------------------------------------------------------------------
# Anchors in robot_dynamics_ros/server/ and ros/ (the serving core and the message conversions).
# The ROS node tests stay on the lists after the server tests: they check the same behaviour
# through rclpy, and run only when the fast tests let a mutant through.
# ---------------------------------------------------------------------------------------------
NODE_AND_SERVER_MUTANTS = (
    Mutant(
        "mimic_follower_fd_zero", MESSAGES,
        "full[:, names.index(mimic.name)] = mimic.multiplier * values[:, leader]",
        "full[:, names.index(mimic.name)] = 0.0 * values[:, leader]",
        (f"{SERVER}::test_forward_dynamics_answer_gives_a_mimic_follower_multiplier_times_"
         "leader",
         f"{TIMEOUTS}::test_forward_dynamics_answers_the_panda_finger_follower_as_multiplier_"
         "times_leader"),
        "issue 16 #1: FD answers 0 for a mimic follower instead of multiplier × leader"),
    Mutant(
        "tip_wrench_timeout_removed", DYNAMICS_SERVER,
        "if stored is None or (timeout and now - stored[0] > timeout):",
        "if stored is None:",
        (f"{SERVER}::test_tip_wrench_refused_in_unknown_frame_or_non_finite_previous_stays_"
         "until_timeout",
         f"{TIMEOUTS}::test_tip_wrench_timeout"),
        "issue 16 #2: a tip wrench is applied for ever"),
    Mutant(
        "reference_timeout_removed", DYNAMICS_SERVER,
        "if reference is None or (timeout and now - reference[0] > timeout):",
        "if reference is None:",
        (f"{SERVER}::test_reference_expires_after_reference_timeout",
         f"{TIMEOUTS}::test_reference_timeout"),
        "issue 16 #3: a reference drives τ_ff for ever"),
    Mutant(
        "clamp_shortcut_largest_limit", DYNAMICS_SERVER,
        "        if all_within(torques, serving.effort_bounds):\n            excess = -math.inf",
        "        if float(np.abs(torques).max()) <= float(serving.effort_limits.max()):\n"
        "            excess = -math.inf",
        (f"{SERVER}::test_torques_clamped_to_each_joints_limit_and_saturations_counted",
         f"{TIMEOUTS}::test_twenty_newton_metres_on_a_twelve_newton_metre_wrist_joint_are_"
         "clamped"),
        "issue 16 #4: 20 N·m on a 12 N·m joint escapes the clamp when all are below 87 N·m"),
    Mutant(
        "stale_comparison_flipped", DYNAMICS_SERVER,
        "        if age <= timeout:\n            return None\n        zero = self._go_stale(",
        "        if age > timeout:\n            return None\n        zero = self._go_stale(",
        (f"{SERVER}::test_stale_stops_or_zeros_once_reports_error_and_resumes",
         "test/test_stale_and_limits.py::test_stale_stops_outputs_reports_error_and_resumes"),
        "fresh joint_states are declared stale and stale ones never are"),
    Mutant(
        "unknown_request_names_accepted", MESSAGES,
        "unknown = [name for name in names if name not in index_of and name not in ignored]",
        "unknown = []",
        (f"{SERVER}::test_bad_reference_or_trajectory_refused_with_the_reason",
         "test/test_node_inprocess.py::test_forward_dynamics_errors_and_blocking_call"),
        "a request naming a joint the model lacks is not refused for that reason"),
    Mutant(
        "command_joints_sorted", "robot_dynamics_ros/server/serving.py",
        "[index_of[name] for name in settings.command_joints]",
        "[index_of[name] for name in sorted(settings.command_joints)]",
        (f"{SERVER}::test_command_outputs_follow_the_command_joints_order",
         "test/test_node_inprocess.py::test_gravity_command_in_command_joints_order"),
        "~/gravity/command in alphabetical instead of command_joints order"),
    Mutant(
        "payload_ramp_ends_halfway", "robot_dynamics_ros/server/serving.py",
        "        if alpha >= 1.0:\n            return target, True",
        "        if alpha >= 0.5:\n            return target, True",
        (f"{SERVER}::test_payload_change_ramps_linearly_between_the_two_models",
         "test/test_payload_ramp.py"),
        "the payload jumps to its target half-way through the transition time"),
    Mutant(
        "payload_ramp_twice_as_fast", "robot_dynamics_ros/server/serving.py",
        "min(1.0, (now - self.start_time) / self.duration)",
        "min(1.0, 2.0 * (now - self.start_time) / self.duration)",
        (f"{SERVER}::test_payload_change_ramps_linearly_between_the_two_models",
         "test/test_payload_ramp.py"),
        "the blend does not follow payload.transition_time"),
    # --- serving rules that came with the ROS-free server (wave 2)
    Mutant(
        "stale_at_exactly_the_timeout", DYNAMICS_SERVER,
        "        if age <= timeout:\n            return None",
        "        if age < timeout:\n            return None",
        (f"{SERVER}::test_stale_stops_or_zeros_once_reports_error_and_resumes",),
        "joint_states exactly stale_timeout old are declared stale (the limit is inclusive)"),
    Mutant(
        "other_robots_message_counts_as_fresh", DYNAMICS_SERVER,
        "        if not update.matched:\n            return None",
        "        if False:\n            return None",
        (f"{SERVER}::test_message_with_only_other_robots_joints_is_not_fresh_data",),
        "a message naming none of this robot's joints postpones staleness and republishes"),
    Mutant(
        "activation_ramp_ignored", DYNAMICS_SERVER,
        "if self._activated_at is None or self._ramp <= 0.0:",
        "if True:",
        (f"{SERVER}::test_activation_ramps_every_torque_output_linearly",),
        "full torque the instant a lifecycle node is activated (no activation ramp)"),
    Mutant(
        "activation_ramp_twice_as_long", DYNAMICS_SERVER,
        "min(1.0, max(0.0, (now - self._activated_at) / self._ramp))",
        "min(1.0, max(0.0, (now - self._activated_at) / (2.0 * self._ramp)))",
        (f"{SERVER}::test_activation_ramps_every_torque_output_linearly",),
        "the output gain does not follow the activation ramp duration"),
    Mutant(
        "inactive_outputs_published", DYNAMICS_SERVER,
        "        if not self._active:\n            return None  # inactive (lifecycle)",
        "        if False:\n            return None  # inactive (lifecycle)",
        (f"{SERVER}::test_inactive_server_merges_but_outputs_nothing_and_refuses_requests",),
        "an inactive (lifecycle) node publishes torques from joint_states"),
    Mutant(
        "non_finite_torques_published", DYNAMICS_SERVER,
        "        if excess != excess or excess == math.inf:",
        "        if False:",
        (f"{SERVER}::test_non_finite_computed_torque_not_published",),
        "a torque output with inf / NaN is published instead of refused"),
    Mutant(
        "stamp_ordering_reset_without_stale", DYNAMICS_SERVER,
        "if count + 1 < ORDERING_RESET_AFTER_MESSAGES or now - first < ORDERING_RESET_AFTER_S:",
        "if False:",
        (f"{SERVER}::test_stamp_backwards_refused_until_a_stale_period_resets_the_ordering",),
        "an older stamp resets the ordering at once (not after a stale period or a long run)"),
    Mutant(
        "lifecycle_transition_from_any_state", "robot_dynamics_ros/server/lifecycle.py",
        "matches = [t for t in available if t.id == transition_id]",
        "matches = [t for t in TRANSITIONS if t.id == transition_id]",
        ("test/test_lifecycle_machine.py::test_invalid_requests_are_refused_without_running_a_"
         "callback",),
        "ChangeState by id runs a transition that is not valid in the current state"),
    Mutant(
        "lifecycle_label_from_any_state", "robot_dynamics_ros/server/lifecycle.py",
        "matches = [t for t in available if t.label == label]",
        "matches = [t for t in TRANSITIONS if t.label == label]",
        ("test/test_lifecycle_machine.py::test_invalid_requests_are_refused_without_running_a_"
         "callback",),
        "ChangeState by label runs a transition that is not valid in the current state"),
)

# ---------------------------------------------------------------------------------------------
# Anchors in robot_dynamics_ros/core/ (ROS-free dynamics and joint-state merging).
# ---------------------------------------------------------------------------------------------
CORE_MUTANTS = (
    Mutant(
        "gravity_sign", "robot_dynamics_ros/core/dynamics.py",
        "self.model.gravity = pin.Motion(vector, np.zeros(3))",
        "self.model.gravity = pin.Motion(-vector, np.zeros(3))",
        (f"{SERVER}::test_good_joint_states_give_the_closed_form_gravity",
         "test/test_reference_rnea.py::test_panda_mimic_finger"),
        "gravity pulls up"),
    Mutant(
        "coriolis_half_velocity", "robot_dynamics_ros/core/dynamics.py",
        "        bias_full = np.array(pin.nonLinearEffects(self.model, self.data, q_full, "
        "v_full))\n        bias_full -= pin.computeGeneralizedGravity",
        "        bias_full = np.array(pin.nonLinearEffects(self.model, self.data, q_full,"
        " 0.5 * v_full))\n        bias_full -= pin.computeGeneralizedGravity",
        ("test/test_reference_rnea.py::test_panda_mimic_finger",),
        "c(q, q̇) evaluated at q̇/2: a quarter of the Coriolis and centrifugal torques"),
    Mutant(
        "mimic_multiplier_one", "robot_dynamics_ros/core/joint_mapping.py",
        "self.multiplier[joint.idx_v] = mimic.multiplier",
        "self.multiplier[joint.idx_v] = 1.0",
        ("test/test_reference_rnea.py::test_random_chain_matches_reference[mimic-0]",
         f"{TIMEOUTS}::test_forward_dynamics_follower_with_a_multiplier_other_than_one"),
        "every mimic follower copies its leader (multiplier ignored)"),
    Mutant(
        "non_finite_positions_accepted", MERGER_CODE,
        "if not math.isfinite(total):",
        "if False:",
        (f"{SERVER}::test_bad_joint_states_refused_whole_state_untouched[nan_position]",
         "test/test_bad_input.py::test_bad_joint_states_rejected_with_reason_good_ones_still_"
         "served[nan_position]"),
        "NaN joint positions are merged instead of refused"),
    Mutant(
        "pure_reordering_taken_as_model_order", MERGER_CODE,
        "message_positions == list(range(dof)) == state_positions and len(names) == dof",
        "len(names) == dof",
        ("test/test_joint_order.py::test_merger_permutes_a_message_of_exactly_the_models_"
         "joints", "test/test_joint_order.py"),
        "a message with exactly the model's joints in another order is copied unpermuted"),
    Mutant(
        "stamp_backwards_accepted", MERGER_CODE,
        "            if stamp_ns < newest:",
        "            if False:",
        (f"{MERGER}::test_stamp_must_not_go_backwards_per_joint",
         f"{SERVER}::test_stamp_backwards_refused_until_a_stale_period_resets_the_ordering"),
        "a joint_states message older than the last accepted one is merged"),
    Mutant(
        "partial_message_ordered_against_every_joint", MERGER_CODE,
        "newest = max(self._full_stamp_ns, int(self.last_stamp_ns[state_index].max()))",
        "newest = self._newest_stamp_ns",
        (f"{MERGER}::test_stamp_must_not_go_backwards_per_joint",),
        "a second driver's partial message (own clock phase) is refused against another's "
        "joints"),
    Mutant(
        "ignored_names_reported_unknown", MERGER_CODE,
        "            elif name not in self.ignored_names:\n                unknown.append(name)",
        "            else:\n                unknown.append(name)",
        (f"{MERGER}::test_unknown_names_are_reported_and_ignored_names_accepted_silently",),
        "mimic followers and locked joints in joint_states are warned about as unknown"),
    Mutant(
        "clamp_sign", "robot_dynamics_ros/core/dynamics.py",
        "return np.clip(torques, -limits, limits), saturated",
        "return np.clip(torques, limits - limits, limits), saturated",
        (f"{SERVER}::test_negative_torque_beyond_the_limit_is_clamped_to_minus_the_limit",
         f"{TIMEOUTS}::test_twenty_newton_metres_on_a_twelve_newton_metre_wrist_joint_are_"
         "clamped",),
        "negative torques are clamped to 0 instead of −limit"),
    Mutant(
        "payload_keeps_stale_batch_models", "robot_dynamics_ros/core/dynamics.py",
        "        self.payloads = weighted_payloads\n        self._pool = None",
        "        self.payloads = weighted_payloads",
        ("test/test_payload_batch.py",),
        "batched dynamics keep using the model pool built before the payload changed"),
    Mutant(
        "coupled_batch_fd_without_friction", "robot_dynamics_ros/core/dynamics.py",
        "        if extra is not None:\n            bias += extra\n        coupling = "
        "layout.coupling",
        "        coupling = layout.coupling",
        ("test/test_soak.py",),
        "batched FD of a mimic model (the soak's Panda) forgets the finger damping"),
    Mutant(
        "torque_offsets_left_out_of_the_seam", "robot_dynamics_ros/core/dynamics.py",
        "        if self._has_offsets:\n            torques = torques + self._torque_offsets",
        "        if False:\n            torques = torques + self._torque_offsets",
        ("test/test_torque_offsets.py",
         f"{SERVER}::test_torque_offsets_on_every_model_torque_output_and_off_the_effort_in_fd"),
        "issue 14: torque_offsets accepted but no torque or acceleration sees them"),
    Mutant(
        "gravity_output_without_torque_offsets", DYNAMICS_SERVER,
        "gravity = (dynamics.holding_torques(q) if base is None",
        "gravity = (dynamics.gravity_torques(q) if base is None",
        (f"{SERVER}::test_torque_offsets_on_every_model_torque_output_and_off_the_effort_in_fd",),
        "issue 14: ~/gravity disagrees with the inverse dynamics at rest by the offsets"),
    Mutant(
        "trajectory_subtract_gravity_removes_the_offsets", DYNAMICS_SERVER,
        "torques = torques - serving.dynamics.joint_torques_of_efforts(at_rest)",
        "torques = torques - at_rest",
        (f"{SERVER}::test_torque_offsets_on_every_model_torque_output_and_off_the_effort_in_fd",),
        "issue 14: subtract_gravity takes the offsets out of the trajectory efforts only"),
    Mutant(
        "torque_scales_left_out_of_the_effort_seam", "robot_dynamics_ros/core/dynamics.py",
        "            torques = torques * self._torque_scales",
        "            torques = torques * 1.0",
        ("test/test_torque_scales.py",
         f"{SERVER}::test_torque_scales_multiply_every_model_torque_before_the_offsets_fd_"
         "inverts_them"),
        "issue 14: torque_scales accepted but no model torque carries them"),
    Mutant(
        "forward_dynamics_ignores_the_torque_scales", "robot_dynamics_ros/core/dynamics.py",
        "            efforts = efforts / self._torque_scales",
        "            efforts = efforts / 1.0",
        ("test/test_torque_scales.py",
         f"{SERVER}::test_torque_scales_multiply_every_model_torque_before_the_offsets_fd_"
         "inverts_them"),
        "issue 14: forward dynamics reads a scaled effort as the joint torque (FD(ID) != qdd)"),
)

MUTANTS = NODE_AND_SERVER_MUTANTS + CORE_MUTANTS


def parse_arguments(argv=None) -> argparse.Namespace:
    """Command-line options."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--check", action="store_true",
                        help="only check that every anchor occurs exactly once")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run only these mutants")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the unmutated run of the tests")
    parser.add_argument("--timeout", type=float, default=900.0,
                        help="seconds one pytest run may take")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    return parser.parse_args(argv)


def anchor_problems(mutants) -> list[str]:
    """Why some mutants cannot be applied (anchor missing or not unique); empty when all can."""
    problems = []
    for mutant in mutants:
        path = REPO / mutant.path
        if not path.is_file():
            problems.append(f"{mutant.name}: {mutant.path} does not exist")
            continue
        count = path.read_text().count(mutant.original)
        if count != 1:
            problems.append(f"{mutant.name}: anchor occurs {count} times in {mutant.path} "
                            f"(must be exactly once): {mutant.original!r}")
    return problems


SKIPPED_DIRECTORIES = {".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache",
                       ".hypothesis", "build", "install", "log"}


def repository_files() -> list[str]:
    """The files of the work tree as git sees them (tracked + untracked, not ignored).

    Outside a git checkout (e.g. an exported copy), every file except build and cache
    directories (:data:`SKIPPED_DIRECTORIES`).
    """
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard"], cwd=REPO, capture_output=True)
    if listed.returncode == 0 and (REPO / ".git").exists():
        names = listed.stdout.decode().split("\0")
        return [name for name in names if name and (REPO / name).is_file()]
    files = []
    for directory, subdirectories, filenames in os.walk(REPO):
        subdirectories[:] = [d for d in subdirectories if d not in SKIPPED_DIRECTORIES]
        files += [str(Path(directory, name).relative_to(REPO)) for name in filenames]
    return files


def make_copy(files: list[str], mutant: Mutant | None) -> Path:
    """A temporary copy of the repository, with ``mutant`` applied (when given)."""
    copy = Path(tempfile.mkdtemp(prefix=f"mutant_{mutant.name if mutant else 'baseline'}_"))
    for name in files:
        target = copy / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, target)
    if mutant is not None:
        path = copy / mutant.path
        text = path.read_text()
        if text.count(mutant.original) != 1:  # checked on the work tree, re-checked here
            raise RuntimeError(f"{mutant.name}: anchor not unique in the copy")
        path.write_text(text.replace(mutant.original, mutant.replacement))
    return copy


def run_tests(copy: Path, tests, timeout: float) -> tuple[int | None, float, str]:
    """``pytest`` on ``tests`` inside ``copy``; (exit status or None on timeout, s, summary)."""
    scratch = copy / ".tmp"  # pytest's tmp_path and the run's ROS_HOME: removed with the copy
    scratch.mkdir()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        filter(None, [str(copy), os.environ.get("PYTHONPATH")])), PYTHONDONTWRITEBYTECODE="1",
        TMPDIR=str(scratch))
    # Prove that the copy's package (not the editable install of the work tree) is imported.
    probe = subprocess.run([sys.executable, "-c", "import robot_dynamics_ros; "
                            "print(robot_dynamics_ros.__file__)"], cwd=copy, env=env,
                           capture_output=True, text=True, timeout=120)
    if not probe.stdout.strip().startswith(str(copy)):
        raise RuntimeError(f"the copy's package is not the one imported: {probe.stdout!r} "
                           f"{probe.stderr!r}")
    started = time.monotonic()
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
               "-o", "addopts=", *tests]
    try:
        finished = subprocess.run(command, cwd=copy, env=env, capture_output=True, text=True,
                                  timeout=timeout, start_new_session=True)
    except subprocess.TimeoutExpired:
        return None, time.monotonic() - started, "timeout"
    outcome = [line.strip(" =") for line in finished.stdout.splitlines()
               if re.search(r"\b(passed|failed|errors?|no tests ran)\b", line)]
    return finished.returncode, time.monotonic() - started, outcome[-1] if outcome else ""


def main(argv=None) -> int:
    """Check the anchors, run the baseline, then every mutant; print a table."""
    options = parse_arguments(argv)
    mutants = [m for m in MUTANTS if not options.only or m.name in options.only]
    if options.only and len(mutants) != len(set(options.only)):
        print(f"unknown mutant in {options.only}", file=sys.stderr)
        return 2
    if options.list:
        for mutant in mutants:
            print(f"{mutant.name:40s} {mutant.path}: {mutant.why}")
        return 0
    problems = anchor_problems(mutants)
    for problem in problems:
        print(f"ANCHOR MISSING: {problem}", file=sys.stderr)
    if problems:
        return 2
    if options.check:
        print(f"all {len(mutants)} anchors occur exactly once")
        return 0
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or not os.environ.get(
            "ROS_DOMAIN_ID", "").strip().isdigit():
        print("refusing to run: export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and "
              "ROS_DOMAIN_ID=<n> (make mutate does)", file=sys.stderr)
        return 2
    files = repository_files()
    if not options.no_baseline:
        tests = sorted({test for mutant in mutants for test in mutant.tests})
        copy = make_copy(files, None)
        try:
            status, seconds, summary = run_tests(copy, tests, options.timeout)
        finally:
            shutil.rmtree(copy, ignore_errors=True)
        print(f"baseline (no mutant, {len(tests)} test selections): {summary} "
              f"[{seconds:.0f} s]", flush=True)
        if status != 0:
            print("the tests fail without a mutant: fix them first", file=sys.stderr)
            return 2
    results = []
    for mutant in mutants:
        copy = make_copy(files, mutant)
        try:
            status, seconds, summary = run_tests(copy, mutant.tests, options.timeout)
        finally:
            shutil.rmtree(copy, ignore_errors=True)
        verdict = {0: "SURVIVED", 1: "killed"}.get(status, "ERROR")
        results.append({"name": mutant.name, "path": mutant.path, "verdict": verdict,
                        "status": status, "seconds": round(seconds, 1), "summary": summary})
        print(f"{verdict:9s} {mutant.name:40s} {seconds:6.1f} s  {summary}", flush=True)
    killed = sum(result["verdict"] == "killed" for result in results)
    print(f"{killed} of {len(results)} mutants killed")
    if options.json is not None:
        options.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0 if killed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
