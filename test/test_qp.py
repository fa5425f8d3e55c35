"""TorqueQP (OSQP, whitened q̈) against an independent τ-space formulation (clarabel, gurobipy)."""
import dataclasses
import math

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.params import Config
from energy_safety_controller.qp import (EnergyRow, QPProblem, QPWeights, StackedRows, TorqueQP,
                                         joint_acceleration_bounds)
from energy_safety_controller.failsafe import Outcome
from energy_safety_controller.safety import Zone

DT = 1e-3
N_STATES = 1000


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


class _Captured(Exception):
    pass


def random_problems(robot, rng, n_states, indicator):
    """QPProblems from random states through the controller's own assembly (all zones, both signs)."""
    out = []
    while len(out) < n_states:
        d_safe = rng.uniform(0.1, 0.8)
        params = {"safety.indicator": indicator,
                  "safety.E_safe_J": float(rng.choice([0.0, rng.uniform(0, 0.05)])),
                  "safety.k_N": rng.uniform(0.1, 2.0), "safety.d_safe_m": d_safe,
                  "safety.d_max_m": d_safe + rng.uniform(0.2, 0.8), "obstacles.radii_m": [0.05],
                  "obstacles.max_speed_m_s": [0.0], "obstacles.max_acceleration_m_s2": [0.0],
                  # the QP under test; the tip pair's row is what the references check
                  "safety.coverage": "points", "safety.frames": ["lwr_ee"], "safety.control_points_m": [0.0] * 3}
        ctrl = SafetyController(Config("controller_node", params))
        q = rng.uniform(robot.position_lower * 0.8, robot.position_upper * 0.8)
        qd = rng.uniform(-0.5, 0.5, 7) * robot.velocity_limit
        robot.update(q, np.zeros(7))
        p = robot.frame_kinematics(robot.frame_id("lwr_ee")).position
        dist = rng.uniform(0.0, params["safety.d_max_m"] + 0.3) + 0.05
        ctrl.set_obstacle("obstacle", p + dist * _unit(rng), 0.0)
        box = {}

        def capture(pb, w, box=box):
            box["pb"], box["w"] = pb, w
            raise _Captured

        ctrl._apply_pending(0.0, q)
        ctrl.qp.solve = capture
        try:
            ctrl.compute(0.0, q, qd)
        except _Captured:
            pass
        pb = box["pb"]
        pb.energy_rows = list(pb.energy_rows)   # as EnergyRow objects: the references and the faults below take rows one by one
        pb.task_acceleration = pb.task_acceleration + rng.normal(0, 5.0, 6)
        zone = Zone(ctrl.last_telemetry.pairs[0].zone)
        out.append((pb, box["w"], zone))
    return out


def tau_space_problem(pb: QPProblem, w, indicator):
    """The QP of eq. 16 s.t. 12-15 in τ, with q̈ = M⁻¹(τ − b), as (P, c, G, h): min ½xᵀPx + cᵀx, Gx ≤ h."""
    Minv = np.linalg.inv(pb.M)
    A_task = pb.J @ Minv                                 # Ẍ = A_task τ + h_task
    h_task = pb.task_bias - A_task @ pb.b
    Qt = np.diag(w.task)
    P = A_task.T @ Qt @ A_task + w.epsilon * np.diag(w.torque) + w.damping_weight * Minv.T @ Minv
    c = (-A_task.T @ Qt @ (pb.task_acceleration - h_task)
         + w.damping_weight * Minv.T @ (w.damping_gain * pb.qd - Minv @ pb.b))
    G = [Minv, -Minv, np.eye(7), -np.eye(7)]
    h = [pb.joint_upper + Minv @ pb.b, -pb.joint_lower - Minv @ pb.b, pb.torque_limit, pb.torque_limit]
    quad = []
    for r in pb.energy_rows:
        if not math.isfinite(r.energy_limit_J):
            continue
        gM = r.g @ Minv
        if indicator == "signed":   # ½ sign(v) m v² ≤ E  ⇔  v ≤ sign(E)√(2|E|/m)  (monotone in v)
            vmax = math.copysign(math.sqrt(2 * abs(r.energy_limit_J) / r.equivalent_mass_kg), r.energy_limit_J)
            G.append(gM[None, :]); h.append(np.array([(vmax - r.a) / DT + gM @ pb.b]))
        else:                       # ½ m (a + δt gᵀq̈)² ≤ E: kept quadratic for the QCQP reference
            quad.append((r, gM))
    G, h = np.vstack(G), np.concatenate(h)
    needed = np.abs(G) @ pb.torque_limit > h  # rows no τ in the torque box can violate are dropped
    needed[14:28] = True                        # (keep the torque box itself)
    return P, c, G[needed], h[needed], quad


def clarabel_reference(pb, w, indicator="signed"):
    P, c, G, h, quad = tau_space_problem(pb, w, indicator)
    h = np.minimum(h, 1e20)
    cones = [clarabel.NonnegativeConeT(len(h))]
    A = G
    b = h
    for r, gM in quad:  # ‖√(m/2)(a + δt gM(τ − b))‖ ≤ √E as a second-order cone
        k = math.sqrt(r.equivalent_mass_kg / 2)
        row0 = np.zeros((1, 7)); rowv = -k * DT * gM[None, :]
        A = np.vstack([A, row0, rowv])
        b = np.concatenate([b, [math.sqrt(r.energy_limit_J)], [k * (r.a - DT * gM @ pb.b)]])
        cones.append(clarabel.SecondOrderConeT(2))
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = s.tol_ktratio = 1e-10
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), c, sp.csc_matrix(A), b, cones, s).solve()
    if str(sol.status) in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
        return None
    assert str(sol.status) in ("Solved", "AlmostSolved"), sol.status
    return polished(P, c, G, h, quad, pb, np.array(sol.x), np.array(sol.z)[:len(h)])


