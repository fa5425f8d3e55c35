# stop_before_obstacle: reference runs along 2-3 once to O1's centre and holds; E_safe = 0 J, d_safe = 0.2 m (paper Fig. 10)
# Loadable with --ros-args --params-file (on top of defaults.yaml); bringup and paper_experiments read it too.
bringup:
  ros__parameters:
    duration_s: 12.0
controller_node:
  ros__parameters:
    task:
      pause_when_blocked: false   # the paper's reference runs on regardless
    joint_damping:
      posture_gain_1_s2: 0.0      # the paper's pure joint damping
    safety:
      # tip-only, as in the paper: the gripper tip against the obstacle sphere
      coverage: "points"
      frames: ["lwr_ee"]
      control_points_m: [0.0, 0.0, 0.0]
      enabled: true
      E_safe_J: 0.0
      k_N: 0.44
      d_safe_m: 0.2
      d_max_m: 1.5
    obstacles:
      radii_m: [0.08]
      # the paper's obstacles are known static: zero speed and acceleration bounds
      max_speed_m_s: [0.0]
      max_acceleration_m_s2: [0.0]
      initial_positions_m: [0.5, 0.0, 0.25]
    trajectory:
      waypoints_m: [0.5, -0.4, 0.25, 0.5, 0.0, 0.25]
      repeat: false
sim_node:
  ros__parameters:
    obstacles:
      radii_m: [0.08]
      initial_positions_m: [0.5, 0.0, 0.25]
obstacle_node:
  ros__parameters:
    motion: "static"
    start_m: [0.5, 0.0, 0.25]
