"""Fail-safe policies shared by the controller and the plant: the tick outcome and the brake law."""
from __future__ import annotations

from enum import IntEnum

import numpy as np


class Outcome(IntEnum):
    """What a tick's torque is worth. The values are those written to logs and bags (3 is the
    logs' NOT_APPLIED, bag_io); `severity` orders them when aggregating (worst dominates)."""

    SOLVED = 0     # every constraint met for this tick's data, verified after the solve
    RELAXED = 1    # rows truly conflict (each relaxed by its least violation), or the obstacle
                   # input broke its bounds, or a pair within d_max had no row
    FALLBACK = 2   # no QP answer could be verified: the brake
    YIELDING = 4   # every row met, but at some pair the obstacle's own approach exceeds E_limit:
                   # that row only asks the arm's own approach to decay as under the brake law
    CONTACT = 5    # the momentum observer sees a contact: the reaction's torque (contact.reaction),
                   # not the QP's

    @property
    def severity(self) -> int:
        return _SEVERITY[self]


_SEVERITY = {Outcome.SOLVED: 0, Outcome.YIELDING: 1, Outcome.RELAXED: 2, Outcome.CONTACT: 3,
             Outcome.FALLBACK: 4}


def brake_torque(M: np.ndarray, b: np.ndarray, qd: np.ndarray, gain_1_s: float,
                 torque_limit: np.ndarray) -> np.ndarray:
    """τ = b(q, q̇) − K M(q) q̇, clipped to the torque box: q̈ = −K q̇ where the box allows.

    Gravity/Coriolis compensation plus mass-weighted damping: the kinetic energy decays as
    e^(−2Kt), every joint brakes at once, and the explicit step is stable for K·δt < 2. Never NaN
    for finite inputs, never zero torque against gravity.
    """
    return np.clip(b - gain_1_s * (M @ qd), -torque_limit, torque_limit)


def holds(age_steps: int, max_hold_steps: int, allowed_steps: int | None = None) -> bool:
    """Whether the robot still applies a command `age_steps` steps after the state it answers
    (0: its own step), or brakes: a command is used for at most `max_hold_steps` steps (sim.max_hold_steps),
    and held for at most the `allowed_steps` after its own that its controller allows (None: it did not say)."""
    return age_steps < max_hold_steps and (allowed_steps is None or age_steps <= allowed_steps)


def brake_decay(gain_1_s: float, dt: float) -> float:
    """Per-tick factor of the brake law's decay, q̇' = (1 − Kδt) q̇ (the explicit step)."""
    return 1.0 - gain_1_s * dt


class StatusWindow:
    """Tick outcomes between two diagnostics reports: the worst one, counts, and the reasons.

    `report()` gives (level, message, values) with level 0 OK, 1 WARN, 2 ERROR (the
    diagnostic_msgs levels) and starts a new window; totals carry on."""

    def __init__(self):
        self.total = {o.name.lower(): 0 for o in Outcome}
        self._reset()

    def _reset(self):
        self.window = {o.name.lower(): 0 for o in Outcome}
        self.worst = None
        self.worst_status = ""
        self.conservative = 0
        self.safety_off = 0
        self.faults: set[str] = set()

    def add(self, tel) -> None:
        name = tel.outcome.name.lower()
        self.window[name] += 1
        self.total[name] += 1
        if self.worst is None or tel.outcome.severity > self.worst.severity:
            self.worst, self.worst_status = tel.outcome, tel.status
        self.conservative += bool(tel.conservative)
        self.safety_off += not tel.safety_enabled
        self.faults.update(tel.obstacle_faults)

    def report(self) -> tuple[int, str, dict]:
        w = self.window
        n = sum(w.values())
        values = {f"ticks_{k}": str(v) for k, v in w.items()}
        values.update({f"total_{k}": str(v) for k, v in self.total.items()})
        values["conservative_ticks"] = str(self.conservative)
        if n == 0:
            level, msg = 1, "no tick since the last report (waiting for joint_states?)"
        elif self.worst is Outcome.FALLBACK:
            level, msg = 2, f"{w['fallback']} of {n} ticks braked (fallback): {self.worst_status}"
        elif self.worst is Outcome.CONTACT:
            level, msg = 1, f"{w['contact']} of {n} ticks reacting to a contact: {self.worst_status}"
        elif self.worst is Outcome.RELAXED:
            level, msg = 1, f"{w['relaxed']} of {n} ticks relaxed: {self.worst_status}"
        elif self.safety_off:
            level, msg = 1, f"energy constraint OFF (safety.enabled false) on {self.safety_off} of {n} ticks"
        elif self.conservative:
            level, msg = 1, (f"conservative mode on {self.conservative} of {n} ticks: an obstacle is "
                             "unseen or stale; ½vᵀΛv ≤ E_safe everywhere")
        elif self.worst is Outcome.YIELDING:
            level, msg = 0, (f"{w['yielding']} of {n} ticks yielding (not a fault: an obstacle's own "
                             f"approach exceeds E_limit, every row met): {self.worst_status}")
        else:
            level, msg = 0, f"tracking; energy constraint met on all {n} ticks"
        if self.faults:
            values["obstacle_faults"] = "; ".join(sorted(self.faults))
        self._reset()
        return level, msg, values
