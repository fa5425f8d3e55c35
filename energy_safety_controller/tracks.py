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

import itertools
import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

POSITION_TOLERANCE_M = 1e-9  # round-off allowed on top of the speed bound when judging a jump
_VERSIONS = itertools.count(1)  # every change of a track's state gets a number no other change has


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


def estimate_margins(b: ObstacleBounds, sample_interval_s: float, horizon_s: float,
                     velocity_known: bool, speed_estimate_m_s: float) -> tuple[float, float]:
    """(δv, δp) at `horizon_s` after the newest sample, for |v| ≤ v_h and |a| ≤ a_h.

    A finite difference over an interval h is the mean velocity over it, off by at most a_h·h/2
    from the velocity at its end; constant-velocity extrapolation over τ adds a_h·τ to the
    velocity error and ∫ a_h(h/2 + s) ds = a_h(hτ/2 + τ²/2) to the position error. Both are capped
    by what the speed bound allows (|v_true − v̂| ≤ v_h + |v̂|). Unknown velocity: δv = v_h.
    Scalars, or arrays (one per track: `b` holding arrays of v_h and a_h; the same operations).
    """
    v_h, a_h = b.max_speed_m_s, b.max_acceleration_m_s2
    if isinstance(horizon_s, np.ndarray):
        tau = np.maximum(horizon_s, 0.0)
        cap = v_h + speed_estimate_m_s
        h = sample_interval_s
        dv = np.where(velocity_known, np.minimum(a_h * (0.5 * h + tau), cap), v_h)
        dp = np.where(velocity_known, np.minimum(a_h * (0.5 * h * tau + 0.5 * tau * tau), cap * tau), v_h * tau)
        return dv, dp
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
        self._timeout_s = float(timeout_s)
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

    @property
    def timeout_s(self) -> float:
        return self._timeout_s

    @timeout_s.setter
    def timeout_s(self, value: float) -> None:
        self._timeout_s = float(value)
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
        # on Python floats, component by component (numpy's per-call cost on 3-vectors is most of
        # an update): the same operations as on the vectors, in the same order
        h = stamp_s - self.stamp_s
        v_h = self.bounds.max_speed_m_s
        (x, y, z), (x0, y0, z0) = p.tolist(), self.position.tolist()
        dx, dy, dz = x - x0, y - y0, z - z0
        if math.sqrt(dx * dx + dy * dy + dz * dz) > v_h * h + POSITION_TOLERANCE_M:
            self.counts["reacquisitions"] += 1
            self._restart(p, stamp_s, broken=True)
            return None
        vx, vy, vz = dx / h, dy / h, dz / h                 # the finite difference
        broken, residual = False, 0.0
        if self.velocity_known:
            ux, uy, uz = self.velocity.tolist()
            sx, sy, sz = vx - ux, vy - uy, vz - uz          # its step from the filtered velocity
            allowed = self.bounds.max_acceleration_m_s2 * 0.5 * (self.sample_interval_s + h)
            n = math.sqrt(sx * sx + sy * sy + sz * sz)
            if n > allowed + POSITION_TOLERANCE_M / h:
                k = allowed / n
                sx, sy, sz = sx * k, sy * k, sz * k
                broken, residual = True, n - allowed
                self.counts["acceleration_limited"] += 1
            vx, vy, vz = ux + sx, uy + sy, uz + sz
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > v_h:   # cannot happen after the jump test; kept as a bound
            k = v_h / speed
            vx, vy, vz = vx * k, vy * k, vz * k
        self.unconfirmed = max(0, self.unconfirmed - 1)
        self.position, self.stamp_s, self.velocity = p, float(stamp_s), np.array([vx, vy, vz])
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
        """What every estimate until the next sample shares: |v̂| and δv once the next sample is due;
        a new `version` (TrackSet restacks)."""
        self.version = next(_VERSIONS)
        self.speed_m_s = math.sqrt(float(self.velocity.dot(self.velocity)))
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


# -- every track at once (the tick's path; ObstacleTrack.estimate is the reference) -----------------
# A track's state as one row of floats; an estimate as one row of floats.
STATE_COLUMNS = ("has_position", "px", "py", "pz", "vx", "vy", "vz", "stamp_s", "velocity_known",
                 "sample_interval_s", "velocity_residual_m_s", "speed_m_s", "speed_margin_due_m_s",
                 "max_speed_m_s", "max_acceleration_m_s2", "timeout_s", "bounds_broken")
ESTIMATE_COLUMNS = ("state", "px", "py", "pz", "vx", "vy", "vz", "position_margin_m", "speed_margin_m_s",
                    "speed_margin_interval_m_s", "bounds_broken", "age_s")
_STATES = (TrackState.UNSEEN, TrackState.TRACKING, TrackState.STALE)   # the `state` column's codes


