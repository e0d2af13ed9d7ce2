"""Start-up refusals and parameter sets that must never end the node (issue 11, items 1 and 8).

Every invalid start-up configuration ends the process with status 1 and one FATAL line that
names the parameter and the reason, no traceback; a parameter set that raises anything inside
the node is refused with the reason and the node keeps serving.
"""

from pathlib import Path
import re
import signal
import subprocess
import sys
import time

import pytest
import ros_test_utils
import yaml

from robot_dynamics_ros.server.settings import PARAMETERS

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
PANDA = ['--params-file', str(ROOT / 'config' / 'panda.yaml')]


@pytest.mark.parametrize('ros_args, parameter', [
    (['-p', 'robot:=no_such_robot'], 'robot'),
    (['-p', 'urdf_path:=/nonexistent/robot.urdf'], 'urdf_path'),
    (['-p', 'urdf_path:=/tmp'], 'urdf_path'),
    ([*PANDA, '-p', 'payload.mass:=1.0', '-p', 'payload.frame:=no_such_frame'],
     'payload.frame'),
    ([*PANDA, '-p', 'command_joints:=[no_such_joint]'], 'command_joints'),
    (['-p', 'robot:=ur5', '-p', 'locked_joints:=[no_such_joint]'], 'locked_joints'),
    (['-p', 'robot:=ur5', '-p', 'friction.viscous:=[0.1, 0.2]'], 'friction.viscous'),
    (['-p', 'robot:=ur5', '-p', 'stale_timeout:=-5.0'], 'stale_timeout'),
    (['-p', 'robot:=ur5', '-p', 'stale_timeout:=abc'], 'stale_timeout'),
    (['-p', 'robot:=ur5', '-p', 'payload.mass:=-1.0'], 'payload.mass'),
])
def test_invalid_start_up_configuration_exits_1_with_one_fatal_line(ros_env, ros_args,
                                                                    parameter):
    process, out, _ = ros_test_utils.communicate_in_session(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.dynamics_node', '--ros-args', *ros_args],
        dict(ros_env, PYTHONPATH=str(ROOT)), timeout=60,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.returncode == 1, out
    assert 'Traceback' not in out, out
    fatal = [line for line in out.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1, out
    assert re.search(rf'\b{re.escape(parameter)}\b', fatal[0]), out
    assert 'cannot load the robot model' not in out or parameter in ('robot', 'urdf_path'), out



@pytest.mark.parametrize('executable', ['dynamics_node', 'lifecycle_dynamics_node', 'sim_node'])
@pytest.mark.parametrize('ros_args, quoted', [
    (['--params-file', '/nonexistent/params.yaml'], "'--params-file /nonexistent/params.yaml'"),
    (['--params-file', '{bad_yaml}'], "'--params-file {bad_yaml}'"),
    (['-p', 'robot'], "'-p robot'"),
], ids=['missing params file', 'params file not YAML', 'malformed -p'])
def test_a_ros_argument_rcl_refuses_is_one_fatal_line(ros_env, tmp_path, executable, ros_args,
                                                     quoted):
    """A params file that is not there (or not YAML) or a malformed ``-p``: rcl refuses it.

    ``remove_ros_args`` raised ``RCLInvalidROSArgsError`` before ``run_node`` could log it: a
    traceback that ended in rcl's C source locations (``, at /project/src/parser.c:271``).
    """
    bad_yaml = tmp_path / 'bad.yaml'
    bad_yaml.write_text('robot_dynamics:\n  ros__parameters:\n    robot: [unclosed\n')
    ros_args = [arg.format(bad_yaml=bad_yaml) for arg in ros_args]
    process, out, _ = ros_test_utils.communicate_in_session(
        [str(Path(sys.executable).parent / executable), '--ros-args', *ros_args], ros_env,
        timeout=60, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.returncode == 1, out
    assert 'Traceback' not in out, out
    fatal = [line for line in out.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1, out
    assert 'cannot start:' in fatal[0] and quoted.format(bad_yaml=bad_yaml) in fatal[0], out
    assert not re.search(r'\.c:\d+', fatal[0]), out


@pytest.mark.parametrize('override, hinted', [
    ('payload.mass:=5', True), ('friction.viscous:=[1, 2, 3, 4, 5, 6]', True),
    ('friction.viscous:=5', False),  # a scalar for an array: 5.0 would be refused again
])
def test_an_integer_for_a_double_parameter_says_how_to_write_it(ros_env, override, hinted):
    """``-p payload.mass:=5`` is refused by rclpy (INTEGER for DOUBLE): the line says the fix."""
    process, out, _ = ros_test_utils.communicate_in_session(
        [str(Path(sys.executable).parent / 'dynamics_node'), '--ros-args', '-p', 'robot:=ur5',
         '-p', override], ros_env, timeout=60,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.returncode == 1, out
    fatal = [line for line in out.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and override.split(':=')[0] in fatal[0], out
    assert ('write it with a decimal point' in fatal[0]) == hinted, out

@pytest.mark.parametrize('executable, started', [
    ('dynamics_node', 'serving ur5'),
    ('lifecycle_dynamics_node', 'forward-dynamics worker started')])  # after the declarations
def test_a_params_file_with_empty_lists_starts_the_node(ros_env, tmp_path, executable, started):
    """Every parameter at its default, written as ``ros2 param dump`` writes it (``[]`` too).

    rcl reads ``[]`` untyped (PARAMETER_NOT_SET): rclpy's declaration of it raised ValueError
    from ``Node.__init__``, a traceback and status 1, so a dumped file could not be loaded
    (found by a new-user walkthrough). An empty list is an empty list of the parameter's type.
    """
    values = {spec.name: spec.default for spec in PARAMETERS if not spec.name.startswith(
        ('robot_description', 'urdf_path'))}
    values['robot'] = 'ur5'
    assert any(value == [] for value in values.values())
    dump = tmp_path / 'dump.yaml'
    dump.write_text(yaml.safe_dump({'robot_dynamics': {'ros__parameters': values}}))
    log = tmp_path / 'node.log'
    process = ros_test_utils.start_in_session(
        [str(Path(sys.executable).parent / executable), '--ros-args', '--params-file',
         str(dump)], ros_env, log)
    try:
        deadline = time.monotonic() + 60
        while started not in log.read_text() and process.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        assert process.poll() is None, log.read_text()
        assert started in log.read_text() and 'Traceback' not in log.read_text(), log.read_text()
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=15) == 0, log.read_text()
    finally:
        ros_test_utils.kill_process_group(process)


@pytest.mark.parametrize('executable, config, remap, name', [
    ('dynamics_node', 'ur5.yaml', '__ns:=/left', '/left/robot_dynamics'),
    ('dynamics_node', 'ur5.yaml', '__node:=dyn2', '/dyn2'),
    ('sim_node', 'demo.yaml', '__ns:=/left', '/left/robot_sim'),
    ('dynamics_node', 'ur5.yaml', None, None),  # the section applies: no warning
])
def test_a_params_file_without_a_section_for_the_node_is_warned_about(
        ros_env, tmp_path, executable, config, remap, name):
    """config/ur5.yaml names its section robot_dynamics: in a namespace nothing applies.

    rcl says nothing, and the node ran on its defaults (found by a new-user walkthrough:
    ``namespace:=left`` waited for robot_description, without a word why).
    """
    path = ROOT / 'config' / config
    if not path.exists():
        pytest.skip(f'no {path}')
    log = tmp_path / 'node.log'
    process = ros_test_utils.start_in_session(
        [str(Path(sys.executable).parent / executable), '--ros-args', '--params-file',
         str(path), *(['-r', remap] if remap else [])], ros_env, log)
    try:
        marker = 'has no section for' if name else ('serving' if executable == 'dynamics_node'
                                                    else 'simulating')
        deadline = time.monotonic() + 60
        while marker not in log.read_text() and process.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        text = log.read_text()
        if name:
            warning = [line for line in text.splitlines() if 'has no section for' in line]
            assert len(warning) == 1 and '[WARN]' in warning[0], text
            assert f'{path} has no section for {name}' in warning[0], text
        else:
            assert 'serving' in text and 'has no section' not in text, text
        process.send_signal(signal.SIGINT)
        process.wait(timeout=15)
    finally:
        ros_test_utils.kill_process_group(process)


@pytest.mark.parametrize('executable', ['dynamics_node', 'lifecycle_dynamics_node'])
@pytest.mark.parametrize('override, reason', [
    ('gravity:=[]', 'gravity needs 3 values, got 0'),
    ('command_groups.spare:=[]', 'command_groups.spare: an empty list (or no value); give its '
                                 'values'),
    ('on_stale:=ignore', "on_stale must be one of stop, zero, got 'ignore'"),
])
def test_an_empty_list_where_values_are_needed_is_one_fatal_line(ros_env, executable, override,
                                                                 reason):
    """Both nodes: one FATAL line (the lifecycle node printed a traceback for any of these)."""
    process, out, _ = ros_test_utils.communicate_in_session(
        [str(Path(sys.executable).parent / executable), '--ros-args', '-p', 'robot:=ur5',
         '-p', override], ros_env, timeout=60,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.returncode == 1 and 'Traceback' not in out, out
    fatal = [line for line in out.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1, out
    assert fatal[0].endswith(f'cannot start: {reason}'), out


def test_a_params_file_section_under_a_namespace_level_applies(tmp_path):
    """``left:`` / ``robot_dynamics:`` / ``ros__parameters:``: rcl applies it, no warning."""
    from robot_dynamics_ros.ros.parameters import params_files_not_applying

    nested, flat = tmp_path / 'nested.yaml', tmp_path / 'flat.yaml'
    nested.write_text('left:\n  robot_dynamics:\n    ros__parameters: {robot: ur5}\n')
    flat.write_text('robot_dynamics:\n  ros__parameters: {robot: ur5}\n')
    argv = ['dynamics_node', '--ros-args', '--params-file', str(nested), '--params-file',
            str(flat)]
    assert params_files_not_applying(argv, '/left/robot_dynamics') == [
        (str(flat), ['robot_dynamics'])]
    assert params_files_not_applying(argv, '/robot_dynamics') == [
        (str(nested), ['left/robot_dynamics'])]


_JOINTS = ('(one per joint: shoulder_pan_joint, shoulder_lift_joint, elbow_joint, '
           'wrist_1_joint, wrist_2_joint, wrist_3_joint) or none, got 2')


@pytest.mark.parametrize('parameter, value, reason', [
    ('torque_offsets', '[0.1, 0.2]', f'torque_offsets needs 6 values {_JOINTS}'),
    ('torque_offsets', '[0.1, .nan, 0.0, 0.0, 0.0, 0.0]',
     'torque_offsets must be finite, got [0.1, nan, 0.0, 0.0, 0.0, 0.0]'),
    ('torque_scales', '[1.0, 0.0, 1.0, 1.0, 1.0, 1.0]',
     'torque_scales values must be > 0, got [1.0, 0.0, 1.0, 1.0, 1.0, 1.0]'),
    ('torque_scales', '[1.0, .nan, 1.0, 1.0, 1.0, 1.0]',
     'torque_scales must be finite, got [1.0, nan, 1.0, 1.0, 1.0, 1.0]'),
    ('torque_scales', '[1.0, 1.1]', f'torque_scales needs 6 values {_JOINTS}'),
], ids=['offsets-length', 'offsets-nan', 'scales-zero', 'scales-nan', 'scales-length'])
def test_bad_drive_calibration_at_start_up_exit_1_with_the_reason(ros_env, parameter, value,
                                                                  reason):
    """Issue 14's ``torque_offsets`` / ``torque_scales``: wrong length, NaN, scale 0: no start."""
    process, out, _ = ros_test_utils.communicate_in_session(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.dynamics_node', '--ros-args',
         '-p', 'robot:=ur5', '-p', f'{parameter}:={value}'],
        dict(ros_env, PYTHONPATH=str(ROOT)), timeout=60,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.returncode == 1, out
    assert 'Traceback' not in out, out
    fatal = [line for line in out.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and fatal[0].endswith(f'cannot start: {reason}'), out


def test_a_parameter_set_that_raises_inside_is_refused_and_the_node_serves_on(
        tmp_path, ros_env, ros_context):
    """``~user/...`` makes ``Path.expanduser`` raise RuntimeError: refused, node alive."""
    import numpy as np
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    process = ros_test_utils.start_in_session(
        [sys.executable, '-m', 'robot_dynamics_ros.ros.dynamics_node', '--ros-args', *PANDA],
        dict(ros_env, PYTHONPATH=str(ROOT)), tmp_path / 'node.log')
    probe = Node('parameter_fault_probe', context=ros_context)
    executor = ros_test_utils.executor_with(ros_context, probe)
    try:
        client = probe.create_client(SetParameters, '/robot_dynamics/set_parameters')
        publisher = probe.create_publisher(JointState, 'joint_states', 10)
        gravity = ros_test_utils.collect(probe, JointState, '/robot_dynamics/gravity', 10)
        state = JointState(name=[f'panda_joint{i}' for i in range(1, 8)],
                           position=[0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.7])

        def feed_until(predicate, timeout):
            def step():
                publisher.publish(state)
                return predicate()
            return ros_test_utils.spin_until(executor, step, timeout)

        assert client.wait_for_service(timeout_sec=30.0), (tmp_path / 'node.log').read_text()
        assert feed_until(lambda: gravity, 30.0), (tmp_path / 'node.log').read_text()
        value = ParameterValue(type=ParameterType.PARAMETER_STRING,
                               string_value='~no_such_user_rdr/robot.urdf')
        future = client.call_async(SetParameters.Request(
            parameters=[Parameter(name='urdf_path', value=value)]))
        assert ros_test_utils.spin_until(executor, future.done, 15.0), \
            (tmp_path / 'node.log').read_text()
        result = future.result().results[0]
        assert not result.successful
        assert 'urdf_path' in result.reason
        assert process.poll() is None, (tmp_path / 'node.log').read_text()
        count = len(gravity)
        assert feed_until(lambda: len(gravity) > count + 5, 15.0)
        assert np.isfinite(gravity[-1].effort).all()
    finally:
        ros_test_utils.shutdown(executor, probe)
        ros_test_utils.stop_process_group(process)


def graph_names(context, wait: float = 1.5) -> set[str]:
    """The fully qualified node names a new participant of ``context`` sees after ``wait`` s."""
    import rclpy

    probe = rclpy.create_node("graph_probe", context=context)
    executor = ros_test_utils.executor_with(context, probe)
    try:
        ros_test_utils.spin_until(executor, lambda: False, wait)
        return {f"{namespace.rstrip('/')}/{name}"
                for name, namespace in probe.get_node_names_and_namespaces()}
    finally:
        ros_test_utils.shutdown(executor, probe)


@pytest.mark.parametrize("node_type, parameters, error", [
    ("DynamicsNode", {"urdf_path": "/nonexistent/robot.urdf"}, "StartupError"),
    ("DynamicsNode", {"stale_timeout": -1.0}, "ParameterException"),
    ("LifecycleDynamicsNode", {"stale_timeout": -1.0}, "ParameterException"),
    ("SimNode", {"robot": "no_such_robot"}, "SimSetupError"),
])
def test_a_node_that_cannot_start_leaves_nothing_on_the_graph(node_type, parameters, error):
    """A constructor that raises destroys the node it made (an in-process user, a test).

    The half-built node stayed on the graph for as long as something referenced it (the
    exception's traceback): a probe then saw ``/robot_dynamics`` up while no such node ran,
    and a test that waits for the next process of that name signalled it during its
    imports (``test_doc_snippets`` after ``test_diagnostics``, found by a run in another
    order). The context is shut down only after the check, and the exception is kept alive.
    """
    import importlib

    import rclpy
    from rclpy.parameter import Parameter

    modules = {"DynamicsNode": "dynamics_node", "LifecycleDynamicsNode": "lifecycle_dynamics_node",
               "SimNode": "sim_node"}
    cls = getattr(importlib.import_module(f"robot_dynamics_ros.ros.{modules[node_type]}"),
                  node_type)
    context = rclpy.Context()
    rclpy.init(context=context)
    name = f"cannot_start_{node_type.lower()}"
    try:
        with pytest.raises(Exception) as raised:  # noqa: PT011 - the type is checked below
            cls(node_name=name, context=context, parameter_overrides=[
                Parameter(key, value=value) for key, value in parameters.items()])
        assert error in {kind.__name__ for kind in type(raised.value).__mro__}, raised.value
        assert graph_names(context) & {f"/{name}"} == set()
    finally:
        rclpy.try_shutdown(context=context)
