"""The safety controller: one tick = state + obstacles → QP → joint torques + telemetry."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from .dynamics import RobotModel, equivalent_mass
from .params import CONTROLLER, Config
from .qp import EnergyRow, QPProblem, QPWeights, TorqueQP, joint_acceleration_bounds
from .safety import (EnergyLimitParams, ObstacleTrack, energy_limit, pair_geometry,
                     signed_indicator, unsigned_indicator, zone)
from .trajectory import PickAndPlace, rpy_to_matrix

PACKAGE_DIR = Path(__file__).resolve().parent


def default_urdf() -> Path:
    """The package's LWR4 URDF: installed share/ or the source tree."""
    candidates = [PACKAGE_DIR.parent / "urdf" / "kuka_lwr4.urdf"]
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
        candidates.insert(0, Path(get_package_share_directory("energy_safety_controller"))
                          / "urdf" / "kuka_lwr4.urdf")
    except Exception:  # noqa: BLE001 - not installed through ament, use the source tree
        pass
    for c in candidates:
        if c.exists():
            return c
    raise FileNotFoundError(f"kuka_lwr4.urdf not found in {candidates}")


def urdf_path(config: Config) -> Path:
    return Path(config["robot_description_path"]) if config["robot_description_path"] else default_urdf()


@dataclass
class PairTelemetry:
    frame: str
    obstacle: str
    distance_m: float
    approach_speed_m_s: float
    equivalent_mass_kg: float
    indicator_J: float
    energy_limit_J: float
    zone: int
    slack: float


@dataclass
class Telemetry:
    t_s: float
    pairs: list[PairTelemetry] = field(default_factory=list)
    solved: bool = True
    status: str = ""
    iterations: int = 0
    linearisations: int = 0
    solve_time_s: float = 0.0
    joint_slack_max: float = 0.0
    energy_slack_max: float = 0.0
    torque_projection_N_m: float = 0.0
    position_error_m: float = 0.0
    orientation_error_rad: float = 0.0
    waypoint: int = 0
    dwelling: bool = False
    error_saturated: bool = False  # the PD used a saturated error this tick


def _saturate(e: np.ndarray, limit: float) -> np.ndarray:
    """Scale e down to norm `limit`, keeping its direction."""
    n = float(np.linalg.norm(e))
    return e if n <= limit else e * (limit / n)


def trajectory_from_config(cfg: Config) -> PickAndPlace:
    wps = np.asarray(cfg["trajectory.waypoints_m"], float).reshape(-1, 3)
    rpy = np.asarray(cfg["trajectory.orientations_rpy_rad"], float).reshape(-1, 3)
    if len(rpy) == 1:
        rpy = np.repeat(rpy, len(wps), axis=0)
    return PickAndPlace(wps, [rpy_to_matrix(r) for r in rpy], cfg["trajectory.segment_duration_s"],
                        cfg["trajectory.dwell_s"], cfg["trajectory.repeat"])


