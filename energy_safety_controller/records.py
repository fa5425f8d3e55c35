"""What the tick and the loop report: a tick's Telemetry (with its ContactState), the robot's
Period and the loop's LoopStats. Light on purpose (numpy, no model, no solver): the robot process
pickles them into control_node's ROS side, which unpickles them without loading the controller."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from .failsafe import Outcome
from .packing import pack_vectors, unpack_vectors
from .pair_telemetry import PairTable, PairTelemetry   # Telemetry.pairs' types


def _unpickle_contact_state(data, lengths, active, reacting, joint, link, loaded_joint, loaded_link, method,
                            onset_s, released_s) -> ContactState:
    residual, force, point = unpack_vectors(data, lengths)
    return ContactState(residual, active, reacting, joint, link, loaded_joint, loaded_link, force, point, method,
                        onset_s, released_s)


@dataclass
class ContactState:
    """One tick's view of contact. `active`: over threshold now or not yet released; `reacting`:
    the reaction holds (active, or gone for less than release_s)."""

    residual_N_m: np.ndarray
    active: bool = False
    reacting: bool = False
    joint: int = -1              # the joint whose link the contact is estimated on (identify)
    link: str = ""
    loaded_joint: int = -1       # isolation: the last joint r shows loaded; the contact is on its link or beyond
    loaded_link: str = ""
    force_N: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))   # F̂ on the arm, base frame
    point_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))   # where F̂ is taken to act
    method: str = ""             # "wrench" (r fixes it) or "force at link" (least squares, point assumed)
    onset_s: float = math.nan    # when this contact was detected
    released_s: float = math.nan  # when r fell under the release thresholds (NaN: still in contact)

    def __reduce__(self):
        """Pickled with its vectors packed (packing.py): it rides in every period's telemetry."""
        data, lengths = pack_vectors((self.residual_N_m, self.force_N, self.point_m))
        return _unpickle_contact_state, (data, lengths, self.active, self.reacting, self.joint, self.link,
                                         self.loaded_joint, self.loaded_link, self.method, self.onset_s,
                                         self.released_s)

    @property
    def force_norm_N(self) -> float:
        return float(np.linalg.norm(self.force_N))

    def describe(self, reaction: str) -> str:
        """One line: what is known (a seen pair, or the last loaded joint) apart from what is estimated."""
        f = self.force_N
        state = "in contact" if self.active else f"released {self.released_s:.3f} s, holding"
        force = f"F̂ = {self.force_norm_N:.1f} N [{f[0]:+.1f}, {f[1]:+.1f}, {f[2]:+.1f}]"
        if self.method == "perceived pair":
            where = f"contact at {self.link} (joint {self.joint + 1}, a pair perception sees): {force}"
        else:
            where = (f"contact from the joint torques: joint {self.loaded_joint + 1} the last loaded, so on "
                     f"{self.loaded_link} or beyond; {force} estimated at {self.link} ({self.method})")
        return f"{where}, {state}; reaction {reaction}"


@dataclass
class Telemetry:
    """One tick's report: its outcome and why, the solver's figures, each pair's values, the contact view."""

    t_s: float
    pairs: list[PairTelemetry] | PairTable = field(default_factory=list)   # a PairTable in whole-arm mode
    outcome: Outcome = Outcome.SOLVED
    status: str = ""
    iterations: int = 0
    linearisations: int = 0
    solve_time_s: float = 0.0
    joint_slack_max: float = 0.0
    energy_slack_max: float = 0.0
    torque_projection_N_m: float = 0.0
    position_error_m: float = 0.0
    orientation_error_rad: float = 0.0
    waypoint: int = 0
    dwelling: bool = False
    error_saturated: bool = False  # the PD used a saturated error this tick
    safety_enabled: bool = True
    conservative: bool = False     # an obstacle is unseen or stale: ½vᵀΛv ≤ E_safe everywhere
    cartesian_energy_J: list = field(default_factory=list)  # ½vᵀΛv per safety point, now (conservative mode)
    conservative_points_m: np.ndarray | None = None  # whole arm, conservative: each object's bounded point, in its frame
    obstacle_faults: list = field(default_factory=list)     # reasons this tick cannot be SOLVED
    yielding: str = ""             # why the tick yields (pairs whose obstacle's own approach exceeds E_limit)
    contact: ContactState | None = None   # the momentum observer's residual and the contact, if any
    force_rows: list = field(default_factory=list)   # (pair, F [N]) of the quasi-static force rows
    pairs_with_rows: int = -1      # whole_arm: pairs[:n] have rows (the rest were dropped); -1: all
    dropped_pairs: int = 0

    @property
    def solved(self) -> bool:
        return self.outcome is Outcome.SOLVED

    def __reduce__(self):
        """Pickled as its values in field order, without their names (the robot process sends
        every period's)."""
        return Telemetry, tuple(getattr(self, name) for name in _TELEMETRY_FIELDS)


