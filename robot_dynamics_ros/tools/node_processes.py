"""Nodes of this package as child processes, for the demos: environment, start, stop.

Each child runs in a session of its own (its process group is signalled as a whole), with
DDS discovery on this machine unless the caller's environment already chose otherwise.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess

from robot_dynamics_ros.tools import entry_points

REPO = Path(__file__).resolve().parents[2]


def local_ros_environment() -> dict:
    """The environment for child nodes; also pins this process's own ROS network.

    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST`` and ``ROS_DOMAIN_ID`` to 77 (the
    Makefile's); the source tree goes first on ``PYTHONPATH``; output is unbuffered.
    """
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", "77")
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    return env


def start_node(executable: str, params: Path, log_path: Path, env: dict) -> subprocess.Popen:
    """Run the package's ``executable`` (e.g. ``sim_node``) with ``--params-file params``.

    Through :mod:`robot_dynamics_ros.tools.entry_points`, as its console script does (a stop
    during its imports is quiet), with this interpreter; output to ``log_path``.
    """
    log = open(log_path, "wb")  # noqa: SIM115 - closed by stop_node through the process
    return subprocess.Popen(
        [*entry_points.command(executable), "--ros-args", "--params-file", str(params)],
        env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True, cwd=str(REPO))


def stop_node(process: subprocess.Popen) -> None:
    """SIGINT to the process group, then SIGKILL if it has not exited within 5 s."""
    if process.poll() is None:
        try:
            os.killpg(process.pid, signal.SIGINT)
            process.wait(timeout=5.0)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            process.wait(timeout=5.0)
    if process.stdout is not None:
        process.stdout.close()
