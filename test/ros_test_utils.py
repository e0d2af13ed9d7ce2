"""Helpers shared by the ROS tests: the rig, spinning with deadlines, collecting, processes.

Imported as a plain sibling module (``import ros_test_utils``), like ``urdf_factory``. It does
not import rclpy at import time (only inside the functions that need it), so importing this
module costs nothing in tests of the pure dynamics core. :class:`RosRig` is the one harness of
the ROS tests (a node under test, a probe node, one executor spun with monotonic deadlines);
the ``ros_rig`` fixture of ``conftest.py`` builds rigs and closes them after the test.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import os
from pathlib import Path
import signal
import subprocess
import time

import psutil

#: Escalation used when a test is done with a node: SIGINT (its clean shutdown path), then
#: SIGKILL if it has not exited after 10 s. Pairs of (signal, seconds to wait for the exit).
STOP_SIGINT_THEN_SIGKILL = ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0))


def spin_until(executor, predicate: Callable[[], object], timeout: float,
               step: float = 0.05) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` s (monotonic) have passed.

    Each round calls ``executor.spin_once(timeout_sec=step)``. Returns whether the predicate
    holds, evaluated once more at the deadline; ``spin_until(e, lambda: False, t)`` spins for
    ``t`` s.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return predicate()


def spin_until_or_fail(executor, predicate: Callable[[], object], timeout: float,
                       message: str | Callable[[], str], step: float = 0.05):
    """Like :func:`spin_until`, but return the predicate's (truthy) value or raise.

    Raises ``AssertionError(message)`` once ``timeout`` s have passed; ``message`` may be a
    callable, evaluated only then (e.g. to read a log file).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(message() if callable(message) else message)
        executor.spin_once(timeout_sec=step)


def wait_until_node_is_up(name: str, timeout: float, message: str | Callable[[], str]) -> None:
    """Wait until a node ``name`` (fully qualified) is on the graph, asking a new participant.

    The participant (a context and a probe node of its own) is made for this call and shut
    down after it. A probe that lives across process runs can keep a stopped process's node
    in its graph cache for good (a "ghost": seen in make test as ``/robot_sim`` and
    ``/robot_dynamics`` still listed 30 s after their processes had ended cleanly, longer than
    Fast DDS's 20 s participant lease; ros2/ros2#514 is the same class). The next run's node
    has the same name, so such a probe would call it up while it is still importing, and a
    signal sent then would hit the interpreter's start-up. A new participant only learns of
    participants that are alive. Raises ``AssertionError(message)`` after ``timeout`` s.
    """
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("up_probe", context=context)
        executor = executor_with(context, node)
        try:
            spin_until_or_fail(executor, lambda: name in {
                f"{namespace.rstrip('/')}/{node_name}"
                for node_name, namespace in node.get_node_names_and_namespaces()},
                timeout, message)
        finally:
            shutdown(executor, node)
    finally:
        rclpy.try_shutdown(context=context)


def worker_of(node_process: psutil.Process, timeout: float) -> psutil.Process:
    """The forward-dynamics worker child of ``node_process``, once it appears (or raise)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for child in node_process.children():
            try:
                command = " ".join(child.cmdline())
            except psutil.Error:  # exited already (a zombie until its node reaps it)
                continue
            if "robot_dynamics_ros.ros.fd_worker" in command:
                return child
        time.sleep(0.1)
    raise AssertionError("no worker process appeared")


def collect(node, message_type, topic: str, qos) -> list:
    """Subscribe ``node`` to ``topic``; return the list every received message is appended to."""
    received: list = []
    node.create_subscription(message_type, topic, received.append, qos)
    return received


def start_in_session(command: Sequence[str], env: dict, log_path: Path,
                     **popen_arguments) -> subprocess.Popen:
    """Start ``command`` in its own session (so its process group can be signalled).

    stdout and stderr go to ``log_path`` (the child keeps the file open; this process does
    not). ``env`` is passed as is: give it the ``ros_env`` fixture (or a copy of it).
    """
    with open(log_path, "wb") as log:
        return subprocess.Popen(list(command), env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, **popen_arguments)


def stop_process_group(process: subprocess.Popen,
                       steps: Sequence[tuple[int, float]] = STOP_SIGINT_THEN_SIGKILL) -> int:
    """Stop a process started in its own session; return its exit status.

    Nothing is sent if it has already exited. Otherwise each ``(signal, timeout)`` of ``steps``
    in turn is sent to its process group, until it exits within that step's timeout; the
    ``subprocess.TimeoutExpired`` of the last step propagates.
    """
    if process.poll() is None:
        *escalations, (last_signal, last_timeout) = steps
        for signal_number, timeout in escalations:
            _signal_group(process, signal_number)
            try:
                return process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                pass
        _signal_group(process, last_signal)
        return process.wait(timeout=last_timeout)
    return process.wait()


def kill_process_group(process: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGKILL the process group of ``process`` (if still running) and reap it."""
    return stop_process_group(process, ((signal.SIGKILL, timeout),))


