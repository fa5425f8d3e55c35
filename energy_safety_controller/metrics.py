"""Plant-side measurements and the scenario metrics (all from PyBullet state, not the controller)."""
from __future__ import annotations


import numpy as np
import pinocchio as pin

from .dynamics import solve_spd
from .safety import EnergyLimitParams, energy_limit, robot_share_speed, signed_indicator, unsigned_indicator

NEARBY = EnergyLimitParams(E_safe_J=0.01, k_N=0.44, d_safe_m=0.8, d_max_m=1.5)
POSITION_TOL = 1e-6
TORQUE_TOL = 1e-9


def pair_energy(point, point_velocity, J_lin, M, centre, radius, obstacle_velocity, signed=True):
    """(d, v, m_eq, S, S_share, n) for a control point and a sphere, from plant quantities; S_share:
    the indicator of the robot's share of the approach (safety.robot_share_speed); n the unit
    direction from the point to the centre."""
    delta = centre - point
    dist = float(np.linalg.norm(delta))
    n = delta / dist if dist > 1e-12 else np.array([0, 0, 1.0])
    v = float(n @ (point_velocity - obstacle_velocity))
    Jn = n @ J_lin
    m_eq = 1.0 / float(Jn @ solve_spd(M, Jn))
    share = float(robot_share_speed(v, float(n @ point_velocity)))
    ind = signed_indicator if signed else unsigned_indicator
    return dist - radius, v, m_eq, ind(m_eq, v), ind(m_eq, share), n


def normal_allowance(position_margin_m, centre_distance_m, velocity_after, carried, n, brake_decay: float):
    """What a yielding row, held along the normal n̂ the controller sees, can leave along the true
    one n in one tick [m/s]. The track puts the centre within δp of the truth, so the normals differ
    by θ with sin θ ≤ δp/ρ (ρ: the point's distance to the centre, or to a capsule's axis). The
    row holds n̂ᵀv' ≤ max(0, (1 − Kδt) n̂ᵀv) (v: the velocity carried into the new state); along n
    that leaves nᵀv' − max(0, (1 − Kδt) nᵀv) ≤ tan θ · (|v'⊥| + (1 − Kδt)|v⊥|) (⊥: across n), and
    where both normals see the point approach (nᵀv ≥ tan θ |v⊥|: the floor linear along both) the
    step's change Δv = v' − (1 − Kδt) v alone leaks, tan θ |Δv⊥|; never more than |v'| (|Δv|).
    One point (vectors (3,): a float) or P of them ((P, 3), δp and ρ scalars or (P,): an array)."""
    v1, v0, nn = (np.atleast_2d(np.asarray(x, float)) for x in (velocity_after, carried, n))

    def across(x):
        return np.linalg.norm(x - np.vecdot(nn, x)[:, None] * nn, axis=1)
    s = np.broadcast_to(np.asarray(position_margin_m, float) / np.maximum(centre_distance_m, 1e-9), len(nn))
    with np.errstate(divide="ignore", invalid="ignore"):
        tan = np.where(s < 1.0, s / np.sqrt(np.maximum(1.0 - s * s, 0.0)), np.inf)
    change = v1 - brake_decay * v0
    with np.errstate(invalid="ignore"):   # tan = inf times nothing across: the caps below decide
        linear = np.vecdot(nn, v0) >= tan * across(v0)
        out = np.where(linear, np.minimum(tan * across(change), np.linalg.norm(change, axis=1)),
                       np.minimum(tan * (across(v1) + brake_decay * across(v0)), np.linalg.norm(v1, axis=1)))
    out = np.where(s >= 1.0, np.linalg.norm(v1, axis=1), np.where(s == 0.0, 0.0, out))   # any normal; an exact one
    return float(out[0]) if np.ndim(velocity_after) == 1 else out


def yielding_speeds(point_velocity, J_lin, qd_before, n, position_margin_m, centre_distance_m, brake_decay: float):
    """(v', v, allowance) of a point for the yielding judge (judge_robot_share), from plant
    quantities at the state after a step: its own approach speed nᵀv', the one the brake law
    carries into this state, nᵀJ(q')q̇_before, and normal_allowance. One point (J_lin (3, n):
    floats) or P of them (J_lin (P, 3, n), vectors (P, 3): arrays)."""
    return approach_speeds(point_velocity, J_lin @ qd_before, n, position_margin_m, centre_distance_m, brake_decay)


