"""Whole-arm protection: row bound, keypoint tracks, a person's own approach, the elbow in the plant."""
import numpy as np
import pytest

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.failsafe import Outcome
from energy_safety_controller.human_motion import ScriptedPerson, skeleton_params
from energy_safety_controller.metrics import whole_arm_metrics
from energy_safety_controller.params import CONTROLLER, HUMAN, OBSTACLE, SIM, Config, ParameterError
from energy_safety_controller.qp import StackedRows
from energy_safety_controller.safety import EnergyLimitParams
from energy_safety_controller.simulation import ObstacleSource, Scenario, run
from energy_safety_controller.whole_arm import ArmStage

Q0 = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
PERSON = {**skeleton_params(), "safety.k_N": 0.5, "safety.d_safe_m": 0.1, "safety.d_max_m": 0.6,
          "obstacles.names": [], "obstacles.topics": [], "obstacles.radii_m": [],
          "obstacles.max_speed_m_s": [], "obstacles.max_acceleration_m_s2": [],
          "obstacles.effective_mass_kg": []}


def standing_person(stand=(0.15, 0.5)):
    cfg = Config(HUMAN, {**skeleton_params(), "script.start_m": list(stand), "script.stand_m": list(stand),
                         "script.start_delay_s": 0.0})
    return ScriptedPerson(cfg)


def feed(ctrl, person, t0, t1, rate=100.0):
    for t in np.arange(t0, t1, 1.0 / rate):
        ctrl.set_keypoints(person.keypoints(t), t)


def test_rows_are_bounded_and_a_dropped_pair_is_reported():
    ctrl = SafetyController(Config(CONTROLLER, {**PERSON, "safety.max_pairs": 3}))
    # pair rows + conservative rows of the 3 default points and of the 9 moving collision objects
    # + the quasi-static force rows (contact.max_force_rows, 4)
    assert ctrl.n_rows == 3 + 6 * (3 + 9) + 4
    person = standing_person((0.3, 0.3))
    feed(ctrl, person, 0.0, 0.05)
    qd = np.full(7, 0.3)
    tau, tel = ctrl.compute(0.05, Q0, qd)
    assert ctrl.qp.m == ctrl.n_rows               # the QP's sparsity is fixed at that size
    assert tel.pairs_with_rows <= 3
    if tel.dropped_pairs:
        assert tel.outcome is not Outcome.SOLVED
        assert "safety.max_pairs = 3" in tel.status
    wide = SafetyController(Config(CONTROLLER, {**PERSON, "safety.max_pairs": 200}))
    feed(wide, person, 0.0, 0.05)
    _, tel_wide = wide.compute(0.05, Q0, qd)
    assert tel_wide.dropped_pairs == 0
    assert tel_wide.pairs_with_rows > 3, "the case must need more than 3 rows to test the bound"
    assert tel.dropped_pairs == tel_wide.pairs_with_rows - 3


def test_pairs_are_chosen_by_margin_not_by_distance():
    ctrl = SafetyController(Config(CONTROLLER, {**PERSON, "safety.max_pairs": 200}))
    feed(ctrl, standing_person((0.3, 0.3)), 0.0, 0.05)
    _, tel = ctrl.compute(0.05, Q0, np.full(7, 0.3))
    kept = tel.pairs[:tel.pairs_with_rows]
    margins = [p.energy_limit_J - p.indicator_J for p in kept]
    assert margins == sorted(margins)


def test_an_occluded_keypoint_goes_stale_alone_and_switches_on_conservative_mode():
    ctrl = SafetyController(Config(CONTROLLER, {**PERSON, "obstacles.timeout_s": 0.1}))
    person = standing_person()
    for t in np.arange(0.0, 0.5, 0.01):
        kp = person.keypoints(t)
        kp[6] = np.nan                       # the right hand occluded from the start
        assert ctrl.set_keypoints(kp, t) == []
    _, tel = ctrl.compute(0.5, Q0, np.zeros(7))
    assert ctrl.keypoints[6].counts["occluded"] == 50
    assert tel.conservative                  # the hand is unseen: ½vᵀΛv ≤ E_safe everywhere
    assert not any(p.obstacle == "r_hand" for p in tel.pairs)
    from energy_safety_controller.tracks import TrackState
    assert ctrl.keypoints[6].estimate(0.5).state is TrackState.UNSEEN
    assert all(ctrl.keypoints[i].estimate(0.5).state is TrackState.TRACKING
               for i in range(11) if i != 6)                # the rest of the person is tracked


