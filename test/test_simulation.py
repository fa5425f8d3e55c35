"""The closed-loop harness's measurements (simulation.py): what it keeps between steps changes no figure."""
import numpy as np
import pinocchio as pin
import pybullet as pb

from energy_safety_controller.controller import SafetyController
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.obstacle_motion import interpolate_samples, latest_sample_time
from energy_safety_controller.params import OBSTACLE, Config
from energy_safety_controller.simulation import ArmJudge, ConfiguredObstacle, HumanSource
from energy_safety_controller.plant import make_plant, move_person

Q0 = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])


def test_a_configured_obstacle_is_measured_as_its_bag_shows_it_at_any_time_in_any_order():
    """ConfiguredObstacle.measured keeps the two samples around t: the same (position, velocity)
    as interpolating them afresh, for times drawn forwards, backwards and within one period."""
    cfg = Config(OBSTACLE, {"motion": "approach", "start_m": [0.6, -0.5, 0.3], "end_m": [0.4, 0.4, 0.5],
                            "speed_m_s": 0.7, "acceleration_m_s2": 3.0, "rate_hz": 30.0})
    src = ConfiguredObstacle(cfg)
    rng = np.random.default_rng(3)
    for t in np.concatenate([np.arange(0.0, 1.0, 0.0037), rng.uniform(0.0, 3.0, 200), [0.5, 0.5001, 0.49]]):
        t0 = latest_sample_time(30.0, t)
        stamps = np.array([t0, t0 + 1.0 / 30.0])
        p, v = interpolate_samples(stamps, np.array([src.true_position(x) for x in stamps]), t)
        mp, mv = src.measured(t, 1e-3)
        assert np.array_equal(mp, p) and np.array_equal(mv, v), t


def test_an_occluded_keypoint_sample_leaves_the_true_motion_whole():
    """HumanSource keeps the last true frame (the judge's t is the next step's): a sample with
    occluded keypoints (NaN) is a copy, never the kept truth."""
    scn = load_scenario("human_reaches_in", 1.0)
    human = HumanSource(scn.human, occlude=lambda t: [3, 4, 5])
    for t in np.arange(0.0, 0.2, 1e-3):
        truth = human.true_keypoints(t)
        smp = human.sample(t)
        if smp is not None:
            assert np.all(np.isnan(smp[1][[3, 4, 5]]))
        assert np.all(np.isfinite(human.true_keypoints(t))) and np.array_equal(truth, human.person.keypoints(t))
        kp, kv = human.measured(t)
        assert np.array_equal(kp, human.person.keypoints(t)) and np.array_equal(kv, human.person.velocities(t))


def test_the_judges_bounding_balls_skip_only_parts_beyond_d_max():
    """ArmJudge.measure queries coal only for parts within d_max (+1 mm) of some object's bounding
    ball: every figure equals the judge's with every part queried, at random states with the
    person's capsules from touching to far away. Balls shrunk by 5 cm lose pairs (the test bites)."""
    scn = load_scenario("human_reaches_in", 1.0)
    human = HumanSource(scn.human)
    sk = scn.sim["human.skeleton"]
    plant = make_plant(scn.sim, scn.controller, human.true_keypoints(0.0))
    rng = np.random.default_rng(21)
    try:
        judge = ArmJudge(plant, SafetyController(scn.controller), scn.controller, True)
        balls = judge._balls.copy()
        kp0 = human.true_keypoints(0.0)
        compared = bitten = near = 0
        for trial in range(30):
            q, qd = Q0 + rng.normal(size=7) * 0.3, rng.normal(size=7) * 0.5
            for j, x, v in zip(plant.joints, q, qd):
                pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
            hand = plant.link_pose("lwr_link_4")[0]   # the person moved rigidly, near the elbow to far
            kp = kp0 - kp0[5] + hand + rng.normal(size=3) * rng.choice([0.05, 0.3, 0.8])
            kv = rng.normal(size=(len(kp), 3)) * 0.3
            move_person(plant, scn.sim, kp)
            ends = [((kp[a], kv[a]), (kp[b], kv[b])) for a, b in zip(sk[::2], sk[1::2])]
            judge._balls = balls
            out = judge.measure(q, qd, ends, (q, qd))
            judge._balls = np.full_like(balls, np.inf)      # every part queried
            every = judge.measure(q, qd, ends, (q, qd))
            assert np.array_equal(out, every, equal_nan=True), trial
            judge._balls = balls - 0.05
            bitten += not np.array_equal(judge.measure(q, qd, ends, (q, qd)), every, equal_nan=True)
            compared += 1
            near += bool(np.any(np.isfinite(every[0])))
        assert compared == 30 and near >= 10 and bitten >= 1, (near, bitten)
        for trial in range(20):   # the balls' centres: the objects' placements (coal's), at any pose
            q = Q0 + rng.normal(size=7) * 0.5
            for j, x in zip(plant.joints, q):
                pb.resetJointState(plant.robot, j, x, 0.0, physicsClientId=plant.client)
            origins, rotations = plant.link_poses(judge.links)
            placed = [pin.SE3(R, o) * lp for R, o, lp in zip(rotations, origins, judge.geometry.link_placements)]
            assert np.allclose(judge.object_centres(origins, rotations), [M.translation for M in placed],
                               rtol=0, atol=1e-12)
            assert np.allclose(judge.object_rotations(rotations), [M.rotation for M in placed], rtol=0, atol=1e-12)
    finally:
        plant.close()


def test_a_runs_energies_and_approach_speeds_are_each_states_own():
    """simulation.run turns ½vᵀΛv and the yielding speeds into figures after the loop, every state
    at once: each state's equal those measured afresh in a replica at that state (PyBullet's J and
    M at q_i, q̇_i and q̇_(i−1), n toward the logged centre of the moving obstacle), none a step off."""
    from pathlib import Path

    from energy_safety_controller.dynamics import worst_direction_energy
    from energy_safety_controller.simulation import probe_mobilities, probe_motions, run, safety_probes
    scn = load_scenario("nearby_constrained", 0.6, extra_files=[Path(__file__).parent / "moving_obstacle.yaml"])
    log = run(scn, progress=False)["log"]
    plant = make_plant(scn.sim, scn.controller)
    try:
        probes = safety_probes(plant, scn.controller)
        for i in (1, 57, 211, 432, 599):
            q, qd = log["q"][i], log["qd"][i]
            for j, x, v in zip(plant.joints, q, qd):
                pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
            measured, mobility, velocity = probe_mobilities(probes, q, qd, probe_motions(probes))
            assert np.allclose(log["cartesian_energy"][i], worst_direction_energy(mobility, velocity), rtol=1e-12, atol=0)
            p, _, _, J, _ = measured[0]
            n = (log["obstacles"][i, 0] - p) / np.linalg.norm(log["obstacles"][i, 0] - p)
            assert abs(log["robot_speed_before"][i, 0] - n @ (J @ log["qd"][i - 1])) <= 1e-12
            assert abs(log["robot_speed"][i, 0] - n @ (J @ qd)) <= 1e-9       # v after a reset, not the step's
        step = np.abs(np.diff(log["cartesian_energy"][:, 0])) / log["cartesian_energy"][1:, 0]
        assert np.min(step[50:]) > 1e-9             # a step's shift would show
    finally:
        plant.close()
