"""The energy safety criterion of Meguenani et al. (eqs. 2-9): zones, E_limit(d), signed indicator."""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .pair_telemetry import PAIR_VALUES


class Zone(IntEnum):
    SAFE = 0      # d <= d_safe: E_limit = E_safe
    WORKING = 1   # d_safe < d <= d_max: E_limit = E_safe + k (d - d_safe)
    FREE = 2      # d > d_max: no energy constraint


@dataclass(frozen=True)
class EnergyLimitParams:
    E_safe_J: float
    k_N: float
    d_safe_m: float
    d_max_m: float

    def __post_init__(self):
        if not (self.E_safe_J >= 0 and self.k_N > 0 and 0 <= self.d_safe_m < self.d_max_m):
            raise ValueError(f"invalid energy limit parameters {self}: need E_safe_J >= 0, k_N > 0, "
                             "0 <= d_safe_m < d_max_m")


def zone(d: float, p: EnergyLimitParams) -> Zone:
    """The zone of distance d (Fig. 3); for an array of d, an int array of Zone values."""
    if isinstance(d, np.ndarray):   # the thresholds below d: 0 SAFE, 1 WORKING, 2 FREE (NaN sorts last: FREE)
        return np.searchsorted((p.d_safe_m, p.d_max_m), d, side="left")
    if d <= p.d_safe_m:
        return Zone.SAFE
    if d <= p.d_max_m:
        return Zone.WORKING
    return Zone.FREE


def energy_limit(d, p: EnergyLimitParams, E_safe_J=None):
    """E_limit(d) [J] (eqs. 4, 6, Fig. 3); +inf beyond d_max.

    The limit jumps from E_safe + k (d_max - d_safe) to +inf at d_max. A state that enters the
    working zone with more energy than that cannot be helped at the boundary; such entries are
    reported separately (entry excess), and the constraint is enforced from the next step on.
    Scalars, or arrays of d (one per pair) with `E_safe_J` per pair (None: p.E_safe_J).
    """
    if isinstance(d, np.ndarray):
        e_safe = p.E_safe_J if E_safe_J is None else E_safe_J
        E = np.where(d <= p.d_safe_m, e_safe, e_safe + p.k_N * (d - p.d_safe_m))
        return np.where(d <= p.d_max_m, E, np.inf)
    z = zone(d, p)
    if z is Zone.FREE:
        return math.inf
    if z is Zone.SAFE:
        return p.E_safe_J
    return p.E_safe_J + p.k_N * (d - p.d_safe_m)


def signed_indicator(equivalent_mass_kg: float, approach_speed_m_s: float) -> float:
    """S = ½ sign(v) m_eq v² (eq. 8), v > 0 when closing in on the obstacle [J]. Scalars or arrays."""
    if isinstance(approach_speed_m_s, np.ndarray):
        return 0.5 * np.sign(approach_speed_m_s) * equivalent_mass_kg * approach_speed_m_s * approach_speed_m_s
    return 0.5 * math.copysign(1.0, approach_speed_m_s) * equivalent_mass_kg * approach_speed_m_s ** 2


def unsigned_indicator(equivalent_mass_kg: float, approach_speed_m_s: float) -> float:
    """S = ½ m_eq v² (eq. 3) [J]. Scalars or arrays."""
    if isinstance(approach_speed_m_s, np.ndarray):
        return 0.5 * equivalent_mass_kg * approach_speed_m_s * approach_speed_m_s
    return 0.5 * equivalent_mass_kg * approach_speed_m_s ** 2


def reduced_mass(equivalent_mass_kg: float, body_mass_kg: float) -> float:
    """μ = (1/m_eq + 1/m_H)⁻¹: the mass of a two-body impact [kg]; m_H = inf gives m_eq (eq. 2).
    Scalars or arrays."""
    if isinstance(body_mass_kg, np.ndarray):
        with np.errstate(divide="ignore"):
            return np.where(np.isinf(body_mass_kg), equivalent_mass_kg,
                            1.0 / (1.0 / equivalent_mass_kg + 1.0 / body_mass_kg))
    if math.isinf(body_mass_kg):
        return equivalent_mass_kg
    return 1.0 / (1.0 / equivalent_mass_kg + 1.0 / body_mass_kg)


def robot_share_speed(v_rel, v_robot):
    """The robot's share of the approach speed [m/s]: its own approach along n, less the part's
    retreat where the part recedes; the part's own approach never counts against the arm.
    v_rel = v_robot − v_part·n, so the share is min(v_rel, v_robot). Scalars or arrays."""
    return np.minimum(v_rel, v_robot)


