"""Closest points (coal) against analytic distances; point Jacobian at the witness; m_eq at C."""
import math

import numpy as np
import pinocchio as pin
import pytest

from energy_safety_controller.collision import ObstaclePart, PairQueries, RobotGeometry, place_parts, rotation_z_to
from energy_safety_controller.configs import default_urdf
from energy_safety_controller.dynamics import RobotModel, equivalent_mass
from energy_safety_controller.safety import reduced_mass

TOL = 1e-6


@pytest.fixture(scope="module")
def arm():
    robot = RobotModel(default_urdf())
    return robot, RobotGeometry(robot.model, default_urdf())


def random_q(rng, robot):
    return rng.uniform(robot.position_lower, robot.position_upper)


def cylinder_point_distance(M: pin.SE3, radius, half_length, p):
    """Distance from point p to a solid cylinder (axis z of placement M, centred)."""
    local = M.actInv(p)
    rho, z = math.hypot(local[0], local[1]), abs(local[2])
    if z <= half_length:
        return max(rho - radius, 0.0) if rho > radius else 0.0
    if rho <= radius:
        return z - half_length
    return math.hypot(rho - radius, z - half_length)


def shape_point_distance(geo, k, p):
    shape, M = geo.shapes[k], geo.world[k]
    if type(shape).__name__ == "Sphere":
        return max(float(np.linalg.norm(p - M.translation)) - shape.radius, 0.0)
    return cylinder_point_distance(M, shape.radius, shape.halfLength, p)


def segment_shape_distance(geo, k, a, b):
    """min over the segment a–b of the (convex) point distance: golden-section search."""
    f = lambda s: shape_point_distance(geo, k, a + s * (b - a))  # noqa: E731
    lo, hi = 0.0, 1.0
    g = (math.sqrt(5) - 1) / 2
    for _ in range(200):
        x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(x1) < f(x2):
            hi = x2
        else:
            lo = x1
    return min(f(0.0), f(1.0), f(0.5 * (lo + hi)))


def place_robot(robot, geo, q):
    robot.update(q, np.zeros(robot.nv))
    geo.update(robot)


def test_geometry_excludes_the_fixed_base(arm):
    robot, geo = arm
    assert "lwr_base_link" not in geo.names
    assert geo.names[0] == "lwr_link_1" and geo.names[-1] == "lwr_ee"
    assert all(j > 0 for j in geo.joints)


@pytest.mark.parametrize("seed", range(4))
def test_sphere_distances_and_witnesses_match_the_analytic_ones(arm, seed):
    robot, geo = arm
    rng = np.random.default_rng(seed)
    for _ in range(25):
        place_robot(robot, geo, random_q(rng, robot))
        part = ObstaclePart("s", rng.uniform(0.02, 0.2), capsule=False)
        part.place(rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.2]))
        for k in range(len(geo)):
            w = geo.closest(k, part)
            exact = shape_point_distance(geo, k, part.a) - part.radius_m
            if shape_point_distance(geo, k, part.a) <= 1e-9:
                continue    # centre inside the link: penetration depth is not this formula
            assert w.distance_m == pytest.approx(exact, abs=TOL)
            assert shape_point_distance(geo, k, w.on_link) <= TOL          # C on the link
            assert np.linalg.norm(w.on_part - part.a) == pytest.approx(part.radius_m, abs=TOL)
            assert np.linalg.norm(w.normal) == pytest.approx(1.0, abs=1e-12)
            if w.distance_m > 1e-3:
                np.testing.assert_allclose(w.on_part - w.on_link, w.distance_m * w.normal, atol=TOL)


