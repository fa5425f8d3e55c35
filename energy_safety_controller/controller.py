"""The safety controller: one tick = state + obstacles → QP → joint torques + telemetry."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .dynamics import CompiledRobotModel, RobotModel, equivalent_mass, equivalent_mass_along, solve_spd
from .pair_telemetry import PairTable, PairTelemetry
from .params import CONTROLLER, Config
from .failsafe import Outcome, brake_decay
from .qp import (VERIFY_ENERGY_J, EnergyRow, QPProblem, QPWeights, StackedRows, TorqueQP, energy_excess,
                 load_kernels)
from .safety import (AUTHORITY_M_S, EnergyLimitParams, brake_floor, energy_limit,
                     pair_geometry, signed_indicator, unsigned_indicator, zone, CONSERVATIVE_ROWS)
from .tracks import ObstacleBounds, ObstacleTrack, TrackSet, TrackState
from .trajectory import PickAndPlace, rpy_to_matrix
from .body_regions import presets
from .collision import RobotGeometry
from .whole_arm import ArmProtection, PartSpec
from .contact import ContactMonitor, ContactParams, ContactState, PerceivedPairs
from .records import Telemetry  # the tick's report, defined where it pickles lightly
from .configs import urdf_path


@dataclass
class TickTiming:
    """Where one tick's time went [s] (perf_counter; SafetyController.last_timing_s)."""

    model: float        # state checks, dynamics at q, task kinematics, reference, joint bounds
    rows: float         # predicted state, obstacle estimates, energy rows and pair telemetry
    assembly: float     # QP: validation, cost, factorisation, matrices, verification, cascade
    solve: float        # the backend solver calls only (solver.backend)
    telemetry: float    # result into telemetry

    @property
    def total(self) -> float:
        return self.model + self.rows + self.assembly + self.solve + self.telemetry


class TickRows(NamedTuple):
    """A tick's energy and force rows and what they were built from (held_energy_excess_J)."""

    t: float
    config: Config
    track_states: np.ndarray   # TrackSet.states(): the same object while no track changed
    q: np.ndarray
    qd: np.ndarray
    M: np.ndarray
    b: np.ndarray
    rows: StackedRows

    def built_at(self, t, config, track_states, q, qd) -> bool:
        return (self.t == t and self.config is config and self.track_states is track_states
                and np.array_equal(self.q, q) and np.array_equal(self.qd, qd))


ROTATION_TOLERANCE = 1e-6   # |RᵀR − I| and |det R − 1| allowed in a target rotation


def target_pose_problem(position, rotation) -> str | None:
    """Why a target pose cannot be taken (not a finite 3-vector and a rotation matrix), or None."""
    try:
        p, R = np.asarray(position, float), np.asarray(rotation, float)
    except (TypeError, ValueError) as e:
        return f"target pose: not numbers ({e})"
    if p.shape != (3,) or R.shape != (3, 3):
        return f"target pose: expected a 3-vector and a 3×3 rotation, got shapes {p.shape} and {R.shape}"
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
        return f"target pose: non-finite position {p.tolist()} or rotation"
    err = max(float(np.abs(R.T @ R - np.eye(3)).max()), abs(float(np.linalg.det(R)) - 1.0))
    if err > ROTATION_TOLERANCE:
        return f"target pose: the orientation is not a rotation matrix (off by {err:.3g})"
    return None


def trajectory_from_config(cfg: Config) -> PickAndPlace:
    wps = np.asarray(cfg["trajectory.waypoints_m"], float).reshape(-1, 3)
    rpy = np.asarray(cfg["trajectory.orientations_rpy_rad"], float).reshape(-1, 3)
    if len(rpy) == 1:
        rpy = np.repeat(rpy, len(wps), axis=0)
    return PickAndPlace(wps, [rpy_to_matrix(r) for r in rpy], cfg["trajectory.segment_duration_s"],
                        cfg["trajectory.dwell_s"], cfg["trajectory.repeat"])


TASK_RATE_TAU_S = 0.1   # time constant of the task's time scaling (task.pause_when_blocked)
RESUME_REWIND_S, RESUME_REWIND_STEP_S = 3.0, 0.005   # after a contact: how far back the task may rewind
GAP_PERIODS = 1.5       # states farther apart than this many control periods: a gap
TAKEOVER_DECADES = 8.0  # the continuity weight falls from 1 to 1e-8 (N·m)⁻² over task.takeover_s


def takeover_weight(elapsed_s: float, duration_s: float) -> float:
    """Weight of ‖τ − τ_applied‖² after taking over an arm under torque: log-linear to 0."""
    if duration_s <= 0.0 or elapsed_s >= duration_s:
        return 0.0
    return 10.0 ** (-TAKEOVER_DECADES * max(elapsed_s, 0.0) / duration_s)


def part_force_limits(cfg: Config) -> np.ndarray:
    """Per whole-arm part (the obstacles, then the person's segments): the quasi-static force it
    may take [N], inf where none is given (a rigid obstacle without obstacles.max_force_N)."""
    given = cfg["obstacles.max_force_N"] or [0.0] * len(cfg["obstacles.names"])
    table = presets()
    return np.array([f if f > 0 else math.inf for f in given]
                    + [table[r].quasi_static_force_N for r in cfg["human.segment_regions"]])


def obstacle_bounds(cfg: Config) -> list[ObstacleBounds]:
    return [ObstacleBounds(v, a) for v, a in zip(cfg["obstacles.max_speed_m_s"],
                                                 cfg["obstacles.max_acceleration_m_s2"])]


