# unseen_hand: a hand (region hand_fingers, 75 N/mm) rests in the low leg of the pick-and-place and
# is never published; the tracker sees the person far away. The plant is not the model (payload,
# masses, friction): the contact must be found from the joints alone (issue 18).
bringup:
  ros__parameters:
    duration_s: 12.0
controller_node:
  ros__parameters:
    # the person, seen far away and standing still (known static: no tracker needed in any run)
    obstacles:
      initial_positions_m: [2.5, 0.0, 0.3]
      max_speed_m_s: [0.0]
      max_acceleration_m_s2: [0.0]
sim_node:
  ros__parameters:
    obstacles:
      initial_positions_m: [2.5, 0.0, 0.3]
    sim:
      payload_kg: 0.5
      link_mass_scale: [1.1, 1.1, 1.1, 1.1, 1.1, 1.1, 1.1]
      viscous_friction_N_m_s_rad: [0.2, 0.2, 0.1, 0.1, 0.05, 0.05, 0.02]
      coulomb_friction_N_m: [0.5, 0.5, 0.3, 0.3, 0.1, 0.1, 0.05]
      unseen_names: ["hand"]
      unseen_positions_m: [0.53, 0.0, 0.30]
      unseen_radii_m: [0.04]
      unseen_regions: ["hand_fingers"]
obstacle_node:
  ros__parameters:
    motion: "static"
    start_m: [2.5, 0.0, 0.3]
