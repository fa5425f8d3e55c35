"""Randomised closed-loop fault suite, in process, fixed seeds, judged in the plant.

Obstacles are ghosts (seen, not colliding), so that every figure is the controller's doing. Each
case draws a person's true motion (smooth, within its speed and acceleration bounds, or teleporting)
and a tracker that publishes it at some rate with faults: jumps, NaN bursts, dropouts longer than
the timeout. Invariants, measured in PyBullet against the true motion:
  - the state stays finite and no joint exceeds 1.2× its velocity limit;
  - 0.5 s after the obstacles stop, every joint is within its position and velocity limits;
  - on every tick reported `solved`, every pair's S − E_limit(d) ≤ 1e-4 J (robot-centred S while
    an obstacle is unseen or stale: the conservative mode bounds the robot's own energy), except
    within one publishing period after a true teleport (the tracker cannot have seen it yet);
  - on every tick reported `relaxed`, the robot's share of S ≤ E_limit + 1e-4 J at every pair
    whose row held (the same exception); whole arm: yielding ticks as metrics.whole_arm_metrics
    judges them;
  - every other tick is `relaxed` or `fallback`, with a reason.

The contact cases (issue 18) are the exception to ghosts: a link runs into a sphere, seen or
unseen, at the speed it has there, the plant's mismatch on; and free runs with a random mismatch,
where any detection is false (see their tests).
"""
import math
import os

import numpy as np
import pytest

from energy_safety_controller.failsafe import Outcome
from energy_safety_controller.params import CONTROLLER, SIM, Config
from energy_safety_controller.safety import EnergyLimitParams, Zone, energy_limit, zone
from energy_safety_controller.simulation import ObstacleSource, Scenario, run

SEED = int(os.environ.get("FAULT_SEED", "6"))
CASES = int(os.environ.get("FAULT_CASES", "24"))
# make test runs the first QUICK_SHARE of each family of cases (every kind of case is among
# them: the kinds cycle with k, with period 4 at most); the rest are `slow`, run by make test-all
QUICK_SHARE = 1 / 3


def cases(n: int, share: float = QUICK_SHARE) -> list:
    """range(n) as parameters; k ≥ ⌈share·n⌉ marked slow."""
    quick = math.ceil(share * n)
    return [k if k < quick else pytest.param(k, marks=pytest.mark.slow) for k in range(n)]


# The 24 cases run the paper's coverage (the tip, and the wrist in odd cases, against spheres) —
# the robustness checks as written; WHOLE_ARM_CASES of them again with whole-arm coverage
# (every link, coal closest points, judged per (link, obstacle) pair in the plant).
WHOLE_ARM_CASES = int(os.environ.get("FAULT_WHOLE_ARM_CASES", "3"))
DURATION_S = 3.5
V_H, A_H = 2.0, 10.0
EXCESS_TOL_J = 1e-4
YIELD_GROWTH_M_S = 1e-4   # a yielding pair's approach beyond the brake law (points: beyond normal_allowance)
PATH = np.array([[0.5, -0.4, 0.45], [0.5, -0.4, 0.25], [0.5, 0.4, 0.25], [0.5, 0.4, 0.45]])


