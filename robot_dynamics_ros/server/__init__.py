"""The ROS-free serving core: settings, the serving model and the rules of what goes out.

Built on :mod:`robot_dynamics_ros.core`; imports no rclpy, so every serving rule (ordering,
staleness, expiry, ramps, clamping) is testable with plain pytest and time passed in.
"""
