# robot_dynamics parameters for the Franka Emika Panda (example-robot-data "panda").
# Start: ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file config/panda.yaml
# The common parameters, at their defaults unless this robot needs another value
# (docs/parameters.md lists every one).
robot_dynamics:
  ros__parameters:
    # Model source: the first non-empty of robot_description, urdf_path, robot wins; if all are
    # empty the node waits for the robot_description topic (robot_state_publisher).
    robot_description: ""
    urdf_path: ""
    robot: "panda"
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
    # Float64MultiArray outputs in this order, for effort_controllers/JointGroupEffortController.
    command_joints: ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4",
                     "panda_joint5", "panda_joint6", "panda_joint7"]
    subtract_gravity: true                # the Panda's drives compensate gravity themselves
    feedforward:
      state: "measured"                   # or "reference"
    reference_timeout: 1.0                # s
    tip_wrench:
      timeout: 1.0                        # s
    publish:
      coriolis: false
      mass_matrix: false
    clamp_to_effort_limits: true
    stale_timeout: 0.5                    # s; 0 disables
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