def polished(P, c, G, h, quad, pb, x, z, tol=1e-9):
    """The reference polished on an active set of its linear rows: the rows its duals `z` load,
    or those `x` meets within 1e-7 … 1e-3 (scaled). Their KKT system is solved exactly and kept
    only where it is a certificate: every row met, every multiplier ≥ 0 and no energy cone
    active (then it is the optimum of the convex QP); else `x` as it is. An interior-point answer
    stops at its gap: on a flat objective (λ_min(P) 2.5e-3 against |f| 9e3, seed 11) that leaves τ
    1.2e-2 N·m from the optimum."""
    scale = np.maximum(1.0, np.abs(h))
    n = len(x)

    def cones_met(y, margin):   # ½ m v² ≤ E − margin of every cone
        return all(0.5 * r.equivalent_mass_kg * (r.a + DT * gM @ (y - pb.b)) ** 2 <= r.energy_limit_J
                   - margin * max(1.0, abs(r.energy_limit_J)) for r, gM in quad)
    if not cones_met(x, 1e-7):
        return x
    slack = (h - G @ x) / scale
    for active in [np.flatnonzero(z > 1e-6 * max(1.0, z.max(initial=0.0)))] + \
            [np.flatnonzero(slack <= t) for t in (1e-7, 1e-5, 1e-3)]:
        Ga = G[active]
        K = np.block([[P, Ga.T], [Ga, np.zeros((len(active), len(active)))]])
        try:
            sol = np.linalg.solve(K, np.concatenate([-c, h[active]]))
        except np.linalg.LinAlgError:       # a degenerate active set
            continue
        y, lam = sol[:n], sol[n:]
        if np.all(G @ y - h <= tol * scale) and np.all(lam >= -tol * max(1.0, np.abs(lam).max(initial=0.0))) \
                and cones_met(y, 0.0):
            return y
    return x


def test_the_polished_reference_is_the_optimum_or_the_answer_as_it_was():
    """min ½‖x − (2, 1)‖² s.t. x₀ ≤ 1: the optimum (1, 1). From a point 1e-6 off with its dual on
    the row, the polish gives the optimum exactly; with that row's sign flipped (x₀ ≥ 1, optimum
    (2, 1), not at the row) a point near (1, 1) has no certificate there and comes back as it was."""
    P, c = np.eye(2), -np.array([2.0, 1.0])
    near = np.array([1.0 - 1e-6, 1.0 + 1e-6])
    assert np.array_equal(polished(P, c, np.array([[1.0, 0.0]]), np.array([1.0]), [], None, near, np.array([1.0])),
                          [1.0, 1.0])
    back = polished(P, c, np.array([[-1.0, 0.0]]), np.array([-1.0]), [], None, near, np.array([1.0]))
    assert np.array_equal(back, near)


GUROBI_PINNED = dict(OutputFlag=0, Threads=1, Method=2, Seed=0, NumericFocus=3, QCPDual=1,
                     BarQCPConvTol=1e-12, BarConvTol=1e-12)
CERTIFIED_N_M = 1e-4   # a reference is used only where its certified distance to the optimum is below this


def _qcqp_data(pb, w):
    """The unsigned QCQP in x = [τ, q̈]: min ½xᵀPx + cᵀx s.t. A_eq x = b_eq (eq. 13), lb ≤ x ≤ ub,
    ½xᵀQᵢx + rᵢᵀx ≤ sᵢ (½ m v² ≤ E with v = a + δt gᵀq̈, scaled by 1/δt for the barrier), and
    F x = f for the rows with E = 0 ({v² ≤ 0} has no interior: it is the plane v = 0)."""
    n = len(pb.b)
    P = np.zeros((2 * n, 2 * n))
    P[:n, :n] = w.epsilon * np.diag(w.torque)
    P[n:, n:] = pb.J.T @ np.diag(w.task) @ pb.J + w.damping_weight * np.eye(n)
    c = np.concatenate([np.zeros(n), -pb.J.T @ (w.task * (pb.task_acceleration - pb.task_bias))
                        + w.damping_weight * w.damping_gain * pb.qd])
    lb = np.concatenate([-pb.torque_limit, np.maximum(pb.joint_lower, -1e5)])  # beyond any torque
    ub = np.concatenate([pb.torque_limit, np.minimum(pb.joint_upper, 1e5)])    # reach: same set
    quad, F, f = [], [], []
    for r in pb.energy_rows:
        if not math.isfinite(r.energy_limit_J):
            continue
        G = np.concatenate([np.zeros(n), r.g])
        if r.energy_limit_J > 0:
            quad.append((2.0 * np.outer(G, G), 2.0 * (r.a / DT) * G,
                         2 * r.energy_limit_J / (r.equivalent_mass_kg * DT * DT) - (r.a / DT) ** 2))
        else:
            F.append(G); f.append(-r.a / DT)
    return dict(P=P, c=c, A_eq=np.hstack([-np.eye(n), pb.M]), b_eq=-pb.b, lb=lb, ub=ub, quad=quad,
                F=np.array(F).reshape(-1, 2 * n), f=np.array(f))


