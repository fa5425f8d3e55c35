"""In-process closed loop: the same SafetyController the ROS node runs, against the PyBullet plant."""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from .controller import SafetyController, urdf_path
from .metrics import pair_energy, rotation_error
from .obstacle_motion import obstacle_position
from .params import Config
from .plant import LWRPlant


@dataclass
class Scenario:
    name: str
    controller: Config
    sim: Config
    obstacles: list[Config]  # one obstacle_node config per obstacle, in controller order
    duration_s: float


def make_plant(sim: Config, controller: Config) -> LWRPlant:
    plant = LWRPlant(urdf_path(sim), sim["joint_names"], sim["control_period_s"],
                     sim["initial_positions_rad"], gui=sim["sim.gui"],
                     contact_stiffness=sim["sim.contact_stiffness_N_m"],
                     contact_damping=sim["sim.contact_damping_N_s_m"])
    init = np.asarray(sim["obstacles.initial_positions_m"], float).reshape(-1, 3)
    for i, (name, r) in enumerate(zip(sim["obstacles.names"], sim["obstacles.radii_m"])):
        plant.add_obstacle(name, r, init[i] if i < len(init) else [100.0 + 10 * i, 0.0, 0.0])
    return plant


class PlantProbe:
    """Control-point kinematics and equivalent mass from PyBullet's own model of the plant."""

    def __init__(self, plant: LWRPlant, link: str, offset):
        self.plant, self.link = plant, link
        i = plant.link_index[link]
        info = pb.getDynamicsInfo(plant.robot, i, physicsClientId=plant.client)
        R_in = np.array(pb.getMatrixFromQuaternion(info[4])).reshape(3, 3)
        self.offset = np.asarray(offset, float)
        self.offset_com = R_in.T @ (self.offset - np.asarray(info[3]))  # calculateJacobian wants COM frame

    def measure(self, q, qd):
        p, _, R = self.plant.link_point(self.link, self.offset)
        J = self.plant.point_jacobian(self.link, q, self.offset_com)
        M = self.plant.mass_matrix(q)
        return p, J @ qd, R, J, M


def run(scn: Scenario, progress: bool = True, gui: bool = False) -> dict:
    """Run a scenario and return the per-step log (plant state after each step) and tick times."""
    ctrl = SafetyController(scn.controller)
    plant = make_plant(scn.sim, scn.controller)
    fname = scn.controller["safety.frames"][0]
    probe = PlantProbe(plant, fname, scn.controller["safety.control_points_m"][:3])
    task_probe = PlantProbe(plant, scn.controller["control_frame"], [0, 0, 0])
    names = scn.controller["obstacles.names"]
    radii = np.asarray(scn.controller["obstacles.radii_m"], float)
    signed = scn.controller["safety.indicator"] == "signed"
    dt = scn.controller["control_period_s"]
    steps = int(round(scn.duration_s / dt))
    nj, no = len(ctrl.robot.joint_names), len(names)
    log = {k: np.zeros((steps, nj)) for k in ("q", "qd", "tau", "tau_cmd")}
    log.update(t=np.zeros(steps), obstacles=np.zeros((steps, no, 3)), distance=np.zeros((steps, no)),
               indicator=np.zeros((steps, no)), equivalent_mass=np.zeros((steps, no)),
               approach_speed=np.zeros((steps, no)), contact_force=np.zeros((steps, no)),
               ee_position=np.zeros((steps, 3)), ee_velocity=np.zeros((steps, 3)),
               reference_position=np.zeros((steps, 3)), position_error=np.zeros(steps),
               orientation_error=np.zeros(steps), solver_iterations=np.zeros(steps, int),
               energy_slack=np.zeros(steps), joint_slack=np.zeros(steps))
    tick_us = np.zeros(steps)
    unsolved = 0
    state = plant.state()
    wall0 = time.perf_counter()
    prev_obs = [None] * no
    for i in range(steps):
        t = state.t_s
        for j, (name, ocfg) in enumerate(zip(names, scn.obstacles)):
            pos = obstacle_position(ocfg, t)
            ctrl.set_obstacle(name, pos, t)
            if prev_obs[j] is None or np.any(pos != prev_obs[j]):
                plant.move_obstacle(name, pos)
                prev_obs[j] = pos
        t0 = time.perf_counter()
        tau, tel = ctrl.compute(t, state.q, state.qd)
        tick_us[i] = (time.perf_counter() - t0) * 1e6
        unsolved += not tel.solved
        state = plant.step(tau)
        # -- plant-side measurements after the step
        t1 = state.t_s
        log["t"][i] = t1
        log["q"][i], log["qd"][i] = state.q, state.qd
        log["tau"][i], log["tau_cmd"][i] = state.tau_applied, state.tau_commanded
        log["contact_force"][i] = state.contact_force_N
        p, v, _, J, M = probe.measure(state.q, state.qd)
        pe, ve, Re, _, _ = task_probe.measure(state.q, state.qd)
        log["ee_position"][i], log["ee_velocity"][i] = pe, ve
        for j, (name, ocfg) in enumerate(zip(names, scn.obstacles)):
            c = obstacle_position(ocfg, t1)
            vo = (c - obstacle_position(ocfg, t1 - dt)) / dt
            log["obstacles"][i, j] = c
            d, vn, m_eq, S = pair_energy(p, v, J, M, c, radii[j], vo, signed)
            log["distance"][i, j], log["approach_speed"][i, j] = d, vn
            log["equivalent_mass"][i, j], log["indicator"][i, j] = m_eq, S
        ref = ctrl.trajectory.sample(t1)
        log["reference_position"][i] = ref.position
        log["position_error"][i] = float(np.linalg.norm(ref.position - pe))
        log["orientation_error"][i] = rotation_error(ref.rotation, Re)
        log["solver_iterations"][i] = tel.iterations
        log["energy_slack"][i] = tel.energy_slack_max if tel.solved else math.nan
        log["joint_slack"][i] = tel.joint_slack_max if tel.solved else math.nan
        if progress and (i + 1) % 2000 == 0:
            el = time.perf_counter() - wall0
            print(f"  [{scn.name}] t={t1:6.2f}/{scn.duration_s:.1f} s  wall {el:5.1f} s  "
                  f"d={log['distance'][i, 0]:.3f} m  S={log['indicator'][i, 0]:+.4f} J  "
                  f"e_p={log['position_error'][i] * 1e3:.2f} mm", file=sys.stderr, flush=True)
    plant.close()
    return {"log": log, "tick_us": tick_us, "unsolved": unsolved, "controller": ctrl}