class Person(ObstacleSource):
    """Straight walk from a to b with a trapezoidal speed profile (|v| ≤ v, |a| ≤ acc), then rest;
    optional teleports of the truth; a tracker at rate_hz with NaN bursts, dropouts and glitches."""

    def __init__(self, rng, rate_hz, speed, acc, t_start, teleport=False, nan_burst=False,
                 dropout=False, glitch=False, start=None, end=None):
        self.rate, self.rng = rate_hz, rng
        self.a = np.array([rng.uniform(0.3, 0.7), rng.choice([-1, 1]) * rng.uniform(0.9, 1.3),
                           rng.uniform(0.2, 0.5)]) if start is None else np.asarray(start, float)
        self.b = PATH[rng.integers(len(PATH))] + rng.uniform(-0.1, 0.1, 3) if end is None else np.asarray(end, float)
        self.speed, self.acc, self.t_start = speed, acc, t_start
        L = float(np.linalg.norm(self.b - self.a))
        t_acc = min(speed / acc, math.sqrt(L / acc))
        v = acc * t_acc
        self.L, self.t_acc, self.v = L, t_acc, v
        self.t_move = 2 * t_acc + (L - acc * t_acc * t_acc) / v
        self.teleports = []      # (t, offset): the truth jumps by offset at t (a new person, say)
        if teleport:
            self.teleports.append((t_start + rng.uniform(0.2, 1.0), rng.uniform(-0.4, 0.4, 3)))
        self.nan = (t_start + rng.uniform(0.0, 1.0), rng.uniform(0.02, 0.2)) if nan_burst else None
        self.drop = (t_start + rng.uniform(0.0, 1.0), rng.uniform(0.6, 1.2)) if dropout else None
        self.glitch = (t_start + rng.uniform(0.0, 1.0), rng.uniform(-0.6, 0.6, 3)) if glitch else None
        self._last = None

    def travelled(self, t):
        tm = min(max(t - self.t_start, 0.0), self.t_move)
        acc, ta, v = self.acc, self.t_acc, self.v
        if tm <= ta:
            return 0.5 * acc * tm * tm
        cruise = self.t_move - 2 * ta
        if tm <= ta + cruise:
            return 0.5 * acc * ta * ta + v * (tm - ta)
        tb = tm - ta - cruise
        return min(self.L, 0.5 * acc * ta * ta + v * cruise + v * tb - 0.5 * acc * tb * tb)

    def true_position(self, t):
        p = self.a + self.travelled(t) / self.L * (self.b - self.a)
        for tj, off in self.teleports:
            if t >= tj:
                p = p + off
        return p

    @property
    def rest_time(self):
        return max([self.t_start + self.t_move] + [tj for tj, _ in self.teleports])

    def sample(self, t):
        ts = math.floor(t * self.rate + 1e-9) / self.rate
        if self._last is not None and ts <= self._last:
            return None
        self._last = ts
        if self.drop and self.drop[0] <= ts < self.drop[0] + self.drop[1]:
            return None
        if self.nan and self.nan[0] <= ts < self.nan[0] + self.nan[1]:
            return ts, np.full(3, np.nan)
        p = self.true_position(ts)
        if self.glitch and self.glitch[0] <= ts < self.glitch[0] + 1.5 / self.rate:
            p = p + self.glitch[1]     # one wrong sample: a tracker glitch
        return ts, p


def draw_case(rng, k, coverage="points"):
    n_obs = 2 if k % 4 == 3 else 1
    people = []
    for _ in range(n_obs):
        kind = rng.choice(["smooth", "teleport", "nan", "dropout", "glitch"])
        people.append(Person(rng, float(rng.choice([1000.0, 100.0, 30.0])), rng.uniform(0.05, V_H),
                             rng.uniform(1.0, A_H), rng.uniform(0.2, 1.0), teleport=kind == "teleport",
                             nan_burst=kind == "nan", dropout=kind == "dropout", glitch=kind == "glitch"))
    names = [f"person{j}" for j in range(n_obs)]
    d_safe = rng.uniform(0.1, 0.5)
    params = {"obstacles.names": names, "obstacles.topics": names, "obstacles.radii_m": [0.1] * n_obs,
              "obstacles.max_speed_m_s": [V_H] * n_obs, "obstacles.max_acceleration_m_s2": [A_H] * n_obs,
              "safety.E_safe_J": float(rng.choice([0.0, 0.01, 0.05])), "safety.k_N": rng.uniform(0.2, 1.0),
              "safety.d_safe_m": d_safe, "safety.d_max_m": d_safe + rng.uniform(0.3, 0.8)}
    if k % 3 == 1:   # a random waypoint set
        wps = (PATH[rng.permutation(4)[:3]] + rng.uniform(-0.08, 0.08, (3, 3))).ravel().tolist()
        params.update({"trajectory.waypoints_m": wps, "trajectory.segment_duration_s": rng.uniform(0.6, 1.5),
                       "trajectory.dwell_s": rng.uniform(0.0, 0.5)})
    if k % 2 == 1:   # two obstacles' worth of frames: tip and wrist
        params.update({"safety.frames": ["lwr_ee", "lwr_link_5"],
                       "safety.control_points_m": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]})
    elif coverage == "points":
        params.update({"safety.frames": ["lwr_ee"], "safety.control_points_m": [0.0, 0.0, 0.0]})
    # the robustness issues' controller: the paper's task (no posture pull, no time scaling)
    params.update({"safety.coverage": coverage, "task.pause_when_blocked": False,
                   "joint_damping.posture_gain_1_s2": 0.0})
    ctrl = Config(CONTROLLER, params)
    sim = Config(SIM, {"obstacles.names": names, "obstacles.topics": names,
                       "obstacles.radii_m": [0.1] * n_obs, "sim.ghost_obstacles": names})
    targets = []
    if k % 3 == 2:   # poses through set_target_pose
        import pinocchio as pin
        for t in sorted(rng.uniform(0.0, DURATION_S - 0.5, 2)):
            p = PATH[rng.integers(4)] + rng.uniform(-0.1, 0.1, 3)
            targets.append((t, p, pin.rpy.rpyToMatrix(np.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), np.pi)))
    return Scenario(f"fault{k}", ctrl, sim, people, DURATION_S, targets)


