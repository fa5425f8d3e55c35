"""The PyBullet plant: pure torque control, semi-implicit Euler, no hidden damping or stops."""
import contextlib

import numpy as np
import pybullet as pb
import pytest

from energy_safety_controller.plant import LWRPlant

from conftest import URDF

Q0 = np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0])


@pytest.fixture
def plant(robot):
    p = LWRPlant(URDF, robot.joint_names, 1e-3, Q0)
    yield p
    p.close()


def set_state(plant, q, qd):
    for j, qj, vj in zip(plant.joints, q, qd):
        pb.resetJointState(plant.robot, j, qj, vj, physicsClientId=plant.client)


def test_step_is_semi_implicit_euler_of_the_model(robot, plant, rng):
    for _ in range(20):
        q = rng.uniform(robot.position_lower, robot.position_upper) * 0.8
        qd = rng.uniform(-1, 1, 7)
        set_state(plant, q, qd)
        tau = rng.uniform(-0.5, 0.5, 7) * robot.torque_limit
        s = plant.step(tau)
        qdd = np.linalg.solve(robot.mass_matrix(q), tau - robot.nonlinear_effects(q, qd))
        assert np.allclose(s.qd, qd + 1e-3 * qdd, atol=1e-10)
        assert np.allclose(s.q, q + 1e-3 * s.qd, atol=1e-12)   # δt·q̇_{k+1}, not δt²/2 of eq. 13


def test_no_hidden_damping_or_motors(robot, plant):
    """With τ = b(q, q̇) the model says q̈ = 0: the plant keeps its joint velocities."""
    qd0 = np.array([0.3, -0.2, 0.4, 0.1, -0.5, 0.3, 0.6])
    set_state(plant, Q0, qd0)
    s = plant.state()
    for _ in range(200):
        s = plant.step(robot.nonlinear_effects(s.q, s.qd))
    assert np.allclose(s.qd, qd0, atol=1e-9)


def test_torque_is_clipped_and_both_torques_are_logged(robot, plant):
    cmd = np.array([500.0, -500, 0, 0, 0, 100, -100])
    s = plant.step(cmd)
    assert np.allclose(s.tau_commanded, cmd)
    assert np.allclose(s.tau_applied, np.clip(cmd, -robot.torque_limit, robot.torque_limit))
    with pytest.raises(ValueError):
        plant.step(np.full(7, np.nan))


def test_joint_stops_are_released(robot, plant):
    q = Q0.copy()
    q[3] = robot.position_upper[3] - 0.01
    qd = np.zeros(7)
    qd[3] = 1.0
    set_state(plant, q, qd)
    s = plant.state()
    for _ in range(50):
        s = plant.step(robot.nonlinear_effects(s.q, s.qd))
    assert s.q[3] > robot.position_upper[3] + 0.02   # a violation shows instead of being hidden


def test_contact_normal_force_is_reported(robot, plant):
    robot.update(Q0, np.zeros(7))
    p = robot.frame_kinematics(robot.frame_id("lwr_ee")).position
    plant.add_obstacle("ball", 0.2, p - np.array([0, 0, 0.2 + 0.03 + 0.002]))  # 2 mm below the tip sphere
    s = plant.state()
    forces = []
    for _ in range(300):  # push down with gravity compensation plus 20 N at the tip
        robot.update(s.q, s.qd)
        J = robot.frame_kinematics(robot.frame_id("lwr_ee")).jacobian[:3]
        s = plant.step(robot.nonlinear_effects(s.q, s.qd) + J.T @ np.array([0, 0, -20.0]))
        forces.append(s.contact_force_N[0])
    assert max(forces) > 5.0
    assert np.median(forces[-20:]) == pytest.approx(20.0, rel=0.2)