@pytest.mark.parametrize("seed", range(4))
def test_capsule_distances_match_the_segment_search(arm, seed):
    robot, geo = arm
    rng = np.random.default_rng(100 + seed)
    checked = 0
    for _ in range(20):
        place_robot(robot, geo, random_q(rng, robot))
        a = rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.2])
        b = a + rng.normal(size=3) * 0.2
        part = ObstaclePart("c", rng.uniform(0.02, 0.12), capsule=True)
        part.place(a, b)
        for k in range(len(geo)):
            exact = segment_shape_distance(geo, k, a, b)
            if exact <= 1e-6:
                continue
            w = geo.closest(k, part)
            assert w.distance_m == pytest.approx(exact - part.radius_m, abs=TOL)
            # the part's witness is on its surface, radius away from its axis point at s
            axis = a + w.part_parameter * (b - a)
            assert np.linalg.norm(w.on_part - axis) == pytest.approx(part.radius_m, abs=TOL)
            if w.distance_m > 1e-3:
                np.testing.assert_allclose(w.on_part - w.on_link, w.distance_m * w.normal, atol=TOL)
            checked += 1
    assert checked > 50


def test_penetration_gives_a_negative_distance(arm):
    robot, geo = arm
    place_robot(robot, geo, np.zeros(7))
    k = geo.names.index("lwr_link_2")
    part = ObstaclePart("s", 0.1, capsule=False)
    centre = geo.world[k].translation + np.array([0.1, 0.0, 0.0])   # 0.06 m link radius
    part.place(centre)
    w = geo.closest(k, part)
    assert w.distance_m == pytest.approx(0.1 - 0.06 - 0.1, abs=TOL)
    np.testing.assert_allclose(w.normal, [1.0, 0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_point_jacobian_at_the_witness_matches_finite_differences(arm, seed):
    """J_C and the energy row's g = J_Cᵀn against central differences of C fixed in its link."""
    robot, geo = arm
    rng = np.random.default_rng(200 + seed)
    for _ in range(10):
        q = random_q(rng, robot)
        place_robot(robot, geo, q)
        k = int(rng.integers(len(geo)))
        part = ObstaclePart("s", 0.05, capsule=False)
        part.place(geo.world[k].translation + rng.normal(size=3) * 0.3)
        w = geo.closest(k, part)
        C = w.on_link
        J = geo.point_jacobian(robot, k, C)
        g = geo.normal_jacobians(robot, [k], C[None], w.normal[None])[0]   # the rows' J_Cᵀ n
        j = geo.joints[k]
        local = robot.data.oMi[j].actInv(C)          # C, fixed in its link
        h = 1e-7
        fd = np.zeros((3, robot.nv))
        for i in range(robot.nv):
            dq = np.zeros(robot.nv)
            dq[i] = h
            pts = []
            for sgn in (1, -1):
                robot.update(q + sgn * dq, np.zeros(robot.nv))
                pts.append(robot.data.oMi[j].act(local))
            fd[:, i] = (pts[0] - pts[1]) / (2 * h)
        np.testing.assert_allclose(J, fd, atol=1e-7)
        np.testing.assert_allclose(g, w.normal @ fd, atol=1e-7)


@pytest.mark.parametrize("seed", range(3))
def test_equivalent_mass_is_the_least_energy_to_move_C_along_n(arm, seed):
    """½ m_eq = min ½ q̇ᵀMq̇ over q̇ with nᵀJ_C q̇ = 1: solved here on the null space of nᵀJ_C,
    without M⁻¹ — and no random feasible q̇ does better."""
    robot, geo = arm
    rng = np.random.default_rng(300 + seed)
    for _ in range(10):
        q = random_q(rng, robot)
        place_robot(robot, geo, q)
        M = robot.mass_matrix(q)
        k = int(rng.integers(len(geo)))
        part = ObstaclePart("s", 0.05, capsule=False)
        part.place(geo.world[k].translation + rng.normal(size=3) * 0.3)
        w = geo.closest(k, part)
        J = geo.point_jacobian(robot, k, w.on_link)
        row = w.normal @ J
        if np.linalg.norm(row) < 1e-3:
            continue
        qd_p = row / float(row @ row)                    # one q̇ with rowᵀq̇ = 1
        N = np.linalg.svd(row[None, :])[2][1:].T         # null space of the row
        z = np.linalg.lstsq(N.T @ M @ N, -N.T @ M @ qd_p, rcond=None)[0]
        qd = qd_p + N @ z
        least = 0.5 * float(qd @ M @ qd)
        m_eq = equivalent_mass(M, J, w.normal)
        assert least == pytest.approx(0.5 * m_eq, rel=1e-9)
        for _ in range(20):
            other = qd + N @ rng.normal(size=N.shape[1]) * 0.1
            assert 0.5 * float(other @ M @ other) >= least - 1e-12


def test_reduced_mass_is_the_two_body_mass():
    assert reduced_mass(3.0, math.inf) == 3.0
    assert reduced_mass(3.0, 6.0) == pytest.approx(2.0)
    for m_eq, m_h in [(0.5, 40.0), (1e12, 0.6), (4.0, 4.0)]:
        mu = reduced_mass(m_eq, m_h)
        assert mu <= min(m_eq, m_h) and mu == pytest.approx(m_eq * m_h / (m_eq + m_h))


@pytest.mark.parametrize("seed", range(3))
def test_one_pass_over_all_pairs_equals_one_query_at_a_time(arm, seed):
    """PairQueries (pin.computeDistances over every object × live part) gives each pair the
    distance, witnesses and normal of its own closest query, to the bit: with the parts' half
    lengths changing between passes, some parts not live (not computed), and the live set
    changing. (Pinocchio's requests warm-start GJK by default; that moved witnesses by 8e-5 m.)"""
    robot, geo = arm
    rng = np.random.default_rng(400 + seed)
    shapes = [ObstaclePart(f"p{j}", rng.uniform(0.02, 0.15), capsule=j % 3 != 0) for j in range(6)]
    queries = PairQueries(geo, shapes)
    for trial in range(12):
        place_robot(robot, geo, random_q(rng, robot))
        live = np.flatnonzero(rng.random(6) < 0.7) if trial % 3 else np.arange(6)
        a = rng.uniform([-1.0, -1.0, -0.3], [1.0, 1.0, 1.3], size=(len(live), 3))
        b = np.array([a_j + rng.normal(size=3) * 0.3 if shapes[j].capsule else a_j for j, a_j in zip(live, a)])
        D = queries.distances(robot.data, live, a, b)
        assert D.shape == (len(geo), len(live))
        ks, slots = np.divmod(np.arange(D.size), len(live))
        C, on_part, N = queries.witnesses(ks.tolist(), live[slots].tolist(), D.ravel())
        for i, (k, s) in enumerate(zip(ks, slots)):
            alone = ObstaclePart("x", shapes[live[s]].radius_m, capsule=shapes[live[s]].capsule)
            alone.place(a[s], b[s] if alone.capsule else None)
            w = geo.closest(int(k), alone)
            assert D[k, s] == w.distance_m
            assert np.array_equal(C[i], w.on_link) and np.array_equal(N[i], w.normal)
            np.testing.assert_allclose(on_part[i], w.on_part, atol=1e-15)


def test_rotations_to_an_axis_are_proper_and_carry_it(arm):
    """rotation_z_to, one axis or a batch: orthonormal, det +1, third column the axis (also
    near straight down, where Frisvad's original formula lost orthogonality by up to 4e-4)."""
    rng = np.random.default_rng(7)
    u = rng.normal(size=(500, 3))
    u[:3] = [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [1e-5, 0.0, -1.0]]
    u /= np.linalg.norm(u, axis=1)[:, None]
    R = rotation_z_to(u)
    assert np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() < 1e-8
    assert np.allclose(np.linalg.det(R), 1.0) and np.array_equal(R[:, :, 2], u)
    assert all(np.array_equal(rotation_z_to(v), Rv) for v, Rv in zip(u[:20], R[:20]))


def test_placing_parts_in_a_batch_equals_placing_each(arm):
    """place_parts over several parts gives each the pose and half length that placing it alone
    does (distances equal to the bit), and a zero-length capsule is a sphere."""
    robot, geo = arm
    rng = np.random.default_rng(8)
    place_robot(robot, geo, random_q(rng, robot))
    a = rng.uniform(-0.6, 0.6, size=(6, 3))
    b = a + rng.normal(size=(6, 3)) * 0.2
    b[2] = a[2]
    batch = [ObstaclePart(f"c{i}", 0.05, capsule=i != 4) for i in range(6)]
    place_parts(batch, a, np.where(np.arange(6)[:, None] == 4, a, b))
    for i, part in enumerate(batch):
        alone = ObstaclePart("x", 0.05, capsule=part.capsule)
        alone.place(a[i], b[i] if part.capsule else None)
        for k in range(len(geo)):
            assert geo.closest(k, part).distance_m == geo.closest(k, alone).distance_m
    sphere = ObstaclePart("s", 0.05, capsule=False)
    sphere.place(a[2])
    for k in range(len(geo)):
        assert geo.closest(k, batch[2]).distance_m == pytest.approx(geo.closest(k, sphere).distance_m, abs=TOL)


@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_pair_pass_equals_near_pairs(seed):
    """CompiledRobotModel.arm_pairs (coal's C++ in one call, src/arm_model.cpp) gives the pairs of
    PairQueries.near_pairs, its reference: the same pairs within d_max − δp in the same order,
    distance, witnesses, normal and g = J_Cᵀ n; with spheres and capsules, zero-length capsules,
    penetration, parts not live and the live set changing between passes. A 0.1 % error in g, or
    a pair let through past d_max, fails it."""
    from energy_safety_controller.collision import compiled_numbers
    from energy_safety_controller.dynamics import CompiledRobotModel
    robot, compiled = RobotModel(default_urdf()), CompiledRobotModel(default_urdf())
    geo = RobotGeometry(robot.model, default_urdf())
    rng = np.random.default_rng(900 + seed)
    shapes = [ObstaclePart(f"p{j}", rng.uniform(0.02, 0.15), capsule=j % 3 != 0) for j in range(7)]
    queries = PairQueries(geo, shapes)
    compiled.register_collision(compiled_numbers(geo, shapes))
    seen = 0
    for trial in range(15):
        q = random_q(rng, robot)
        robot.predicted_terms(q)
        compiled.predicted_terms(q)
        live = np.flatnonzero(rng.random(7) < 0.7) if trial % 3 else np.arange(7)
        a = rng.uniform([-0.7, -0.7, -0.1], [0.7, 0.7, 1.2], size=(len(live), 3))
        b = np.array([a_j + rng.normal(size=3) * 0.3 if shapes[j].capsule and trial % 4 else a_j
                      for j, a_j in zip(live, a)])
        dps = rng.uniform(0.0, 0.05, len(live))
        d_max = rng.uniform(0.2, 0.6)
        want = queries.near_pairs(robot, live, a, b, dps, d_max)
        got = compiled.arm_pairs(live.tolist(), a, b, dps, d_max)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        for g, w in zip(got[2:], want[2:]):
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)
        assert np.all(got[2] - dps[got[1]] <= d_max)
        seen += len(got[0])
    assert seen > 50
    # penetration: a part through a link's centre
    robot.predicted_terms(np.zeros(7))
    compiled.predicted_terms(np.zeros(7))
    geo.update(robot)
    live = np.arange(7)
    a = np.repeat(geo.centres[3][None], 7, axis=0)
    b = a + [0.0, 0.0, 0.05]
    dps = np.zeros(7)
    want = queries.near_pairs(robot, live, a, b, dps, 0.6)
    got = compiled.arm_pairs(live.tolist(), a, b, dps, 0.6)
    assert np.min(got[2]) < 0
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)
    # culling by bounding spheres is tight at a cylinder's rim: a sphere out along the rim's
    # diagonal, 1e-10 m inside d_max − δp, is a pair; 1e-6 m outside, it is not
    k = 3
    shape, M = geo.shapes[k], geo.world[k]
    corner = np.array([shape.radius, 0.0, shape.halfLength])
    out = M.rotation @ (corner / np.linalg.norm(corner))
    rim = M.act(corner)
    for inside, delta in ((True, -1e-10), (False, 1e-6)):
        sphere = [ObstaclePart("probe", 0.05, capsule=False)]
        q_one = PairQueries(geo, sphere)
        compiled.register_collision(compiled_numbers(geo, sphere))
        c = rim + (0.4 + 0.02 + delta + 0.05) * out      # d − δp = 0.4 + delta
        args = ([0], c[None], c[None], np.array([0.02]), 0.4)
        ref, one = q_one.near_pairs(robot, np.array([0]), *args[1:]), compiled.arm_pairs(*args)
        assert (k in one[0].tolist()) is inside and np.array_equal(one[0], ref[0])
    compiled.register_collision(compiled_numbers(geo, shapes))
    # the check can fail: a pair too many past d_max, or g off by 0.1 %
    assert not np.allclose(got[6] * 1.001, want[6], rtol=0, atol=1e-12)
    assert len(compiled.arm_pairs(live.tolist(), a, b, dps, float(np.max(got[2])) - 1e-9)[0]) < len(want[0])


