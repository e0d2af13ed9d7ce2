"""The ``robot-dynamics`` command line: ``cli.main([...])`` in-process, plus one real console run.

Numbers printed with ``--json`` are compared with the dynamics core called directly on the same
inputs. JSON writes floats with ``repr`` (round trip exact) and both sides run the same
computation, so the comparison tolerance is rounding-level (1e-12 relative).
"""

import json
import subprocess

import numpy as np
import pytest
import ros_test_utils

from robot_dynamics_ros.core.dynamics import RobotDynamics, TipWrench
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.tools import cli

UR5_Q = [0.1, -1.2, 0.8, -0.4, 1.1, 0.3]
UR5_V = [0.5, -0.2, 0.3, 0.1, -0.4, 0.2]
UR5_A = [1.0, 0.5, -0.5, 0.2, 0.3, -0.1]
UR5_T = [5.0, -40.0, -10.0, 1.0, 0.5, 0.1]


def _floats(values):
    return [str(x) for x in values]


def _run_json(capsys, argv):
    assert cli.main([*argv, '--json']) == 0
    captured = capsys.readouterr()
    assert captured.err == ''
    return json.loads(captured.out)


def _close(actual, expected):
    expected = np.asarray(expected, dtype=float)
    np.testing.assert_allclose(actual, expected, rtol=0,
                               atol=1e-12 * (1 + np.abs(expected).max()))


def test_info_json_panda(capsys):
    info = _run_json(capsys, ['info', 'panda'])
    loaded = load_model(robot='panda')
    assert (info['nq'], info['nv'], info['dof']) == (9, 9, 8)
    assert [joint['name'] for joint in info['joints']] == list(loaded.movable_joint_names)
    by_name = {joint['name']: joint for joint in info['joints']}
    assert by_name['panda_finger_joint2']['mimics'] == 'panda_finger_joint1'
    assert by_name['panda_finger_joint2']['independent'] is False
    assert by_name['panda_joint1']['independent'] is True
    assert by_name['panda_joint1']['effort_limit'] == 87.0
    assert by_name['panda_finger_joint1']['type'] == 'prismatic'
    total = sum(inertia.mass for inertia in loaded.model.inertias)
    assert info['total_mass'] == pytest.approx(total, rel=1e-12)
    assert info['warnings'] == loaded.warnings


def test_info_json_kinova_has_no_limits_on_continuous_joints(capsys):
    # JSON convention (cli_common.finite_or_none): an absent limit is null, never Infinity.
    info = _run_json(capsys, ['info', 'kinova'])
    assert (info['nq'], info['nv'], info['dof']) == (9, 6, 6)
    joint1 = info['joints'][0]
    assert joint1['type'] == 'continuous'
    assert joint1['lower'] is None and joint1['upper'] is None


def test_info_with_lock(capsys):
    info = _run_json(capsys, ['info', 'panda', '--lock', 'panda_finger_joint1=0.02'])
    assert (info['nq'], info['nv'], info['dof']) == (7, 7, 7)
    assert info['locked_joints'] == {'panda_finger_joint1': 0.02}


def test_info_table_lists_the_joints(capsys):
    assert cli.main(['info', 'ur5']) == 0
    out = capsys.readouterr().out
    assert 'nq=6 nv=6 dof=6' in out
    for name in load_model(robot='ur5').movable_joint_names:
        assert name in out
    assert "warning:" not in out  # tool0, ee_link, base: frames on fixed joints


def test_gravity_json_matches_the_core(capsys):
    result = _run_json(capsys, ['gravity', 'ur5', '-q', *_floats(UR5_Q)])
    dyn = RobotDynamics(load_model(robot='ur5'))
    assert result['joint_names'] == list(dyn.joint_names)
    assert result['gravity'] == [0.0, 0.0, -9.81]
    _close(result['position'], UR5_Q)
    _close(result['gravity_torque'], dyn.gravity_torques(np.array(UR5_Q)))
    assert np.abs(result['gravity_torque']).max() > 1.0


def test_gravity_defaults_to_zero_positions_and_takes_a_gravity_vector(capsys):
    dyn = RobotDynamics(load_model(robot='ur5'))
    result = _run_json(capsys, ['gravity', 'ur5'])
    _close(result['gravity_torque'], dyn.gravity_torques(np.zeros(6)))
    flipped = _run_json(capsys, ['gravity', 'ur5', '-q', *_floats(UR5_Q),
                                 '--gravity', '0', '0', '9.81'])
    _close(flipped['gravity_torque'], -dyn.gravity_torques(np.array(UR5_Q)))


def test_gravity_with_payload_matches_the_core(capsys):
    payload = Payload(3.0, (0.0, 0.01, 0.08), (0.01, 0.0, 0.0, 0.012, 0.0, 0.008), 'tool0')
    result = _run_json(capsys, [
        'gravity', 'ur5', '-q', *_floats(UR5_Q), '--payload-mass', '3.0',
        '--payload-com', *_floats(payload.com), '--payload-inertia', *_floats(payload.inertia),
        '--payload-frame', 'tool0'])
    dyn = RobotDynamics(load_model(robot='ur5'))
    without = dyn.gravity_torques(np.array(UR5_Q))
    dyn.set_payload(payload)
    _close(result['gravity_torque'], dyn.gravity_torques(np.array(UR5_Q)))
    assert np.abs(np.array(result['gravity_torque']) - without).max() > 0.1