def judge(scn: Scenario, out: dict) -> dict:
    log, rob = out["log"], out["controller"].robot
    t, q, qd, outcome = log["t"], log["q"], log["qd"], log["outcome"]
    dt = scn.controller["control_period_s"]
    lim = EnergyLimitParams(*(scn.controller[k] for k in ("safety.E_safe_J", "safety.k_N",
                                                          "safety.d_safe_m", "safety.d_max_m")))
    excluded = np.zeros(len(t), bool)   # a true teleport cannot be seen before its next sample
    for p in scn.obstacles:
        for tj, _ in p.teleports:
            excluded |= (t >= tj) & (t <= tj + 1.0 / p.rate + 2 * dt)
    D, S = log["distance"], log["indicator"]
    E = np.vectorize(lambda d: energy_limit(d, lim))(D)
    inside = np.vectorize(lambda d: zone(d, lim) != Zone.FREE)(D)
    excess = np.max(np.where(inside, S - E, -np.inf), axis=1)
    solved = outcome == int(Outcome.SOLVED)
    cons = log["conservative"]
    # conservative ticks: the robot's own energy toward any direction, ½vᵀΛv ≤ E_safe (plant)
    cons_excess = np.max(log["cartesian_energy"], axis=1) - lim.E_safe_J
    if "arm_cartesian_energy" in log:   # whole arm: also at every moving object's conservative point
        cons_excess = np.maximum(cons_excess, np.max(log["arm_cartesian_energy"], axis=1) - lim.E_safe_J)
    rest = max(p.rest_time for p in scn.obstacles) + 0.5
    late = t >= rest
    back_within = bool(np.all((q[late] >= rob.position_lower - 1e-6) & (q[late] <= rob.position_upper + 1e-6))
                       and np.all(np.abs(qd[late]) <= rob.velocity_limit + 1e-6))
    sel = solved & ~cons & ~excluded
    # relaxed ticks, robot-centred: at every pair whose row held (the controller's slack ≤ 1e-6 J)
    # and that does not yield, the robot's share of S (plant) ≤ E_limit; the relaxed rows counted
    yielding = log.get("yielding", np.zeros(D.shape, bool))
    held = ((outcome == int(Outcome.RELAXED)) & ~excluded)[:, None] & (log["predicted_excess"] <= 1e-6) & ~yielding
    share_excess = np.where(inside & held, log["robot_share"] - E, -np.inf)
    # yielding ticks and pairs (both coverages) as metrics.status_metrics judges them, but for the
    # ticks left out of the solved ones' judgement (a teleport not yet seen, conservative ticks,
    # judged by ½vᵀΛv above). Points mode: the tip's own approach along the true normal, beyond
    # what the track's normal can leak (metrics.normal_allowance).
    from energy_safety_controller.metrics import status_metrics
    judged = dict(log, outcome=np.where(excluded | cons, -1, outcome))
    wm, _ = status_metrics(judged, lim, log.get("pair_E_safe"), speed_tol_m_s=YIELD_GROWTH_M_S)
    extra = {"excess_yielding_J": wm["max_energy_excess_yielding_J"] or 0.0,
             "yielding_speed_growth_m_s": wm["yielding_speed_growth_m_s"],
             "yielding_speed_tol_m_s": wm["yielding_speed_tol_m_s"],
             "excess_yielding_share_J": wm["max_robot_share_excess_yielding_J"] or 0.0}
    return {**extra,
            "excess_relaxed_share_J": float(max(np.max(share_excess, initial=-np.inf), 0.0)),
            "relaxed_rows": int(np.sum((outcome == int(Outcome.RELAXED))[:, None] & (log["predicted_excess"] > 1e-6))),"finite": bool(np.all(np.isfinite(q)) and np.all(np.isfinite(qd))),
            "max_velocity_ratio": float(np.max(np.abs(qd) / rob.velocity_limit)),
            "back_within": back_within,
            "excess_solved_J": float(max(np.max(excess[sel], initial=-np.inf), 0.0)),
            "excess_solved_conservative_J": float(max(np.max(cons_excess[(solved | (outcome == int(Outcome.YIELDING)))
                                                                     & cons], initial=-np.inf), 0.0)),
            "excess_other_J": float(max(np.max(excess[~solved], initial=-np.inf), 0.0)),
            "counts": out["ticks_by_status"], "conservative_ticks": int(cons.sum()),
            "excluded_ticks": int(excluded.sum()),
            "unexplained": sum(1 for _, o, why in out["statuses"] if not why)}


