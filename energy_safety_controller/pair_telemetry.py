"""A tick's pair telemetry: one PairTelemetry per (frame, obstacle) pair, or in whole-arm mode the
same as columns (PairTable: what the tick makes and the robot process sends, cheaper than one
object per pair); pair_column and pair_labels read either."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .packing import pack_vectors, unpack_vectors


@dataclass
class PairTelemetry:
    frame: str
    obstacle: str
    distance_m: float          # NaN while the obstacle is unseen
    approach_speed_m_s: float
    equivalent_mass_kg: float
    indicator_J: float
    energy_limit_J: float
    zone: int                  # Zone, or -1 while unseen
    slack: float               # predicted S_{k+1} − E_limit left at the returned τ [J], ≥ 0
    track: str = "tracking"    # TrackState of the obstacle at this tick
    speed_margin_m_s: float = 0.0
    position_margin_m: float = 0.0
    index: int = -1                # into SafetyController.pair_names
    reduced_mass_kg: float = math.nan
    robot_indicator_J: float = math.nan  # S from the arm's own motion alone
    robot_share_J: float = math.nan  # S of the robot's share of the approach (safety.robot_share_speed)
    yielding: bool = False         # the obstacle's own approach exceeds E_limit: the row asks only
                                   # that the arm's own approach decay as under the brake law


PAIR_VALUES = ("distance_m", "approach_speed_m_s", "equivalent_mass_kg", "indicator_J", "energy_limit_J",
               "speed_margin_m_s", "position_margin_m", "reduced_mass_kg", "robot_indicator_J", "robot_share_J")


class PairTable:
    """The whole arm's pair telemetry as columns, as the tick makes it and the robot process sends
    it: `values` (P, len(PAIR_VALUES)), `index` (into SafetyController.pair_names), `zone`,
    `yielding`, `slack`; pair k is link frames[index // len(parts)] against part
    parts[index % len(parts)]. Read as a sequence of PairTelemetry (indexing, iteration), or
    by column (`column`, `labels`) without making them."""

    def __init__(self, values, index, zone, yielding, frames: tuple, parts: tuple, slack=None):
        self.values, self.index, self.zone, self.yielding = values, index, zone, yielding
        self.frames, self.parts = frames, parts
        self.slack = np.zeros(len(index)) if slack is None else slack

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        idx = int(self.index[k])
        link, part = divmod(idx, len(self.parts))
        d, v, m, S, E, dv, dp, mu, S_robot, S_share = self.values[k].tolist()
        return PairTelemetry(self.frames[link], self.parts[part], d, v, m, S, E, int(self.zone[k]),
                             float(self.slack[k]), "tracking", dv, dp, idx, mu, S_robot, S_share,
                             bool(self.yielding[k]))

    def __iter__(self):
        return (self[k] for k in range(len(self)))

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def column(self, name: str) -> np.ndarray:
        """One field for every pair (a PairTelemetry field's name)."""
        if name in PAIR_VALUES:
            return self.values[:, PAIR_VALUES.index(name)]
        return {"slack": self.slack, "index": self.index, "zone": self.zone, "yielding": self.yielding}[name]

    def labels(self) -> list[str]:
        """'link/part' per pair."""
        n = len(self.parts)
        return [f"{self.frames[i // n]}/{self.parts[i % n]}" for i in self.index.tolist()]

    def __reduce__(self):
        data, lengths = pack_vectors((self.values.ravel(), self.slack, self.index, self.zone, self.yielding))
        return _unpickle_pair_table, (data, lengths, self.frames, self.parts)


def _unpickle_pair_table(data, lengths, frames, parts) -> PairTable:
    values, slack, index, zone, yielding = unpack_vectors(data, lengths)
    return PairTable(values.reshape(len(index), len(PAIR_VALUES)), index.astype(int), zone.astype(int),
                     yielding > 0, frames, parts, slack)


def pair_column(pairs, name: str) -> np.ndarray:
    """One PairTelemetry field of every pair, of a PairTable or a list of PairTelemetry."""
    if isinstance(pairs, PairTable):
        return pairs.column(name)
    return np.array([getattr(p, name) for p in pairs], float)


def pair_labels(pairs) -> list[str]:
    """'frame/obstacle' of every pair, of a PairTable or a list of PairTelemetry."""
    return pairs.labels() if isinstance(pairs, PairTable) else [f"{p.frame}/{p.obstacle}" for p in pairs]
