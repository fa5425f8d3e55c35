"""The Cartesian task's arithmetic (task.py) and its compiled kernels (_arm_model): what the errors
and the PD's acceleration mean, and the compiled ones equal to the references on random poses."""
import math

import numpy as np
import pinocchio as pin
import pytest

from energy_safety_controller import task
from energy_safety_controller.qp import load_kernels

PY, CC = load_kernels("python"), load_kernels("compiled")
GAINS = (400.0, 40.0, 300.0, 30.0)   # kp, kd, kp_o, kd_o


def random_rotation(rng, angle=None):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return pin.exp3(axis * (rng.uniform(0.0, math.pi) if angle is None else angle))


def test_the_orientation_error_turns_the_frame_onto_the_reference_and_saturation_keeps_direction(rng):
    for _ in range(200):
        R, angle = random_rotation(rng), rng.uniform(0.0, 3.0)
        R_ref = random_rotation(rng, angle) @ R
        p, p_ref = rng.normal(size=3), rng.normal(size=3)
        e_p, e_o, n_p, n_o = task.task_errors(p_ref, R_ref, p, R, math.inf, math.inf)
        np.testing.assert_allclose(pin.exp3(e_o) @ R, R_ref, atol=1e-12)   # world-frame rotation vector
        assert n_o == pytest.approx(angle, abs=1e-9) and n_p == pytest.approx(np.linalg.norm(p_ref - p))
        np.testing.assert_array_equal(e_p, p_ref - p)
        s_p, s_o, m_p, m_o = task.task_errors(p_ref, R_ref, p, R, 0.05, 0.5)
        assert (m_p, m_o) == (n_p, n_o)                                     # the norms before saturation
        assert np.linalg.norm(s_p) == pytest.approx(min(n_p, 0.05), rel=1e-12)
        assert np.linalg.norm(s_o) == pytest.approx(min(n_o, 0.5), rel=1e-12)
        np.testing.assert_allclose(s_p / np.linalg.norm(s_p), e_p / n_p, atol=1e-12)
        np.testing.assert_allclose(s_o / np.linalg.norm(s_o), e_o / n_o, atol=1e-12)


def test_the_pd_asks_the_reference_acceleration_on_track_and_drops_the_reference_when_paused(rng):
    J, qd = rng.normal(size=(6, 7)), rng.normal(size=7)
    twist = J @ qd
    a, dw = rng.normal(size=3), rng.normal(size=3)
    zero = np.zeros(3)
    on_track = task.task_acceleration(a, twist[:3], dw, twist[3:], J, qd, zero, zero, *GAINS, 1.0)
    np.testing.assert_allclose(on_track, np.concatenate([a, dw]), atol=1e-12)
    e_p, e_o = rng.normal(size=3), rng.normal(size=3)
    paused = task.task_acceleration(a, rng.normal(size=3), dw, rng.normal(size=3), J, qd, e_p, e_o, *GAINS, 0.0)
    kp, kd, kp_o, kd_o = GAINS
    np.testing.assert_allclose(paused, np.concatenate([kp * e_p - kd * twist[:3], kp_o * e_o - kd_o * twist[3:]]),
                               atol=1e-12)
    half = task.task_acceleration(a, twist[:3] / 0.5, dw, twist[3:] / 0.5, J, qd, zero, zero, *GAINS, 0.5)
    np.testing.assert_allclose(half, 0.25 * np.concatenate([a, dw]), atol=1e-12)   # r v_ref on track, r² a_ref


def test_the_compiled_task_kernels_equal_the_references(rng):
    for k in range(500):
        R = random_rotation(rng)
        # small, general, and near-π orientation errors; saturated or not
        angle = [1e-10, 1e-4, rng.uniform(0.0, 3.0), math.pi - 1e-3][k % 4]
        R_ref = random_rotation(rng, angle) @ R
        p, p_ref = rng.normal(size=3), rng.normal(scale=0.03, size=3) + (0.0 if k % 2 else 1.0)
        limits = (0.05, 0.5) if k % 3 else (math.inf, math.inf)
        got, ref = CC.task_errors(p_ref, R_ref, p, R, *limits), PY.task_errors(p_ref, R_ref, p, R, *limits)
        for x, y in zip(got, ref):
            np.testing.assert_allclose(x, y, rtol=0.0, atol=1e-12 / max(1e-3, math.sin(angle)))
        J, qd = rng.normal(size=(6, 7)), rng.normal(size=7)
        args = (*rng.normal(size=(4, 3)), J, qd, ref[0], ref[1], *GAINS, float(rng.uniform(0.0, 1.0)))
        np.testing.assert_allclose(CC.task_acceleration(*args), PY.task_acceleration(*args), rtol=1e-13, atol=1e-11)


def test_the_compiled_pd_refuses_a_jacobian_that_does_not_fit_the_velocities(rng):
    a = np.zeros(3)
    with pytest.raises(ValueError, match="6 x nv Jacobian"):
        CC.task_acceleration(a, a, a, a, np.zeros((6, 7)), np.zeros(6), a, a, *GAINS, 1.0)
    with pytest.raises(ValueError, match="6 x nv Jacobian"):
        CC.task_acceleration(a, a, a, a, np.zeros((3, 7)), np.zeros(7), a, a, *GAINS, 1.0)
