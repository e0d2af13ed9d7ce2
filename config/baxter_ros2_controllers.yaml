# ros2_control (Jazzy) controllers for a dual-arm Rethink Baxter (example-robot-data "baxter")
# with effort command interfaces: one effort controller per arm, driven by the robot_dynamics
# node's per-group outputs (config/baxter.yaml, command_groups). Load with the
# controller_manager (ros2_control_node) of your robot:
#   ros2 run controller_manager spawner joint_state_broadcaster
#   ros2 run controller_manager spawner left_arm_effort_controller right_arm_effort_controller
# and remap each group's command output onto its controller's input:
#   ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file config/baxter.yaml \
#     -r /robot_dynamics/gravity/command/left_arm:=/left_arm_effort_controller/commands \
#     -r /robot_dynamics/gravity/command/right_arm:=/right_arm_effort_controller/commands
# (docs/mobile-and-dual-arm.md, "Dual arm", walks through this wiring.)
controller_manager:
  ros__parameters:
    update_rate: 1000                     # Hz
    joint_state_broadcaster:
      type: joint_state_broadcaster/JointStateBroadcaster
    left_arm_effort_controller:
      type: effort_controllers/JointGroupEffortController
    right_arm_effort_controller:
      type: effort_controllers/JointGroupEffortController

joint_state_broadcaster:
  ros__parameters:
    use_local_topics: false

# ~/commands (std_msgs/Float64MultiArray): one effort per joint, in exactly this order, N m.
# The same lists are command_groups.left_arm / command_groups.right_arm in config/baxter.yaml.
left_arm_effort_controller:
  ros__parameters:
    joints:
      - left_s0
      - left_s1
      - left_e0
      - left_e1
      - left_w0
      - left_w1
      - left_w2

right_arm_effort_controller:
  ros__parameters:
    joints:
      - right_s0
      - right_s1
      - right_e0
      - right_e1
      - right_w0
      - right_w1
      - right_w2
