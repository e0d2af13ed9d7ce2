"""The ROS-free dynamics core: model loading, joint mapping, dynamics, payload, friction.

Imports numpy and Pinocchio only, never rclpy or a message package, so that plain pytest (and
any Python program) can use it. :class:`~robot_dynamics_ros.core.dynamics.RobotDynamics` is the
only face onto Pinocchio for the layers above.
"""
