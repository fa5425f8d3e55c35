"""One parameter schema for every node: declarations, validation, YAML and the README table."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .body_regions import REGION_NAMES

CONTROLLER, SIM, OBSTACLE, HUMAN = "controller_node", "sim_node", "obstacle_node", "human_node"
# the robot's process: the controller and the plant in one loop (ros/control_node.py). It takes
# every controller and sim parameter but the DDS handshake's, plus its own (nodes=CONTROL).
COMPOSED = "control_node"
NOT_COMPOSED = frozenset({"sim.mode", "sim.command_timeout_s", "sim.clock_rate_hz"})
# control_node's own defaults where they differ: its executor shares the GIL with the 1 kHz loop,
# and rclpy's SingleThreadedExecutor spends ~6x the Python time per event (make bench, (h))
COMPOSED_DEFAULTS = {"ros.executor": "events"}
LWR_JOINTS = [f"lwr_joint_{i}" for i in range(1, 8)]
STAMP_LABEL = "answers joint_states stamp_ns="   # a command's layout label: the state it answers
HOLD_LABEL = "holdable steps="   # its second dimension's (size 1): steps it may be held after its own


def answer_label(stamp) -> str:
    """The layout label of the command that answers the state stamped `stamp` (.sec, .nanosec)."""
    return f"{STAMP_LABEL}{stamp.sec * 10**9 + stamp.nanosec}"


def hold_label(steps: int) -> str:
    """The layout label that says for how many steps after its own a command may be held."""
    return f"{HOLD_LABEL}{int(steps)}"


def holdable_steps(layout_dims) -> int | None:
    """How many steps after its own a command may be held, from its layout labels (None: it
    does not say: a controller of your own)."""
    for d in layout_dims:
        if d.label.startswith(HOLD_LABEL):
            try:
                return max(int(d.label[len(HOLD_LABEL):]), 0)
            except ValueError:
                return 0      # unreadable: not held
    return None


def answered_stamp_ns(layout_dims) -> int | None:
    """The stamp [ns] of the state a command answers, from its layout labels (None: unlabelled)."""
    for d in layout_dims:
        if d.label.startswith(STAMP_LABEL):
            try:
                return int(d.label[len(STAMP_LABEL):])
            except ValueError:
                return None
    return None


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: str            # double | int | bool | string | double_array | int_array | string_array
    default: Any
    unit: str
    description: str
    nodes: tuple
    range: tuple | None = None    # (min, max) inclusive, per element for arrays
    choices: tuple | None = None
    read_only: bool = False
    length: int | None = None     # fixed array length
    multiple_of: int | None = None  # array length must be a multiple of this


def _p(name, type_, default, unit, description, nodes, **kw):
    return ParamSpec(name, type_, default, unit, description, tuple(nodes), **kw)


C, S, O, H, L = (CONTROLLER,), (SIM,), (OBSTACLE,), (HUMAN,), (COMPOSED,)
CS = (CONTROLLER, SIM)
CSH = (CONTROLLER, SIM, HUMAN)
BIG = 1e9

SCHEMA: list[ParamSpec] = [
    # structure (read-only)
    _p("robot_description_path", "string", "", "-", "URDF file; empty: the package's urdf/kuka_lwr4.urdf", CS, read_only=True),
    _p("joint_names", "string_array", LWR_JOINTS, "-", "controlled joints, in command order", CS, read_only=True),
    _p("base_frame", "string", "lwr_base_link", "-", "robot base frame; obstacle points must be in it", CS, read_only=True),
    _p("control_frame", "string", "lwr_ee", "-", "frame tracked by the Cartesian task", C, read_only=True),
    _p("control_period_s", "double", 0.001, "s", "control period δt; also the one-step-ahead horizon", CS, range=(1e-4, 0.01), read_only=True),
    _p("initial_positions_rad", "double_array", [-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0], "rad", "joint positions at start", S, length=7, range=(-3.2, 3.2), read_only=True),
    # task (eq. 11, 16)
    _p("task.kp_position", "double", 400.0, "1/s^2", "Cartesian PD stiffness, position", C, range=(0.0, 1e5)),
    _p("task.kd_position", "double", 40.0, "1/s", "Cartesian PD damping, position", C, range=(0.0, 1e4)),
    _p("task.kp_orientation", "double", 400.0, "1/s^2", "Cartesian PD stiffness, orientation", C, range=(0.0, 1e5)),
    _p("task.kd_orientation", "double", 40.0, "1/s", "Cartesian PD damping, orientation", C, range=(0.0, 1e4)),
    _p("task.max_position_error_m", "double", 0.05, "m", "PD position error saturation (bounds the commanded acceleration and the push when blocked)", C, range=(1e-4, 10.0)),
    _p("task.max_push_N", "double", 0.0, "N", "bound on the force the PD asks of a blocked arm: both errors scale down so that the linear part of Λ·(kp e_p, kp_o e_o) at the task point stays under it, so that a stiff task held against an unseen body presses with at most this (0: off; e.g. ISO/TS 15066's quasi-static 140 N for the hand)", C, range=(0.0, 1e4)),
    _p("task.max_orientation_error_rad", "double", 0.5, "rad", "PD orientation error saturation", C, range=(1e-4, 3.2)),
    _p("command.hold_check", "bool", True, "-", "controller_node over DDS: label each command with whether a real-time sim_node may hold it one step more (the energy and force rows of the state it leads to, predicted on the model: SafetyController.meets_energy_rows); the sim holds it no longer. One more rows evaluation per tick; bringup turns it off for a lockstep sim, which never holds. control_node checks its holds itself", C),
    _p("task.pause_when_blocked", "bool", True, "-", "hold the reference while the PD error is saturated (the arm held back by the energy rows or a contact): the task waits for the arm instead of running away from it", C),
    _p("task.takeover_s", "double", 0.5, "s", "taking over an arm already under torque (non-zero joint_states effort at the first tick): ramp from the applied torque over this time (0: off)", C, range=(0.0, 10.0)),
    _p("task.weight_position", "double", 1.0, "s^4/m^2", "Q_t diagonal on the linear acceleration error", C, range=(0.0, 1e6)),
    _p("task.weight_orientation", "double", 1.0, "s^4/rad^2", "Q_t diagonal on the angular acceleration error", C, range=(0.0, 1e6)),
    _p("regularization.epsilon", "double", 1e-6, "-", "ε of eq. 16, weight of ‖τ‖²_Qr", C, range=(0.0, 1.0)),
    _p("regularization.torque_weights", "double_array", [1.0] * 7, "1/(N.m)^2", "Q_r diagonal", C, length=7, range=(0.0, 1e6)),
    _p("joint_damping.weight", "double", 1e-4, "s^4/rad^2", "weight of the joint damping task q̈ = −K_d q̇ (keeps null-space velocity from building up)", C, range=(0.0, 1e3)),
    _p("joint_damping.gain", "double", 10.0, "1/s", "K_d of the joint damping task", C, range=(0.0, 1e3)),
    _p("joint_damping.posture_gain_1_s2", "double", 10.0, "1/s^2", "K_p: the damping task becomes q̈ = K_p (q_home − q) − K_d q̇, a posture in the task's null space (keeps the arm off joint limits and singular stretches after it was held back or pushed; 0: the paper's pure damping)", C, range=(0.0, 1e4)),
    _p("joint_damping.posture_rad", "double_array", [], "rad", "q_home (one per joint; empty: the configuration at the first tick)", C, range=(-7.0, 7.0)),
    # safety criterion (eqs. 4-9, 15)
    _p("safety.enabled", "bool", True, "-", "apply the kinetic-energy constraint (15)", C),
    _p("safety.indicator", "string", "signed", "-", "signed (eq. 8, exact linear form) or unsigned (eq. 3, sequential linearisation)", C, choices=("signed", "unsigned")),
    _p("safety.E_safe_J", "double", 0.01, "J", "E_safe: energy allowed at contact (0 forbids contact)", C, range=(0.0, 100.0)),
    _p("safety.k_N", "double", 0.44, "N", "k: slope of E_limit(d), the equivalent braking force", C, range=(1e-6, 1e4)),
    _p("safety.d_safe_m", "double", 0.8, "m", "d_safe: inner edge of the working zone", C, range=(0.0, 10.0)),
    _p("safety.d_max_m", "double", 1.5, "m", "d_max: no constraint beyond this distance", C, range=(0.0, 20.0)),
    _p("safety.allow_runtime_disable", "bool", False, "-", "allow safety.enabled to be switched off while running (off: such a request is refused)", C, read_only=True),
    _p("safety.coverage", "string", "whole_arm", "-", "whole_arm: every moving link's collision geometry against every obstacle part, at the closest points; points: the safety.frames control points only (the paper)", C, choices=("whole_arm", "points"), read_only=True),
    _p("safety.links", "string_array", [], "-", "whole_arm: the links checked (empty: every moving link with collision geometry; [\"lwr_ee\"]: the gripper tip only)", C, read_only=True),
    _p("safety.max_pairs", "int", 16, "-", "whole_arm: energy rows per tick; the (link, part) pairs within d_max with the least margin E_limit − S get them, a pair left without one makes the tick relaxed", C, range=(1, 1000), read_only=True),
    _p("safety.region_limits", "bool", True, "-", "a person's segment uses its body region's E_safe (config/body_regions presets); false: safety.E_safe_J for every part", C),
    _p("safety.frames", "string_array", ["lwr_link_4", "lwr_link_6", "lwr_ee"], "-", "points mode: robot frames whose control points are checked against every obstacle; both modes: the points whose ½vᵀΛv the conservative mode bounds", C, read_only=True),
    _p("safety.control_points_m", "double_array", [0.0] * 9, "m", "control point of each safety frame, in that frame (3 per frame)", C, multiple_of=3, range=(-2.0, 2.0), read_only=True),
    # obstacles
    _p("obstacles.names", "string_array", ["obstacle"], "-", "obstacle names", (CONTROLLER, SIM), read_only=True),
    _p("obstacles.topics", "string_array", ["obstacle"], "-", "geometry_msgs/PointStamped topic of each obstacle", (CONTROLLER, SIM), read_only=True),
    _p("obstacles.radii_m", "double_array", [0.1], "m", "sphere radius of each obstacle", (CONTROLLER, SIM), range=(0.0, 5.0)),
    _p("obstacles.effective_mass_kg", "double_array", [], "kg", "m_H of each obstacle in the reduced mass μ = (1/m_eq + 1/m_H)⁻¹ (whole_arm); 0: rigid, m_H = ∞, μ = m_eq (the paper's indicator); empty: every obstacle rigid", C, range=(0.0, 1e6)),
    _p("obstacles.max_force_N", "double_array", [], "N", "whole arm: the quasi-static force each obstacle may take (its force row near contact, contact.distance_m); 0 or empty: no row (rigid, or not a person)", C, range=(0.0, 1e5)),
    _p("obstacles.initial_positions_m", "double_array", [], "m", "where each obstacle is before its first message (3 per obstacle; empty: unknown)", (CONTROLLER, SIM), multiple_of=3, range=(-100.0, 100.0), read_only=True),
    _p("obstacles.timeout_s", "double", 0.5, "s", "extrapolation horizon: an obstacle that can move (max_speed_m_s > 0) and is older than this is stale, held where last seen, and the controller bounds ½vᵀΛv ≤ E_safe at every safety point until fresh data", C, range=(0.0, 1e6)),
    _p("obstacles.max_speed_m_s", "double_array", [2.0], "m/s", "speed bound of each obstacle (0: known static); a jump beyond it is a re-acquisition. Default: the hand/arm approach speed of ISO 13855 (K = 2000 mm/s)", C, range=(0.0, 100.0)),
    _p("obstacles.max_acceleration_m_s2", "double_array", [10.0], "m/s^2", "acceleration bound of each obstacle (0: constant velocity); the velocity filter's slew limit and the rows' margins come from it", C, range=(0.0, 1e4)),
    _p("obstacles.max_stamp_offset_s", "double", 1.0, "s", "an obstacle stamp farther than this from the controller's clock (the newest joint_states stamp) is rejected: a tracker on the wall clock while the system runs on sim time", C, range=(1e-3, 1e9)),
    _p("obstacles.confirm_samples", "int", 2, "-", "after a re-acquisition (a jump beyond the speed bound, a source restart), ticks stay non-solved until this many consistent samples", C, range=(0, 1000)),
    # a person: keypoints (geometry_msgs/PoseArray, positions only, base frame) joined by capsules
    _p("human.name", "string", "person", "-", "name of the person (pair names are link/segment)", CSH, read_only=True),
    _p("human.topic", "string", "human/keypoints", "-", "geometry_msgs/PoseArray topic of the keypoints (NaN: that keypoint is occluded)", CSH, read_only=True),
    _p("human.keypoint_count", "int", 0, "-", "keypoints per message (0: no person)", CSH, range=(0, 1000), read_only=True),
    _p("human.skeleton", "int_array", [], "-", "segments as pairs of keypoint indices (2 per segment)", CSH, multiple_of=2, range=(0, 999), read_only=True),
    _p("human.segment_names", "string_array", [], "-", "name of each segment", CSH, read_only=True),
    _p("human.segment_radii_m", "double_array", [], "m", "capsule radius of each segment", CSH, range=(0.0, 1.0)),
    _p("human.segment_regions", "string_array", [], "-", "ISO/TS 15066 body region of each segment (m_H, E_safe): " + ", ".join(REGION_NAMES), CSH),
    _p("human.max_speed_m_s", "double", 2.0, "m/s", "speed bound of every keypoint (ISO 13855 hand/arm approach speed)", C, range=(0.0, 100.0)),
    _p("human.max_acceleration_m_s2", "double", 10.0, "m/s^2", "acceleration bound of every keypoint", C, range=(0.0, 1e4)),
    _p("human.initial_keypoints_m", "double_array", [], "m", "where the keypoints are before the first message (3 per keypoint; empty: unknown)", CSH, multiple_of=3, range=(-100.0, 100.0), read_only=True),
    _p("brake.gain_1_s", "double", 10.0, "1/s", "brake law τ = b(q, q̇) − K M(q) q̇ (q̈ = −K q̇, stable for K·δt < 2): the QP fallback and the sim watchdog", CS, range=(0.0, 1000.0)),
    # trajectory
    _p("trajectory.waypoints_m", "double_array", [0.5, -0.4, 0.45, 0.5, -0.4, 0.25, 0.5, 0.4, 0.25, 0.5, 0.4, 0.45], "m", "pick-and-place waypoints in the base frame (3 per waypoint)", C, multiple_of=3, range=(-2.0, 2.0)),
    _p("trajectory.orientations_rpy_rad", "double_array", [3.141592653589793, 0.0, 3.141592653589793], "rad", "roll-pitch-yaw of each waypoint (3 per waypoint, or 3 for all)", C, multiple_of=3, range=(-7.0, 7.0)),
    _p("trajectory.segment_duration_s", "double", 1.45, "s", "duration of each quintic leg", C, range=(0.01, 1000.0)),
    _p("trajectory.dwell_s", "double", 1.5, "s", "hold time at each waypoint", C, range=(0.0, 1000.0)),
    _p("trajectory.repeat", "bool", True, "-", "cycle through the waypoints; false: stop at the last", C),
    # joint limits and solver
    _p("limits.braking_acceleration_rad_s2", "double_array", [10.0, 10.0, 15.0, 15.0, 30.0, 30.0, 30.0], "rad/s^2", "deceleration assumed available to brake before a position limit: the QP's joint rows, and the robot side's check of a held command (a late answer is held only while it keeps the joints within those one-step bounds)", CS, length=7, range=(0.01, 1e4)),
    _p("solver.backend", "string", "daqp", "-", "QP backend, for the full problem and the task stage of a relaxed tick (its slack stages always use DAQP): daqp (dual active set, exact; the default: faster and exact on make bench) or osqp (ADMM, set up once, warm-started, fixed pattern, polished; a QP it does not solve (infeasible, inaccurate, out of iterations) or solves unpolished is re-solved by DAQP before any row is relaxed)", C, choices=("osqp", "daqp")),
    _p("solver.kernels", "string", "compiled", "-", "the tick's arithmetic stages (joint bounds, QP data check, assembly and whitening, verification; with DAQP, the whole QP pass), its model stage (M, b, placements, Jacobians, J̇q̇), and its pairs (points mode: geometry, m_eq, E_limit; whole arm: coal's distances, witnesses and g = J_Cᵀ n): compiled (C++: src/tick_kernels.cpp with Eigen, src/arm_model.cpp with Pinocchio's and coal's C++, built with the package) or python (qp.py, and Pinocchio's Python bindings: the reference they are tested equal to)", C, choices=("compiled", "python")),
    _p("solver.eps_abs", "double", 1e-7, "-", "OSQP absolute tolerance", C, range=(1e-12, 1e-2)),
    _p("solver.eps_rel", "double", 1e-7, "-", "OSQP relative tolerance", C, range=(1e-12, 1e-2)),
    _p("solver.max_iter", "int", 20000, "-", "OSQP iteration cap per solve", C, range=(10, 1000000)),
    _p("solver.polish", "bool", True, "-", "OSQP solution polishing", C),
    _p("solver.max_linearisations", "int", 20, "-", "cap on linearisation passes (unsigned indicator)", C, range=(1, 1000)),
    _p("solver.linearisation_tolerance_J", "double", 1e-7, "J", "accepted energy excess of a linearised pass", C, range=(0.0, 1.0)),
    # plant
    _p("sim.mode", "string", "lockstep", "-", "lockstep (deterministic handshake) or realtime (wall clock, zero-order hold)", S, choices=("lockstep", "realtime"), read_only=True),
    _p("sim.gui", "bool", False, "-", "open the PyBullet GUI", S, read_only=True),
    _p("sim.command_timeout_s", "double", 0.5, "s", "wall-clock time without a fresh command before the brake engages", S, range=(0.001, 60.0)),
    _p("sim.clock_rate_hz", "double", 100.0, "Hz", "/clock publications per second of sim time, in lockstep and in real time (the helpers' and the nodes' sim time; each costs every use_sim_time node a wake-up; the controller's tick takes its time from the joint_states stamp)", S, range=(1.0, 10000.0), read_only=True),
    _p("sim.max_hold_steps", "int", 2, "-", "real time: a command is applied for at most this many steps (a late controller leaves it held, while it keeps the joints within their one-step bounds and, in the robot's process, meets the energy rows of the state it is held at), then the brake until a fresh one", S, range=(1, 1000)),
    _p("sim.contact_stiffness_N_m", "double", 5e4, "N/m", "obstacle contact stiffness", S, range=(1.0, 1e9), read_only=True),
    _p("sim.contact_damping_N_s_m", "double", 100.0, "N.s/m", "obstacle contact damping", S, range=(0.0, 1e7), read_only=True),
    _p("sim.publish_contacts", "bool", True, "-", "publish contact forces (~/contact_forces, ~/link_contacts), each while it has a subscriber", S),
    _p("sim.ghost_human", "bool", False, "-", "the person's capsules are seen but do not collide", S, read_only=True),
    _p("sim.ghost_obstacles", "string_array", [], "-", "obstacles whose bodies are seen but do not collide (tell controller failures from a body shoving the arm)", S, read_only=True),
    _p("sim.payload_kg", "double", 0.0, "kg", "plant mismatch: an unmodelled point mass at lwr_ee (the controller's model does not know it)", S, range=(0.0, 20.0), read_only=True),
    _p("sim.link_mass_scale", "double_array", [], "-", "plant mismatch: each moving link's mass and inertia times this (one per joint; empty: the model's)", S, range=(0.1, 10.0), read_only=True),
    _p("sim.viscous_friction_N_m_s_rad", "double_array", [], "N.m.s/rad", "plant mismatch: unmodelled viscous joint friction (one per joint; empty: none)", S, range=(0.0, 100.0), read_only=True),
    _p("sim.coulomb_friction_N_m", "double_array", [], "N.m", "plant mismatch: unmodelled Coulomb joint friction, smoothed over ±1e-3 rad/s (one per joint; empty: none)", S, range=(0.0, 100.0), read_only=True),
    _p("sim.unseen_names", "string_array", [], "-", "bodies in the plant that nobody publishes (an unseen hand): kinematic spheres the arm can hit", S, read_only=True),
    _p("sim.unseen_positions_m", "double_array", [], "m", "centre of each unseen body (3 per body)", S, multiple_of=3, range=(-100.0, 100.0), read_only=True),
    _p("sim.unseen_radii_m", "double_array", [], "m", "radius of each unseen body", S, range=(0.001, 1.0), read_only=True),
    _p("sim.unseen_regions", "string_array", [], "-", "ISO/TS 15066 body region of each unseen body (its F_qs judges the contact force): " + ", ".join(REGION_NAMES), S, read_only=True),
    _p("sim.unseen_stiffness_N_m", "double", 7.5e4, "N/m", "contact stiffness of the unseen bodies (default: ISO/TS 15066's hand, 75 N/mm)", S, range=(1.0, 1e9), read_only=True),
    # contact: detection from the joints alone (momentum observer), isolation, reaction
    _p("contact.enabled", "bool", True, "-", "watch the momentum observer's residual and react to a contact", C),
    _p("contact.observer_gain_1_s", "double", 100.0, "1/s", "K_O: the residual r follows τ_ext as a first-order filter of this bandwidth (K_O·δt < 2)", C, range=(0.1, 1e4)),
    _p("contact.threshold_N_m", "double_array", [4.0, 14.0, 4.0, 7.0, 1.0, 1.0, 0.5], "N.m", "per joint: |r_i| above this is a contact (tuned against sim mismatch: README, Contact)", C, length=7, range=(1e-3, 1e4)),
    _p("contact.release_ratio", "double", 0.6, "-", "hysteresis: the contact is gone once every |r_i| < this × its threshold", C, range=(0.0, 1.0)),
    _p("contact.release_s", "double", 1.0, "s", "the task stays paused (the reaction held) until the contact has been gone this long, then resumes without a jump", C, range=(0.0, 1e4)),
    _p("contact.reaction", "string", "retract", "-", "within the tick of detection: comply (gravity and Coriolis compensation, damping, a torque reflex along r: the arm yields), retract (back off along the path the arm came by, contact.retract_m of it), stop (the brake law) or report (detect and report only)", C, choices=("comply", "retract", "stop", "report")),
    _p("contact.comply_damping_1_s", "double", 5.0, "1/s", "comply: τ = b − K M q̇ + k_R r, K this gain", C, range=(0.0, 1000.0)),
    _p("contact.reflex_gain", "double", 0.5, "-", "comply: k_R, the torque reflex along the residual (0: gravity compensation and damping only)", C, range=(0.0, 0.95)),
    _p("contact.retract_m", "double", 0.05, "m", "retract: arc length of the tip's recent path backed off along", C, range=(0.0, 1.0)),
    _p("contact.retract_speed_m_s", "double", 0.1, "m/s", "retract: speed bound of the back-off", C, range=(0.001, 2.0)),
    _p("contact.memory_s", "double", 30.0, "s", "a contact is remembered this long: where the tip was at its onset (0: forgotten at once)", C, range=(0.0, 1e6)),
    _p("contact.memory_radius_m", "double", 0.1, "m", "within this distance of a remembered contact's tip position the task slows to contact.approach_speed_m_s (task.pause_when_blocked's time scaling)", C, range=(0.0, 10.0)),
    _p("contact.approach_speed_m_s", "double", 0.03, "m/s", "the reference's speed near a remembered contact: a hand still there is touched again softly (at 75 N/mm, about v·√(K·m_eq) ≈ 15 N at 0.03 m/s) and detected at once", C, range=(0.001, 10.0)),
    _p("contact.distance_m", "double", 0.01, "m", "whole arm: a perceived (link, part) pair this close gets a quasi-static force row, m_eq·nᵀ(J q̈) ≤ F_qs of the part (its body region's, or obstacles.max_force_N)", C, range=(0.0, 1.0)),
    _p("contact.max_force_rows", "int", 4, "-", "whole arm: force rows per tick (the pairs nearest contact)", C, range=(0, 100), read_only=True),
    # every node
    _p("ros.executor", "string", "single_threaded", "-", "what runs the node's callbacks: single_threaded (rclpy's SingleThreadedExecutor: every ready topic served in turn; the default) or events (rclpy.experimental.EventsExecutor: dispatched from C++ in arrival order, faster on make bench, but a flood on any topic queues ahead of joint_states)", (CONTROLLER, SIM, OBSTACLE, HUMAN), choices=("events", "single_threaded"), read_only=True),
    # the robot's process (control_node): the loop, its real-time settings (ros2_control's names), its outputs
    _p("loop.mode", "string", "realtime", "-", "realtime (absolute deadlines on the monotonic clock; the robot steps every period, answered or not) or fast (no sleeping: as fast as the tick and the step allow, deterministic)", L, choices=("realtime", "fast"), read_only=True),
    _p("loop.duration_s", "double", 0.0, "s", "stop after this much robot time and exit (0: run until Ctrl-C/SIGTERM)", L, range=(0.0, 1e7), read_only=True),
    _p("loop.publish_rate_hz", "double", 100.0, "Hz", "joint_states, ~/energy, ~/solver and /clock go out at this rate from the loop's ring buffer (the newest period each time); the loop never waits on a publish", L, range=(1.0, 1000.0), read_only=True),
    _p("loop.plant_log_path", "string", "", "-", "write every period's state, torque, kind and the tick's telemetry here (.npz) at exit, for judging the run in the plant (empty: none)", L, read_only=True),
    _p("loop.switch_interval_s", "double", 1e-4, "s", "sys.setswitchinterval: how long another Python thread (a ROS callback) may hold the GIL before the loop gets it (Python's default 5e-3 s)", L, range=(1e-6, 0.1), read_only=True),
    _p("loop.host", "string", "process", "-", "where the loop runs: process (a process of its own, spawned by control_node, with an interpreter to itself; inputs and periods cross two pipes) or thread (a thread beside the executor, sharing its GIL: each ROS callback stretches the update it runs beside)", L, choices=("process", "thread"), read_only=True),
    _p("loop.wake_spin_s", "double", 4e-4, "s", "sleep to this long before each period's deadline, then poll the clock to the deadline: the loop's CPU is awake when the period starts (0: sleep to the deadline). Costs this fraction of the period on one core; must be < control_period_s (a loop that never sleeps loses ~5 % of its periods to the kernel's SCHED_FIFO throttling)", L, range=(0.0, 0.01), read_only=True),
    _p("loop.gc_freeze", "bool", True, "-", "freeze the objects built at start-up out of the collector and turn automatic collection off; the executor thread collects the young generation once a second instead of the loop at random", L, read_only=True),
    _p("thread_priority", "int", 50, "-", "SCHED_FIFO priority of the loop thread (ros2_control's name; 0: leave it SCHED_OTHER); refused by the OS: one warning, the loop runs on", L, range=(0, 99), read_only=True),
    _p("cpu_affinity", "int_array", [], "-", "CPUs the loop thread may run on (ros2_control's name; empty: any)", L, range=(0, 1023), read_only=True),
    _p("lock_memory", "bool", False, "-", "mlockall(MCL_CURRENT | MCL_FUTURE) at start (ros2_control's name): no page fault in the loop; refused: one warning. Off by default: on this machine's VM the locked loop was at times woken tens of ms late (README, Performance (h))", L, read_only=True),
    _p("diagnostics.missed_fraction_warn", "double", 1e-3, "-", "/diagnostics WARN when this fraction of periods missed its deadline (held or braked)", L, range=(0.0, 1.0)),
    _p("diagnostics.missed_fraction_error", "double", 1e-2, "-", "/diagnostics ERROR above this fraction of missed periods", L, range=(0.0, 1.0)),
    _p("diagnostics.cycle_time_warn_fraction", "double", 0.8, "-", "/diagnostics WARN when the cycle time's p99 (read + update + write) exceeds this fraction of the period", L, range=(0.0, 100.0)),
    _p("diagnostics.cycle_time_error_fraction", "double", 1.0, "-", "/diagnostics ERROR when the cycle time's p99 exceeds this fraction of the period", L, range=(0.0, 100.0)),
    # obstacle node
    _p("topic", "string", "obstacle", "-", "PointStamped topic", O, read_only=True),
    _p("frame_id", "string", "lwr_base_link", "-", "frame of the published point(s)", (OBSTACLE, HUMAN)),
    _p("rate_hz", "double", 100.0, "Hz", "publishing rate", O, range=(0.1, 10000.0), read_only=True),
    _p("motion", "string", "static", "-", "static, oscillate (between start and end) or approach (start to end at speed)", O, choices=("static", "oscillate", "approach")),
    _p("start_m", "double_array", [0.6, 1.15, 0.3], "m", "position (static) or start of the motion", O, length=3, range=(-100.0, 100.0)),
    _p("end_m", "double_array", [0.6, 0.6, 0.3], "m", "end of the motion", O, length=3, range=(-100.0, 100.0)),
    _p("speed_m_s", "double", 0.1, "m/s", "speed along the line", O, range=(0.0, 10.0)),
    _p("start_delay_s", "double", 0.0, "s", "hold at start this long before moving", O, range=(0.0, 1e6)),
    # human node: a scripted person (walks in, reaches into the workspace, withdraws, walks out)
    _p("keypoint_rate_hz", "double", 30.0, "Hz", "keypoint publishing rate (a body-pose tracker's)", H, range=(0.1, 10000.0), read_only=True),
    _p("script.start_m", "double_array", [0.2, 2.5], "m", "pelvis (x, y) where the person starts", H, length=2, range=(-100.0, 100.0)),
    _p("script.stand_m", "double_array", [0.2, 0.6], "m", "pelvis (x, y) where they stop", H, length=2, range=(-100.0, 100.0)),
    _p("script.walk_speed_m_s", "double", 1.0, "m/s", "walking speed (1 m/s² ramps)", H, range=(0.01, 5.0)),
    _p("script.reach_target_m", "double_array", [0.5, 0.1, 0.35], "m", "point the right hand reaches for", H, length=3, range=(-100.0, 100.0)),
    _p("script.reach_duration_s", "double", 1.6, "s", "time to raise (and to lower) the arm", H, range=(0.05, 100.0)),
    _p("script.hold_s", "double", 2.0, "s", "time the arm stays in the workspace", H, range=(0.0, 1e4)),
    _p("script.start_delay_s", "double", 1.0, "s", "time before the person starts walking", H, range=(0.0, 1e6)),
    _p("acceleration_m_s2", "double", 0.0, "m/s^2", "approach: accelerate and brake at this rate (trapezoidal speed); 0: start and stop at once", O, range=(0.0, 1e4)),
]
BY_NAME = {p.name: p for p in SCHEMA}


def belongs(spec: ParamSpec, node: str) -> bool:
    """Is `spec` a parameter of `node`? control_node takes the controller's and the sim's too."""
    if node in spec.nodes:
        return True
    return node == COMPOSED and spec.name not in NOT_COMPOSED and (CONTROLLER in spec.nodes or SIM in spec.nodes)


def default(spec: ParamSpec, node: str):
    """The parameter's default for `node` (control_node overrides a few: COMPOSED_DEFAULTS)."""
    return COMPOSED_DEFAULTS.get(spec.name, spec.default) if node == COMPOSED else spec.default


