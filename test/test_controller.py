"""SafetyController in closed loop with the plant: target pose, atomic config, input checks."""
import numpy as np
import pinocchio as pin
import pytest

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.params import CONTROLLER, SIM, Config
from energy_safety_controller.plant import make_plant

# the paper's controller: the gripper tip against spheres (whole-arm: test_whole_arm.py)
TIP = {"safety.coverage": "points", "safety.frames": ["lwr_ee"], "safety.control_points_m": [0.0, 0.0, 0.0]}


def test_target_pose_topic_path_holds_a_user_pose_measured_in_the_plant():
    ctrl = SafetyController(Config(CONTROLLER, {**TIP, "safety.enabled": False}))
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


@pytest.mark.parametrize("bad", ["nan_position", "inf_rotation", "not_a_rotation", "wrong_shape"])
def test_a_malformed_target_pose_is_refused_with_a_reason_and_the_task_goes_on(bad):
    """set_target_pose refuses, with a one-line reason, a pose that is not a finite 3-vector and
    a rotation matrix; the controller keeps its last valid target (here: the trajectory) and its
    ticks stay solved, measured in the plant. A valid pose handed in a buffer the caller then
    reuses is kept as it was handed in."""
    ctrl = SafetyController(Config(CONTROLLER, {**TIP, "safety.enabled": False}))
    plant = make_plant(Config(SIM), ctrl.config)
    try:
        p, R = np.array([0.55, -0.2, 0.4]), pin.rpy.rpyToMatrix(np.pi, 0.0, np.pi)
        if bad == "nan_position":
            p[1] = np.nan
        elif bad == "inf_rotation":
            R = R.copy(); R[0, 0] = np.inf
        elif bad == "not_a_rotation":
            R = 2.0 * R
        else:
            p = p[:2]
        why = ctrl.set_target_pose(p, R)
        assert isinstance(why, str) and "target pose" in why and "\n" not in why
        s = plant.state()
        for _ in range(200):
            tau, tel = ctrl.compute(s.t_s, s.q, s.qd)
            assert tel.solved and np.all(np.isfinite(tau)), tel.status
            s = plant.step(tau)
        buf_p, buf_R = np.array([0.55, -0.2, 0.4]), pin.rpy.rpyToMatrix(np.pi, 0.0, np.pi)
        assert ctrl.set_target_pose(buf_p, buf_R) is None
        buf_p[:] = np.nan                  # the caller's next message, in the same buffer
        tau, tel = ctrl.compute(s.t_s, s.q, s.qd)
        assert tel.solved and np.all(np.isfinite(tau))
    finally:
        plant.close()


def test_a_new_config_applies_whole_at_the_next_tick():
    cfg = Config(CONTROLLER, {**TIP, "obstacles.initial_positions_m": [0.5, 0.0, 0.25]})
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
    ctrl = SafetyController(Config(CONTROLLER, TIP))
    with pytest.raises(ValueError, match="NaN"):
        ctrl.compute(0.0, np.full(7, np.nan), np.zeros(7))


def test_unknown_obstacle_name_is_refused():
    ctrl = SafetyController(Config(CONTROLLER, TIP))
    with pytest.raises(KeyError, match="configured"):
        ctrl.set_obstacle("ghost", [0, 0, 0], 0.0)