def approach_speeds(point_velocity, carried, n, position_margin_m, centre_distance_m, brake_decay: float):
    """yielding_speeds with the carried velocity J(q')q̇_before given: one point ((3,) vectors:
    floats) or any number of them ((P, 3): arrays; a run's every pair and state in one call)."""
    speeds = np.vecdot(n, point_velocity), np.vecdot(n, carried)
    if np.ndim(point_velocity) == 1:
        speeds = tuple(map(float, speeds))
    return (*speeds, normal_allowance(position_margin_m, centre_distance_m, point_velocity, carried, n, brake_decay))


class ApproachRecord:
    """What approach_speeds judges, per state and pair (v', J q̇_before, n, δp, ρ), kept while a run
    or a replay steps through its states, then judged in one call (`judged`: the entries set)."""

    FIELDS = ("robot_speed", "robot_speed_before", "normal_allowance_m_s")

    def __init__(self, states: int, pairs: int):
        self.v, self.carried, self.n = (np.zeros((states, pairs, 3)) for _ in range(3))
        self.margin, self.rho = np.zeros((states, pairs)), np.zeros((states, pairs))
        self.judged = np.zeros((states, pairs), bool)

    def add(self, i, k, point_velocity, carried, n, position_margin_m, centre_distance_m) -> None:
        """State i, pair(s) k (an index or a slice)."""
        self.v[i, k], self.carried[i, k], self.n[i, k] = point_velocity, carried, n
        self.margin[i, k], self.rho[i, k] = position_margin_m, centre_distance_m
        self.judged[i, k] = True

    def judge_into(self, log: dict, brake_decay: float) -> None:
        """log[FIELDS] (states, pairs) at the judged entries; the others as they were."""
        m = self.judged
        if m.any():
            for key, x in zip(self.FIELDS, approach_speeds(self.v[m], self.carried[m], self.n[m], self.margin[m],
                                                           self.rho[m], brake_decay)):
                log[key][m] = x


def pair_energy_limits(d: np.ndarray, limit: EnergyLimitParams, E_safe=None) -> np.ndarray:
    """E_limit(d) per tick and pair; `E_safe`: one per pair (body regions), else limit's."""
    return energy_limit(np.asarray(d, float), limit, None if E_safe is None else np.asarray(E_safe, float)[None, :])


def energy_excess_per_pair(d: np.ndarray, S: np.ndarray, limit: EnergyLimitParams, E_safe=None):
    """(excess, transient): S − E_limit(d) per tick and pair (−inf in the free zone), and the
    entry transients at d_max (ticks from entering the working zone while still in excess)."""
    E = pair_energy_limits(d, limit, E_safe)
    inside = np.isfinite(d) & (d <= limit.d_max_m)
    with np.errstate(invalid="ignore"):
        excess = np.where(inside, S - E, -np.inf)
    transient = np.zeros(d.shape, bool)
    for i in range(d.shape[0]):
        prev_inside = inside[i - 1] if i > 0 else np.zeros(d.shape[1], bool)
        carry = transient[i - 1] if i > 0 else np.zeros(d.shape[1], bool)
        transient[i] = ((inside[i] & ~prev_inside) | carry) & inside[i] & (excess[i] > 0)
    return excess, transient


