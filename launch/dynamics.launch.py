"""One ``dynamics_node`` (node ``robot_dynamics``), optionally namespaced.

    ros2 launch robot_dynamics_ros dynamics.launch.py robot:=ur5
    ros2 launch robot_dynamics_ros dynamics.launch.py params_file:=config/panda.yaml
    ros2 launch robot_dynamics_ros dynamics.launch.py namespace:=left use_sim_time:=true

Arguments: ``robot`` (example-robot-data name), ``urdf_path`` (URDF file), ``params_file``
(a ROS params file, applied first), ``namespace`` (prefixes the node and its relative topics
``joint_states`` and ``robot_description``), ``use_sim_time``, ``node_name``. ``robot`` and
``urdf_path`` override the params file when given; with no model source at all the node
waits for ``<namespace>/robot_description``.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

ARGUMENTS = {
    "robot": ("", "example-robot-data robot name (panda, ur5, ...); overrides params_file"),
    "urdf_path": ("", "path of a URDF file; overrides params_file"),
    "params_file": ("", "ROS params file for the node (e.g. config/panda.yaml)"),
    "namespace": ("", "namespace of the node and of its joint_states / robot_description"),
    "use_sim_time": ("false", "use /clock (true) or the system clock (false)"),
    "node_name": ("robot_dynamics", "name of the node"),
}


def _dynamics_node(context):
    def value(name):
        return LaunchConfiguration(name).perform(context)

    parameters = [value("params_file")] if value("params_file") else []
    overrides = {"use_sim_time": value("use_sim_time").lower() in ("true", "1", "yes")}
    for name in ("robot", "urdf_path"):
        if value(name):
            overrides[name] = value(name)
    parameters.append(overrides)
    return [Node(package="robot_dynamics_ros", executable="dynamics_node",
                 name=value("node_name"), namespace=value("namespace"),
                 parameters=parameters, output="screen")]


def generate_launch_description():
    """Declare the arguments and the node."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=description)
          for name, (default, description) in ARGUMENTS.items()),
        OpaqueFunction(function=_dynamics_node),
    ])