def duality_gap(d, x, y, z, mu, rho_l, rho_u):
    """(f(x) − g, its rounding scale): g the Lagrange dual value at multipliers y, z (free) and
    μ, ρ (≥ 0), a lower bound on the optimum for any such multipliers (weak duality). Computed
    without f's large terms cancelling: f(x) − g = ½(x − x̂)ᵀH(x − x̂) − Σ multiplier·constraint,
    with x̂ the minimiser of the Lagrangian (closed form: H = P + Σμᵢ Qᵢ is positive definite)."""
    H = d["P"] + sum((m * Q for m, (Q, _, _) in zip(mu, d["quad"])), np.zeros_like(d["P"]))
    lin = d["c"] + d["A_eq"].T @ y + d["F"].T @ z + rho_u - rho_l
    for m, (_, r, _) in zip(mu, d["quad"]):
        lin = lin + m * r
    e = x + np.linalg.solve(H, lin)          # x − x̂
    terms = np.concatenate([[0.5 * e @ H @ e], -y * (d["A_eq"] @ x - d["b_eq"]), -z * (d["F"] @ x - d["f"]),
                            [-m * (0.5 * x @ Q @ x + r @ x - s) for m, (Q, r, s) in zip(mu, d["quad"])],
                            -rho_u * (x - d["ub"]), -rho_l * (d["lb"] - x)])
    return float(terms.sum()), float(np.abs(terms).sum())


def certify(d, pb, tau, multipliers, tol=1e-9):
    """Certified bound on ‖τ − τ*‖ [N·m] from dual multipliers: f restricted to q̈ = M⁻¹(τ − b)
    is strongly convex with modulus λ, so ½λ‖τ − τ*‖² ≤ f(τ) − f* ≤ f(τ) − g for a feasible τ
    (inf if τ is not feasible to `tol`, or the gap is negative beyond rounding). The best of
    the multiplier sets given counts."""
    n = len(tau)
    T = np.vstack([np.eye(n), np.linalg.inv(pb.M)])
    x = T @ tau + np.concatenate([np.zeros(n), -np.linalg.solve(pb.M, pb.b)])
    scale = np.maximum(1.0, np.abs(np.concatenate([d["lb"], d["ub"]])))
    viol = [np.max(np.concatenate([d["lb"] - x, x - d["ub"]]) / scale)]
    viol += [(0.5 * x @ Q @ x + r @ x - s) / max(1.0, abs(s)) for Q, r, s in d["quad"]]
    viol += list(np.abs(d["F"] @ x - d["f"]) / np.maximum(1.0, np.abs(d["f"])))
    if max(viol) > tol:
        return math.inf
    lam = np.linalg.eigvalsh(T.T @ d["P"] @ T)[0]
    best = math.inf
    for mult in multipliers:
        gap, size = duality_gap(d, x, *mult)
        rounding = 1e-14 * max(1.0, size)
        if gap >= -rounding:                  # below: a bound above f(τ), τ not feasible after all
            best = min(best, math.sqrt(2.0 * (max(gap, 0.0) + rounding) / lam))
    return best


def gurobi_solve(pb, w):
    """(QCQP data, τ, dual multiplier sets) of the unsigned QCQP (eqs. 3, 11, 13, 16) with τ and
    q̈ both as variables and the quadratic energy constraint kept quadratic, solved by Gurobi (the
    paper's solver), pinned (one thread, barrier, seed, NumericFocus, tolerances); None if
    infeasible, 'inconclusive' if not OPTIMAL."""
    gp = pytest.importorskip("gurobipy")
    d = _qcqp_data(pb, w)
    m = gp.Model()
    for name, value in GUROBI_PINNED.items():
        setattr(m.Params, name, value)
    x = m.addMVar(len(d["c"]), lb=d["lb"], ub=d["ub"])
    eq = m.addConstr(d["A_eq"] @ x == d["b_eq"])
    m.setObjective(0.5 * (x @ d["P"] @ x) + d["c"] @ x)
    qcs = [m.addConstr(0.5 * (x @ Q @ x) + r @ x <= s) for Q, r, s in d["quad"]]
    flat = m.addConstr(d["F"] @ x == d["f"]) if len(d["f"]) else None
    m.optimize()
    if m.Status in (gp.GRB.INFEASIBLE, gp.GRB.INF_OR_UNBD):
        return None
    if m.Status != gp.GRB.OPTIMAL:
        return "inconclusive"
    pi, rc = np.asarray(eq.Pi), np.asarray(x.RC)
    pf = np.asarray(flat.Pi) if flat is not None else np.zeros(0)
    qpi = np.array([float(np.ravel(q.QCPi)[0]) for q in qcs])
    # Gurobi's sign conventions are not needed: every sign choice gives a valid bound; the best counts
    mults = [(sy * pi, sy * pf, np.maximum(sq * qpi, 0.0), np.maximum(sr * rc, 0.0), np.maximum(-sr * rc, 0.0))
             for sy in (-1, 1) for sq in (-1, 1) for sr in (-1, 1)]
    return d, np.array(x.X[:len(pb.b)]), mults


def gurobi_reference(pb, w, certified=CERTIFIED_N_M):
    """Gurobi's τ (gurobi_solve), counted only where it is certified on this machine: its own
    duals bound its distance to the optimum (`certify`) below `certified`; else 'uncertified'.
    At BarQCPConvTol 1e-10 its OPTIMAL answers moved by 6e-3 N·m from an Intel to an AMD
    processor, where the objective is flat (a gap of 5e-7 is that far in τ)."""
    out = gurobi_solve(pb, w)
    if out is None or isinstance(out, str):
        return out
    d, tau, mults = out
    return tau if certify(d, pb, tau, mults) <= certified else "uncertified"


