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

from .collision import ObstaclePart, PairQueries, RobotGeometry, compiled_numbers
from .dynamics import CompiledRobotModel
from .qp import PYTHON_KERNELS, Kernels, StackedRows
from .safety import ARM_PAIR_COLUMNS, EnergyLimitParams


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
class ArmStage:
    """The pairs within d_max at the predicted state, and which get rows (safety.arm_stage)."""

    index: np.ndarray          # (P,) link · n_parts + part
    part: np.ndarray           # (P,) the part
    columns: np.ndarray        # (P, 11) safety.ARM_PAIR_COLUMNS
    g: np.ndarray              # (P, n) J_Cᵀ n
    normal: np.ndarray         # (P, 3) unit n, from the link's witness toward the part's
    witness_m: np.ndarray      # (P, 3) the link's witness point C
    yielding: np.ndarray       # the row only asks the brake law's decay, looser than E_limit (safety.brake_floor)
    order: np.ndarray          # the pairs reported: with a row (n_kept), dropped (n_dropped), then yielding
    n_kept: int
    n_dropped: int
    values: np.ndarray         # (len(order), len(PAIR_VALUES)) their telemetry
    zone: np.ndarray           # (len(order),)
    near: np.ndarray           # the pairs within contact.distance_m
    force: np.ndarray          # those with a force row, nearest first

    def __len__(self) -> int:
        return len(self.index)

    def column(self, name: str) -> np.ndarray:
        """One of safety.ARM_PAIR_COLUMNS for every pair."""
        return self.columns[:, ARM_PAIR_COLUMNS.index(name)]

    def stacked_rows(self, inactive: StackedRows, n_force_rows: int, part_force_N: np.ndarray,
                     dt: float) -> StackedRows:
        """`inactive` (a stack of the tick's length, copied) with the kept pairs' energy rows
        first, least margin first, and the quasi-static force rows of the `force` pairs
        (controller._arm_rows says what they are) from `n_force_rows` before its end."""
        G, a, mass, E = inactive.G.copy(), inactive.a.copy(), inactive.mass.copy(), inactive.E.copy()
        linear = inactive.linear.copy()
        kept, c, k = self.order[:self.n_kept], self.columns, self.force
        n, f = len(kept), len(inactive) - n_force_rows
        kc = c[kept]
        G[:n], a[:n], mass[:n], E[:n], linear[:n] = self.g[kept], kc[:, 1], kc[:, 4], kc[:, 8], False
        m = c[k, 3]
        end = f + len(k)
        G[f:end], a[f:end], mass[f:end], E[f:end] = self.g[k], -dt * part_force_N[self.part[k]] / m, m, 0.0
        return StackedRows.from_arrays(G, a, mass, E, linear)


