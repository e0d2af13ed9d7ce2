# Parameters of `ros2 launch robot_dynamics_ros demo.launch.py`: the simulator held by the
# dynamics node's gravity torques (Panda, fingers locked at 0.02 m, "ready" pose).
robot_sim:
  ros__parameters:
    robot: "panda"
    locked_joints: ["panda_finger_joint1"]
    locked_positions: [0.02]
    command_joints: ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4",
                     "panda_joint5", "panda_joint6", "panda_joint7"]
    initial_positions: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]   # rad
    rate: 1000.0                # Hz, integration
    publish_rate: 250.0         # Hz, joint_states
    damping: [0.5]              # N m s/rad on every joint
    command_timeout: 2.0        # s
    wait_for_command: true
    lockstep: true              # one command per state: no loop delay
    publish_clock: true         # simulated time on /clock: a busy machine slows the loop,
                                # and the dynamics node judges stamps on that clock
robot_dynamics:
  ros__parameters:
    robot: "panda"
    locked_joints: ["panda_finger_joint1"]
    locked_positions: [0.02]
    command_joints: ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4",
                     "panda_joint5", "panda_joint6", "panda_joint7"]
    stale_timeout: 0.5          # s (its watchdog runs on the steady clock)
    use_sim_time: true          # stamps are simulated time, from robot_sim's /clock