def communicate_in_session(command: Sequence[str], env: dict, timeout: float,
                           **popen_arguments) -> tuple[subprocess.Popen, object, object]:
    """Run ``command`` in its own session to completion; return ``(process, stdout, stderr)``.

    ``popen_arguments`` choose the pipes (``stdout=subprocess.PIPE`` ...). If it does not end
    within ``timeout`` s, ``subprocess.TimeoutExpired`` is raised after its process group has
    been killed.
    """
    process = subprocess.Popen(list(command), env=env, start_new_session=True,
                               **popen_arguments)
    try:
        out, err = process.communicate(timeout=timeout)
    finally:
        kill_process_group(process)
    return process, out, err


def _signal_group(process: subprocess.Popen, signal_number: int) -> None:
    try:
        os.killpg(process.pid, signal_number)
    except ProcessLookupError:  # the whole group exited since the last poll
        pass


def executor_with(context, *nodes):
    """A ``SingleThreadedExecutor`` on ``context`` with ``nodes`` added (tests spin it)."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor


def shutdown(executor, *nodes) -> None:
    """Shut ``executor`` down, then destroy ``nodes``."""
    executor.shutdown()
    for node in nodes:
        node.destroy_node()


def dynamics_node(context, node_type=None, **parameters):
    """A dynamics node (``DynamicsNode`` unless ``node_type``) with ``parameters`` overridden.

    Keyword names use ``__`` for ``.`` (``payload__mass=1.0``); pass a dict with ``**`` for
    names that are not identifiers. Forward dynamics is served in this process unless
    ``forward_dynamics__worker=True``: these tests call the node's methods and read its
    counts directly, and a worker process per node would double the suite's start-ups
    (``test_fd_worker.py`` and the worker variants of ``test_raw_requests.py`` test it; the
    executables run with the default, the worker).
    """
    from rclpy.parameter import Parameter

    if "forward_dynamics.worker" not in parameters:
        parameters.setdefault("forward_dynamics__worker", False)

    if node_type is None:
        from robot_dynamics_ros.ros.dynamics_node import DynamicsNode as node_type
    overrides = [Parameter(name.replace("__", "."), value=value)
                 for name, value in parameters.items()]
    return node_type(context=context, parameter_overrides=overrides)


class RosRig:
    """A node under test (optional), a probe node and one executor, spun in this thread.

    :param context: the test's rclpy Context (the ``ros_context`` fixture).
    :param node: the node under test; it is destroyed by :meth:`close`.
    :param probe_name: name of the probe node that publishes to and listens to ``node``.
    """

    def __init__(self, context, node=None, probe_name: str = "test_probe"):
        import rclpy

        self.context = context
        self.node = node
        self.probe = rclpy.create_node(probe_name, context=context)
        self._nodes = [each for each in (node, self.probe) if each is not None]
        self.executor = executor_with(context, *self._nodes)

    def add_node(self, name: str):
        """Another node on the same executor (closed with the rig)."""
        import rclpy

        extra = rclpy.create_node(name, context=self.context)
        self.executor.add_node(extra)
        self._nodes.append(extra)
        return extra

    def adopt(self, node):
        """Spin ``node`` (built by the test) with the rig's executor; destroyed with the rig."""
        self.executor.add_node(node)
        self._nodes.insert(0, node)
        return node

    def collect(self, message_type, topic: str, qos=None) -> list:
        """Subscribe the probe to ``topic`` (default QoS: reliable, keep last 1000)."""
        if qos is None:
            from rclpy.qos import QoSProfile

            qos = QoSProfile(depth=1000)
        return collect(self.probe, message_type, topic, qos)

    def spin_until(self, predicate, timeout: float = 10.0, step: float = 0.05) -> bool:
        """See :func:`spin_until`."""
        return spin_until(self.executor, predicate, timeout, step)

    def spin_until_or_fail(self, predicate, timeout: float = 10.0,
                           message: str | Callable[[], str] = "timed out", step: float = 0.05):
        """See :func:`spin_until_or_fail`."""
        return spin_until_or_fail(self.executor, predicate, timeout, message, step)

    def spin_for(self, seconds: float, step: float = 0.05) -> None:
        """Spin for ``seconds`` (callbacks and timers run meanwhile)."""
        spin_until(self.executor, lambda: False, seconds, step)

    def close(self) -> None:
        """Shut the executor down and destroy every node of the rig."""
        shutdown(self.executor, *self._nodes)