class SafetyController:
    """Pure-Python core of controller_node (no ROS)."""

    def __init__(self, config: Config):
        if config.node != CONTROLLER:
            raise ValueError("SafetyController needs a controller_node Config")
        self.robot = RobotModel(urdf_path(config), config["joint_names"])
        self.dt = config["control_period_s"]
        self.task_frame = self.robot.frame_id(config["control_frame"])
        frames = config["safety.frames"]
        offsets = np.asarray(config["safety.control_points_m"], float).reshape(-1, 3)
        self.safety_points = [(f, self.robot.frame_id(f), offsets[i]) for i, f in enumerate(frames)]
        self.obstacles = [ObstacleTrack(n, r) for n, r in
                          zip(config["obstacles.names"], config["obstacles.radii_m"])]
        init = np.asarray(config["obstacles.initial_positions_m"], float).reshape(-1, 3)
        for ob, p in zip(self.obstacles, init):
            ob.update(p, 0.0)
        self.n_pairs = len(self.safety_points) * len(self.obstacles)
        self.config = None
        self._pending = config
        self.trajectory: PickAndPlace | None = None
        self._target_override = None
        self._solver_key = None
        self.qp: TorqueQP | None = None

    # -- configuration ----------------------------------------------------------------------------
    def request_config(self, config: Config) -> None:
        """Stage a validated config; it takes effect at the start of the next tick, all at once."""
        self._pending = config

    def _apply_pending(self, t, q) -> None:
        cfg, self._pending = self._pending, None
        old = self.config
        self.config = cfg
        self.weights = QPWeights(
            task=np.array([cfg["task.weight_position"]] * 3 + [cfg["task.weight_orientation"]] * 3),
            epsilon=cfg["regularization.epsilon"],
            torque=np.asarray(cfg["regularization.torque_weights"], float),
            damping_weight=cfg["joint_damping.weight"], damping_gain=cfg["joint_damping.gain"])
        self.limit_params = EnergyLimitParams(cfg["safety.E_safe_J"], cfg["safety.k_N"],
                                              cfg["safety.d_safe_m"], cfg["safety.d_max_m"])
        for ob, r in zip(self.obstacles, cfg["obstacles.radii_m"]):
            ob.radius_m = r
        key = tuple(cfg[k] for k in ("safety.indicator", "solver.eps_abs", "solver.eps_rel",
                                     "solver.max_iter", "solver.polish", "solver.max_linearisations",
                                     "solver.linearisation_tolerance_J"))
        if key != self._solver_key:
            self._solver_key = key
            self.qp = TorqueQP(self.robot.nv, self.n_pairs, self.dt, indicator=key[0], eps_abs=key[1],
                               eps_rel=key[2], max_iter=key[3], polish=key[4],
                               max_linearisations=key[5], linearisation_tolerance_J=key[6])
        traj_keys = [k for k in cfg.as_dict() if k.startswith("trajectory.")]
        if old is None or any(old[k] != cfg[k] for k in traj_keys):
            self.trajectory = trajectory_from_config(cfg)
            self.robot.update(q, np.zeros(self.robot.nv))
            fk = self.robot.frame_kinematics(self.task_frame)
            self.trajectory.start(fk.position, fk.rotation, t)

    # -- inputs -------------------------------------------------------------------------------------
    def set_obstacle(self, name: str, position, stamp_s: float) -> None:
        for ob in self.obstacles:
            if ob.name == name:
                ob.update(position, stamp_s)
                return
        raise KeyError(f"unknown obstacle '{name}'; configured: {[o.name for o in self.obstacles]}")

    def set_target_pose(self, position, rotation) -> None:
        """Hold a user-given pose instead of the pick-and-place (None: back to the trajectory)."""
        self._target_override = None if position is None else (np.asarray(position, float),
                                                               np.asarray(rotation, float))

    # -- the tick -------------------------------------------------------------------------------------
    def compute(self, t: float, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, Telemetry]:
        q = np.asarray(q, float)
        qd = np.asarray(qd, float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise ValueError("joint state contains NaN or inf")
        if self._pending is not None:
            self._apply_pending(t, q)
        cfg, robot, dt = self.config, self.robot, self.dt
        tel = Telemetry(t)
        self.last_telemetry = tel
        # dynamics at the current state
        robot.update(q, qd)
        M = robot.mass_matrix(q)
        b = robot.nonlinear_effects(q, qd)
        fk = robot.frame_kinematics(self.task_frame)
        ref = self.trajectory.sample(t)
        if self._target_override is not None:
            p_ref, R_ref = self._target_override
            zero = np.zeros(3)
            ref.position, ref.rotation = p_ref, R_ref
            ref.velocity = ref.acceleration = ref.angular_velocity = ref.angular_acceleration = zero
        twist = fk.jacobian @ qd
        e_p = ref.position - fk.position
        e_o = pin.log3(ref.rotation @ fk.rotation.T)
        tel.position_error_m = float(np.linalg.norm(e_p))
        tel.orientation_error_rad = float(np.linalg.norm(e_o))
        tel.error_saturated = (tel.position_error_m > cfg["task.max_position_error_m"]
                               or tel.orientation_error_rad > cfg["task.max_orientation_error_rad"])
        e_p = _saturate(e_p, cfg["task.max_position_error_m"])
        e_o = _saturate(e_o, cfg["task.max_orientation_error_rad"])
        acc = np.concatenate([
            ref.acceleration + cfg["task.kd_position"] * (ref.velocity - twist[:3]) + cfg["task.kp_position"] * e_p,
            ref.angular_acceleration + cfg["task.kd_orientation"] * (ref.angular_velocity - twist[3:])
            + cfg["task.kp_orientation"] * e_o])
        tel.waypoint, tel.dwelling = ref.waypoint, ref.dwelling
        # telemetry of the current state, per pair
        current = []
        for fname, fid, off in self.safety_points:
            k = robot.frame_kinematics(fid, off)
            current.append((fname, k.position, k.jacobian[:3]))
        lower, upper = joint_acceleration_bounds(
            q, qd, dt, robot.position_lower, robot.position_upper, robot.velocity_limit,
            np.asarray(cfg["limits.braking_acceleration_rad_s2"], float))
        rows = self._energy_rows(t, q, qd, M, current, tel)
        pb = QPProblem(M, b, fk.jacobian, fk.bias_acceleration, acc, qd, lower, upper,
                       robot.torque_limit, rows)
        res = self.qp.solve(pb, self.weights)
        tel.solved, tel.status = res.solved, res.status
        tel.iterations, tel.linearisations, tel.solve_time_s = res.iterations, res.linearisations, res.solve_time_s
        tel.joint_slack_max = float(np.nanmax(res.joint_slack)) if res.solved else math.nan
        tel.energy_slack_max = float(np.max(res.energy_slack, initial=0.0)) if res.solved else math.nan
        tel.torque_projection_N_m = res.torque_projection_N_m
        for j, pt in enumerate(tel.pairs):
            pt.slack = float(res.energy_slack[j]) if res.solved else math.nan
        return res.tau, tel

    def _energy_rows(self, t, q, qd, M, current, tel) -> list[EnergyRow]:
        """Linear energy rows at the predicted state q̂ = q + δt q̇ (also fills pair telemetry)."""
        robot, dt, cfg = self.robot, self.dt, self.config
        enabled = cfg["safety.enabled"]
        indicator = signed_indicator if cfg["safety.indicator"] == "signed" else unsigned_indicator
        q_hat = q + dt * qd
        if enabled:
            robot.update(q_hat, qd)
            M_hat = robot.mass_matrix(q_hat)
        rows = []
        for (fname, fid, off), (_, p_now, Jv_now) in zip(self.safety_points, current):
            if enabled:
                k_hat = robot.frame_kinematics(fid, off)
            for ob in self.obstacles:
                if ob.position is None:
                    tel.pairs.append(PairTelemetry(fname, ob.name, math.nan, math.nan, math.nan,
                                                   math.nan, math.nan, -1, 0.0))
                    rows.append(EnergyRow(np.zeros(robot.nv), 0.0, 1.0, math.inf))
                    continue
                g_now = pair_geometry(p_now, Jv_now @ qd, ob.predict(t), ob.radius_m, ob.velocity)
                m_now = equivalent_mass(M, Jv_now, g_now.direction)
                tel.pairs.append(PairTelemetry(
                    fname, ob.name, g_now.distance_m, g_now.approach_speed_m_s, m_now,
                    indicator(m_now, g_now.approach_speed_m_s),
                    energy_limit(g_now.distance_m, self.limit_params),
                    int(zone(g_now.distance_m, self.limit_params)), 0.0))
                if not enabled:
                    rows.append(EnergyRow(np.zeros(robot.nv), 0.0, 1.0, math.inf))
                    continue
                Jv = k_hat.jacobian[:3]
                g = pair_geometry(k_hat.position, Jv @ qd, ob.predict(t + dt), ob.radius_m, ob.velocity)
                E = energy_limit(g.distance_m, self.limit_params)
                rows.append(EnergyRow(Jv.T @ g.direction, g.approach_speed_m_s,
                                      equivalent_mass(M_hat, Jv, g.direction), E))
        return rows
