"""In-process closed loop: the same SafetyController the ROS node runs, against the PyBullet plant."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .controller import SafetyController, urdf_path
from .dynamics import cartesian_energy
from .failsafe import Outcome
from .metrics import pair_energy, rotation_error
from .obstacle_motion import interpolate_samples, latest_sample_time, obstacle_position
from .params import Config
from .plant import LWRPlant


class ObstacleSource:
    """One obstacle: its true motion (moves the plant body) and what its tracker publishes."""

    def true_position(self, t_s: float) -> np.ndarray:
        raise NotImplementedError

    def sample(self, t_s: float):
        """(stamp, position) newly published at or before t_s, or None if nothing new."""
        raise NotImplementedError

    def measured(self, t_s: float, dt: float):
        """(position, velocity) the plant-side measurement judges against: the true motion."""
        p = self.true_position(t_s)
        return p, (p - self.true_position(t_s - dt)) / dt


class ConfiguredObstacle(ObstacleSource):
    """An obstacle_node config: its motion, published at its rate_hz on sim time from t = 0."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self._last = None

    def true_position(self, t_s):
        return obstacle_position(self.cfg, t_s)

    def sample(self, t_s):
        ts = latest_sample_time(self.cfg["rate_hz"], t_s)
        if self._last is not None and ts <= self._last:
            return None
        self._last = ts
        return ts, self.true_position(ts)

    def measured(self, t_s, dt):
        """What a bag of this source shows at t_s: its published samples, interpolated
        (obstacle_motion.interpolate_samples, as the replay does)."""
        t0 = latest_sample_time(self.cfg["rate_hz"], t_s)
        stamps = np.array([t0, t0 + 1.0 / self.cfg["rate_hz"]])
        return interpolate_samples(stamps, np.array([self.true_position(x) for x in stamps]), t_s)


@dataclass
class Scenario:
    name: str
    controller: Config
    sim: Config
    obstacles: list  # one obstacle_node Config or ObstacleSource per obstacle, in controller order
    duration_s: float
    targets: list = field(default_factory=list)  # (t_s, position, rotation or None): set_target_pose

    def sources(self) -> list[ObstacleSource]:
        return [o if isinstance(o, ObstacleSource) else ConfiguredObstacle(o) for o in self.obstacles]


def make_plant(sim: Config, controller: Config) -> LWRPlant:
    plant = LWRPlant(urdf_path(sim), sim["joint_names"], sim["control_period_s"],
                     sim["initial_positions_rad"], gui=sim["sim.gui"],
                     contact_stiffness=sim["sim.contact_stiffness_N_m"],
                     contact_damping=sim["sim.contact_damping_N_s_m"])
    init = np.asarray(sim["obstacles.initial_positions_m"], float).reshape(-1, 3)
    for i, (name, r) in enumerate(zip(sim["obstacles.names"], sim["obstacles.radii_m"])):
        plant.add_obstacle(name, r, init[i] if i < len(init) else [100.0 + 10 * i, 0.0, 0.0],
                           ghost=name in sim["sim.ghost_obstacles"])
    return plant


class PlantProbe:
    """Control-point kinematics and the mass matrix from PyBullet's own model of the plant."""

    def __init__(self, plant: LWRPlant, link: str, offset):
        self.plant, self.link = plant, link
        self.offset = np.asarray(offset, float)

    def measure(self, q, qd):
        p, v, R = self.plant.link_point(self.link, self.offset)
        J = self.plant.point_jacobian(self.link, q, self.offset)
        M = self.plant.mass_matrix(q)
        return p, v, R, J, M


def safety_probes(plant: LWRPlant, controller: Config) -> list[PlantProbe]:
    offsets = np.asarray(controller["safety.control_points_m"], float).reshape(-1, 3)
    return [PlantProbe(plant, f, offsets[i]) for i, f in enumerate(controller["safety.frames"])]


