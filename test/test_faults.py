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
# The 24 cases run the paper's coverage (the tip, and the wrist in odd cases, against spheres) —
# the robustness checks as written; WHOLE_ARM_CASES of them again with whole-arm coverage
# (every link, coal closest points, judged per (link, obstacle) pair in the plant).
WHOLE_ARM_CASES = int(os.environ.get("FAULT_WHOLE_ARM_CASES", "3"))
DURATION_S = 3.5
V_H, A_H = 2.0, 10.0
EXCESS_TOL_J = 1e-4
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
    extra = {}
    if "yielding" in log:       # whole arm: the yielding ticks and pairs as metrics.whole_arm_metrics judges them
        from energy_safety_controller.metrics import whole_arm_metrics
        wm = whole_arm_metrics(log, lim)
        extra = {"excess_yielding_J": wm["max_energy_excess_yielding_J"] or 0.0,
                 "yielding_speed_growth_m_s": wm["yielding_speed_growth_m_s"],
                 "yielding_speed_tol_m_s": wm["yielding_speed_tol_m_s"]}
    return {**extra,
            "excess_relaxed_share_J": float(max(np.max(share_excess, initial=-np.inf), 0.0)),
            "relaxed_rows": int(np.sum((outcome == int(Outcome.RELAXED))[:, None] & (log["predicted_excess"] > 1e-6))),"finite": bool(np.all(np.isfinite(q)) and np.all(np.isfinite(qd))),
            "max_velocity_ratio": float(np.max(np.abs(qd) / rob.velocity_limit)),
            "back_within": back_within,
            "excess_solved_J": float(max(np.max(excess[sel], initial=-np.inf), 0.0)),
            "excess_solved_conservative_J": float(max(np.max(cons_excess[solved & cons], initial=-np.inf), 0.0)),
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


@pytest.mark.parametrize("k", range(CASES))
def test_fault_case_stays_bounded_and_honest(k):
    check_case(k, *case_result(k))


@pytest.mark.parametrize("k", range(WHOLE_ARM_CASES))
def test_fault_case_with_whole_arm_coverage_stays_bounded_and_honest(k):
    check_case(k, *case_result(k, "whole_arm"))


def check_case(k, scn, r):
    kinds = [("teleport" if p.teleports else "") + ("nan" if p.nan else "") + ("dropout" if p.drop else "")
             + ("glitch" if p.glitch else "") or "smooth" for p in scn.obstacles]
    print(f"case {k}: {kinds} at {[p.rate for p in scn.obstacles]} Hz, {[round(p.v, 2) for p in scn.obstacles]} m/s: "
          f"{r['counts']}, |q̇|/limit {r['max_velocity_ratio']:.3f}, excess solved {r['excess_solved_J']:.2e} J, "
          f"conservative {r['conservative_ticks']} ticks ({r['excess_solved_conservative_J']:.2e} J), "
          f"other {r['excess_other_J']:.2e} J, relaxed ticks' robot share {r['excess_relaxed_share_J']:.2e} J "
          f"({r['relaxed_rows']} relaxed rows)")
    assert r["finite"]
    assert r["max_velocity_ratio"] <= 1.2
    assert r["back_within"], "not back within the joint limits 0.5 s after the obstacles stopped"
    assert r["excess_solved_J"] <= EXCESS_TOL_J
    assert r["excess_solved_conservative_J"] <= EXCESS_TOL_J
    assert r["excess_relaxed_share_J"] <= EXCESS_TOL_J
    if "excess_yielding_J" in r:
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


@pytest.mark.parametrize("k", range(POINT_CASES))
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
