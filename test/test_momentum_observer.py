"""The momentum observer (momentum_observer.py) against the plant: PyBullet's state and a known
external force applied with applyExternalForce, never the controller's prediction."""
import math

import numpy as np
import pybullet as pb
import pytest

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.momentum_observer import MomentumObserver, detection_delay_s, observer_step
from energy_safety_controller.qp import load_kernels
from energy_safety_controller.plant import make_plant

DT = 1e-3


def _run(steps, force=None, link="lwr_link_5", gain=50.0, start=0, kernels="python"):
    """Closed loop (free_motion's controller) on the plant; `force` (N, world frame) pushes the
    link's origin from step `start` on; the observer's step by `kernels`. Returns residuals, the
    plant's J_linkᵀF and the observer."""
    scn = load_scenario("free_motion", steps * DT)
    plant = make_plant(scn.sim, scn.controller)
    # the controller only moves the arm here: it detects the applied force but must not react to it
    ctrl = SafetyController(scn.controller.replace({"contact.reaction": "report"}))
    robot = ctrl.robot
    obs = MomentumObserver(gain, DT)
    step = load_kernels(kernels).observer_step
    li = plant.link_index[link]
    r_all, ext_all = [], []
    s = plant.state()
    ext_prev = np.zeros(len(s.q))
    try:
        for k in range(steps):
            M, b = robot.state_terms(s.q, s.qd)
            r_all.append(obs.update(M, b, s.qd, s.tau_applied if k else None, step).copy())
            ext_all.append(ext_prev)
            tau, _ = ctrl.compute(s.t_s, s.q, s.qd)
            ext_prev = np.zeros(len(s.q))
            if force is not None and k >= start:
                origin, _ = plant.link_pose(link)
                pb.applyExternalForce(plant.robot, li, list(force), origin.tolist(), pb.WORLD_FRAME,
                                      physicsClientId=plant.client)
                J = plant.point_jacobian(link, s.q, [0.0, 0.0, 0.0])
                ext_prev = J.T @ np.asarray(force, float)     # τ_ext of this step, from PyBullet's Jacobian
            s = plant.step(tau)
    finally:
        plant.close()
    return np.array(r_all), np.array(ext_all), obs


def test_free_motion_residual_stays_at_zero_when_the_model_is_the_plant():
    """No contact, model = plant: the discrete form is exact, r stays at rounding level (a form
    that is not exact for the integrator — e.g. the continuous Cᵀq̇ evaluated at one end of the
    step — drifts with the arm's speed)."""
    r, _, _ = _run(1500)
    assert np.max(np.abs(r)) < 1e-6, np.max(np.abs(r))


@pytest.mark.parametrize("kernels", ["python", "compiled"])
def test_a_known_force_is_estimated_as_J_transpose_F(kernels):
    """20 N on link 5's origin from 0.3 s on: after 5/K_O the residual equals PyBullet's J_linkᵀF
    of the same step (to the filter's lag), per joint; with the reference step or the compiled one."""
    r, ext, obs = _run(900, force=(0.0, 20.0, 0.0), start=300, kernels=kernels)
    settle = 300 + int(5.0 / (obs.gain_1_s * DT))
    err = np.abs(r[settle + 1:] - ext[settle + 1:])
    assert np.max(np.abs(ext[settle:]), axis=None) > 3.0           # the force does load the joints
    assert np.max(err) < 0.02 * np.max(np.abs(ext[settle:])) + 0.05, np.max(err)
    assert np.max(np.abs(r[:300])) < 1e-6                          # nothing before the push


@pytest.mark.parametrize("gain", [20.0, 100.0])
def test_detection_delay_follows_the_first_order_formula(gain):
    """A step of τ_ext: the residual crosses r_th after −ln(1 − r_th/τ_ext)/K_O (discrete: the
    step count of the filter r_{k+1} = r_k + K_O δt (τ_ext − r_k)), measured in the plant."""
    r, ext, _ = _run(700, force=(0.0, 30.0, 0.0), start=200, gain=gain)
    j = int(np.argmax(np.abs(ext[250])))
    tau_ext = ext[250, j]
    th = 0.4 * abs(tau_ext)
    k = next(i for i in range(200, 700) if abs(r[i, j]) >= th)
    measured = (k - 200) * DT        # r at state i reflects τ_ext of steps up to i − 1; the push starts at step 200
    expected = detection_delay_s(th, abs(tau_ext), gain, DT)
    assert abs(measured - expected) <= 2 * DT, (measured, expected)
    assert abs(expected - detection_delay_s(th, abs(tau_ext), gain)) <= 1.5 * DT   # the continuous formula


def test_a_gain_the_discrete_filter_cannot_hold_is_refused():
    with pytest.raises(ValueError, match="2/δt"):
        MomentumObserver(2500.0, DT)
    assert math.isinf(detection_delay_s(5.0, 4.0, 50.0))


def _random_step_inputs(rng, n=7):
    def spd():
        A = rng.normal(0.0, 1.0, (n, n))
        return A @ A.T + n * np.eye(n)
    return (spd(), spd(), rng.normal(0, 5, n), rng.normal(0, 2, n), rng.normal(0, 50, n), rng.normal(0, 3, n),
            rng.normal(0, 1, n), rng.normal(0, 1, n), float(rng.uniform(1.0, 1500.0)), 1e-3)


def test_the_compiled_step_equals_the_reference_over_a_chain_of_steps():
    """tick_kernels.observer_step against observer_step: 300 random steps, each from the last
    one's (I, r), to round-off (the 7 x 7 products' summation order)."""
    rng = np.random.default_rng(20151001)
    step = load_kernels("compiled").observer_step
    args = list(_random_step_inputs(rng))
    ref = list(args)
    for _ in range(300):
        fresh = _random_step_inputs(rng)
        args[:5] = ref[:5] = fresh[:5]
        I_c, r_c = step(*args)
        I_p, r_p = observer_step(*ref)
        scale = max(1.0, float(np.abs(r_p).max()), float(np.abs(I_p).max()))
        np.testing.assert_allclose(I_c, I_p, rtol=0.0, atol=1e-12 * scale * ref[8])
        np.testing.assert_allclose(r_c, r_p, rtol=0.0, atol=1e-12 * scale * ref[8])
        args[5], args[6], ref[5], ref[6] = r_c, I_c, r_p, I_p


def test_the_compiled_step_refuses_mismatched_sizes_and_keeps_nan():
    step = load_kernels("compiled").observer_step
    args = list(_random_step_inputs(np.random.default_rng(3)))
    short = list(args)
    short[4] = short[4][:6]
    with pytest.raises(ValueError, match="observer_step: every vector needs one entry per joint"):
        step(*short)
    args[4] = args[4].copy()
    args[4][2] = np.nan                       # a NaN torque: NaN where the reference has it
    got, ref = step(*args)[1], observer_step(*args)[1]
    assert np.isnan(got[2]) and np.array_equal(np.isnan(got), np.isnan(ref))