def test_plant_probes_of_every_link_agree_with_the_model_at_random_states(robot, rng):
    """Point position, velocity and Jacobian of any link point, from PyBullet, vs Pinocchio."""
    from energy_safety_controller.simulation import PlantProbe
    plant = LWRPlant(URDF, robot.joint_names, 1e-3, np.zeros(7))
    try:
        for _ in range(20):
            q = rng.uniform(robot.position_lower, robot.position_upper)
            qd = rng.uniform(-1, 1, 7) * robot.velocity_limit
            for j, x, v in zip(plant.joints, q, qd):
                pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
            robot.update(q, qd)
            for link in [f"lwr_link_{i}" for i in range(1, 8)] + ["lwr_ee"]:
                off = rng.uniform(-0.1, 0.1, 3)
                p, v, _, J, _ = PlantProbe(plant, link, off).measure(q, qd)
                k = robot.frame_kinematics(robot.frame_id(link), off)
                # PyBullet's own link frames (getLinkState's worldLinkFrame) are float-rounded, ~1e-7:
                # the plant composes its exact inertial frame with the URDF's inertial offset instead
                origin, R = plant.link_pose(link)
                assert np.allclose(origin, robot.data.oMf[robot.frame_id(link)].translation, atol=1e-12), link
                assert np.allclose(R, robot.data.oMf[robot.frame_id(link)].rotation, atol=1e-12), link
                assert np.allclose(p, k.position, atol=1e-12), link
                assert np.allclose(J, k.jacobian[:3], atol=1e-12), link
                assert np.allclose(v, k.jacobian[:3] @ qd, atol=1e-12), (link, v - k.jacobian[:3] @ qd)
    finally:
        plant.close()


def test_the_joint_axes_give_every_points_jacobian_as_pybullet_does(robot, rng):
    """revolute_point_jacobians on link_poses_and_joint_axes (one getLinkStates call for every
    point) equals plant.point_jacobian (calculateJacobian, one call per point) at points of every
    link, the fixed lwr_ee included, at random states; a link is moved by its own joint and those
    before it only."""
    from energy_safety_controller.plant import revolute_point_jacobians
    plant = LWRPlant(URDF, robot.joint_names, 1e-3, np.zeros(7))
    links = [f"lwr_link_{i}" for i in range(1, 8)] + ["lwr_ee"]
    try:
        support = plant.joint_support(links)
        assert np.array_equal(support, np.tril(np.ones((8, 7)))[[0, 1, 2, 3, 4, 5, 6, 6]])
        for _ in range(10):
            q, qd = rng.uniform(robot.position_lower, robot.position_upper), rng.normal(size=7)
            for j, x, v in zip(plant.joints, q, qd):
                pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
            origins, rotations, joint_origins, joint_axes = plant.link_poses_and_joint_axes(links)
            assert np.allclose(np.linalg.norm(joint_axes, axis=1), 1.0, rtol=0, atol=1e-12)
            local = rng.uniform(-0.1, 0.1, (len(links), 3))              # a point of each link, its frame
            points = origins + np.matvec(rotations, local)
            J = revolute_point_jacobians(joint_origins, joint_axes, support, points)
            for k, link in enumerate(links):
                assert np.allclose(J[k], plant.point_jacobian(link, q, local[k]), rtol=0, atol=1e-12), link
    finally:
        plant.close()


def random_segments(plant, n: int, seed: int):
    """n capsules s0 … on the plant, and random keypoint pairs (a, b) for them."""
    rng = np.random.default_rng(seed)
    names = [f"s{i}" for i in range(n)]
    for name in names:
        plant.add_segment(name, 0.05, 0.3)
    a = rng.normal(0, 0.5, (n, 3))
    return names, a, a + rng.normal(0, 0.3, (n, 3))


