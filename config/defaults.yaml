# Generated from energy_safety_controller/params.py; every parameter with its default.

controller_node:
  ros__parameters:
    # URDF file; empty: the package's urdf/kuka_lwr4.urdf [-] (read-only)
    robot_description_path: ""
    # controlled joints, in command order [-] (read-only)
    joint_names: ["lwr_joint_1", "lwr_joint_2", "lwr_joint_3", "lwr_joint_4", "lwr_joint_5", "lwr_joint_6", "lwr_joint_7"]
    # robot base frame; obstacle points must be in it [-] (read-only)
    base_frame: "lwr_base_link"
    # frame tracked by the Cartesian task [-] (read-only)
    control_frame: "lwr_ee"
    # control period δt; also the one-step-ahead horizon [s] (read-only)
    control_period_s: 0.001
    # Cartesian PD stiffness, position [1/s^2]
    task.kp_position: 400.0
    # Cartesian PD damping, position [1/s]
    task.kd_position: 40.0
    # Cartesian PD stiffness, orientation [1/s^2]
    task.kp_orientation: 400.0
    # Cartesian PD damping, orientation [1/s]
    task.kd_orientation: 40.0
    # PD position error saturation (bounds the commanded acceleration and the push when blocked) [m]
    task.max_position_error_m: 0.05
    # bound on the force the PD asks of a blocked arm: both errors scale down so that the linear part of Λ·(kp e_p, kp_o e_o) at the task point stays under it, so that a stiff task held against an unseen body presses with at most this (0: off; e.g. ISO/TS 15066's quasi-static 140 N for the hand) [N]
    task.max_push_N: 0.0
    # PD orientation error saturation [rad]
    task.max_orientation_error_rad: 0.5
    # controller_node over DDS: label each command with whether a real-time sim_node may hold it one step more (the energy and force rows of the state it leads to, predicted on the model: SafetyController.meets_energy_rows); the sim holds it no longer. One more rows evaluation per tick; bringup turns it off for a lockstep sim, which never holds. control_node checks its holds itself [-]
    command.hold_check: true
    # hold the reference while the PD error is saturated (the arm held back by the energy rows or a contact): the task waits for the arm instead of running away from it [-]
    task.pause_when_blocked: true
    # taking over an arm already under torque (non-zero joint_states effort at the first tick): ramp from the applied torque over this time (0: off) [s]
    task.takeover_s: 0.5
    # Q_t diagonal on the linear acceleration error [s^4/m^2]
    task.weight_position: 1.0
    # Q_t diagonal on the angular acceleration error [s^4/rad^2]
    task.weight_orientation: 1.0
    # ε of eq. 16, weight of ‖τ‖²_Qr [-]
    regularization.epsilon: 1.0e-06
    # Q_r diagonal [1/(N.m)^2]
    regularization.torque_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    # weight of the joint damping task q̈ = −K_d q̇ (keeps null-space velocity from building up) [s^4/rad^2]
    joint_damping.weight: 0.0001
    # K_d of the joint damping task [1/s]
    joint_damping.gain: 10.0
    # K_p: the damping task becomes q̈ = K_p (q_home − q) − K_d q̇, a posture in the task's null space (keeps the arm off joint limits and singular stretches after it was held back or pushed; 0: the paper's pure damping) [1/s^2]
    joint_damping.posture_gain_1_s2: 10.0
    # q_home (one per joint; empty: the configuration at the first tick) [rad]
    joint_damping.posture_rad: []
    # apply the kinetic-energy constraint (15) [-]
    safety.enabled: true
    # signed (eq. 8, exact linear form) or unsigned (eq. 3, sequential linearisation) [-]
    safety.indicator: "signed"
    # E_safe: energy allowed at contact (0 forbids contact) [J]
    safety.E_safe_J: 0.01
    # k: slope of E_limit(d), the equivalent braking force [N]
    safety.k_N: 0.44
    # d_safe: inner edge of the working zone [m]
    safety.d_safe_m: 0.8
    # d_max: no constraint beyond this distance [m]
    safety.d_max_m: 1.5
    # allow safety.enabled to be switched off while running (off: such a request is refused) [-] (read-only)
    safety.allow_runtime_disable: false
    # whole_arm: every moving link's collision geometry against every obstacle part, at the closest points; points: the safety.frames control points only (the paper) [-] (read-only)
    safety.coverage: "whole_arm"
    # whole_arm: the links checked (empty: every moving link with collision geometry; ["lwr_ee"]: the gripper tip only) [-] (read-only)
    safety.links: []
    # whole_arm: energy rows per tick; the (link, part) pairs within d_max with the least margin E_limit − S get them, a pair left without one makes the tick relaxed [-] (read-only)
    safety.max_pairs: 16
    # a person's segment uses its body region's E_safe (config/body_regions presets); false: safety.E_safe_J for every part [-]
    safety.region_limits: true
    # points mode: robot frames whose control points are checked against every obstacle; both modes: the points whose ½vᵀΛv the conservative mode bounds [-] (read-only)
    safety.frames: ["lwr_link_4", "lwr_link_6", "lwr_ee"]
    # control point of each safety frame, in that frame (3 per frame) [m] (read-only)
    safety.control_points_m: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # obstacle names [-] (read-only)
    obstacles.names: ["obstacle"]
    # geometry_msgs/PointStamped topic of each obstacle [-] (read-only)
    obstacles.topics: ["obstacle"]
    # sphere radius of each obstacle [m]
    obstacles.radii_m: [0.1]
    # m_H of each obstacle in the reduced mass μ = (1/m_eq + 1/m_H)⁻¹ (whole_arm); 0: rigid, m_H = ∞, μ = m_eq (the paper's indicator); empty: every obstacle rigid [kg]
    obstacles.effective_mass_kg: []
    # whole arm: the quasi-static force each obstacle may take (its force row near contact, contact.distance_m); 0 or empty: no row (rigid, or not a person) [N]
    obstacles.max_force_N: []
    # where each obstacle is before its first message (3 per obstacle; empty: unknown) [m] (read-only)
    obstacles.initial_positions_m: []
    # extrapolation horizon: an obstacle that can move (max_speed_m_s > 0) and is older than this is stale, held where last seen, and the controller bounds ½vᵀΛv ≤ E_safe at every safety point until fresh data [s]
    obstacles.timeout_s: 0.5
    # speed bound of each obstacle (0: known static); a jump beyond it is a re-acquisition. Default: the hand/arm approach speed of ISO 13855 (K = 2000 mm/s) [m/s]
    obstacles.max_speed_m_s: [2.0]
    # acceleration bound of each obstacle (0: constant velocity); the velocity filter's slew limit and the rows' margins come from it [m/s^2]
    obstacles.max_acceleration_m_s2: [10.0]
    # an obstacle stamp farther than this from the controller's clock (the newest joint_states stamp) is rejected: a tracker on the wall clock while the system runs on sim time [s]
    obstacles.max_stamp_offset_s: 1.0
    # after a re-acquisition (a jump beyond the speed bound, a source restart), ticks stay non-solved until this many consistent samples [-]
    obstacles.confirm_samples: 2
    # name of the person (pair names are link/segment) [-] (read-only)
    human.name: "person"
    # geometry_msgs/PoseArray topic of the keypoints (NaN: that keypoint is occluded) [-] (read-only)
    human.topic: "human/keypoints"
    # keypoints per message (0: no person) [-] (read-only)
    human.keypoint_count: 0
    # segments as pairs of keypoint indices (2 per segment) [-] (read-only)
    human.skeleton: []
    # name of each segment [-] (read-only)
    human.segment_names: []
    # capsule radius of each segment [m]
    human.segment_radii_m: []
    # ISO/TS 15066 body region of each segment (m_H, E_safe): skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arm_elbow, lower_arm_wrist, hand_fingers, thigh_knee, lower_leg [-]
    human.segment_regions: []
    # speed bound of every keypoint (ISO 13855 hand/arm approach speed) [m/s]
    human.max_speed_m_s: 2.0
    # acceleration bound of every keypoint [m/s^2]
    human.max_acceleration_m_s2: 10.0
    # where the keypoints are before the first message (3 per keypoint; empty: unknown) [m] (read-only)
    human.initial_keypoints_m: []
    # brake law τ = b(q, q̇) − K M(q) q̇ (q̈ = −K q̇, stable for K·δt < 2): the QP fallback and the sim watchdog [1/s]
    brake.gain_1_s: 10.0
    # pick-and-place waypoints in the base frame (3 per waypoint) [m]
    trajectory.waypoints_m: [0.5, -0.4, 0.45, 0.5, -0.4, 0.25, 0.5, 0.4, 0.25, 0.5, 0.4, 0.45]
    # roll-pitch-yaw of each waypoint (3 per waypoint, or 3 for all) [rad]
    trajectory.orientations_rpy_rad: [3.141592653589793, 0.0, 3.141592653589793]
    # duration of each quintic leg [s]
    trajectory.segment_duration_s: 1.45
    # hold time at each waypoint [s]
    trajectory.dwell_s: 1.5
    # cycle through the waypoints; false: stop at the last [-]
    trajectory.repeat: true
    # deceleration assumed available to brake before a position limit: the QP's joint rows, and the robot side's check of a held command (a late answer is held only while it keeps the joints within those one-step bounds) [rad/s^2]
    limits.braking_acceleration_rad_s2: [10.0, 10.0, 15.0, 15.0, 30.0, 30.0, 30.0]
    # QP backend, for the full problem and the task stage of a relaxed tick (its slack stages always use DAQP): daqp (dual active set, exact; the default: faster and exact on make bench) or osqp (ADMM, set up once, warm-started, fixed pattern, polished; a QP it does not solve (infeasible, inaccurate, out of iterations) or solves unpolished is re-solved by DAQP before any row is relaxed) [-]
    solver.backend: "daqp"
    # the tick's arithmetic stages (joint bounds, QP data check, assembly and whitening, verification; with DAQP, the whole QP pass), its model stage (M, b, placements, Jacobians, J̇q̇), and its pairs (points mode: geometry, m_eq, E_limit; whole arm: coal's distances, witnesses and g = J_Cᵀ n): compiled (C++: src/tick_kernels.cpp with Eigen, src/arm_model.cpp with Pinocchio's and coal's C++, built with the package) or python (qp.py, and Pinocchio's Python bindings: the reference they are tested equal to) [-]
    solver.kernels: "compiled"
    # OSQP absolute tolerance [-]
    solver.eps_abs: 1.0e-07
    # OSQP relative tolerance [-]
    solver.eps_rel: 1.0e-07
    # OSQP iteration cap per solve [-]
    solver.max_iter: 20000
    # OSQP solution polishing [-]
    solver.polish: true
    # cap on linearisation passes (unsigned indicator) [-]
    solver.max_linearisations: 20
    # accepted energy excess of a linearised pass [J]
    solver.linearisation_tolerance_J: 1.0e-07
    # watch the momentum observer's residual and react to a contact [-]
    contact.enabled: true
    # K_O: the residual r follows τ_ext as a first-order filter of this bandwidth (K_O·δt < 2) [1/s]
    contact.observer_gain_1_s: 100.0
    # per joint: |r_i| above this is a contact (tuned against sim mismatch: README, Contact) [N.m]
    contact.threshold_N_m: [4.0, 14.0, 4.0, 7.0, 1.0, 1.0, 0.5]
    # hysteresis: the contact is gone once every |r_i| < this × its threshold [-]
    contact.release_ratio: 0.6
    # the task stays paused (the reaction held) until the contact has been gone this long, then resumes without a jump [s]
    contact.release_s: 1.0
    # within the tick of detection: comply (gravity and Coriolis compensation, damping, a torque reflex along r: the arm yields), retract (back off along the path the arm came by, contact.retract_m of it), stop (the brake law) or report (detect and report only) [-]
    contact.reaction: "retract"
    # comply: τ = b − K M q̇ + k_R r, K this gain [1/s]
    contact.comply_damping_1_s: 5.0
    # comply: k_R, the torque reflex along the residual (0: gravity compensation and damping only) [-]
    contact.reflex_gain: 0.5
    # retract: arc length of the tip's recent path backed off along [m]
    contact.retract_m: 0.05
    # retract: speed bound of the back-off [m/s]
    contact.retract_speed_m_s: 0.1
    # a contact is remembered this long: where the tip was at its onset (0: forgotten at once) [s]
    contact.memory_s: 30.0
    # within this distance of a remembered contact's tip position the task slows to contact.approach_speed_m_s (task.pause_when_blocked's time scaling) [m]
    contact.memory_radius_m: 0.1
    # the reference's speed near a remembered contact: a hand still there is touched again softly (at 75 N/mm, about v·√(K·m_eq) ≈ 15 N at 0.03 m/s) and detected at once [m/s]
    contact.approach_speed_m_s: 0.03
    # whole arm: a perceived (link, part) pair this close gets a quasi-static force row, m_eq·nᵀ(J q̈) ≤ F_qs of the part (its body region's, or obstacles.max_force_N) [m]
    contact.distance_m: 0.01
    # whole arm: force rows per tick (the pairs nearest contact) [-] (read-only)
    contact.max_force_rows: 4
    # what runs the node's callbacks: single_threaded (rclpy's SingleThreadedExecutor: every ready topic served in turn; the default) or events (rclpy.experimental.EventsExecutor: dispatched from C++ in arrival order, faster on make bench, but a flood on any topic queues ahead of joint_states) [-] (read-only)
    ros.executor: "single_threaded"

