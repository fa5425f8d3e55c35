"""Contact from the joints alone: the momentum observer's residual r ≈ τ_ext gives detection (per
joint thresholds, release hysteresis), isolation (the link) and identification (F̂) from r less its
contact-free baseline (the model error), and the reaction torque of the tick that detects it.
Pure: no ROS, no plant."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .dynamics import RobotModel
from .failsafe import brake_torque
from .momentum_observer import MomentumObserver
from .records import ContactState  # the tick's contact view, defined where it pickles lightly

RETRACT_KP_1_S2, RETRACT_KD_1_S = 400.0, 40.0   # the back-off's joint-space PD along the path
PATH_STEP_M = 1e-3                              # the tip's path is remembered at this spacing
PATH_POINTS = 1000                              # ... this many points (1 m of path at most)
IDENTIFY_RCOND = 1e-2                           # least squares: singular values below this × the largest are dropped
IDENTIFY_TIE_THRESHOLDS = 0.8                   # least squares: misfits (in thresholds) this close are a tie
WRENCH_JOINTS = 6                               # from this many joints above the contact, r fixes the whole wrench
PERCEIVED_FIT = 0.3                             # a perceived pair explains r when ‖r + f g‖ ≤ this × ‖r‖
BASELINE_TAU_S = 0.1                            # the model error's residual: a low-pass of r over contact-free ticks
ISOLATE_RATIO = 0.3                             # isolation: r − baseline over this fraction of the thresholds


@dataclass(frozen=True)
class ContactParams:
    enabled: bool
    gain_1_s: float
    threshold_N_m: np.ndarray
    release_ratio: float
    release_s: float
    reaction: str
    comply_damping_1_s: float
    reflex_gain: float
    retract_m: float
    retract_speed_m_s: float
    brake_gain_1_s: float
    memory_s: float = 0.0
    memory_radius_m: float = 0.0
    approach_speed_m_s: float = math.inf

    @classmethod
    def from_config(cls, cfg) -> "ContactParams":
        return cls(cfg["contact.enabled"], cfg["contact.observer_gain_1_s"],
                   np.asarray(cfg["contact.threshold_N_m"], float), cfg["contact.release_ratio"],
                   cfg["contact.release_s"], cfg["contact.reaction"], cfg["contact.comply_damping_1_s"],
                   cfg["contact.reflex_gain"], cfg["contact.retract_m"], cfg["contact.retract_speed_m_s"],
                   cfg["brake.gain_1_s"], cfg["contact.memory_s"], cfg["contact.memory_radius_m"],
                   cfg["contact.approach_speed_m_s"])


_NAN3 = np.full(3, np.nan)
_NAN3.flags.writeable = False   # shared: no contact's F̂ and point


def isolate(residual: np.ndarray, threshold: np.ndarray) -> int:
    """The contact's joint: the highest index whose |r_i| exceeds its threshold (a force on link j
    moves no torque onto joints after j), −1 if none."""
    over = np.flatnonzero(np.abs(residual) > threshold)
    return int(over[-1]) if over.size else -1


def identify(robot: RobotModel, residual: np.ndarray, joint: int, link_frames, tip_frame: int,
             threshold: np.ndarray):
    """(F̂ [N] on the arm, the point it is taken at, how, the joint whose link it is on) from r.

    The contact is on the link of the isolated joint or beyond it: a push whose line passes
    through a joint's axis puts no torque on it (a radial push on a link coaxial with its joint).
    Each candidate link is a segment from its origin to the next link's (the last: to the tip).
    With ≥ WRENCH_JOINTS joints up to the contact and away from a singularity, r = J_6ᵀ w fixes the
    wrench w at the link's origin: F̂ is its force whatever the point, and the link is the
    candidate nearest its line of action. Otherwise, the least-squares force at each candidate's
    middle and end, each joint's misfit in its `threshold` (the model error's scale): the
    candidate nearest the isolated joint whose misfit is within IDENTIFY_TIE_THRESHOLDS of the
    best names the point and its link (a later link's fit of the model error on its joints is no
    evidence). Needs robot.update() at the current state."""
    n = joint + 1
    ends = [robot.point_jacobian(f) for f in list(link_frames[joint:]) + [tip_frame]]
    if n >= WRENCH_JOINTS:
        fid = link_frames[joint]
        J6 = robot.frame_kinematics(fid).jacobian[:, :n]   # LOCAL_WORLD_ALIGNED at the link origin
        w, _, _, sv = np.linalg.lstsq(J6.T, residual[:n], rcond=None)   # sv: J6's singular values
        if sv[-1] > IDENTIFY_RCOND * sv[0]:                # away from a wrist singularity
            F, m, origin = w[:3], w[3:], ends[0][0]
            f2 = float(F.dot(F))
            if f2 < 1e-12:
                return F, origin, "wrench", joint
            on_line, u = origin + _cross3(F, m) / f2, F / math.sqrt(f2)
            a, b = np.array([e[0] for e in ends[:-1]]), np.array([e[0] for e in ends[1:]])
            k = int(np.argmin(_segments_to_line(a, b, on_line, u)))
            return F, 0.5 * (ends[k][0] + ends[k + 1][0]), "wrench", joint + k
    scale = 1.0 / np.asarray(threshold, float)
    fits = []
    for k, ((a, Ja), (b, Jb)) in enumerate(zip(ends[:-1], ends[1:])):
        for point, J in (((a + b) / 2, (Ja + Jb) / 2), (b, Jb)):
            A = J.T * scale[:, None]
            # singular directions (a point on a joint axis) left out, not amplified
            F, *_ = np.linalg.lstsq(A, residual * scale, rcond=IDENTIFY_RCOND)
            fits.append((float(np.linalg.norm(A @ F - residual * scale)), F, point, joint + k))
    best = min(f[0] for f in fits) + IDENTIFY_TIE_THRESHOLDS
    _, F, point, j = next(f for f in fits if f[0] <= best)
    return F, point, "force at the best-fitting point", j


@dataclass(frozen=True)
class PerceivedPairs:
    """The perceived (link, part) pairs within contact distance: where a contact can be seen."""

    links: tuple                 # the link's name, per pair
    joints: np.ndarray           # the joint whose link it is (0-based), per pair
    g: np.ndarray                # (P, n) J_Cᵀ n
    normal: np.ndarray           # (P, 3) unit n, from the link's witness toward the part
    witness_m: np.ndarray        # (P, 3) the link's witness point C

    def __len__(self) -> int:
        return len(self.links)


def identify_perceived(residual: np.ndarray, pairs: PerceivedPairs):
    """(F̂, point, joint, link) if a perceived pair explains r: the part pushes the arm along −n at
    C, r = −f g with f ≥ 0 (least squares, one unknown per pair), within PERCEIVED_FIT of ‖r‖;
    the best fit wins. None if none does."""
    g = pairs.g
    gg = np.maximum(np.vecdot(g, g), 1e-12)
    f = -(g @ residual) / gg
    err = np.linalg.norm(residual[None] + f[:, None] * g, axis=1)
    ok = (f > 0.0) & (err <= PERCEIVED_FIT * float(np.linalg.norm(residual)))
    if not ok.any():
        return None
    k = int(np.argmin(np.where(ok, err, np.inf)))
    return -f[k] * pairs.normal[k], pairs.witness_m[k].copy(), int(pairs.joints[k]), pairs.links[k]


SEGMENT_SAMPLES = np.linspace(0.0, 1.0, 11)[:, None]   # _segments_to_line's points along each segment


def _segments_to_line(a, b, p, u) -> np.ndarray:
    """Distance from each segment a[k]b[k] ((K, 3) ends) to the line through p along unit u,
    sampled at SEGMENT_SAMPLES along it: (K,)."""
    x = a[:, None, :] + SEGMENT_SAMPLES * (b - a)[:, None, :] - p          # (K, S, 3)
    off = x - (x @ u)[..., None] * u
    return np.sqrt(np.vecdot(off, off)).min(axis=1)


def _cross3(a, b) -> np.ndarray:
    """a × b of two 3-vectors (np.cross's per-call cost is most of a wrench's identification)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class ContactMonitor:
    """Observer + detection with hysteresis + isolation + identification, once per tick."""

    def __init__(self, robot: RobotModel, dt: float, gain_1_s: float, tip_frame: int):
        self.robot, self.dt, self.tip_frame = robot, dt, tip_frame
        self.link_frames = [_child_body_frame(robot, j) for j in range(robot.nv)]
        self.link_names = [robot.model.frames[f].name for f in self.link_frames]
        self.observer = MomentumObserver(gain_1_s, dt)
        self.state = ContactState(np.zeros(robot.nv))
        self._retract = None
        self.path: deque = deque(maxlen=PATH_POINTS)   # (q, tip position) of the path the arm came by
        self.memory = None    # (t, tip position) at the last contact's onset
        self.baseline = np.zeros(robot.nv)   # r without contact (model error, payload), frozen in contact

    def near_memory(self, t: float, tip, p: ContactParams) -> bool:
        """Is the tip within memory_radius_m of where it was at a contact less than memory_s ago?"""
        if self.memory is None or t - self.memory[0] > p.memory_s:
            return False
        return float(np.linalg.norm(np.asarray(tip) - self.memory[1])) <= p.memory_radius_m

    def set_gain(self, gain_1_s: float) -> None:
        if gain_1_s != self.observer.gain_1_s:   # a new bandwidth: restart from this state
            self.observer = MomentumObserver(gain_1_s, self.dt)

    def update(self, t: float, q, M, b, qd, tau_applied, p: ContactParams,
               perceived: PerceivedPairs | None = None, step=None) -> ContactState:
        """The contact state at this tick (robot.update at the state done: state_terms).
        `tau_applied`: the torque the step into this state applied; `perceived`: the pairs within
        contact distance (F̂ along the pair's normal where one explains r); `step`: the
        observer's step (MomentumObserver.update)."""
        self.set_gain(p.gain_1_s)
        if not self.state.reacting:
            x = self.robot.frame_position(self.tip_frame)
            if not self.path:
                self.path.append((np.array(q, float), x.copy()))
            else:
                d = x - self.path[-1][1]
                if float(d @ d) >= PATH_STEP_M * PATH_STEP_M:
                    self.path.append((np.array(q, float), x.copy()))
        r = self.observer.update(M, b, qd, tau_applied, step).copy()
        prev = self.state
        s = ContactState(r, force_N=_NAN3, point_m=_NAN3, onset_s=prev.onset_s)
        if not p.enabled:
            self.state = s
            return s
        level = np.abs(r) / p.threshold_N_m          # per joint, in thresholds
        if not prev.active and float(level.max()) <= 1.0:   # the common tick: nothing to see
            if not prev.reacting:
                self.baseline += (r - self.baseline) * min(1.0, self.dt / BASELINE_TAU_S)
                self.state = s
                return s
            return self._release(t, s, prev, p)
        joint = isolate(r, p.threshold_N_m)
        held = prev.active and float(level.max()) >= p.release_ratio
        if joint >= 0 or held:
            s.active = True
            if not prev.active:
                s.onset_s = t
                if p.reaction != "report":   # report only: nothing the arm does changes
                    self.memory = (t, self.robot.frame_position(self.tip_frame))
            # the contact's own torque: r less what the model error put in it before the contact
            r_contact = r - self.baseline
            joint = isolate(r_contact, ISOLATE_RATIO * p.threshold_N_m)
            if joint < 0:   # under the thresholds, not yet released: the link with the most of them
                joint = max(isolate(r, p.release_ratio * p.threshold_N_m), 0)
            s.loaded_joint, s.loaded_link = joint, self.link_names[joint]
            seen = identify_perceived(r_contact, perceived) if perceived is not None and len(perceived) else None
            if seen is not None:
                s.force_N, s.point_m, s.joint, s.link = seen
                s.method = "perceived pair"
            else:
                s.force_N, s.point_m, s.method, joint = identify(self.robot, r_contact, joint, self.link_frames,
                                                                 self.tip_frame, p.threshold_N_m)
                s.joint, s.link = joint, self.link_names[joint]
        elif prev.reacting:
            return self._release(t, s, prev, p)
        s.reacting = s.active
        self.state = s
        return s

    def _release(self, t, s: ContactState, prev: ContactState, p: ContactParams) -> ContactState:
        """Released: the reaction holds for release_s after r fell under the release thresholds."""
        s.released_s = prev.released_s if prev.released_s == prev.released_s else t
        s.joint, s.link, s.force_N, s.point_m, s.method = prev.joint, prev.link, prev.force_N, prev.point_m, prev.method
        s.loaded_joint, s.loaded_link = prev.loaded_joint, prev.loaded_link
        s.reacting = t - s.released_s < p.release_s
        if not s.reacting:
            s.released_s, s.joint, s.link, s.loaded_joint, s.loaded_link = math.nan, -1, "", -1, ""
            s.force_N = s.point_m = _NAN3
        self.state = s
        return s

    def reaction_torque(self, t, q, qd, M, b, torque_limit, p: ContactParams) -> np.ndarray:
        """The torque of a reacting tick (robot.update at the state done)."""
        s = self.state
        if p.reaction == "stop":
            return brake_torque(M, b, qd, p.brake_gain_1_s, torque_limit)
        if p.reaction == "comply":
            tau = brake_torque(M, b, qd, p.comply_damping_1_s, np.full_like(torque_limit, np.inf))
            return np.clip(tau + p.reflex_gain * s.residual_N_m * s.active, -torque_limit, torque_limit)
        return self._retract_torque(t, q, qd, M, b, torque_limit, p)

    def _retract_torque(self, t, q, qd, M, b, torque_limit, p: ContactParams) -> np.ndarray:
        """Back off along the path the arm came by (the tip's recent path, PATH_STEP_M apart: it was
        free), by contact.retract_m of arc length at ≤ contact.retract_speed_m_s, then hold there;
        a joint-space PD on that path segment. No path yet (a contact at start-up): the brake law."""
        s = self.state
        if self._retract is None or self._retract[0] != s.onset_s:
            back, length = np.asarray(q, float), 0.0
            x_prev = self.robot.frame_position(self.tip_frame)
            for q_k, x_k in reversed(self.path):
                length += float(np.linalg.norm(x_prev - x_k))
                back, x_prev = q_k, x_k
                if length >= p.retract_m:
                    break
            self._retract = (s.onset_s, t, np.asarray(q, float).copy(), back, length)
        _, t0, q0, back, length = self._retract
        if length <= 0.0:
            return brake_torque(M, b, qd, p.brake_gain_1_s, torque_limit)
        frac = min(1.0, p.retract_speed_m_s * (t - t0) / length)
        q_ref = q0 + frac * (back - q0)
        qd_ref = (back - q0) * (p.retract_speed_m_s / length) if frac < 1.0 else np.zeros_like(q0)
        qdd = RETRACT_KP_1_S2 * (q_ref - q) + RETRACT_KD_1_S * (qd_ref - qd)
        return np.clip(M @ qdd + b, -torque_limit, torque_limit)


def _child_body_frame(robot: RobotModel, j: int) -> int:
    """The BODY frame of the link that joint j moves (the URDF's child link)."""
    import pinocchio as pin  # noqa: PLC0415
    for fid, f in enumerate(robot.model.frames):
        if f.type == pin.FrameType.BODY and f.parentJoint == j + 1:
            return fid
    raise ValueError(f"no body frame for joint {j + 1}")
