"""obstacle_node's motions: static, oscillate between two points, approach along a line."""
import numpy as np
import pytest

from energy_safety_controller.obstacle_motion import obstacle_position
from energy_safety_controller.params import OBSTACLE, Config


def cfg(**kw):
    base = {"start_m": [0.0, 0.0, 0.0], "end_m": [1.0, 0.0, 0.0], "speed_m_s": 0.5}
    base.update(kw)
    return Config(OBSTACLE, base)


def test_static_stays_at_start():
    c = cfg(motion="static")
    assert np.allclose(obstacle_position(c, 10.0), [0, 0, 0])


def test_approach_moves_at_speed_and_stops_at_the_end():
    c = cfg(motion="approach", start_delay_s=1.0)
    assert np.allclose(obstacle_position(c, 0.5), [0, 0, 0])        # still waiting
    assert np.allclose(obstacle_position(c, 2.0), [0.5, 0, 0])      # 1 s at 0.5 m/s
    assert np.allclose(obstacle_position(c, 100.0), [1.0, 0, 0])


def test_oscillate_is_a_triangle_wave_between_the_points():
    c = cfg(motion="oscillate")
    for t, x in ((1.0, 0.5), (2.0, 1.0), (3.0, 0.5), (4.0, 0.0), (5.0, 0.5)):
        assert obstacle_position(c, t)[0] == pytest.approx(x)
    xs = [obstacle_position(c, t)[0] for t in np.linspace(0, 8, 801)]
    assert np.max(np.abs(np.diff(xs))) <= 0.5 * 0.01 + 1e-12     # never faster than speed_m_s

