"""Obstacle trajectories shared by obstacle_node and the in-process runs, and their sampling."""
from __future__ import annotations

import math

import numpy as np

from .params import OBSTACLE, Config


def _distance_travelled(L: float, v: float, a: float, t: float) -> float:
    """Path length covered after t on a line of length L: trapezoidal speed (a > 0) or instant."""
    if a <= 0.0:
        return min(v * t, L)
    t_acc = v / a
    if a * t_acc * t_acc > L:           # triangular profile: never reaches v
        t_acc = math.sqrt(L / a)
        v = a * t_acc
    d_acc = 0.5 * a * t_acc * t_acc
    t_cruise = (L - 2 * d_acc) / v
    if t <= t_acc:
        return 0.5 * a * t * t
    if t <= t_acc + t_cruise:
        return d_acc + v * (t - t_acc)
    tb = min(t - t_acc - t_cruise, t_acc)
    return min(L, d_acc + v * t_cruise + v * tb - 0.5 * a * tb * tb)


def obstacle_position(cfg: Config, t_s: float) -> np.ndarray:
    """Position [m] at time t_s of an obstacle_node config: static, oscillate or approach."""
    assert cfg.node == OBSTACLE
    a = np.asarray(cfg["start_m"], float)
    b = np.asarray(cfg["end_m"], float)
    tm = max(0.0, t_s - cfg["start_delay_s"])
    length = float(np.linalg.norm(b - a))
    if cfg["motion"] == "static" or length == 0.0 or cfg["speed_m_s"] == 0.0:
        return a
    if cfg["motion"] == "approach":
        s = _distance_travelled(length, cfg["speed_m_s"], cfg["acceleration_m_s2"], tm) / length
        return a + s * (b - a)
    phase = (cfg["speed_m_s"] * tm / length) % 2.0  # oscillate: triangle wave a → b → a
    return a + (phase if phase <= 1.0 else 2.0 - phase) * (b - a)


def latest_sample_time(rate_hz: float, t_s: float, t0_s: float = 0.0) -> float:
    """Stamp of the newest sample published at or before t_s by a source at rate_hz from t0_s."""
    k = math.floor((t_s - t0_s) * rate_hz + 1e-9)
    return t0_s + max(k, 0) / rate_hz


def interpolate_samples(stamps: np.ndarray, positions: np.ndarray, t_s):
    """(position, velocity) at t_s from stamped samples: linear between the two that bracket it,
    the velocity that segment's slope; held (velocity 0) outside them. The one function the
    in-process measurement and the bag replay both use, so that both see the same obstacle.
    t_s a scalar: (3,) each; an array (T,): (T, 3) each, the same numbers per time."""
    t = np.asarray(t_s, float)
    if t.ndim == 0:   # the same operations on one time, without the arrays' per-call cost
        k = int(np.searchsorted(stamps, t, side="right"))
        lo = max(k - 1, 0)
        if 0 < k < len(stamps):
            v = (positions[k] - positions[lo]) / (stamps[k] - stamps[lo])
            return positions[lo] + v * (t - stamps[lo]), v
        return positions[lo].copy(), np.zeros(positions.shape[1])
    k = np.searchsorted(stamps, t, side="right")
    lo, hi = np.maximum(k - 1, 0), np.minimum(k, len(stamps) - 1)
    inside = ((k > 0) & (k < len(stamps)))[:, None]
    t0 = stamps[lo]
    v = np.where(inside, (positions[hi] - positions[lo]) / np.where(inside, (stamps[hi] - t0)[:, None], 1.0), 0.0)
    return np.where(inside, positions[lo] + v * (t - t0)[:, None], positions[lo]), v
