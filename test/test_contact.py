"""contact.py and the contact scenarios, judged in the plant: PyBullet's contact force on the unseen
hand, its joint velocities, never the controller's own view."""
import numpy as np
import pytest

from energy_safety_controller.body_regions import presets
from energy_safety_controller.contact import ContactMonitor, ContactParams, isolate
from energy_safety_controller.contact_experiment import (NO_MISMATCH, false_positives, judge, randomised_contacts,
                                                           run_variant, summarise_cases)
from energy_safety_controller.configs import default_urdf
from energy_safety_controller.dynamics import RobotModel
from energy_safety_controller.failsafe import Outcome
from energy_safety_controller.params import CONTROLLER, LWR_JOINTS, Config
from energy_safety_controller.plant import LWRPlant, Mismatch

Q0 = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])
HAND_F_QS = presets()["hand_fingers"].quasi_static_force_N


def test_isolation_is_the_highest_joint_over_its_threshold():
    th = np.array([4.0, 14.0, 4.0, 7.0, 1.0, 1.0, 0.5])
    assert isolate(np.zeros(7), th) == -1
    assert isolate(np.array([5.0, 20.0, 0, 8.0, 0.5, 0, 0]), th) == 3
    assert isolate(np.array([-5.0, 0, 0, 0, 0, 0, -0.6]), th) == 6


def test_a_push_on_a_proximal_link_is_not_named_beyond_the_isolated_joint():
    """A push on link 2 or 4 (over half its own joint's threshold) with model error on the later
    joints under the isolation ratio: r up to that link fixes no wrench, and a later link's fit of
    that error is no evidence; identify keeps the isolated link (the unweighted best fit named
    link 4 for one of the ten pushes on link 2 before)."""
    from energy_safety_controller.contact import ISOLATE_RATIO, identify
    rng = np.random.default_rng(11)
    robot, mon, p = _monitor()
    th = p.threshold_N_m
    named = []
    for k in range(20):
        q = Q0 + rng.uniform(-0.3, 0.3, 7)
        robot.update(q, np.zeros(7))
        joint = 1 if k % 2 else 3                    # links 2 and 4
        a, _ = robot.point_jacobian(mon.link_frames[joint])
        b, _ = robot.point_jacobian(mon.link_frames[joint + 1])
        fid = mon.link_frames[joint]
        for _ in range(1000):                        # a push its own joint feels
            point = a + rng.uniform(0.3, 1.0) * (b - a)
            _, J = robot.point_jacobian(fid, robot.data.oMf[fid].rotation.T @ (point - a))
            F = rng.normal(size=3)
            F *= 150.0 / np.linalg.norm(F)
            r = J.T @ F
            if abs(r[joint]) > 0.5 * th[joint]:
                break
        assert abs(r[joint]) > 0.5 * th[joint]
        r[joint + 1:] += rng.uniform(-0.8, 0.8, 6 - joint) * ISOLATE_RATIO * th[joint + 1:]
        assert isolate(r, ISOLATE_RATIO * th) == joint
        named.append(identify(robot, r, joint, mon.link_frames, mon.tip_frame, th)[3])
    assert named == [1 if k % 2 else 3 for k in range(20)], str(named)


def _monitor(release_s=0.05):
    robot = RobotModel(default_urdf(), LWR_JOINTS)
    cfg = Config(CONTROLLER).replace({"contact.release_s": release_s})
    p = ContactParams.from_config(cfg)
    return robot, ContactMonitor(robot, 1e-3, p.gain_1_s, robot.frame_id("lwr_ee")), p


