"""Each test run is a world of its own: its own ROS domain id, its own ROS log directory.

``conftest.py`` locks a free domain id per run and moves ``ROS_HOME``/``ROS_LOG_DIR`` into a
temporary directory. Here a real outside process publishes Panda joint_states on the caller's
domain (the Makefile's ``ROS_DOMAIN_ID``, where a robot or a demo would run) while a real
:class:`DynamicsNode` of this run serves its own; the node must see only the run's messages.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
import sys

import conftest
from conftest import RUN
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
import reference_dynamics as rd
import ros_test_utils
from sensor_msgs.msg import JointState

from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.ros.dynamics_node import DynamicsNode

pytestmark = pytest.mark.ros

PUBLISHER = Path(__file__).with_name("_publisher_process.py")
LOCKED = {"panda_finger_joint1": 0.02}
PANDA_ARM = [f"panda_joint{i}" for i in range(1, 8)]
RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def test_the_run_uses_a_locked_domain_id_other_than_the_callers():
    domain = int(os.environ["ROS_DOMAIN_ID"])
    assert str(domain) == RUN["domain"] != RUN["callers_domain"] or RUN["pinned"]
    # The lock is held by this process: a second claim of the same id must fail.
    assert conftest._try_lock(domain) is None
    # And a claim of the pool skips it (and every other locked or busy id).
    other, lock = conftest.claim_domain([domain, *range(30, 102)], set(), 0)
    try:
        assert other != domain
    finally:
        lock.close()


def test_ros_logs_go_to_the_runs_temporary_directory(ros_context):
    log_dir = Path(os.environ["ROS_LOG_DIR"])
    assert log_dir.parent == Path(os.environ["ROS_HOME"]) == Path(RUN["ros_home"])
    assert not str(log_dir).startswith(str(Path.home()))
    node = rclpy.create_node("isolation_log_probe", context=ros_context)
    try:
        node.get_logger().info("a line for the log file")
        assert any(log_dir.glob(f"*{os.getpid()}*.log"))  # rcl's per-process log file
    finally:
        node.destroy_node()


def test_outside_publisher_on_the_callers_domain_does_not_reach_the_run(
        ros_context, ros_env, tmp_path):
    """Panda joint_states at 50 Hz on the caller's domain: the run's node never sees them."""
    if int(RUN["domain"]) == int(RUN["callers_domain"]):
        pytest.skip(f"ROS_TEST_DOMAIN_ID pins the run to the caller's domain {RUN['domain']}: "
                    "nothing separates them to test")
    outside_q = np.linspace(-1.0, 1.0, 7)
    outside_env = dict(ros_env, ROS_DOMAIN_ID=RUN["callers_domain"])
    spec = {"name": PANDA_ARM + ["panda_finger_joint1", "panda_finger_joint2"],
            "position": [*outside_q, 0.02, 0.02], "rate": 50.0, "duration": 30.0}
    outside = ros_test_utils.start_in_session([sys.executable, str(PUBLISHER), json.dumps(spec)],
                                              outside_env, tmp_path / "outside.log")
    # The same topic name as the outside publisher's, no namespace: only the domain separates.
    node = DynamicsNode(context=ros_context, parameter_overrides=[
        Parameter("robot", value="panda"), Parameter("locked_joints", value=list(LOCKED)),
        Parameter("locked_positions", value=list(LOCKED.values())),
        Parameter("stale_timeout", value=0.0)])
    peer = rclpy.create_node("isolation_peer", context=ros_context)
    executor = ros_test_utils.executor_with(ros_context, node, peer)
    try:
        gravity = ros_test_utils.collect(peer, JointState, "/robot_dynamics/gravity",
                                         RELIABLE_ALL)
        # Give the outside process time to start and to be discovered, were it reachable.
        ros_test_utils.spin_until(executor, lambda: False, 3.0)
        assert outside.poll() is None, (tmp_path / "outside.log").read_text()
        assert gravity == [] and node.rejection_counts == {}
        publisher = peer.create_publisher(JointState, "joint_states", 10)
        own_q = np.array([0.1, -0.6, 0.2, -2.0, 0.3, 1.5, 0.4])
        message = JointState(name=PANDA_ARM, position=[float(x) for x in own_q])
        for _ in range(20):
            publisher.publish(message)
            ros_test_utils.spin_until(executor, lambda: False, 0.05)
        ros_test_utils.spin_until(executor, lambda: False, 0.5)
        assert gravity, "the run's own joint_states were not answered"
        reference = rd.ReferenceRobot.from_urdf(load_model(robot="panda").urdf_xml, mimic=True,
                                                locked_joints=LOCKED)
        assert reference.joint_names == PANDA_ARM
        expected = reference.gravity_torques(own_q)
        for answer in gravity:  # every answer is about the run's own pose
            np.testing.assert_allclose(answer.effort, expected, rtol=0, atol=1e-9)
        assert len(gravity) <= 20
        assert outside.poll() is None  # it published all along
    finally:
        ros_test_utils.shutdown(executor, node, peer)
        ros_test_utils.kill_process_group(outside)


def _can_lock(mode: int) -> bool:
    """Whether a new open file of the machine-load lock gets ``mode`` without waiting."""
    other = os.open(conftest._LOAD_LOCK, os.O_RDONLY)
    try:
        fcntl.flock(other, mode | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    finally:
        os.close(other)
    return True


@pytest.mark.needs_spare_cpu
def test_a_test_that_needs_a_spare_cpu_holds_the_load_lock_shared():
    """No ``saturates_machine`` test (exclusive) can start while this one runs; its peers can.

    The second assertion fails if the fixture took this test's lock exclusively.
    """
    assert not _can_lock(fcntl.LOCK_EX)
    assert _can_lock(fcntl.LOCK_SH)


@pytest.mark.saturates_machine
def test_a_test_that_saturates_the_machine_holds_the_load_lock_alone():
    assert not _can_lock(fcntl.LOCK_SH)
    assert not _can_lock(fcntl.LOCK_EX)
