"""The ROS-free dynamics core: model loading, joint mapping, dynamics, payload, friction.

Imports numpy and Pinocchio only, never rclpy or a message package, so that plain pytest (and
any Python program) can use it. :class:`~robot_dynamics_ros.core.dynamics.RobotDynamics` is the
only face onto Pinocchio for the layers above. Inside the core, only ``model_loading`` (building
the model), ``dynamics`` (the algorithms) and ``identification`` (the payload regressor) import
Pinocchio; ``test/test_layering.py`` holds the core to that (see ``docs/architecture.md``).
"""