def test_inverse_json_with_tip_wrench_matches_the_core(capsys):
    wrench = (1.0, -2.0, 10.0, 0.1, 0.2, -0.3)
    result = _run_json(capsys, [
        'inverse', 'ur5', '-q', *_floats(UR5_Q), '-v', *_floats(UR5_V), '-a', *_floats(UR5_A),
        '--tip-frame', 'tool0', '--tip-wrench', *_floats(wrench)])
    dyn = RobotDynamics(load_model(robot='ur5'))
    expected = dyn.inverse_dynamics(np.array(UR5_Q), np.array(UR5_V), np.array(UR5_A),
                                    tip_wrench=TipWrench('tool0', wrench))
    _close(result['effort'], expected)
    _close(result['velocity'], UR5_V)
    _close(result['acceleration'], UR5_A)
    plain = dyn.inverse_dynamics(np.array(UR5_Q), np.array(UR5_V), np.array(UR5_A))
    assert np.abs(expected - plain).max() > 0.1  # the wrench was really applied


def test_forward_json_matches_the_core(capsys):
    result = _run_json(capsys, ['forward', 'ur5', '-q', *_floats(UR5_Q), '-v', *_floats(UR5_V),
                                '-t', *_floats(UR5_T)])
    dyn = RobotDynamics(load_model(robot='ur5'))
    _close(result['acceleration'],
           dyn.forward_dynamics(np.array(UR5_Q), np.array(UR5_V), np.array(UR5_T)))
    _close(result['effort'], UR5_T)


def test_forward_on_a_urdf_path_with_a_mimic_joint(capsys):
    loaded = load_model(robot='panda')
    path = loaded.source.split('(', 1)[1].rstrip(')')
    q = [0.3, -0.7, 0.2, -2.1, 0.4, 1.6, 0.9, 0.01]
    tau = [0.0, -5.0, 0.0, 20.0, 0.5, 2.0, 0.0, 1.0]
    result = _run_json(capsys, ['forward', path, '-q', *_floats(q), '-t', *_floats(tau)])
    dyn = RobotDynamics(loaded)
    _close(result['acceleration'],
           dyn.forward_dynamics(np.array(q), np.zeros(8), np.array(tau)))


def test_table_output_contains_the_joint_names(capsys):
    assert cli.main(['inverse', 'kinova', '-q', '0.1', '0.2', '0.3', '0.4', '0.5', '0.6']) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split() == ['joint', 'position', 'velocity', 'acceleration', 'effort']
    names = RobotDynamics(load_model(robot='kinova')).joint_names
    assert [line.split()[0] for line in lines[2:]] == list(names)
    assert float(lines[2].split()[1]) == 0.1


@pytest.mark.parametrize('argv, message', [
    (['info', 'no_such_robot'], 'unknown robot name'),
    (['gravity', 'ur5', '-q', '0.1', '0.2'], '--positions needs 6 values'),
    (['inverse', 'ur5', '-a', '1', '2', '3'], '--accelerations needs 6 values'),
    (['forward', 'ur5', '-t', '1'], '--efforts needs 6 values'),
    (['gravity', '/nonexistent/robot.urdf'], 'URDF file not found: /nonexistent/robot.urdf'),
    (['inverse', 'ur5', '--tip-frame', 'nowhere'], "'nowhere' is not a frame"),
    (['gravity', 'ur5', '--payload-mass', '-1', '--payload-frame', 'tool0'], 'mass'),
    (['info', 'ur5', '--lock', 'no_such_joint=0'], 'no_such_joint'),
    (['gravity', 'ur5', '-q', '0', 'nan', '0', '0', '0', '0'], '--positions must be finite'),
    (['forward', 'ur5', '-t', '0', '0', 'inf', '0', '0', '0'], '--efforts must be finite'),
])
def test_errors_exit_with_2_and_a_message(capsys, argv, message):
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ''
    assert captured.err.startswith('robot-dynamics: error: ')
    assert message in captured.err


def test_usage_errors_exit_with_2(capsys):
    for argv in ([], ['gravity'], ['gravity', 'ur5', '-q', 'abc']):
        with pytest.raises(SystemExit) as stop:
            cli.main(argv)
        assert stop.value.code == 2
    assert 'usage: robot-dynamics' in capsys.readouterr().err


def test_installed_console_script(venv_bin, ros_env, capsys):
    """``robot-dynamics info panda --json`` as a real process prints the same as main()."""
    script = venv_bin / 'robot-dynamics'
    if not script.exists():
        pytest.skip(f'console script not installed at {script} (run `make venv`)')
    process, out, err = ros_test_utils.communicate_in_session(
        [str(script), 'info', 'panda', '--json'], ros_env, 60,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.returncode == 0, err
    assert json.loads(out) == _run_json(capsys, ['info', 'panda'])