sim_node:
  ros__parameters:
    # URDF file; empty: the package's urdf/kuka_lwr4.urdf [-] (read-only)
    robot_description_path: ""
    # controlled joints, in command order [-] (read-only)
    joint_names: ["lwr_joint_1", "lwr_joint_2", "lwr_joint_3", "lwr_joint_4", "lwr_joint_5", "lwr_joint_6", "lwr_joint_7"]
    # robot base frame; obstacle points must be in it [-] (read-only)
    base_frame: "lwr_base_link"
    # control period δt; also the one-step-ahead horizon [s] (read-only)
    control_period_s: 0.001
    # joint positions at start [rad] (read-only)
    initial_positions_rad: [-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0]
    # obstacle names [-] (read-only)
    obstacles.names: ["obstacle"]
    # geometry_msgs/PointStamped topic of each obstacle [-] (read-only)
    obstacles.topics: ["obstacle"]
    # sphere radius of each obstacle [m]
    obstacles.radii_m: [0.1]
    # where each obstacle is before its first message (3 per obstacle; empty: unknown) [m] (read-only)
    obstacles.initial_positions_m: []
    # name of the person (pair names are link/segment) [-] (read-only)
    human.name: "person"
    # geometry_msgs/PoseArray topic of the keypoints (NaN: that keypoint is occluded) [-] (read-only)
    human.topic: "human/keypoints"
    # keypoints per message (0: no person) [-] (read-only)
    human.keypoint_count: 0
    # segments as pairs of keypoint indices (2 per segment) [-] (read-only)
    human.skeleton: []
    # name of each segment [-] (read-only)
    human.segment_names: []
    # capsule radius of each segment [m]
    human.segment_radii_m: []
    # ISO/TS 15066 body region of each segment (m_H, E_safe): skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arm_elbow, lower_arm_wrist, hand_fingers, thigh_knee, lower_leg [-]
    human.segment_regions: []
    # where the keypoints are before the first message (3 per keypoint; empty: unknown) [m] (read-only)
    human.initial_keypoints_m: []
    # brake law τ = b(q, q̇) − K M(q) q̇ (q̈ = −K q̇, stable for K·δt < 2): the QP fallback and the sim watchdog [1/s]
    brake.gain_1_s: 10.0
    # deceleration assumed available to brake before a position limit: the QP's joint rows, and the robot side's check of a held command (a late answer is held only while it keeps the joints within those one-step bounds) [rad/s^2]
    limits.braking_acceleration_rad_s2: [10.0, 10.0, 15.0, 15.0, 30.0, 30.0, 30.0]
    # lockstep (deterministic handshake) or realtime (wall clock, zero-order hold) [-] (read-only)
    sim.mode: "lockstep"
    # open the PyBullet GUI [-] (read-only)
    sim.gui: false
    # wall-clock time without a fresh command before the brake engages [s]
    sim.command_timeout_s: 0.5
    # /clock publications per second of sim time, in lockstep and in real time (the helpers' and the nodes' sim time; each costs every use_sim_time node a wake-up; the controller's tick takes its time from the joint_states stamp) [Hz] (read-only)
    sim.clock_rate_hz: 100.0
    # real time: a command is applied for at most this many steps (a late controller leaves it held, while it keeps the joints within their one-step bounds and, in the robot's process, meets the energy rows of the state it is held at), then the brake until a fresh one [-]
    sim.max_hold_steps: 2
    # obstacle contact stiffness [N/m] (read-only)
    sim.contact_stiffness_N_m: 50000.0
    # obstacle contact damping [N.s/m] (read-only)
    sim.contact_damping_N_s_m: 100.0
    # publish contact forces (~/contact_forces, ~/link_contacts), each while it has a subscriber [-]
    sim.publish_contacts: true
    # the person's capsules are seen but do not collide [-] (read-only)
    sim.ghost_human: false
    # obstacles whose bodies are seen but do not collide (tell controller failures from a body shoving the arm) [-] (read-only)
    sim.ghost_obstacles: []
    # plant mismatch: an unmodelled point mass at lwr_ee (the controller's model does not know it) [kg] (read-only)
    sim.payload_kg: 0.0
    # plant mismatch: each moving link's mass and inertia times this (one per joint; empty: the model's) [-] (read-only)
    sim.link_mass_scale: []
    # plant mismatch: unmodelled viscous joint friction (one per joint; empty: none) [N.m.s/rad] (read-only)
    sim.viscous_friction_N_m_s_rad: []
    # plant mismatch: unmodelled Coulomb joint friction, smoothed over ±1e-3 rad/s (one per joint; empty: none) [N.m] (read-only)
    sim.coulomb_friction_N_m: []
    # bodies in the plant that nobody publishes (an unseen hand): kinematic spheres the arm can hit [-] (read-only)
    sim.unseen_names: []
    # centre of each unseen body (3 per body) [m] (read-only)
    sim.unseen_positions_m: []
    # radius of each unseen body [m] (read-only)
    sim.unseen_radii_m: []
    # ISO/TS 15066 body region of each unseen body (its F_qs judges the contact force): skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arm_elbow, lower_arm_wrist, hand_fingers, thigh_knee, lower_leg [-] (read-only)
    sim.unseen_regions: []
    # contact stiffness of the unseen bodies (default: ISO/TS 15066's hand, 75 N/mm) [N/m] (read-only)
    sim.unseen_stiffness_N_m: 75000.0
    # what runs the node's callbacks: single_threaded (rclpy's SingleThreadedExecutor: every ready topic served in turn; the default) or events (rclpy.experimental.EventsExecutor: dispatched from C++ in arrival order, faster on make bench, but a flood on any topic queues ahead of joint_states) [-] (read-only)
    ros.executor: "single_threaded"