class SafetyController:
    """Pure-Python core of controller_node (no ROS)."""

    def __init__(self, config: Config):
        if config.node != CONTROLLER:
            raise ValueError("SafetyController needs a controller_node Config")
        load_kernels(config["solver.kernels"])     # refused now, not at the first tick, if not built
        self.robot = RobotModel(urdf_path(config), config["joint_names"])
        self.whole_arm = config["safety.coverage"] == "whole_arm"
        # the model stage by solver.kernels: Pinocchio's C++ (and the whole arm's pairs by coal's),
        # or its Python bindings, the reference
        self._models = {"python": self.robot, "compiled": CompiledRobotModel(urdf_path(config), config["joint_names"])}
        self.dt = config["control_period_s"]
        self.task_frame = self.robot.frame_id(config["control_frame"])
        frames = config["safety.frames"]
        offsets = np.asarray(config["safety.control_points_m"], float).reshape(-1, 3)
        self.safety_points = [(f, self.robot.frame_id(f), offsets[i]) for i, f in enumerate(frames)]
        init = np.asarray(config["obstacles.initial_positions_m"], float).reshape(-1, 3)
        self.obstacles = [ObstacleTrack(n, r, b, config["obstacles.timeout_s"],
                                        init[i] if i < len(init) else None,
                                        config["obstacles.confirm_samples"])
                          for i, (n, r, b) in enumerate(zip(config["obstacles.names"],
                                                            config["obstacles.radii_m"],
                                                            obstacle_bounds(config)))]
        # a person: one track per keypoint, after the obstacles' in self.tracks
        human = config["human.name"]
        kp_init = np.asarray(config["human.initial_keypoints_m"], float).reshape(-1, 3)
        kb = ObstacleBounds(config["human.max_speed_m_s"], config["human.max_acceleration_m_s2"])
        self.keypoints = [ObstacleTrack(f"{human}[{i}]", 0.0, kb, config["obstacles.timeout_s"],
                                        kp_init[i] if i < len(kp_init) else None,
                                        config["obstacles.confirm_samples"])
                          for i in range(config["human.keypoint_count"])]
        self.tracks = self.obstacles + self.keypoints
        self._track_set = TrackSet(self.tracks)      # every track estimated in one call per tick
        if self.whole_arm:
            self.arm = ArmProtection(RobotGeometry(self.robot.model, urdf_path(config), config["safety.links"]),
                                     self._parts(config), config["safety.max_pairs"])
            self.pair_names = self.arm.pair_names
            self.n_pair_rows = self.arm.max_pairs
        else:
            self.arm = None
            self.pair_names = [f"{f}/{o.name}" for f, _, _ in self.safety_points for o in self.obstacles]
            self.n_pair_rows = len(self.pair_names)
            self._pair_point, self._pair_obstacle = np.divmod(np.arange(self.n_pair_rows), len(self.obstacles) or 1)
            self._pair_fj = list(zip(self._pair_point.tolist(), self._pair_obstacle.tolist()))
        self.n_pairs = len(self.pair_names)
        # conservative rows: at the safety.frames points, and (whole arm) at every moving object's
        # point nearest to where an unseen or stale part may be
        self.n_conservative = len(self.safety_points) + (len(self.arm.geometry) if self.whole_arm else 0)
        # quasi-static force rows: the pairs closest to contact, after every other row
        self.n_force_rows = config["contact.max_force_rows"]
        self.n_rows = self.n_pair_rows + CONSERVATIVE_ROWS * self.n_conservative + self.n_force_rows
        self.config = None
        self._pending = config
        self.trajectory: PickAndPlace | None = None
        self._target_override = None
        self._solver_key = None
        self.qp: TorqueQP | None = None
        self._started = False
        self._takeover_t0 = None
        self._last_t = None
        self._last_tau = None
        self.paused_s = 0.0   # task time lost to gaps in the state stream (see compute)
        self.task_rate = 1.0  # d(task time)/dt: falls to 0 while the arm is held back
        self._q_home = None
        self.contact = ContactMonitor(self.robot, self.dt, config["contact.observer_gain_1_s"], self.task_frame)
        self._reacting = False   # the last tick was the contact reaction's: the task is paused
        self._perceived = None   # the pairs within contact distance at the last tick's q̂ (None: no rows made)
        self._tick_rows = None   # the last tick's rows and what they were built from (meets_energy_rows)

    # -- configuration ----------------------------------------------------------------------------
    @staticmethod
    def _parts(cfg: Config) -> list[PartSpec]:
        """Obstacle parts: each sphere obstacle, then each segment of the person."""
        masses = cfg["obstacles.effective_mass_kg"] or [0.0] * len(cfg["obstacles.names"])
        parts = [PartSpec(n, (i,), r, m if m > 0 else math.inf, None)
                 for i, (n, r, m) in enumerate(zip(cfg["obstacles.names"], cfg["obstacles.radii_m"], masses))]
        n0, table = len(cfg["obstacles.names"]), presets()
        sk = cfg["human.skeleton"]
        for j, (name, r, region) in enumerate(zip(cfg["human.segment_names"], cfg["human.segment_radii_m"],
                                                  cfg["human.segment_regions"])):
            reg = table[region]
            parts.append(PartSpec(name, (n0 + sk[2 * j], n0 + sk[2 * j + 1]), r, reg.effective_mass_kg,
                                  reg.energy_limit_J if cfg["safety.region_limits"] else None, region))
        return parts

    def request_config(self, config: Config) -> None:
        """Stage a validated config; it takes effect at the start of the next tick, all at once."""
        self._pending = config

    def _apply_pending(self, t, q) -> None:
        cfg, self._pending = self._pending, None
        old = self.config
        self.config = cfg
        self.robot = self.contact.robot = self._models[cfg["solver.kernels"]]   # each tick starts with state_terms
        self.contact_params = ContactParams.from_config(cfg)
        self.weights = QPWeights(
            task=np.array([cfg["task.weight_position"]] * 3 + [cfg["task.weight_orientation"]] * 3),
            epsilon=cfg["regularization.epsilon"],
            torque=np.asarray(cfg["regularization.torque_weights"], float),
            damping_weight=cfg["joint_damping.weight"], damping_gain=cfg["joint_damping.gain"])
        self._braking = np.asarray(cfg["limits.braking_acceleration_rad_s2"], float)
        self.limit_params = EnergyLimitParams(cfg["safety.E_safe_J"], cfg["safety.k_N"],
                                              cfg["safety.d_safe_m"], cfg["safety.d_max_m"])
        for ob, r, b in zip(self.obstacles, cfg["obstacles.radii_m"], obstacle_bounds(cfg)):
            ob.radius_m, ob.bounds, ob.timeout_s = r, b, cfg["obstacles.timeout_s"]
            ob.confirm_samples = cfg["obstacles.confirm_samples"]
        self._radii = np.array([ob.radius_m for ob in self.obstacles], float)
        kb = ObstacleBounds(cfg["human.max_speed_m_s"], cfg["human.max_acceleration_m_s2"])
        for kp in self.keypoints:
            kp.bounds, kp.timeout_s = kb, cfg["obstacles.timeout_s"]
            kp.confirm_samples = cfg["obstacles.confirm_samples"]
        self._part_force_N = part_force_limits(cfg)
        if self.arm is not None:
            self.arm.set_parts(self._parts(cfg))
        key = tuple(cfg[k] for k in ("safety.indicator", "solver.eps_abs", "solver.eps_rel",
                                     "solver.max_iter", "solver.polish", "solver.max_linearisations",
                                     "solver.linearisation_tolerance_J", "solver.backend", "solver.kernels"))
        if key != self._solver_key:
            self._solver_key = key
            self.qp = TorqueQP(self.robot.nv, self.n_rows, self.dt, indicator=key[0], eps_abs=key[1],
                               eps_rel=key[2], max_iter=key[3], polish=key[4],
                               max_linearisations=key[5], linearisation_tolerance_J=key[6],
                               backend=key[7], kernels=key[8])
        traj_keys = [k for k in cfg.as_dict() if k.startswith("trajectory.")]
        if old is None or any(old[k] != cfg[k] for k in traj_keys):
            self.trajectory = trajectory_from_config(cfg)
            self.robot.update(q, np.zeros(self.robot.nv))
            fk = self.robot.frame_kinematics(self.task_frame)
            self.trajectory.start(fk.position, fk.rotation, t)

    def _posture(self, q) -> np.ndarray:
        home = self.config["joint_damping.posture_rad"]
        if home:
            return np.asarray(home, float)
        if self._q_home is None:
            self._q_home = np.asarray(q, float).copy()
        return self._q_home

    # -- inputs -------------------------------------------------------------------------------------
    def track(self, name: str) -> ObstacleTrack:
        for ob in self.obstacles:
            if ob.name == name:
                return ob
        raise KeyError(f"unknown obstacle '{name}'; configured: {[o.name for o in self.obstacles]}")

    def set_obstacle(self, name: str, position, stamp_s: float) -> str | None:
        """Feed one obstacle sample; returns None if taken, else why it was rejected."""
        return self.track(name).update(position, stamp_s)

    def set_keypoints(self, positions, stamp_s: float) -> list[str]:
        """Feed one frame of the person's keypoints ((K, 3); a NaN row: occluded, not updated —
        that keypoint goes stale after obstacles.timeout_s). Returns the rejections' reasons."""
        p = np.asarray(positions, float)
        if p.shape != (len(self.keypoints), 3):
            return [f"person: expected {len(self.keypoints)} keypoints, got shape {p.shape}"]
        out = []
        occluded = np.isnan(p).any(axis=1).tolist()
        for kp, row, hidden in zip(self.keypoints, p, occluded):
            if hidden:
                kp.counts["occluded"] = kp.counts.get("occluded", 0) + 1
                continue
            why = kp.update(row, stamp_s)
            if why is not None:
                out.append(why)
        return out

    def set_target_pose(self, position, rotation) -> str | None:
        """Hold a user-given pose instead of the pick-and-place (None: back to the trajectory).
        Returns None if taken, else why it was refused (target_pose_problem; fail-safe: the last
        valid target is kept)."""
        if position is None:
            self._target_override = None
            return None
        why = target_pose_problem(position, rotation)
        if why is None:   # copies: the caller may reuse its buffers
            self._target_override = (np.array(position, float), np.array(rotation, float))
        return why

    # -- the tick -------------------------------------------------------------------------------------
    def compute(self, t: float, q: np.ndarray, qd: np.ndarray,
                tau_applied: np.ndarray | None = None) -> tuple[np.ndarray, Telemetry]:
        """One tick: the state checked, the task time, the dynamics and the contact observer at
        (q, q̇); then the task's acceleration (or the contact's reaction), the rows and the QP
        (`_solve`), and the outcome. `tau_applied`: the torque the plant applies now, if known
        (joint_states effort). If it is non-zero at the first tick, the controller takes over an
        arm already under torque (a brake, another controller): for task.takeover_s its cost also
        asks for continuity with the applied torque, with a weight falling from 1 to 1e-8 (N·m)⁻² —
        no torque step at the handover. The constraints stay hard and verified."""
        t_start = time.perf_counter()
        q, qd = self._checked_state(q, qd, t)
        t_task = self._task_time(t, q, tau_applied)
        continuity = takeover_weight(t_task - self._takeover_t0, self.config["task.takeover_s"]) \
            if self._takeover_t0 is not None else 0.0
        tel = Telemetry(t, safety_enabled=self.config["safety.enabled"])
        self.last_telemetry = tel
        M, b = self.robot.state_terms(q, qd)
        tel.contact = self._observe_contact(t, q, M, b, qd, tau_applied)
        if tel.contact.reacting and self.contact_params.reaction != "report":
            return self._react(t, q, qd, M, b, tel, t_start)
        if self._reacting:   # the contact was released: resume without a jump
            t_task = self._resume(t_task)
        fk = self.robot.frame_kinematics(self.task_frame)
        acc = self._task_acceleration(t, t_task, fk, M, qd, tel)
        tau_ref = None if tau_applied is None else np.asarray(tau_applied, float)
        posture = None
        if self.config["joint_damping.posture_gain_1_s2"] > 0.0:
            posture = self.config["joint_damping.posture_gain_1_s2"] * (self._posture(q) - q)
        res = self._solve(t, q, qd, M, b, b, fk, acc, tau_ref, continuity, posture, tel, t_start)
        self._outcome(tel, res)
        return self._finish(tel, res)

    def meets_energy_rows(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> bool:
        """Whether τ, applied at (t, q, q̇), meets the energy and force rows this state has, to the
        verification's tolerance (held_energy_excess_J; NaN: not met). For a robot that holds an
        answer when the next one is late (control_loop): a held step is verified as a solved
        tick's answer is. An answer that rode its row (S_{k+1} = E_limit) fails here once the
        distance has closed. Leaves the next tick as it was."""
        return bool(self.held_energy_excess_J(t, q, qd, tau) <= VERIFY_ENERGY_J)

    def held_energy_excess_J(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> float:
        """max (S_{k+1} − E_limit) of τ applied at (t, q, q̇) over the rows a tick would build
        here (the tracks' estimates as they are), no QP; −inf without an active row, +inf before
        the first tick. At the last tick's own state, with no input since (the check of a held
        answer when that tick overran), that tick's rows: the same rows, not built twice."""
        q, qd = self._checked_state(q, qd, t)
        if self.config is None:
            return math.inf
        last = self._tick_rows
        if last is not None and last.built_at(t, self.config, self._track_set.states(), q, qd):
            M, b, rows = last.M, last.b, last.rows
        else:
            M, b = self.robot.state_terms(q, qd)
            kept = self._perceived
            try:
                rows = self._energy_rows(t, q, qd, M, b, Telemetry(t))
            finally:
                self._perceived = kept
        qdd = solve_spd(M, np.clip(np.asarray(tau, float), -self.robot.torque_limit, self.robot.torque_limit) - b)
        excess = energy_excess(rows, qdd, self.dt, self.config["safety.indicator"] == "signed")
        return float(excess.max(initial=-math.inf))

    def holds_into_next_state(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> bool:
        """Whether τ, the answer for (t, q, q̇), may be held one step more: meets_energy_rows at
        the state it leads to, predicted on the model (the plant's semi-implicit Euler step) —
        for a robot that cannot check the rows itself (sim_node over DDS)."""
        q, qd = self._checked_state(q, qd, t)
        M, b = self.robot.mass_matrix(q), self.robot.nonlinear_effects(q, qd)   # no kinematics: not used here
        tau = np.clip(np.asarray(tau, float), -self.robot.torque_limit, self.robot.torque_limit)
        qd_next = qd + self.dt * solve_spd(M, tau - b)
        return self.meets_energy_rows(t + self.dt, q + self.dt * qd_next, qd_next, tau)

    # -- the tick's stages --------------------------------------------------------------------------
    def _checked_state(self, q, qd, t) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(q, float)
        qd = np.asarray(qd, float)
        if q.shape != (self.robot.nv,) or qd.shape != (self.robot.nv,):
            raise ValueError(f"joint state needs {self.robot.nv} positions and velocities")
        if not math.isfinite(float(q @ q) + float(qd @ qd) + t):   # NaN/inf propagate
            raise ValueError("joint state contains NaN or inf")
        return q, qd

    def _task_time(self, t, q, tau_applied) -> float:
        """The reference's time. States should come one period apart. A gap (a stalled or
        restarted link, a late real-time sim) pauses the reference instead of letting it run
        ahead of an arm that did not follow: the task resumes where it was, with no jump in the
        PD error. The same when the plant shows that our last command was not applied
        (joint_states effort ≠ that command: a brake, a dropped command), or while reacting to a
        contact. Also applies a pending configuration, and notes a takeover at the first tick."""
        if self._last_t is not None:
            not_applied = (tau_applied is not None and self._last_tau is not None
                           and not float(np.max(np.abs(tau_applied - self._last_tau))) <= 1e-9)   # NaN: not
            if not_applied or self._reacting:   # the arm did not follow the task's command
                self.paused_s += t - self._last_t
            elif self.task_rate < 1.0:
                # time scaling: the reference runs at task_rate (_task_acceleration)
                self.paused_s += (1.0 - self.task_rate) * (t - self._last_t)
            elif t - self._last_t > GAP_PERIODS * self.dt:
                self.paused_s += t - self._last_t - self.dt
        self._last_t = t
        t_task = t - self.paused_s
        if self._pending is not None:
            self._apply_pending(t_task, q)
        if not self._started:
            self._started = True
            for ob in self.tracks:
                ob.start(t)
            if tau_applied is not None and np.all(np.isfinite(tau_applied)) and np.any(tau_applied != 0.0):
                self._takeover_t0 = t_task
        return t_task

    def _task_acceleration(self, t, t_task, fk, M, qd, tel) -> np.ndarray:
        """The Cartesian task: the reference at t_task (or the target pose), the PD on the
        saturated errors (and task.max_push_N), the task acceleration (linear, angular)."""
        cfg = self.config
        ref = self.trajectory.sample(t_task, self.qp.kernels.leg_reference)
        if self._target_override is not None:
            p_ref, R_ref = self._target_override
            zero = np.zeros(3)
            ref.position, ref.rotation = p_ref, R_ref
            ref.velocity = ref.acceleration = ref.angular_velocity = ref.angular_acceleration = zero
        kernels, max_p, max_o = self.qp.kernels, cfg["task.max_position_error_m"], cfg["task.max_orientation_error_rad"]
        e_p, e_o, tel.position_error_m, tel.orientation_error_rad = kernels.task_errors(
            ref.position, ref.rotation, fk.position, fk.rotation, max_p, max_o)
        tel.error_saturated = tel.position_error_m > max_p or tel.orientation_error_rad > max_o
        push = self._push_scale(M, fk, e_p, e_o)
        if push < 1.0:
            e_p, e_o, tel.error_saturated = push * e_p, push * e_o, True
        # Blocked (the PD error saturated: the arm held back by the energy rows, a contact): the
        # reference slows to a stop and waits for the arm instead of running away from it, then
        # resumes — time scaling with rate r (first order, TASK_RATE_TAU_S): the reference's
        # velocity scales by r and its acceleration by r².
        rate = 1.0
        if cfg["task.pause_when_blocked"]:
            target = 0.0 if tel.error_saturated else self._approach_rate(t, fk.position, ref.velocity)
            self.task_rate += (target - self.task_rate) * min(1.0, self.dt / TASK_RATE_TAU_S)
            rate = min(self.task_rate, 1.0)
            if target == 1.0 and self.task_rate > 1.0 - 1e-6:
                self.task_rate = 1.0
        tel.waypoint, tel.dwelling = ref.waypoint, ref.dwelling
        return kernels.task_acceleration(ref.acceleration, ref.velocity, ref.angular_acceleration, ref.angular_velocity,
                                         fk.jacobian, qd, e_p, e_o, cfg["task.kp_position"], cfg["task.kd_position"],
                                         cfg["task.kp_orientation"], cfg["task.kd_orientation"], rate)

    def _solve(self, t, q, qd, M, b, b_predicted, fk, acc, tau_ref, continuity, posture, tel, t_start):
        """The rows (joint limits one step ahead, energy and force rows at the predicted state)
        and the QP. `b_predicted`: the bias the prediction uses (b, or b with the observed
        contact's torque in it); `tau_ref`, `continuity`: the torque the cost stays near, with
        its weight; `posture`: the null-space posture acceleration, or None. Notes the stage
        times for `_finish`."""
        cfg, robot = self.config, self.robot
        lower, upper = self.qp.kernels.joint_acceleration_bounds(q, qd, self.dt, robot.position_lower,
                                                                 robot.position_upper, robot.velocity_limit,
                                                                 self._braking)
        t_model = time.perf_counter()
        rows = self._energy_rows(t, q, qd, M, b, tel)
        self._tick_rows = TickRows(t, cfg, self._track_set.states(), q.copy(), qd.copy(), M, b, rows)
        pb = QPProblem(M, b_predicted, fk.jacobian, fk.bias_acceleration, acc, qd, lower, upper,
                       robot.torque_limit, rows, cfg["brake.gain_1_s"], tau_ref, continuity, posture)
        t_rows = time.perf_counter()
        res = self.qp.solve(pb, self.weights)
        self._stage_times = (t_start, t_model, t_rows, time.perf_counter())
        return res

    def _outcome(self, tel, res) -> None:
        """The tick's outcome and status: the QP's, or RELAXED where an obstacle input was at
        fault, YIELDING where a part's own approach exceeds E_limit; a relaxed tick names the
        rows it relaxed."""
        tel.outcome, tel.status = res.outcome, res.status
        if tel.obstacle_faults and res.outcome is Outcome.SOLVED:
            tel.outcome = Outcome.RELAXED
            tel.status = f"obstacle input: {'; '.join(tel.obstacle_faults)} (QP {res.status})"
        elif tel.yielding and res.outcome is Outcome.SOLVED:
            tel.outcome, tel.status = Outcome.YIELDING, f"yielding: {tel.yielding} (QP {res.status})"
        elif res.outcome is Outcome.RELAXED:
            tel.status = f"{res.status}{self._relaxed_rows(res, tel)}"

    def _finish(self, tel, res) -> tuple[np.ndarray, Telemetry]:
        """The answer into the telemetry (it becomes the last command) and the tick's timing."""
        self._fill_result(tel, res)
        t_start, t_model, t_rows, t_qp = self._stage_times
        backend = self.qp.formulation.backend_time_s
        self.last_timing_s = TickTiming(t_model - t_start, t_rows - t_model, t_qp - t_rows - backend,
                                        backend, time.perf_counter() - t_qp)
        return res.tau, tel

    def _push_scale(self, M, fk, e_p, e_o) -> float:
        """With task.max_push_N (F) set: the factor (≤ 1) on the PD's errors that keeps the force it
        asks of a blocked arm at rest under F. At rest the PD asks a = (kp e_p, kp_o e_o), and the
        arm pushes with the linear part of the operational-space wrench Λa, Λ = (J M⁻¹ Jᵀ)⁻¹ at
        the task point (the Kd and reference terms gone at rest); 1 where F is 0 (off)."""
        cfg = self.config
        F = cfg["task.max_push_N"]
        if not F > 0.0:
            return 1.0
        J = fk.jacobian
        a = np.concatenate([cfg["task.kp_position"] * e_p, cfg["task.kp_orientation"] * e_o])
        force = np.linalg.solve(J @ solve_spd(M, J.T), a)[:3]
        f = math.sqrt(float(force @ force))
        return 1.0 if f <= F else F / f

    # -- contact ----------------------------------------------------------------------------------------
    def _observe_contact(self, t, q, M, b, qd, tau_applied) -> ContactState:
        """The observer at this state. Without the plant's torque (tau_applied None), the
        command we sent is taken as applied."""
        applied = tau_applied if tau_applied is not None else self._last_tau
        return self.contact.update(t, q, M, b, qd, applied, self.contact_params, self._perceived,
                                   self.qp.kernels.observer_step)

    def _react(self, t, q, qd, M, b, tel, t_start) -> tuple[np.ndarray, Telemetry]:
        """A reacting tick (from the tick that detects the contact until it has been gone for
        contact.release_s; the task paused meanwhile). The reaction's torque τ_r is projected on
        the constraints: the QP's cost is ‖τ − τ_r‖² with the task asking for τ_r's own
        acceleration, and its prediction adds the observed τ_ext (r) to the dynamics, so the
        joint-limit and energy rows hold against the contact's push as far as the torques allow."""
        p, c = self.contact_params, tel.contact
        tau_r = self.contact.reaction_torque(t, q, qd, M, b, self.robot.torque_limit, p)
        b_seen = b - c.residual_N_m * c.active         # the dynamics with the contact in them
        fk = self.robot.frame_kinematics(self.task_frame)
        acc = fk.jacobian @ np.linalg.solve(M, tau_r - b_seen) + fk.bias_acceleration
        res = self._solve(t, q, qd, M, b, b_seen, fk, acc, tau_r, 1.0, None, tel, t_start)
        tel.outcome = Outcome.CONTACT
        tel.status = c.describe(p.reaction) + ("" if res.outcome is Outcome.SOLVED else
                                               f"; the reaction's QP: {res.outcome.name.lower()} ({res.status})")
        self._reacting = True
        self.task_rate = 0.0 if self.config["task.pause_when_blocked"] else 1.0
        return self._finish(tel, res)

    def _fill_result(self, tel, res) -> None:
        """The QP's answer into the telemetry; it becomes the last command."""
        tel.iterations, tel.linearisations, tel.solve_time_s = res.iterations, res.linearisations, res.solve_time_s
        tel.joint_slack_max = float(res.joint_slack.max(initial=0.0))
        n_energy = self.n_rows - self.n_force_rows
        tel.energy_slack_max = float(res.energy_slack[:n_energy].max(initial=0.0))   # [J]; force rows apart
        tel.torque_projection_N_m = res.torque_projection_N_m
        n_with_rows = len(tel.pairs) if tel.pairs_with_rows < 0 else tel.pairs_with_rows
        if isinstance(tel.pairs, PairTable):
            tel.pairs.slack[:n_with_rows] = res.energy_slack[:n_with_rows]
        else:
            for pt, slack in zip(tel.pairs[:n_with_rows], res.energy_slack[:n_with_rows].tolist()):
                pt.slack = slack
        self.last_result = res
        self._last_tau = res.tau

    def _approach_rate(self, t, tip, v_ref) -> float:
        """The task's rate near a remembered contact (contact.memory_s, contact.memory_radius_m):
        the reference's speed capped at contact.approach_speed_m_s, so that a hand still there is
        touched again softly; 1 elsewhere."""
        p = self.contact_params
        if not self.contact.near_memory(t, tip, p):
            return 1.0
        speed = math.sqrt(float(v_ref @ v_ref))
        return 1.0 if speed <= p.approach_speed_m_s else p.approach_speed_m_s / speed

    def _resume(self, t_task) -> float:
        """After a reaction: the task time goes back (at most RESUME_REWIND_S) to where the
        reference was nearest the tip (a retract followed the path back; a stop left it short of
        where the reference paused, inside what it touched), the reference restarts from rest
        there (task_rate ramps from 0), and the QP's cost asks for continuity with the reaction's
        torque over task.takeover_s. Returns the new task time."""
        tip = self.robot.frame_kinematics(self.task_frame).position
        back = np.arange(0.0, RESUME_REWIND_S, RESUME_REWIND_STEP_S)
        d = np.linalg.norm(self.trajectory.positions(t_task - back) - tip, axis=1)
        rewind = float(back[int(np.argmin(d))])
        self.paused_s += rewind
        self._reacting = False
        self.task_rate = 0.0 if self.config["task.pause_when_blocked"] else 1.0
        self._takeover_t0 = t_task - rewind
        return t_task - rewind

    def _energy_rows(self, t, q, qd, M, b, tel) -> list[EnergyRow] | StackedRows:
        """Energy rows at the predicted state q̂ = q + δt q̇ (also fills pair telemetry).

        Each pair row covers every obstacle motion within its speed and acceleration bounds up
        to k+1: the distance is shrunk by the position margin δp and the approach speed grown
        by the speed margin δv (tracks.estimate_margins). An unseen or stale track switches
        on the conservative rows of every safety point instead, and in whole-arm coverage those of
        every moving object at its point nearest to where the part may be (safety.cartesian_energy_row_arrays).
        """
        self._perceived = None   # made anew with this tick's rows (none while safety is off)
        robot, dt, cfg = self.robot, self.dt, self.config
        enabled = cfg["safety.enabled"]
        estimate = self.qp.kernels.estimate_tracks
        nxt = self._track_set.estimate(t + dt, estimate)
        now = None if self.whole_arm else self._track_set.estimate(t, estimate)
        if nxt.bounds_broken.any():
            for k in np.flatnonzero(nxt.bounds_broken).tolist():
                tel.obstacle_faults.append(f"'{self.tracks[k].name}' broke its speed/acceleration bound")
        tel.conservative = enabled and not nxt.all_tracking
        # the safety points at the current state (robot.update done): point-mode pairs and the
        # conservative rows' telemetry
        current = [robot.point_jacobian(fid, off) for _, fid, off in self.safety_points] \
            if tel.conservative or not self.whole_arm else None
        q_hat = q + dt * qd
        M_hat = None
        if enabled:
            M_hat = robot.predicted_terms(q_hat)
        if tel.conservative:   # every safety point's (and whole arm: every object's) rows in one call
            kernels = self.qp.kernels
            tel.cartesian_energy_J = kernels.cartesian_energy(M, np.array([J for _, J in current]), qd).tolist()
            J_hat = [robot.point_jacobian(fid, off)[1] for _, fid, off in self.safety_points]
            if self.whole_arm:
                _, jacobians, tel.conservative_points_m = self.arm.conservative_points(robot, nxt)
                J_hat += list(jacobians)
            G, a, E = kernels.conservative_rows(M_hat, np.array(J_hat), qd, cfg["safety.E_safe_J"])
            extra = StackedRows.from_arrays(G, a, np.ones(len(a)), E, np.ones(len(a), bool))   # m = 1 kg, linear
        else:
            extra = _inactive_rows(CONSERVATIVE_ROWS * self.n_conservative, robot.nv)
        if self.whole_arm:   # one stack: the pairs' rows, inactive to n_pair_rows, the conservative, the force rows
            rows = _inactive_rows(self.n_rows, robot.nv)
            if tel.conservative:
                rows = StackedRows.concatenate([_inactive_rows(self.n_pair_rows, robot.nv), extra,
                                                _inactive_rows(self.n_force_rows, robot.nv)])
            return self._arm_rows(qd, M, b, M_hat, nxt, tel, rows) if enabled else rows
        pairs = self._point_rows(qd, M, M_hat, current, now, nxt, tel)
        force = self._point_force_rows(qd, M_hat, nxt, tel) if enabled else []
        if not tel.conservative and not force:   # the common tick: the pairs, then rows that bind nothing
            return StackedRows.concatenate([pairs, _inactive_rows(len(extra) + self.n_force_rows, robot.nv)])
        return StackedRows.concatenate([pairs, StackedRows.of(extra, robot.nv), StackedRows(force, robot.nv),
                                        _inactive_rows(self.n_force_rows - len(force), robot.nv)])

    def _point_force_rows(self, qd, M_hat, nxt, tel) -> list[EnergyRow]:
        """Points mode: the quasi-static force rows (as _force_rows) of the (point, obstacle) pairs
        within contact.distance_m at q̂, for obstacles with obstacles.max_force_N; and those pairs
        for the next tick's contact identification (_perceived)."""
        robot, cfg = self.robot, self.config
        reach, near = cfg["contact.distance_m"], []
        points = {}
        tracking = nxt.tracking.tolist()
        for k, (f, j) in enumerate(self._pair_fj):
            # far at this state (tel.pairs[k], NaN unseen): not within reach at q̂ either
            if not tracking[j] or not tel.pairs[k].distance_m <= reach + NEAR_MARGIN_M:
                continue
            e, ob = nxt[j], self.obstacles[j]
            name, fid, off = self.safety_points[f]
            if f not in points:
                points[f] = robot.point_jacobian(fid, off)
            p_hat, Jv = points[f]
            g = pair_geometry(p_hat, Jv @ qd, e.position, ob.radius_m, e.velocity)
            if g.distance_m <= reach:
                near.append((g.distance_m, name, robot.model.frames[fid].parentJoint - 1, Jv.T @ g.direction,
                             g.direction, p_hat, j))
        if not near:
            self._perceived = _no_perceived_pairs(robot.nv)
            return []
        near.sort(key=lambda x: x[0])
        self._perceived = PerceivedPairs(tuple(x[1] for x in near), np.array([x[2] for x in near], int),
                                         np.array([x[3] for x in near]).reshape(-1, robot.nv),
                                         np.array([x[4] for x in near]).reshape(-1, 3),
                                         np.array([x[5] for x in near]).reshape(-1, 3))
        rows = []
        for d, name, _, g, n, _, j in near:
            F = self._part_force_N[j]
            if math.isfinite(F) and len(rows) < self.n_force_rows:
                m = equivalent_mass_along(M_hat, g)
                tel.force_rows.append((f"{name}/{self.obstacles[j].name}", float(F)))
                rows.append(EnergyRow(g, -self.dt * F / m, m, 0.0, linear=True))
        return rows

    def _arm_rows(self, qd, M, b, M_hat, nxt, tel, rows: StackedRows) -> StackedRows:
        """Whole arm: `rows` (the tick's, inactive but the conservative) with the max_pairs pairs
        with the least margin (whole_arm.ArmProtection) first, and the quasi-static force rows
        last: each pair within contact.distance_m whose part has a force limit
        F (its body region's F_qs, or obstacles.max_force_N), nearest first, at most
        contact.max_force_rows: what the arm can push with along n, m_eq·gᵀq̈ ≤ F (the centripetal
        J̇q̇ term left out: quasi-static), written as a signed row with E = 0 and a = −δt·F/m_eq,
        whose bound is exactly gᵀq̈ ≤ F/m_eq."""
        cfg, nv = self.config, self.robot.nv
        st = self.arm.evaluate(self.robot, M_hat, qd, nxt, self.limit_params, cfg["safety.indicator"] == "signed",
                               brake_decay(cfg["brake.gain_1_s"], self.dt), M, b, self.robot.torque_limit, self.dt,
                               self.qp.kernels, self._part_force_N, cfg["contact.distance_m"], self.n_force_rows)
        if st is None:   # nothing within d_max: no rows, no telemetry, no contact to perceive
            self._perceived = _no_perceived_pairs(nv)
            tel.force_rows, tel.pairs_with_rows, tel.dropped_pairs = [], 0, 0
            return rows
        self._perceived = self._perceived_pairs(st)
        # telemetry: the pairs that can bind (with a row, then dropped), then those that yield
        # without a row; the others were shown unable to exceed their limit whatever τ
        order = st.order
        index, yielding = st.index[order], st.yielding[order]
        tel.pairs = PairTable(st.values, index, st.zone, yielding, tuple(self.arm.geometry.names),
                              tuple(self.arm.part_names))
        if yielding.any():
            c, r = st.values, np.flatnonzero(yielding)   # PAIR_VALUES: S, S_robot, δv
            tel.yielding = _yielding_text(index[r], c[r, 3], c[r, 8], c[r, 5], self.pair_names)
        if st.n_dropped:
            tel.obstacle_faults.append(f"{st.n_dropped} pairs within d_max had no row "
                                       f"(safety.max_pairs = {self.arm.max_pairs})")
        tel.pairs_with_rows, tel.dropped_pairs = st.n_kept, st.n_dropped
        tel.force_rows = [(self.pair_names[int(k)], float(F)) for k, F in
                          zip(st.index[st.force], self._part_force_N[st.part[st.force]])]
        return st.stacked_rows(rows, self.n_force_rows, self._part_force_N, self.dt)

    def _perceived_pairs(self, st) -> PerceivedPairs:
        """The pairs within contact.distance_m, for the next tick's contact identification."""
        near = st.near
        if not near.size:
            return _no_perceived_pairs(st.g.shape[1])
        geo = self.arm.geometry
        objects = (st.index[near] // len(self.arm.parts)).tolist()
        return PerceivedPairs(tuple(geo.names[k] for k in objects), np.array([geo.joints[k] - 1 for k in objects]),
                              st.g[near], st.normal[near], st.witness_m[near])

    def _relaxed_rows(self, res, tel) -> str:
        """The pairs whose rows were relaxed (slack > 1e-6 J), worst first, for the status; and
        the force rows relaxed."""
        force = res.energy_slack[self.n_rows - self.n_force_rows:][:len(tel.force_rows)]
        held = ", ".join(f"'{name}' (F_qs {F:g} N)" for (name, F), x in zip(tel.force_rows, force) if x > 1e-9)
        return self._relaxed_energy_rows(res, tel) + (f"; force rows relaxed: {held}" if held else "")

    def _relaxed_energy_rows(self, res, tel) -> str:
        n = len(tel.pairs) if tel.pairs_with_rows < 0 else tel.pairs_with_rows
        slack = res.energy_slack[:n]
        over = np.flatnonzero(slack > 1e-6)
        if not over.size:
            return ""
        over = over[np.argsort(-slack[over])]
        names = ", ".join(f"'{tel.pairs[k].frame}/{tel.pairs[k].obstacle}' {slack[k]:.3g} J" for k in over[:3])
        return f"; rows relaxed: {names}" + (f" and {over.size - 3} more" if over.size > 3 else "")

    def _point_rows(self, qd, M, M_hat, current, now, nxt, tel) -> StackedRows:
        """Points mode (the paper): each safety point against each sphere obstacle (pair k =
        point f, obstacle j: k = f·O + j). With the compiled kernels, or from BATCH_MIN_PAIRS
        pairs on, all pairs at once (_point_rows_batch, the kernels' point_pairs: the same
        values); below, with the Python kernels, pair by pair: numpy's per-call cost exceeds the
        work on a few 3-vectors."""
        if len(self._pair_fj) >= BATCH_MIN_PAIRS or self.qp.kernels.name == "compiled":
            return self._point_rows_batch(qd, M, M_hat, current, now, nxt, tel)
        robot, cfg = self.robot, self.config
        enabled = cfg["safety.enabled"]
        signed = cfg["safety.indicator"] == "signed"
        indicator = signed_indicator if signed else unsigned_indicator
        decay = brake_decay(cfg["brake.gain_1_s"], self.dt)
        no = len(self.obstacles)
        rows, yielding = [], []
        for f, ((fname, fid, off), (p_now, Jv_now)) in enumerate(zip(self.safety_points, current)):
            if enabled:
                p_hat, Jv = robot.point_jacobian(fid, off)
            for j, (ob, e_now, e) in enumerate(zip(self.obstacles, now[:no], nxt[:no])):
                if e_now.state is TrackState.UNSEEN:
                    tel.pairs.append(_unseen_pair(fname, ob.name, e_now.state, f * no + j))
                else:
                    g_now = pair_geometry(p_now, Jv_now @ qd, e_now.position, ob.radius_m, e_now.velocity)
                    m_now = equivalent_mass(M, Jv_now, g_now.direction)
                    tel.pairs.append(PairTelemetry(
                        fname, ob.name, g_now.distance_m, g_now.approach_speed_m_s, m_now,
                        indicator(m_now, g_now.approach_speed_m_s),
                        energy_limit(g_now.distance_m, self.limit_params),
                        int(zone(g_now.distance_m, self.limit_params)), 0.0, e_now.state.value,
                        e.speed_margin_m_s, e.position_margin_m, f * no + j, m_now,
                        indicator(m_now, float(g_now.direction @ (Jv_now @ qd)))))
                if not enabled or e.state is not TrackState.TRACKING:
                    rows.append(_INACTIVE_ROW(robot.nv))
                    continue
                w = Jv @ qd
                g = pair_geometry(p_hat, w, e.position, ob.radius_m, e.velocity)
                E = energy_limit(g.distance_m - e.position_margin_m, self.limit_params)
                gq, a = Jv.T @ g.direction, g.approach_speed_m_s + e.speed_margin_m_s
                m = equivalent_mass(M_hat, Jv, g.direction)
                span = float(np.abs(solve_spd(M, gq)) @ robot.torque_limit)
                _, y, limit = brake_floor(m, a, float(np.vecdot(g.direction, w)), e.speed_margin_m_s,
                                          e.speed_margin_interval_m_s,
                                          E, self.dt * span > AUTHORITY_M_S, decay, signed)
                if y:
                    tel.pairs[-1].yielding = True
                    yielding.append(len(tel.pairs) - 1)
                rows.append(EnergyRow(gq, a, m, float(limit)))
        self._points_yielding(tel, yielding)
        return StackedRows(rows, robot.nv)

    def _points_yielding(self, tel, yielding) -> None:
        """Points mode: the tick yields where a pair's row took the brake law's floor (`yielding`:
        indices into tel.pairs), named as the whole arm's are."""
        if yielding:
            columns = zip(*[(p.index, p.indicator_J, p.robot_indicator_J, p.speed_margin_m_s)
                            for p in (tel.pairs[k] for k in yielding)])
            tel.yielding = _yielding_text(*columns, self.pair_names)

    def _point_rows_batch(self, qd, M, M_hat, current, now, nxt, tel) -> StackedRows:
        """_point_rows, every pair at once (the kernels' point_pairs), stacked."""
        robot, cfg = self.robot, self.config
        obstacles, pts = self.obstacles, self.safety_points
        no = len(obstacles)
        states = now.states()[:no]
        # the common tick: safety on, every obstacle tracked at t + δt (hence seen at t): no masks
        every = cfg["safety.enabled"] and nxt.all_tracking
        if every:
            seen = live = np.ones(no, bool)
        else:
            seen, live = now.seen()[:no], nxt.tracking[:no] & cfg["safety.enabled"]
        any_live = every or bool(live.any())
        hat = [robot.point_jacobian(fid, off) for _, fid, off in pts] if any_live else current

        def stacked(points):
            return np.array([p for p, _ in points]), np.array([J for _, J in points])

        def where(estimates, ok):   # an obstacle not used stands at the origin (its pairs' values unused)
            if every:
                return estimates.position[:no], estimates.velocity[:no]
            return (np.where(ok[:, None], estimates.position[:no], 0.0),
                    np.where(ok[:, None], estimates.velocity[:no], 0.0))

        dp, dv, due = nxt.margins[:no, 0], nxt.margins[:no, 1], nxt.margins[:no, 2]
        cols, G, a, m, _, _, _, E, yielding = self.qp.kernels.point_pairs(
            *stacked(current), *stacked(hat), qd, M, M if M_hat is None else M_hat, *where(now, seen),
            *where(nxt, live), self._radii, dv, dp, seen, live, self.limit_params,
            cfg["safety.indicator"] == "signed", due, robot.torque_limit, brake_decay(cfg["brake.gain_1_s"], self.dt),
            self.dt)
        vals, dp, dv, flags = cols.tolist(), dp.tolist(), dv.tolist(), yielding.tolist()
        for k, (f, j) in enumerate(self._pair_fj):
            if seen[j]:
                d, v, m_k, S, E_k, z, S_robot = vals[k]
                tel.pairs.append(PairTelemetry(pts[f][0], obstacles[j].name, d, v, m_k, S, E_k, int(z), 0.0,
                                               states[j].value, dv[j], dp[j], k, m_k, S_robot, yielding=flags[k]))
            else:
                tel.pairs.append(_unseen_pair(pts[f][0], obstacles[j].name, states[j], k))
        if yielding.any():
            self._points_yielding(tel, np.flatnonzero(yielding).tolist())
        if every:      # every row binds
            return StackedRows.from_arrays(G, a, m, E, np.zeros(len(a), bool))
        if not any_live:
            return _inactive_rows(len(self._pair_fj), robot.nv)
        used = live[self._pair_obstacle]      # a pair's row binds while its obstacle is tracked
        return StackedRows.from_arrays(np.where(used[:, None], G, 0.0), np.where(used, a, 0.0), np.where(used, m, 1.0),
                                       np.where(used, E, math.inf), ~used)   # the others as _INACTIVE_ROW


def _yielding_text(index, S, S_robot, dv, pair_names) -> str:
    """Why a tick yields: its yielding pairs (per pair: index, S, S from the arm's own motion, the
    track's speed margin δv), the worst by the S that is not the arm's (the first of equals)."""
    w = int(np.argmax(np.asarray(S, float) - np.asarray(S_robot, float)))
    return (f"{len(index)} pairs where the obstacle's own approach, with its track's speed margin, exceeds "
            f"E_limit (worst '{pair_names[int(index[w])]}', {float(S[w]) - float(S_robot[w]):.3g} J of S from it, "
            f"δv {float(dv[w]):.3g} m/s): the arm's own approach decays as under the brake law")


def _unseen_pair(frame: str, obstacle: str, state: TrackState, index: int) -> PairTelemetry:
    return PairTelemetry(frame, obstacle, math.nan, math.nan, math.nan, math.nan, math.nan, -1, 0.0,
                         state.value, math.inf, math.inf, index)


BATCH_MIN_PAIRS = 4      # points mode: from this many pairs on, evaluated all at once
NEAR_MARGIN_M = 0.05     # points mode: pairs this much beyond contact.distance_m now are not near at q̂


_INACTIVE = {}
_INACTIVE_STACKS = {}


def _no_perceived_pairs(nv: int) -> PerceivedPairs:
    """No pair within contact distance (shared: never modified in place)."""
    none = _NO_PERCEIVED.get(nv)
    if none is None:
        none = _NO_PERCEIVED[nv] = PerceivedPairs((), np.zeros(0, int), np.zeros((0, nv)), np.zeros((0, 3)),
                                                  np.zeros((0, 3)))
    return none


_NO_PERCEIVED: dict = {}


def _inactive_rows(m: int, nv: int) -> StackedRows:
    """m inactive rows, stacked (shared: never modified in place)."""
    rows = _INACTIVE_STACKS.get((m, nv))
    if rows is None:
        rows = _INACTIVE_STACKS[(m, nv)] = StackedRows([_INACTIVE_ROW(nv)] * m, nv)
    return rows


def _INACTIVE_ROW(nv: int) -> EnergyRow:
    """A row that binds nothing (shared: rows are never modified in place)."""
    row = _INACTIVE.get(nv)
    if row is None:
        g = np.zeros(nv)
        g.flags.writeable = False
        row = _INACTIVE[nv] = EnergyRow(g, 0.0, 1.0, math.inf, linear=True)
    return row