def max_approach_speed(energy_J, equivalent_mass_kg):
    """Largest v with ½ sign(v) m_eq v² <= E: sign(E) √(2|E|/m_eq) [m/s]; the signed form is monotone.
    Scalars, or arrays (one per row; E = +inf gives +inf)."""
    if isinstance(energy_J, np.ndarray):
        return np.sign(energy_J) * np.sqrt(2.0 * np.abs(energy_J) / equivalent_mass_kg)  # inf stays inf
    if not math.isfinite(energy_J):
        return math.inf
    return math.copysign(math.sqrt(2.0 * abs(energy_J) / equivalent_mass_kg), energy_J)


@dataclass
class PairGeometry:
    """Control point vs. sphere obstacle: distance to the surface, unit direction, approach speed."""

    distance_m: float
    direction: np.ndarray   # unit, from the control point to the obstacle centre
    approach_speed_m_s: float  # nᵀ (v_point - v_obstacle); > 0 when closing in


def pair_geometry(point: np.ndarray, point_velocity: np.ndarray, centre: np.ndarray,
                  radius, obstacle_velocity: np.ndarray) -> PairGeometry:
    """One pair, or one per row of centre (K, 3), with the point, its velocity, the radius and the
    obstacle velocity per row or shared (then the fields are arrays). A centre at the point gives
    the direction +z."""
    delta = np.asarray(centre, float) - point
    if delta.ndim == 2:
        norm = np.sqrt(np.vecdot(delta, delta))
        if norm.min(initial=math.inf) > 1e-9:
            n = delta / norm[:, None]
        else:
            coincident = norm <= 1e-9
            n = np.where(coincident[:, None], _UP, delta / np.where(coincident, 1.0, norm)[:, None])
        v = np.vecdot(n, point_velocity) - np.vecdot(n, obstacle_velocity)
        return PairGeometry(norm - radius, n, v)
    norm = math.sqrt(float(delta @ delta))
    n = delta / norm if norm > 1e-9 else _UP.copy()
    v = float(n @ point_velocity) - float(n @ obstacle_velocity)
    return PairGeometry(norm - radius, n, v)


_UP = np.array([0.0, 0.0, 1.0])


POINT_PAIR_COLUMNS = ("distance_m", "approach_speed_m_s", "equivalent_mass_kg", "indicator_J", "energy_limit_J",
                      "zone", "robot_indicator_J")


def point_pairs(p_now, J_now, p_hat, J_hat, qd, M, M_hat, centre_now, velocity_now, centre_next, velocity_next,
                radius, speed_margin, position_margin, seen, live, lp: EnergyLimitParams, signed: bool,
                speed_margin_due, torque_limit, brake_decay: float, dt: float):
    """Points mode, every (safety point f, sphere obstacle j) pair at once, k = f·O + j: the
    reference of the compiled kernel (tick_kernels.point_pairs; test_kernels holds them equal).

    Points: positions (P, 3) and linear Jacobians (P, 3, n), at the state (p_now, J_now) and at
    q̂ (p_hat, J_hat). Obstacles (O): centres and velocities now and at k+1, radii, the estimate's
    speed and position margins; `seen` (O): not unseen now; `live` (O): a row at q̂ (tracking,
    safety on); δv once the next sample is due (O), the torque limits, the brake law's per-tick
    decay and δt, for the rows an obstacle's own approach can break (brake_floor). Returns (K, 7)
    telemetry columns at the state (POINT_PAIR_COLUMNS; zone as a float), then at q̂ the rows'
    g = J_hatᵀn (K, n), a = v + δv, m_eq(M̂), E_limit(d − δp), d and n (K, 3), the row's bound
    (E_limit, or the brake law's floor) and whether the pair yields. A pair's entries are NaN
    (yielding: False) where its obstacle is not seen (telemetry) or not live (rows)."""
    from .dynamics import equivalent_mass_along, solve_spd  # noqa: PLC0415 - dynamics imports pinocchio
    n_obs = len(radius)
    f_of, j_of = np.divmod(np.arange(len(p_now) * n_obs), n_obs)
    indicator = signed_indicator if signed else unsigned_indicator

    def geometry(p, J, centre, velocity):
        w = (J @ qd)[f_of]
        g = pair_geometry(p[f_of], w, centre[j_of], radius[j_of], velocity[j_of])
        return g, w, np.vecmat(g.direction, J[f_of])

    g, w, G = geometry(p_now, J_now, centre_now, velocity_now)
    m = equivalent_mass_along(M, G)
    tel = np.column_stack([g.distance_m, g.approach_speed_m_s, m, indicator(m, g.approach_speed_m_s),
                           energy_limit(g.distance_m, lp), zone(g.distance_m, lp).astype(float),
                           indicator(m, np.vecdot(g.direction, w))])
    tel[~seen[j_of]] = np.nan
    g, w, G = geometry(p_hat, J_hat, centre_next, velocity_next)
    m = equivalent_mass_along(M_hat, G)
    a = g.approach_speed_m_s + speed_margin[j_of]
    E = energy_limit(g.distance_m - position_margin[j_of], lp)
    d, n = g.distance_m, g.direction
    span = np.abs(solve_spd(M, G.T).T) @ torque_limit
    with np.errstate(invalid="ignore"):    # pairs not live may have infinite margins: overwritten below
        _, yielding, row_limit = brake_floor(m, a, np.vecdot(g.direction, w), speed_margin[j_of],
                                             speed_margin_due[j_of], E, dt * span > AUTHORITY_M_S, brake_decay,
                                             signed)
    off = ~live[j_of]
    for x in (G, m, a, E, d, n, row_limit):
        x[off] = np.nan
    return tel, G, a, m, E, d, n, row_limit, yielding & ~off


