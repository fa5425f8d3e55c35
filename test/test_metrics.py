"""Plant-side judges: the pieces that are not a whole run."""
import numpy as np
import pytest

from energy_safety_controller.metrics import normal_allowance


def test_the_normal_allowance_is_what_a_normal_off_by_the_track_margin_can_leak():
    """δp/ρ bounds sin θ between the normal the controller sees and the true one; a velocity
    change along n leaks nothing, one across n leaks sin θ of itself; sin θ is capped at 1."""
    n = np.array([0.0, 0.0, 1.0])
    assert normal_allowance(0.01, 0.5, np.array([0.0, 0.0, 0.3]), n) == 0.0
    assert normal_allowance(0.01, 0.5, np.array([0.3, -0.4, 7.0]), n) == pytest.approx(0.02 * 0.5)
    assert normal_allowance(np.inf, 0.5, np.array([0.3, 0.4, 0.0]), n) == pytest.approx(0.5)
    assert normal_allowance(0.0, 0.5, np.array([0.3, 0.4, 0.0]), n) == 0.0
    # the bound holds: a normal turned by θ with sin θ = δp/ρ sees at most the allowance
    rng = np.random.default_rng(1)
    for _ in range(200):
        dv = rng.normal(0, 0.05, 3)
        rho, dp = rng.uniform(0.1, 1.0), rng.uniform(0.0, 0.05)
        axis = np.cross(n, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        theta = np.arcsin(min(dp / rho, 1.0))
        n_seen = np.cos(theta) * n + np.sin(theta) * np.cross(axis, n)
        assert abs(n_seen @ dv - (n @ dv) * (n_seen @ n)) <= normal_allowance(dp, rho, dv, n) + 1e-15