def specs_for(node: str) -> list[ParamSpec]:
    return [p for p in SCHEMA if belongs(p, node)]


class ParameterError(ValueError):
    pass


def _check_value(spec: ParamSpec, value) -> Any:
    """Type/range/length check of one value; returns the normalised value or raises with a reason."""
    t = spec.type
    name = spec.name

    def num(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ParameterError(f"{name}: expected a number, got {v!r}")
        v = float(v) if t.startswith("double") else v
        if t in ("int", "int_array") and not isinstance(v, int):
            raise ParameterError(f"{name}: expected an integer, got {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise ParameterError(f"{name}: must be finite, got {v!r}")
        if spec.range and not (spec.range[0] <= v <= spec.range[1]):
            raise ParameterError(f"{name}: {v} [{spec.unit}] is outside the range "
                                 f"[{spec.range[0]}, {spec.range[1]}]")
        return v

    if t in ("double", "int"):
        return num(value)
    if t == "bool":
        if not isinstance(value, bool):
            raise ParameterError(f"{name}: expected true/false, got {value!r}")
        return value
    if t == "string":
        if not isinstance(value, str):
            raise ParameterError(f"{name}: expected a string, got {value!r}")
        if spec.choices and value not in spec.choices:
            raise ParameterError(f"{name}: '{value}' is not one of {list(spec.choices)}")
        return value
    if not isinstance(value, (list, tuple)):
        raise ParameterError(f"{name}: expected a list, got {value!r}")
    value = list(value)
    if spec.length is not None and len(value) != spec.length:
        raise ParameterError(f"{name}: needs {spec.length} elements, got {len(value)}")
    if spec.multiple_of and len(value) % spec.multiple_of:
        raise ParameterError(f"{name}: length {len(value)} is not a multiple of {spec.multiple_of}")
    if t in ("double_array", "int_array"):
        return [num(v) for v in value]
    if not all(isinstance(v, str) for v in value):
        raise ParameterError(f"{name}: expected a list of strings")
    return value


COMPILED_EXTENSIONS = ("_tick_kernels", "_arm_model")   # src/tick_kernels.cpp, src/arm_model.cpp


def compiled_kernels_built() -> str | None:
    """None if the tick's compiled parts were built with the package, else the first one missing."""
    import importlib.util  # noqa: PLC0415
    for name in COMPILED_EXTENSIONS:
        if importlib.util.find_spec(f"energy_safety_controller.{name}") is None:
            return f"energy_safety_controller.{name}"
    return None


def _cross_check(v: dict) -> None:
    """Rules that involve several parameters; `v` holds current values plus candidates."""
    def has(*names):
        return all(n in v for n in names)
    missing = compiled_kernels_built() if v.get("solver.kernels") == "compiled" else None
    if missing:
        raise ParameterError(f"solver.kernels is 'compiled' but the extension {missing} "
                             "is not built (make install, colcon build); set solver.kernels: python")
    if has("safety.d_safe_m", "safety.d_max_m") and not v["safety.d_safe_m"] < v["safety.d_max_m"]:
        raise ParameterError(f"safety.d_safe_m ({v['safety.d_safe_m']}) must be < safety.d_max_m "
                             f"({v['safety.d_max_m']})")
    if has("safety.k_N") and not v["safety.k_N"] > 0:
        raise ParameterError("safety.k_N must be > 0")
    if has("obstacles.names", "obstacles.topics", "obstacles.radii_m"):
        n = len(v["obstacles.names"])
        if len(v["obstacles.topics"]) != n or len(v["obstacles.radii_m"]) != n:
            raise ParameterError("obstacles.names, obstacles.topics and obstacles.radii_m need one "
                                 f"entry per obstacle ({n})")
        for key in ("obstacles.max_speed_m_s", "obstacles.max_acceleration_m_s2"):
            if key in v and len(v[key]) != n:
                raise ParameterError(f"{key} needs one entry per obstacle ({n}), got {len(v[key])}")
        if "sim.ghost_obstacles" in v and not set(v["sim.ghost_obstacles"]) <= set(v["obstacles.names"]):
            raise ParameterError(f"sim.ghost_obstacles {v['sim.ghost_obstacles']} names obstacles not in "
                                 f"obstacles.names {v['obstacles.names']}")
        if len(set(v["obstacles.names"])) != n:
            raise ParameterError("obstacles.names must be unique")
        init = v.get("obstacles.initial_positions_m", [])
        if init and len(init) != 3 * n:
            raise ParameterError(f"obstacles.initial_positions_m needs 3 values per obstacle ({3 * n}) "
                                 "or none")
    if has("obstacles.names", "obstacles.max_force_N") and v["obstacles.max_force_N"] and \
            len(v["obstacles.max_force_N"]) != len(v["obstacles.names"]):
        raise ParameterError(f"obstacles.max_force_N needs one entry per obstacle or none ({len(v['obstacles.names'])})")
    if has("obstacles.names", "obstacles.effective_mass_kg") and v["obstacles.effective_mass_kg"] and \
            len(v["obstacles.effective_mass_kg"]) != len(v["obstacles.names"]):
        raise ParameterError(f"obstacles.effective_mass_kg needs one entry per obstacle or none "
                             f"({len(v['obstacles.names'])}), got {len(v['obstacles.effective_mass_kg'])}")
    if has("human.keypoint_count", "human.skeleton", "human.segment_names", "human.segment_radii_m",
           "human.segment_regions"):
        nk, ns = v["human.keypoint_count"], len(v["human.skeleton"]) // 2
        for key in ("human.segment_names", "human.segment_radii_m", "human.segment_regions"):
            if len(v[key]) != ns:
                raise ParameterError(f"{key} needs one entry per segment of human.skeleton ({ns}), "
                                     f"got {len(v[key])}")
        bad = [i for i in v["human.skeleton"] if i >= nk]
        if bad:
            raise ParameterError(f"human.skeleton uses keypoint indices {sorted(set(bad))}, but "
                                 f"human.keypoint_count is {nk}")
        if any(a == b for a, b in zip(v["human.skeleton"][::2], v["human.skeleton"][1::2])):
            raise ParameterError("human.skeleton: a segment joins a keypoint to itself")
        bad = [r for r in v["human.segment_regions"] if r not in REGION_NAMES]
        if bad:
            raise ParameterError(f"human.segment_regions: {bad} not among {list(REGION_NAMES)}")
        if len(set(v["human.segment_names"])) != ns:
            raise ParameterError("human.segment_names must be unique")
        init = v.get("human.initial_keypoints_m", [])
        if init and len(init) != 3 * nk:
            raise ParameterError(f"human.initial_keypoints_m needs 3 values per keypoint ({3 * nk}) or none")
    if has("safety.frames", "safety.control_points_m"):
        if len(v["safety.control_points_m"]) != 3 * len(v["safety.frames"]):
            raise ParameterError("safety.control_points_m needs 3 values per entry of safety.frames")
    if has("trajectory.waypoints_m", "trajectory.orientations_rpy_rad"):
        nw = len(v["trajectory.waypoints_m"]) // 3
        no = len(v["trajectory.orientations_rpy_rad"]) // 3
        if nw < 1:
            raise ParameterError("trajectory.waypoints_m needs at least one waypoint")
        if no not in (1, nw):
            raise ParameterError(f"trajectory.orientations_rpy_rad needs 3 values or 3 per waypoint "
                                 f"({3 * nw}), got {3 * no}")
    if has("joint_names", "joint_damping.posture_rad") and v["joint_damping.posture_rad"] and \
            len(v["joint_damping.posture_rad"]) != len(v["joint_names"]):
        raise ParameterError("joint_damping.posture_rad needs one value per joint or none")
    if has("diagnostics.missed_fraction_warn", "diagnostics.missed_fraction_error") and \
            v["diagnostics.missed_fraction_warn"] > v["diagnostics.missed_fraction_error"]:
        raise ParameterError("diagnostics.missed_fraction_warn must be <= diagnostics.missed_fraction_error")
    if has("diagnostics.cycle_time_warn_fraction", "diagnostics.cycle_time_error_fraction") and \
            v["diagnostics.cycle_time_warn_fraction"] > v["diagnostics.cycle_time_error_fraction"]:
        raise ParameterError("diagnostics.cycle_time_warn_fraction must be <= diagnostics.cycle_time_error_fraction")
    if has("sim.unseen_names", "sim.unseen_positions_m", "sim.unseen_radii_m", "sim.unseen_regions"):
        n = len(v["sim.unseen_names"])
        if len(v["sim.unseen_positions_m"]) != 3 * n or len(v["sim.unseen_radii_m"]) != n or \
                len(v["sim.unseen_regions"]) != n:
            raise ParameterError(f"sim.unseen_positions_m (3 each), sim.unseen_radii_m and sim.unseen_regions "
                                 f"need one entry per unseen body ({n})")
        bad = [r for r in v["sim.unseen_regions"] if r not in REGION_NAMES]
        if bad:
            raise ParameterError(f"sim.unseen_regions: {bad} not among {list(REGION_NAMES)}")
    for key in ("sim.link_mass_scale", "sim.viscous_friction_N_m_s_rad", "sim.coulomb_friction_N_m"):
        if has("joint_names", key) and v[key] and len(v[key]) != len(v["joint_names"]):
            raise ParameterError(f"{key} needs one value per joint or none")
    if has("loop.wake_spin_s", "control_period_s") and not v["loop.wake_spin_s"] < v["control_period_s"]:
        raise ParameterError(f"loop.wake_spin_s ({v['loop.wake_spin_s']} s) must be < control_period_s "
                             f"({v['control_period_s']} s): a loop that polls the whole period never sleeps, "
                             "and the kernel's SCHED_FIFO throttling takes ~5 % of its periods")
    if has("contact.observer_gain_1_s", "control_period_s") and \
            not v["contact.observer_gain_1_s"] * v["control_period_s"] < 2.0:
        raise ParameterError(f"contact.observer_gain_1_s ({v['contact.observer_gain_1_s']}) times control_period_s "
                             f"must be < 2 (the discrete observer is unstable beyond)")
    if has("joint_names", "initial_positions_rad") and len(v["initial_positions_rad"]) != len(v["joint_names"]):
        raise ParameterError("initial_positions_rad needs one value per joint")


# Safety parameters and the direction in which a change loosens the constraint.
LOOSER = {"safety.E_safe_J": +1, "safety.k_N": +1, "safety.d_safe_m": -1, "safety.d_max_m": -1}


def safety_loosening(startup: "Config", cfg: "Config") -> list[str]:
    """The safety parameters that are looser now than at start-up, in words (empty: none)."""
    out = [] if cfg["safety.enabled"] or not startup["safety.enabled"] else ["safety.enabled: true → false"]
    for name, sign in LOOSER.items():
        if sign * (cfg[name] - startup[name]) > 0:
            out.append(f"{name}: {startup[name]:g} → {cfg[name]:g} [{BY_NAME[name].unit}]")
    return out


def runtime_change_refused(current: "Config", new: "Config") -> str | None:
    """Why a live change is refused beyond the schema's rules (None: allowed)."""
    for key, what in (("safety.enabled", "the energy constraint"), ("contact.enabled", "contact detection")):
        if current[key] and not new[key] and not new["safety.allow_runtime_disable"]:
            return (f"{key}: switching {what} off at run time is refused; start the "
                    "node with safety.allow_runtime_disable:=true to allow it")
    return None


class Config:
    """An immutable, validated snapshot of one node's parameters."""

    def __init__(self, node: str, values: dict | None = None):
        self.node = node
        base = {p.name: default(p, node) for p in specs_for(node)}
        for k, val in (values or {}).items():
            if k not in base:
                raise ParameterError(f"{k}: not a parameter of {node}")
            base[k] = _check_value(BY_NAME[k], val)
        _cross_check(base)
        self._v = base

    def __getitem__(self, name):
        return self._v[name]

    def as_dict(self) -> dict:
        return dict(self._v)

    def subset(self, node: str) -> "Config":
        """This snapshot's values for another node's parameters (control_node → controller, sim)."""
        return Config(node, {k: v for k, v in self._v.items() if belongs(BY_NAME[k], node)})

    def replace(self, updates: dict, allow_read_only: bool = False) -> "Config":
        """A new Config with `updates` applied; raises ParameterError with the reason."""
        for k in updates:
            spec = BY_NAME.get(k)
            if spec is None or not belongs(spec, self.node):
                raise ParameterError(f"{k}: not a parameter of {self.node}")
            if spec.read_only and not allow_read_only:
                raise ParameterError(f"{k}: read-only (structural); restart the node to change it")
        merged = dict(self._v)
        merged.update(updates)
        return Config(self.node, merged)


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _ints_to_floats(spec: ParamSpec, value):
    if spec.type == "double" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if spec.type == "double_array" and isinstance(value, list):
        return [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in value]
    return value


def load_yaml(paths, node: str, sections=None) -> dict:
    """Merge the `node: ros__parameters:` sections of YAML files (later files win).

    `sections` replaces the node name as the list of section keys read (in order)."""
    values = {}
    for path in paths:
        data = yaml.safe_load(Path(path).read_text()) or {}
        for key in ["/**"] + (sections or [node, f"/{node}"]):
            section = data.get(key, {})
            if section:
                values.update(flatten(section.get("ros__parameters", {})))
    for k in list(values):
        if k in BY_NAME:
            values[k] = _ints_to_floats(BY_NAME[k], values[k])
    return values


def config_from_yaml(paths, node: str, overrides: dict | None = None, sections=None) -> Config:
    values = {k: v for k, v in load_yaml(paths, node, sections).items()
              if k in BY_NAME and belongs(BY_NAME[k], node)}
    values.update(overrides or {})
    return Config(node, values)


def composed_yaml(paths) -> str:
    """A params file for control_node from files written for controller_node and sim_node: their
    sections merged (controller, then sim, then control_node's own; later wins), its parameters only."""
    values = load_yaml(paths, COMPOSED, sections=[CONTROLLER, f"/{CONTROLLER}", SIM, f"/{SIM}", COMPOSED, f"/{COMPOSED}"])
    keep = {k: v for k, v in values.items() if k in BY_NAME and belongs(BY_NAME[k], COMPOSED)}
    return yaml.safe_dump({COMPOSED: {"ros__parameters": keep}}, sort_keys=False)


def defaults_yaml() -> str:
    """config/defaults.yaml, generated from the schema (floats keep their decimal point)."""
    lines = ["# Generated from energy_safety_controller/params.py; every parameter with its default.", ""]
    for node in (CONTROLLER, SIM, OBSTACLE, HUMAN, COMPOSED):
        lines.append(f"{node}:")
        lines.append("  ros__parameters:")
        for p in specs_for(node):
            lines.append(f"    # {p.description} [{p.unit}]" + (" (read-only)" if p.read_only else ""))
            lines.append(f"    {p.name}: {_fmt(p, default(p, node))}")
        lines.append("")
    return "\n".join(lines)


def _float(x: float) -> str:
    """A float YAML 1.1 and rcl both read as a double: always with a decimal point."""
    s = repr(float(x))
    if "e" in s and "." not in s.split("e")[0]:
        m, e = s.split("e")
        s = f"{m}.0e{e}"
    return s


def _fmt(p: ParamSpec, value=None) -> str:
    v = p.default if value is None else value
    if p.type == "double":
        return _float(v)
    if p.type == "double_array":
        return "[" + ", ".join(_float(x) for x in v) + "]"
    if p.type == "bool":
        return "true" if v else "false"
    if p.type == "string":
        return f'"{v}"'
    if p.type == "string_array":
        return "[" + ", ".join(f'"{x}"' for x in v) + "]"
    if p.type == "int_array":
        return "[" + ", ".join(str(x) for x in v) + "]"
    return str(v)


def markdown_table() -> str:
    rows = ["| node | name | type | default | unit | range | read-only | description |",
            "|---|---|---|---|---|---|---|---|"]
    for p in SCHEMA:
        rng = (f"[{p.range[0]:g}, {p.range[1]:g}]" if p.range else
               (" / ".join(p.choices) if p.choices else ""))
        nodes = list(p.nodes) + ([COMPOSED] if COMPOSED not in p.nodes and belongs(p, COMPOSED) else [])
        rows.append(f"| {', '.join(n.replace('_node', '') for n in nodes)} | `{p.name}` | {p.type} | "
                    f"`{_fmt(p)}` | {p.unit} | {rng} | {'yes' if p.read_only else ''} | {p.description} |")
    return "\n".join(rows)


README_BEGIN = "<!-- parameters:begin (generated by `make docs` from energy_safety_controller/params.py) -->"
README_END = "<!-- parameters:end -->"


def write_docs(root: Path) -> None:
    """Regenerate config/defaults.yaml and the README parameter table from the schema."""
    (root / "config" / "defaults.yaml").write_text(defaults_yaml())
    readme = root / "README.md"
    text = readme.read_text()
    a, b = text.index(README_BEGIN), text.index(README_END)
    text = text[:a] + README_BEGIN + "\n\n" + markdown_table() + "\n\n" + text[b:]
    from .body_regions import markdown_table as regions_table  # noqa: PLC0415
    text = replace_block(text, "body_regions", regions_table())
    readme.write_text(text)


def replace_block(text: str, name: str, body: str) -> str:
    """Replace what lies between <!-- name:begin ... --> and <!-- name:end --> with `body`."""
    a = text.index(f"<!-- {name}:begin")
    a = text.index("-->", a) + 3
    b = text.index(f"<!-- {name}:end -->")
    return text[:a] + "\n\n" + body + "\n\n" + text[b:]


if __name__ == "__main__":
    import sys
    if "--write-docs" in sys.argv:
        write_docs(Path(__file__).resolve().parents[1])
    else:
        print(markdown_table())