@pytest.mark.parametrize("kernels", ["python", "compiled"])
def test_many_pairs_at_once_give_the_pair_by_pair_rows_and_telemetry(monkeypatch, kernels):
    """Points mode evaluates pairs all at once (the kernels' point_pairs) from
    controller.BATCH_MIN_PAIRS on, and always with the compiled kernels: the same rows and
    telemetry as pair by pair, with tracked, unseen and stale obstacles (random states)."""
    import energy_safety_controller.controller as ctl
    from energy_safety_controller.qp import StackedRows, TorqueQP
    names = ["a", "b", "c"]
    cfg = Config(CONTROLLER, {"safety.coverage": "points", "safety.frames": ["lwr_ee", "lwr_link_5", "lwr_link_3"],
                              "safety.control_points_m": [0.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0],
                              "obstacles.names": names, "obstacles.topics": names,
                              "obstacles.radii_m": [0.05, 0.1, 0.0], "obstacles.max_speed_m_s": [2.0] * 3,
                              "obstacles.max_acceleration_m_s2": [10.0] * 3, "obstacles.timeout_s": 0.05,
                              "solver.kernels": "python"})
    assert 9 >= ctl.BATCH_MIN_PAIRS
    rows = {}
    solve = TorqueQP.solve

    def spy(self, pb, w):
        rows[id(self)] = pb.energy_rows
        return solve(self, pb, w)
    monkeypatch.setattr(TorqueQP, "solve", spy)
    batch, single = SafetyController(cfg.replace({"solver.kernels": kernels})), SafetyController(cfg)
    rng = np.random.default_rng(3)
    lo, hi = batch.robot.position_lower, batch.robot.position_upper
    compared = {"tracking": 0, "unseen": 0, "stale": 0}
    yielded = 0
    for i in range(300):
        t = 0.001 * (i + 1)
        q = rng.uniform(0.8 * lo, 0.8 * hi)
        qd = rng.uniform(-0.3, 0.3, 7)
        a = np.array([0.45, 0.0, 0.55]) + 0.2 * np.array([np.sin(i / 40), np.cos(i / 40), 0.0])  # ≤ 5 m/s²
        for c in (batch, single):
            c.set_obstacle("a", a, t)
            if i == 5:
                c.set_obstacle("c", [0.3, 0.3, 0.6], t)      # then never again: stale after 50 ms
        out = {}
        for c, threshold in ((batch, 1), (single, 10 ** 9)):
            monkeypatch.setattr(ctl, "BATCH_MIN_PAIRS", threshold)
            out[threshold] = c.compute(t, q, qd)
        (tau_b, tel_b), (tau_s, tel_s) = out[1], out[10 ** 9]
        # the compiled kernels' whole solve differs by the QP's round-off (test_kernels: 1e-7 N·m);
        # a floored row's bound by one ulp (the scalar and the array indicator), which a relaxed
        # tick's least-violation solves carry into τ relative to its scale
        tol = (1e-9 if kernels == "python" else 1e-7) * max(1.0, float(np.max(np.abs(tau_s))))
        assert np.array_equal(tau_b, tau_s) or np.max(np.abs(tau_b - tau_s)) < tol, (i, tel_s.status)
        assert [p.yielding for p in tel_b.pairs] == [p.yielding for p in tel_s.pairs]
        yielded += sum(p.yielding for p in tel_s.pairs)
        assert tel_b.outcome == tel_s.outcome and tel_b.status == tel_s.status
        for pb_, ps_ in zip(tel_b.pairs, tel_s.pairs, strict=True):
            assert (pb_.frame, pb_.obstacle, pb_.track, pb_.zone, pb_.index) == (ps_.frame, ps_.obstacle, ps_.track, ps_.zone, ps_.index)
            for f in ("distance_m", "approach_speed_m_s", "equivalent_mass_kg", "indicator_J", "energy_limit_J",
                      "speed_margin_m_s", "position_margin_m", "robot_indicator_J"):
                assert getattr(pb_, f) == pytest.approx(getattr(ps_, f), rel=1e-12, abs=1e-15, nan_ok=True), f
            compared[ps_.track] = compared.get(ps_.track, 0) + 1
        rb, rs = (StackedRows.of(rows[id(c.qp)], 7) for c in (batch, single))
        cons = np.arange(batch.n_pair_rows, batch.n_pair_rows + ctl.CONSERVATIVE_ROWS * batch.n_conservative)
        for f in ("G", "a", "mass", "E"):
            x, y = getattr(rb, f), getattr(rs, f)
            np.testing.assert_allclose(np.delete(x, cons, 0), np.delete(y, cons, 0), rtol=1e-12, atol=1e-15, err_msg=f)
            # the conservative rows by the compiled kernel: to K's eigenvectors' round-off (test_kernels)
            scale = 0.0 if kernels == "python" else 1e-8 * max(1.0, float(np.abs(y[cons]).max(initial=0.0)))
            np.testing.assert_allclose(x[cons], y[cons], rtol=1e-12, atol=1e-15 + scale, err_msg=f)
        assert np.array_equal(rb.linear, rs.linear) and np.array_equal(rb.active, rs.active)
    assert min(compared.values()) > 100, compared   # every track state was compared
    assert yielded > 10, yielded                    # and floored rows (the obstacles can move at 2 m/s)