def test_a_malformed_keypoint_frame_is_rejected_with_a_reason():
    ctrl = SafetyController(Config(CONTROLLER, PERSON))
    why = ctrl.set_keypoints(np.zeros((3, 3)), 0.0)
    assert why and "expected 11 keypoints" in why[0]


def test_a_skeleton_that_does_not_fit_is_refused():
    with pytest.raises(ParameterError, match="keypoint indices"):
        Config(CONTROLLER, {**PERSON, "human.keypoint_count": 5})
    with pytest.raises(ParameterError, match="segment_regions"):
        Config(CONTROLLER, {**PERSON, "human.segment_regions": ["chest"] * 9 + ["elbow"]})


def test_a_person_walking_into_a_still_arm_yields_and_the_arm_does_not_lunge():
    """The torso (m_H = 40 kg) walks at 1 m/s toward links that can hardly move along n: the
    ticks are YIELDING (no row conflicts: each such row asks only that the arm's own approach
    decay as under the brake law; RELAXED only for the input's own faults), and, measured in the plant, the arm's share of S
    never exceeds E_limit, its own approach never grows, and no joint speeds up."""
    hc = Config(HUMAN, {**skeleton_params(), "script.start_m": [0.0, 1.4], "script.stand_m": [0.0, 0.45],
                        "script.start_delay_s": 0.2, "script.hold_s": 0.5, "script.reach_duration_s": 0.5})
    ctrl = Config(CONTROLLER, {**PERSON, "trajectory.waypoints_m": [0.45, -0.38, 0.3],
                               "trajectory.repeat": False})
    sim = Config(SIM, {**{k: v for k, v in skeleton_params().items()}, "obstacles.names": [],
                       "obstacles.topics": [], "obstacles.radii_m": [], "sim.ghost_human": True})
    out = run(Scenario("walk_in", ctrl, sim, [], 3.0, human=hc), progress=False)
    m = whole_arm_metrics(out["log"], EnergyLimitParams(0.01, 0.5, 0.1, 0.6))
    print(out["ticks_by_status"], {k: v for k, v in m.items() if k != "per_region"})
    assert out["ticks_by_status"]["yielding"] > 0
    # relaxed only for the input (the scripted wrist breaks the keypoint bounds; more pairs than
    # rows): no row is relaxed, none is in conflict
    assert m["relaxed_pairs"] == {}
    assert all(why.startswith("obstacle input:") for _, o, why in out["statuses"] if o == "relaxed")
    assert out["ticks_by_status"]["fallback"] == 0
    assert m["max_energy_excess_solved_J"] <= 1e-4
    assert m["max_energy_excess_yielding_J"] <= 1e-4           # the pairs that do not yield
    assert m["max_robot_share_excess_yielding_J"] <= 1e-4
    assert m["yielding_speed_growth_m_s"] <= m["yielding_speed_tol_m_s"]
    # held, not thrown away from the person: no joint speeds up while the ticks yield
    speed = np.max(np.abs(out["log"]["qd"]), axis=1)
    first = int(np.argmax(out["log"]["outcome"] == int(Outcome.YIELDING)))
    assert np.max(speed[first:]) <= speed[first] + 1e-3


ELBOW_OBSTACLE = [0.25, 0.02, 0.86]   # above the elbow's sweep in the third leg, far from the tip


def elbow_scenario(links):
    ctrl = Config(CONTROLLER, {"safety.E_safe_J": 0.01, "safety.k_N": 0.44, "safety.d_safe_m": 0.1,
                               "safety.d_max_m": 0.6, "safety.links": links,
                               "obstacles.radii_m": [0.1], "obstacles.max_speed_m_s": [0.0],
                               "obstacles.max_acceleration_m_s2": [0.0],
                               "obstacles.initial_positions_m": ELBOW_OBSTACLE})
    sim = Config(SIM, {"obstacles.radii_m": [0.1], "obstacles.initial_positions_m": ELBOW_OBSTACLE,
                       "sim.ghost_obstacles": ["obstacle"]})
    obs = Config(OBSTACLE, {"motion": "static", "start_m": ELBOW_OBSTACLE})
    return Scenario("elbow", ctrl, sim, [obs], 6.9)   # tip only: the elbow over its limit from 6.13 s, worst at 6.81 s


