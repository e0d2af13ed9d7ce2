"""The code blocks of README.md and docs/*.md run as written.

* ```python blocks run in a fresh interpreter from the repository root and must exit 0. A
  ``<!-- snippet-needs: dynamics_node robot:=ur5 -->`` line before a block starts that node
  first (the block talks to it).
* ```bash blocks: ``ros2 ...`` lines are test_ros2_cli.py's (it checks that each one is run);
  a node executable (``dynamics_node ...``) is started, must come up on the graph and must
  exit 0 on SIGINT; every other line runs, in order, in one ``bash -e`` script per block.
  ``<!-- snippet-covered-by: FILE -->`` names the test that runs a block's equivalent (the
  colcon workspace) instead.
* Blocks that would recurse (``make test`` inside the tests) or take minutes (``make demo``,
  run by test_demo.py with short phases) are listed in :data:`NOT_RUN` with the reason.
"""

from __future__ import annotations

from pathlib import Path
import re
import shlex
import signal
import subprocess
import sys

import pytest
import ros2_cli
import ros_test_utils

REPO = ros2_cli.REPO
NODES = {"dynamics_node": "/robot_dynamics", "lifecycle_dynamics_node": "/robot_dynamics",
         "sim_node": "/robot_sim"}
#: Shell commands of the docs that are not run here, with the reason.
NOT_RUN = {
    "make demo": "the full-length demo; test_demo.py runs it with shortened phases",
    "make test": "the test suite itself",
    "make bench": "benchmarks, minutes long and not a test (bench/run_bench.py asserts nothing)",
    "make bench BENCH_ARGS=--quick": "benchmarks, see make bench",
    "make bench BENCH_ARGS=--peers": "installs peer libraries from PyPI, then benchmarks",
}
#: Commands that start no DDS participant: the only ones allowed in a block that sets its
#: own ROS_DOMAIN_ID (the README's install example), so the tests stay on their own domain.
NO_DDS = (".", "make venv", "export", "robot-dynamics", "make sample-recording")


def _blocks(language) -> list:
    return [pytest.param(page, text, directive, id=f"{page.relative_to(REPO)}#{index}")
            for page in ros2_cli.DOCS
            for index, (_, text, directive) in enumerate(
                ros2_cli.fenced_blocks(page, (language,)))]


def _start_node(command: list[str], env, log: Path) -> subprocess.Popen:
    """Start a node executable of a block; return once its node is on the graph.

    Asked by a new participant (:func:`ros_test_utils.wait_until_node_is_up`): the block's
    previous node of the same name, just stopped, must not be taken for this one.
    """
    name = NODES[Path(command[0]).name]
    process = ros_test_utils.start_in_session(command, env, log, cwd=REPO)
    ros_test_utils.wait_until_node_is_up(
        name, 90.0, lambda: f"{command} did not come up:\n{log.read_text()}")
    return process


@pytest.mark.ros
@pytest.mark.parametrize("page, text, directive", _blocks("python"))
def test_python_block_runs(page, text, directive, ros_env, tmp_path):
    env = dict(ros_env, PYTHONPATH=str(REPO))
    server = None
    needs = re.fullmatch(r"<!-- snippet-needs: (.+) -->", directive)
    if needs:
        executable, *arguments = needs.group(1).split()
        command = [str(Path(sys.executable).parent / executable), "--ros-args",
                   *[item for argument in arguments for item in ("-p", argument)]]
        server = _start_node(command, env, tmp_path / "server.log")
    try:
        process, out, _ = ros_test_utils.communicate_in_session(
            [sys.executable, "-c", text], env, 120, cwd=REPO, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        # 134 = abort ("terminate called without an active exception"), a past defect.
        assert process.returncode == 0, f"{page.name}: exit {process.returncode}\n{out}"
        assert "Traceback" not in out, out
    finally:
        if server is not None:
            assert ros_test_utils.stop_process_group(server) == 0


@pytest.mark.parametrize("page, text, directive", _blocks("bash"))
def test_shell_block_runs(page, text, directive, ros_env, tmp_path):
    covered = re.fullmatch(r"<!-- snippet-covered-by: (\S+) -->", directive)
    if covered:
        assert (REPO / covered.group(1)).is_file(), covered.group(1)
        return
    commands = ros2_cli.shell_commands(text)
    script, nodes = [], []
    for command in commands:
        first = shlex.split(command)[0]
        if command.startswith("ros2 ") or command in NOT_RUN:
            continue
        if first in NODES:
            nodes.append(command)
        else:
            script.append(command)
    env = dict(ros_env, PATH=f"{Path(sys.executable).parent}:{ros_env.get('PATH', '')}")
    if any("ROS_DOMAIN_ID=" in line for line in script):
        assert all(line.startswith(NO_DDS) for line in script), script
        assert not nodes, "a block that sets ROS_DOMAIN_ID must not start nodes"
    if script:
        result = subprocess.run(["bash", "-e", "-c", "\n".join(script)], env=env, cwd=REPO,
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, (
            f"{page.name}: {script} exited {result.returncode}\n{result.stdout[-3000:]}\n"
            f"{result.stderr[-3000:]}")
        assert "Traceback" not in result.stderr, result.stderr
    if nodes:
        for index, command in enumerate(nodes):
            log = tmp_path / f"node{index}.log"
            argv = shlex.split(command)
            argv[0] = str(Path(sys.executable).parent / argv[0])
            process = _start_node(argv, env, log)
            process.send_signal(signal.SIGINT)
            assert process.wait(timeout=15) == 0, log.read_text()


IDENTIFY = ("robot-dynamics identify panda out/sample_calib --lock panda_finger_joint1=0.02 "
            "--frame panda_hand -o out/payload.yaml")


def test_documented_identify_command_finds_the_sample_payload(ros_env):
    """``make sample-recording`` + the documented identify line recover the recorded payload.

    The sample's effort noise is 0.05 N m on 1296 samples: the fit's standard deviations are
    4e-4 kg and 2e-4 kg m (printed by identify), so 0.01 kg and 1 mm are > 20 sigma.
    """
    import yaml

    sys.path.insert(0, str(REPO / "scripts"))
    from sample_recording import PAYLOAD

    page = (REPO / "docs" / "identification.md").read_text(encoding="utf-8")
    assert IDENTIFY in page
    env = dict(ros_env, PATH=f"{Path(sys.executable).parent}:{ros_env.get('PATH', '')}")
    for command in (f"{sys.executable} scripts/sample_recording.py out/sample_calib", IDENTIFY):
        result = subprocess.run(["bash", "-e", "-c", command], env=env, cwd=REPO,
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stdout + result.stderr
    payload = yaml.safe_load((REPO / "out" / "payload.yaml").read_text())[
        "robot_dynamics"]["ros__parameters"]["payload"]
    assert abs(payload["mass"] - PAYLOAD.mass) < 0.01
    assert max(abs(a - b) for a, b in zip(payload["com"], PAYLOAD.com, strict=True)) < 1e-3
    assert payload["frame"] == PAYLOAD.frame
