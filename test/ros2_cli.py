"""The real ``ros2`` command for the tests, and the ``ros2`` commands the docs show.

``ros2`` is taken from PATH (a ROS install, or the venv after ``make ros2-cli``). Without it,
and when ``../shared/tools/install-ros2-launch`` exists (CI has it beside the clone), it is
installed once into the running venv (under a file lock, so parallel sessions install it
once); otherwise the tests that need it are skipped with the reason. Imported as a plain
sibling module, like ``ros_test_utils``; it does not import rclpy.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
#: Where CI keeps the shared tools (a copy of shared/ beside the repository).
SHARED_TOOLS = Path(os.environ.get("ROBOT_DYNAMICS_SHARED_TOOLS",
                                   REPO.parent / "shared" / "tools"))
INSTALL_TIMEOUT = 900  # s: the tool compiles composition_interfaces (~1.5 min on 2 cores)


def _venv_ros2() -> Path:
    return Path(sys.executable).parent / "ros2"


def _launch_works(ros2: str) -> bool:
    result = subprocess.run([ros2, "launch", "--help"], capture_output=True, timeout=120,
                            env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    return result.returncode == 0


def ros2_executable(need_launch: bool = False) -> str:
    """Path of a working ``ros2`` (with ``ros2 launch`` if asked), or skip the test."""
    candidates = [c for c in (shutil.which("ros2"), str(_venv_ros2())) if c and Path(c).exists()]
    for candidate in candidates:
        if not need_launch or _launch_works(candidate):
            return candidate
    tool = SHARED_TOOLS / "install-ros2-launch"
    if not tool.is_file():
        pytest.skip("no `ros2` on PATH (a ROS 2 install, or `make ros2-cli`) and no "
                    f"{tool} to install it from")
    lock_path = Path(sys.prefix) / ".ros2-cli.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one install per venv, even with parallel sessions
        if not (_venv_ros2().exists() and _launch_works(str(_venv_ros2()))):
            result = subprocess.run(["bash", str(tool), sys.prefix], capture_output=True,
                                    text=True, timeout=INSTALL_TIMEOUT)
            assert result.returncode == 0, (
                f"{tool} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return str(_venv_ros2())


def cli_env(ros_env: dict, ros2: str) -> dict:
    """``ros_env`` plus the ament prefix of the pip path and ``ros2``'s folder first on PATH."""
    env = dict(ros_env)
    prefixes = [sys.prefix, *filter(None, env.get("AMENT_PREFIX_PATH", "").split(os.pathsep))]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(dict.fromkeys(prefixes))
    env["PATH"] = os.pathsep.join([str(Path(ros2).parent), str(Path(sys.executable).parent),
                                   env.get("PATH", "")])
    return env


def fenced_blocks(path: Path, languages=("bash", "sh", "shell")) -> list[tuple[str, str, str]]:
    """``(language, text, preceding line)`` of every fenced block of ``languages`` in ``path``.

    The preceding line carries an optional ``<!-- snippet...: ... -->`` directive.
    """
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, index = [], 0
    while index < len(lines):
        match = re.fullmatch(r"\s*```(\w+)\s*", lines[index])
        if match:
            start = index
            index += 1
            indent = len(lines[start]) - len(lines[start].lstrip())
            body = []
            while index < len(lines) and lines[index].strip() != "```":
                body.append(lines[index][indent:])
                index += 1
            if match.group(1) in languages:
                previous = lines[start - 1].strip() if start else ""
                blocks.append((match.group(1), "\n".join(body), previous))
        index += 1
    return blocks


def shell_commands(text: str) -> list[str]:
    """The commands of a shell block: continuation lines joined, comments dropped."""
    commands, current = [], ""
    for raw in text.splitlines():
        line = raw.rstrip()
        if not current and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if line.endswith("\\"):
            current += (line[:-1].strip() if current else line[:-1].rstrip()) + " "
            continue
        current += line.strip() if current else line
        commands.append(re.sub(r"\s+#[^'\"]*$", "", current).strip())
        current = ""
    return commands


def documented_ros2_commands() -> dict[str, list[str]]:
    """Every ``ros2 ...`` command of the README and docs/*.md → the pages that show it."""
    found: dict[str, list[str]] = {}
    for page in DOCS:
        for _, text, _ in fenced_blocks(page):
            for command in shell_commands(text):
                if command.startswith("ros2 "):
                    found.setdefault(command, []).append(str(page.relative_to(REPO)))
    return found


def stop_daemon(ros2: str, env: dict) -> None:
    """Stop the ``ros2`` daemon that ``ros2 param`` / ``ros2 lifecycle`` start (if any)."""
    subprocess.run([ros2, "daemon", "stop"], env=env, capture_output=True, timeout=60)


def stop_tree(process: subprocess.Popen, timeout: float = 20.0) -> int:
    """Stop ``process`` (e.g. ``ros2 launch``) and every process below it; its exit status.

    ``ros2 launch`` starts its nodes in their own sessions, so signalling its process group
    does not reach them: SIGINT to the launch first (it stops its nodes), then SIGKILL to
    whatever is left of the tree.
    """
    import psutil

    try:
        tree = psutil.Process(process.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        tree = []
    if process.poll() is None:
        process.send_signal(2)
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
    _, alive = psutil.wait_procs(tree, timeout=timeout)
    for child in alive:
        child.kill()
    psutil.wait_procs(alive, timeout=5)
    return process.wait(timeout=5)


def documented(command: str) -> str:
    """``command`` itself, after checking that the docs show it exactly so."""
    assert command in documented_ros2_commands(), f"not in the docs as written: {command}"
    return command
