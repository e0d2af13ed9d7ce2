# robot_dynamics parameters for a Panda under ros2_control (config/ros2_controllers.yaml):
# the node computes g(q) from the joint_state_broadcaster's /joint_states and publishes it on
# ~/gravity/command in the effort controller's joint order. Start (docs/ros2_control.md,
# "Wiring into ros2_control"):
#   ros2 run robot_dynamics_ros dynamics_node --ros-args \
#     --params-file config/panda_ros2_control.yaml \
#     -r /robot_dynamics/gravity/command:=/effort_controller/commands
# or the managed variant `lifecycle_dynamics_node` (configure, then activate: the torque ramps
# in over activation_ramp).
robot_dynamics:
  ros__parameters:
    activation_ramp: 1.0                  # s, lifecycle_dynamics_node only
    # Model source: the first non-empty of robot_description, urdf_path, robot wins; if all are
    # empty the node waits for the robot_description topic (robot_state_publisher).
    robot_description: ""
    urdf_path: ""
    # Empty: the URDF comes from /robot_description (robot_state_publisher), the very model the
    # controller_manager runs. Set "panda" to use the example-robot-data model instead.
    robot: ""
    # The fingers are not torque-controlled on a Panda (the gripper is a separate action
    # server): hold them at 0.02 m each. panda_finger_joint2 mimics joint1 and is locked with it.
    locked_joints: ["panda_finger_joint1"]
    locked_positions: [0.02]
    gravity: [0.0, 0.0, -9.81]            # m/s^2, world (URDF root) frame
    payload:
      mass: 0.0                           # kg; 0 = no payload
      com: [0.0, 0.0, 0.0]                # m, in payload.frame
      inertia: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # kg m^2 about the com: ixx ixy ixz iyy iyz izz
      frame: "panda_hand"
      transition_time: 0.5                # s, linear ramp of payload changes
    # Friction, armature and torque offsets per joint (output joint order). Omitted = URDF
    # <dynamics damping friction>, no armature, no offsets. (An empty list [] cannot be written
    # in a ROS params file.) robot-dynamics identify --model full writes all four into its
    # calibration.yaml (docs/calibration.md).
    # friction:
    #   viscous: [...]                   # N m s/rad
    #   coulomb: [...]                   # N m
    # armature: [...]                    # kg m^2
    # torque_offsets: [...]              # N m, on every model torque (~/gravity too)
    # torque_scales: [...]               # 1, s * tau + o (robot-dynamics identify --scales)
    # Must equal the `joints` of effort_controller in config/ros2_controllers.yaml.
    command_joints: ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4",
                     "panda_joint5", "panda_joint6", "panda_joint7"]
    # The effort interface of a simulated Panda (gz_ros2_control, mujoco_ros2_control) or of a
    # custom hardware interface without drive-side gravity compensation: send the full g(q).
    # (The real Panda's FCI compensates gravity itself: use true there.)
    subtract_gravity: false
    feedforward:
      state: "measured"                   # or "reference"
    reference_timeout: 1.0                # s
    tip_wrench:
      timeout: 1.0                        # s
    publish:
      coriolis: false
      mass_matrix: false
    clamp_to_effort_limits: true
    stale_timeout: 0.1                    # s; joint_state_broadcaster publishes at >= 100 Hz
    on_stale: "stop"                      # or "zero"
    forward_dynamics:
      max_points: 100000
      threads: 0                          # 0: the usable CPUs less one (at least 1)
    qos:
      depth: 10
    raw_transport: true                   # CDR bytes in and out; false: typed
    max_joint_names: 4096
    realtime_priority: 0                  # SCHED_FIFO 1-99; 0: as started
    diagnostics_period: 1.0               # s