def witness_velocity(end_a, end_b, velocity_a, velocity_b, witness) -> np.ndarray:
    """(P, 3) velocities of parts at their witness points (P, 3): along the axis a → b at s ∈ [0, 1],
    v = (1 − s) v_a + s v_b (a sphere, a = b: v_a)."""
    ab = end_b - end_a
    L2 = np.vecdot(ab, ab)
    axial = L2 >= 1e-24
    s = np.where(axial, np.clip(np.vecdot(witness - end_a, ab) / np.where(axial, L2, 1.0), 0.0, 1.0), 0.0)
    return (1.0 - s)[:, None] * velocity_a + s[:, None] * velocity_b


FLOOR_SLACK_M_S = 1e-6  # floored rows kept off equality (a link with no authority along n: g ≈ 0)
AUTHORITY_M_S = 1e-6    # below this change of its speed along n in one tick, a link has no authority
ARM_PAIR_COLUMNS = ("distance_m", "approach_speed_m_s", "robot_speed_m_s", "equivalent_mass_kg", "reduced_mass_kg",
                    "indicator_J", "robot_indicator_J", "energy_limit_J", "row_limit_J", "speed_margin_m_s",
                    "position_margin_m")
# arm_stage's telemetry: the PAIR_VALUES columns but the last, the robot's share of S (computed there)
assert PAIR_VALUES[-1] == "robot_share_J"
_PAIR_TELEMETRY = [ARM_PAIR_COLUMNS.index(name) for name in PAIR_VALUES[:-1]]


def brake_floor(mu, v_rel, v_robot, speed_margin, speed_margin_due, E, authority, brake_decay: float, signed: bool):
    """The rows an obstacle's own approach can break (arrays, one per pair): (floored, yielding, row_limit).

    v_rel = v_robot − nᵀv_obstacle + δv is the pair's approach speed, v_robot the arm's own
    (nᵀ v_C). Where the obstacle's own part of it (own = v_rel − v_robot) alone exceeds v_max —
    judged with δv once its next sample is due, so that it does not flip with the margin's
    sawtooth at every sample — no τ can hold S ≤ E_limit: the row is `floored`, and asks no
    more than the brake law gives, the arm's own approach decaying by `brake_decay` per tick
    (v_rel' ≤ own + max(0, (1 − Kδt) v_robot)), which one τ meets for every such row at once
    (no lunge away). Where that floor is looser than E_limit the row takes it and the pair is
    `yielding`; a link without `authority` along n (no τ moves its point by AUTHORITY_M_S in a
    tick) is never asked to move, and yields only where the obstacle itself, not its margins,
    comes on."""
    ind = signed_indicator if signed else unsigned_indicator
    v_max = max_approach_speed(E, mu)
    own = v_rel - v_robot
    floored = (ind(mu, own - speed_margin + speed_margin_due) > E) | (own > v_max)
    v_floor = own + np.maximum(0.0, brake_decay * v_robot) + FLOOR_SLACK_M_S
    loose = floored & (v_floor > v_max)
    yielding = loose & (authority | (ind(mu, own - speed_margin) > E))
    return floored, yielding, np.where(loose, signed_indicator(mu, v_floor), E)