class ArmProtection:
    def __init__(self, geometry: RobotGeometry, parts: list[PartSpec], max_pairs: int):
        self.geometry, self.max_pairs = geometry, int(max_pairs)
        self.set_parts(parts)
        self._probe = ObstaclePart("held position", 1e-6, False)   # a point, for conservative_points
        self.pair_names = [f"{link}/{p.name}" for link in geometry.names for p in parts]

    def set_parts(self, parts: list[PartSpec]) -> None:
        """New part specs (same parts, new radii or limits: a config change)."""
        self.parts = parts
        self.part_names = [p.name for p in parts]
        self.shapes = [ObstaclePart(p.name, p.radius_m, len(p.tracks) == 2) for p in parts]
        self.queries = PairQueries(self.geometry, self.shapes)
        self._track_a = np.array([p.tracks[0] for p in parts], int)
        self._track_b = np.array([p.tracks[-1] for p in parts], int)
        self._all_parts = np.arange(len(parts))
        self._compiled = None   # the CompiledRobotModel the shapes were handed to
        self._m_h = np.array([p.body_mass_kg for p in parts], float)
        self._e_safe = np.array([np.nan if p.E_safe_J is None else p.E_safe_J for p in parts], float)
        self._no_force = np.full(len(parts), np.inf)

    def evaluate(self, robot, M_hat, qd, estimates, limits: EnergyLimitParams, signed: bool,
                 brake_decay: float, M, b, torque_limit, dt: float, kernels: Kernels | None = None,
                 part_force_N=None, contact_distance_m: float = 0.0, max_force_rows: int = 0) -> ArmStage | None:
        """Every pair within d_max at the predicted state (`robot`: a dynamics.RobotModel whose
        placements and Jacobians are at q̂; a CompiledRobotModel computes the pairs' geometry in
        one compiled call, the reference PairQueries.near_pairs).

        `estimates`: every track's at t + δt (tracks.TrackEstimates). Parts with a track not
        TRACKING are skipped (the conservative rows cover them). `brake_decay` = 1 − K δt of the brake law;
        M, b: the dynamics q̈ = M⁻¹(τ − b) the rows act through, to tell rows no τ within the
        torque limits can violate (they cannot bind: no row needed).

        A part that can move (a person, or a rigid obstacle with speed bounds) can bring S over
        E_limit by its own approach or its track's margins, whatever the arm does; so can any
        part near a link that cannot move along n (g ≈ 0, m_eq → ∞: a point on the base link's
        cylinder). Such a row never asks more than the brake law gives — the arm's own approach
        speed decaying by `brake_decay` per tick, which one τ meets for every such row at once
        (no lunge away). Such a pair is `floored`; it is decided with the part's worst approach
        until its next sample is due, so that it does not flip with the margin's sawtooth at
        every sample. Where the floor is looser than E_limit the pair is `yielding`.
        The pairs' values and which get rows are `kernels.arm_stage` (default: the Python
        reference, safety.arm_stage), with the force limits `part_force_N` (per part; default
        none) of the pairs within `contact_distance_m`, at most `max_force_rows`. None: no pair.
        """
        if estimates.all_tracking:
            live, ta, tb = self._all_parts, self._track_a, self._track_b
        else:
            tracking = estimates.tracking
            live = np.flatnonzero(tracking[self._track_a] & tracking[self._track_b])
            ta, tb = self._track_a[live], self._track_b[live]
        if not live.size:
            return None
        # per track: position, velocity, then the margins (δp, δv, δv once the next sample is due)
        X, V, margins = estimates.position, estimates.velocity, estimates.margins
        end_a, end_b = X[ta], X[tb]         # the same for a sphere (one track)
        dps, dvs, dues = np.maximum(margins[ta], margins[tb]).T   # a capsule's: the larger of its ends'
        ks, slots, dist, C, on_part, N, G = self._near_pairs(robot, live, end_a, end_b, dps, limits.d_max_m)
        if not len(ks):
            return None
        parts = live[slots]
        force_N = self._no_force if part_force_N is None else part_force_N
        out = (kernels or PYTHON_KERNELS).arm_stage(
            slots, parts, dist, on_part, N, G, end_a, end_b, V[ta], V[tb], dps, dvs, dues, self._m_h,
            self._e_safe, qd, M_hat, M, b, torque_limit, limits, signed, brake_decay, dt, force_N,
            contact_distance_m, self.max_pairs, max_force_rows)
        cols, _, yielding, _, *selection = out   # floored and can_bind: the selection has used them
        return ArmStage(ks * len(self.parts) + parts, parts, cols, G, N, C, yielding, *selection)

    def _near_pairs(self, robot, live, end_a, end_b, dps, d_max_m):
        """PairQueries.near_pairs, or its compiled pass on a CompiledRobotModel."""
        if not isinstance(robot, CompiledRobotModel):
            return self.queries.near_pairs(robot, live, end_a, end_b, dps, d_max_m)
        return self._registered(robot).arm_pairs(live.tolist(), end_a, end_b, dps, d_max_m)

    def _registered(self, robot: CompiledRobotModel) -> CompiledRobotModel:
        """`robot`, with this arm's collision objects and parts handed to it."""
        if self._compiled is not robot:
            robot.register_collision(compiled_numbers(self.geometry, self.shapes))
            self._compiled = robot
        return robot

    def conservative_points(self, robot, estimates) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Conservative mode: each moving object's point nearest to where an unseen or stale part
        may be — the nearest of the held positions (last samples) of the tracks not TRACKING, or
        the object's centre while none has a position — and its linear Jacobian, at the state of
        `robot` (a dynamics.RobotModel; placements and joint Jacobians computed). (K, 3) points, (K, 3, n) Jacobians, and
        (K, 3) the points in their objects' frames (for a judge on another model's link poses).
        On a CompiledRobotModel, its compiled pass (the same coal queries, one call)."""
        # the held positions: tracks seen (a finite position) and not TRACKING (stale), as rows
        held = estimates.position[~estimates.tracking & np.isfinite(estimates.position).all(axis=1)]
        if isinstance(robot, CompiledRobotModel):
            return self._registered(robot).conservative_points(held, self._probe.radius_m)
        g = self.geometry
        g.update(robot)
        objects = list(range(len(g)))
        C = g.centres.copy()
        best = np.full(len(g), np.inf)
        for p in held:
            self._probe.place(p)
            d, on_link, _, _ = g.closest_batch(objects, [self._probe] * len(g))
            closer = d < best
            C[closer], best[closer] = on_link[closer], d[closer]
        local = np.matvec(np.swapaxes(g.rotations, 1, 2), C - g.centres)
        return C, g.point_jacobians(robot, objects, C), local