def test_detection_hysteresis_and_release_hold():
    """An arm at rest whose motors balance a growing, then shrinking τ_ext on joint 4: active over
    the threshold, still active above release_ratio × threshold, released below, and the
    reaction held for release_s after."""
    robot, mon, p = _monitor()
    q, qd = Q0, np.zeros(7)
    M, b = robot.state_terms(q, qd)
    th4 = p.threshold_N_m[3]
    t, seen = 0.0, []
    for level, steps in ((0.0, 5), (1.3, 100), (0.8, 100), (0.3, 40), (0.3, 30)):
        ext = np.zeros(7)
        ext[3] = level * th4
        for _ in range(steps):
            s = mon.update(t, q, M, b, qd, b - ext, p)
            t += 1e-3
        seen.append((s.active, s.reacting, s.joint))
    assert seen[0] == (False, False, -1)
    assert seen[1] == (True, True, 3)           # over the threshold: joint 4
    assert seen[2] == (True, True, 3)           # 0.8 × threshold > release (0.6 ×): held
    assert seen[3][:2] == (False, True)         # released, reaction held for release_s (50 ms)
    assert seen[4][:2] == (False, False)        # 70 ms after release: over


def test_plant_mismatch_payload_and_coulomb_friction():
    """The payload's gravity torque is J_eeᵀ m g in the plant; Coulomb friction holds a joint
    under a torque below it and lets it go above."""
    base = LWRPlant(default_urdf(), LWR_JOINTS, 1e-3, Q0)
    heavy = LWRPlant(default_urdf(), LWR_JOINTS, 1e-3, Q0, mismatch=Mismatch(payload_kg=0.5))
    try:
        z = np.zeros(7)
        extra = heavy.inverse_dynamics(Q0, z, z) - base.inverse_dynamics(Q0, z, z)
        J = base.point_jacobian("lwr_ee", Q0)
        assert np.allclose(extra, J.T @ np.array([0.0, 0.0, 0.5 * 9.81]), atol=1e-6)
    finally:
        base.close()
        heavy.close()
    for push, moves in ((0.3, False), (0.8, True)):
        p = LWRPlant(default_urdf(), LWR_JOINTS, 1e-3, Q0, mismatch=Mismatch(coulomb_N_m=np.full(7, 0.5)))
        try:
            g = p.inverse_dynamics(Q0, np.zeros(7), np.zeros(7))
            for _ in range(200):
                s = p.step(g + np.array([0, 0, 0, 0, 0, 0, push]))
            assert (abs(s.q[6]) > 1e-2) == moves, (push, s.q)
        finally:
            p.close()


@pytest.fixture(scope="module")
def unseen_hand():
    """unseen_hand: contact off (today's controller) up to 1 s after the hit, and the product
    default (retract) for 10 s of the scenario: the hit, the back-off, the task resumed into the
    hand still there, slowly near the remembered contact, the second touch."""
    return {"off": run_variant("unseen_hand", {"contact.enabled": False}, duration_s=7.6),
            "default": run_variant("unseen_hand", {}, duration_s=10.0)}   # the second touch: 9.48–9.69 s


def test_unseen_hand_today_nothing_notices(unseen_hand):
    m = judge(*unseen_hand["off"])
    assert m["first_contact_time_s"] is not None and m["peak_force_N"] > 2 * HAND_F_QS
    assert m["detection_delay_s"] is None          # today: never detected


def test_unseen_hand_detected_within_10_ms_and_reacted_in_the_same_tick(unseen_hand):
    scn, out = unseen_hand["default"]
    m = judge(scn, out)
    assert m["detection_delay_s"] <= 0.010
    assert m["reaction_same_tick"]
    # under 20 N for good within 0.15 s of the first contact: the touch after the task resumed
    # is a second episode, and a soft one
    assert m["contact_episodes"] >= 2 and m["force_over_20N_for_good_s"] <= 0.15, m
    # the reaction keeps the joints at their limits against the hit (the joint rows hold with the
    # observed τ_ext in their prediction); today's controller lets them go 17 % over
    off = judge(*unseen_hand["off"])
    assert m["max_joint_speed_over_limit"] <= 1.06 and off["max_joint_speed_over_limit"] > 1.1
    statuses = [s for _, kind, s in out["statuses"] if kind == Outcome.CONTACT.name.lower()]
    assert statuses and "contact from the joint torques" in statuses[0] and "reaction retract" in statuses[0]


