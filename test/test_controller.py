"""SafetyController in closed loop with the plant: target pose, atomic config, input checks."""
import numpy as np
import pinocchio as pin
import pytest

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.params import CONTROLLER, SIM, Config
from energy_safety_controller.simulation import make_plant


def test_target_pose_topic_path_holds_a_user_pose_measured_in_the_plant():
    ctrl = SafetyController(Config(CONTROLLER, {"safety.enabled": False}))
    plant = make_plant(Config(SIM), ctrl.config)
    try:
        target = np.array([0.55, -0.2, 0.4])
        R = pin.rpy.rpyToMatrix(np.pi, 0.0, np.pi)
        ctrl.set_target_pose(target, R)
        s = plant.state()
        for _ in range(2500):
            tau, _ = ctrl.compute(s.t_s, s.q, s.qd)
            s = plant.step(tau)
        p, v, R_plant = plant.link_point("lwr_ee")
        assert np.linalg.norm(p - target) < 1e-3 and np.linalg.norm(v) < 1e-3
        assert np.linalg.norm(pin.log3(R.T @ R_plant)) < 1e-2
    finally:
        plant.close()


def test_a_new_config_applies_whole_at_the_next_tick():
    cfg = Config(CONTROLLER, {"obstacles.initial_positions_m": [0.5, 0.0, 0.25]})
    ctrl = SafetyController(cfg)
    q = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
    _, tel = ctrl.compute(0.0, q, np.zeros(7))
    assert tel.pairs[0].zone == 0 and tel.pairs[0].energy_limit_J == pytest.approx(0.01)
    ctrl.request_config(cfg.replace({"safety.E_safe_J": 0.05, "safety.d_safe_m": 0.1, "safety.d_max_m": 0.2}))
    assert ctrl.config["safety.E_safe_J"] == 0.01            # nothing changes between ticks
    _, tel = ctrl.compute(0.001, q, np.zeros(7))
    assert ctrl.config["safety.E_safe_J"] == 0.05 and ctrl.config["safety.d_max_m"] == 0.2
    d = tel.pairs[0].distance_m
    expected = np.inf if d > 0.2 else (0.05 if d <= 0.1 else 0.05 + 0.44 * (d - 0.1))
    assert tel.pairs[0].energy_limit_J == pytest.approx(expected)


def test_non_finite_state_is_refused():
    ctrl = SafetyController(Config(CONTROLLER))
    with pytest.raises(ValueError, match="NaN"):
        ctrl.compute(0.0, np.full(7, np.nan), np.zeros(7))


def test_unknown_obstacle_name_is_refused():
    ctrl = SafetyController(Config(CONTROLLER))
    with pytest.raises(KeyError, match="configured"):
        ctrl.set_obstacle("ghost", [0, 0, 0], 0.0)
