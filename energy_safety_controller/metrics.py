"""Plant-side measurements and the scenario metrics (all from PyBullet state, not the controller)."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from .safety import EnergyLimitParams, Zone, energy_limit, zone

NEARBY = EnergyLimitParams(E_safe_J=0.01, k_N=0.44, d_safe_m=0.8, d_max_m=1.5)
POSITION_TOL = 1e-6
TORQUE_TOL = 1e-9


def pair_energy(point, point_velocity, J_lin, M, centre, radius, obstacle_velocity, signed=True):
    """(d, v, m_eq, S) for a control point and a sphere, from plant quantities."""
    delta = centre - point
    dist = float(np.linalg.norm(delta))
    n = delta / dist if dist > 1e-12 else np.array([0, 0, 1.0])
    v = float(n @ (point_velocity - obstacle_velocity))
    Jn = n @ J_lin
    m_eq = 1.0 / float(Jn @ np.linalg.solve(M, Jn))
    S = 0.5 * m_eq * v * v
    if signed:
        S = math.copysign(S, v)
    return dist - radius, v, m_eq, S


def compute_metrics(log: dict, limit: EnergyLimitParams | None, *, q_lower, q_upper, qd_limit,
                    tau_limit, waypoints, leg_period_s, segment_s, repeat: bool,
                    tick_us, unsolved: int, contact_obstacle: int = 0) -> dict:
    t = log["t"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 1e-3
    q, qd, tau_cmd = log["q"], log["qd"], log["tau_cmd"]
    d, S, speed = log["distance"][:, 0], log["indicator"][:, 0], np.linalg.norm(log["ee_velocity"], axis=1)
    out = {}
    out["max_position_error_m"] = float(np.max(log["position_error"]))
    out["max_orientation_error_rad"] = float(np.max(log["orientation_error"]))
    out["joint_position_violations"] = int(np.sum(np.any((q > q_upper + POSITION_TOL) | (q < q_lower - POSITION_TOL), axis=1)))
    out["joint_velocity_violations"] = int(np.sum(np.any(np.abs(qd) > qd_limit + POSITION_TOL, axis=1)))
    out["torque_violations"] = int(np.sum(np.any(np.abs(tau_cmd) > tau_limit + TORQUE_TOL, axis=1)))
    out["max_limit_ratio"] = float(max(np.max(np.abs(qd) / qd_limit), np.nanmax(np.abs(tau_cmd) / tau_limit)))
    out["commands_missing"] = int(np.sum(np.any(np.isnan(tau_cmd), axis=1)))  # only from bags
    # energy against the limit, with the entry transients at d_max reported apart
    if limit is not None:
        E = np.array([energy_limit(x, limit) for x in d])
        inside = np.array([zone(x, limit) != Zone.FREE for x in d])
        excess = np.where(inside, S - E, -np.inf)
        transient = np.zeros(len(t), bool)
        for i in range(len(t)):
            entered = inside[i] and (i == 0 or not inside[i - 1])
            if (entered or (i > 0 and transient[i - 1])) and inside[i] and excess[i] > 0:
                transient[i] = True
        out["entry_excess_J"] = float(np.max(excess[transient])) if transient.any() else 0.0
        judged = excess[~transient & inside]
        out["max_energy_excess_J"] = float(np.max(judged)) if judged.size else 0.0
    else:
        out["entry_excess_J"] = None
        out["max_energy_excess_J"] = None
    near = d < NEARBY.d_max_m
    ratio = [S[i] / energy_limit(d[i], NEARBY) for i in np.nonzero(near)[0]]
    out["peak_indicator_over_limit"] = float(max(ratio)) if ratio else None
    out["min_distance_m"] = float(np.min(d))
    out["final_distance_m"] = float(d[-1])
    last = t >= t[-1] - 0.5
    out["final_speed_m_s"] = float(np.max(speed[last]))
    force = log["contact_force"][:, contact_obstacle]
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
    out["unsolved_ticks"] = int(unsolved)
    out["tick_p50_us"] = float(np.percentile(tick_us, 50))
    out["tick_p99_us"] = float(np.percentile(tick_us, 99))
    return out


def rotation_error(R_ref, R) -> float:
    return float(np.linalg.norm(pin.log3(R_ref.T @ R)))