obstacle_node:
  ros__parameters:
    # what runs the node's callbacks: single_threaded (rclpy's SingleThreadedExecutor: every ready topic served in turn; the default) or events (rclpy.experimental.EventsExecutor: dispatched from C++ in arrival order, faster on make bench, but a flood on any topic queues ahead of joint_states) [-] (read-only)
    ros.executor: "single_threaded"
    # PointStamped topic [-] (read-only)
    topic: "obstacle"
    # frame of the published point(s) [-]
    frame_id: "lwr_base_link"
    # publishing rate [Hz] (read-only)
    rate_hz: 100.0
    # static, oscillate (between start and end) or approach (start to end at speed) [-]
    motion: "static"
    # position (static) or start of the motion [m]
    start_m: [0.6, 1.15, 0.3]
    # end of the motion [m]
    end_m: [0.6, 0.6, 0.3]
    # speed along the line [m/s]
    speed_m_s: 0.1
    # hold at start this long before moving [s]
    start_delay_s: 0.0
    # approach: accelerate and brake at this rate (trapezoidal speed); 0: start and stop at once [m/s^2]
    acceleration_m_s2: 0.0

human_node:
  ros__parameters:
    # name of the person (pair names are link/segment) [-] (read-only)
    human.name: "person"
    # geometry_msgs/PoseArray topic of the keypoints (NaN: that keypoint is occluded) [-] (read-only)
    human.topic: "human/keypoints"
    # keypoints per message (0: no person) [-] (read-only)
    human.keypoint_count: 0
    # segments as pairs of keypoint indices (2 per segment) [-] (read-only)
    human.skeleton: []
    # name of each segment [-] (read-only)
    human.segment_names: []
    # capsule radius of each segment [m]
    human.segment_radii_m: []
    # ISO/TS 15066 body region of each segment (m_H, E_safe): skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arm_elbow, lower_arm_wrist, hand_fingers, thigh_knee, lower_leg [-]
    human.segment_regions: []
    # where the keypoints are before the first message (3 per keypoint; empty: unknown) [m] (read-only)
    human.initial_keypoints_m: []
    # what runs the node's callbacks: single_threaded (rclpy's SingleThreadedExecutor: every ready topic served in turn; the default) or events (rclpy.experimental.EventsExecutor: dispatched from C++ in arrival order, faster on make bench, but a flood on any topic queues ahead of joint_states) [-] (read-only)
    ros.executor: "single_threaded"
    # frame of the published point(s) [-]
    frame_id: "lwr_base_link"
    # keypoint publishing rate (a body-pose tracker's) [Hz] (read-only)
    keypoint_rate_hz: 30.0
    # pelvis (x, y) where the person starts [m]
    script.start_m: [0.2, 2.5]
    # pelvis (x, y) where they stop [m]
    script.stand_m: [0.2, 0.6]
    # walking speed (1 m/s² ramps) [m/s]
    script.walk_speed_m_s: 1.0
    # point the right hand reaches for [m]
    script.reach_target_m: [0.5, 0.1, 0.35]
    # time to raise (and to lower) the arm [s]
    script.reach_duration_s: 1.6
    # time the arm stays in the workspace [s]
    script.hold_s: 2.0
    # time before the person starts walking [s]
    script.start_delay_s: 1.0