_results = {}


def case_result(k, coverage="points"):
    if (k, coverage) not in _results:
        rng = np.random.default_rng(SEED * 1000 + k)
        scn = draw_case(rng, k, coverage)
        _results[(k, coverage)] = (scn, judge(scn, run(scn, progress=False)))
    return _results[(k, coverage)]


@pytest.mark.parametrize("k", cases(CASES))
def test_fault_case_stays_bounded_and_honest(k):
    check_case(k, *case_result(k))


@pytest.mark.parametrize("k", cases(WHOLE_ARM_CASES, 2 / 3))
def test_fault_case_with_whole_arm_coverage_stays_bounded_and_honest(k):
    check_case(k, *case_result(k, "whole_arm"))


def check_case(k, scn, r):
    kinds = [("teleport" if p.teleports else "") + ("nan" if p.nan else "") + ("dropout" if p.drop else "")
             + ("glitch" if p.glitch else "") or "smooth" for p in scn.obstacles]
    print(f"case {k}: {kinds} at {[p.rate for p in scn.obstacles]} Hz, {[round(p.v, 2) for p in scn.obstacles]} m/s: "
          f"{r['counts']}, |q̇|/limit {r['max_velocity_ratio']:.3f}, excess solved {r['excess_solved_J']:.2e} J, "
          f"conservative {r['conservative_ticks']} ticks ({r['excess_solved_conservative_J']:.2e} J), "
          f"other {r['excess_other_J']:.2e} J, relaxed ticks' robot share {r['excess_relaxed_share_J']:.2e} J "
          f"({r['relaxed_rows']} relaxed rows), yielding excess {r['excess_yielding_J']:.2e} J, share "
          f"{r['excess_yielding_share_J']:.2e} J, growth {r['yielding_speed_growth_m_s']:.2e} m/s")
    assert r["finite"]
    assert r["max_velocity_ratio"] <= 1.2
    assert r["back_within"], "not back within the joint limits 0.5 s after the obstacles stopped"
    assert r["excess_solved_J"] <= EXCESS_TOL_J
    assert r["excess_solved_conservative_J"] <= EXCESS_TOL_J
    assert r["excess_relaxed_share_J"] <= EXCESS_TOL_J
    assert r["excess_yielding_J"] <= EXCESS_TOL_J
    assert r["yielding_speed_growth_m_s"] <= r["yielding_speed_tol_m_s"]
    assert r["unexplained"] == 0


# -- whole arm against point obstacles (the product default coverage): rigid and with m_H, still
# and moving, near the base links and beside the elbow; judged per (link, obstacle) pair in the
# plant by the robot's share of S on every tick (metrics.whole_arm_metrics)
POINT_CASES = int(os.environ.get("FAULT_POINT_CASES", "6"))
POINT_LIMITS = EnergyLimitParams(0.01, 0.5, 0.15, 0.6)
BESIDE_ELBOW = np.array([0.2, -0.5, 0.62])     # beside the elbow's sweep in the first legs
NEAR_BASE = np.array([-0.05, 0.3, 0.2])        # within d_max of links 1-2, which hardly move along n


class Still(ObstacleSource):
    def __init__(self, p, rate_hz):
        self.p, self.rate, self._last = np.asarray(p, float), rate_hz, None
        self.teleports = []
        self.rest_time = 0.0

    def true_position(self, t):
        return self.p

    def sample(self, t):
        ts = math.floor(t * self.rate + 1e-9) / self.rate
        if self._last is not None and ts <= self._last:
            return None
        self._last = ts
        return ts, self.p