# -- the measured failures of the safety-core issue, as closed-loop regressions -----------------------

def _yaml(tmp_path, text):
    p = tmp_path / "extra.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("speed", [pytest.param(5.0, marks=pytest.mark.slow), 10.0])   # 5 m/s: make test-all
def test_a_fast_obstacle_onto_the_path_leaves_the_plant_bounded_and_the_status_honest(tmp_path, speed):
    """The issue's repro: nearby_constrained, an obstacle walking onto the path at 5 and 10 m/s."""
    from energy_safety_controller.experiments import evaluate, load_scenario
    from energy_safety_controller.simulation import run
    extra = _yaml(tmp_path, "obstacle_node:\n  ros__parameters: {motion: approach, start_m: [0.6, 1.15, 0.3], "
                            f"end_m: [0.5, 0.0, 0.35], speed_m_s: {speed}, start_delay_s: 2.5}}\n")
    scn = load_scenario("nearby_constrained", 5.0, extra_files=[extra])
    out = run(scn, progress=False)
    log, rob = out["log"], out["controller"].robot
    assert np.all(np.isfinite(log["qd"]))
    assert np.max(np.abs(log["qd"]) / rob.velocity_limit) <= 1.2
    assert np.max(log["contact_force"]) < 1e3
    # the scenario declares its obstacle static: every move is a re-acquisition, never `solved`
    m = evaluate(scn, out)
    assert out["track_counts"]["obstacle"]["reacquisitions"] > 0
    assert m["ticks_relaxed"] > 0 and m["ticks_fallback"] == 0


def test_a_nan_obstacle_is_rejected_and_the_constraint_stays_on():
    cfg = Config(CONTROLLER, {**TIP, "obstacles.initial_positions_m": [0.5, 0.0, 0.25]})
    ctrl = SafetyController(cfg)
    q = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
    ctrl.set_obstacle("obstacle", [0.5, 0.0, 0.25], 0.0)
    _, tel = ctrl.compute(0.0, q, np.zeros(7))
    d0 = tel.pairs[0].distance_m
    why = ctrl.set_obstacle("obstacle", [np.nan, 0.0, 0.25], 0.001)
    assert why is not None and "non-finite" in why
    _, tel = ctrl.compute(0.001, q, np.zeros(7))
    assert tel.pairs[0].distance_m == pytest.approx(d0) and tel.pairs[0].zone == 0
    assert np.isfinite(tel.pairs[0].energy_limit_J)
    assert ctrl.track("obstacle").counts["rejected_nonfinite"] == 1


def test_a_stale_obstacle_is_not_extrapolated_away_and_the_arm_goes_conservative():
    ctrl = SafetyController(Config(CONTROLLER, TIP))
    q = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
    ctrl.set_obstacle("obstacle", [0.5, 0.3, 0.25], 0.0)
    ctrl.set_obstacle("obstacle", [0.5, 0.31, 0.25], 0.01)       # walking away at 1 m/s
    _, tel = ctrl.compute(60.0, q, np.zeros(7))
    assert tel.pairs[0].track == "stale" and tel.conservative
    assert tel.pairs[0].distance_m < 1.0                         # held where last seen, not 60 m off


def test_an_unseen_obstacle_is_not_absent():
    _, tel = SafetyController(Config(CONTROLLER, TIP)).compute(0.0, np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0]),
                                                          np.zeros(7))
    assert tel.pairs[0].track == "unseen" and tel.conservative


