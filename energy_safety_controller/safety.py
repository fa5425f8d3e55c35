"""The energy safety criterion of Meguenani et al. (eqs. 2-9): zones, E_limit(d), signed indicator."""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np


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
    if d <= p.d_safe_m:
        return Zone.SAFE
    if d <= p.d_max_m:
        return Zone.WORKING
    return Zone.FREE


def energy_limit(d: float, p: EnergyLimitParams) -> float:
    """E_limit(d) [J] (eqs. 4, 6, Fig. 3); +inf beyond d_max.

    The limit jumps from E_safe + k (d_max - d_safe) to +inf at d_max. A state that enters the
    working zone with more energy than that cannot be helped at the boundary; such entries are
    reported separately (entry excess), and the constraint is enforced from the next step on.
    """
    z = zone(d, p)
    if z is Zone.FREE:
        return math.inf
    if z is Zone.SAFE:
        return p.E_safe_J
    return p.E_safe_J + p.k_N * (d - p.d_safe_m)


def signed_indicator(equivalent_mass_kg: float, approach_speed_m_s: float) -> float:
    """S = ½ sign(v) m_eq v² (eq. 8), v > 0 when closing in on the obstacle [J]."""
    return 0.5 * math.copysign(1.0, approach_speed_m_s) * equivalent_mass_kg * approach_speed_m_s ** 2


def unsigned_indicator(equivalent_mass_kg: float, approach_speed_m_s: float) -> float:
    """S = ½ m_eq v² (eq. 3) [J]."""
    return 0.5 * equivalent_mass_kg * approach_speed_m_s ** 2


def max_approach_speed(energy_J: float, equivalent_mass_kg: float) -> float:
    """Largest v with ½ sign(v) m_eq v² <= E: sign(E) √(2|E|/m_eq) [m/s]; the signed form is monotone."""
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
                  radius: float, obstacle_velocity: np.ndarray) -> PairGeometry:
    delta = np.asarray(centre, float) - np.asarray(point, float)
    norm = float(np.linalg.norm(delta))
    n = delta / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
    v = float(n @ (np.asarray(point_velocity, float) - np.asarray(obstacle_velocity, float)))
    return PairGeometry(norm - radius, n, v)


class ObstacleTrack:
    """Last stamped position of one obstacle and its finite-difference velocity."""

    def __init__(self, name: str, radius_m: float):
        self.name = name
        self.radius_m = float(radius_m)
        self.position: np.ndarray | None = None
        self.velocity = np.zeros(3)
        self.stamp_s: float | None = None

    def update(self, position, stamp_s: float) -> None:
        position = np.asarray(position, float)
        if self.stamp_s is not None and stamp_s > self.stamp_s and self.position is not None:
            self.velocity = (position - self.position) / (stamp_s - self.stamp_s)
        elif self.stamp_s is not None and stamp_s < self.stamp_s:
            return  # out-of-order sample
        self.position = position
        self.stamp_s = stamp_s

    def predict(self, t_s: float) -> np.ndarray:
        """Constant-velocity position at time t_s."""
        if self.position is None:
            raise RuntimeError(f"obstacle '{self.name}' has no position yet")
        return self.position + self.velocity * max(0.0, t_s - self.stamp_s)