def test_segments_moved_in_one_pass_sit_on_their_keypoints(plant):
    """move_segments: each capsule's centre at the middle of a–b and its axis (z) along b − a,
    read back from PyBullet (1e-9); the pose of the axis-angle one segment at a time
    (pb.getQuaternionFromAxisAngle, in single precision: 1e-7); straight up, straight down, a = b, and a non-finite end
    refused with the segment's name."""
    names, a, b = random_segments(plant, 12, 11)
    b[0] = a[0]                                   # a = b: stays upright
    b[1] = a[1] + [0, 0, 0.2]                     # along +z
    b[2] = a[2] - [0, 0, 0.2]                     # along −z
    b[3] = a[3] + [1e-7, 0, -0.3]                 # nearly −z
    plant.move_segments(names, a, b)
    z = np.array([0.0, 0.0, 1.0])
    for i, n in enumerate(names):
        p, quat = pb.getBasePositionAndOrientation(plant.segments[n], physicsClientId=plant.client)
        np.testing.assert_allclose(p, 0.5 * (a[i] + b[i]), atol=1e-12)
        axis = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
        u = (b[i] - a[i]) / np.linalg.norm(b[i] - a[i]) if i else z
        np.testing.assert_allclose(axis, u, atol=1e-9)
        w = np.cross(z, u)
        s = np.linalg.norm(w)
        ref = pb.getQuaternionFromAxisAngle(list(w / s) if s >= 1e-12 else [1.0, 0.0, 0.0], float(np.arctan2(s, u @ z)))
        sign = 1.0 if np.dot(quat, ref) >= 0 else -1.0          # q and −q: the same rotation
        np.testing.assert_allclose(sign * np.array(quat), ref, atol=1e-7)   # PyBullet's axis-angle is single precision
    bad = b.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match=r"\['s5'\]: keypoints must be finite"):
        plant.move_segments(names, a, bad)


def test_contacts_per_body_and_link_are_pybullets_own_per_pair_queries(robot, plant):
    """The plant's contact figures after each step (per body; per body and link; an unseen body's
    force vectors) equal PyBullet's contact points queried pair by pair (arm, body) after the
    same step, to the bit: two spheres, an unseen sphere and a capsule pressed on the arm by
    seeded random torques, bodies in contact and not, several links touched at once."""
    rng = np.random.default_rng(21)
    robot.update(Q0, np.zeros(7))
    tip = robot.frame_kinematics(robot.frame_id("lwr_ee")).position
    elbow = robot.frame_kinematics(robot.frame_id("lwr_link_4")).position
    plant.add_obstacle("ball", 0.1, tip - [0.0, 0.0, 0.12])
    plant.add_obstacle("far", 0.1, tip + [2.0, 0.0, 0.0])
    plant.add_unseen("hand", 0.06, elbow + [0.0, 0.09, 0.0], 3000.0)
    plant.add_segment("forearm", 0.05, 0.3)
    plant.move_segments(["forearm"], (elbow + [0.1, -0.2, -0.1])[None], (tip + [0.0, -0.1, 0.0])[None])
    nl = len(plant.link_names)
    s = plant.state()
    touched = set()
    for k in range(400):
        robot.update(s.q, s.qd)
        s = plant.step(robot.nonlinear_effects(s.q, s.qd) + rng.normal(0.0, 15.0, 7))
        for name, body in plant.bodies().items():
            pts = pb.getContactPoints(plant.robot, body, physicsClientId=plant.client)
            per_link = np.zeros(nl)
            vec = np.zeros((nl, 3))
            for p in pts:
                per_link[p[3] + 1] += p[9]
                vec[p[3] + 1] += p[9] * np.asarray(p[7])
            assert np.array_equal(plant.link_contacts[name], per_link), (k, name)
            assert plant._contacts[name] == float(sum(p[9] for p in pts))
            if name == "hand":
                assert np.array_equal(plant.contact_vectors[name], vec)
            touched |= {(name, int(i)) for i in np.flatnonzero(per_link)}
    assert {n for n, _ in touched} == {"ball", "hand", "forearm"} and len(touched) >= 4, touched