def draw_point_case(rng, k):
    where = (NEAR_BASE if k % 2 == 0 else BESIDE_ELBOW) + rng.uniform(-0.05, 0.05, 3)
    rate = float(rng.choice([1000.0, 100.0, 30.0]))
    if k % 3 == 0:
        src = Still(where, rate)
    else:
        start = where + np.array([0.0, np.sign(where[1]) * rng.uniform(0.6, 1.0), rng.uniform(-0.1, 0.1)])
        src = Person(rng, rate, rng.uniform(0.2, 1.5), rng.uniform(1.0, A_H), rng.uniform(0.1, 0.5),
                     start=start, end=where)
    m_h = [] if k % 4 in (0, 1) else [float(rng.uniform(2.0, 40.0))]
    params = {"safety.E_safe_J": POINT_LIMITS.E_safe_J, "safety.k_N": POINT_LIMITS.k_N,
              "safety.d_safe_m": POINT_LIMITS.d_safe_m, "safety.d_max_m": POINT_LIMITS.d_max_m,
              "obstacles.effective_mass_kg": m_h,
              "obstacles.initial_positions_m": where.tolist() if isinstance(src, Still) else []}
    sim = Config(SIM, {"sim.ghost_obstacles": ["obstacle"]})
    return Scenario(f"point{k}", Config(CONTROLLER, params), sim, [src], DURATION_S)


@pytest.mark.parametrize("k", cases(POINT_CASES, 1 / 2))   # k = 0, 1, 2: each placement, still or not, m_h or not
def test_whole_arm_point_obstacle_case_is_judged_by_the_robot_share_on_every_tick(k):
    from energy_safety_controller.metrics import whole_arm_metrics
    scn = draw_point_case(np.random.default_rng(SEED * 1000 + 500 + k), k)
    out = run(scn, progress=False)
    log, rob = out["log"], out["controller"].robot
    m = whole_arm_metrics(log, POINT_LIMITS)
    src = scn.obstacles[0]
    counts = out["ticks_by_status"]
    named = {}
    for _, o, why in out["statuses"]:
        if o == "relaxed":
            named[why.split(" -> ")[-1][:60]] = named.get(why.split(" -> ")[-1][:60], 0) + 1
    print(f"case {k}: {'still' if isinstance(src, Still) else 'moving'} at {src.rate} Hz, m_H "
          f"{scn.controller['obstacles.effective_mass_kg'] or 'inf'}: {counts}; solved excess "
          f"{m['max_energy_excess_solved_J']}, yielding excess {m['max_energy_excess_yielding_J']}, relaxed share "
          f"{m['max_robot_share_excess_relaxed_J']}, yielding growth {m['yielding_speed_growth_m_s']:.2e} m/s; "
          f"relaxed pairs {m['relaxed_pairs']}; relaxed because {named}")
    assert np.all(np.isfinite(log["q"])) and np.max(np.abs(log["qd"]) / rob.velocity_limit) <= 1.2
    assert counts["fallback"] == 0
    for key in ("max_energy_excess_solved_J", "max_energy_excess_yielding_J", "max_robot_share_excess_relaxed_J"):
        assert (m[key] or 0.0) <= EXCESS_TOL_J, (key, m[key])
    assert m["yielding_speed_growth_m_s"] <= m["yielding_speed_tol_m_s"]
    assert all(why for _, _, why in out["statuses"])             # every unsolved tick says why
    assert counts["relaxed"] <= 0.05 * sum(counts.values())
    if isinstance(src, Still) and k % 2 == 0:                    # still, near the base links
        assert counts["relaxed"] == 0


# -- contact cases (issue 18): the arm runs into a body, seen or not, with the plant's mismatch on --
CONTACT_CASES = int(os.environ.get("FAULT_CONTACT_CASES", "6"))
FREE_MISMATCH_CASES = int(os.environ.get("FAULT_FREE_MISMATCH_CASES", "2"))
CONTACT_DURATION_S = 3.0
CONTACT_LINKS = ("lwr_link_3", "lwr_link_4", "lwr_link_5", "lwr_link_6", "lwr_tool")
HAND_F_QS_N = 140.0      # hand_fingers' quasi-static limit (body_regions), the bodies' region here
MUST_DETECT_N = 60.0     # a plant force over this for 10 ms or more must be detected
MIN_SPEED_M_S = 0.02     # the link runs into the body at least this fast