def _check_against(problems, reference, indicator, tol_tau=1e-3, backend="osqp", max_iter=20000):
    qp = TorqueQP(7, len(problems[0][0].energy_rows), DT, indicator=indicator, backend=backend, max_iter=max_iter)
    worst, unsolved, compared, infeasible, mislabelled = 0.0, 0, 0, 0, 0
    worst_excess = -np.inf
    for pb, w, _ in problems:
        res = qp.solve(pb, w)
        unsolved += res.outcome is Outcome.FALLBACK
        assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= pb.torque_limit)
        ref = reference(pb, w)
        if isinstance(ref, str):  # the reference solver gave no verdict (Gurobi: NUMERIC/SUBOPTIMAL)
            continue
        if ref is None:  # the reference finds no τ meeting every constraint
            infeasible += 1
            assert res.outcome is not Outcome.SOLVED, "an infeasible tick reported solved"
            reported = np.max(res.joint_slack) > 0 or np.max(res.energy_slack) > 0
            box_ok = np.all(res.qdd >= pb.joint_lower - 1e-6) and np.all(res.qdd <= pb.joint_upper + 1e-6)
            energy_ok = qp.energy_values(pb, res.qdd)[0] <= 1e-6
            assert reported or (box_ok and energy_ok), "infeasible tick without a reported violation"
            continue
        mislabelled += res.outcome is not Outcome.SOLVED
        compared += 1
        worst = max(worst, float(np.max(np.abs(res.tau - ref))))
        worst_excess = max(worst_excess, float(qp.energy_values(pb, res.qdd)[0]))
    return dict(worst=worst, unsolved=unsolved, compared=compared, infeasible=infeasible,
                worst_excess=worst_excess, feasible_not_solved=mislabelled)


_CLARABEL_CASES = {}   # indicator → (problems, Clarabel's τ for each): one set for both backends


def clarabel_cases(robot, rng, indicator):
    """N_STATES random problems of `indicator` and Clarabel's answer to each, made once (the first
    test's rng: every test's is seeded alike) and checked against by both backends."""
    if indicator not in _CLARABEL_CASES:
        problems = random_problems(robot, rng, N_STATES, indicator)
        for pb, w, _ in problems:    # read-only from here: a solve that wrote into one would raise
            for obj in (pb, w, *pb.energy_rows):
                for v in vars(obj).values():
                    if isinstance(v, np.ndarray):
                        v.flags.writeable = False
        _CLARABEL_CASES[indicator] = (problems, [clarabel_reference(pb, w, indicator) for pb, w, _ in problems])
    return _CLARABEL_CASES[indicator]


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
@pytest.mark.parametrize("indicator,excess_tol", [("signed", 1e-9), ("unsigned", 1e-7)])
def test_qp_matches_clarabel_on_1000_random_states(robot, rng, indicator, excess_tol, backend):
    """Signed: the same linear-constrained QP. Unsigned: the convex QCQP as a SOCP (eq. 3).
    Both backends (solver.backend) against the same reference, solved once."""
    problems, references = clarabel_cases(robot, rng, indicator)
    answers = iter(references)     # _check_against asks for them in the problems' order
    r = _check_against(problems, lambda pb, w: next(answers), indicator, backend=backend)
    print(backend, r)
    assert r["unsolved"] == 0
    assert r["feasible_not_solved"] == 0
    assert r["compared"] >= 0.9 * N_STATES
    assert r["worst"] < 1e-3, f"max |τ_osqp − τ_clarabel| = {r['worst']:.3e} N·m"
    assert r["worst_excess"] <= excess_tol, r["worst_excess"]


@pytest.mark.parametrize("max_iter", [10, 20000])
def test_a_qp_osqp_does_not_solve_is_asked_of_daqp_before_any_row_is_relaxed(robot, rng, max_iter):
    """OSQP capped at 10 iterations ends most ticks unsolved ("maximum iterations reached"); at
    its default it ends a few "inaccurate" (seed 7: primal infeasible inaccurate, 33.7 N·m from
    the optimum; seed 11: maximum iterations). A tick whose rows can all be met is still SOLVED,
    at the reference's τ: the same QP goes to DAQP, exact, before the rows are relaxed."""
    problems = random_problems(robot, rng, 300, "signed")
    r = _check_against(problems, lambda pb, w: clarabel_reference(pb, w, "signed"), "signed",
                       backend="osqp", max_iter=max_iter)
    assert r["unsolved"] == 0 and r["compared"] >= 250
    assert r["feasible_not_solved"] == 0, r
    assert r["worst"] < 1e-3, r


def test_unsigned_qp_matches_gurobi_qcqp_side_by_side(robot, rng):
    """Gurobi (the paper's solver) on the QCQP as is; compared where its answer is OPTIMAL and
    certified by its own duals to within CERTIFIED_N_M of the optimum, on whatever processor."""
    problems = random_problems(robot, rng, 300, "unsigned")
    r = _check_against(problems, gurobi_reference, "unsigned")
    print(r)
    assert r["unsolved"] == 0
    assert r["compared"] >= 50, r  # certified references only (gurobi_reference)
    assert r["worst"] < 1e-3, f"max |τ_osqp − τ_gurobi| = {r['worst']:.3e} N·m"


def test_the_gurobi_certificate_bounds_the_distance_of_a_moved_answer(robot, rng):
    """The certificate is an upper bound: a certified τ moved by 1e-2 N·m is certified no closer
    to the optimum than 1e-2 − CERTIFIED_N_M (or not at all: infeasible)."""
    checked = 0
    for pb, w, _ in random_problems(robot, rng, 60, "unsigned"):
        out = gurobi_solve(pb, w)
        if out is None or isinstance(out, str) or certify(*out[:1], pb, out[1], out[2]) > CERTIFIED_N_M:
            continue
        d, tau, mults = out
        step = rng.normal(size=len(tau))
        moved = tau + 1e-2 * step / np.linalg.norm(step)
        assert certify(d, pb, moved, mults, tol=np.inf) >= 1e-2 - CERTIFIED_N_M
        checked += 1
    assert checked >= 5


