"""Whole-arm protection: every moving link against every obstacle part (eq. 2 for all i, j).

Each (link, part) pair is evaluated at the predicted state at the closest points (coal). Its
indicator uses the reduced mass μ = (1/m_eq + 1/m_H)⁻¹ and the relative approach speed of the
link's witness point and the part's. The rows are a fixed number, `max_pairs`: the pairs with
the least margin E_limit − S get them; a pair within d_max left without a row makes the tick
RELAXED.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .collision import ObstaclePart, RobotGeometry, shifted_linear_jacobians
from .dynamics import MAX_MASS_KG
from .qp import EnergyRow
from .safety import EnergyLimitParams
from .tracks import TrackState


FLOOR_SLACK_M_S = 1e-6  # floored rows kept off equality (a link with no authority along n: g ≈ 0)


@dataclass
class PartSpec:
    """One obstacle part: a sphere on one track, or a capsule between two tracks."""

    name: str
    tracks: tuple            # indices into the controller's track list (1 or 2)
    radius_m: float
    body_mass_kg: float      # m_H; inf: rigid (the paper's indicator)
    E_safe_J: float | None   # None: the global safety.E_safe_J
    region: str = ""


@dataclass
class PairBatch:
    """Every (link, part) pair within d_max at the predicted state, as arrays (one row each)."""

    index: np.ndarray          # link · n_parts + part
    distance_m: np.ndarray     # shrunk by the part's position margin
    approach_speed_m_s: np.ndarray   # relative, nᵀ(v_C − v_P) + δv
    robot_speed_m_s: np.ndarray      # the link's own part, nᵀ v_C
    equivalent_mass_kg: np.ndarray
    reduced_mass_kg: np.ndarray
    indicator_J: np.ndarray
    robot_indicator_J: np.ndarray    # S from the arm's own motion alone
    energy_limit_J: np.ndarray       # E_limit(d − δp) of the pair's part
    row_limit_J: np.ndarray          # the row's bound (floored rows: looser, see evaluate)
    g: np.ndarray                    # (P, n) J_Cᵀ n
    floored: np.ndarray              # the row only keeps the arm from approaching
    part_exceeds: np.ndarray         # the part's own approach alone exceeds E_limit now
    can_bind: np.ndarray             # some τ within the torque limits violates the row
    speed_margin_m_s: np.ndarray
    position_margin_m: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    def row(self, i: int) -> EnergyRow:
        return EnergyRow(self.g[i], float(self.approach_speed_m_s[i]), float(self.reduced_mass_kg[i]),
                         float(self.row_limit_J[i]))


class ArmProtection:
    def __init__(self, geometry: RobotGeometry, parts: list[PartSpec], max_pairs: int):
        self.geometry, self.max_pairs = geometry, int(max_pairs)
        self.set_parts(parts)
        self.pair_names = [f"{link}/{p.name}" for link in geometry.names for p in parts]

    def set_parts(self, parts: list[PartSpec]) -> None:
        """New part specs (same parts, new radii or limits: a config change)."""
        self.parts = parts
        self.shapes = [ObstaclePart(p.name, p.radius_m, len(p.tracks) == 2) for p in parts]

    def evaluate(self, data, M_hat, qd, estimates, limits: EnergyLimitParams, signed: bool,
                 brake_decay: float, M, b, torque_limit, dt: float) -> PairBatch:
        """Every pair within d_max at the predicted state (robot data at q̂ already computed).

        `estimates`: one TrackEstimate per track at t + δt. Parts with a track not TRACKING are
        skipped (the conservative rows cover them). `brake_decay` = 1 − K δt of the brake law;
        M, b: the dynamics q̈ = M⁻¹(τ − b) the rows act through, to tell rows no τ within the
        torque limits can violate (they cannot bind: no row needed).

        A person is not a rigid obstacle: a part with finite m_H can bring S over E_limit by its
        own approach, whatever the arm does. Its row never asks more than the brake law gives —
        the arm's own approach speed decaying by `brake_decay` per tick, which one τ meets for
        every such row at once (no lunge away). Such a pair is `floored`; it is decided with the
        part's worst approach until its next sample is due, so that it does not flip with the
        margin's sawtooth at every sample.
        """
        geo = self.geometry
        geo.update(data)
        live, dps, dvs, dues, lims = [], [], [], [], []
        for j, (spec, shape) in enumerate(zip(self.parts, self.shapes)):
            ests = [estimates[i] for i in spec.tracks]
            if any(e.state is not TrackState.TRACKING for e in ests):
                continue
            shape.place(ests[0].position, ests[-1].position if len(ests) == 2 else None)
            live.append(j)
            dps.append(max(e.position_margin_m for e in ests))
            dvs.append(max(e.speed_margin_m_s for e in ests))
            dues.append(max(e.speed_margin_interval_m_s for e in ests))
            lims.append(limits.E_safe_J if spec.E_safe_J is None else spec.E_safe_J)
        n_parts, nv = len(self.parts), M.shape[0]
        ks, slots, C, N, W = [], [], [], [], []
        if live:
            bounds = geo.lower_bounds([self.shapes[j] for j in live])
            reach = limits.d_max_m + np.array(dps)
            for k, slot in zip(*np.nonzero(bounds <= reach[None, :])):
                w = geo.closest(int(k), self.shapes[live[slot]])
                if w.distance_m - dps[slot] <= limits.d_max_m:
                    ks.append(int(k))
                    slots.append(int(slot))
                    C.append(w.on_link)
                    N.append(w.normal)
                    W.append((w.distance_m, w.part_parameter))
        P = len(ks)
        ks, slots = np.array(ks, int), np.array(slots, int)
        C, N = np.array(C).reshape(P, 3), np.array(N).reshape(P, 3)
        dist, s = (np.array(W, float).reshape(P, 2).T if P else (np.zeros(0), np.zeros(0)))
        # g = J_Cᵀ n, J_C the joint's Jacobian shifted to C
        jj = geo.joint_jacobians(data)
        joints = np.array(geo.joints, int)[ks]
        Jall = np.array([jj[int(j)] for j in joints]).reshape(P, 6, nv)
        origins = np.array([data.oMi[int(j)].translation for j in joints]).reshape(P, 3)
        G = np.einsum("pi,pij->pj", N, shifted_linear_jacobians(Jall, C - origins))
        live_arr = np.array(live, int)
        parts = live_arr[slots] if P else np.zeros(0, int)
        dp_s, dv_s, due_s = (np.array(x, float)[slots] for x in (dps, dvs, dues)) if P else (np.zeros(0),) * 3
        va = np.array([estimates[self.parts[j].tracks[0]].velocity for j in live]).reshape(-1, 3)
        vb = np.array([estimates[self.parts[j].tracks[-1]].velocity for j in live]).reshape(-1, 3)
        v_part = (1.0 - s)[:, None] * va[slots] + s[:, None] * vb[slots] if P else np.zeros((0, 3))
        v_part_n = np.einsum("pi,pi->p", N, v_part)
        d = dist - dp_s
        e_safe = np.array(lims, float)[slots] if P else np.zeros(0)
        E = np.where(d <= limits.d_safe_m, e_safe, e_safe + limits.k_N * (d - limits.d_safe_m))
        E = np.where(d > limits.d_max_m, np.inf, E)
        m_h = np.array([self.parts[j].body_mass_kg for j in parts], float)
        out = dict(index=ks * n_parts + parts, distance_m=d, energy_limit_J=E,
                   speed_margin_m_s=dv_s, position_margin_m=dp_s)
        due = due_s
        v_robot = G @ qd
        v_rel = v_robot - v_part_n + out["speed_margin_m_s"]
        # m_eq = 1 / (gᵀ M⁻¹ g) at q̂, and the torque box's reach gᵀ M⁻¹(τ − b) at q
        Minv_hat = np.linalg.inv(M_hat)
        m_eq = 1.0 / np.maximum(np.einsum("ij,jk,ik->i", G, Minv_hat, G), 1.0 / MAX_MASS_KG)
        with np.errstate(divide="ignore"):
            mu = np.where(np.isinf(m_h), m_eq, 1.0 / (1.0 / m_eq + 1.0 / m_h))
        gM = G @ np.linalg.inv(M)
        span, drift = np.abs(gM) @ torque_limit, gM @ b
        v_lo, v_hi = v_rel + dt * (-span - drift), v_rel + dt * (span - drift)
        E = out["energy_limit_J"]
        ind = _signed if signed else _unsigned
        v_max = np.where(np.isinf(E), np.inf, np.sign(E) * np.sqrt(2.0 * np.abs(E) / mu))
        own = v_rel - v_robot
        person = np.isfinite(m_h)
        floored = person & ((ind(mu, own - out["speed_margin_m_s"] + due) > E) | (own > v_max))
        v_floor = own + np.maximum(0.0, brake_decay * v_robot) + FLOOR_SLACK_M_S
        row_limit = np.where(floored, _signed(mu, np.maximum(v_max, v_floor)), E)
        can_bind = (ind(mu, v_hi) > row_limit) | (ind(mu, v_lo) > row_limit)
        return PairBatch(out["index"], out["distance_m"], v_rel, v_robot, m_eq, mu, ind(mu, v_rel),
                         ind(mu, v_robot), E, row_limit, G, floored, person & (own > v_max), can_bind,
                         out["speed_margin_m_s"], out["position_margin_m"])

    def select(self, batch: PairBatch):
        """(kept, dropped): indices of the pairs that can bind, the max_pairs with the least
        margin E_limit − S first."""
        binding = np.flatnonzero(batch.can_bind)
        order = binding[np.argsort(batch.energy_limit_J[binding] - batch.indicator_J[binding], kind="stable")]
        return order[:self.max_pairs], order[self.max_pairs:]


def _signed(m, v):
    return 0.5 * np.sign(v) * m * v * v


def _unsigned(m, v):
    return 0.5 * m * v * v