@pytest.fixture(scope="module")
def elbow_runs():
    return {name: run(elbow_scenario(links), progress=False)
            for name, links in (("tip_only", ["lwr_ee"]), ("whole_arm", []))}


def _excess_by_link(out):
    log = out["log"]
    m = whole_arm_metrics(log, EnergyLimitParams(0.01, 0.44, 0.1, 0.6))
    from energy_safety_controller.metrics import energy_excess_per_pair
    ex, _ = energy_excess_per_pair(log["distance"], log["indicator"], EnergyLimitParams(0.01, 0.44, 0.1, 0.6),
                                   log["pair_E_safe"])
    return m, {str(n): float(np.max(ex[:, k])) for k, n in enumerate(log["pair_names"])}


def test_tip_only_protection_leaves_the_elbow_unlimited(elbow_runs):
    m, per = _excess_by_link(elbow_runs["tip_only"])
    elbow = max(v for n, v in per.items() if n.split("/")[0] in ("lwr_link_3", "lwr_link_4", "lwr_link_5"))
    assert elbow > 0.05, per            # the energy bound is broken at the elbow, measured in the plant
    assert per["lwr_ee/obstacle"] <= 1e-4 or np.isinf(per["lwr_ee/obstacle"])


def test_whole_arm_protection_holds_the_bound_at_the_elbow(elbow_runs):
    out = elbow_runs["whole_arm"]
    m, per = _excess_by_link(out)
    assert m["max_energy_excess_solved_J"] <= 1e-4, per
    assert out["ticks_by_status"]["fallback"] == 0
    # the elbow did come close: the bound was active, not vacuous
    log = out["log"]
    k = [i for i, n in enumerate(log["pair_names"]) if str(n).startswith(("lwr_link_4", "lwr_link_5"))]
    assert np.nanmin(log["distance"][:, k]) < 0.3


def test_the_batched_pairs_match_one_query_at_a_time():
    """Every pair of one evaluate() call against its own fresh closest-point query, Jacobian and
    m_eq (a normal shared between queries once gave every pair the last pair's normal)."""
    from energy_safety_controller.collision import ObstaclePart
    from energy_safety_controller.dynamics import equivalent_mass
    from energy_safety_controller.tracks import TrackEstimate, TrackEstimates, TrackState
    ctrl = SafetyController(Config(CONTROLLER, {**PERSON, "safety.max_pairs": 200}))
    rng = np.random.default_rng(5)
    person = standing_person((0.3, 0.35))
    for trial in range(5):
        q = Q0 + rng.normal(size=7) * 0.3
        qd = rng.normal(size=7) * 0.5
        kp = person.keypoints(0.0) + rng.normal(size=(11, 3)) * 0.05
        kv = rng.normal(size=(11, 3)) * 0.3
        est = TrackEstimates.of([TrackEstimate(TrackState.TRACKING, p, v, 0.05, 0.01, False, 0.0, 0.05)
                                 for p, v in zip(kp, kv)])
        robot = ctrl.robot
        robot.update(q, qd)
        M = robot.mass_matrix(q)
        batch = ctrl.arm.evaluate(robot, M, qd, est, EnergyLimitParams(0.01, 0.5, 0.1, 0.6), True, 0.99,
                                  M, np.zeros(7), robot.torque_limit, 0.001)
        assert len(batch) > 5
        geo = ctrl.arm.geometry
        geo.update(robot)   # the reference queries: one at a time, at the same placements
        for i in range(len(batch)):
            k, j = divmod(int(batch.index[i]), len(ctrl.arm.parts))
            spec = ctrl.arm.parts[j]
            part = ObstaclePart("x", spec.radius_m, True)
            part.place(kp[spec.tracks[0]], kp[spec.tracks[1]])
            w = geo.closest(k, part)
            J = geo.point_jacobian(robot, k, w.on_link)
            np.testing.assert_allclose(batch.g[i], w.normal @ J, atol=1e-12)
            assert batch.column("distance_m")[i] == pytest.approx(w.distance_m - 0.01, abs=1e-12)
            assert batch.column("equivalent_mass_kg")[i] == pytest.approx(equivalent_mass(M, J, w.normal), rel=1e-9)
            s = w.part_parameter
            v_part = (1 - s) * kv[spec.tracks[0]] + s * kv[spec.tracks[1]]
            assert batch.column("approach_speed_m_s")[i] == pytest.approx(
                float(w.normal @ (J @ qd - v_part)) + 0.05, abs=1e-12)