def test_random_states_cover_all_zones_and_both_signs(robot, rng):
    problems = random_problems(robot, rng, 300, "signed")
    zones = {z for _, _, z in problems}
    signs = {int(np.sign(pb.energy_rows[0].a)) for pb, _, _ in problems}
    assert zones >= {Zone.SAFE, Zone.WORKING, Zone.FREE}
    assert signs == {-1, 1}


def test_infeasible_braking_uses_energy_slack_and_brakes_at_the_torque_limit(robot):
    """Not enough braking torque: finite, within limits, slack reported, braking maximal."""
    q = np.zeros(7) + 0.3
    qd = np.zeros(7); qd[0] = 1.8
    robot.update(q, qd)
    fk = robot.frame_kinematics(robot.frame_id("lwr_ee"))
    M, b = robot.mass_matrix(q), robot.nonlinear_effects(q, qd)
    n = fk.jacobian[:3] @ qd
    n /= np.linalg.norm(n)
    g = fk.jacobian[:3].T @ n
    row = EnergyRow(g, 5.0, 2.0, 0.0)  # approaching at 5 m/s with E_limit = 0: impossible in 1 ms
    lower, upper = joint_acceleration_bounds(q, qd, DT, robot.position_lower, robot.position_upper,
                                             robot.velocity_limit, np.full(7, 10.0))
    pb = QPProblem(M, b, fk.jacobian, fk.bias_acceleration, np.zeros(6), qd, lower, upper,
                   robot.torque_limit, [row])
    w = QPWeights(np.ones(6), 1e-6, np.ones(7), 1e-4, 10.0)
    res = TorqueQP(7, 1, DT).solve(pb, w)
    assert res.outcome is Outcome.RELAXED and "->" in res.status, res.status
    assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= robot.torque_limit)
    assert res.energy_slack[0] > 0
    assert np.all(res.joint_slack <= 1e-6 * np.maximum(1.0, np.abs(upper)))   # joint limits win
    # the best the torque box and the joint box together allow along n (an LP): the row is
    # relaxed by its least violation (the cascade's 1 % sliver and bisection once allowed 3 %)
    from scipy.optimize import linprog
    Minv = np.linalg.inv(M)
    gM = g @ Minv
    lp = linprog(gM, A_ub=np.vstack([Minv, -Minv]),
                 b_ub=np.concatenate([upper + Minv @ b, -lower - Minv @ b]),
                 bounds=list(zip(-robot.torque_limit, robot.torque_limit)))
    assert lp.status == 0
    least = lp.fun - gM @ b
    span = np.abs(gM) @ robot.torque_limit
    achieved = g @ res.qdd
    assert achieved <= least + 1e-6 * span, (achieved, least, span)
    # and it is a real brake: far below what the task alone would do
    free = -np.abs(gM) @ robot.torque_limit - gM @ b
    assert achieved < 0.5 * least and least >= free - 1e-6


def test_states_beyond_the_joint_limits_give_brake_back_bounds(robot, rng):
    """After a contact the state can be past a limit: l ≤ u always, and the box brings it back."""
    a = np.full(7, 10.0)
    for _ in range(500):
        q = rng.uniform(robot.position_lower - 0.3, robot.position_upper + 0.3)
        qd = rng.uniform(-3, 3, 7) * robot.velocity_limit
        lo, up = joint_acceleration_bounds(q, qd, DT, robot.position_lower, robot.position_upper,
                                           robot.velocity_limit, a)
        assert np.all(lo <= up)
        beyond = q > robot.position_upper
        assert np.all(qd[beyond] + DT * up[beyond] <= 1e-12)          # never further out
        beyond = q < robot.position_lower
        assert np.all(qd[beyond] + DT * lo[beyond] >= -1e-12)


def _valid_problem(robot):
    q = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
    qd = np.full(7, 0.3)
    robot.update(q, qd)
    fk = robot.frame_kinematics(robot.frame_id("lwr_ee"))
    M, b = robot.mass_matrix(q), robot.nonlinear_effects(q, qd)
    lower, upper = joint_acceleration_bounds(q, qd, DT, robot.position_lower, robot.position_upper,
                                             robot.velocity_limit, np.full(7, 10.0))
    row = EnergyRow(fk.jacobian[:3].T @ np.array([1.0, 0, 0]), 0.1, 2.0, 0.05)
    return QPProblem(M, b, fk.jacobian, fk.bias_acceleration, np.zeros(6), qd, lower, upper,
                     robot.torque_limit, [row], 10.0), QPWeights(np.ones(6), 1e-6, np.ones(7), 1e-4, 10.0)


@pytest.mark.parametrize("fault", ["nan_row", "l_gt_u", "nan_task"])
def test_invalid_data_gives_the_brake_never_the_previous_answer(robot, fault):
    from energy_safety_controller.failsafe import brake_torque
    pb, w = _valid_problem(robot)
    qp = TorqueQP(7, 1, DT)
    good = qp.solve(pb, w)
    assert good.outcome is Outcome.SOLVED
    if fault == "nan_row":
        pb.energy_rows[0].a = np.nan
    elif fault == "l_gt_u":
        pb.joint_lower = pb.joint_lower.copy()
        pb.joint_lower[3] = pb.joint_upper[3] + 1.0
    else:
        pb.task_acceleration = np.full(6, np.nan)
    res = qp.solve(pb, w)
    assert res.outcome is Outcome.FALLBACK and "invalid" in res.status
    assert np.allclose(res.tau, brake_torque(pb.M, pb.b, pb.qd, 10.0, pb.torque_limit))
    assert not np.allclose(res.tau, good.tau)
    pb, w = _valid_problem(robot)
    assert qp.solve(pb, w).outcome is Outcome.SOLVED         # and it recovers next tick


