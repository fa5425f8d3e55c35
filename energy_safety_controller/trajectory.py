"""Repetitive Cartesian pick-and-place: quintic (C²) legs between waypoints, dwell at each."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass
class CartesianReference:
    position: np.ndarray          # X* [m]
    velocity: np.ndarray          # Ẋ* linear [m/s]
    acceleration: np.ndarray      # Ẍ* linear [m/s²]
    rotation: np.ndarray          # R* (world)
    angular_velocity: np.ndarray  # ω* world [rad/s]
    angular_acceleration: np.ndarray  # ω̇* world [rad/s²]
    waypoint: int                 # index of the waypoint the current leg/dwell goes to
    dwelling: bool                # True while holding at `waypoint`
    cycle: int                    # completed returns to waypoint 0 (0 before the first)


def rpy_to_matrix(rpy) -> np.ndarray:
    return pin.rpy.rpyToMatrix(*np.asarray(rpy, float))


def quintic(tau: float):
    """s, ds/dτ, d²s/dτ² of 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] (zero velocity/acceleration at both ends);
    τ a number or an array."""
    tau = min(max(tau, 0.0), 1.0) if isinstance(tau, float) else np.clip(tau, 0.0, 1.0)
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


class PickAndPlace:
    """Starts at the measured pose, goes to waypoint 0, then 0→1→…→N−1(→0 …) with dwells.

    With repeat=False the reference stops at the last waypoint and holds it.
    """

    def __init__(self, waypoints_m, rotations, segment_duration_s: float, dwell_s: float,
                 repeat: bool = True):
        self.waypoints = np.asarray(waypoints_m, float).reshape(-1, 3)
        self.rotations = [np.asarray(R, float) for R in rotations]
        if len(self.rotations) != len(self.waypoints):
            raise ValueError("one orientation per waypoint is required")
        if segment_duration_s <= 0 or dwell_s < 0:
            raise ValueError("segment_duration_s must be > 0 and dwell_s >= 0")
        self.T, self.dwell, self.repeat = float(segment_duration_s), float(dwell_s), repeat
        self.start_position = None
        self.start_rotation = None
        self.t0 = 0.0
        self._leg_cache = (None, None)   # (leg index, its constants)

    @property
    def leg_period_s(self) -> float:
        return self.T + self.dwell

    @property
    def cycle_period_s(self) -> float:
        return len(self.waypoints) * self.leg_period_s

    def start(self, position, rotation, t0_s: float) -> None:
        self.start_position = np.asarray(position, float).copy()
        self.start_rotation = np.asarray(rotation, float).copy()
        self.t0 = float(t0_s)
        self._leg_cache = (None, None)

    def _leg(self, k: int):
        """Endpoints of leg k (leg 0 starts at the initial pose)."""
        N = len(self.waypoints)
        to = k % N
        if k == 0:
            return self.start_position, self.start_rotation, to
        frm = (k - 1) % N
        return self.waypoints[frm], self.rotations[frm], to

    def n_legs(self) -> float:
        return np.inf if self.repeat else len(self.waypoints)

    def positions(self, ts) -> np.ndarray:
        """(len(ts), 3) reference positions at the times ts [s]: sample(t).position, vectorised."""
        if self.start_position is None:
            raise RuntimeError("PickAndPlace.start() must be called with the initial pose")
        t = np.maximum(0.0, np.asarray(ts, float) - self.t0)
        k = np.floor(t / self.leg_period_s)
        last = self.n_legs() - 1
        tl = np.where(k > last, self.leg_period_s, t - k * self.leg_period_s)
        k = np.minimum(k, last).astype(int)
        s = quintic(tl / self.T)[0]
        out = np.empty((len(t), 3))
        for leg in np.unique(k):
            p0, _, to = self._leg(int(leg))
            at = k == leg
            out[at] = p0 + s[at, None] * (self.waypoints[to] - p0)
        return out

    def sample(self, t_s: float, kernel=None) -> CartesianReference:
        """The reference at t_s; `kernel`: leg_reference or its compiled twin (None: leg_reference)."""
        if self.start_position is None:
            raise RuntimeError("PickAndPlace.start() must be called with the initial pose")
        t = max(0.0, t_s - self.t0)
        k = int(t // self.leg_period_s)
        if k >= self.n_legs():
            k = int(self.n_legs()) - 1
            tl = self.leg_period_s
        else:
            tl = t - k * self.leg_period_s
        if self._leg_cache[0] != k:      # a leg's constants, once per leg
            p0, R0, to = self._leg(k)
            u = pin.log3(R0.T @ self.rotations[to])  # body-frame rotation vector of the leg
            self._leg_cache = (k, (p0, R0, to, self.waypoints[to] - p0, u, R0 @ u))
        p0, R0, to, dp, u, w_dir = self._leg_cache[1]
        s, ds, dds = quintic(tl / self.T)
        p, v, a, R, w, dw = (kernel or leg_reference)(p0, dp, R0, u, w_dir, s, ds / self.T, dds / self.T ** 2)
        N = len(self.waypoints)
        cycle = (k - 1) // N + (1 if (tl >= self.T and to == 0) else 0) if k >= 1 else 0
        return CartesianReference(p, v, a, R, w, dw, to, tl >= self.T, max(cycle, 0))


def leg_reference(p0, dp, R0, u, w_dir, s: float, ds: float, dds: float):
    """The reference on a leg from p0, R0 along dp (position) and u (body-frame rotation vector;
    w_dir = R0 u, its world direction) at the path parameter s and its time derivatives ṡ, s̈:
    position, linear velocity and acceleration, rotation R0·exp3(s u), angular velocity and
    acceleration. The reference of the compiled kernel (arm_model.cpp's leg_reference)."""
    return p0 + s * dp, ds * dp, dds * dp, R0 @ pin.exp3(s * u), ds * w_dir, dds * w_dir