def track_state_row(tr: ObstacleTrack) -> list:
    """One track's state as STATE_COLUMNS."""
    b = tr.bounds
    p = (0.0, 0.0, 0.0) if tr.position is None else tr.position.tolist()
    return [float(tr.position is not None), *p, *tr.velocity.tolist(),
            math.nan if tr.stamp_s is None else tr.stamp_s, float(tr.velocity_known), tr.sample_interval_s,
            tr.velocity_residual_m_s, tr.speed_m_s, tr.speed_margin_due_m_s, b.max_speed_m_s,
            b.max_acceleration_m_s2, tr.timeout_s, float(tr.bounds_broken)]


def estimate_tracks(S: np.ndarray, t_s: float) -> np.ndarray:
    """Every track's estimate at t_s (ESTIMATE_COLUMNS) from their states S (STATE_COLUMNS): what
    ObstacleTrack.estimate gives, row by row, the same operations in the same order (the
    reference of the compiled kernel; test_tracks holds the three equal)."""
    has, P, V, stamp, known, h, resid, speed, due, v_h, a_h, timeout, broken = (
        S[:, 0] > 0, S[:, 1:4], S[:, 4:7], S[:, 7], S[:, 8] > 0, S[:, 9], S[:, 10], S[:, 11], S[:, 12],
        S[:, 13], S[:, 14], S[:, 15], S[:, 16])
    with np.errstate(invalid="ignore"):
        age = np.maximum(np.where(has, t_s - stamp, 0.0), 0.0)
        stale = has & (age > timeout) & (v_h > 0.0)
        tracking = has & ~stale
        dv, dp = estimate_margins(ObstacleBounds(v_h, a_h), h, age, known, speed)
        dv = dv + resid
        dp = dp + resid * age
        dv_due = np.where(age < h, due, dv)
    out = np.empty((len(S), len(ESTIMATE_COLUMNS)))
    out[:, 0] = np.where(tracking, 1.0, np.where(stale, 2.0, 0.0))
    out[:, 1:4] = np.where(tracking[:, None], P + V * age[:, None], np.where(has[:, None], P, np.nan))
    out[:, 4:7] = np.where(tracking[:, None], V, 0.0)
    out[:, 7] = np.where(tracking, dp, np.inf)
    out[:, 8] = np.where(tracking, dv, np.inf)
    out[:, 9] = np.where(tracking, dv_due, np.inf)
    out[:, 10] = np.where(has, broken, 0.0)
    out[:, 11] = np.where(has, age, np.inf)
    return out


class TrackEstimates:
    """Every track's estimate at one time as arrays (row k: track k, ESTIMATE_COLUMNS), and each as
    a TrackEstimate on indexing or iteration."""

    def __init__(self, rows: np.ndarray):
        self.rows = rows
        self.position, self.velocity = rows[:, 1:4], rows[:, 4:7]   # NaN position: never seen
        self.margins = rows[:, 7:10]          # δp, δv, δv once the next sample is due
        # made at once: functools.cached_property takes a lock on each first read (Python 3.11),
        # more than these cost
        self.tracking = rows[:, 0] == 1.0
        self.all_tracking = bool(self.tracking.all())
        self.bounds_broken = rows[:, 10] > 0

    def seen(self) -> np.ndarray:
        """Tracks with a position (tracking or stale, not UNSEEN)."""
        return self.rows[:, 0] != 0.0

    def states(self) -> list[TrackState]:
        return [_STATES[int(c)] for c in self.rows[:, 0].tolist()]

    @classmethod
    def of(cls, estimates) -> "TrackEstimates":
        """From TrackEstimate objects, in order."""
        return cls(np.array([[float(_STATES.index(e.state)),
                              *((math.nan,) * 3 if e.position is None else np.asarray(e.position, float).tolist()),
                              *np.asarray(e.velocity, float).tolist(), e.position_margin_m, e.speed_margin_m_s,
                              e.speed_margin_interval_m_s, float(e.bounds_broken), e.age_s] for e in estimates],
                            float).reshape(-1, len(ESTIMATE_COLUMNS)))

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        code, px, py, pz, vx, vy, vz, dp, dv, due, broken, age = self.rows[k].tolist()
        state = _STATES[int(code)]
        if state is TrackState.UNSEEN:
            return TrackEstimate(state, None, np.zeros(3), math.inf, math.inf, False, math.inf)
        return TrackEstimate(state, np.array([px, py, pz]), np.array([vx, vy, vz]), dv, dp, bool(broken), age, due)

    def __iter__(self):
        return (self[k] for k in range(len(self)))


class TrackSet:
    """The tracks' states stacked (STATE_COLUMNS), restacked only when one of them changed (a sample,
    a restart, new bounds or timeout): a tick estimates every track with one kernel call."""

    def __init__(self, tracks):
        self.tracks = list(tracks)
        self._versions: tuple = ()
        self._states = np.zeros((0, len(STATE_COLUMNS)))

    def states(self) -> np.ndarray:
        versions = tuple([tr.version for tr in self.tracks])   # a list first: faster than a generator
        if versions != self._versions:
            self._states = np.array([track_state_row(tr) for tr in self.tracks], float).reshape(
                len(self.tracks), len(STATE_COLUMNS))
            self._versions = versions
        return self._states

    def estimate(self, t_s: float, kernel=estimate_tracks) -> TrackEstimates:
        return TrackEstimates(kernel(self.states(), t_s))
