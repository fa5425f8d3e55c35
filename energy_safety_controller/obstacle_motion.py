"""Obstacle trajectories shared by obstacle_node and the in-process runs."""
from __future__ import annotations

import numpy as np

from .params import OBSTACLE, Config


def obstacle_position(cfg: Config, t_s: float) -> np.ndarray:
    """Position [m] at time t_s of an obstacle_node config: static, oscillate or approach."""
    assert cfg.node == OBSTACLE
    a = np.asarray(cfg["start_m"], float)
    b = np.asarray(cfg["end_m"], float)
    tm = max(0.0, t_s - cfg["start_delay_s"])
    length = float(np.linalg.norm(b - a))
    if cfg["motion"] == "static" or length == 0.0 or cfg["speed_m_s"] == 0.0:
        return a
    s = cfg["speed_m_s"] * tm / length  # path fraction travelled
    if cfg["motion"] == "approach":
        return a + min(s, 1.0) * (b - a)
    phase = s % 2.0  # oscillate: triangle wave a → b → a
    return a + (phase if phase <= 1.0 else 2.0 - phase) * (b - a)
