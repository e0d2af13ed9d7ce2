"""Simulated time: the demo loop survives running slower than real time; watchdogs do not stop.

The lockstep simulator advances one publish period per command, so on a busy machine its
stamps (simulated time) fall behind the wall clock. ``config/demo.yaml`` (what
``ros2 launch robot_dynamics_ros demo.launch.py`` runs) must keep the loop closed anyway: the
simulator publishes ``/clock`` and the dynamics node judges the stamps' age on it. And with
``use_sim_time`` a simulator that stops also stops the ROS clock: the dynamics node's stale
watchdog must still fire (steady clock).
"""

from __future__ import annotations

from pathlib import Path

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
import ros_test_utils
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from robot_dynamics_ros.ros.dynamics_node import DynamicsNode
from robot_dynamics_ros.ros.sim_node import SimNode

pytestmark = pytest.mark.ros

DEMO_PARAMS = Path(__file__).resolve().parents[1] / "config" / "demo.yaml"
#: The relay forwards the dynamics node's command to the simulator at this rate, Hz: the
#: lockstep simulator (250 Hz states) then advances 4 ms per 25 ms, 6.25× slower than real time.
RELAY_RATE = 40.0
WALL_SECONDS = 4.0


def test_demo_parameters_keep_a_slower_than_real_time_loop_closed(ros_rig, ros_context):
    """config/demo.yaml: a loop 6× slower than real time keeps getting torques, none too_old.

    On main before the fix the dynamics node judged simulated stamps on the wall clock: once the
    simulation fell more than stale_timeout (0.5 s) behind, every state was refused as too_old
    and the lockstep loop froze (the CI failure of test_launch's demo test).
    """
    params = ["--ros-args", "--params-file", str(DEMO_PARAMS)]
    dynamics = DynamicsNode(context=ros_context, cli_args=params)
    rig = ros_rig(dynamics, "relay")
    sim = SimNode(context=ros_context, cli_args=params)
    rig.executor.add_node(sim)
    rig._nodes.append(sim)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    commands = rig.collect(Float64MultiArray, "/robot_dynamics/gravity/command", reliable)
    to_sim = rig.probe.create_publisher(Float64MultiArray, "/robot_sim/effort_command",
                                        reliable)
    forwarded = []

    def relay():
        if commands and (not forwarded or commands[-1] is not forwarded[-1]):
            forwarded.append(commands[-1])
            to_sim.publish(commands[-1])

    rig.probe.create_timer(1.0 / RELAY_RATE, relay)
    rig.spin_until_or_fail(lambda: sim.state.t > 0.0, 60.0, "the loop never started")
    start_t, start_count = sim.state.t, len(forwarded)
    rig.spin_for(WALL_SECONDS)
    simulated = sim.state.t - start_t

    # The scenario: the simulation fell well behind the wall clock (> 4 × stale_timeout) ...
    assert WALL_SECONDS - simulated > 2.0, simulated
    # ... and still advanced once per forwarded command (4 ms each): the loop stayed closed.
    steps = len(forwarded) - start_count
    assert steps >= 0.5 * WALL_SECONDS * RELAY_RATE, steps
    assert simulated == pytest.approx(steps * 0.004, abs=3 * 0.004)
    assert dynamics.rejection_counts.get("too_old", 0) == 0, dynamics.rejection_counts
    assert dynamics.rejection_counts.get("future_stamp", 0) == 0, dynamics.rejection_counts
    # Gravity compensation by the same model: the arm holds its start pose.
    start = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    assert np.abs(sim.state.q[:7] - start).max() < 1e-3


def test_stale_watchdog_fires_when_the_sim_clock_stops(ros_rig, ros_context):
    """use_sim_time, /clock published once then silent: the node still goes stale on time.

    Failed before the fix: the stale timer ran on the ROS clock, which stood still.
    """
    node = ros_test_utils.dynamics_node(ros_context, robot="ur5", use_sim_time=True,
                                        stale_timeout=0.3)
    rig = ros_rig(node, "sim_clock")
    clock_pub = rig.probe.create_publisher(Clock, "/clock", 10)
    stamp = Time(sec=100)
    clock_pub.publish(Clock(clock=stamp))
    rig.spin_until_or_fail(lambda: node.get_clock().now().nanoseconds == 100 * 10**9, 10.0,
                           "the node never took /clock")
    names = list(node.serving_model.joint_names)
    for _ in range(3):
        message = JointState(name=names, position=[0.1] * len(names))
        message.header.stamp = stamp
        node.joint_states_callback(message)
    assert not node.stale
    assert rig.spin_until(lambda: node.stale, 5.0), "stale never detected"
    assert node.get_clock().now().nanoseconds == 100 * 10**9  # the ROS clock stood still