def test_a_contact_status_from_the_joints_states_what_r_shows_and_no_more(unseen_hand):
    """Every contact status of the unseen hit (the tool and link 6 press the hand; nothing is seen)
    names the last joint r shows loaded, which the plant's pressed link never precedes, and says
    the contact lies on its link or beyond: the link it names for F̂ is an estimate."""
    import re
    scn, out = unseen_hand["default"]
    log = out["log"]
    per_link = np.asarray(log["unseen_link_force"])[:, 0, :]   # base, links 1-7, tool, ee
    moved_by = np.array([0, 1, 2, 3, 4, 5, 6, 7, 7, 7])       # the joint that moves each
    checked = 0
    for t, kind, status in out["statuses"]:
        if kind != "contact" or "in contact" not in status:
            continue
        row = int(np.searchsorted(log["t"], t - 1e-9))          # the tick at row j saw row j − 1
        f = per_link[row - 1]
        if f.sum() < 20.0:
            continue
        m = re.search(r"joint (\d) the last loaded, so on (\w+) or beyond", status)
        assert m, status
        assert moved_by[int(np.argmax(f))] >= int(m.group(1)), (status, f)
        checked += 1
    assert checked >= 10, checked


@pytest.mark.slow   # 2 × 6.7 s of whole-arm run (the hit at 6.56 s): make test-all; retract and report are in make test
def test_each_reaction_runs_in_the_tick_of_detection():
    """comply and stop too (contact_experiment runs each in full): detected within 10 ms, their
    torque in that tick, the first episode over 20 N for at most 0.15 s."""
    for reaction in ("comply", "stop"):
        m = judge(*run_variant("unseen_hand", {"contact.reaction": reaction}, duration_s=6.7))
        assert m["detection_delay_s"] <= 0.010 and m["reaction_same_tick"], (reaction, m)
        assert m["force_over_20N_first_episode_s"] <= 0.15, (reaction, m)


def test_clamp_force_held_under_the_hands_quasi_static_limit():
    """clamp, task gains ×5: today the task presses the hand at F_qs; with the default reaction the
    force from 0.5 s after first contact stays far under it."""
    off = judge(*run_variant("clamp", {"contact.enabled": False}, duration_s=5.0))
    on = judge(*run_variant("clamp", {}))
    assert off["quasi_static_force_N"] >= 0.95 * HAND_F_QS
    assert on["quasi_static_force_N"] <= 0.5 * HAND_F_QS
    assert on["detection_delay_s"] <= 0.010


def test_force_estimate_against_the_plants_contact_force():
    """A steady press (clamp, reaction 'report': detected, not reacted to): ‖F̂‖ from the joints
    against PyBullet's contact force on the hand, within 15 % (median over the ticks in contact)."""
    m = judge(*run_variant("clamp", {"contact.reaction": "report"}, duration_s=5.0))
    assert m["force_estimate_error_median"] <= 0.15, m


def test_no_false_detection_in_free_motion_with_mismatch():
    """A whole pick-and-place cycle (11.8 s) with 10 % mass error, 0.5 kg unmodelled payload and
    joint friction, nothing to hit: no tick in contact."""
    fp = false_positives(12.0, progress=False)
    assert fp["ticks_in_contact"] == 0, fp