def _contact_scenario(duration_s=CONTACT_DURATION_S):
    """unseen_hand's task and plant mismatch, its hand out of reach."""
    from energy_safety_controller.experiments import load_scenario
    scn = load_scenario("unseen_hand", duration_s)
    scn.sim = scn.sim.replace({"sim.unseen_positions_m": [5.0, 0.0, 0.3]}, allow_read_only=True)
    return scn


_nominal = {}


def nominal_links():
    """The free run of _contact_scenario: each moving object's collision centre [m] and velocity
    [m/s] per tick (where to put a body so that a given link runs into it), and the radii."""
    if not _nominal:
        from energy_safety_controller.collision import RobotGeometry
        from energy_safety_controller.configs import urdf_path
        scn = _contact_scenario()
        out = run(scn, progress=False)
        robot = out["controller"].robot
        geo = RobotGeometry(robot.model, urdf_path(scn.controller))
        centres = []
        for q in out["log"]["q"]:
            robot.update(q, np.zeros(robot.nv))
            geo.update(robot)
            centres.append(geo.centres.copy())
        centres = np.array(centres)
        t = out["log"]["t"]
        _nominal.update(t=t, q=out["log"]["q"], robot=robot, geometry=geo, names=geo.names, centres=centres,
                        velocities=np.gradient(centres, t, axis=0),
                        radii=[float(getattr(s, "radius", 0.0)) for s in geo.shapes])
    return _nominal


def _clear_until(nom, centre, radius, t_end, every=10) -> bool:
    """Is a sphere at `centre` clear of every link of the free run up to t_end (coal, every
    `every`-th tick)?"""
    from energy_safety_controller.collision import ObstaclePart
    part = ObstaclePart("probe", radius, capsule=False)
    part.place(centre)
    robot, geo = nom["robot"], nom["geometry"]
    objects = list(range(len(geo)))
    for q in nom["q"][nom["t"] <= t_end][::every]:
        robot.update(q, np.zeros(robot.nv))
        geo.update(robot)
        if geo.closest_batch(objects, [part] * len(objects))[0].min() <= 0.0:
            return False
    return True


def draw_contact_case(rng, k):
    """A sphere (radius 3–6 cm, stiffness 2–75 N/mm) placed where a random link will be at a random
    time of the free run, just ahead of it along its velocity: the link runs into it at that
    speed. Odd cases publish it (a seen static obstacle with F_qs as its max force), even ones
    do not (an unseen plant body)."""
    nom = nominal_links()
    speed = np.linalg.norm(nom["velocities"], axis=2)      # (ticks, objects)
    window = (nom["t"] >= 0.4) & (nom["t"] <= 2.4)
    moving = [n for n in CONTACT_LINKS if np.any(window & (speed[:, nom["names"].index(n)] >= MIN_SPEED_M_S))]
    for _ in range(100):   # a placement clear of the whole arm until 0.2 s before the hit
        link = moving[rng.integers(len(moving))]
        obj = nom["names"].index(link)
        i = int(rng.choice(np.flatnonzero(window & (speed[:, obj] >= MIN_SPEED_M_S))))
        radius, stiffness = rng.uniform(0.03, 0.06), 10 ** rng.uniform(np.log10(2e3), np.log10(7.5e4))
        ahead = nom["velocities"][i, obj] / speed[i, obj]
        centre = nom["centres"][i, obj] + ahead * (radius + nom["radii"][obj] - 0.005)
        if _clear_until(nom, centre, radius, nom["t"][i] - 0.2):
            break
    else:
        raise RuntimeError("no clear placement found")
    seen = k % 2 == 1
    scn = _contact_scenario()
    if seen:
        where = centre.tolist()
        scn.controller = scn.controller.replace({"obstacles.initial_positions_m": where, "obstacles.radii_m": [radius],
                                                 "obstacles.max_force_N": [HAND_F_QS_N]}, allow_read_only=True)
        scn.sim = scn.sim.replace({"obstacles.initial_positions_m": where, "obstacles.radii_m": [radius]},
                                  allow_read_only=True)
        scn.obstacles[0] = scn.obstacles[0].replace({"start_m": where})
        body = scn.controller["obstacles.names"][0]
    else:
        scn.sim = scn.sim.replace({"sim.unseen_positions_m": centre.tolist(), "sim.unseen_radii_m": [radius],
                                   "sim.unseen_stiffness_N_m": stiffness}, allow_read_only=True)
        body = "hand"
    info = {"link": link, "t_hit_s": float(nom["t"][i]), "speed_m_s": float(speed[i, obj]), "radius_m": radius,
            "stiffness_N_m": stiffness, "seen": seen}
    return scn, body, info