def _braking_problem(robot, rows, q=None, qd=None):
    q = np.zeros(7) + 0.3 if q is None else q
    if qd is None:
        qd = np.zeros(7)
        qd[0] = 1.8
    M, b = robot.mass_matrix(q), robot.nonlinear_effects(q, qd)
    robot.update(q, qd)
    fk = robot.frame_kinematics(robot.frame_id("lwr_ee"))
    lower, upper = joint_acceleration_bounds(q, qd, DT, robot.position_lower, robot.position_upper,
                                             robot.velocity_limit, np.full(7, 10.0))
    return QPProblem(M, b, fk.jacobian, fk.bias_acceleration, np.zeros(6), qd, lower, upper,
                     robot.torque_limit, rows), QPWeights(np.ones(6), 1e-6, np.ones(7), 1e-4, 10.0)


def test_one_impossible_row_does_not_relax_a_row_that_can_be_met(robot):
    """Row 1 asks the tip to stop a 5 m/s approach in 1 ms (no torque can); row 2, on the far
    side, bounds how fast it may back off, within what the torque box allows but short of what
    row 1 would like, while the task pulls the tip back through it. Row 2 is met to 1e-6 J; row 1 is relaxed by its least violation given
    row 2 (gᵀq̈ at row 2's bound), not by a factor shared with row 2."""
    q = np.zeros(7) + 0.3
    robot.update(q, np.zeros(7))
    fk = robot.frame_kinematics(robot.frame_id("lwr_ee"))
    n = np.array([0.0, 1.0, 0.0])
    g = fk.jacobian[:3].T @ n
    M = robot.mass_matrix(q)
    gM = g @ np.linalg.inv(M)
    span = np.abs(gM) @ robot.torque_limit                 # gᵀq̈ reaches ± span (less gᵀM⁻¹b)
    impossible = EnergyRow(g, 5.0, 2.0, 0.0)
    # row 2: v₂' = a₂ − δt gᵀq̈ ≤ √(2E₂/m): backing off along −n no faster than 0.6 of the reach
    a2, m2 = -0.2, 3.0
    v2 = a2 + DT * 0.6 * span
    far_side = EnergyRow(-g, a2, m2, 0.5 * m2 * v2 * v2)
    pb, w = _braking_problem(robot, [impossible, far_side], q)
    pb.task_acceleration[:3] = -500.0 * n      # the task pulls the tip back hard, against row 2
    res = TorqueQP(7, 2, DT, backend="daqp").solve(pb, w)
    assert res.outcome is Outcome.RELAXED, res.status
    excess = TorqueQP(7, 2, DT).energy_values(pb, res.qdd)
    assert excess[1] <= 1e-6, f"the row that can be met exceeds its limit by {excess[1]:.3e} J"
    assert res.energy_slack[1] <= 1e-6
    # row 1's least violation given row 2: gᵀq̈ as low as row 2 lets it be (or the box: an LP)
    from scipy.optimize import linprog
    Minv = np.linalg.inv(pb.M)
    gMb = gM @ pb.b
    A_ub = np.vstack([Minv, -Minv, (-DT * gM)[None, :]])
    b_ub = np.concatenate([pb.joint_upper + Minv @ pb.b, -pb.joint_lower - Minv @ pb.b,
                           [math.sqrt(2 * far_side.energy_limit_J / m2) - a2 - DT * gMb]])
    lp = linprog(gM, A_ub=A_ub, b_ub=b_ub, bounds=list(zip(-pb.torque_limit, pb.torque_limit)))
    assert lp.status == 0
    assert g @ res.qdd <= lp.fun - gMb + 1e-6 * span, (g @ res.qdd, lp.fun - gMb)


def _clarabel_qp(P, c, A, b, k_eq=0):
    """min ½xᵀPx + cᵀx s.t. A x ≤ b (Clarabel): x, or None if infeasible."""
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = s.tol_ktratio = 1e-11
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), c, sp.csc_matrix(A), b,
                                 [clarabel.NonnegativeConeT(len(b))], s).solve()
    if "Infeasible" in str(sol.status):
        return None
    if str(sol.status) in ("InsufficientProgress", "NumericalError"):   # stopped short of its tolerances: no verdict
        raise NoVerdict(f"Clarabel: {sol.status} (residuals {sol.r_prim:.1e}, {sol.r_dual:.1e})")
    assert str(sol.status) in ("Solved", "AlmostSolved"), sol.status
    return np.array(sol.x)


class NoVerdict(Exception):
    """The reference solver stopped without a solution to compare with (as Gurobi's NUMERIC)."""