def test_randomised_contact_forces_act_on_the_links_surface():
    """The randomised contacts' point (the link's collision cylinder at its radius) lies on that
    link's surface in the plant: PyBullet's own closest points to a 1 mm sphere there."""
    import pybullet as pb
    from energy_safety_controller.contact_experiment import CASE_LINKS
    plant = LWRPlant(str(default_urdf()), LWR_JOINTS, 1e-3, Q0)
    try:
        for link in CASE_LINKS:
            li = plant.link_index[link]
            length, radius = pb.getCollisionShapeData(plant.robot, li, physicsClientId=plant.client)[0][3][:2]
            origin, R = plant.collision_frame(link)
            for theta, z in ((0.3, 0.2), (2.5, -0.4), (4.4, 0.0)):
                point = origin + R @ np.array([radius * np.cos(theta), radius * np.sin(theta), z * length])
                probe = plant._sphere(1e-3, point, [0, 0, 0, 1])
                d = [p[8] for p in pb.getClosestPoints(plant.robot, probe, 0.05, linkIndexA=li,
                                                       physicsClientId=plant.client)]
                assert d and abs(min(d) + 1e-3) < 5e-4, (link, theta, z, d)
    finally:
        plant.close()


def test_contact_force_estimate_against_the_applied_force_with_mismatch():
    """Seeded steady pushes on the held arm with the plant's mismatch (10 % mass error, 0.5 kg
    payload, friction): F̂ from r less its contact-free baseline, against the force PyBullet
    applied, within 15 % (median of the detected). From r itself the payload's gravity error is
    taken for contact (median 0.23 before the baseline)."""
    s = summarise_cases(randomised_contacts(20, seed=4))
    assert s["detected"] >= 14 and s["force_error_median"] <= 0.15, s


def test_randomised_contacts_on_the_held_arm():
    """Seeded contacts applied by PyBullet on random links (plant mismatch on): nothing detected
    before a force is applied; the distal pushes (links 5 to the tool, ≥ 60 N) all detected; where
    r fixes the wrench (six joints or more up to the contact), F̂ within 30 % of the applied force
    (the ramp and the observer's lag included). Isolation is measured, not yet at target
    (README, Contact)."""
    cases = randomised_contacts(10, seed=3)
    s = summarise_cases(cases)
    assert s["detected_before_the_force"] == 0, s
    distal = [c for c in cases if c["link"] in ("lwr_link_5", "lwr_link_6", "lwr_link_7", "lwr_tool")
              and c["force_N"] >= 60.0]
    assert distal and all(c["detected"] for c in distal), distal
    wrench = [c["force_error"] for c in cases if c["detected"] and c["method"] == "wrench"]
    assert wrench and max(wrench) <= 0.3, s


def test_a_stiff_task_pushes_with_at_most_task_max_push_N():
    """clamp (gains ×5) with contact detection off, judged on the hand in the plant: the task alone
    presses it at F_qs (test above); with task.max_push_N = 60 N the PD's errors scale so that the
    force they ask at rest is 60 N, and the hand feels at most that, within 10 % (contact damping),
    with the plant as the model. (With clamp's mismatch the heavier plant adds its own weight:
    71 N; an unmodelled payload is not the task's push.)"""
    m = judge(*run_variant("clamp", {"contact.enabled": False, "task.max_push_N": 60.0}, duration_s=5.0,
                           sim_overrides=NO_MISMATCH))
    assert m["first_contact_time_s"] is not None and m["quasi_static_force_N"] <= 1.1 * 60.0, m


def _seen_press(max_force, duration_s=6.0, coverage="whole_arm", extra=None):
    """clamp's task (gains ×5) pressing on a seen, static sphere at the pick (model = plant; the
    reaction 'report' so that only the rows act): the plant's contact force on it."""
    from energy_safety_controller.experiments import load_scenario
    from energy_safety_controller.simulation import run
    scn = load_scenario("clamp", duration_s)
    where = [0.5, -0.4, 0.24]
    scn.controller = scn.controller.replace({"obstacles.initial_positions_m": where, "obstacles.radii_m": [0.04],
                                             "obstacles.max_force_N": max_force, "contact.reaction": "report",
                                             "safety.coverage": coverage, **(extra or {})},
                                            allow_read_only=True)
    scn.sim = scn.sim.replace({"obstacles.initial_positions_m": where, "obstacles.radii_m": [0.04],
                               "sim.unseen_names": [], "sim.unseen_positions_m": [], "sim.unseen_radii_m": [],
                               "sim.unseen_regions": [], **NO_MISMATCH},
                              allow_read_only=True)
    scn.obstacles[0] = scn.obstacles[0].replace({"start_m": where})
    out = run(scn, progress=False)
    f, t = out["log"]["contact_force"][:, 0], out["log"]["t"]
    t_c = t[np.argmax(f > 0)]
    assert np.any(f > 0)
    return float(np.max(f[t >= t_c + 0.5])), out