def test_whole_arm_with_no_obstacle_and_no_person_ticks_solved():
    """No obstacle configured, no person: every tick solved, nothing to protect against (this
    crashed: the tracking mask of no tracks was a float array)."""
    ctrl = SafetyController(Config(CONTROLLER, {"obstacles.names": [], "obstacles.topics": [],
                                                "obstacles.radii_m": [], "obstacles.max_speed_m_s": [],
                                                "obstacles.max_acceleration_m_s2": []}))
    q = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
    for k in range(3):
        tau, tel = ctrl.compute(k * 1e-3, q, np.zeros(7))
        assert tel.outcome is Outcome.SOLVED and np.all(np.isfinite(tau)) and tel.pairs == []


class _SeenThenLost(ObstacleSource):
    """A still obstacle beside the elbow, published at 100 Hz until `lost_s`, then never again."""

    def __init__(self, p, lost_s):
        self.p, self.lost_s, self._last = np.asarray(p, float), lost_s, None

    def true_position(self, t):
        return self.p

    def sample(self, t):
        ts = np.floor(t * 100.0 + 1e-9) / 100.0
        if ts >= self.lost_s or (self._last is not None and ts <= self._last):
            return None
        self._last = ts
        return ts, self.p

    def measured(self, t, dt):
        return self.p, np.zeros(3)


def _plant_energy_nearest(scn, log, held, rows):
    """½vᵀΛv at each moving link's point nearest to `held`, in a PyBullet replica at the logged
    states (coal on PyBullet's link poses; PyBullet's Jacobian and mass matrix): (len(rows), links)."""
    import pinocchio as pin
    import pybullet as pb
    from energy_safety_controller.collision import ObstaclePart, RobotGeometry
    from energy_safety_controller.configs import urdf_path
    from energy_safety_controller.dynamics import cartesian_energy
    from energy_safety_controller.plant import make_plant
    plant = make_plant(scn.sim, scn.controller)
    geom = RobotGeometry(SafetyController(scn.controller).robot.model, urdf_path(scn.controller))
    probe = ObstaclePart("held", 1e-6, False)
    probe.place(held)
    out = np.zeros((len(rows), len(geom)))
    for r, i in enumerate(rows):
        q, qd = log["q"][i], log["qd"][i]
        for j, qj, vj in zip(plant.joints, q, qd):
            pb.resetJointState(plant.robot, j, qj, vj, physicsClientId=plant.client)
        M = plant.mass_matrix(q)
        for k, link in enumerate(geom.names):
            origin, R = plant.link_pose(link)
            w = geom.closest(k, probe, pin.SE3(R, origin))
            out[r, k] = cartesian_energy(M, plant.point_jacobian(link, q, R.T @ (w.on_link - origin)), qd)
    plant.close()
    return out, geom.names


def test_conservative_mode_bounds_every_link_nearest_to_where_the_person_was_lost():
    """Whole arm: an obstacle beside the elbow is lost (no sample after 0.3 s). While it is
    stale, on every solved tick, ½vᵀΛv ≤ E_safe at each moving link's point nearest to where it
    was last seen, measured in a PyBullet replica, not only at the safety.frames points."""
    where = [0.2, -0.45, 0.62]
    ctrl = Config(CONTROLLER, {"safety.E_safe_J": 0.01, "safety.k_N": 0.5, "safety.d_safe_m": 0.15,
                               "safety.d_max_m": 0.6, "obstacles.initial_positions_m": where})
    sim = Config(SIM, {"sim.ghost_obstacles": ["obstacle"], "obstacles.initial_positions_m": where})
    scn = Scenario("lost_beside_elbow", ctrl, sim, [_SeenThenLost(where, 0.3)], 3.0)
    out = run(scn, progress=False)
    log = out["log"]
    cons = np.flatnonzero(log["conservative"] & (log["outcome"] == int(Outcome.SOLVED)))
    assert cons.size > 1000, cons.size
    rows = cons[::10]
    E, links = _plant_energy_nearest(scn, log, np.array(where), rows)
    worst = E.max(axis=0) - 0.01
    print({l: f"{w:+.2e}" for l, w in zip(links, worst)}, out["ticks_by_status"])
    assert np.max(worst) <= 1e-4, dict(zip(links, worst))
    assert np.max(E) > 0.005            # the bound is active: the arm moves as fast as it allows