control_node:
  ros__parameters:
    # URDF file; empty: the package's urdf/kuka_lwr4.urdf [-] (read-only)
    robot_description_path: ""
    # controlled joints, in command order [-] (read-only)
    joint_names: ["lwr_joint_1", "lwr_joint_2", "lwr_joint_3", "lwr_joint_4", "lwr_joint_5", "lwr_joint_6", "lwr_joint_7"]
    # robot base frame; obstacle points must be in it [-] (read-only)
    base_frame: "lwr_base_link"
    # frame tracked by the Cartesian task [-] (read-only)
    control_frame: "lwr_ee"
    # control period δt; also the one-step-ahead horizon [s] (read-only)
    control_period_s: 0.001
    # joint positions at start [rad] (read-only)
    initial_positions_rad: [-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0]
    # Cartesian PD stiffness, position [1/s^2]
    task.kp_position: 400.0
    # Cartesian PD damping, position [1/s]
    task.kd_position: 40.0
    # Cartesian PD stiffness, orientation [1/s^2]
    task.kp_orientation: 400.0
    # Cartesian PD damping, orientation [1/s]
    task.kd_orientation: 40.0
    # PD position error saturation (bounds the commanded acceleration and the push when blocked) [m]
    task.max_position_error_m: 0.05
    # bound on the force the PD asks of a blocked arm: both errors scale down so that the linear part of Λ·(kp e_p, kp_o e_o) at the task point stays under it, so that a stiff task held against an unseen body presses with at most this (0: off; e.g. ISO/TS 15066's quasi-static 140 N for the hand) [N]
    task.max_push_N: 0.0
    # PD orientation error saturation [rad]
    task.max_orientation_error_rad: 0.5
    # controller_node over DDS: label each command with whether a real-time sim_node may hold it one step more (the energy and force rows of the state it leads to, predicted on the model: SafetyController.meets_energy_rows); the sim holds it no longer. One more rows evaluation per tick; bringup turns it off for a lockstep sim, which never holds. control_node checks its holds itself [-]
    command.hold_check: true
    # hold the reference while the PD error is saturated (the arm held back by the energy rows or a contact): the task waits for the arm instead of running away from it [-]
    task.pause_when_blocked: true
    # taking over an arm already under torque (non-zero joint_states effort at the first tick): ramp from the applied torque over this time (0: off) [s]
    task.takeover_s: 0.5
    # Q_t diagonal on the linear acceleration error [s^4/m^2]
    task.weight_position: 1.0
    # Q_t diagonal on the angular acceleration error [s^4/rad^2]
    task.weight_orientation: 1.0
    # ε of eq. 16, weight of ‖τ‖²_Qr [-]
    regularization.epsilon: 1.0e-06
    # Q_r diagonal [1/(N.m)^2]
    regularization.torque_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    # weight of the joint damping task q̈ = −K_d q̇ (keeps null-space velocity from building up) [s^4/rad^2]
    joint_damping.weight: 0.0001
    # K_d of the joint damping task [1/s]
    joint_damping.gain: 10.0
    # K_p: the damping task becomes q̈ = K_p (q_home − q) − K_d q̇, a posture in the task's null space (keeps the arm off joint limits and singular stretches after it was held back or pushed; 0: the paper's pure damping) [1/s^2]
    joint_damping.posture_gain_1_s2: 10.0
    # q_home (one per joint; empty: the configuration at the first tick) [rad]
    joint_damping.posture_rad: []
    # apply the kinetic-energy constraint (15) [-]
    safety.enabled: true
    # signed (eq. 8, exact linear form) or unsigned (eq. 3, sequential linearisation) [-]
    safety.indicator: "signed"
    # E_safe: energy allowed at contact (0 forbids contact) [J]
    safety.E_safe_J: 0.01
    # k: slope of E_limit(d), the equivalent braking force [N]
    safety.k_N: 0.44
    # d_safe: inner edge of the working zone [m]
    safety.d_safe_m: 0.8
    # d_max: no constraint beyond this distance [m]
    safety.d_max_m: 1.5
    # allow safety.enabled to be switched off while running (off: such a request is refused) [-] (read-only)
    safety.allow_runtime_disable: false
    # whole_arm: every moving link's collision geometry against every obstacle part, at the closest points; points: the safety.frames control points only (the paper) [-] (read-only)
    safety.coverage: "whole_arm"
    # whole_arm: the links checked (empty: every moving link with collision geometry; ["lwr_ee"]: the gripper tip only) [-] (read-only)
    safety.links: []
    # whole_arm: energy rows per tick; the (link, part) pairs within d_max with the least margin E_limit − S get them, a pair left without one makes the tick relaxed [-] (read-only)
    safety.max_pairs: 16
    # a person's segment uses its body region's E_safe (config/body_regions presets); false: safety.E_safe_J for every part [-]
    safety.region_limits: true
    # points mode: robot frames whose control points are checked against every obstacle; both modes: the points whose ½vᵀΛv the conservative mode bounds [-] (read-only)
    safety.frames: ["lwr_link_4", "lwr_link_6", "lwr_ee"]
    # control point of each safety frame, in that frame (3 per frame) [m] (read-only)
    safety.control_points_m: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # obstacle names [-] (read-only)
    obstacles.names: ["obstacle"]
    # geometry_msgs/PointStamped topic of each obstacle [-] (read-only)
    obstacles.topics: ["obstacle"]
    # sphere radius of each obstacle [m]
    obstacles.radii_m: [0.1]
    # m_H of each obstacle in the reduced mass μ = (1/m_eq + 1/m_H)⁻¹ (whole_arm); 0: rigid, m_H = ∞, μ = m_eq (the paper's indicator); empty: every obstacle rigid [kg]
    obstacles.effective_mass_kg: []
    # whole arm: the quasi-static force each obstacle may take (its force row near contact, contact.distance_m); 0 or empty: no row (rigid, or not a person) [N]
    obstacles.max_force_N: []
    # where each obstacle is before its first message (3 per obstacle; empty: unknown) [m] (read-only)
    obstacles.initial_positions_m: []
    # extrapolation horizon: an obstacle that can move (max_speed_m_s > 0) and is older than this is stale, held where last seen, and the controller bounds ½vᵀΛv ≤ E_safe at every safety point until fresh data [s]
    obstacles.timeout_s: 0.5
    # speed bound of each obstacle (0: known static); a jump beyond it is a re-acquisition. Default: the hand/arm approach speed of ISO 13855 (K = 2000 mm/s) [m/s]
    obstacles.max_speed_m_s: [2.0]
    # acceleration bound of each obstacle (0: constant velocity); the velocity filter's slew limit and the rows' margins come from it [m/s^2]
    obstacles.max_acceleration_m_s2: [10.0]
    # an obstacle stamp farther than this from the controller's clock (the newest joint_states stamp) is rejected: a tracker on the wall clock while the system runs on sim time [s]
    obstacles.max_stamp_offset_s: 1.0
    # after a re-acquisition (a jump beyond the speed bound, a source restart), ticks stay non-solved until this many consistent samples [-]
    obstacles.confirm_samples: 2
    # name of the person (pair names are link/segment) [-] (read-only)
    human.name: "person"
    # geometry_msgs/PoseArray topic of the keypoints (NaN: that keypoint is occluded) [-] (read-only)
    human.topic: "human/keypoints"
    # keypoints per message (0: no person) [-] (read-only)
    human.keypoint_count: 0
    # segments as pairs of keypoint indices (2 per segment) [-] (read-only)
    human.skeleton: []
    # name of each segment [-] (read-only)
    human.segment_names: []
    # capsule radius of each segment [m]
    human.segment_radii_m: []
    # ISO/TS 15066 body region of each segment (m_H, E_safe): skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arm_elbow, lower_arm_wrist, hand_fingers, thigh_knee, lower_leg [-]
    human.segment_regions: []
    # speed bound of every keypoint (ISO 13855 hand/arm approach speed) [m/s]
    human.max_speed_m_s: 2.0
    # acceleration bound of every keypoint [m/s^2]
    human.max_acceleration_m_s2: 10.0
    # where the keypoints are before the first message (3 per keypoint; empty: unknown) [m] (read-only)
    human.initial_keypoints_m: []
    # brake law τ = b(q, q̇) − K M(q) q̇ (q̈ = −K q̇, stable for K·δt < 2): the QP fallback and the sim watchdog [1/s]
    brake.gain_1_s: 10.0
    # pick-and-place waypoints in the base frame (3 per waypoint) [m]
    trajectory.waypoints_m: [0.5, -0.4, 0.45, 0.5, -0.4, 0.25, 0.5, 0.4, 0.25, 0.5, 0.4, 0.45]
    # roll-pitch-yaw of each waypoint (3 per waypoint, or 3 for all) [rad]
    trajectory.orientations_rpy_rad: [3.141592653589793, 0.0, 3.141592653589793]
    # duration of each quintic leg [s]
    trajectory.segment_duration_s: 1.45
    # hold time at each waypoint [s]
    trajectory.dwell_s: 1.5
    # cycle through the waypoints; false: stop at the last [-]
    trajectory.repeat: true
    # deceleration assumed available to brake before a position limit: the QP's joint rows, and the robot side's check of a held command (a late answer is held only while it keeps the joints within those one-step bounds) [rad/s^2]
    limits.braking_acceleration_rad_s2: [10.0, 10.0, 15.0, 15.0, 30.0, 30.0, 30.0]
    # QP backend, for the full problem and the task stage of a relaxed tick (its slack stages always use DAQP): daqp (dual active set, exact; the default: faster and exact on make bench) or osqp (ADMM, set up once, warm-started, fixed pattern, polished; a QP it does not solve (infeasible, inaccurate, out of iterations) or solves unpolished is re-solved by DAQP before any row is relaxed) [-]
    solver.backend: "daqp"
    # the tick's arithmetic stages (joint bounds, QP data check, assembly and whitening, verification; with DAQP, the whole QP pass), its model stage (M, b, placements, Jacobians, J̇q̇), and its pairs (points mode: geometry, m_eq, E_limit; whole arm: coal's distances, witnesses and g = J_Cᵀ n): compiled (C++: src/tick_kernels.cpp with Eigen, src/arm_model.cpp with Pinocchio's and coal's C++, built with the package) or python (qp.py, and Pinocchio's Python bindings: the reference they are tested equal to) [-]
    solver.kernels: "compiled"
    # OSQP absolute tolerance [-]
    solver.eps_abs: 1.0e-07
    # OSQP relative tolerance [-]
    solver.eps_rel: 1.0e-07
    # OSQP iteration cap per solve [-]
    solver.max_iter: 20000
    # OSQP solution polishing [-]
    solver.polish: true
    # cap on linearisation passes (unsigned indicator) [-]
    solver.max_linearisations: 20
    # accepted energy excess of a linearised pass [J]
    solver.linearisation_tolerance_J: 1.0e-07
    # open the PyBullet GUI [-] (read-only)
    sim.gui: false
    # real time: a command is applied for at most this many steps (a late controller leaves it held, while it keeps the joints within their one-step bounds and, in the robot's process, meets the energy rows of the state it is held at), then the brake until a fresh one [-]
    sim.max_hold_steps: 2
    # obstacle contact stiffness [N/m] (read-only)
    sim.contact_stiffness_N_m: 50000.0
    # obstacle contact damping [N.s/m] (read-only)
    sim.contact_damping_N_s_m: 100.0
    # publish contact forces (~/contact_forces, ~/link_contacts), each while it has a subscriber [-]
    sim.publish_contacts: true
    # the person's capsules are seen but do not collide [-] (read-only)
    sim.ghost_human: false
    # obstacles whose bodies are seen but do not collide (tell controller failures from a body shoving the arm) [-] (read-only)
    sim.ghost_obstacles: []
    # plant mismatch: an unmodelled point mass at lwr_ee (the controller's model does not know it) [kg] (read-only)
    sim.payload_kg: 0.0
    # plant mismatch: each moving link's mass and inertia times this (one per joint; empty: the model's) [-] (read-only)
    sim.link_mass_scale: []
    # plant mismatch: unmodelled viscous joint friction (one per joint; empty: none) [N.m.s/rad] (read-only)
    sim.viscous_friction_N_m_s_rad: []
    # plant mismatch: unmodelled Coulomb joint friction, smoothed over ±1e-3 rad/s (one per joint; empty: none) [N.m] (read-only)
    sim.coulomb_friction_N_m: []
    # bodies in the plant that nobody publishes (an unseen hand): kinematic spheres the arm can hit [-] (read-only)
    sim.unseen_names: []
    # centre of each unseen body (3 per body) [m] (read-only)
    sim.unseen_positions_m: []
    # radius of each unseen body [m] (read-only)
    sim.unseen_radii_m: []
    # ISO/TS 15066 body region of each unseen body (its F_qs judges the contact force): skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arm_elbow, lower_arm_wrist, hand_fingers, thigh_knee, lower_leg [-] (read-only)
    sim.unseen_regions: []
    # contact stiffness of the unseen bodies (default: ISO/TS 15066's hand, 75 N/mm) [N/m] (read-only)
    sim.unseen_stiffness_N_m: 75000.0
    # watch the momentum observer's residual and react to a contact [-]
    contact.enabled: true
    # K_O: the residual r follows τ_ext as a first-order filter of this bandwidth (K_O·δt < 2) [1/s]
    contact.observer_gain_1_s: 100.0
    # per joint: |r_i| above this is a contact (tuned against sim mismatch: README, Contact) [N.m]
    contact.threshold_N_m: [4.0, 14.0, 4.0, 7.0, 1.0, 1.0, 0.5]
    # hysteresis: the contact is gone once every |r_i| < this × its threshold [-]
    contact.release_ratio: 0.6
    # the task stays paused (the reaction held) until the contact has been gone this long, then resumes without a jump [s]
    contact.release_s: 1.0
    # within the tick of detection: comply (gravity and Coriolis compensation, damping, a torque reflex along r: the arm yields), retract (back off along the path the arm came by, contact.retract_m of it), stop (the brake law) or report (detect and report only) [-]
    contact.reaction: "retract"
    # comply: τ = b − K M q̇ + k_R r, K this gain [1/s]
    contact.comply_damping_1_s: 5.0
    # comply: k_R, the torque reflex along the residual (0: gravity compensation and damping only) [-]
    contact.reflex_gain: 0.5
    # retract: arc length of the tip's recent path backed off along [m]
    contact.retract_m: 0.05
    # retract: speed bound of the back-off [m/s]
    contact.retract_speed_m_s: 0.1
    # a contact is remembered this long: where the tip was at its onset (0: forgotten at once) [s]
    contact.memory_s: 30.0
    # within this distance of a remembered contact's tip position the task slows to contact.approach_speed_m_s (task.pause_when_blocked's time scaling) [m]
    contact.memory_radius_m: 0.1
    # the reference's speed near a remembered contact: a hand still there is touched again softly (at 75 N/mm, about v·√(K·m_eq) ≈ 15 N at 0.03 m/s) and detected at once [m/s]
    contact.approach_speed_m_s: 0.03
    # whole arm: a perceived (link, part) pair this close gets a quasi-static force row, m_eq·nᵀ(J q̈) ≤ F_qs of the part (its body region's, or obstacles.max_force_N) [m]
    contact.distance_m: 0.01
    # whole arm: force rows per tick (the pairs nearest contact) [-] (read-only)
    contact.max_force_rows: 4
    # what runs the node's callbacks: single_threaded (rclpy's SingleThreadedExecutor: every ready topic served in turn; the default) or events (rclpy.experimental.EventsExecutor: dispatched from C++ in arrival order, faster on make bench, but a flood on any topic queues ahead of joint_states) [-] (read-only)
    ros.executor: "events"
    # realtime (absolute deadlines on the monotonic clock; the robot steps every period, answered or not) or fast (no sleeping: as fast as the tick and the step allow, deterministic) [-] (read-only)
    loop.mode: "realtime"
    # stop after this much robot time and exit (0: run until Ctrl-C/SIGTERM) [s] (read-only)
    loop.duration_s: 0.0
    # joint_states, ~/energy, ~/solver and /clock go out at this rate from the loop's ring buffer (the newest period each time); the loop never waits on a publish [Hz] (read-only)
    loop.publish_rate_hz: 100.0
    # write every period's state, torque, kind and the tick's telemetry here (.npz) at exit, for judging the run in the plant (empty: none) [-] (read-only)
    loop.plant_log_path: ""
    # sys.setswitchinterval: how long another Python thread (a ROS callback) may hold the GIL before the loop gets it (Python's default 5e-3 s) [s] (read-only)
    loop.switch_interval_s: 0.0001
    # where the loop runs: process (a process of its own, spawned by control_node, with an interpreter to itself; inputs and periods cross two pipes) or thread (a thread beside the executor, sharing its GIL: each ROS callback stretches the update it runs beside) [-] (read-only)
    loop.host: "process"
    # sleep to this long before each period's deadline, then poll the clock to the deadline: the loop's CPU is awake when the period starts (0: sleep to the deadline). Costs this fraction of the period on one core; must be < control_period_s (a loop that never sleeps loses ~5 % of its periods to the kernel's SCHED_FIFO throttling) [s] (read-only)
    loop.wake_spin_s: 0.0004
    # freeze the objects built at start-up out of the collector and turn automatic collection off; the executor thread collects the young generation once a second instead of the loop at random [-] (read-only)
    loop.gc_freeze: true
    # SCHED_FIFO priority of the loop thread (ros2_control's name; 0: leave it SCHED_OTHER); refused by the OS: one warning, the loop runs on [-] (read-only)
    thread_priority: 50
    # CPUs the loop thread may run on (ros2_control's name; empty: any) [-] (read-only)
    cpu_affinity: []
    # mlockall(MCL_CURRENT | MCL_FUTURE) at start (ros2_control's name): no page fault in the loop; refused: one warning. Off by default: on this machine's VM the locked loop was at times woken tens of ms late (README, Performance (h)) [-] (read-only)
    lock_memory: false
    # /diagnostics WARN when this fraction of periods missed its deadline (held or braked) [-]
    diagnostics.missed_fraction_warn: 0.001
    # /diagnostics ERROR above this fraction of missed periods [-]
    diagnostics.missed_fraction_error: 0.01
    # /diagnostics WARN when the cycle time's p99 (read + update + write) exceeds this fraction of the period [-]
    diagnostics.cycle_time_warn_fraction: 0.8
    # /diagnostics ERROR when the cycle time's p99 exceeds this fraction of the period [-]
    diagnostics.cycle_time_error_fraction: 1.0
