# human_reaches_in: a person walks up beside the robot at 1 m/s, stops about 0.5 m from its
# base, reaches their right arm into the pick-and-place path (hand ≈ 1 m/s), holds, withdraws
# and walks away. Whole-arm protection: every link against every segment of the person.
# Safety parameters (issue 8): E_safe per body region from config/body_regions/iso_ts_15066.yaml
# (E = F²/2K), k = 0.5 N, d_safe = 0.1 m, d_max = 0.6 m.
bringup:
  ros__parameters:
    duration_s: 16.0
"/**":
  ros__parameters:
    # the scripted person of energy_safety_controller.human_motion: 11 keypoints, 10 capsules
    human:
      name: "person"
      topic: "human/keypoints"
      keypoint_count: 11
      #          torso  head  r_clav r_up  r_fore r_hand l_clav l_up  l_fore l_hand
      skeleton: [0, 1, 1, 2, 1, 3, 3, 4, 4, 5, 5, 6, 1, 7, 7, 8, 8, 9, 9, 10]
      segment_names: ["torso", "head", "r_clavicle", "r_upper_arm", "r_forearm", "r_hand",
                      "l_clavicle", "l_upper_arm", "l_forearm", "l_hand"]
      segment_radii_m: [0.15, 0.11, 0.06, 0.05, 0.04, 0.04, 0.06, 0.05, 0.04, 0.04]
      segment_regions: ["chest", "skull_forehead", "back_shoulders", "upper_arm_elbow",
                        "lower_arm_wrist", "hand_fingers", "back_shoulders", "upper_arm_elbow",
                        "lower_arm_wrist", "hand_fingers"]
controller_node:
  ros__parameters:
    safety:
      coverage: "whole_arm"
      region_limits: true
      E_safe_J: 0.01        # for parts without a body region (none here)
      k_N: 0.5
      d_safe_m: 0.1
      d_max_m: 0.6
    # no sphere obstacles: the person is the only one
    obstacles:
      names: []
      topics: []
      radii_m: []
      max_speed_m_s: []
      max_acceleration_m_s2: []
      effective_mass_kg: []
sim_node:
  ros__parameters:
    obstacles:
      names: []
      topics: []
      radii_m: []
human_node:
  ros__parameters:
    keypoint_rate_hz: 30.0
    script:
      start_m: [0.15, 2.4]
      stand_m: [0.15, 0.5]
      walk_speed_m_s: 1.0
      reach_target_m: [0.5, 0.1, 0.35]
      reach_duration_s: 2.0
      hold_s: 2.0
      start_delay_s: 1.0