def test_link_points_in_any_order_are_each_links_own(robot, rng):
    """link_points (one getLinkStates call, inertial frames kept per link list) gives each link's
    point as a call for that link alone does, in any order and with a repeated link."""
    plant = LWRPlant(URDF, robot.joint_names, 1e-3, np.zeros(7))
    try:
        links = [f"lwr_link_{i}" for i in range(1, 8)] + ["lwr_ee"]
        for _ in range(5):
            q = rng.uniform(robot.position_lower, robot.position_upper)
            qd = rng.uniform(-1, 1, 7) * robot.velocity_limit
            for j, x, v in zip(plant.joints, q, qd):
                pb.resetJointState(plant.robot, j, x, v, physicsClientId=plant.client)
            order = [links[i] for i in rng.permutation(len(links))] + [links[2]]
            offsets = rng.uniform(-0.1, 0.1, (len(order), 3))
            P, V, R = plant.link_points(order, offsets)
            for i, (link, off) in enumerate(zip(order, offsets)):
                (p,), (v,), (Ri,) = plant.link_points([link], off[None])
                assert np.array_equal(P[i], p) and np.array_equal(V[i], v) and np.array_equal(R[i], Ri), link
                robot.update(q, qd)
                k = robot.frame_kinematics(robot.frame_id(link), off)
                assert np.allclose(p, k.position, atol=1e-12) and np.allclose(v, k.jacobian[:3] @ qd, atol=1e-12)
    finally:
        plant.close()


@contextlib.contextmanager
def counted_resets():
    """The bodies PyBullet is asked to reset (resetBasePositionAndOrientation), in order."""
    resets, real_reset = [], pb.resetBasePositionAndOrientation

    def counting(body, *args, **kw):
        resets.append(body)
        return real_reset(body, *args, **kw)

    pb.resetBasePositionAndOrientation = counting
    try:
        yield resets
    finally:
        pb.resetBasePositionAndOrientation = real_reset


def test_a_segment_left_where_it_is_is_not_reset_and_moved_ones_follow(plant):
    """move_segments skips a capsule whose ends have not changed (a person standing still), and
    every other one still lands on its new keypoints, also when moved back to earlier ones."""
    names, a, b = random_segments(plant, 4, 12)
    with counted_resets() as resets:
        plant.move_segments(names, a, b)
        assert len(resets) == 4
        moved = b.copy()
        moved[1] += 0.1
        plant.move_segments(names, a, moved)             # only s1 changed
        assert resets[4:] == [plant.segments["s1"]]
        plant.move_segments(names, a, b)                 # s1 back where it was
        assert resets[5:] == [plant.segments["s1"]]
    for i, n in enumerate(names):
        p, _ = pb.getBasePositionAndOrientation(plant.segments[n], physicsClientId=plant.client)
        np.testing.assert_allclose(p, 0.5 * (a[i] + b[i]), atol=1e-12)


def test_a_sphere_put_where_it_is_is_not_reset_and_bad_positions_are_refused(plant):
    """move_obstacle asks PyBullet only when the sphere's place changed (a static obstacle, every
    step), lands it on every new place, back to an earlier one too, and refuses NaN, inf and
    anything but 3 values with one line that names the obstacle."""
    plant.add_obstacle("ball", 0.1, [0.5, 0.0, 0.5])
    with counted_resets() as resets:
        for p in ([0.5, 0.1, 0.5], [0.5, 0.1, 0.5], np.array([0.5, 0.1, 0.5]), [0.5, 0.2, 0.5], [0.5, 0.1, 0.5]):
            plant.move_obstacle("ball", p)
            np.testing.assert_array_equal(plant.obstacle_position("ball"), p)
        assert len(resets) == 3
        for bad in ([0.5, np.nan, 0.5], [np.inf, 0.0, 0.0], [0.5, 0.1], [[0.5, 0.1, 0.5]], 0.5):
            with pytest.raises(ValueError, match="obstacle 'ball': position must be 3 finite values"):
                plant.move_obstacle("ball", bad)
        assert len(resets) == 3