_TELEMETRY_FIELDS = tuple(f.name for f in fields(Telemetry))


@dataclass
class Period:
    """One step of the robot: the state it started from, the torque it applied and why."""

    t_s: float
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    kind: str                  # "commanded" (this period's answer), "held", "braked"
    tau_applied: np.ndarray = None   # what the step that led to this state applied (joint_states effort)
    contact_force_N: np.ndarray = None
    link_contacts: dict = None
    telemetry: object = None   # the tick's Telemetry (commanded periods)
    exec_s: float = math.nan   # update()'s run time
    lateness_s: float = math.nan  # wake-up after the period's deadline
    cycle_s: float = math.nan     # wake-up → torque written (read + update + write), periods answered in time

    def __reduce__(self):
        """Pickled with its vectors packed (packing.py), the per-body link contacts' among them:
        the robot process sends every period."""
        contacts = self.link_contacts
        bodies = None if contacts is None else tuple(contacts)
        data, lengths = pack_vectors((self.q, self.qd, self.tau, self.tau_applied, self.contact_force_N,
                                      *(() if contacts is None else contacts.values())))
        return _unpickle_period, (data, lengths, self.t_s, self.kind, bodies, self.telemetry,
                                  self.exec_s, self.lateness_s, self.cycle_s)


def _unpickle_period(data, lengths, t_s, kind, bodies, telemetry, exec_s, lateness_s, cycle_s) -> Period:
    q, qd, tau, tau_applied, contact_force_N, *per_body = unpack_vectors(data, lengths)
    link_contacts = None if bodies is None else dict(zip(bodies, per_body))
    return Period(t_s, q, qd, tau, kind, tau_applied, contact_force_N, link_contacts, telemetry, exec_s,
                  lateness_s, cycle_s)


@dataclass
class LoopStats:
    """As ros2_control reports them: periodicity, execution time, overruns, consecutive misses."""

    periods: int = 0
    commanded: int = 0
    held: int = 0
    braked: int = 0
    overruns: int = 0
    missed_periods: int = 0
    max_consecutive_misses: int = 0
    dropped_late_answers: int = 0
    update_faults: int = 0     # update() raised: that period braked
    started_s: float = math.nan    # the loop's clock at its first and last period
    ended_s: float = math.nan
    exec_s: deque = field(default_factory=lambda: deque(maxlen=100_000))
    lateness_s: deque = field(default_factory=lambda: deque(maxlen=100_000))
    wakeups_s: deque = field(default_factory=lambda: deque(maxlen=100_000))

    def summary(self) -> dict:
        def st(x):
            a = np.asarray(x, float)
            if not a.size:
                return {"mean": None, "std": None, "p99": None, "max": None}
            return {"mean": float(a.mean()), "std": float(a.std()), "p99": float(np.percentile(a, 99)),
                    "max": float(a.max())}
        periodicity = np.diff(np.asarray(self.wakeups_s, float))
        return {"periods": self.periods, "commanded": self.commanded, "held": self.held, "braked": self.braked,
                "overruns": self.overruns, "missed_periods": self.missed_periods,
                "max_consecutive_misses": self.max_consecutive_misses,
                "dropped_late_answers": self.dropped_late_answers, "update_faults": self.update_faults,
                "wall_s": self.ended_s - self.started_s,
                "execution_time_s": st(self.exec_s), "wakeup_lateness_s": st(self.lateness_s),
                "periodicity_s": st(periodicity)}
