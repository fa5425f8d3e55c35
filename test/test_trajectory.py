"""Pick-and-place reference: C² legs, dwells, cycling and hold."""
import numpy as np
import pinocchio as pin
import pytest

from energy_safety_controller.qp import load_kernels
from energy_safety_controller.trajectory import PickAndPlace, leg_reference, quintic, rpy_to_matrix

WPS = np.array([[0.5, -0.4, 0.45], [0.5, -0.4, 0.25], [0.5, 0.4, 0.25], [0.5, 0.4, 0.45]])
R = [rpy_to_matrix([np.pi, 0, np.pi])] * 4


def make(repeat=True):
    tr = PickAndPlace(WPS, R, 1.5, 1.5, repeat)
    tr.start(np.array([0.45, -0.37, 0.35]), rpy_to_matrix([np.pi, 0, np.pi - 0.7]), 0.0)
    return tr


def test_quintic_boundary_conditions():
    assert quintic(0.0) == (0.0, 0.0, 0.0)
    s, ds, dds = quintic(1.0)
    assert (s, ds, dds) == (1.0, 0.0, 0.0)


@pytest.mark.parametrize("kernels", ["python", "compiled"])
def test_velocity_and_acceleration_are_derivatives(rng, kernels):
    tr = make()
    h = 1e-6
    leg = load_kernels(kernels).leg_reference
    for t in rng.uniform(0.0, 20.0, 200):
        a, b = tr.sample(t, leg), tr.sample(t + h, leg)
        assert np.allclose((b.position - a.position) / h, a.velocity, atol=1e-4)
        assert np.allclose((b.velocity - a.velocity) / h, a.acceleration, atol=1e-3)
        w = pin.log3(a.rotation.T @ b.rotation) / h
        assert np.allclose(a.rotation @ w, a.angular_velocity, atol=1e-4)
        assert np.allclose((b.angular_velocity - a.angular_velocity) / h, a.angular_acceleration, atol=1e-3)


def test_the_compiled_leg_reference_equals_the_reference(rng):
    """arm_model's leg_reference against trajectory.leg_reference: random legs (rotations up to
    near π) and path parameters, and whole samples over two cycles, to round-off."""
    compiled = load_kernels("compiled").leg_reference
    for _ in range(300):
        axis = rng.normal(size=3)
        u = axis / np.linalg.norm(axis) * rng.uniform(0.0, np.pi - 1e-3)
        R0 = pin.exp3(rng.normal(size=3))
        args = (rng.normal(size=3), rng.normal(size=3), R0, u, R0 @ u, *rng.uniform(-1.0, 2.0, 3))
        for x, y in zip(compiled(*args), leg_reference(*args)):
            np.testing.assert_allclose(x, y, rtol=0.0, atol=1e-14)
    tr = make()
    for t in np.linspace(0.0, 2.0 * tr.cycle_period_s, 2000):
        a, b = tr.sample(t, compiled), tr.sample(t)
        for name in ("position", "velocity", "acceleration", "rotation", "angular_velocity", "angular_acceleration"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=1e-14)
        assert (a.waypoint, a.dwelling, a.cycle) == (b.waypoint, b.dwelling, b.cycle)


def test_continuity_across_leg_boundaries():
    tr = make()
    for k in range(1, 8):
        t = k * tr.leg_period_s
        a, b = tr.sample(t - 1e-9), tr.sample(t + 1e-9)
        assert np.allclose(a.position, b.position, atol=1e-7)
        assert np.allclose(a.velocity, b.velocity, atol=1e-6)
        assert np.allclose(a.acceleration, b.acceleration, atol=1e-5)


def test_dwell_holds_each_waypoint_and_cycles():
    tr = make()
    for k in range(1, 9):
        ref = tr.sample(k * tr.leg_period_s + 1.5 + 0.7)
        assert ref.dwelling
        assert np.allclose(ref.position, WPS[k % 4]) and np.allclose(ref.velocity, 0)
    assert tr.sample(4 * 3.0 + 1.6).cycle == 1
    assert tr.sample(8 * 3.0 + 1.6).cycle == 2


@pytest.mark.parametrize("repeat", [True, False])
def test_positions_are_the_samples_positions(rng, repeat):
    """The vectorised positions (the rewind after a contact) equal sample(t).position, before the
    start, across legs and dwells, and past the end of a non-repeating run."""
    tr = make(repeat)
    ts = np.concatenate([[-1.0, 0.0, 1.5, 3.0], rng.uniform(-1.0, 40.0, 300)])
    assert np.allclose(tr.positions(ts), [tr.sample(t).position for t in ts], atol=1e-12, rtol=0)


def test_no_repeat_holds_the_last_waypoint():
    tr = make(repeat=False)
    ref = tr.sample(1000.0)
    assert np.allclose(ref.position, WPS[-1]) and np.allclose(ref.velocity, 0)


def test_peak_speed_of_the_transfer_leg():
    tr = make()
    speeds = [np.linalg.norm(tr.sample(t).velocity) for t in np.linspace(6.0, 7.5, 301)]
    assert max(speeds) == pytest.approx(1.875 * 0.8 / 1.5, rel=1e-3)  # quintic peak 15/8 D/T
