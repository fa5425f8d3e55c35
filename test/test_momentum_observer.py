"""The momentum observer (momentum_observer.py) against the plant: PyBullet's state and a known
external force applied with applyExternalForce, never the controller's prediction."""
import math

import numpy as np
import pybullet as pb
import pytest

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.momentum_observer import MomentumObserver, detection_delay_s
from energy_safety_controller.simulation import make_plant

DT = 1e-3


def _run(steps, force=None, link="lwr_link_5", gain=50.0, start=0):
    """Closed loop (free_motion's controller) on the plant; `force` (N, world frame) pushes the
    link's origin from step `start` on. Returns residuals, the plant's J_linkᵀF and the observer."""
    scn = load_scenario("free_motion", steps * DT)
    plant = make_plant(scn.sim, scn.controller)
    # the controller only moves the arm here: it detects the applied force but must not react to it
    ctrl = SafetyController(scn.controller.replace({"contact.reaction": "report"}))
    robot = ctrl.robot
    obs = MomentumObserver(gain, DT)
    li = plant.link_index[link]
    r_all, ext_all = [], []
    s = plant.state()
    ext_prev = np.zeros(len(s.q))
    try:
        for k in range(steps):
            M, b = robot.state_terms(s.q, s.qd)
            r_all.append(obs.update(M, b, s.qd, s.tau_applied if k else None).copy())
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


def test_a_known_force_is_estimated_as_J_transpose_F():
    """20 N on link 5's origin from 0.3 s on: after 5/K_O the residual equals PyBullet's J_linkᵀF
    of the same step (to the filter's lag), per joint."""
    r, ext, obs = _run(900, force=(0.0, 20.0, 0.0), start=300)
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
