# free_motion: no energy constraint, obstacle O2 near the path (paper Figs. 5-6)
# Loadable with --ros-args --params-file (on top of defaults.yaml); bringup and paper_experiments read it too.
bringup:
  ros__parameters:
    duration_s: 39.0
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
      enabled: false
    obstacles:
      radii_m: [0.1]
      # the paper's obstacles are known static: zero speed and acceleration bounds
      max_speed_m_s: [0.0]
      max_acceleration_m_s2: [0.0]
      initial_positions_m: [0.6, 1.15, 0.3]
sim_node:
  ros__parameters:
    obstacles:
      radii_m: [0.1]
      initial_positions_m: [0.6, 1.15, 0.3]
obstacle_node:
  ros__parameters:
    motion: "static"
    start_m: [0.6, 1.15, 0.3]
