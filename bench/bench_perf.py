"""make bench: the performance figures, measured side by side in one run → bench/results.json.

(a) controller tick (state → τ, SafetyController.compute) replaying a closed-loop
    nearby_constrained run, and random states in all three zones, per backend, split into
    model / rows / assembly / solve / telemetry (SafetyController.last_timing_s);
(b) solvers on the same captured QPs: our OSQP and DAQP paths, OSQP rebuilt each tick, Clarabel,
    Gurobi with one persistent model (coefficients updated, optimize() timed); τ against an exact
    reference (Gurobi, simplex, tight tolerances);
(c) lockstep over DDS (bringup: sim and controller processes), steps/s without and with the recorder;
(d) real time at control_period_s 0.001 over DDS: held/braked steps, command latency (sim
    /diagnostics), energy excess judged in a PyBullet replica from the bag; once more without
    the recorder (the recorder's share of the two cores; nothing to judge there);
(e) tick against the number of (frame × obstacle) pairs, points coverage;
(f) the whole-arm tick (9 collision objects × 10-segment person, human_reaches_in);
(g) the floor over DDS: the sim node against bench/null_controller.py, a controller that does no
    work, lockstep and real time at 1 kHz: what is left for any controller on this machine; and
    the bare rclpy round trip between two minimal nodes (bench/round_trip.py).
(h) the loop in the robot's process (control_node) and (d') DDS real time by period: bench_composed.py.
(a) also times the tick after 200 µs asleep before each, as in a node between states.
Prints figures only; never a pass/fail.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from energy_safety_controller import controller as ctl  # noqa: E402
from energy_safety_controller.experiments import load_scenario  # noqa: E402
from energy_safety_controller.failsafe import Outcome  # noqa: E402
from energy_safety_controller.params import BY_NAME  # noqa: E402
from energy_safety_controller.simulation import HumanSource, run  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from bench_ros import (DEFAULT_EXECUTOR, OTHER_EXECUTOR, floor_run, lockstep_rate, log, machine,  # noqa: E402,F401
                       params_file, realtime_run, round_trip)

RESULTS = ROOT / "bench" / "results.json"
SECTIONS = ("model", "rows", "assembly", "solve", "telemetry")
DEFAULT_BACKEND = BY_NAME["solver.backend"].default   # the summary keys are the default backend's


def stats(us) -> dict:
    a = np.asarray(us, float)
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


def with_params(scn, **updates):
    return dataclasses.replace(scn, controller=scn.controller.replace(updates))


# -- (a) the tick ---------------------------------------------------------------------------------
def record_inputs(scn) -> list:
    """The controller's inputs of a closed-loop run, in call order (compute, obstacle, keypoints)."""
    calls = []
    orig = {k: getattr(ctl.SafetyController, k) for k in ("compute", "set_obstacle", "set_keypoints")}

    def spy(kind):
        def f(self, *a):
            calls.append((kind, copy.deepcopy(a)))
            return orig[kind](self, *a)
        return f
    for k in orig:
        setattr(ctl.SafetyController, k, spy(k))
    try:
        out = run(scn, progress=False)
    finally:
        for k, f in orig.items():
            setattr(ctl.SafetyController, k, f)
    return calls, out


class _Timer:
    """Per-tick totals, sections and statuses of one replay."""

    def __init__(self):
        self.total, self.sections, self.status, self.pairs = [], [], {o.name.lower(): 0 for o in Outcome}, []
        self.outcomes, self.conservative = [], []

    def tick(self, c, args):
        t0 = time.perf_counter()
        _, tel = c.compute(*args)
        self.total.append((time.perf_counter() - t0) * 1e6)
        self.pairs.append(len(tel.pairs))
        tm = c.last_timing_s
        self.sections.append([getattr(tm, s) * 1e6 for s in SECTIONS])
        self.status[tel.outcome.name.lower()] += 1
        self.outcomes.append(tel.outcome)
        self.conservative.append(tel.conservative)

    def result(self, select=None) -> dict:
        """Stats of the ticks (`select`: a mask over them, the ticks to report)."""
        keep = slice(None) if select is None else np.asarray(select, bool)
        total = np.asarray(self.total)[keep]
        sec = np.array(self.sections).reshape(-1, len(SECTIONS))[keep]
        return {"tick_us": stats(total),
                "sections_us": {s: stats(sec[:, i]) for i, s in enumerate(SECTIONS)},
                "ticks_by_status": self.status}

    def extend(self, other: _Timer) -> _Timer:
        self.total += other.total
        self.sections += other.sections
        self.pairs += other.pairs
        self.outcomes += other.outcomes
        self.conservative += other.conservative
        for k, v in other.status.items():
            self.status[k] += v
        return self


def replay(config, calls, select=None, idle_s: float = 0.0) -> dict:
    """Feed recorded inputs to a fresh controller; time each compute and its sections
    (`select`: a mask over the computes, the ticks to report; `idle_s`: sleep before each
    compute, as a node does between states)."""
    return _replay(config, calls, idle_s).result(select)


def _replay(config, calls, idle_s: float = 0.0) -> _Timer:
    c, timer = ctl.SafetyController(config), _Timer()
    for kind, a in calls:
        if kind == "compute":
            if idle_s:
                time.sleep(idle_s)
            timer.tick(c, a)
        elif kind == "static_track":     # a track as after two samples of a static obstacle
            k, centre, t, h = a
            ob = c.obstacles[k]
            ob.reset()
            ob.update(centre, t - 2 * h)
            ob.update(centre, t - h)
        else:
            getattr(c, kind)(*a)
    return timer


