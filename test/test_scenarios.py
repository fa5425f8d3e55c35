"""The paper's five scenarios in process, shortened, judged on plant-measured metrics (Section IV)."""

from energy_safety_controller.experiments import evaluate, load_scenario
from energy_safety_controller.simulation import run

# each past what its test needs (measured): the limits reached by 7 s (free motion), the third
# waypoint at 9 s, the hits at 6.51 s and 7.73 s, at rest at d_safe by 5 s
DURATIONS = {"free_motion": 7.2, "nearby_constrained": 9.0, "collision_unconstrained": 7.5,
             "collision_constrained": 8.3, "stop_before_obstacle": 5.5}
_cache = {}


def metrics(name):
    if name not in _cache:
        scn = load_scenario(name, DURATIONS[name])
        _cache[name] = evaluate(scn, run(scn, progress=False))
    return _cache[name]


def violations(m):
    return m["joint_position_violations"] + m["joint_velocity_violations"] + m["torque_violations"]


def test_free_motion_tracks_like_the_paper_and_reaches_limits():
    m = metrics("free_motion")
    assert m["max_position_error_m"] <= 5e-3
    assert m["max_orientation_error_rad"] <= 2.3e-2
    assert violations(m) == 0
    assert m["max_limit_ratio"] >= 0.95
    assert m["peak_indicator_over_limit"] >= 3.0
    assert m["unsolved_ticks"] == 0


def test_nearby_constrained_respects_the_energy_limit_and_still_reaches_every_waypoint():
    m = metrics("nearby_constrained")
    assert m["max_energy_excess_J"] <= 1e-4
    assert violations(m) == 0
    assert m["waypoints_missed"] == 0 and m["waypoints_reached"] >= 3
    assert m["unsolved_ticks"] == 0


def test_constraint_lowers_impact_energy_and_force():
    free, con = metrics("collision_unconstrained"), metrics("collision_constrained")
    assert free["first_contact_time_s"] is not None and con["first_contact_time_s"] is not None
    assert free["impact_kinetic_energy_J"] >= 10 * con["impact_kinetic_energy_J"]
    assert con["peak_impact_force_N"] < free["peak_impact_force_N"]
    assert free["unsolved_ticks"] == 0 and con["unsolved_ticks"] == 0


def test_stop_before_obstacle_rests_at_d_safe_without_contact():
    m = metrics("stop_before_obstacle")
    assert m["first_contact_time_s"] is None
    assert m["final_speed_m_s"] < 1e-3
    assert abs(m["final_distance_m"] - 0.2) <= 5e-3
    assert m["min_distance_m"] >= 0.199
    assert m["unsolved_ticks"] == 0


def test_two_frames_and_two_obstacles_are_all_measured_and_judged(tmp_path):
    """The scenario format drives several obstacles (`obstacle_<name>` sections); every
    (frame, obstacle) pair is logged, measured in the plant and judged."""
    import numpy as np

    from energy_safety_controller.obstacle_motion import obstacle_position
    extra = tmp_path / "two.yaml"
    extra.write_text("""
controller_node:
  ros__parameters:
    safety: {frames: ["lwr_ee", "lwr_link_4"], control_points_m: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
    obstacles: {names: ["a", "b"], topics: ["a", "b"], radii_m: [0.1, 0.05],
                max_speed_m_s: [2.0, 2.0], max_acceleration_m_s2: [10.0, 10.0],
                initial_positions_m: [0.6, 1.15, 0.3, 0.2, -0.9, 0.4]}
sim_node:
  ros__parameters:
    obstacles: {names: ["a", "b"], topics: ["a", "b"], radii_m: [0.1, 0.05],
                initial_positions_m: [0.6, 1.15, 0.3, 0.2, -0.9, 0.4]}
    sim: {ghost_obstacles: ["a", "b"]}
obstacle_node:
  ros__parameters: {motion: static, start_m: [0.6, 1.15, 0.3]}
obstacle_b:
  ros__parameters: {motion: approach, start_m: [0.2, -0.9, 0.4], end_m: [0.5, -0.45, 0.4],
                    speed_m_s: 0.4, acceleration_m_s2: 2.0, rate_hz: 100.0}
""")
    scn = load_scenario("nearby_constrained", 4.0, extra_files=[extra])
    assert [o["motion"] for o in scn.obstacles] == ["static", "approach"]
    out = run(scn, progress=False)
    log = out["log"]
    assert list(log["pair_names"]) == ["lwr_ee/a", "lwr_ee/b", "lwr_link_4/a", "lwr_link_4/b"]
    assert log["distance"].shape == (4000, 4) and np.all(np.isfinite(log["distance"]))
    assert np.allclose(log["obstacles"][-1, 1], obstacle_position(scn.obstacles[1], log["t"][-1]))
    m = evaluate(scn, out)
    assert set(m["max_energy_excess_per_pair_J"]) == set(log["pair_names"])
    assert m["max_energy_excess_solved_J"] <= 1e-4
    # b's declared bounds (2 m/s, 10 m/s²) let its track's margins alone exceed E_limit at the
    # wrist (m_eq of the elbow's links): those ticks yield, judged in the plant as such
    assert m["ticks_solved"] + m["ticks_yielding"] > 0.9 * 4000 and m["ticks_fallback"] == 0
    assert (m["max_energy_excess_yielding_J"] or 0.0) <= 1e-4
    assert m["yielding_speed_growth_m_s"] <= m["yielding_speed_tol_m_s"]
    # the wrist pair against b is the one that comes close: it is judged, not only pair 0
    assert np.min(log["distance"][:, 3]) < np.min(log["distance"][:, 0])


def test_in_parallel_keeps_the_job_order_and_raises_a_jobs_failure():
    """make demo's in-process runs go side by side (experiments.in_parallel): results in job order,
    whatever finishes first; a failing job fails the call, never a silent gap."""
    import pytest
    from energy_safety_controller.experiments import in_parallel
    assert in_parallel(pow, [(2, 10), (3, 2), (5, 3)], workers=2) == [1024, 9, 125]
    assert in_parallel(pow, [(2, 3)], workers=2) == [8]           # one job: no pool
    with pytest.raises(ValueError):
        in_parallel(int, [("7",), ("seven",)], workers=2)