def test_a_point_obstacle_beside_the_elbow_leaves_almost_no_tick_relaxed_and_every_tick_judged():
    """The product default (whole arm) with E_safe 0.01 J, k 0.5 N, d_safe 0.15 m, d_max 0.6 m and
    one 0.1 m point obstacle that walks up smoothly and stops beside the elbow's sweep during the
    pick-and-place. Before: 74-86 % of the ticks relaxed (an impossible base-link row widened
    every row) and the arm's own S over E_limit on them. Now, judged in the plant on every tick:
    ≤ 5 % relaxed, solved ticks by S, yielding ticks by S at the other pairs and by the arm's
    own approach at the yielding ones, relaxed ticks by the robot's share."""
    where = [0.2, -0.5, 0.62]
    ctrl = Config(CONTROLLER, {"safety.E_safe_J": 0.01, "safety.k_N": 0.5, "safety.d_safe_m": 0.15,
                               "safety.d_max_m": 0.6})
    sim = Config(SIM, {"sim.ghost_obstacles": ["obstacle"]})
    obs = Config(OBSTACLE, {"motion": "approach", "start_m": [0.2, -1.4, 0.62], "end_m": where,
                            "speed_m_s": 0.5, "acceleration_m_s2": 1.0, "rate_hz": 100.0})
    out = run(Scenario("beside_elbow", ctrl, sim, [obs], 6.0), progress=False)
    m = whole_arm_metrics(out["log"], EnergyLimitParams(0.01, 0.5, 0.15, 0.6))
    counts = out["ticks_by_status"]
    print(counts, {k: v for k, v in m.items() if k != "per_region"})
    assert counts["relaxed"] <= 0.05 * sum(counts.values()) and counts["fallback"] == 0
    assert m["max_energy_excess_solved_J"] <= 1e-4
    assert m["max_energy_excess_yielding_J"] <= 1e-4
    assert (m["max_robot_share_excess_relaxed_J"] or 0.0) <= 1e-4
    assert m["yielding_speed_growth_m_s"] <= m["yielding_speed_tol_m_s"]
    near = np.isfinite(out["log"]["distance"]) & (out["log"]["distance"] <= 0.6)
    assert near[:, [k for k, n in enumerate(out["log"]["pair_names"]) if "link_5" in str(n)]].any()


