"""``robot-dynamics`` defects a new user found: each case is a usage the CLI used to get wrong.

Numbers compared with the core use the same rounding-level tolerance as test_cli.py (both sides
run the same computation).
"""

import json
import os
import subprocess

import numpy as np
import pytest

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.tools import cli

UR5_ZERO = ['0'] * 6


def _usage_error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    return capsys.readouterr().err


def test_info_json_is_strict_json_with_null_for_absent_limits(capsys):
    assert cli.main(['info', 'kinova', '--json']) == 0
    text = capsys.readouterr().out
    assert 'Infinity' not in text and 'NaN' not in text
    # json.loads accepts Infinity; a strict parser (jq, JSON.parse) does not: refuse it here.
    info = json.loads(text, parse_constant=lambda name: pytest.fail(f'{name} in JSON'))
    joint1 = info['joints'][0]
    assert joint1['type'] == 'continuous'
    assert joint1['lower'] is None and joint1['upper'] is None
    # Limited (revolute) joints keep their numbers.
    limits = load_model(robot='kinova').limits
    revolute = [j for j in info['joints'] if j['type'] == 'revolute']
    assert revolute, info['joints']
    for joint in revolute:
        assert joint['lower'] == limits[joint['name']].lower
        assert joint['upper'] == limits[joint['name']].upper


def test_info_table_prints_no_inf_for_a_continuous_joint(capsys):
    assert cli.main(['info', 'kinova']) == 0
    out = capsys.readouterr().out
    assert 'inf' not in out
    row = next(line for line in out.splitlines() if line.startswith('j2s6s200_joint_1 '))
    # joint, type, mimics, lower, upper, vel.lim, eff.lim, mass
    assert row.split()[1:5] == ['continuous', '-', '-', '-'], row


def test_tip_wrench_without_tip_frame_is_refused(capsys):
    assert cli.main(['inverse', 'ur5', '--tip-wrench', '0', '0', '10', '0', '0', '0']) == 2
    captured = capsys.readouterr()
    assert captured.out == ''
    assert '--tip-wrench needs --tip-frame' in captured.err


def test_lock_without_value_is_a_usage_error(capsys):
    err = _usage_error(capsys, ['gravity', 'panda', '--lock', 'panda_finger_joint1'])
    assert "expected JOINT=VALUE, got 'panda_finger_joint1'" in err


def test_gravity_refuses_velocities(capsys):
    err = _usage_error(capsys, ['gravity', 'ur5', '-v', *UR5_ZERO])
    assert 'unrecognized arguments: -v' in err


def test_position_outside_the_limits_warns_and_computes(capsys):
    # UR5 limits are +-2 pi; 7 rad on the shoulder pan is outside.
    q = [7.0, -1.0, 1.0, 0.0, 0.0, 0.0]
    assert cli.main(['gravity', 'ur5', '--json', '-q', *map(str, q)]) == 0
    captured = capsys.readouterr()
    assert 'warning: --positions: shoulder_pan_joint = 7 is outside its URDF limits' in (
        captured.err)
    result = json.loads(captured.out)
    expected = RobotDynamics(load_model(robot='ur5')).gravity_torques(np.array(q))
    np.testing.assert_allclose(result['gravity_torque'], expected, rtol=0, atol=1e-12 * 100)


def test_position_outside_the_limits_is_refused_with_strict_limits(capsys):
    argv = ['gravity', 'ur5', '--strict-limits', '-q', '7', '0', '0', '0', '0', '0']
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ''
    assert 'shoulder_pan_joint = 7 is outside its URDF limits' in captured.err


def test_lock_outside_the_limits_warns(capsys):
    # The Panda finger travels 0 .. 0.04 m.
    assert cli.main(['info', 'panda', '--lock', 'panda_finger_joint1=0.5']) == 0
    err = capsys.readouterr().err
    assert 'warning: --lock: panda_finger_joint1 = 0.5 is outside its URDF limits' in err
    assert cli.main(['info', 'panda', '--strict-limits',
                     '--lock', 'panda_finger_joint1=0.5']) == 2


def test_positions_within_the_limits_print_no_warning(capsys):
    assert cli.main(['gravity', 'panda', '--lock', 'panda_finger_joint1=0.02',
                     '-q', '0', '-0.785', '0', '-2.356', '0', '1.571', '0.785']) == 0
    assert capsys.readouterr().err == ''


def test_closed_stdout_is_not_a_broken_pipe_error(venv_bin, ros_env):
    """``robot-dynamics ... | head`` where head has left: no traceback, no "Broken pipe"."""
    script = venv_bin / 'robot-dynamics'
    if not script.exists():
        pytest.skip(f'console script not installed at {script} (run `make venv`)')
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the first write: EPIPE, deterministically
    try:
        process = subprocess.run([str(script), 'info', 'talos_reduced', '--json'],
                                 stdout=write_end, stderr=subprocess.PIPE, text=True,
                                 env=ros_env, timeout=60)
    finally:
        os.close(write_end)
    assert process.stderr == ''
    assert process.returncode == cli.BROKEN_PIPE_EXIT