def test_the_conservative_mode_bounds_the_arms_energy_in_every_direction_in_the_plant():
    """A person the controller cannot see: ½vᵀΛv ≤ E_safe at the tip, measured in PyBullet."""
    from energy_safety_controller.dynamics import cartesian_energy
    from energy_safety_controller.failsafe import Outcome
    from energy_safety_controller.simulation import PlantProbe
    ctrl = SafetyController(Config(CONTROLLER, {**TIP, "safety.E_safe_J": 0.01}))
    plant = make_plant(Config(SIM), ctrl.config)
    probe = PlantProbe(plant, "lwr_ee", [0, 0, 0])
    try:
        s = plant.state()
        worst, seen, peak = 0.0, 0, 0.0
        for _ in range(3000):
            tau, tel = ctrl.compute(s.t_s, s.q, s.qd)
            s = plant.step(tau)
            _, _, _, J, M = probe.measure(s.q, s.qd)
            E = cartesian_energy(M, J, s.qd)
            peak = max(peak, E)
            if tel.outcome is Outcome.SOLVED:
                seen += 1
                worst = max(worst, E - 0.01)
        assert seen > 2900 and worst <= 1e-4, (seen, worst)
        assert peak > 0.005            # it moves, as fast as the bound allows
    finally:
        plant.close()


def test_in_points_mode_an_obstacle_that_could_outrun_E_limit_yields_and_the_arm_is_not_thrown(tmp_path):
    """Points mode (the paper's) with a static obstacle whose track allows 2 m/s (the default
    bound, test/moving_obstacle.yaml's): until its samples shrink the speed margin, its own worst
    approach (2 m/s at the tip's m_eq) exceeds E_limit, whatever the arm does. Such a row can only
    ask that the arm not approach (the brake law's floor, as the whole arm's rows do): the ticks
    yield, none is relaxed, and in the plant no joint is thrown and the tip's own approach never
    grows beyond the brake law's decay. (The unfloored row was infeasible at rest: the relaxation
    commanded 176 N·m, and joints 5–7 reached 3.5 rad/s in 3 ms.)"""
    from energy_safety_controller.experiments import evaluate, load_scenario
    from energy_safety_controller.failsafe import brake_decay
    from energy_safety_controller.simulation import run
    extra = _yaml(tmp_path, "controller_node:\n  ros__parameters:\n"
                            "    obstacles: {max_speed_m_s: [2.0], max_acceleration_m_s2: [10.0]}\n")
    scn = load_scenario("nearby_constrained", 0.5, extra_files=[extra])
    out = run(scn, progress=False)
    log = out["log"]
    assert out["ticks_by_status"]["relaxed"] == 0, out["statuses"][:3]
    assert out["ticks_by_status"]["yielding"] > 0
    assert np.max(np.abs(log["qd"][:20])) <= 0.05            # from rest, at the task's own pace
    # the tip's own approach toward the obstacle, in the plant, on yielding ticks
    centre = np.asarray(scn.controller["obstacles.initial_positions_m"], float)
    n = centre - log["ee_position"]
    n /= np.linalg.norm(n, axis=1)[:, None]
    v = np.vecdot(n, log["ee_velocity"])
    decay = brake_decay(scn.controller["brake.gain_1_s"], 1e-3)
    y = np.flatnonzero(log["outcome"][1:] == 4) + 1          # log row i: the state after tick i
    assert np.max(v[y] - np.maximum(0.0, decay * v[y - 1])) <= 1e-4
    # and as the scenario judge (metrics.status_metrics) measures every yielding tick and pair
    m = evaluate(scn, out)
    assert m["ticks_yielding"] == out["ticks_by_status"]["yielding"]
    assert m["yielding_speed_growth_m_s"] <= m["yielding_speed_tol_m_s"]
    assert m["max_energy_excess_yielding_J"] is None or m["max_energy_excess_yielding_J"] <= 1e-4
    assert m["max_energy_excess_solved_J"] <= 1e-4
