# A 0.5 m/s obstacle_node approach published at 100 Hz onto the path (ghost body), on top of
# nearby_constrained: shared by the replay tests (in process and through bringup).
controller_node:
  ros__parameters:
    obstacles: {max_speed_m_s: [2.0], max_acceleration_m_s2: [10.0]}
sim_node:
  ros__parameters:
    sim: {ghost_obstacles: ["obstacle"]}
obstacle_node:
  ros__parameters: {motion: approach, start_m: [0.6, 1.15, 0.3], end_m: [0.5, 0.0, 0.35],
                    speed_m_s: 0.5, acceleration_m_s2: 2.0, start_delay_s: 0.5, rate_hz: 100.0}