def test_force_rows_hold_a_pressing_arm_at_the_parts_quasi_static_limit():
    """A blocked arm's measured contact force: about the task gain × error × m_eq without the row
    (over 4 × the limit here), within 10 % of F = 60 N with it (the rest: contact damping, the
    dropped J̇q̇ term)."""
    with_row, out = _seen_press([60.0])
    without, _ = _seen_press([])
    assert with_row <= 1.1 * 60.0 and without > 4 * 60.0, (with_row, without)
    assert out["ticks_by_status"]["solved"] == len(out["log"]["t"])   # the rows held: every tick solved
    # the contact is seen: F̂ along the perceived pair's normal names the pressing link, the tool on
    # joint 7 (from r alone: joint 4 at the first tick), and its force against the plant's within 15 %
    from energy_safety_controller.metrics import contact_metrics
    m = contact_metrics(out["log"], 0, 60.0, out["controller"].robot.velocity_limit)
    assert m["detected_joint"] == 7 and m["force_estimate_error_median"] <= 0.15, m


def test_force_rows_in_points_mode():
    """The paper's coverage (safety.frames against the sphere, the tip's control point on the
    surface of its collision sphere, where it presses): the same press held at F = 60 N by the
    (point, obstacle) pair's force row, F̂ along the pair's normal within 15 %."""
    from energy_safety_controller.metrics import contact_metrics
    tip_on_surface = {"safety.control_points_m": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03]}
    with_row, out = _seen_press([60.0], coverage="points", extra=tip_on_surface)
    assert with_row <= 1.1 * 60.0, with_row
    m = contact_metrics(out["log"], 0, 60.0, out["controller"].robot.velocity_limit)
    assert m["detected_joint"] == 7 and m["force_estimate_error_median"] <= 0.15, m


def test_a_pushes_torque_on_its_links_own_joint_is_the_models_at_random_states():
    """The randomised contacts' "observable" (the push's torque on its link's own joint, from the
    plant) against the model's J_Cᵀ F at that point, at random states and points."""
    import pinocchio as pin
    from energy_safety_controller.contact_experiment import own_joint_torque
    rng = np.random.default_rng(7)
    robot = RobotModel(str(default_urdf()), LWR_JOINTS)
    for _ in range(4):
        q = rng.uniform(-1.5, 1.5, 7)
        plant = LWRPlant(str(default_urdf()), LWR_JOINTS, 1e-3, q)
        try:
            pin.forwardKinematics(robot.model, robot.data, q)
            pin.computeJointJacobians(robot.model, robot.data, q)
            pin.updateFramePlacements(robot.model, robot.data)
            for j in range(1, 8):
                fid = robot.model.getFrameId(f"lwr_link_{j}")
                o = robot.data.oMf[fid].translation
                point, force = o + rng.uniform(-0.1, 0.1, 3), rng.uniform(-50.0, 50.0, 3)
                J = pin.getFrameJacobian(robot.model, robot.data, fid, pin.LOCAL_WORLD_ALIGNED)
                Jp = J[:3] - pin.skew(point - o) @ J[3:]
                assert own_joint_torque(plant, j, point, force) == pytest.approx(float(Jp[:, j - 1] @ force),
                                                                                 rel=1e-5, abs=1e-5), j
        finally:
            plant.close()


