"""The paper's five scenarios in process, shortened, judged on plant-measured metrics (Section IV)."""

from energy_safety_controller.experiments import evaluate, load_scenario
from energy_safety_controller.simulation import run

DURATIONS = {"free_motion": 8.0, "nearby_constrained": 9.0, "collision_unconstrained": 9.0,
             "collision_constrained": 9.0, "stop_before_obstacle": 8.0}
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
