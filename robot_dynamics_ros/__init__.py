"""robot_dynamics_ros: rigid-body dynamics (Pinocchio) for ROS 2 control stacks.

Layers (``docs/architecture.md``): :mod:`robot_dynamics_ros.core` (model loading, joint
mapping, dynamics; no ROS), :mod:`robot_dynamics_ros.server` (settings and serving rules; no
ROS), :mod:`robot_dynamics_ros.ros` (nodes, conversions) and :mod:`robot_dynamics_ros.tools`
(CLI, identification, demo).
"""

__version__ = "0.1.0"
