"""A scripted person for human_node and the in-process runs: 11 keypoints, 10 capsule segments.

They walk from script.start_m to script.stand_m (trapezoidal speed, 1 m/s² ramps), raise the
right arm toward script.reach_target_m (a rigid arm swung about the shoulder, smoothstep), hold,
lower it and walk back. Base frame, z up, z = 0 the robot's mounting surface.
"""
from __future__ import annotations

import math

import numpy as np

from .params import HUMAN, Config

KEYPOINTS = ("pelvis", "neck", "head", "r_shoulder", "r_elbow", "r_wrist", "r_hand",
             "l_shoulder", "l_elbow", "l_wrist", "l_hand")
# (name, keypoint a, keypoint b, radius [m], body region)
SEGMENTS = (("torso", 0, 1, 0.15, "chest"), ("head", 1, 2, 0.11, "skull_forehead"),
            ("r_clavicle", 1, 3, 0.06, "back_shoulders"), ("r_upper_arm", 3, 4, 0.05, "upper_arm_elbow"),
            ("r_forearm", 4, 5, 0.04, "lower_arm_wrist"), ("r_hand", 5, 6, 0.04, "hand_fingers"),
            ("l_clavicle", 1, 7, 0.06, "back_shoulders"), ("l_upper_arm", 7, 8, 0.05, "upper_arm_elbow"),
            ("l_forearm", 8, 9, 0.04, "lower_arm_wrist"), ("l_hand", 9, 10, 0.04, "hand_fingers"))
PELVIS_Z, NECK_Z, HEAD_Z, SHOULDER_Z = 0.1, 0.6, 0.8, 0.55   # m
SHOULDER_HALF_WIDTH = 0.2                                     # m, along x
ARM = (0.30, 0.27, 0.10)      # upper arm, forearm, hand [m] (adult 50th percentile, rounded)
WALK_ACCELERATION = 1.0       # m/s²


def skeleton_params() -> dict:
    """The human.* parameters that describe this person (scenario files carry the same)."""
    return {"human.keypoint_count": len(KEYPOINTS),
            "human.skeleton": [i for s in SEGMENTS for i in s[1:3]],
            "human.segment_names": [s[0] for s in SEGMENTS],
            "human.segment_radii_m": [s[3] for s in SEGMENTS],
            "human.segment_regions": [s[4] for s in SEGMENTS]}


def _trapezoid(distance: float, speed: float, accel: float, t: float) -> float:
    """Distance covered at time t by a rest-to-rest trapezoidal (or triangular) profile."""
    if distance <= 0.0 or t <= 0.0:
        return 0.0
    t_ramp = min(speed / accel, math.sqrt(distance / accel))
    v = accel * t_ramp
    d_ramp = 0.5 * accel * t_ramp ** 2
    t_cruise = (distance - 2 * d_ramp) / v
    total = 2 * t_ramp + t_cruise
    if t >= total:
        return distance
    if t < t_ramp:
        return 0.5 * accel * t * t
    if t < t_ramp + t_cruise:
        return d_ramp + v * (t - t_ramp)
    r = total - t
    return distance - 0.5 * accel * r * r


def _trapezoid_duration(distance: float, speed: float, accel: float) -> float:
    if distance <= 0.0:
        return 0.0
    t_ramp = min(speed / accel, math.sqrt(distance / accel))
    return 2 * t_ramp + (distance - accel * t_ramp ** 2) / (accel * t_ramp)


def _slerp(u0, u1, s: float) -> tuple:
    """Unit 3-vectors (floats) from u0 to u1 at s ∈ [0, 1]."""
    omega = math.acos(max(-1.0, min(1.0, u0[0] * u1[0] + u0[1] * u1[1] + u0[2] * u1[2])))
    if omega < 1e-9:
        return tuple(u0)
    a, b, c = math.sin((1 - s) * omega), math.sin(s * omega), math.sin(omega)
    return tuple((a * p + b * q) / c for p, q in zip(u0, u1))


class ScriptedPerson:
    """The script on Python floats (numpy's per-call cost on 3-vectors was most of a keypoint
    frame's 120 µs; the in-process judge asks for three frames per step)."""

    def __init__(self, cfg: Config):
        if cfg.node != HUMAN:
            raise ValueError("ScriptedPerson needs a human_node Config")
        self.cfg = cfg
        self.start = tuple(float(x) for x in cfg["script.start_m"])
        self.stand = tuple(float(x) for x in cfg["script.stand_m"])
        self.reach_target = tuple(float(x) for x in cfg["script.reach_target_m"])
        self.speed = cfg["script.walk_speed_m_s"]
        self.walk_m = float(np.linalg.norm(np.subtract(self.stand, self.start)))
        self.t_walk = _trapezoid_duration(self.walk_m, self.speed, WALK_ACCELERATION)
        self.t_start = t = cfg["script.start_delay_s"]
        self.t_reach = cfg["script.reach_duration_s"]
        self.t_arrive = t + self.t_walk
        self.t_reached = self.t_arrive + self.t_reach
        self.t_lower = self.t_reached + cfg["script.hold_s"]
        self.t_lowered = self.t_lower + self.t_reach
        self.t_gone = self.t_lowered + self.t_walk

    def pelvis_xy(self, t: float) -> tuple:
        (x0, y0), (x1, y1) = self.start, self.stand
        if self.walk_m <= 0.0:
            return x1, y1
        ux, uy = (x1 - x0) / self.walk_m, (y1 - y0) / self.walk_m
        if t < self.t_lowered:
            s = _trapezoid(self.walk_m, self.speed, WALK_ACCELERATION, t - self.t_start)
            return x0 + ux * s, y0 + uy * s
        s = _trapezoid(self.walk_m, self.speed, WALK_ACCELERATION, t - self.t_lowered)
        return x1 - ux * s, y1 - uy * s

    def arm_lift(self, t: float) -> float:
        """0: hanging, 1: reaching (smoothstep in between)."""
        if t <= self.t_arrive or t >= self.t_lowered:
            return 0.0
        if t < self.t_reached:
            x = (t - self.t_arrive) / self.t_reach
        elif t < self.t_lower:
            return 1.0
        else:
            x = 1.0 - (t - self.t_lower) / self.t_reach
        return x * x * (3.0 - 2.0 * x)

    def keypoints(self, t: float) -> np.ndarray:
        """(11, 3) keypoint positions at time t [m]."""
        x, y = self.pelvis_xy(t)
        r_sh = (x + SHOULDER_HALF_WIDTH, y, SHOULDER_Z)
        l_sh = (x - SHOULDER_HALF_WIDTH, y, SHOULDER_Z)
        down = (0.0, 0.0, -1.0)
        tx, ty, tz = (a - b for a, b in zip(self.reach_target, r_sh))
        nt = math.sqrt(tx * tx + ty * ty + tz * tz)
        u = _slerp(down, (tx / nt, ty / nt, tz / nt) if nt > 1e-9 else down, self.arm_lift(t))
        out = [(x, y, PELVIS_Z), (x, y, NECK_Z), (x, y, HEAD_Z)]
        for shoulder, direction in ((r_sh, u), (l_sh, down)):   # the right arm reaches, the left hangs
            out.append(shoulder)
            reach = 0.0
            for seg in ARM:
                reach += seg
                out.append(tuple(a + reach * b for a, b in zip(shoulder, direction)))
        return np.array(out)

    def velocities(self, t: float, h: float = 1e-5) -> np.ndarray:
        """(11, 3) keypoint velocities [m/s] (central difference of the exact motion)."""
        return (self.keypoints(t + h) - self.keypoints(t - h)) / (2.0 * h)
