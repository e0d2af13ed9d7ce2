"""Build the package with colcon in a scratch workspace and run what it installs.

This is the ``colcon build`` / ``source install/setup.bash`` path of the README, run
with the colcon and the Python of the running venv (no ROS distribution installed).
Select or skip it with ``-m colcon`` / ``-m 'not colcon'``.
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.colcon, pytest.mark.ros]

PKG = 'robot_dynamics_ros'
REPO = Path(__file__).resolve().parents[1]
# What colcon needs from the source tree; everything else (tests, venv, bench) stays out.
SOURCES = ['package.xml', 'setup.py', 'setup.cfg', 'resource', PKG, 'config', 'launch']
EXECUTABLES = ['robot-dynamics', 'dynamics_node', 'sim_node', 'lifecycle_dynamics_node']

PANDA_JOINTS = [f'panda_joint{i}' for i in range(1, 8)] + [
    'panda_finger_joint1',
    'panda_finger_joint2',
]
PANDA_READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.02, 0.02]
#: The README's colcon line, run as written after `source install/setup.bash`.
README_ROS2_RUN = ('ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file '
                   'install/robot_dynamics_ros/share/robot_dynamics_ros/config/panda.yaml')


def _colcon_env(workspace: Path) -> dict[str, str]:
    """Return the environment for colcon and the installed executables.

    conftest.py has already refused to run unless both ROS network variables are set;
    they are re-asserted here because this fixture is module-scoped and cannot use the
    function-scoped ``ros_env`` fixture.
    """
    env = dict(os.environ)
    assert env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
    assert env.get('ROS_DOMAIN_ID', '').strip()
    env['PYTHONUNBUFFERED'] = '1'
    # The venv first on PATH: colcon, and the python it writes into the shebangs.
    env['PATH'] = str(Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    # Keep the user's colcon defaults/mixins out of the build.
    env['COLCON_HOME'] = str(workspace / '.colcon_home')
    return env


@dataclass(frozen=True)
class ColconWorkspace:
    """A built scratch workspace."""

    path: Path
    env: dict[str, str] = field(repr=False)  # keep the environment out of failure reports
    build_seconds: float


@pytest.fixture(scope='module')
def colcon_ws(tmp_path_factory) -> ColconWorkspace:
    """Copy the package into ``ws/src`` and ``colcon build`` it."""
    ws = tmp_path_factory.mktemp('colcon') / 'ws'
    dst = ws / 'src' / PKG
    dst.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in SOURCES:
        src = REPO / name
        assert src.exists(), f'{name} is missing from the repository'
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore)
        else:
            shutil.copy2(src, dst / name)

    env = _colcon_env(ws)
    colcon = Path(sys.executable).parent / 'colcon'
    assert colcon.exists(), f'{colcon} not found: is colcon-common-extensions installed?'
    start = time.monotonic()
    result = subprocess.run(
        [str(colcon), 'build', '--event-handlers', 'desktop_notification-', 'terminal_title-'],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=100,  # below pytest-timeout's 120 s, for a readable failure
    )
    seconds = time.monotonic() - start
    assert result.returncode == 0, (
        f'colcon build failed ({result.returncode}):\n{result.stdout}\n{result.stderr}'
    )
    return ColconWorkspace(ws, env, seconds)


def _lib_dir(ws: Path) -> Path:
    return ws / 'install' / PKG / 'lib' / PKG


def _sourced(command: str) -> list[str]:
    """Return an argv running ``command`` in bash after sourcing the install space."""
    return ['bash', '-c', f'source install/setup.bash && exec {command}']


def test_install_layout(colcon_ws):
    ws = colcon_ws.path
    print(f'colcon build took {colcon_ws.build_seconds:.1f} s')
    share = ws / 'install' / PKG / 'share'
    for name in EXECUTABLES:
        exe = _lib_dir(ws) / name
        assert exe.is_file(), f'{exe} not installed (setup.cfg install_scripts?)'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'
    assert (share / PKG / 'package.xml').is_file()
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    configs = sorted(p.name for p in (REPO / 'config').glob('*.yaml'))
    assert configs, 'no config/*.yaml in the repository'
    installed = sorted(p.name for p in (share / PKG / 'config').glob('*.yaml'))
    assert installed == configs
    launch_files = sorted(p.name for p in (REPO / 'launch').glob('*.launch.py'))
    assert {'dynamics.launch.py', 'demo.launch.py'} <= set(launch_files)
    assert sorted(p.name for p in (share / PKG / 'launch').glob('*.launch.py')) == launch_files


def test_shebang_is_venv_python(colcon_ws):
    ws = colcon_ws.path
    first = (_lib_dir(ws) / 'dynamics_node').read_text().splitlines()[0]
    assert first.startswith('#!'), first
    interpreter = Path(first[2:].split()[0])
    # Compare unresolved paths: the venv's python is a symlink to the base interpreter.
    assert interpreter.parent == Path(sys.executable).parent, (
        f'shebang {first!r} does not use the venv python {sys.executable}'
    )


def _panda_joint_names(document) -> set[str]:
    """Collect every string in a JSON document that names a panda joint."""
    found: set[str] = set()
    stack = [document]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, str) and re.fullmatch(r'panda_(finger_)?joint\d+', item):
            found.add(item)
    return found


def test_cli_runs_from_sourced_install(colcon_ws):
    ws, env = colcon_ws.path, colcon_ws.env
    result = subprocess.run(
        _sourced(f'install/{PKG}/lib/{PKG}/robot-dynamics info panda --json'),
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    names = _panda_joint_names(document)
    assert 'panda_joint1' in names, result.stdout
    assert len(names) >= 7, result.stdout


def _stop(proc: subprocess.Popen, sig: int, timeout: float) -> int | None:
    """Send ``sig`` to the process group of ``proc``; return its exit code or None."""
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


@pytest.mark.parametrize('how', ['lib', 'ros2 run'])
def test_dynamics_node_publishes_gravity(colcon_ws, ros_context, how):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    ws, env = colcon_ws.path, colcon_ws.env
    command = f'install/{PKG}/lib/{PKG}/dynamics_node --ros-args -p robot:=panda'
    if how == 'ros2 run':
        import ros2_cli

        ros2_cli.ros2_executable()  # on PATH (the venv's bin is first in env), or skip
        prefix = subprocess.run(_sourced(f'ros2 pkg prefix {PKG}'), cwd=ws, env=env,
                                capture_output=True, text=True, timeout=60)
        assert prefix.stdout.strip() == str(ws / 'install' / PKG), prefix
        command = README_ROS2_RUN
    log_path = ws / f'dynamics_node_{how.replace(" ", "_")}.log'
    with open(log_path, 'w') as log:
        # bash execs the script and the script's python keeps that pid (the rclpy wheels'
        # bootstrapper re-executes with os.execve), so the new session holds just the node.
        proc = subprocess.Popen(
            _sourced(command),
            cwd=ws,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    node = None
    executor = None
    try:
        import rclpy

        node = rclpy.create_node('colcon_test_probe', context=ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(node)
        received: list = []
        # Best effort matches both a reliable and a best-effort gravity publisher.
        node.create_subscription(
            JointState, '/robot_dynamics/gravity', received.append, qos_profile_sensor_data
        )
        publisher = node.create_publisher(JointState, 'joint_states', 10)

        def publish_joint_states():
            msg = JointState()
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.name = PANDA_JOINTS
            msg.position = PANDA_READY
            msg.velocity = [0.0] * len(PANDA_JOINTS)
            publisher.publish(msg)

        node.create_timer(0.02, publish_joint_states)  # ~50 Hz

        deadline = time.monotonic() + 20.0
        good = None
        while good is None and time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
            for msg in received:
                effort = list(msg.effort)
                if len(effort) >= 7 and all(math.isfinite(e) for e in effort):
                    good = msg
                    break
            received.clear()
        assert proc.poll() is None, (
            f'dynamics_node exited early ({proc.returncode}):\n{log_path.read_text()}'
        )
        assert good is not None, (
            'no JointState with >= 7 finite efforts on /robot_dynamics/gravity within 20 s\n'
            + log_path.read_text()
        )

        rc = _stop(proc, signal.SIGINT, timeout=10.0)
        assert rc == 0, (
            f'dynamics_node did not exit 0 on SIGINT (rc={rc}):\n{log_path.read_text()}'
        )
    finally:
        if proc.poll() is None:
            if _stop(proc, signal.SIGTERM, timeout=5.0) is None:
                _stop(proc, signal.SIGKILL, timeout=5.0)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