class ResidualRig(RosRig):
    """A DynamicsNode started from params files, and a peer that asks it for ``~/residual``.

    The node publishes the residual always; stamps are synthetic (sec = 1, 2, ...), so there is
    no clock check and no staleness between bursts; no payload ramp when the payload is
    cleared at runtime.
    """

    def __init__(self, context, params_files, probe_name: str = "residual_peer"):
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

        arguments = ["--ros-args"]
        for path in params_files:
            arguments += ["--params-file", str(path)]
        arguments += ["-p", "publish.residual:=true", "-p", "stamp_check:=false",
                      "-p", "stale_timeout:=0.0", "-p", "payload.transition_time:=0.0"]
        super().__init__(context, DynamicsNode(context=context, cli_args=arguments),
                         probe_name)
        self.joint_states = self.probe.create_publisher(JointState, "joint_states", 10)
        self.residuals = self.collect(JointState, "/robot_dynamics/residual", QoSProfile(
            history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
        self.stamp = 0
        self.spin_until_or_fail(lambda: self.joint_states.get_subscription_count() > 0
                                and self.node.count_subscribers("/robot_dynamics/residual") > 0,
                                10.0, "discovery")

    def residual_of(self, q, v, effort):
        """Publish one joint_states (resent until answered) and return its ~/residual."""
        import time

        from builtin_interfaces.msg import Time
        import numpy as np
        from sensor_msgs.msg import JointState

        self.stamp += 1
        message = JointState(name=list(self.node.serving_model.joint_names), position=list(q),
                             velocity=list(v), effort=list(effort))
        message.header.stamp = Time(sec=self.stamp)

        def answered():
            return any(r.header.stamp.sec == self.stamp for r in self.residuals)

        deadline = time.monotonic() + 10.0
        while not answered():
            assert time.monotonic() < deadline, "no ~/residual for a joint_states message"
            self.joint_states.publish(message)
            self.spin_until(answered, timeout=0.3)
        reply = next(r for r in self.residuals if r.header.stamp.sec == self.stamp)
        assert list(reply.name) == list(message.name)
        return np.array(reply.effort)

    def residuals_of(self, rows):
        """(rows, joints) residuals of ``rows`` of (q, q̇, measured effort)."""
        import numpy as np

        return np.array([self.residual_of(q, v, effort) for q, v, effort in rows])

    def set(self, name: str, value, kind=None):
        """Set one parameter of the node (default type: double array); return the result."""
        from rclpy.parameter import Parameter

        kind = Parameter.Type.DOUBLE_ARRAY if kind is None else kind
        return self.node.set_parameters([Parameter(name, kind, value)])[0]