def test_the_plant_side_judge_matches_one_pair_at_a_time():
    """ArmJudge.measure, one coal pass over every (link, part) pair, against each pair on its own:
    PyBullet's closest points pick the pairs (its GJK within 1 mm of coal's), coal's closest
    points on PyBullet's link pose, PyBullet's point Jacobian now (with the state before's q̇ for
    the speed the brake law carries in), its mass matrix. At random states and a person nearby,
    with the state before measured first and not."""
    import pybullet as pb
    import pinocchio as pin
    from energy_safety_controller.collision import ObstaclePart
    from energy_safety_controller.experiments import load_scenario
    from energy_safety_controller.simulation import JUDGE_FIELDS, ArmJudge
    from energy_safety_controller.plant import make_plant, move_person
    scn = load_scenario("human_reaches_in", 1.0)
    person = standing_person((0.3, 0.35))
    rng = np.random.default_rng(11)
    sk = scn.sim["human.skeleton"]
    plant = make_plant(scn.sim, scn.controller, person.keypoints(0.0))
    try:
        judge = ArmJudge(plant, SafetyController(scn.controller), scn.controller, True)
        F = {f: i for i, f in enumerate(JUDGE_FIELDS)}
        seen = 0
        for trial in range(12):
            q0 = Q0 + rng.normal(size=7) * 0.3
            qd0 = rng.normal(size=7) * 0.5
            q, qd = q0 + 0.001 * qd0, qd0 + rng.normal(size=7) * 0.01
            # the person moved rigidly (PyBullet's capsules keep their first frame's lengths)
            yaw = rng.uniform(-0.5, 0.5)
            Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
            kp = person.keypoints(0.0) @ Rz.T + rng.normal(size=3) * 0.1
            kv = rng.normal(size=(11, 3)) * 0.3
            ends = [((kp[a], kv[a]), (kp[b], kv[b])) for a, b in zip(sk[::2], sk[1::2])]
            move_person(plant, scn.sim, kp)
            if trial % 2:   # the state before measured first (the judge keeps nothing of it)
                for j, x, v in zip(plant.joints, q0, qd0):
                    pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
                judge.measure(q0, qd0, ends)
            for j, x, v in zip(plant.joints, q, qd):
                pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
            out = judge.measure(q, qd, ends, (q0, qd0))
            M = plant.mass_matrix(q)
            for jp, spec in enumerate(judge.parts):
                near = plant.closest_points(spec.name, judge.d_max + 0.01)
                for kl, link in enumerate(judge.links):
                    k = kl * len(judge.parts) + jp
                    if link not in near or near[link][0] > judge.d_max + 1e-3:
                        assert out[F["distance"], k] == np.inf, (link, spec.name)
                        continue
                    part = ObstaclePart("x", spec.radius_m, len(spec.tracks) == 2)
                    (a, va), (b, vb) = ends[jp]
                    part.place(a, b if part.capsule else None)
                    origin, R = plant.link_pose(link)
                    w = judge.geometry.closest(kl, part, pin.SE3(R, origin))
                    if w.distance_m > judge.d_max:
                        assert out[F["distance"], k] == np.inf
                        continue
                    seen += 1
                    local = R.T @ (w.on_link - origin)
                    J = plant.point_jacobian(link, q, local)
                    g = w.normal @ J
                    m_eq = 1.0 / max(float(g @ np.linalg.solve(M, g)), 1e-12)
                    s = w.part_parameter
                    v_robot = float(g @ qd)
                    v_rel = v_robot - float(w.normal @ ((1 - s) * va + s * vb))
                    before = float(g @ qd0)     # what the brake law carries into q: J_C(q) q̇_before
                    assert out[F["distance"], k] == pytest.approx(w.distance_m, abs=1e-12)
                    # 1/m_eq = gᵀM⁻¹g compared as it is computed (g ≈ 0 near the base: m_eq → ∞)
                    assert 1.0 / out[F["equivalent_mass"], k] == pytest.approx(1.0 / m_eq, rel=1e-9, abs=1e-12)
                    assert out[F["robot_speed"], k] == pytest.approx(v_robot, abs=1e-12)
                    assert out[F["approach_speed"], k] == pytest.approx(v_rel, abs=1e-12)
                    assert out[F["robot_speed_before"], k] == pytest.approx(before, abs=1e-12)
                    mu = out[F["reduced_mass"], k]
                    assert out[F["indicator"], k] == pytest.approx(0.5 * np.sign(v_rel) * mu * v_rel ** 2, abs=1e-12)
        assert seen > 30
    finally:
        plant.close()


@pytest.mark.parametrize("seed", range(2))
def test_the_compiled_conservative_points_equal_the_reference(seed):
    """ArmProtection.conservative_points on a CompiledRobotModel (one compiled call, coal's C++)
    gives the reference's (RobotGeometry's coal queries and Jacobians, Pinocchio's Python
    bindings) points, Jacobians and points in the objects' frames: with no held position (the
    centres), several (the nearest wins per link), and one inside a link. A held position 1 mm
    off fails it."""
    from energy_safety_controller.dynamics import CompiledRobotModel
    from energy_safety_controller.tracks import TrackEstimate, TrackEstimates, TrackState
    ctrl = SafetyController(Config(CONTROLLER, PERSON))
    arm, robot = ctrl.arm, ctrl.robot
    compiled = ctrl._models["compiled"]
    assert isinstance(compiled, CompiledRobotModel) and not isinstance(robot, CompiledRobotModel)
    rng = np.random.default_rng(40 + seed)
    states = (TrackState.TRACKING, TrackState.STALE, TrackState.UNSEEN)

    def estimates(kp, which):
        return TrackEstimates.of([TrackEstimate(states[w], None if states[w] is TrackState.UNSEEN else p,
                                                np.zeros(3), 0.0, 0.0, False, 0.0) for p, w in zip(kp, which)])
    held_counts = []
    for trial in range(12):
        q = Q0 + rng.normal(size=7) * 0.4
        robot.predicted_terms(q)
        compiled.predicted_terms(q)
        kp = rng.uniform([-0.7, -0.7, 0.0], [0.7, 0.7, 1.2], size=(11, 3))
        which = rng.integers(0, 3, size=11)      # per track: tracking, stale (held) or unseen
        if trial in (0, 4):                        # none held: every track tracking, or unseen
            which[:] = 0 if trial == 0 else 2
        if trial == 5:          # a held position inside a link: the point at its centre, penetrating
            arm.geometry.update(robot)
            kp[0], which[0] = arm.geometry.centres[2], 1
        est = estimates(kp, which)
        held_counts.append(int(np.sum(which == 1)))
        want, got = arm.conservative_points(robot, est), arm.conservative_points(compiled, est)
        for w, g in zip(want, got):
            assert g.shape == w.shape
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)
    assert 0 in held_counts and max(held_counts) > 2
    # it can fail: a held position 1 mm off moves some link's point
    est = estimates(kp, np.ones(11, int))
    moved = kp.copy()
    moved[:, 0] += 1e-3
    near = arm.conservative_points(compiled, est)[0]
    assert not np.allclose(arm.conservative_points(compiled, estimates(moved, np.ones(11, int)))[0], near,
                           rtol=0, atol=1e-12)