def random_state_config(config):
    """The configuration for a replay of independent random states: contact detection off, since
    no dynamics join one state to the next and the momentum observer would see a contact at every
    tick (its residual is still computed: the observer's cost stays in the tick)."""
    return config.replace({"contact.enabled": False})


def random_zone_inputs(config, n: int, seed: int, speed_fraction: float = 0.3,
                       sample_interval_s: float = 0.01, zone_set=("stop", "working", "free")) -> list:
    """n random viable states (within the joint limits, |q̇| ≤ speed_fraction of the velocity
    limits, each joint able to stop before its limit at limits.braking_acceleration_rad_s2), with
    each obstacle at a distance from a random safety point drawn in the stop, working and free
    zones in turn; every obstacle's track as after two samples of it standing still."""
    from energy_safety_controller.dynamics import RobotModel  # noqa: PLC0415
    rng = np.random.default_rng(seed)
    robot = RobotModel(ctl.urdf_path(config), config["joint_names"])
    fids = [robot.frame_id(f) for f in config["safety.frames"]]
    d_safe, d_max = config["safety.d_safe_m"], config["safety.d_max_m"]
    bands = {"stop": (0.0, d_safe), "working": (d_safe, d_max), "free": (d_max, 2 * d_max)}
    zones = [bands[z] for z in zone_set]
    radii = config["obstacles.radii_m"]
    dt = config["control_period_s"]
    calls = []
    brake = np.asarray(config["limits.braking_acceleration_rad_s2"], float)
    for i in range(n):
        while True:   # a state the controller can still brake from before a joint limit (viable)
            q = rng.uniform(robot.position_lower, robot.position_upper)
            qd = speed_fraction * robot.velocity_limit * rng.uniform(-1, 1, robot.nv)
            stop = q + np.sign(qd) * qd * qd / (2.0 * brake)
            if np.all((stop <= robot.position_upper) & (stop >= robot.position_lower)):
                break
        robot.update(q, qd)
        t = (i + 1) * dt
        for k, r in enumerate(radii):
            p = robot.frame_kinematics(fids[rng.integers(len(fids))]).position
            u = rng.normal(size=3)
            lo, hi = zones[(i + k) % len(zones)]
            calls.append(("static_track", (k, p + (r + rng.uniform(lo, hi)) * u / np.linalg.norm(u),
                                           t, sample_interval_s)))
        calls.append(("compute", (t, q, qd)))
    return calls


def capture_qps(config, calls, every: int) -> list:
    """(QPProblem, QPWeights) of every `every`-th tick of a replay, as the controller built them."""
    import energy_safety_controller.qp as qpmod  # noqa: PLC0415
    out, count = [], [0]
    orig = qpmod.TorqueQP.solve

    def spy(self, pb, w):
        if count[0] % every == 0:
            out.append((copy.deepcopy(pb), copy.deepcopy(w)))
        count[0] += 1
        return orig(self, pb, w)
    qpmod.TorqueQP.solve = spy
    try:
        replay(config, calls)
    finally:
        qpmod.TorqueQP.solve = orig
    return out


# -- (b) solvers on the same QPs ----------------------------------------------------------------------
def dense(pb, w, dt):
    """(H, c, A, lo, hi) of the full QP in q̈: min ½q̈ᵀHq̈ + cᵀq̈, lo ≤ A q̈ ≤ hi (joint box first).
    Signed rows; inactive rows bound nothing (+inf)."""
    from energy_safety_controller.qp import StackedRows  # noqa: PLC0415
    n = len(pb.b)
    QtJ = w.task[:, None] * pb.J
    MQr = pb.M * w.torque[None, :]
    H = pb.J.T @ QtJ + w.epsilon * (MQr @ pb.M) + w.damping_weight * np.eye(n)
    c = (-QtJ.T @ (pb.task_acceleration - pb.task_bias) + w.epsilon * (MQr @ pb.b)
         + w.damping_weight * w.damping_gain * pb.qd)
    if pb.posture_acceleration is not None:
        c = c - w.damping_weight * pb.posture_acceleration
    rows = StackedRows.of(pb.energy_rows, n)
    A = np.vstack([np.eye(n), pb.M, rows.G])
    lo = np.concatenate([pb.joint_lower, -pb.torque_limit - pb.b, np.full(len(rows.a), -np.inf)])
    hi = np.concatenate([pb.joint_upper, pb.torque_limit - pb.b, rows.upper(dt)])
    return H, c, A, lo, hi


