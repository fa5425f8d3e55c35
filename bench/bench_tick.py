"""Tick and QP-solve timings, measured side by side in one run (median and p99).

Captures the QPs of a closed-loop run (nearby_constrained, the energy constraint active), then
solves the same sequence with OSQP (ours: fixed sparsity, warm start), Clarabel, DAQP and Gurobi,
all in q̈ space with the same cost and rows. Prints measured figures only.
"""
from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from energy_safety_controller.experiments import load_scenario  # noqa: E402
from energy_safety_controller.qp import TorqueQP  # noqa: E402
from energy_safety_controller.simulation import run  # noqa: E402


def capture(duration: float):
    scn = load_scenario("nearby_constrained", duration)
    tick_us = run(scn, progress=False)["tick_us"]  # clean run: the tick as the controller sees it
    problems = []
    import energy_safety_controller.qp as qpmod
    orig = qpmod.TorqueQP.solve

    def spy(self, pb, w):
        problems.append((copy.deepcopy(pb), w))
        return orig(self, pb, w)

    qpmod.TorqueQP.solve = spy
    try:
        run(scn, progress=False)  # the same run again, capturing each tick's QP
    finally:
        qpmod.TorqueQP.solve = orig
    return problems, tick_us


DT = 1e-3  # control period of the captured scenario [s]


def dense(pb, w):
    """(H, c, A, lo, hi) of the hard QP in q̈: min ½q̈ᵀHq̈ + cᵀq̈, lo ≤ A q̈ ≤ hi."""
    n = len(pb.b)
    QtJ = w.task[:, None] * pb.J
    MQr = pb.M * w.torque[None, :]
    H = pb.J.T @ QtJ + w.epsilon * (MQr @ pb.M) + w.damping_weight * np.eye(n)
    c = -QtJ.T @ (pb.task_acceleration - pb.task_bias) + w.epsilon * (MQr @ pb.b) + w.damping_weight * w.damping_gain * pb.qd
    A = [np.eye(n), pb.M]
    lo = [pb.joint_lower, -pb.torque_limit - pb.b]
    hi = [pb.joint_upper, pb.torque_limit - pb.b]
    for r in pb.energy_rows:
        if math.isfinite(r.energy_limit_J):
            A.append(r.g[None, :]); lo.append([-np.inf]); hi.append([r.upper(DT)])
    return H, c, np.vstack(A), np.concatenate(lo), np.concatenate(hi)


def time_solver(name, fn, problems):
    times, sols = [], []
    for pb, w in problems:
        t0 = time.perf_counter()
        x = fn(pb, w)
        times.append((time.perf_counter() - t0) * 1e6)
        sols.append(x)
    return np.array(times), sols


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=3.0, help="closed-loop seconds to capture")
    a = ap.parse_args()
    problems, tick_us = capture(a.duration)
    print(f"captured {len(problems)} QPs from {a.duration} s of nearby_constrained", flush=True)

    qp = TorqueQP(7, len(problems[0][0].energy_rows), 1e-3)

    def osqp_ours(pb, w):
        return qp.solve(pb, w).tau

    import clarabel
    import scipy.sparse as sp

    def clarabel_solve(pb, w):
        H, c, A, lo, hi = dense(pb, w)
        fin_hi, fin_lo = np.isfinite(hi) & (hi < 1e19), np.isfinite(lo) & (lo > -1e19)
        G = np.vstack([A[fin_hi], -A[fin_lo]])
        h = np.concatenate([hi[fin_hi], -lo[fin_lo]])
        s = clarabel.DefaultSettings(); s.verbose = False
        sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(H)), c, sp.csc_matrix(G), h,
                                     [clarabel.NonnegativeConeT(len(h))], s).solve()
        return pb.M @ np.array(sol.x) + pb.b

    import daqp
    from ctypes import c_int

    def daqp_solve(pb, w):
        H, c, A, lo, hi = dense(pb, w)
        hi = np.minimum(hi, 1e30); lo = np.maximum(lo, -1e30)
        n = len(c)
        # the first n rows are simple bounds on q̈: DAQP takes them as bounds
        x, fval, flag, info = daqp.solve(H, c, A[n:], hi, lo, np.zeros(len(hi), dtype=c_int))
        return pb.M @ np.asarray(x) + pb.b

    import gurobipy as gp
    env = gp.Env(params={"OutputFlag": 0})

    def gurobi_solve(pb, w):
        H, c, A, lo, hi = dense(pb, w)
        m = gp.Model(env=env)
        x = m.addMVar(len(c), lb=np.maximum(lo[:len(c)], -gp.GRB.INFINITY), ub=np.minimum(hi[:len(c)], gp.GRB.INFINITY))
        m.setObjective(0.5 * x @ H @ x + c @ x)
        rows = A[len(c):]
        m.addConstr(rows @ x <= np.minimum(hi[len(c):], 1e20))
        m.addConstr(rows @ x >= np.maximum(lo[len(c):], -1e20))
        m.optimize()
        return pb.M @ np.array(x.X) + pb.b

    results = {}
    for name, fn in (("osqp (ours, warm)", osqp_ours), ("clarabel", clarabel_solve),
                     ("daqp", daqp_solve), ("gurobi", gurobi_solve)):
        results[name] = time_solver(name, fn, problems)
    ref = results["clarabel"][1]
    print(f"\n{'solver':<20} {'median [us]':>12} {'p99 [us]':>10} {'max |tau - tau_clarabel| [N.m]':>32}")
    for name, (t, sols) in results.items():
        err = max(float(np.max(np.abs(np.asarray(s) - np.asarray(r)))) for s, r in zip(sols, ref))
        print(f"{name:<20} {np.median(t):12.1f} {np.percentile(t, 99):10.1f} {err:32.2e}")
    print(f"{'full tick (ours)':<20} {np.median(tick_us):12.1f} {np.percentile(tick_us, 99):10.1f}"
          f"   (dynamics at q and q̂ + QP + telemetry, {len(tick_us)} ticks)")


if __name__ == "__main__":
    main()
