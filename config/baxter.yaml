# robot_dynamics parameters for the dual-arm Rethink Baxter (example-robot-data "baxter"), one
# effort controller per arm (config/baxter_ros2_controllers.yaml).
# Start: ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file config/baxter.yaml
# The model is a tree: the torso carries the head (head_pan) and both arms (left_*, right_*).
robot_dynamics:
  ros__parameters:
    robot_description: ""
    urdf_path: ""
    robot: "baxter"
    # The grippers are not torque-controlled (electric parallel grippers with their own
    # driver): hold them closed. Each r_finger joint mimics its l_finger and is locked with it.
    locked_joints: ["l_gripper_l_finger_joint", "r_gripper_l_finger_joint"]
    locked_positions: [0.0, 0.0]
    gravity: [0.0, 0.0, -9.81]            # m/s^2, world (URDF root) frame
    payload:
      mass: 0.0                           # kg; 0 = no payload
      com: [0.0, 0.0, 0.0]                # m, in payload.frame
      inertia: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # kg m^2 about the com: ixx ixy ixz iyy iyz izz
      frame: "left_gripper"
      transition_time: 0.5                # s, linear ramp of payload changes
    # One Float64MultiArray per effort controller, each in its controller's joint order
    # (~/gravity/command/<group>, ~/inverse_dynamics/command/<group>); the same lists as the
    # controllers' joints in config/baxter_ros2_controllers.yaml. Read-only: set at start-up.
    command_groups:
      left_arm: ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
      right_arm: ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1",
                  "right_w2"]
    subtract_gravity: false
    feedforward:
      state: "measured"
    reference_timeout: 1.0
    tip_wrench:
      timeout: 1.0
    publish:
      coriolis: false
      mass_matrix: false
    clamp_to_effort_limits: true
    stale_timeout: 0.5
    on_stale: "stop"
    forward_dynamics:
      max_points: 100000
      threads: 0                          # 0: the usable CPUs less one (at least 1)
    qos:
      depth: 10
    raw_transport: true                   # CDR bytes in and out; false: typed
    max_joint_names: 4096
    realtime_priority: 0
    diagnostics_period: 1.0
