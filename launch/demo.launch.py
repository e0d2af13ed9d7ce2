"""Closed loop without a controller: ``sim_node`` held by ``dynamics_node``'s gravity torques.

    ros2 launch robot_dynamics_ros demo.launch.py

The simulator ``robot_sim`` (Panda, fingers locked, lockstep, start at the "ready" pose)
publishes ``joint_states``; the dynamics node ``robot_dynamics`` answers each with
``~/gravity/command`` = g(q), remapped onto ``/robot_sim/effort_command``. Both use the same
model, so the arm stays where it started (gravity compensation closes the loop); the full
hold / fall / tracking demo with its plot is ``make demo``. Parameters: ``config/demo.yaml``
(``params_file`` to use another one).
"""

import os

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def _default_params() -> str:
    """config/demo.yaml of the installed package, or of the source tree this file is in."""
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = os.path.join(get_package_share_directory("robot_dynamics_ros"), "config",
                                 "demo.yaml")
        if os.path.isfile(installed):
            return installed
    except (ImportError, LookupError):
        pass
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "config",
                        "demo.yaml")


def generate_launch_description():
    """The simulator and the dynamics node, the loop closed by a remapping."""
    params = LaunchConfiguration("params_file")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=_default_params(),
                              description="params file with robot_sim and robot_dynamics "
                                          "sections"),
        Node(package="robot_dynamics_ros", executable="sim_node", name="robot_sim",
             parameters=[params], output="screen"),
        Node(package="robot_dynamics_ros", executable="dynamics_node", name="robot_dynamics",
             parameters=[params], output="screen",
             remappings=[("/robot_dynamics/gravity/command", "/robot_sim/effort_command")]),
    ])
