"""Plant-side judges: the pieces that are not a whole run."""
import numpy as np
import pytest

from energy_safety_controller.metrics import normal_allowance


def test_the_normal_allowance_is_what_a_normal_off_by_the_track_margin_can_leak():
    """A point approaching along both normals (the brake law's floor linear): a velocity change
    along n leaks nothing, one across n leaks tan θ of itself (sin θ = δp/ρ); a centre that may
    be anywhere (δp ≥ ρ) allows all of |v'|; an exact track nothing."""
    n, carried = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.5])
    decay = 0.98

    def allowance(dp, rho, change):
        return normal_allowance(dp, rho, decay * carried + change, carried, n, decay)
    tan = 0.02 / np.sqrt(1 - 0.02 ** 2)
    assert allowance(0.01, 0.5, np.array([0.0, 0.0, 0.3])) == 0.0
    assert allowance(0.01, 0.5, np.array([0.3, -0.4, 7.0])) == pytest.approx(tan * 0.5)
    assert allowance(np.inf, 0.5, np.array([0.3, 0.4, 0.0])) == pytest.approx(np.linalg.norm(decay * carried + [0.3, 0.4, 0]))
    assert allowance(0.0, 0.5, np.array([0.3, 0.4, 0.0])) == 0.0


def _turned(n, rng, sin_theta):
    """n turned by θ (sin θ given) about a random axis across it."""
    axis = np.cross(n, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    return np.sqrt(1.0 - sin_theta ** 2) * n + sin_theta * np.cross(axis, n)


def test_a_yielding_row_held_along_the_tracks_normal_stays_within_the_allowance_along_the_true_one():
    """The judge's side of a yielding row: the controller holds n̂ᵀv' ≤ max(0, (1 − Kδt) n̂ᵀv)
    along its normal n̂, within θ of the true n (sin θ ≤ δp/ρ); along n, v' then exceeds the brake
    law's max(0, (1 − Kδt) nᵀv) by at most yielding_speeds' allowance. Where the point recedes
    along one normal and not along the other (the floor's max(0, ·) switches), all of its
    tangential speed leaks through θ, not only the step's change: case 16 of test_faults, a tip
    sliding at 0.06 m/s past a person 0.24 m away with the track 1 mm off, is built first."""
    from energy_safety_controller.metrics import yielding_speeds
    n, decay = np.array([0.0, 0.0, 1.0]), 0.98
    s = 1e-3 / 0.24
    n_seen = np.array([-s, 0.0, np.sqrt(1 - s * s)])
    v = np.array([0.06, 0.0, -1e-4])                        # n̂ᵀv < 0: the row's floor is 0
    v_after = np.array([0.06, 0.0, 0.06 * s / np.sqrt(1 - s * s)])   # held: n̂ᵀv' = 0
    assert abs(n_seen @ v_after) < 1e-15
    speed, before, allowance = yielding_speeds(v_after, np.eye(3), v, n, 1e-3, 0.24, decay)
    assert speed - max(0.0, decay * before) == pytest.approx(2.5e-4, rel=1e-2)
    assert speed - max(0.0, decay * before) <= allowance
    rng = np.random.default_rng(2)
    switched = 0
    for _ in range(2000):
        rho, dp = rng.uniform(0.1, 1.0), rng.uniform(0.0, 0.05)
        n_seen = _turned(n, rng, rng.uniform(0.0, 1.0) * min(dp / rho, 1.0))
        v = rng.normal(0, 0.1, 3) * [1.0, 1.0, rng.choice([1.0, 0.01])]
        floor_seen = max(0.0, decay * (n_seen @ v))
        w = rng.normal(0, 0.1, 3)
        v_after = w - max(0.0, n_seen @ w - floor_seen) * n_seen   # the row held, at its bound or inside
        speed, before, allowance = yielding_speeds(v_after, np.eye(3), v, n, dp, rho, decay)
        assert speed - max(0.0, decay * before) <= allowance + 1e-15
        switched += (n_seen @ v > 0) != (n @ v > 0)
    assert switched > 50


def test_a_runs_approach_speeds_at_once_equal_each_points_own_to_the_bit():
    """The harness and the replay judge a run's every (state, pair) in one approach_speeds call:
    the same bits as yielding_speeds point by point, margins zero, small, near ρ and beyond it."""
    from energy_safety_controller.metrics import approach_speeds, yielding_speeds
    rng = np.random.default_rng(11)
    P = 400
    v, n = rng.normal(size=(P, 3)), rng.normal(size=(P, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    J, qd = rng.normal(size=(P, 3, 7)), rng.normal(size=(P, 7))
    rho = rng.uniform(0.05, 1.0, P)
    margin = np.choose(rng.integers(4, size=P), [np.zeros(P), rng.uniform(0, 0.01, P), 0.99 * rho, 2 * rho])
    carried = np.array([J[i] @ qd[i] for i in range(P)])
    batch = approach_speeds(v, carried, n, margin, rho, 0.95)
    for i in range(P):
        one = yielding_speeds(v[i], J[i], qd[i], n[i], margin[i], rho[i], 0.95)
        assert [x[i] for x in batch] == list(one), i
