# ros2_control (Jazzy) controllers for a Panda with effort command interfaces, driven by the
# robot_dynamics node. Load with the controller_manager (ros2_control_node) of your robot:
#   ros2 run controller_manager spawner joint_state_broadcaster
#   ros2 run controller_manager spawner effort_controller
# and start the dynamics node with config/panda_ros2_control.yaml, remapping its command
# output onto the controller's input (docs/ros2_control.md: "Wiring into ros2_control"):
#   ros2 run robot_dynamics_ros dynamics_node --ros-args \
#     --params-file config/panda_ros2_control.yaml \
#     -r /robot_dynamics/gravity/command:=/effort_controller/commands
controller_manager:
  ros__parameters:
    update_rate: 1000                     # Hz
    joint_state_broadcaster:
      type: joint_state_broadcaster/JointStateBroadcaster
    # Either of the two below (same interface, same joints); activate only one at a time.
    effort_controller:
      type: effort_controllers/JointGroupEffortController
    forward_effort_controller:
      type: forward_command_controller/ForwardCommandController

joint_state_broadcaster:
  ros__parameters:
    # Publishes /joint_states (sensor_msgs/JointState, reliable) with position, velocity and
    # effort of every joint of the hardware interface.
    use_local_topics: false

# ~/commands (std_msgs/Float64MultiArray): one effort per joint, in exactly this order, N m.
# The same list is command_joints in config/panda_ros2_control.yaml. The controller has no
# command timeout: it keeps writing the last command it received until it is deactivated
# (then it writes 0).
effort_controller:
  ros__parameters:
    joints:
      - panda_joint1
      - panda_joint2
      - panda_joint3
      - panda_joint4
      - panda_joint5
      - panda_joint6
      - panda_joint7

forward_effort_controller:
  ros__parameters:
    joints:
      - panda_joint1
      - panda_joint2
      - panda_joint3
      - panda_joint4
      - panda_joint5
      - panda_joint6
      - panda_joint7
    interface_name: effort
