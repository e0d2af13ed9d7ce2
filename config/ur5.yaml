# robot_dynamics parameters for the Universal Robots UR5 (example-robot-data "ur5").
# Start: ros2 run robot_dynamics_ros dynamics_node --ros-args --params-file config/ur5.yaml
robot_dynamics:
  ros__parameters:
    robot_description: ""
    urdf_path: ""
    robot: "ur5"
    # locked_joints: []                  # joints held fixed, e.g. ["finger_joint"]
    # locked_positions: []               # rad or m, one per locked joint
    gravity: [0.0, 0.0, -9.81]
    payload:
      mass: 0.0
      com: [0.0, 0.0, 0.0]
      inertia: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      frame: "tool0"
      transition_time: 0.5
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
    command_joints: ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                     "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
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