def lexicographic_reference(pb, w):
    """The relaxation's definition, stage by stage in τ with Clarabel (relaxation.py's doc):
    joint slacks, then the energy rows beyond the torque box with the others hard (all of them
    if those conflict), each stage min ½‖s‖² with the stages above fixed; then the task QP."""
    n, T = 7, pb.torque_limit
    Minv = np.linalg.inv(pb.M)
    box_A, box_b = np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([T, T])
    # q̇' = q̇ + δt M⁻¹(τ − b) ≤ q̇ + δt u, ≥ q̇ + δt l  (rows in rad/s)
    J_A = np.vstack([DT * Minv, -DT * Minv])
    J_b = np.concatenate([DT * (pb.joint_upper + Minv @ pb.b), -DT * (pb.joint_lower + Minv @ pb.b)])
    act = [r for r in pb.energy_rows if math.isfinite(r.energy_limit_J)]
    E_A = np.array([DT * (r.g @ Minv) for r in act]).reshape(-1, n)    # v' = a + δt gᵀM⁻¹(τ − b)
    E_b = np.array([math.copysign(math.sqrt(2 * abs(r.energy_limit_J) / r.equivalent_mass_kg), r.energy_limit_J)
                    - r.a + DT * (r.g @ Minv @ pb.b) for r in act])

    def stage(hard_A, hard_b, soft_A, soft_b):
        k = len(soft_b)
        P = np.zeros((n + k, n + k)); P[n:, n:] = np.eye(k)
        A = np.vstack([np.hstack([hard_A, np.zeros((len(hard_b), k))]), np.hstack([soft_A, -np.eye(k)]),
                       np.hstack([np.zeros((k, n)), -np.eye(k)])])
        x = _clarabel_qp(P, np.zeros(n + k), A, np.concatenate([hard_b, soft_b, np.zeros(k)]))
        return None if x is None else np.maximum(x[n:], 0.0)

    s_J = stage(box_A, box_b, np.zeros((0, n)), np.zeros(0))   # the box alone is always feasible
    s_J = stage(box_A, box_b, J_A, J_b)
    if s_J.max(initial=0.0) <= 1e-6 and _solves(np.eye(n), np.zeros(n), np.vstack([box_A, J_A]),
                                                np.concatenate([box_b, J_b])) is not None:
        s_J = np.zeros_like(s_J)   # the joint rows are met in the box: an interior point leaves ~5e-7 rad/s
    J_b = J_b + s_J
    impossible = -(np.abs(E_A) @ T) > E_b
    s_E = np.zeros(len(E_b))
    sub = stage(np.vstack([box_A, J_A, E_A[~impossible]]), np.concatenate([box_b, J_b, E_b[~impossible]]),
                E_A[impossible], E_b[impossible])
    if sub is None:
        s_E = stage(np.vstack([box_A, J_A]), np.concatenate([box_b, J_b]), E_A, E_b)
    else:
        s_E[impossible] = sub
    P, c, _, _, _ = tau_space_problem(dataclasses.replace(pb, energy_rows=[]), w, "signed")
    A, b = np.vstack([box_A, J_A, E_A]), np.concatenate([box_b, J_b, E_b + s_E])
    tau = _clarabel_qp(P, c, A, b + 1e-9)
    # the data fixes τ to the test's 1e-3 where 1e-9 more on every bound moves it by less than half
    # that; a row relaxed to the edge of the torque box can leave a sliver, where it moves τ by 7e-2 (seed 2)
    wider = _solves(P, c, A, b + 2e-9)
    determined = wider is not None and np.max(np.abs(wider - tau)) <= 5e-4
    return tau, s_J, s_E, determined


def _solves(P, c, A, b):
    """_clarabel_qp's x, or None where it finds no solution or stops without one."""
    try:
        return _clarabel_qp(P, c, A, b)
    except (AssertionError, NoVerdict):
        return None


def test_relaxed_ticks_match_a_lexicographic_reference_on_random_conflicting_rows(robot, rng):
    """Random states with 2-6 energy rows at random links, normals and approach speeds (many
    beyond the torque box, some in conflict): the slacks (unique: ½‖s‖² is strictly convex in s)
    and the torque match the stage-by-stage Clarabel reference; the torque where the data fixes it
    (lexicographic_reference: at most a tenth of the relaxed ticks leave a sliver that does not)."""
    qp = {k: TorqueQP(7, k, DT, backend="daqp") for k in range(2, 7)}
    worst_s, worst_tau, relaxed, conflicts, worse, no_verdict, undetermined = 0.0, 0.0, 0, 0, -np.inf, 0, 0
    for _ in range(150):
        q = rng.uniform(robot.position_lower * 0.8, robot.position_upper * 0.8)
        qd = rng.uniform(-0.8, 0.8, 7) * robot.velocity_limit
        robot.update(q, qd)
        rows = []
        for _ in range(int(rng.integers(2, 7))):
            frame = robot.frame_id(str(rng.choice(["lwr_link_3", "lwr_link_5", "lwr_ee"])))
            n = _unit(rng)
            g = robot.frame_kinematics(frame).jacobian[:3].T @ n
            rows.append(EnergyRow(g, float(rng.uniform(-0.5, 2.5)), float(rng.uniform(0.5, 5.0)),
                                  float(rng.choice([0.0, rng.uniform(0.0, 0.3)]))))
        pb, w = _braking_problem(robot, rows, q, qd)
        pb.task_acceleration = rng.normal(0, 20.0, 6)
        res = qp[len(rows)].solve(pb, w)
        if res.outcome is not Outcome.RELAXED:
            assert res.outcome is Outcome.SOLVED, res.status
            continue
        relaxed += 1
        try:
            tau_ref, s_J, s_E, determined = lexicographic_reference(pb, w)
        except NoVerdict:
            no_verdict += 1
            continue
        conflicts += "in conflict" in res.status
        # our slack per row, in m/s, from the returned τ: v' − v_max
        v = np.array([r.a + DT * (r.g @ res.qdd) for r in rows])
        vmax = np.array([math.copysign(math.sqrt(2 * abs(r.energy_limit_J) / r.equivalent_mass_kg), r.energy_limit_J)
                         for r in rows])
        s_ours = np.maximum(v - vmax, 0.0)
        worst_s = max(worst_s, float(np.max(np.abs(s_ours - s_E))))
        worse = max(worse, float(s_ours @ s_ours - s_E @ s_E))
        if determined:
            worst_tau = max(worst_tau, float(np.max(np.abs(res.tau - tau_ref))))
        undetermined += not determined
    print(f"{relaxed} relaxed ({conflicts} with rows in conflict, {no_verdict} without the reference's verdict, "
          f"{undetermined} with τ not fixed by the data): max |Δs| {worst_s:.2e} m/s, ‖s‖² above the reference's by "
          f"at most {worse:.2e}, max |Δτ| {worst_tau:.2e} N·m")
    assert relaxed - no_verdict >= 30 and conflicts >= 3 and no_verdict <= 0.05 * relaxed
    assert undetermined <= 0.1 * relaxed
    # the interior-point reference is accurate to ~1e-7 relative: it leaves up to ~3e-6 m/s on
    # rows whose exact slack is 0, and its ‖s‖² comes out up to ~4e-7 below the exact one (it
    # meets the torque box and the fixed stages to its own tolerance only)
    assert worst_s <= 1e-5
    assert worse <= 1e-6         # ours is never a worse least-squares violation beyond that
    assert worst_tau <= 1e-3