def test_a_shapes_bounding_ball_never_exceeds_coals_distance(arm):
    """bounding_radii and segment_point_distances give a lower bound of every (object, part)
    distance: ‖C_k − segment‖ − r_k − ρ ≤ coal's distance, at random states, for spheres and
    capsules near and far (the plant-side judge skips a part only on this bound). A ball 1 mm too
    small shows as a bound above coal's distance."""
    from energy_safety_controller.collision import bounding_radii, segment_point_distances
    robot, geom = arm
    rng = np.random.default_rng(5)
    balls = bounding_radii(geom.shapes)
    assert np.all(np.isfinite(balls)) and np.all(balls > 0)
    tightest, shrunk_above = np.inf, False
    for _ in range(40):
        robot.update(random_q(rng, robot), np.zeros(robot.nv))
        geom.update(robot)
        centres = geom.centres.copy()
        capsule = bool(rng.integers(2))
        part = ObstaclePart("p", float(rng.uniform(0.02, 0.15)), capsule)
        a = centres[rng.integers(len(centres))] + rng.normal(0, 0.3, 3)
        b = a + rng.normal(0, 0.3, 3) if capsule else a
        part.place(a, b if capsule else None)
        lower = segment_point_distances(a[None], b[None], centres)[:, 0] - balls - part.radius_m
        for k in range(len(geom)):
            d = geom.closest(k, part).distance_m
            assert lower[k] <= d + 1e-9, (geom.names[k], lower[k], d)
            tightest = min(tightest, d - lower[k])
            shrunk_above |= lower[k] + 1e-3 > d + 1e-9
    assert shrunk_above and tightest < 0.05, tightest   # the bound is tight enough to matter


def test_segment_point_distances_against_a_dense_search():
    from energy_safety_controller.collision import segment_point_distances
    rng = np.random.default_rng(6)
    a, b, c = rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), rng.normal(size=(4, 3))
    b[0] = a[0]                                    # a point
    s = np.linspace(0.0, 1.0, 20001)
    dense = np.array([[np.min(np.linalg.norm(a[j] + s[:, None] * (b[j] - a[j]) - ck, axis=1)) for j in range(5)]
                      for ck in c])
    np.testing.assert_allclose(segment_point_distances(a, b, c), dense, atol=1e-7)