def test_a_stage_writes_its_pair_rows_first_and_its_force_rows_last_into_a_copy_of_the_ticks_stack():
    """ArmStage.stacked_rows: the kept pairs' rows (least margin first: `order`) at the top, each
    force pair's row m_eq·gᵀq̈ ≤ F (a = −δt F/m_eq, E = 0, linear) from n_force_rows before the
    end, every other row as the stack had it (inactive, or a conservative row), and the stack
    it was given unchanged."""
    rng = np.random.default_rng(7)
    n, P, m, n_force = 7, 4, 12, 3
    cols = rng.uniform(0.5, 2.0, (P, 11))
    g = rng.normal(size=(P, n))
    st = ArmStage(index=np.arange(P), part=np.array([0, 1, 1, 0]), columns=cols, g=g, normal=np.zeros((P, 3)),
                  witness_m=np.zeros((P, 3)), yielding=np.zeros(P, bool), order=np.array([2, 0, 3, 1]), n_kept=2,
                  n_dropped=1, values=np.zeros((P, 9)), zone=np.zeros(P, int), near=np.array([1, 3]),
                  force=np.array([3, 1]))
    conservative = rng.normal(size=(2, n))
    stack = StackedRows.concatenate([
        StackedRows.from_arrays(np.zeros((5, n)), np.zeros(5), np.ones(5), np.full(5, np.inf), np.ones(5, bool)),
        StackedRows.from_arrays(conservative, np.full(2, 0.1), np.ones(2), np.full(2, 0.3), np.ones(2, bool)),
        StackedRows.from_arrays(np.zeros((5, n)), np.zeros(5), np.ones(5), np.full(5, np.inf), np.ones(5, bool))])
    before = {k: getattr(stack, k).copy() for k in StackedRows.__slots__}
    F, dt = np.array([140.0, 65.0]), 1e-3
    out = st.stacked_rows(stack, n_force, F, dt)
    assert len(out) == m
    np.testing.assert_array_equal(out.G[:2], g[[2, 0]])
    np.testing.assert_array_equal(out.a[:2], cols[[2, 0], 1])
    np.testing.assert_array_equal(out.mass[:2], cols[[2, 0], 4])
    np.testing.assert_array_equal(out.E[:2], cols[[2, 0], 8])
    assert not out.linear[:2].any() and out.active[:2].all()
    f = m - n_force
    np.testing.assert_array_equal(out.G[f:f + 2], g[[3, 1]])
    np.testing.assert_array_equal(out.mass[f:f + 2], cols[[3, 1], 3])
    np.testing.assert_array_equal(out.a[f:f + 2], -dt * F[[0, 1]] / cols[[3, 1], 3])
    assert (out.E[f:f + 2] == 0.0).all() and out.linear[f:f + 2].all() and out.active[f:f + 2].all()
    rest = np.r_[2:f, f + 2:m]
    for k in StackedRows.__slots__:
        np.testing.assert_array_equal(getattr(out, k)[rest], before[k][rest])
        np.testing.assert_array_equal(getattr(stack, k), before[k])