def arm_pairs(slots, parts, distance, on_part, normal, G, end_a, end_b, velocity_a, velocity_b, position_margin,
              speed_margin, speed_margin_due, body_mass, E_safe_J, qd, M_hat, M, b, torque_limit,
              lp: EnergyLimitParams, signed: bool, brake_decay: float, dt: float):
    """Whole arm, the values of the pairs within d_max (whole_arm.ArmProtection.evaluate): the
    reference of the compiled kernel (tick_kernels.arm_pairs; test_kernels holds them equal).

    Pair i: `slots[i]` a live part's slot (its end points a, b and end velocities (L, 3); its
    margins δp, δv, and δv once the next sample is due (L,)), `parts[i]` its part (m_H and E_safe
    per part, E_safe NaN: lp.E_safe_J); its coal distance, witness on the part, unit normal n and
    g = J_Cᵀn at q̂. qd; M̂ for m_eq; M, b, the torque limits and δt for the rows no τ can bind;
    `brake_decay` = 1 − K δt of the brake law. Returns the ARM_PAIR_COLUMNS (P, 11), then the
    masks floored, yielding and can_bind (P,) (whole_arm.ArmStage says what they mean)."""
    from .dynamics import equivalent_mass_along, solve_spd  # noqa: PLC0415 - dynamics imports pinocchio
    v_part_n = np.vecdot(normal, witness_velocity(end_a[slots], end_b[slots], velocity_a[slots], velocity_b[slots],
                                                  on_part))
    dp_s, dv_s, due = position_margin[slots], speed_margin[slots], speed_margin_due[slots]
    d = distance - dp_s
    E = energy_limit(d, lp, np.where(np.isnan(E_safe_J), lp.E_safe_J, E_safe_J)[parts])
    v_robot = G @ qd
    v_rel = v_robot - v_part_n + dv_s
    # m_eq at q̂, and the torque box's reach gᵀ M⁻¹(τ − b) at q
    m_eq = equivalent_mass_along(M_hat, G)
    mu = reduced_mass(m_eq, body_mass[parts])
    gM = solve_spd(M, G.T).T
    span, drift = np.abs(gM) @ torque_limit, gM @ b
    v_lo, v_hi = v_rel + dt * (-span - drift), v_rel + dt * (span - drift)
    ind = signed_indicator if signed else unsigned_indicator
    floored, yielding, row_limit = brake_floor(mu, v_rel, v_robot, dv_s, due, E, dt * span > AUTHORITY_M_S,
                                               brake_decay, signed)
    can_bind = (ind(mu, v_hi) > row_limit) | (ind(mu, v_lo) > row_limit)
    cols = np.column_stack([d, v_rel, v_robot, m_eq, mu, ind(mu, v_rel), ind(mu, v_robot), E, row_limit, dv_s, dp_s])
    return cols, floored, yielding, can_bind


def arm_stage(slots, parts, distance, on_part, normal, G, end_a, end_b, velocity_a, velocity_b, position_margin,
              speed_margin, speed_margin_due, body_mass, E_safe_J, qd, M_hat, M, b, torque_limit,
              lp: EnergyLimitParams, signed: bool, brake_decay: float, dt: float, part_force_N,
              contact_distance_m: float, max_pairs: int, max_force_rows: int):
    """Whole arm, the tick's pair stage after the geometry: arm_pairs' values, then which pairs
    get a row and what the tick reports (the reference of the compiled kernel tick_kernels.arm_stage).

    The arguments up to `dt` are arm_pairs'; `part_force_N` (per part) the force limit F of the
    force rows (inf: none). Returns arm_pairs' four outputs, then
    - `order`: the pairs that can bind, the least margin E_limit − S first (the first `n_kept`
      get the energy rows, at most `max_pairs`; the next `n_dropped` none), then the pairs that
      yield without a row (they cannot bind);
    - `values` (len(order), len(PAIR_VALUES)): their telemetry, the robot's share of S last;
      `zone` (len(order),);
    - `near`: the pairs within `contact_distance_m` (for contact identification), ascending;
    - `force`: those of them with a finite F, nearest first, at most `max_force_rows`."""
    cols, floored, yielding, can_bind = arm_pairs(
        slots, parts, distance, on_part, normal, G, end_a, end_b, velocity_a, velocity_b, position_margin,
        speed_margin, speed_margin_due, body_mass, E_safe_J, qd, M_hat, M, b, torque_limit, lp, signed,
        brake_decay, dt)
    return (cols, floored, yielding, can_bind, *arm_selection(cols, yielding, can_bind, parts, lp, signed, part_force_N,
                                                              contact_distance_m, max_pairs, max_force_rows))