def test_a_radial_push_on_link_3_puts_the_torques_of_a_push_on_link_2_on_every_joint():
    """Why isolation from the joints alone stays under 95 % (README, Contact): a push on link 3
    through joint 3's axis (radial: the link is coaxial with its joint) puts on every joint the
    torque of a push on link 2's surface, inward within the randomised contacts' friction cone and
    force range; from the plant's own kinematics (PyBullet), so no rule on r can tell the two
    links apart."""
    import pybullet as pb
    from energy_safety_controller.plant import revolute_point_jacobians
    plant = LWRPlant(str(default_urdf()), LWR_JOINTS, 1e-3, Q0)
    try:

        def surface(link, theta, z):
            origin, R = plant.collision_frame(link)
            length, radius = pb.getCollisionShapeData(plant.robot, plant.link_index[link],
                                                      physicsClientId=plant.client)[0][3][:2]
            radial = R @ np.array([np.cos(theta), np.sin(theta), 0.0])
            return origin + R @ np.array([0.0, 0.0, z * length]) + radius * radial, radial, R[:, 2]

        def torque_jacobian(link, point):   # the point's linear Jacobian, from the plant
            _, _, joint_origins, joint_axes = plant.link_poses_and_joint_axes([link])
            return revolute_point_jacobians(joint_origins, joint_axes, plant.joint_support([link]), point[None])[0]

        a, radial_a, _ = surface("lwr_link_3", 1.0, 0.2)
        tau_a = torque_jacobian("lwr_link_3", a).T @ (-80.0 * radial_a)
        assert abs(tau_a[2]) < 1e-6 and np.all(tau_a[3:] == 0.0)
        assert abs(tau_a[1]) > 0.3 * 14.0                    # detected on joint 2 (0.3 of its threshold)
        found = 0
        for theta in np.linspace(0.0, 2 * np.pi, 24, endpoint=False):
            for z in (-0.3, 0.0, 0.3):
                b, radial_b, axis_b = surface("lwr_link_2", theta, z)
                J = torque_jacobian("lwr_link_2", b)[:, :2]
                F0 = np.linalg.lstsq(J.T, tau_a[:2], rcond=None)[0]
                null = np.cross(J[:, 0], J[:, 1])
                null /= np.linalg.norm(null)
                for lam in np.linspace(-200.0, 200.0, 81):   # the forces that give tau_a's torques
                    F = F0 + lam * null
                    inward = -float(F @ radial_b)
                    if inward > 0 and np.linalg.norm(F + inward * radial_b) <= 0.3 * np.sqrt(2) * inward \
                            and 30.0 <= np.linalg.norm(F) <= 150.0:   # as the randomised contacts
                        tau_b = torque_jacobian("lwr_link_2", b).T @ F
                        np.testing.assert_allclose(tau_b, tau_a, rtol=0, atol=1e-6)   # PyBullet: float32 poses
                        found += 1
        assert found, "no push on link 2 gives link 3's torques"
    finally:
        plant.close()


def test_segment_to_line_distances_for_every_candidate_link_at_once():
    """The wrench's line of action against each candidate link's segment, all at once: a segment
    parallel to the line at 0.1 m is 0.1 m from it, one crossing it 0, and a skew one no nearer
    than the exact skew distance, within the samples' spacing of it."""
    from energy_safety_controller.contact import _segments_to_line  # noqa: PLC0415
    p, u = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])            # the line y = 0, z = 1
    a = np.array([[0.0, 0.1, 1.0], [0.5, -0.2, 1.0], [0.0, 0.3, 0.0]])
    b = np.array([[1.0, 0.1, 1.0], [0.5, 0.2, 1.0], [0.0, 0.3, 2.0]])     # parallel, crossing, skew
    d = _segments_to_line(a, b, p, u)
    assert d[0] == pytest.approx(0.1, abs=1e-15) and d[1] == pytest.approx(0.0, abs=1e-15)
    assert 0.3 - 1e-15 <= d[2] <= 0.3 + 1e-12      # the sample at the segment's middle lies on z = 1
