"""In-process closed loop: the same SafetyController the ROS node runs, against the PyBullet plant."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .collision import segment_point_distances
from .configs import urdf_path
from .controller import SafetyController
from .dynamics import cartesian_energy, cartesian_mobility, equivalent_mass_along, worst_direction_energy
from .failsafe import Outcome, brake_decay
from .human_motion import ScriptedPerson
from .metrics import ApproachRecord, pair_energy, rotation_error, yielding_speeds
from .obstacle_motion import interpolate_samples, latest_sample_time, obstacle_position
from .pair_telemetry import pair_column
from .params import Config
from .plant import LWRPlant, make_plant, move_person, revolute_point_jacobians
from .safety import reduced_mass, robot_share_speed, signed_indicator, unsigned_indicator, witness_velocity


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
        self._last = self._bracket = None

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
        if self._bracket is None or self._bracket[0] != t0:   # the two samples around t_s, kept while they are
            stamps = np.array([t0, t0 + 1.0 / self.cfg["rate_hz"]])
            self._bracket = (t0, stamps, np.array([self.true_position(x) for x in stamps]))
        return interpolate_samples(self._bracket[1], self._bracket[2], t_s)


class HumanSource:
    """A person: true keypoints (move the plant's capsules) and what a body tracker publishes
    (keypoint_rate_hz, sim time from 0; `occlude(t)` → indices published as NaN)."""

    def __init__(self, cfg: Config, occlude=None):
        self.cfg, self.person, self.occlude = cfg, ScriptedPerson(cfg), occlude
        self._last = self._truth = None

    def true_keypoints(self, t_s: float) -> np.ndarray:
        if self._truth is None or self._truth[0] != t_s:   # the judge's t is the next step's (one kept)
            self._truth = (t_s, self.person.keypoints(t_s))
        return self._truth[1]

    def sample(self, t_s: float):
        ts = latest_sample_time(self.cfg["keypoint_rate_hz"], t_s)
        if self._last is not None and ts <= self._last:
            return None
        self._last = ts
        kp = self.true_keypoints(ts).copy()
        if self.occlude is not None:
            kp[list(self.occlude(ts)), :] = np.nan
        return ts, kp

    def measured(self, t_s: float):
        """(positions, velocities) of the keypoints the plant-side judge uses: the true motion."""
        return self.true_keypoints(t_s), self.person.velocities(t_s)


@dataclass
class Scenario:
    name: str
    controller: Config
    sim: Config
    obstacles: list  # one obstacle_node Config or ObstacleSource per obstacle, in controller order
    duration_s: float
    targets: list = field(default_factory=list)  # (t_s, position, rotation or None): set_target_pose
    human: object = None   # a human_node Config or HumanSource: the person, if any

    def sources(self) -> list[ObstacleSource]:
        return [o if isinstance(o, ObstacleSource) else ConfiguredObstacle(o) for o in self.obstacles]


def person_world(plant: LWRPlant, controller, sim: Config, human: "HumanSource", on_sample=None):
    """A ControlLoop `world(t)` for a scripted person: each sample due at t to the controller's
    keypoint tracks (and `on_sample(stamp, keypoints)`), its pose to the plant's capsules."""
    def world(t):
        smp = human.sample(t)
        if smp is not None:
            controller.set_keypoints(smp[1], smp[0])
            if on_sample is not None:
                on_sample(smp[0], smp[1])
            move_person(plant, sim, smp[1])
    return world


def log_contact(log: dict, i: int, c) -> None:
    """The tick's contact view (records.Telemetry.contact) into row i of a run log."""
    log["contact_residual"][i] = c.residual_N_m
    log["contact_active"][i] = c.active
    log["contact_joint"][i] = c.joint
    log["contact_force_hat"][i] = c.force_N


PREFILTER_MARGIN_M = 1e-3   # beyond GJK's tolerance (1e-9 m): a part the bound skips is surely beyond d_max
JUDGE_FIELDS = ("distance", "approach_speed", "equivalent_mass", "reduced_mass", "indicator",
                "robot_indicator", "robot_share", "robot_speed", "robot_speed_before", "normal_allowance_m_s")


class ArmJudge:
    """Whole-arm energy of every (link, part) pair measured in the plant, independently of the
    controller: coal's closest points between the arm's collision objects on PyBullet's link
    poses and the parts, PyBullet's Jacobians and mass matrix, the parts' true motion. Every
    moving link with collision geometry is judged, whichever links the controller protects
    (safety.links). Pair order: `pair_names` (object k, part j: k · parts + j)."""

    def __init__(self, plant: LWRPlant, ctrl: SafetyController, cfg: Config, signed: bool):
        from .collision import ObstaclePart, PairQueries, RobotGeometry, bounding_radii  # noqa: PLC0415
        self.plant, self.signed = plant, signed
        self.geometry = RobotGeometry(ctrl.robot.model, urdf_path(cfg))
        self.links = self.geometry.names
        self.parts = list(ctrl.arm.parts)
        self.shapes = [ObstaclePart(p.name, p.radius_m, len(p.tracks) == 2) for p in self.parts]
        # every (object, part) pair in one coal pass; PyBullet's own GJK distances are up to
        # ~0.3 mm off the exact cylinders (1.5e-4 J of E_limit at k = 0.44 N)
        self.queries = PairQueries(self.geometry, self.shapes)
        # a part farther than d_max + PREFILTER_MARGIN_M from every object's bounding ball is not
        # queried: its pairs are beyond d_max (d = inf), as coal would have found them
        self._balls = bounding_radii(self.geometry.shapes)
        # the objects' placements in their links' frames: world centres (the balls' bound) and rotations (coal's)
        self._object_origins = np.array([lp.translation for lp in self.geometry.link_placements])
        self._object_rotations = np.array([lp.rotation for lp in self.geometry.link_placements])
        self._support = plant.joint_support(self.links)   # (K, n): the joints that move object k's link
        self.pair_names = [f"{link}/{p.name}" for link in self.links for p in self.parts]
        self.d_max = cfg["safety.d_max_m"]
        self.E_safe = np.array([cfg["safety.E_safe_J"] if p.E_safe_J is None else p.E_safe_J
                                for link in self.links for p in self.parts])
        self._body_mass = np.array([p.body_mass_kg for p in self.parts], float)
        self._radius = np.array([p.radius_m for p in self.parts], float)
        self._all_parts = np.arange(len(self.parts))
        self.brake_decay = brake_decay(cfg["brake.gain_1_s"], cfg["control_period_s"])

    def object_centres(self, origins, rotations) -> np.ndarray:
        """World centres (K, 3) of the collision objects (their bounding balls'), from the links'
        URDF frames (LWRPlant.link_poses)."""
        return origins + np.einsum("kij,kj->ki", rotations, self._object_origins)

    def object_rotations(self, rotations) -> np.ndarray:
        """World rotations (K, 3, 3) of the collision objects, from their links' (object_centres:
        the translations)."""
        return rotations @ self._object_rotations

    def conservative_energy(self, q, qd, geometry, local_points) -> np.ndarray:
        """½vᵀΛv [J] in the plant at a point fixed on each of the controller's collision objects
        (`geometry` theirs, `local_points` (K, 3) in the objects' frames: the controller's
        conservative points), from PyBullet's link poses, Jacobians and mass matrix."""
        M = self.plant.mass_matrix(q)
        out = np.zeros(len(geometry))
        for i, (link, place, local) in enumerate(zip(geometry.names, geometry.link_placements, local_points)):
            origin, R = self.plant.link_pose(link)
            C = (pin.SE3(R, origin) * place).act(np.asarray(local, float))
            out[i] = cartesian_energy(M, self.plant.point_jacobian(link, q, R.T @ (C - origin)), qd)
        return out

    def measure(self, q, qd, ends, previous=None, before_for=None, position_margin=None):
        """Per pair, one row per JUDGE_FIELDS; `ends[j]` = ((a, v_a), (b, v_b)) of part j.
        Pairs farther than d_max: d = inf, the rest NaN. `previous`: (q, q̇) of the state before,
        for robot_speed_before — the witness point's velocity the brake law would carry into this
        state, J_C(q) q̇_before, along this state's normal (the arm's own approach without the
        part's motion turning n, and without the δt·J̇q̇ a state change adds at the same q̇) — and
        for normal_allowance_m_s (metrics.normal_allowance, with the tick's track margin δp per
        pair from `position_margin`, inf where none), at the pairs `before_for` marks (bool per
        pair; None: all). The plant must be at q."""
        n_parts = len(self.parts)
        out = np.full((len(JUDGE_FIELDS), len(self.links) * n_parts), np.nan)
        out[0] = np.inf
        E = np.array([[a, va, b, vb] for (a, va), (b, vb) in ends], float).reshape(-1, 4, 3)
        if not np.isfinite(E[:, ::2]).all():      # the ends, not their velocities
            raise ValueError("ArmJudge.measure: the parts' end points must be finite")
        A, VA, B, VB = (E[:, m] for m in range(4))
        origins, rotations, joint_origins, joint_axes = self.plant.link_poses_and_joint_axes(self.links)
        centres = self.object_centres(origins, rotations)
        lower = segment_point_distances(A, B, centres) - \
            self._balls[:, None] - self._radius[None, :]      # ≤ every (object, part) distance
        live = self._all_parts[np.any(lower <= self.d_max + PREFILTER_MARGIN_M, axis=0)]
        if not len(live):
            return out
        d = self.queries.distances_at(self.object_rotations(rotations), centres, live, A[live], B[live])
        q = np.asarray(q, float)
        ks, slots = np.nonzero(d <= self.d_max)
        if not len(ks):
            return out
        js = live[slots]
        dist = d[ks, slots]
        C, on_part, N = self.queries.witnesses(ks, js, dist)
        J = revolute_point_jacobians(joint_origins, joint_axes, self._support[ks], C)
        Jn = np.einsum("pi,pin->pn", N, J)
        v_robot = Jn @ qd
        v_rel = v_robot - np.vecdot(N, witness_velocity(A[js], B[js], VA[js], VB[js], on_part))
        m_eq = equivalent_mass_along(self.plant.mass_matrix(q), Jn)
        mu = reduced_mass(m_eq, self._body_mass[js])
        pairs = ks * n_parts + js
        before, allowance = np.full(len(pairs), np.nan), np.full(len(pairs), np.nan)
        if previous is not None:
            want = np.ones(len(pairs), bool) if before_for is None else np.asarray(before_for, bool)[pairs]
            if want.any():
                dp = np.full(len(pairs), np.inf) if position_margin is None else np.asarray(position_margin)[pairs]
                _, before[want], allowance[want] = yielding_speeds(
                    J[want] @ qd, J[want], np.asarray(previous[1], float), N[want], dp[want],
                    dist[want] + self._radius[js[want]], self.brake_decay)
        ind = signed_indicator if self.signed else unsigned_indicator
        out[:, pairs] = (dist, v_rel, m_eq, mu, ind(mu, v_rel), ind(mu, v_robot),
                         ind(mu, robot_share_speed(v_rel, v_robot)), v_robot, before, allowance)
        return out


class PlantProbe:
    """Control-point kinematics and the mass matrix from PyBullet's own model of the plant."""

    def __init__(self, plant: LWRPlant, link: str, offset):
        self.plant, self.link = plant, link
        self.offset = np.asarray(offset, float)

    def motion(self):
        """(position, velocity, link rotation) of the point; the plant at the state."""
        return self.plant.link_point(self.link, self.offset)

    def measure(self, q, qd, motion=None):
        """(p, v, R, J, M) at (q, q̇); `motion`: this state's (p, v, R), if already read."""
        p, v, R = self.motion() if motion is None else motion
        J = self.plant.point_jacobian(self.link, q, self.offset)
        M = self.plant.mass_matrix(q)
        return p, v, R, J, M


def safety_probes(plant: LWRPlant, controller: Config) -> list[PlantProbe]:
    offsets = np.asarray(controller["safety.control_points_m"], float).reshape(-1, 3)
    return [PlantProbe(plant, f, offsets[i]) for i, f in enumerate(controller["safety.frames"])]


def probe_motions(probes: list[PlantProbe]) -> list:
    """Each probe's PlantProbe.motion (p, v, R), from one getLinkStates call for all."""
    if not probes:
        return []
    return list(zip(*probes[0].plant.link_points([p.link for p in probes], [p.offset for p in probes])))


def probe_mobilities(probes: list[PlantProbe], q, qd, motions: list):
    """Each probe's PlantProbe.measure at (q, q̇) (p, v, R, J, M), its motion given (probe_motions),
    and what its ½vᵀΛv needs: Λ⁻¹ (K, 3, 3), one factorisation of M for all, and J q̇ (K, 3)
    (dynamics.worst_direction_energy turns a run's of them into energies at once). The plant at q."""
    measured = [probe.measure(q, qd, m) for probe, m in zip(probes, motions)]
    if not measured:
        return measured, np.zeros((0, 3, 3)), np.zeros((0, 3))
    J = np.array([m[3] for m in measured])
    return measured, cartesian_mobility(measured[0][4], J), J @ np.asarray(qd, float)


def run(scn: Scenario, progress: bool = True, gui: bool = False) -> dict:
    """Run a scenario and return the per-step log (plant state after each step) and tick times.

    Every pair is measured in the plant against the obstacles' (and the person's) true motion,
    in the order of `pair_names`. Points coverage: pair p = frame p // n_obstacles, obstacle
    p % n_obstacles. Whole arm: pair p = link p // n_parts, part p % n_parts (ArmJudge).
    """
    ctrl = SafetyController(scn.controller)
    names = scn.controller["obstacles.names"]
    sources = scn.sources()
    human = scn.human if scn.human is None or isinstance(scn.human, HumanSource) else HumanSource(scn.human)
    if len(sources) != len(names):
        raise ValueError(f"scenario {scn.name}: {len(sources)} obstacle motions for {len(names)} obstacles")
    if (human is None) != (len(ctrl.keypoints) == 0):
        raise ValueError(f"scenario {scn.name}: human.keypoint_count is {len(ctrl.keypoints)} but "
                         f"{'no' if human is None else 'a'} person is scripted")
    plant = make_plant(scn.sim, scn.controller, None if human is None else human.true_keypoints(0.0))
    probes = safety_probes(plant, scn.controller)
    task_probe = PlantProbe(plant, scn.controller["control_frame"], [0, 0, 0])
    radii = np.asarray(scn.controller["obstacles.radii_m"], float)
    signed = scn.controller["safety.indicator"] == "signed"
    judge = ArmJudge(plant, ctrl, scn.controller, signed) if ctrl.whole_arm else None
    dt = scn.controller["control_period_s"]
    steps = int(round(scn.duration_s / dt))
    nj, no = len(ctrl.robot.joint_names), len(names)
    pair_names = ctrl.pair_names if judge is None else judge.pair_names
    npairs = len(pair_names)
    judged = {n: k for k, n in enumerate(pair_names)}
    judged_pair = np.array([judged[n] for n in ctrl.pair_names], int)   # the controller's pair → the judge's
    nbodies = len(plant.bodies())
    log = {k: np.zeros((steps, nj)) for k in ("q", "qd", "tau", "tau_cmd")}
    log.update(t=np.zeros(steps), obstacles=np.zeros((steps, no, 3)),
               distance=np.zeros((steps, npairs)), indicator=np.zeros((steps, npairs)),
               equivalent_mass=np.zeros((steps, npairs)), approach_speed=np.zeros((steps, npairs)),
               predicted_excess=np.zeros((steps, npairs)), contact_force=np.zeros((steps, nbodies)),
               robot_share=np.zeros((steps, npairs)),
               ee_position=np.zeros((steps, 3)), ee_velocity=np.zeros((steps, 3)),
               reference_position=np.zeros((steps, 3)), position_error=np.zeros(steps),
               orientation_error=np.zeros(steps), solver_iterations=np.zeros(steps, int),
               energy_slack=np.zeros(steps), joint_slack=np.zeros(steps),
               outcome=np.zeros(steps, int), conservative=np.zeros(steps, bool),
               cartesian_energy=np.zeros((steps, len(probes))),
               obstacle_fault=np.zeros(steps, bool),
               contact_residual=np.zeros((steps, nj)), contact_active=np.zeros(steps, bool),
               contact_joint=np.full(steps, -1), contact_force_hat=np.full((steps, 3), np.nan))
    if judge is not None:
        log.update({k: np.zeros((steps, npairs)) for k in JUDGE_FIELDS[3:]})
        log.update(yielding=np.zeros((steps, npairs), bool), arm_cartesian_energy=np.zeros((steps, len(ctrl.arm.geometry))),
                   pair_contact_force=np.zeros((steps, npairs), np.float32),
                   dropped_pairs=np.zeros(steps, int))
        log["pair_E_safe"] = judge.E_safe
        log["brake_decay"] = brake_decay(scn.controller["brake.gain_1_s"], dt)
        log["pair_regions"] = np.array([p.region or "rigid" for _ in judge.links for p in judge.parts])
        log["part_names"] = np.array([p.name for p in judge.parts])
        log["link_names"] = np.array(judge.links)
    else:   # points: the pairs' yielding flags; the tip's approach after each step, and as the brake law carries it
        log.update(yielding=np.zeros((steps, npairs), bool), robot_speed=np.zeros((steps, npairs)),
                   robot_speed_before=np.zeros((steps, npairs)), normal_allowance_m_s=np.zeros((steps, npairs)))
        position_margin = np.zeros(npairs)
        log["brake_decay"] = brake_decay(scn.controller["brake.gain_1_s"], dt)
        approach = ApproachRecord(steps, npairs)   # judged in one call after the run
    if human is not None:
        log["keypoints"] = np.zeros((steps, len(ctrl.keypoints), 3))
    log["pair_names"] = np.array(pair_names)
    log["body_names"] = np.array(list(plant.bodies()))
    probe_mobility, probe_velocity = np.zeros((steps, len(probes), 3, 3)), np.zeros((steps, len(probes), 3))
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
        if human is not None:
            smp = human.sample(t)
            if smp is not None:
                rejected += len(ctrl.set_keypoints(smp[1], smp[0]))
            move_person(plant, scn.sim, human.true_keypoints(t))
        t0 = time.perf_counter()
        tau, tel = ctrl.compute(t, state.q, state.qd, state.tau_applied)
        tick_us[i] = (time.perf_counter() - t0) * 1e6
        log["outcome"][i] = int(tel.outcome)
        log["conservative"][i] = tel.conservative
        log["obstacle_fault"][i] = bool(tel.obstacle_faults)
        log_contact(log, i, tel.contact)
        if tel.outcome is not Outcome.SOLVED:
            statuses.append((t, tel.outcome.name.lower(), tel.status))
        if judge is None:
            log["predicted_excess"][i] = [p.slack for p in tel.pairs]
            log["yielding"][i] = [p.yielding for p in tel.pairs]
            position_margin = [p.position_margin_m for p in tel.pairs]
        else:
            margin = np.full(npairs, np.inf)
            if len(tel.pairs):
                k = judged_pair[pair_column(tel.pairs, "index").astype(int)]
                log["predicted_excess"][i, k] = pair_column(tel.pairs, "slack")
                log["yielding"][i, k] = pair_column(tel.pairs, "yielding")
                margin[k] = pair_column(tel.pairs, "position_margin_m")
            log["dropped_pairs"][i] = tel.dropped_pairs
        before = (state.q, state.qd)
        state = plant.step(tau)
        # -- plant-side measurements after the step
        t1 = state.t_s
        log["t"][i] = t1
        log["q"][i], log["qd"][i] = state.q, state.qd
        log["tau"][i], log["tau_cmd"][i] = state.tau_applied, state.tau_commanded
        log["contact_force"][i] = state.contact_force_N
        if plant.unseen:
            log.setdefault("unseen_force_vector", np.zeros((steps, len(plant.unseen), 3)))[i] = \
                [plant.contact_vectors[n].sum(axis=0) for n in plant.unseen]
            log.setdefault("unseen_link_force", np.zeros((steps, len(plant.unseen), len(plant.link_names))))[i] = \
                [np.linalg.norm(plant.contact_vectors[n], axis=1) for n in plant.unseen]
        (pe, ve, Re), *motions = probe_motions([task_probe, *probes])
        log["ee_position"][i], log["ee_velocity"][i] = pe, ve
        centres, vels = zip(*(src.measured(t1, dt) for src in sources)) if sources else ((), ())
        if no:
            log["obstacles"][i] = centres
        measured, probe_mobility[i], probe_velocity[i] = probe_mobilities(probes, state.q, state.qd, motions)
        if judge is None and npairs:
            pairs = []   # (v, J, n, ρ) per pair, for one batched yielding judge
            for f, (p, v, _, J, M) in enumerate(measured):
                for j in range(no):
                    k = f * no + j
                    d, vn, m_eq, S, S_share, n = pair_energy(p, v, J, M, centres[j], radii[j], vels[j], signed)
                    log["distance"][i, k], log["approach_speed"][i, k] = d, vn
                    log["equivalent_mass"][i, k], log["indicator"][i, k], log["robot_share"][i, k] = m_eq, S, S_share
                    pairs.append((v, J, n, d + radii[j]))
            v, J, n, rho = (np.array(x) for x in zip(*pairs))
            approach.add(i, slice(None), v, J @ before[1], n, position_margin, rho)
        if judge is not None:
            ends = [((centres[j], vels[j]), (centres[j], vels[j])) for j in range(no)]
            if human is not None:
                kp, kv = human.measured(t1)
                log["keypoints"][i] = kp
                sk = scn.sim["human.skeleton"]
                ends += [((kp[a], kv[a]), (kp[b], kv[b])) for a, b in zip(sk[::2], sk[1::2])]
            for key, row in zip(JUDGE_FIELDS, judge.measure(state.q, state.qd, ends, before, log["yielding"][i],
                                                            margin)):
                log[key][i] = row
            if tel.conservative_points_m is not None:
                log["arm_cartesian_energy"][i] = judge.conservative_energy(state.q, state.qd, ctrl.arm.geometry,
                                                                           tel.conservative_points_m)
            n_parts = len(judge.parts)
            for j, part in enumerate(judge.parts):
                per_link = plant.link_contacts.get(part.name)
                if per_link is not None and per_link.any():
                    for k, link in enumerate(judge.links):
                        log["pair_contact_force"][i, k * n_parts + j] = per_link[plant.link_index[link] + 1]
        ref = ctrl.trajectory.sample(t1 - ctrl.paused_s, ctrl.qp.kernels.leg_reference)   # the tick's kernel
        log["reference_position"][i] = ref.position
        log["position_error"][i] = float(np.linalg.norm(ref.position - pe))
        log["orientation_error"][i] = rotation_error(ref.rotation, Re)
        log["solver_iterations"][i] = tel.iterations
        log["energy_slack"][i] = tel.energy_slack_max
        log["joint_slack"][i] = tel.joint_slack_max
        if progress and (i + 1) % 2000 == 0:
            el = time.perf_counter() - wall0
            print(f"  [{scn.name}] t={t1:6.2f}/{scn.duration_s:.1f} s  wall {el:5.1f} s  "
                  f"d={np.nanmin(log['distance'][i], initial=np.inf):.3f} m  "
                  f"S={np.nanmax(log['indicator'][i], initial=-np.inf):+.4f} J  "
                  f"e_p={log['position_error'][i] * 1e3:.2f} mm", file=sys.stderr, flush=True)
    plant.close()
    if probes:   # ½vᵀΛv of every probe and state
        log["cartesian_energy"] = worst_direction_energy(probe_mobility, probe_velocity)
    if judge is None:
        approach.judge_into(log, log["brake_decay"])
    counts = {o.name.lower(): int(np.sum(log["outcome"] == int(o))) for o in Outcome}
    return {"log": log, "tick_us": tick_us, "ticks_by_status": counts, "statuses": statuses,
            "unsolved": counts["fallback"], "rejected_samples": rejected,
            "track_counts": {ob.name: dict(ob.counts) for ob in ctrl.tracks}, "controller": ctrl}