def arm_selection(cols, yielding, can_bind, parts, lp: EnergyLimitParams, signed: bool, part_force_N,
                  contact_distance_m: float, max_pairs: int, max_force_rows: int):
    """arm_stage's selection from arm_pairs' outputs: (order, n_kept, n_dropped, values, zone, near, force)."""
    d, v_rel, v_robot, _, mu, S, _, E, _, dv, _ = cols.T
    binding = np.flatnonzero(can_bind)
    by_margin = binding[np.argsort(E[binding] - S[binding], kind="stable")]
    n_kept = min(len(by_margin), int(max_pairs))
    order = np.concatenate([by_margin, np.flatnonzero(yielding & ~can_bind)])
    ind = signed_indicator if signed else unsigned_indicator
    share = ind(mu[order], robot_share_speed(v_rel[order] - dv[order], v_robot[order]))
    values = np.column_stack((cols[order][:, _PAIR_TELEMETRY], share))
    near = np.flatnonzero(d <= contact_distance_m)
    force = near[np.isfinite(np.asarray(part_force_N, float)[parts[near]])]
    force = force[np.argsort(d[force], kind="stable")][:int(max_force_rows)]
    return order, n_kept, len(by_margin) - n_kept, values, zone(d[order], lp), near, force


@dataclass
class EnergyRow:
    """One energy row, linear in q̈ at the predicted state: v_{k+1} = a + δt·gᵀq̈ along n̂.

    g = J_C(q̂)ᵀ n̂ [m/rad], a = n̂ᵀ(J_C(q̂) q̇ − v_obs) + δv [m/s] (δv: the obstacle's speed margin).
    `linear` rows are always the exact row v ≤ v_max(E, m), whatever the indicator (the
    conservative mode's rows, in whitened velocity with m = 1 kg).
    """

    g: np.ndarray
    a: float
    equivalent_mass_kg: float
    energy_limit_J: float  # +inf: inactive (free zone or unknown obstacle)
    linear: bool = False

    def speed_bound(self) -> float:
        return max_approach_speed(self.energy_limit_J, self.equivalent_mass_kg)

    def upper(self, dt: float) -> float:
        """u of gᵀq̈ ≤ u for the exact (signed) row."""
        return (self.speed_bound() - self.a) / dt


CONSERVATIVE_ROWS = 6                 # per safety point: |wᵢ| ≤ cᵢ on three axes
# cᵢ² / 2E_safe: along the point's motion, then across; 2 % is kept back for the one-step
# prediction's error (J, Λ at q̂ rather than q_{k+1}: measured up to 0.2 % of E_safe in the plant)
CONSERVATIVE_SHARE = (0.78, 0.1, 0.1)


def cartesian_energy_row_arrays(M: np.ndarray, J_linear: np.ndarray, qd: np.ndarray, E_safe_J: float):
    """Linear rows that keep ½ vᵀΛv ≤ E_safe at k+1 at K points (an obstacle unseen: every
    direction counts), J_linear (K, 3, n): (g (6K, n), a (6K,), E (6K,)), with m = 1 kg.

    In whitened velocity w = Λ^½ v the bound is the ball ½‖w‖² ≤ E. The rows are a box inside
    it, |eᵢᵀw| ≤ cᵢ with Σcᵢ² = 1.96E, on axes e₁ along the point's current w and e₂, e₃ across
    it: every τ that meets them meets the ball (an inner approximation, exact along e₁ to 0.78E).
    Point k's rows are 6k … 6k + 5: e₁, −e₁, e₂, −e₂, e₃, −e₃.
    """
    from .dynamics import cartesian_inertia_sqrt  # noqa: PLC0415 - dynamics imports pinocchio
    J = np.asarray(J_linear, float)
    G = cartesian_inertia_sqrt(M, J) @ J          # w = G q̇, (K, 3, n)
    w0 = G @ qd
    speed = np.sqrt(np.vecdot(w0, w0))
    moving = speed > 1e-9
    e1 = np.where(moving[:, None], w0 / np.where(moving, speed, 1.0)[:, None], np.array([1.0, 0.0, 0.0]))
    seeds = np.concatenate([e1[:, :, None], np.broadcast_to(np.eye(3), (len(J), 3, 3))], axis=2)
    basis = np.swapaxes(np.linalg.qr(seeds)[0][:, :, :3], 1, 2)   # rows e₁, e₂, e₃
    Ge, ae = basis @ G, np.matvec(basis, w0)                       # (K, 3, n), (K, 3)
    n = J.shape[-1]
    E = np.tile(np.repeat(np.asarray(CONSERVATIVE_SHARE) * E_safe_J, 2), len(J))   # ½ cᵢ² with m = 1 kg
    return (np.stack([Ge, -Ge], axis=2).reshape(-1, n), np.stack([ae, -ae], axis=2).reshape(-1), E)