def judge_contact(scn, out, body) -> dict:
    from energy_safety_controller.metrics import contact_metrics
    log, rob = out["log"], out["controller"].robot
    b = list(log["body_names"]).index(body)
    m = contact_metrics(log, b, HAND_F_QS_N, rob.velocity_limit)
    f_all = np.max(log["contact_force"], axis=1) if log["contact_force"].size else np.zeros(len(log["t"]))
    touched = np.flatnonzero(f_all > 0.0)
    active = np.asarray(log["contact_active"], bool)
    # row j's tick saw the state of row j − 1: nothing may be detected before a body touches the arm
    first = touched[0] + 1 if touched.size else len(active)
    dt = float(log["t"][1] - log["t"][0])
    f = log["contact_force"][:, b]
    hard = np.convolve(f > MUST_DETECT_N, np.ones(int(round(0.01 / dt))), "valid").max(initial=0) >= round(0.01 / dt)
    return {**m, "finite": bool(np.all(np.isfinite(log["q"])) and np.all(np.isfinite(log["qd"]))),
            "max_velocity_ratio": float(np.max(np.abs(log["qd"]) / rob.velocity_limit)),
            "detected_before_contact": int(active[:first].sum()), "hard_hit": bool(hard),
            "unexplained": sum(1 for _, o, why in out["statuses"] if not why)}


@pytest.mark.parametrize("k", cases(CONTACT_CASES, 1 / 2))  # k = 0, 1, 2: unseen and seen
def test_contact_case_is_detected_held_under_the_regions_limit_and_never_early(k):
    """Seeded: a link runs into a sphere at the free run's speed there, plant mismatch on. In the
    plant: the state finite and the joints ≤ 1.2× their velocity limit; no detection before the
    first touch; a hard hit (over 60 N for 10 ms) detected; from 0.5 s after the first touch the
    force under the hand's F_qs; peak under 2·F_qs where the body is seen."""
    rng = np.random.default_rng(SEED * 1000 + 500 + k)
    scn, body, info = draw_contact_case(rng, k)
    r = judge_contact(scn, run(scn, progress=False), body)
    print(info, r)
    assert r["finite"] and r["max_velocity_ratio"] <= 1.2, (info, r)
    assert r["detected_before_contact"] == 0, (info, r)
    assert r["unexplained"] == 0, (info, r)
    if r["first_contact_time_s"] is None:
        assert info["seen"], (info, r)   # unseen, in the path: it is touched
        return
    if r["hard_hit"] and not info["seen"]:
        assert r["detection_delay_s"] is not None and r["detection_delay_s"] <= 0.02, (info, r)
    assert r["quasi_static_force_N"] is None or r["quasi_static_force_N"] <= HAND_F_QS_N, (info, r)
    if info["seen"]:
        assert r["peak_force_N"] <= 2 * HAND_F_QS_N, (info, r)


@pytest.mark.parametrize("k", cases(FREE_MISMATCH_CASES, 1 / 2))
def test_free_motion_with_a_random_mismatch_detects_nothing(k):
    """Seeded plant mismatch within what the thresholds are tuned for (masses ×0.9–1.1 per link, a
    0–0.5 kg payload, friction up to unseen_hand's), nothing to hit: any detection is false."""
    rng = np.random.default_rng(SEED * 1000 + 700 + k)
    scn = _contact_scenario()
    base_v = np.asarray(scn.sim["sim.viscous_friction_N_m_s_rad"], float)
    base_c = np.asarray(scn.sim["sim.coulomb_friction_N_m"], float)
    scn.sim = scn.sim.replace({"sim.payload_kg": rng.uniform(0.0, 0.5),
                               "sim.link_mass_scale": rng.uniform(0.9, 1.1, 7).tolist(),
                               "sim.viscous_friction_N_m_s_rad": (base_v * rng.uniform(0, 1, 7)).tolist(),
                               "sim.coulomb_friction_N_m": (base_c * rng.uniform(0, 1, 7)).tolist()},
                              allow_read_only=True)
    log = run(scn, progress=False)["log"]
    assert int(np.sum(log["contact_active"])) == 0, np.max(np.abs(log["contact_residual"]) /
                                                           np.asarray(scn.controller["contact.threshold_N_m"]), axis=0)