def kkt_reference(pb, w, dt, tau_seed, tol=1e-6):
    """The exact optimum on the active set of a seed solution: the KKT system of
    min ½q̈ᵀHq̈ + cᵀq̈ s.t. the seed's active rows held as equalities, solved directly; returned
    (as τ) only if it is certified — every row met to 1e-9 (relative) and every multiplier of the
    right sign — else None."""
    H, c, A, lo, hi = dense(pb, w, dt)
    x0 = np.linalg.solve(pb.M, tau_seed - pb.b)
    ax = A @ x0
    scale = np.maximum(1.0, np.abs(ax))
    up = np.isfinite(hi) & (hi - ax <= tol * scale)
    dn = np.isfinite(lo) & (ax - lo <= tol * scale) & ~up
    act = np.flatnonzero(up | dn)
    Aa = A[act]
    b_a = np.where(up[act], hi[act], lo[act])
    k, n = len(act), len(c)
    K = np.block([[H, Aa.T], [Aa, np.zeros((k, k))]])
    try:
        sol = np.linalg.solve(K, np.concatenate([-c, b_a]))
    except np.linalg.LinAlgError:
        return None
    x, lam = sol[:n], sol[n:]
    ax = A @ x
    scale = np.maximum(1.0, np.abs(ax))
    feasible = np.all(ax <= hi + 1e-9 * scale) and np.all(ax >= lo - 1e-9 * scale)
    # multipliers: ≥ 0 on upper-bound rows, ≤ 0 on lower-bound rows (H x + c + Aᵀλ = 0)
    signs = np.all(np.where(up[act], lam >= -1e-9, lam <= 1e-9))
    return pb.M @ x + pb.b if feasible and signs else None


def solver_comparison(problems, dt: float) -> dict:
    from energy_safety_controller.qp import TorqueQP  # noqa: PLC0415
    n, m = len(problems[0][0].b), len(problems[0][0].energy_rows)
    out = {}

    def ours(backend):
        qp = TorqueQP(n, m, dt, backend=backend)
        solve, total, taus = [], [], []
        for pb, w in problems:
            t0 = time.perf_counter()
            res = qp.solve(pb, w)
            total.append((time.perf_counter() - t0) * 1e6)
            solve.append(qp.formulation.backend_time_s * 1e6)
            taus.append(res.tau if res.outcome is Outcome.SOLVED else None)
        return {"solve_us": stats(solve), "torque_qp_us": stats(total)}, taus

    for backend in ("osqp", "daqp"):
        log(f"(b) ours, {backend}")
        out[f"ours_{backend}"], out[f"_tau_{backend}"] = ours(backend)

    log("(b) OSQP rebuilt each tick")
    times, taus = [], []
    with _quiet_stdout():   # OSQP's C code prints "Polishing not needed" on unconstrained QPs
        _osqp_scratch(problems, dt, times, taus)
    out["osqp_scratch"], out["_tau_osqp_scratch"] = {"solve_us": stats(times)}, taus
    return _rest(out, problems, dt, n, m)


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


def _osqp_scratch(problems, dt, times, taus):
    import osqp  # noqa: PLC0415
    import scipy.sparse as sp  # noqa: PLC0415
    for pb, w in problems:
        H, c, A, lo, hi = dense(pb, w, dt)
        t0 = time.perf_counter()
        s = osqp.OSQP()
        s.setup(sp.csc_matrix(np.triu(H)), c, sp.csc_matrix(A), np.maximum(lo, -1e30), np.minimum(hi, 1e30),
                eps_abs=1e-7, eps_rel=1e-7, polishing=True, verbose=False)
        r = s.solve(raise_error=False)
        times.append((time.perf_counter() - t0) * 1e6)
        taus.append(pb.M @ r.x + pb.b if r.info.status_val == 1 else None)


def _rest(out, problems, dt, n, m):
    import clarabel  # noqa: PLC0415
    import gurobipy as gp  # noqa: PLC0415
    import scipy.sparse as sp  # noqa: PLC0415
    log("(b) Clarabel")
    times, taus = [], []
    for pb, w in problems:
        H, c, A, lo, hi = dense(pb, w, dt)
        fh, fl = np.isfinite(hi), np.isfinite(lo)
        G, h = np.vstack([A[fh], -A[fl]]), np.concatenate([hi[fh], -lo[fl]])
        t0 = time.perf_counter()
        st = clarabel.DefaultSettings()
        st.verbose = False
        sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), c, sp.csc_matrix(G), h,
                                     [clarabel.NonnegativeConeT(len(h))], st).solve()
        times.append((time.perf_counter() - t0) * 1e6)
        taus.append(pb.M @ np.array(sol.x) + pb.b if str(sol.status) == "Solved" else None)
    out["clarabel"], out["_tau_clarabel"] = {"solve_us": stats(times)}, taus

    env = gp.Env(params={"OutputFlag": 0})

    def persistent(params):
        """One Gurobi model for every QP: bounds, coefficients, right-hand sides and the
        objective updated per QP (not timed), optimize() timed."""
        mdl = gp.Model(env=env)
        for k, v in params.items():
            mdl.setParam(k, v)
        x = mdl.addMVar(n, lb=-gp.GRB.INFINITY, ub=gp.GRB.INFINITY)
        nr = 2 * n + m
        cons = mdl.addMConstr(np.ones((nr, n)), x, "<", np.zeros(nr)).tolist()
        xs = x.tolist()
        times, taus = [], []
        for pb, w in problems:
            H, c, A, lo, hi = dense(pb, w, dt)
            G = np.vstack([A[n:2 * n], -A[n:2 * n], A[2 * n:]])
            h = np.concatenate([hi[n:2 * n], -lo[n:2 * n], hi[2 * n:]])
            x.LB, x.UB = np.maximum(lo[:n], -1e20), np.minimum(hi[:n], 1e20)
            for i, con in enumerate(cons):
                for j, xj in enumerate(xs):
                    mdl.chgCoeff(con, xj, G[i, j])
                con.RHS = min(h[i], 1e20)
            mdl.setMObjective(0.5 * H, c, 0.0, sense=gp.GRB.MINIMIZE)
            mdl.update()
            t0 = time.perf_counter()
            mdl.optimize()
            times.append((time.perf_counter() - t0) * 1e6)
            taus.append(pb.M @ x.X + pb.b if mdl.Status == gp.GRB.OPTIMAL else None)
        return times, taus

    log("(b) Gurobi, one persistent model")
    t, taus = persistent({})
    out["gurobi_persistent"], out["_tau_gurobi"] = {"solve_us": stats(t)}, taus
    log("(b) exact reference: Gurobi's active set, its KKT system solved and certified")
    _, seeds = persistent({"Method": 1, "OptimalityTol": 1e-9, "FeasibilityTol": 1e-9})
    ref = [None if x is None else kkt_reference(pb, w, dt, x) for (pb, w), x in zip(problems, seeds)]
    out["reference_certified"] = sum(r is not None for r in ref)
    for name in ("ours_osqp", "ours_daqp", "osqp_scratch", "clarabel", "gurobi_persistent"):
        key = {"ours_osqp": "_tau_osqp", "ours_daqp": "_tau_daqp", "osqp_scratch": "_tau_osqp_scratch",
               "clarabel": "_tau_clarabel", "gurobi_persistent": "_tau_gurobi"}[name]
        diffs = [float(np.max(np.abs(a - b))) for a, b in zip(out.pop(key), ref) if a is not None and b is not None]
        out[name]["max_tau_diff_vs_reference_Nm"] = max(diffs) if diffs else None
        out[name]["compared"] = len(diffs)
    g = out["gurobi_persistent"]["solve_us"]["p50"]
    for name in ("ours_osqp", "ours_daqp", "osqp_scratch", "clarabel", "gurobi_persistent"):
        out[name]["speedup_vs_gurobi"] = g / out[name]["solve_us"]["p50"]
    out["qps"] = len(problems)
    return out


