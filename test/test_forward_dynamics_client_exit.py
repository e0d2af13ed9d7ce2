"""A script that leaves a ForwardDynamicsClient request pending exits cleanly (no abort, 134).

The pattern of the README's former snippet: the node spun by ``executor.spin`` in a daemon
thread, one request answered, a second one still pending at the end, no teardown at all.
The client's 20 ms housekeeping timer then kept waking the daemon thread while the
interpreter finalized, and the process aborted ("terminate called without an active
exception", exit 134, 3 of 3 runs before the fix). The same with only ``rclpy.shutdown()`` at
the end. Each variant runs twice against a real dynamics_node.
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

import pytest
import ros_test_utils

pytestmark = pytest.mark.ros

SCRIPT = """
import threading
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from robot_dynamics_ros.ros.forward_dynamics_client import ForwardDynamicsClient

rclpy.init()
node = rclpy.create_node("fd_exit_user")
executor = SingleThreadedExecutor(); executor.add_node(node)
threading.Thread(target=executor.spin, daemon=True).start()
client = ForwardDynamicsClient(node)
joints = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
          "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
print(client.call(joints, np.zeros(6), None, np.zeros(6), timeout_sec=30.0).accelerations.shape)
future = client.call_async(joints, np.zeros(6), None, np.zeros(6), timeout_sec=5.0)
"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    # Module scope: os.environ already holds the checked ROS network variables (conftest).
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log = tmp_path_factory.mktemp("fd_exit") / "server.log"
    process = ros_test_utils.start_in_session(
        [str(Path(sys.executable).parent / "dynamics_node"), "--ros-args", "-p", "robot:=ur5"],
        env, log)
    yield process
    ros_test_utils.stop_process_group(process)


@pytest.mark.parametrize("ending", ["", "rclpy.shutdown()\n"], ids=["no-teardown", "shutdown"])
def test_pending_request_at_exit_does_not_abort(server, ending, ros_env):
    for run in range(2):
        process, out, _ = ros_test_utils.communicate_in_session(
            [sys.executable, "-c", SCRIPT + ending], ros_env, 90, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        assert process.returncode == 0, f"run {run}: exit {process.returncode}\n{out}"
        assert "(1, 6)" in out and "terminate called" not in out, out