def _recorded_tick(name):
    """A QP recorded from a run (test/data/NAME.npz): the problem, its rows and weights."""
    from pathlib import Path  # noqa: PLC0415
    d = np.load(Path(__file__).parent / "data" / f"{name}.npz")
    opt = (lambda a: None if np.all(np.isnan(a)) else a)
    rows = StackedRows.from_arrays(d["G"], d["a"], d["mass"], d["E"], d["linear"])
    pb = QPProblem(d["M"], d["b"], d["J"], d["task_bias"], d["task_acceleration"], d["qd"], d["joint_lower"],
                   d["joint_upper"], d["torque_limit"], rows, float(d["brake_gain_1_s"]), opt(d["torque_previous"]),
                   float(d["continuity_weight"]), opt(d["posture_acceleration"]))
    w = QPWeights(d["w_task"], float(d["w_epsilon"]), d["w_torque"], float(d["w_damping_weight"]),
                  float(d["w_damping_gain"]))
    return pb, w, rows


def test_rows_that_conflict_only_at_the_solvers_tolerance_are_relaxed_not_braked():
    """A tick recorded in human_reaches_in (control_node, fast mode; 374 such ticks in a row):
    16 active rows of the whole arm that conflict by 8e-8 m/s. The slack stage's point met its
    rows only to DAQP's primal tolerance (1e-6 m/s), failed verification by 1.7e-6 J, and the
    tick fell back to the brake, which exceeds the rows by 0.13 J. Solved to a tolerance below
    the verification's, the slack stage gives a verified relaxed torque whose excess is the
    conflict's own (≤ 1e-5 J)."""
    pb, w, rows = _recorded_tick("relaxed_tick_at_daqp_tolerance")
    qp = TorqueQP(7, len(rows.E), 1e-3, "signed", backend="daqp")
    res = qp.solve(pb, w)
    assert res.outcome is Outcome.RELAXED, res.status
    assert res.energy_slack.max() <= 1e-5
    assert np.all(np.abs(res.tau) <= pb.torque_limit + 1e-9)


def test_rows_that_can_be_met_are_held_when_daqp_misjudges_their_room():
    """A random tick of the lexicographic test (TEST_SEED=11): 6 rows, 4 beyond the torque box.
    The 2 others and the joint rows leave 1.3e-4 m/s of room (an LP says so), but DAQP at the
    slack stage's ε = 1e-9 called them infeasible, and every row got a slack: row 3, which can be
    met, was relaxed by 4.9e-3 m/s, and the impossible rows' slacks were off the definition's by
    0.08 m/s. Asked again at 1e-8, the stage holds rows 3 and 4 exactly, as the Clarabel
    reference of the definition does."""
    pb, w, rows = _recorded_tick("relaxed_tick_feasible_at_daqp_regularisation")
    res = TorqueQP(7, len(rows.E), DT, "signed", backend="daqp").solve(pb, w)
    assert res.outcome is Outcome.RELAXED, res.status
    assert "in conflict" not in res.status and "4 energy rows (4 beyond the torque box)" in res.status, res.status
    _, _, s_E, _ = lexicographic_reference(pb, w)
    v = np.array([r.a + DT * (r.g @ res.qdd) for r in rows])
    vmax = np.array([math.copysign(math.sqrt(2 * abs(r.energy_limit_J) / r.equivalent_mass_kg), r.energy_limit_J)
                     for r in rows])
    assert np.max(np.abs(np.maximum(v - vmax, 0.0) - s_E)) <= 1e-5
    assert np.all(v[[3, 4]] <= vmax[[3, 4]] + 1e-6)


def test_stacked_rows_give_back_the_rows_they_were_stacked_from_as_copies(rng):
    rows = [EnergyRow(rng.normal(size=7), float(rng.normal()), float(rng.uniform(0.1, 5.0)),
                      float(rng.choice([math.inf, rng.uniform(0.0, 1.0)])), bool(rng.random() < 0.5)) for _ in range(9)]
    stacked = StackedRows.of(rows, 7)
    back = list(stacked)
    assert len(back) == len(stacked) == 9
    for r, b in zip(rows, back):
        np.testing.assert_array_equal(r.g, b.g)
        assert (r.a, r.equivalent_mass_kg, r.energy_limit_J, r.linear) == (b.a, b.equivalent_mass_kg, b.energy_limit_J, b.linear)
    back[0].g[:] = np.nan
    back[0].a = np.nan
    assert np.isfinite(stacked.G).all() and np.isfinite(stacked.a).all()   # the stack is its own
    again = StackedRows.of(back[1:], 7)
    for name in StackedRows.__slots__:
        np.testing.assert_array_equal(getattr(again, name), getattr(stacked, name)[1:])