# -- (e) pairs, (f) whole arm ---------------------------------------------------------------------
PAIR_LAYOUTS = {1: (1, 1), 8: (2, 4), 40: (5, 8), 100: (10, 10)}   # pairs: (safety points, obstacles)
IDLE_S, IDLE_TICKS = 2e-4, 2500   # (a): the tick after 200 µs asleep, as between a node's states
# (f): its p99 moved between 1.05 and 1.75 ms from one 10 s replay to the next on this VM (bursts
# of wall time): three replays, pooled, for a steadier estimate
WHOLE_ARM_REPEATS = 3
FRAMES = ["lwr_ee", "lwr_link_7", "lwr_link_6", "lwr_link_5", "lwr_link_4", "lwr_link_3"]


def pairs_config(base, points: int, obstacles: int):
    frames = [FRAMES[i % len(FRAMES)] for i in range(points)]
    offsets = [v for i in range(points) for v in (0.0, 0.0, 0.02 * (i // len(FRAMES)))]
    names = [f"obstacle_{j}" for j in range(obstacles)]
    return base.replace({"safety.frames": frames, "safety.control_points_m": offsets,
                         "obstacles.names": names, "obstacles.topics": names,
                         "obstacles.radii_m": [0.05] * obstacles,
                         "obstacles.max_speed_m_s": [2.0] * obstacles,
                         "obstacles.max_acceleration_m_s2": [10.0] * obstacles,
                         "obstacles.initial_positions_m": [], "obstacles.effective_mass_kg": []},
                        allow_read_only=True)


PAIRS_SPEED_FRACTION = 0.05   # (e): slow states, obstacles in the working and free zones, so that
PAIRS_ZONES = ("working", "free")   # most ticks are feasible: the nominal path's cost per pair


def pairs_scaling(base, ticks: int, seed: int) -> dict:
    out = {}
    for n, (f, o) in PAIR_LAYOUTS.items():
        cfg = random_state_config(pairs_config(base, f, o).replace({"solver.backend": DEFAULT_BACKEND}))
        log(f"(e) {n} pairs ({f} points × {o} obstacles), {ticks} random states")
        out[str(n)] = replay(cfg, random_zone_inputs(cfg, ticks, seed, PAIRS_SPEED_FRACTION,
                                                     zone_set=PAIRS_ZONES))
    return out


def whole_arm(seconds: float, occluded_from_s: float | None = None) -> dict:
    """(f): the whole-arm tick of human_reaches_in, recorded closed loop, replayed per backend.
    `occluded_from_s`: the person's keypoints published as NaN from then on (their tracks go
    stale: conservative rows); the relaxed and the conservative ticks are reported apart."""
    scn = load_scenario("human_reaches_in", seconds)
    if occluded_from_s is not None:
        every = range(scn.controller["human.keypoint_count"])
        scn = dataclasses.replace(scn, human=HumanSource(scn.human, occlude=lambda t: every if t >= occluded_from_s
                                                         else ()))
    calls, closed = record_inputs(scn)
    lg = closed["log"]
    near = np.any(np.isfinite(lg["distance"]) & (lg["distance"] <= scn.controller["safety.d_max_m"]), axis=1)
    out = {"links": len(ctl.SafetyController(scn.controller).arm.geometry.names),
           "segments": len(scn.controller["human.segment_names"]), "ticks_within_d_max": int(near.sum())}
    for backend in ("osqp", "daqp"):
        cfg = scn.controller.replace({"solver.backend": backend})
        log(f"(f) whole arm, {backend}: {WHOLE_ARM_REPEATS} replays of {len(near)} ticks, pooled")
        timer = _Timer()
        for _ in range(WHOLE_ARM_REPEATS):
            timer.extend(_replay(cfg, calls))
        out[backend] = {"all": timer.result(), "within_d_max": timer.result(np.tile(near, WHOLE_ARM_REPEATS)),
                        "relaxed": timer.result(np.array(timer.outcomes) == Outcome.RELAXED),
                        "conservative": timer.result(np.array(timer.conservative, bool))}
    out["repeats"] = WHOLE_ARM_REPEATS
    return out


# -- the run ----------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000, help="ticks for (a), closed loop and random (default 20000)")
    ap.add_argument("--qps", type=int, default=2000, help="captured QPs for (b) (default 2000)")
    ap.add_argument("--pair-ticks", type=int, default=3000, help="random states per pair count in (e)")
    ap.add_argument("--lockstep-s", type=float, default=10.0, help="simulated seconds per lockstep run in (c)")
    ap.add_argument("--realtime-s", type=float, default=60.0, help="seconds of the 1 kHz real-time run in (d)")
    ap.add_argument("--whole-arm-s", type=float, default=10.0, help="simulated seconds of human_reaches_in in (f)")
    ap.add_argument("--floor-s", type=float, default=30.0, help="wall seconds of each no-work-controller run in (g)")
    ap.add_argument("--skip-ros", action="store_true", help="skip (c), (d) and (g)")
    ap.add_argument("--seed", type=int, default=20151001)
    ap.add_argument("--out", type=Path, default=RESULTS, help=f"results file (default {RESULTS.relative_to(ROOT)})")
    ap.add_argument("--readme", action="store_true",
                    help="measure nothing: write the README's performance section from the results file")
    a = ap.parse_args(argv)
    if a.readme:
        res = json.loads(a.out.read_text())
        summary(res)          # the top-level keys again, for today's default backend
        a.out.write_text(json.dumps(res, indent=1) + "\n")
        return write_readme(res)
    res = {"machine": machine()}
    t_start = time.monotonic()
    dt = 1e-3
    scn = load_scenario("nearby_constrained", a.ticks * dt)
    log(f"(a) closed loop nearby_constrained, {a.ticks} ticks (recording the controller's inputs)")
    calls, _ = record_inputs(scn)
    rnd_cfg = random_state_config(scn.controller)
    rnd = random_zone_inputs(rnd_cfg, a.ticks, a.seed)
    res["tick"] = {}
    for backend in ("osqp", "daqp"):
        cfg = scn.controller.replace({"solver.backend": backend})
        log(f"(a) replay, {backend}")
        res["tick"][backend] = {"nearby_constrained": replay(cfg, calls),
                                "random_zones": replay(random_state_config(cfg), rnd)}
    computes = np.cumsum([kind == "compute" for kind, _ in calls])
    n_idle = int(np.searchsorted(computes, IDLE_TICKS)) + 1      # the calls up to the IDLE_TICKS-th tick
    log(f"(a) replay, {DEFAULT_BACKEND}, sleeping {IDLE_S * 1e6:.0f} µs before each tick (as in a node)")
    res["tick_idle"] = {"idle_s": IDLE_S, "backend": DEFAULT_BACKEND,
                        **replay(scn.controller.replace({"solver.backend": DEFAULT_BACKEND}), calls[:n_idle],
                                 idle_s=IDLE_S)}
    every = max(1, a.ticks // a.qps)
    log(f"(b) capturing every {every}th QP of both replays")
    res["solvers"] = solver_comparison(capture_qps(scn.controller, calls, every), dt)
    log("(b) the same on the random states' QPs")
    res["solvers_random"] = solver_comparison(capture_qps(rnd_cfg, rnd, every), dt)
    res["pairs"] = pairs_scaling(scn.controller, a.pair_ticks, a.seed)
    res["whole_arm"] = whole_arm(a.whole_arm_s)
    if not a.skip_ros:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            other = OTHER_EXECUTOR
            other_file = params_file(work, other, **{"ros.executor": other})
            log(f"(c) lockstep over DDS, {a.lockstep_s} s, no recorder")
            res["lockstep"] = {"executor": DEFAULT_EXECUTOR, "no_recorder": lockstep_rate(a.lockstep_s, None)}
            log(f"(c) lockstep over DDS, {a.lockstep_s} s, with the recorder")
            res["lockstep"]["recorder"] = lockstep_rate(a.lockstep_s, work / "lockstep_bag")
            log(f"(c) lockstep over DDS, {a.lockstep_s} s, no recorder, ros.executor: {other}")
            res["lockstep"]["no_recorder_other_executor"] = {"executor": other,
                                                             **lockstep_rate(a.lockstep_s, None, other_file)}
            log(f"(d) real time at 1 kHz, {a.realtime_s} s")
            res["realtime"] = realtime_run(a.realtime_s, work)
            log(f"(d) real time at 1 kHz, {a.realtime_s} s, ros.executor: {other}")
            res["realtime_other_executor"] = realtime_run(a.realtime_s, work, executor=other)
            log(f"(d) real time at 1 kHz, {a.realtime_s} s, no recorder (nothing judged: no bag)")
            res["realtime_no_recorder"] = realtime_run(a.realtime_s, work, record=False)
            from bench_composed import composed_section  # noqa: PLC0415
            log("(h) the loop in the robot's process (control_node), and (d') DDS real time by period")
            res["composed"] = {"machine": machine(), **composed_section(a.realtime_s, 15.0, 20.0, 25.0)}
            log(f"(g) the floor: sim node and a no-work controller, lockstep, {a.floor_s} s wall")
            res["floor"] = {"lockstep": floor_run(a.floor_s, work, realtime=False)}
            log(f"(g) the floor: sim node and a no-work controller, real time 1 kHz, {a.floor_s} s wall")
            res["floor"]["realtime"] = floor_run(a.floor_s, work, realtime=True)
            res["floor"]["round_trip"] = []
            for kind in (DEFAULT_EXECUTOR, OTHER_EXECUTOR):
                log(f"(g) the bare round trip: two minimal rclpy nodes, ping-pong at 1 kHz, {kind}, {a.floor_s} s")
                res["floor"]["round_trip"].append(round_trip(a.floor_s, kind))
    res["wall_s"] = time.monotonic() - t_start
    a.out.write_text(json.dumps(res, indent=1) + "\n")    # the measurements first, whatever follows
    summary(res)
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(targets_table(res) + "\n\n" + table(res))
    log(f"wrote {a.out}")
    return 0


def summary(res: dict) -> None:
    """The keys the README and the issue name, at the top level of results.json."""
    default = DEFAULT_BACKEND
    tk = res["tick"][default]["nearby_constrained"]
    res["default_backend"] = default
    res["tick_p50_us"], res["tick_p99_us"] = tk["tick_us"]["p50"], tk["tick_us"]["p99"]
    sv = res["solvers"][f"ours_{default}"]
    res["solve_p50_us"], res["solve_p99_us"] = sv["solve_us"]["p50"], sv["solve_us"]["p99"]
    res["solve_speedup_vs_gurobi"] = sv["speedup_vs_gurobi"]
    res["max_tau_diff_vs_reference_Nm"] = sv["max_tau_diff_vs_reference_Nm"]
    res["pairs_tick_p99_us"] = {k: v["tick_us"]["p99"] for k, v in res["pairs"].items()}
    res["whole_arm_tick_p99_us"] = res["whole_arm"][default]["within_d_max"]["tick_us"]["p99"]
    status = dict.fromkeys(("solved", "yielding", "relaxed", "fallback"), 0)
    for b in res["tick"].values():
        for r in b.values():
            for k, v in r["ticks_by_status"].items():
                status[k] = status.get(k, 0) + v
    res["ticks_by_status"] = status
    if "lockstep" in res:
        res["lockstep_steps_per_s"] = res["lockstep"]["no_recorder"]["steps_per_s"]
        res["lockstep_recorder_steps_per_s"] = res["lockstep"]["recorder"]["steps_per_s"]
    from bench_composed import summary as composed_summary  # noqa: PLC0415
    composed_summary(res)
    if "realtime" in res:
        rt = res["realtime"]
        res["realtime_held_fraction"] = rt["held_or_braked_fraction"]
        res["realtime_latency_p99_us"] = rt["latency_us"].get("p99")
        res["realtime_max_energy_excess_solved_J"] = rt.get("max_energy_excess_solved_J")


TARGETS = [  # (key in results.json, label, target, met(value)) — the performance issue's table
    ("tick_p99_us", "tick p99, nearby_constrained, default backend [µs]", "≤ 250", lambda v: v <= 250),
    ("solve_p99_us", "solve p99, default backend, nearby_constrained's QPs [µs]", "≤ 100", lambda v: v <= 100),
    ("max_tau_diff_vs_reference_Nm", "τ against the exact reference, same QPs [N·m]", "≤ 1e-6", lambda v: v <= 1e-6),
    ("solve_speedup_vs_gurobi", "speed-up vs Gurobi, persistent model (median)", "≥ 5×", lambda v: v >= 5),
    ("lockstep_steps_per_s", "lockstep over DDS, no recorder [steps/s]", "≥ 1000", lambda v: v >= 1000),
    ("realtime_held_fraction", "real time 1 kHz: held or braked steps", "≤ 1 %", lambda v: v <= 0.01),
    ("realtime_latency_p99_us", "real time 1 kHz: command latency p99 [µs]", "≤ 800", lambda v: v <= 800),
    ("realtime_max_energy_excess_solved_J", "real time 1 kHz: energy excess on solved ticks [J]", "≤ 1e-4",
     lambda v: v <= 1e-4),
    ("pairs_40_tick_p99_us", "40 pairs, tick p99 [µs]", "≤ 1000", lambda v: v <= 1000),
    ("whole_arm_tick_p99_us", "whole-arm tick p99, person within d_max [µs] (the whole-arm issue's target)", "≤ 1500",
     lambda v: v <= 1500),
    ("whole_arm_tick_p99_us", "whole-arm tick p99, person within d_max [µs] (the performance issue's target)", "≤ 500",
     lambda v: v <= 500),
    ("fallback_ticks", "fallback ticks in the benchmarked runs", "0", lambda v: v == 0),
]


def targets_table(res: dict) -> str:
    vals = dict(res)
    vals["pairs_40_tick_p99_us"] = res["pairs_tick_p99_us"].get("40")
    vals["fallback_ticks"] = res["ticks_by_status"]["fallback"]
    L = ["| metric | target | measured | met |", "|---|---|---|---|"]
    for key, label, target, ok in TARGETS:
        v = vals.get(key)
        shown = "not measured" if v is None else (f"{100 * v:.2f} %" if key == "realtime_held_fraction" else
                                                   f"{v:.2g}" if abs(v) < 0.01 or abs(v) >= 1e5 else f"{v:.0f}"
                                                   if abs(v) >= 10 else f"{v:.1f}")
        L.append(f"| {label} | {target} | {shown} | {'' if v is None else 'yes' if ok(v) else '**no**'} |")
    L.append(f"\nDefault backend: `solver.backend: {res.get('default_backend', DEFAULT_BACKEND)}`.")
    return "\n".join(L)


def write_readme(res: dict) -> int:
    from energy_safety_controller.params import replace_block  # noqa: PLC0415
    readme = ROOT / "README.md"
    from bench_composed import readme_table  # noqa: PLC0415
    body = targets_table(res) + "\n\n" + table(res) + "\n\n" + readme_table(res)
    readme.write_text(replace_block(readme.read_text(), "performance", body))
    log(f"wrote the performance section of {readme}")
    return 0


def _f(v, fmt="{:.0f}"):
    return "—" if v is None else fmt.format(v)


def table(res: dict) -> str:
    """The performance table (markdown), from results.json alone."""
    m = res["machine"]
    L = [f"Measured by `make bench` on {m['cpu']}, {m['cores']} cores, Python {m['python']}, {m['date']} "
         f"(load average at start {m['load_average_at_start'][0]:.2f}); median / p99 / max.", ""]
    L += ["| (a) controller tick, state → τ [µs] | backend | ticks | tick | model | rows | assembly | solve | telemetry |",
          "|---|---|---|---|---|---|---|---|---|"]
    for backend, runs in res["tick"].items():
        for name, r in runs.items():
            s = r["sections_us"]
            L.append(f"| {name} | {backend} | {r['tick_us']['n']} | "
                     f"{_f(r['tick_us']['p50'])} / {_f(r['tick_us']['p99'])} / {_f(r['tick_us']['max'])} | "
                     + " | ".join(f"{_f(s[k]['p50'])} / {_f(s[k]['p99'])}" for k in SECTIONS) + " |")
    if "tick_idle" in res:
        r = res["tick_idle"]
        s = r["sections_us"]
        L.append(f"| nearby_constrained, asleep {r['idle_s'] * 1e6:.0f} µs before each tick (as in a node) | "
                 f"{r['backend']} | {r['tick_us']['n']} | "
                 f"{_f(r['tick_us']['p50'])} / {_f(r['tick_us']['p99'])} / {_f(r['tick_us']['max'])} | "
                 + " | ".join(f"{_f(s[k]['p50'])} / {_f(s[k]['p99'])}" for k in SECTIONS) + " |")
    names = {"ours_osqp": "ours, OSQP (set up once, updated, warm start)", "ours_daqp": "ours, DAQP",
             "osqp_scratch": "OSQP rebuilt each QP", "clarabel": "Clarabel (built each QP)",
             "gurobi_persistent": "Gurobi, one persistent model (optimize only)"}
    for key, what in (("solvers", "nearby_constrained"), ("solvers_random", "random states")):
        sv = res[key]
        L += ["", f"| (b) solver, the same {sv['qps']} QPs of {what} ({sv.get('reference_certified', 0)} with a "
              "certified exact reference) | solve [µs] | speed-up vs Gurobi (median) | max τ diff vs exact [N·m] |",
              "|---|---|---|---|"]
        for k, label in names.items():
            r = sv[k]
            L.append(f"| {label} | {_f(r['solve_us']['p50'])} / {_f(r['solve_us']['p99'])} / "
                     f"{_f(r['solve_us']['max'])} | {r['speedup_vs_gurobi']:.1f}× | "
                     f"{_f(r['max_tau_diff_vs_reference_Nm'], '{:.1e}')} |")
        L.append(f"| ours, whole `TorqueQP.solve` (validation, assembly, solve, verification), OSQP | "
                 f"{_f(sv['ours_osqp']['torque_qp_us']['p50'])} / {_f(sv['ours_osqp']['torque_qp_us']['p99'])} | | |")
    L += ["", f"| (e) pairs (points × obstacles), default backend, random states at ≤ {PAIRS_SPEED_FRACTION:.0%} of the velocity "
          f"limits, obstacles in the {' and '.join(PAIRS_ZONES)} zones | tick p50 / p99 [µs] | solved / relaxed |",
          "|---|---|---|"]
    for k, r in res["pairs"].items():
        f, o = PAIR_LAYOUTS[int(k)]
        st = r["ticks_by_status"]
        L.append(f"| {k} ({f} × {o}) | {_f(r['tick_us']['p50'])} / {_f(r['tick_us']['p99'])} | "
                 f"{st['solved']} / {st['relaxed']} |")
    wa = res["whole_arm"]
    L += ["", f"| (f) whole arm: {wa['links']} collision objects × {wa['segments']} segments, "
          f"{wa.get('repeats', 1)} replays of human_reaches_in pooled | backend | tick [µs] |", "|---|---|---|"]
    for backend in ("osqp", "daqp"):
        for sel in ("all", "within_d_max"):
            r = wa[backend][sel]["tick_us"]
            L.append(f"| {sel.replace('_', ' ')} ({r['n']} ticks) | {backend} | {_f(r['p50'])} / {_f(r['p99'])} / {_f(r['max'])} |")
    if "lockstep" in res:
        ls = res["lockstep"]
        L += ["", "| (c) lockstep over DDS (sim, controller, obstacle node: separate processes) | steps/s |",
              "|---|---|", f"| no recorder, `ros.executor: {ls.get('executor')}` (default) | {_f(ls['no_recorder']['steps_per_s'])} |",
              f"| with the bag recorder, {ls.get('executor')} | {_f(ls['recorder']['steps_per_s'])} |"]
        if "no_recorder_other_executor" in ls:
            o = ls["no_recorder_other_executor"]
            L.append(f"| no recorder, `ros.executor: {o['executor']}` | {_f(o['steps_per_s'])} |")
    runs = [res[k] for k in ("realtime", "realtime_other_executor", "realtime_no_recorder") if k in res]
    if runs:
        rt0 = runs[0]
        L += ["", f"| (d) real time over DDS, {rt0['period_s'] * 1e3:.0f} ms period, {rt0['seconds']:.0f} s | "
              + " | ".join(f"`{r['executor']}`" + (" (default)" if r is rt0 else "")
                           + ("" if r.get("recorder", True) else ", no recorder") for r in runs) + " |",
              "|---" * (len(runs) + 1) + "|"]
        cells = {
            "steps (held / braked)": [f"{r['steps']} ({r['steps_held']} / {r['steps_braked']})" for r in runs],
            "held or braked": [f"{_f(None if r['held_or_braked_fraction'] is None else 100 * r['held_or_braked_fraction'], '{:.2f}')} %"
                               for r in runs],
            "command latency (state published → command received) p50 / p99 / max [µs]":
                [f"{_f(r['latency_us'].get('p50'))} / {_f(r['latency_us'].get('p99'))} / {_f(r['latency_us'].get('max'))}"
                 for r in runs],
            "energy excess on solved ticks, judged in a replica from the bag [J]":
                [_f(r.get("max_energy_excess_solved_J"), "{:.1e}") if r.get("recorder", True) else "no bag"
                 for r in runs],
            "energy excess after a held or braked step (not the tick's answer) [J]":
                [_f(r.get("max_energy_excess_not_applied_J"), "{:.1e}") if r.get("recorder", True) else "no bag"
                 for r in runs]}
        L += [f"| {k} | " + " | ".join(v) + " |" for k, v in cells.items()]
    if "floor" in res:
        fl, ls, rt = res["floor"], res.get("lockstep", {}), res.get("realtime_no_recorder", {})
        lk, frt = fl["lockstep"], fl["realtime"]

        def held(r):
            v = r.get("held_or_braked_fraction")
            return "—" if v is None else f"{100 * v:.2f} %"

        def lat(r):
            la = r.get("latency_us", {})
            return f"{_f(la.get('p50'))} / {_f(la.get('p99'))} / {_f(la.get('max'))}"
        L += ["", "| (g) the floor over DDS: the sim node against a controller that does no work "
              "(bench/null_controller.py), no recorder | no-work controller | ours (from (c), (d)) |",
              "|---|---|---|",
              f"| lockstep [steps/s] | {_f(lk['steps_per_s'])} | {_f(ls.get('no_recorder', {}).get('steps_per_s'))} |",
              f"| lockstep: command latency p50 / p99 / max [µs] | {lat(lk)} | — |",
              f"| real time 1 kHz: held or braked steps | {held(frt)} | {held(rt)} |",
              f"| real time 1 kHz: command latency p50 / p99 / max [µs] | {lat(frt)} | {lat(rt)} |"]
        rtts = [r for r in fl.get("round_trip", []) if "round_trip_us" in r]
        if rtts:
            L += ["", "| (g) the bare round trip: two minimal rclpy nodes (bench/round_trip.py), ping-pong at "
                  f"{rtts[0]['rate_hz']:.0f} Hz, no sim, no work | " + " | ".join(f"`{r['executor']}`" for r in rtts) + " |",
                  "|---" * (len(rtts) + 1) + "|",
                  "| round trip p50 / p90 / p99 / max [µs] | " + " | ".join(
                      "{} / {} / {} / {}".format(*(_f(r["round_trip_us"][k]) for k in ("p50", "p90", "p99", "max")))
                      for r in rtts) + " |",
                  "| round trips over 800 µs / over 1 ms | " + " | ".join(
                      f"{100 * r['over_800_us_fraction']:.1f} % / {100 * r['over_1_ms_fraction']:.1f} %" for r in rtts) + " |"]
    st = res["ticks_by_status"]
    L += ["", f"Ticks by status over (a): {st['solved']} solved, {st['relaxed']} relaxed, {st['fallback']} fallback. "
          f"Whole bench: {res['wall_s'] / 60:.1f} min."]
    return "\n".join(L)


if __name__ == "__main__":
    sys.exit(main())