def run(scn: Scenario, progress: bool = True, gui: bool = False) -> dict:
    """Run a scenario and return the per-step log (plant state after each step) and tick times.

    Every (safety frame, obstacle) pair is measured in the plant against the obstacle's true
    motion; pair p = frame p // n_obstacles, obstacle p % n_obstacles (`pair_names`).
    """
    ctrl = SafetyController(scn.controller)
    plant = make_plant(scn.sim, scn.controller)
    probes = safety_probes(plant, scn.controller)
    task_probe = PlantProbe(plant, scn.controller["control_frame"], [0, 0, 0])
    names = scn.controller["obstacles.names"]
    sources = scn.sources()
    if len(sources) != len(names):
        raise ValueError(f"scenario {scn.name}: {len(sources)} obstacle motions for {len(names)} obstacles")
    radii = np.asarray(scn.controller["obstacles.radii_m"], float)
    signed = scn.controller["safety.indicator"] == "signed"
    dt = scn.controller["control_period_s"]
    steps = int(round(scn.duration_s / dt))
    nj, no, npairs = len(ctrl.robot.joint_names), len(names), ctrl.n_pairs
    log = {k: np.zeros((steps, nj)) for k in ("q", "qd", "tau", "tau_cmd")}
    log.update(t=np.zeros(steps), obstacles=np.zeros((steps, no, 3)),
               distance=np.zeros((steps, npairs)), indicator=np.zeros((steps, npairs)),
               equivalent_mass=np.zeros((steps, npairs)), approach_speed=np.zeros((steps, npairs)),
               predicted_excess=np.zeros((steps, npairs)), contact_force=np.zeros((steps, no)),
               ee_position=np.zeros((steps, 3)), ee_velocity=np.zeros((steps, 3)),
               reference_position=np.zeros((steps, 3)), position_error=np.zeros(steps),
               orientation_error=np.zeros(steps), solver_iterations=np.zeros(steps, int),
               energy_slack=np.zeros(steps), joint_slack=np.zeros(steps),
               outcome=np.zeros(steps, int), conservative=np.zeros(steps, bool),
               cartesian_energy=np.zeros((steps, len(probes))),
               obstacle_fault=np.zeros(steps, bool))
    log["pair_names"] = np.array(ctrl.pair_names)
    tick_us = np.zeros(steps)
    statuses = []
    targets = sorted(scn.targets, key=lambda x: x[0])
    state = plant.state()
    wall0 = time.perf_counter()
    rejected = 0
    for i in range(steps):
        t = state.t_s
        while targets and targets[0][0] <= t + 1e-12:
            _, p_ref, R_ref = targets.pop(0)
            ctrl.set_target_pose(p_ref, R_ref)
        for j, (name, src) in enumerate(zip(names, sources)):
            smp = src.sample(t)
            if smp is not None:
                rejected += ctrl.set_obstacle(name, smp[1], smp[0]) is not None
            plant.move_obstacle(name, src.true_position(t))
        t0 = time.perf_counter()
        tau, tel = ctrl.compute(t, state.q, state.qd)
        tick_us[i] = (time.perf_counter() - t0) * 1e6
        log["outcome"][i] = int(tel.outcome)
        log["conservative"][i] = tel.conservative
        log["obstacle_fault"][i] = bool(tel.obstacle_faults)
        if tel.outcome is not Outcome.SOLVED:
            statuses.append((t, tel.outcome.name.lower(), tel.status))
        log["predicted_excess"][i] = [p.slack for p in tel.pairs]
        state = plant.step(tau)
        # -- plant-side measurements after the step
        t1 = state.t_s
        log["t"][i] = t1
        log["q"][i], log["qd"][i] = state.q, state.qd
        log["tau"][i], log["tau_cmd"][i] = state.tau_applied, state.tau_commanded
        log["contact_force"][i] = state.contact_force_N
        pe, ve, Re, _, _ = task_probe.measure(state.q, state.qd)
        log["ee_position"][i], log["ee_velocity"][i] = pe, ve
        centres, vels = zip(*(src.measured(t1, dt) for src in sources))
        log["obstacles"][i] = centres
        for f, probe in enumerate(probes):
            p, v, _, J, M = probe.measure(state.q, state.qd)
            log["cartesian_energy"][i, f] = cartesian_energy(M, J, state.qd)
            for j in range(no):
                k = f * no + j
                d, vn, m_eq, S = pair_energy(p, v, J, M, centres[j], radii[j], vels[j], signed)
                log["distance"][i, k], log["approach_speed"][i, k] = d, vn
                log["equivalent_mass"][i, k], log["indicator"][i, k] = m_eq, S
        ref = ctrl.trajectory.sample(t1 - ctrl.paused_s)
        log["reference_position"][i] = ref.position
        log["position_error"][i] = float(np.linalg.norm(ref.position - pe))
        log["orientation_error"][i] = rotation_error(ref.rotation, Re)
        log["solver_iterations"][i] = tel.iterations
        log["energy_slack"][i] = tel.energy_slack_max
        log["joint_slack"][i] = tel.joint_slack_max
        if progress and (i + 1) % 2000 == 0:
            el = time.perf_counter() - wall0
            print(f"  [{scn.name}] t={t1:6.2f}/{scn.duration_s:.1f} s  wall {el:5.1f} s  "
                  f"d={np.nanmin(log['distance'][i]):.3f} m  S={np.nanmax(log['indicator'][i]):+.4f} J  "
                  f"e_p={log['position_error'][i] * 1e3:.2f} mm", file=sys.stderr, flush=True)
    plant.close()
    counts = {o.name.lower(): int(np.sum(log["outcome"] == int(o))) for o in Outcome}
    return {"log": log, "tick_us": tick_us, "ticks_by_status": counts, "statuses": statuses,
            "unsolved": counts["fallback"], "rejected_samples": rejected,
            "track_counts": {ob.name: dict(ob.counts) for ob in ctrl.obstacles}, "controller": ctrl}