def compute_metrics(log: dict, limit: EnergyLimitParams | None, *, q_lower, q_upper, qd_limit,
                    tau_limit, waypoints, leg_period_s, segment_s, repeat: bool,
                    tick_us, ticks_by_status: dict, contact_obstacle: int | None = None) -> dict:
    """Plant-measured metrics over every (frame, obstacle) pair; per-tick scalars use the closest pair."""
    t = log["t"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 1e-3
    q, qd, tau_cmd = log["q"], log["qd"], log["tau_cmd"]
    D, SS = np.atleast_2d(log["distance"].T).T, np.atleast_2d(log["indicator"].T).T
    closest = np.argmin(np.where(np.isfinite(D), D, np.inf), axis=1)
    rows = np.arange(len(t))
    d, S = D[rows, closest], SS[rows, closest]
    speed = np.linalg.norm(log["ee_velocity"], axis=1)
    known = "outcome" in log           # a bag without solver telemetry cannot say which ticks solved
    solved = np.asarray(log["outcome"]) == 0 if known else np.zeros(len(t), bool)
    out = {}
    out["max_position_error_m"] = float(np.max(log["position_error"]))
    out["max_orientation_error_rad"] = float(np.max(log["orientation_error"]))
    out["joint_position_violations"] = int(np.sum(np.any((q > q_upper + POSITION_TOL) | (q < q_lower - POSITION_TOL), axis=1)))
    out["joint_velocity_violations"] = int(np.sum(np.any(np.abs(qd) > qd_limit + POSITION_TOL, axis=1)))
    out["torque_violations"] = int(np.sum(np.any(np.abs(tau_cmd) > tau_limit + TORQUE_TOL, axis=1)))
    out["max_limit_ratio"] = float(max(np.max(np.abs(qd) / qd_limit), np.nanmax(np.abs(tau_cmd) / tau_limit)))
    out["max_velocity_ratio"] = float(np.max(np.abs(qd) / qd_limit))
    out["commands_missing"] = int(np.sum(np.any(np.isnan(tau_cmd), axis=1)))  # only from bags
    # energy against the limit for every pair, with the entry transients at d_max reported apart
    if limit is not None:
        excess, transient = energy_excess_per_pair(D, SS, limit, log.get("pair_E_safe"))
        judged = np.where(transient, -np.inf, excess)
        any_t = transient.any(axis=1)
        out["entry_excess_J"] = float(np.max(excess[transient])) if transient.any() else 0.0
        worst = np.max(judged, axis=1)
        out["max_energy_excess_J"] = float(max(np.max(worst), 0.0)) if worst.size else 0.0
        out["max_energy_excess_solved_J"] = (None if not known else
                                             float(max(np.max(worst[solved & ~any_t]), 0.0))
                                             if np.any(solved & ~any_t) else 0.0)
        out["ticks_in_excess"] = int(np.sum(worst > 1e-4))
        out["ticks_in_excess_solved"] = int(np.sum((worst > 1e-4) & solved)) if known else None
        names = [str(x) for x in log.get("pair_names", [f"pair{k}" for k in range(D.shape[1])])]
        out["max_energy_excess_per_pair_J"] = {
            n: float(max(np.max(judged[:, k]), 0.0)) for k, n in enumerate(names)}
        if known and "yielding" in log:   # the other outcomes, robot-centred (status_metrics)
            status, _ = status_metrics(log, limit, log.get("pair_E_safe"))
            out.update({k: v for k, v in status.items() if k not in out})   # solved: judged above
    else:
        out["entry_excess_J"] = None
        out["max_energy_excess_J"] = None
        out["max_energy_excess_solved_J"] = None
    near = d < NEARBY.d_max_m
    ratio = [S[i] / energy_limit(d[i], NEARBY) for i in np.nonzero(near)[0]]
    out["peak_indicator_over_limit"] = float(max(ratio)) if ratio else None
    out["min_distance_m"] = float(np.nanmin(d))
    out["final_distance_m"] = float(d[-1])
    last = t >= t[-1] - 0.5
    out["final_speed_m_s"] = float(np.max(speed[last]))
    forces = log["contact_force"] if contact_obstacle is None else log["contact_force"][:, [contact_obstacle]]
    force = np.max(np.atleast_2d(forces.T).T, axis=1)
    out["peak_contact_force_N"] = float(np.max(force)) if force.size else 0.0
    touching = np.nonzero(force > 0)[0]
    if touching.size:
        i0 = int(touching[0])
        out["first_contact_time_s"] = float(t[i0])
        out["impact_kinetic_energy_J"] = float(S[i0 - 1]) if i0 > 0 else float(S[0])
        out["peak_impact_force_N"] = float(np.max(force[i0:i0 + max(1, int(round(0.005 / dt)))]))
        late = force[i0 + int(0.1 / dt):]
        out["sustained_contact_force_N"] = float(np.median(late)) if late.size else None
    else:
        out["first_contact_time_s"] = None
        out["impact_kinetic_energy_J"] = None
        out["peak_impact_force_N"] = 0.0
        out["sustained_contact_force_N"] = None
    # waypoints: reached if the plant EE is within 1 cm of it at some time during its dwell
    N = len(waypoints)
    legs_done = int((t[-1] + 1e-9) // leg_period_s)
    if not repeat:
        legs_done = min(legs_done, N)
    reached, missed = 0, []
    per_cycle = {}
    for k in range(legs_done):
        wp = k % N
        sel = (t >= k * leg_period_s + segment_s - 1e-9) & (t <= (k + 1) * leg_period_s + 1e-9)
        ok = bool(np.any(np.linalg.norm(log["ee_position"][sel] - waypoints[wp], axis=1) <= 0.01))
        reached += ok
        if not ok:
            missed.append(k)
        cyc = (k - 1) // N if k >= 1 else -1  # leg 0 goes from the start pose to waypoint 0
        per_cycle.setdefault(cyc, []).append(ok)
    out["waypoints_reached"] = reached
    out["waypoints_missed"] = len(missed)
    out["cycles_completed"] = sum(1 for c, v in per_cycle.items() if c >= 0 and len(v) == N and all(v))
    for k in ("solved", "yielding", "relaxed", "fallback"):
        out[f"ticks_{k}"] = int(ticks_by_status.get(k, 0))
    out["unsolved_ticks"] = out["ticks_relaxed"] + out["ticks_fallback"]
    out["tick_p50_us"] = float(np.percentile(tick_us, 50))
    out["tick_p99_us"] = float(np.percentile(tick_us, 99))
    return out


def whole_arm_metrics(log: dict, limit: EnergyLimitParams, resume_tolerance_m: float = 0.01) -> dict:
    """Per body region and per status, from a whole-arm run's plant-side pair logs (ArmJudge).

    Contact energy: the signed indicator of the pair one step before its contact begins (a
    contact force after a step without one; for ghost bodies, d ≤ 0). Withdrawal: the last step
    any pair is within d_max; the task has resumed once the PD error is back within
    `resume_tolerance_m` and the reference moves again."""
    t, D, S = log["t"], log["distance"], log["indicator"]
    E_safe = log["pair_E_safe"]
    out, excess = status_metrics(log, limit, E_safe)
    inside = np.isfinite(D) & (D <= limit.d_max_m)
    outcome = np.asarray(log["outcome"])
    names = [str(x) for x in log["pair_names"]]
    if np.any(outcome == 0) and np.any(np.isfinite(excess[outcome == 0])):
        i, k = np.unravel_index(np.argmax(np.where(outcome[:, None] == 0, excess, -np.inf)), excess.shape)
        out["worst_solved_pair"] = names[k]
    F = log["pair_contact_force"]
    touching = (F > 0) | (D <= 0)
    regions = [str(r) for r in log["pair_regions"]]
    per_region = {}
    for region in sorted(set(regions)):
        cols = [k for k, r in enumerate(regions) if r == region]
        energies = []
        for k in cols:
            on = np.flatnonzero(touching[1:, k] & ~touching[:-1, k]) + 1
            energies += [float(S[i - 1, k]) for i in on if np.isfinite(S[i - 1, k])]
        per_region[region] = {"peak_contact_force_N": float(np.max(F[:, cols])) if cols else 0.0,
                              "contacts": len(energies),
                              "max_contact_energy_J": max(energies) if energies else None,
                              "energy_limit_J": float(E_safe[cols[0]])}
    out["per_region"] = per_region
    near = np.flatnonzero(np.any(inside, axis=1))
    if near.size and near[-1] < len(t) - 1:
        i0 = near[-1]
        tw = float(t[i0])
        ep = log["position_error"][i0 + 1:]
        ok = np.flatnonzero(ep <= resume_tolerance_m)
        ref = log.get("reference_position")
        # the reference moves again (a bag has no reference: its PD error comes from telemetry)
        moved = ref is None or not np.any(ref) or float(np.linalg.norm(ref[-1] - ref[i0])) > 1e-6
        out["withdrawal_time_s"] = tw
        out["resume_delay_s"] = float(t[i0 + 1 + ok[0]] - tw) if ok.size and moved else None
    else:
        out["withdrawal_time_s"] = out["resume_delay_s"] = None
    return out


def status_metrics(log: dict, limit: EnergyLimitParams, E_safe=None,
                   speed_tol_m_s: float = 1e-4) -> tuple[dict, np.ndarray]:
    """Every tick by its outcome, from the plant's pair logs (both coverages): the largest
    S − E_limit and the ticks over 1e-4 J per outcome (a yielding tick's yielding pairs left out:
    their rows only keep the arm from approaching, judged by judge_robot_share), the arm's share
    on held and braked steps, then judge_robot_share. Also S − E_limit per tick and pair (−inf
    beyond d_max)."""
    t, D, S = log["t"], log["distance"], log["indicator"]
    E = pair_energy_limits(D, limit, E_safe)
    inside = np.isfinite(D) & (D <= limit.d_max_m)
    yielding = log.get("yielding", np.zeros(D.shape, bool))
    slack = log.get("predicted_excess", np.zeros(D.shape))
    share = log.get("robot_share", log.get("robot_indicator"))
    with np.errstate(invalid="ignore"):
        excess = np.where(inside, S - E, -np.inf)
        own = np.where(inside, share - E, -np.inf)
    worst = np.max(excess, axis=1) if excess.size else np.full(len(t), -np.inf)
    outcome = np.asarray(log["outcome"])
    out = {}
    for name, code in (("solved", 0), ("yielding", 4), ("relaxed", 1), ("fallback", 2), ("not_applied", 3)):
        sel = outcome == code
        w = np.max(np.where(yielding, -np.inf, excess), axis=1) if name == "yielding" and excess.size else worst
        out[f"max_energy_excess_{name}_J"] = float(max(np.max(w[sel]), 0.0)) if sel.any() else None
        out[f"ticks_in_excess_{name}"] = int(np.sum((w > 1e-4) & sel))
    # held and braked steps (the robot's, not a tick's answer: bag_io.NOT_APPLIED): S, and the arm's share
    held = outcome == 3
    own_worst = np.max(own, axis=1) if own.size else np.full(len(t), -np.inf)
    out["max_robot_share_excess_not_applied_J"] = float(max(np.max(own_worst[held]), 0.0)) if held.any() else None
    out.update(judge_robot_share(log, outcome, own, yielding, slack, inside, speed_tol_m_s))
    return out, excess


def judge_robot_share(log, outcome, own_excess, yielding, slack, inside, speed_tol_m_s=1e-4) -> dict:
    """Relaxed and yielding ticks, robot-centred, per pair within d_max:
    - a relaxed tick's pair whose row held (predicted slack ≤ 1e-6 J) and that does not yield:
      the robot's share of S ≤ E_limit (`max_robot_share_excess_relaxed_J`);
    - a pair whose row was relaxed: counted and named (`relaxed_pairs`);
    - a yielding pair on a yielding tick: the arm's own approach speed (plant) does not grow
      beyond the brake law's decay, v' ≤ max(0, (1 − Kδt) v) + tol, both along the state's normal
      (v: the same link-fixed point before the step; `yielding_speed_growth_m_s`), less what the
      track's normal can miss (`normal_allowance_m_s`, normal_allowance; 0 where the log has
      none); and its share of S is shown (`max_robot_share_excess_yielding_J`).
    `own_excess`: share − E_limit per tick and pair (−inf outside d_max)."""
    rel = outcome == 1
    met = rel[:, None] & (slack <= 1e-6) & ~yielding
    out = {"max_robot_share_excess_relaxed_J": float(max(np.max(own_excess[met]), 0.0)) if met.any() else None}
    names = [str(x) for x in log["pair_names"]]
    loose = rel[:, None] & (slack > 1e-6) & inside
    out["relaxed_pairs"] = {names[k]: int(c) for k, c in enumerate(loose.sum(axis=0)) if c}
    y = yielding & inside
    out["max_robot_share_excess_yielding_J"] = float(max(np.max(own_excess[y]), 0.0)) if y.any() else None
    v, before = log.get("robot_speed"), log.get("robot_speed_before")
    if v is not None and before is not None:
        decay = float(log["brake_decay"])          # failsafe.brake_decay of the run's config
        on = y & (outcome == 4)[:, None] & np.isfinite(before)
        allowance = log.get("normal_allowance_m_s", 0.0)   # what the track's normal can miss
        grow = np.where(on, v - np.maximum(0.0, decay * np.where(on, before, 0.0)) - allowance, -np.inf)
        out["yielding_speed_growth_m_s"] = float(max(np.max(grow, initial=-np.inf), 0.0))
        out["yielding_speed_tol_m_s"] = speed_tol_m_s
    return out


def rotation_error(R_ref, R) -> float:
    return float(np.linalg.norm(pin.log3(R_ref.T @ R)))


CONTACT = 5          # log outcome: the contact reaction's tick (failsafe.Outcome.CONTACT)
EPISODE_GAP_S = 0.05  # contact force at zero this long ends one contact episode


def contact_metrics(log: dict, body: int, force_qs_N: float, qd_limit, release_force_N: float = 20.0) -> dict:
    """A contact with plant body `body`, judged from PyBullet's contact force on it (row i: after
    the step of the tick at t_i − δt) and the controller's contact view of each tick.

    Detection delay: from the first state in contact to the state of the first tick that saw it.
    'For good': the last state at or above `release_force_N`; the first episode alone too (a later
    episode is a new touch, the task having resumed). Quasi-static: from 0.5 s after first contact.
    F̂ error: |‖F̂‖ − ‖F‖| / ‖F‖ of each tick in contact against the force on the state it saw."""
    t, f = np.asarray(log["t"]), np.asarray(log["contact_force"])[:, body]
    hit = np.flatnonzero(f > 0.0)
    if not hit.size:
        return {"first_contact_time_s": None}
    i0 = hit[0]
    t_c = float(t[i0])
    dt = float(t[1] - t[0]) if len(t) > 1 else 1e-3
    gaps = np.flatnonzero(np.diff(hit) * dt > EPISODE_GAP_S)
    first_end = hit[gaps[0]] if gaps.size else hit[-1]
    above = np.flatnonzero(f >= release_force_N)
    above_first = above[above <= first_end]
    active = np.asarray(log["contact_active"], bool)
    seen = np.flatnonzero(active[i0 + 1:])        # row j's tick ran at the state of row j − 1
    detect_row = i0 + 1 + seen[0] if seen.size else None
    qs = t >= t_c + 0.5
    est = np.linalg.norm(np.asarray(log["contact_force_hat"], float), axis=1)
    rows = np.flatnonzero(active[1:] & (f[:-1] > release_force_N)) + 1
    err = np.abs(est[rows] - f[rows - 1]) / f[rows - 1]
    qd = np.abs(np.asarray(log["qd"])[i0:]) / np.asarray(qd_limit)
    out = {
        "first_contact_time_s": t_c,
        "detection_delay_s": None if detect_row is None else float(t[detect_row - 1] - t_c),
        "reaction_same_tick": None if detect_row is None else bool(log["outcome"][detect_row] == CONTACT),
        "detected_joint": None if detect_row is None else int(log["contact_joint"][detect_row]) + 1,
        "peak_force_N": float(f.max()),
        "force_over_20N_first_episode_s": float(t[above_first[-1]] - t_c) if above_first.size else 0.0,
        "force_over_20N_for_good_s": float(t[above[-1]] - t_c) if above.size else 0.0,
        "contact_episodes": int(gaps.size + 1),
        "quasi_static_force_N": float(f[qs].max()) if qs.any() else None,
        "F_qs_N": force_qs_N,
        "max_joint_speed_over_limit": float(qd.max()),
        "force_estimate_error_median": float(np.median(err)) if err.size else None,
        "ticks_in_contact": int(active.sum()),
    }
    return out
