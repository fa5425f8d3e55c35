"""Obstacle tracks that fail safe: bounded, filtered velocity; stale, unseen and re-acquired states.

Policy (README "Faults and what the system does"):
- a non-finite position is rejected with a reason; the track keeps its last valid state;
- a sample that moves farther than the speed bound allows since the last one is a
  re-acquisition: the track restarts there, its velocity is unknown (worst case: the speed bound,
  pointed at the robot), and the ticks that use it, or any of the next `confirm_samples`
  consistent samples, are never `solved` (a glitch lasting that long stays flagged);
- the velocity is the finite difference of consecutive samples, slew-limited by the acceleration
  bound (a filter that adds no lag while the bound holds); a limited step breaks the bound;
- a stamp at or before the last one is dropped (counted); one more than `timeout_s` before it is
  a source restart and resets the track;
- an initial position is a prior, not a measurement: the first sample starts the track afresh;
- extrapolation at constant velocity stops at `timeout_s`; beyond it the obstacle is stale: held
  where last seen, and the controller bounds the energy in every direction (conservative mode).
  An obstacle never seen (no prior, no sample) is treated the same. A known-static obstacle
  (speed bound 0) cannot go stale: where it was last seen is where it is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

POSITION_TOLERANCE_M = 1e-9  # round-off allowed on top of the speed bound when judging a jump


class TrackState(str, Enum):
    UNSEEN = "unseen"          # no prior and no sample yet: conservative mode
    TRACKING = "tracking"      # fresh enough to extrapolate
    STALE = "stale"            # older than timeout_s: held, conservative mode


@dataclass(frozen=True)
class ObstacleBounds:
    """What the obstacle can do between samples (a known-static obstacle has both zero)."""

    max_speed_m_s: float
    max_acceleration_m_s2: float


@dataclass
class TrackEstimate:
    """The obstacle at a query time, with error bounds that hold while its bounds hold."""

    state: TrackState
    position: np.ndarray | None
    velocity: np.ndarray          # estimate [m/s]
    speed_margin_m_s: float       # |v_true − velocity| bound at the query time
    position_margin_m: float      # |p_true − position| bound at the query time
    bounds_broken: bool           # the newest sample broke the speed or acceleration bound
    age_s: float                  # query time − stamp of the newest sample (inf if none)
    speed_margin_interval_m_s: float = math.inf  # δv once the next sample is due (age = interval)


def malformed_sample(name: str, position, stamp_s: float) -> str | None:
    """Why a sample cannot be taken at all (not a finite 3-vector, or a non-finite stamp), or None."""
    p = np.asarray(position, float)
    if p.shape != (3,) or not math.isfinite(stamp_s) or not all(map(math.isfinite, p.tolist())):
        return f"obstacle '{name}': non-finite sample {p.tolist()} at {stamp_s}"
    return None


def _norm3(v) -> float:
    """|v| of a 3-vector (np.linalg.norm's per-call cost is most of a track update)."""
    x, y, z = v.tolist()
    return math.sqrt(x * x + y * y + z * z)


def estimate_margins(b: ObstacleBounds, sample_interval_s: float, horizon_s: float,
                     velocity_known: bool, speed_estimate_m_s: float) -> tuple[float, float]:
    """(δv, δp) at `horizon_s` after the newest sample, for |v| ≤ v_h and |a| ≤ a_h.

    A finite difference over an interval h is the mean velocity over it, off by at most a_h·h/2
    from the velocity at its end; constant-velocity extrapolation over τ adds a_h·τ to the
    velocity error and ∫ a_h(h/2 + s) ds = a_h(hτ/2 + τ²/2) to the position error. Both are capped
    by what the speed bound allows (|v_true − v̂| ≤ v_h + |v̂|). Unknown velocity: δv = v_h.
    """
    v_h, a_h = b.max_speed_m_s, b.max_acceleration_m_s2
    tau = max(horizon_s, 0.0)
    if not velocity_known:
        return v_h, v_h * tau
    cap = v_h + speed_estimate_m_s
    h = sample_interval_s
    dv = min(a_h * (0.5 * h + tau), cap)
    dp = min(a_h * (0.5 * h * tau + 0.5 * tau * tau), cap * tau)
    return dv, dp


class ObstacleTrack:
    """One obstacle: newest valid sample, filtered velocity, counters of every rejection."""

    def __init__(self, name: str, radius_m: float, bounds: ObstacleBounds, timeout_s: float,
                 prior=None, confirm_samples: int = 2):
        self.name = name
        self.radius_m = float(radius_m)
        self._bounds = bounds
        self.timeout_s = float(timeout_s)
        self.confirm_samples = int(confirm_samples)
        self.unconfirmed = 0              # consistent samples still owed after a re-acquisition
        self.prior = None if prior is None else np.asarray(prior, float)
        self.position: np.ndarray | None = None
        self.stamp_s: float | None = None
        self.measured = False             # a real sample has been taken (not only the prior)
        self.velocity = np.zeros(3)
        self.velocity_known = False
        self.sample_interval_s = 0.0
        self.bounds_broken = False
        self.velocity_residual_m_s = 0.0  # |v_fd − v̂| left by the slew limit (0 while bounds hold)
        self.counts = {"samples": 0, "rejected_nonfinite": 0, "dropped_out_of_order": 0,
                       "reacquisitions": 0, "source_restarts": 0, "acceleration_limited": 0}
        self.last_rejection = ""
        self._refresh()

    @property
    def bounds(self) -> ObstacleBounds:
        return self._bounds

    @bounds.setter
    def bounds(self, b: ObstacleBounds) -> None:
        self._bounds = b
        self._refresh()

    # -- input --------------------------------------------------------------------------------------
    def update(self, position, stamp_s: float) -> str | None:
        """Take one sample; returns None if accepted, else the reason it was rejected."""
        p = np.array(position, float)          # its own copy: the caller may reuse its buffer
        why = malformed_sample(self.name, p, stamp_s)
        if why is not None:
            self.counts["rejected_nonfinite"] += 1
            self.last_rejection = why
            return why
        if self.stamp_s is not None and stamp_s <= self.stamp_s and self.measured:
            if self.stamp_s - stamp_s > self.timeout_s:
                self.counts["source_restarts"] += 1
                self._restart(p, stamp_s, broken=True)
                return None
            self.counts["dropped_out_of_order"] += 1
            self.last_rejection = (f"obstacle '{self.name}': stamp {stamp_s:.6f} s is not after "
                                   f"the last one ({self.stamp_s:.6f} s); dropped")
            return self.last_rejection
        self.counts["samples"] += 1
        if not self.measured:              # first sample: a fresh track, the prior is not used
            self.measured = True
            self._restart(p, stamp_s, broken=False)
            return None
        h = stamp_s - self.stamp_s
        if _norm3(p - self.position) > self.bounds.max_speed_m_s * h + POSITION_TOLERANCE_M:
            self.counts["reacquisitions"] += 1
            self._restart(p, stamp_s, broken=True)
            return None
        v_fd = (p - self.position) / h
        broken, residual = False, 0.0
        if self.velocity_known:
            step = v_fd - self.velocity
            allowed = self.bounds.max_acceleration_m_s2 * 0.5 * (self.sample_interval_s + h)
            n = _norm3(step)
            if n > allowed + POSITION_TOLERANCE_M / h:
                step *= allowed / n
                broken, residual = True, n - allowed
                self.counts["acceleration_limited"] += 1
            v = self.velocity + step
        else:
            v = v_fd
        speed = _norm3(v)
        if speed > self.bounds.max_speed_m_s:   # cannot happen after the jump test; kept as a bound
            v *= self.bounds.max_speed_m_s / speed
        self.unconfirmed = max(0, self.unconfirmed - 1)
        self.position, self.stamp_s, self.velocity = p, float(stamp_s), v
        self.velocity_known, self.sample_interval_s = True, h
        self.bounds_broken = broken or self.unconfirmed > 0
        self.velocity_residual_m_s = residual
        self._refresh()
        return None

    def _restart(self, p, stamp_s, broken: bool) -> None:
        self.unconfirmed = self.confirm_samples if broken else 0
        self.position, self.stamp_s = p, (None if stamp_s is None else float(stamp_s))
        self.velocity = np.zeros(3)
        self.velocity_known, self.sample_interval_s, self.bounds_broken = False, 0.0, broken
        self.velocity_residual_m_s = 0.0
        self._refresh()

    def _refresh(self) -> None:
        """What every estimate until the next sample shares: |v̂| and δv once the next sample is due."""
        self.speed_m_s = math.sqrt(float(self.velocity @ self.velocity))
        self.speed_margin_due_m_s = estimate_margins(self.bounds, self.sample_interval_s, self.sample_interval_s,
                                                     self.velocity_known, self.speed_m_s)[0] \
            + self.velocity_residual_m_s

    def start(self, t_s: float) -> None:
        """At the first tick: a prior counts as seen then, with unknown velocity."""
        if self.position is None and self.prior is not None:
            self._restart(self.prior.copy(), t_s, broken=False)

    # -- query ------------------------------------------------------------------------------------------
    def estimate(self, t_s: float) -> TrackEstimate:
        if self.position is None:
            return TrackEstimate(TrackState.UNSEEN, None, np.zeros(3), math.inf, math.inf, False, math.inf)
        age = t_s - self.stamp_s
        if age < 0.0:
            age = 0.0
        if age > self.timeout_s and self.bounds.max_speed_m_s > 0.0:   # a static one cannot go stale
            return TrackEstimate(TrackState.STALE, self.position.copy(), np.zeros(3), math.inf,
                                 math.inf, self.bounds_broken, age)
        dv, dp = estimate_margins(self.bounds, self.sample_interval_s, age, self.velocity_known, self.speed_m_s)
        dv += self.velocity_residual_m_s
        dp += self.velocity_residual_m_s * age
        dv_due = self.speed_margin_due_m_s if age < self.sample_interval_s else dv
        return TrackEstimate(TrackState.TRACKING, self.position + self.velocity * age,
                             self.velocity.copy(), dv, dp, self.bounds_broken, age, dv_due)

    def reset(self) -> None:
        """Forget every sample (the prior stays; counters too)."""
        self.measured = False
        self._restart(None, None, broken=False)
