"""The ROS 2 layer: nodes, lifecycle, simulator, client, QoS profiles and message conversions.

Thin transport: it converts messages and parameters and calls the serving core.
"""
