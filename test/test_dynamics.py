"""Pinocchio model against the PyBullet plant, and physical identities of the equivalent mass."""
import numpy as np
import pytest

from energy_safety_controller.dynamics import equivalent_mass
from energy_safety_controller.plant import LWRPlant

from conftest import URDF


@pytest.fixture(scope="module")
def plant(robot):
    p = LWRPlant(URDF, robot.joint_names, 1e-3, np.zeros(7))
    yield p
    p.close()


def random_state(robot, rng):
    q = rng.uniform(robot.position_lower, robot.position_upper)
    qd = rng.uniform(-1, 1, 7) * robot.velocity_limit
    return q, qd


def test_mass_matrix_and_bias_match_pybullet(robot, plant, rng):
    for _ in range(50):
        q, qd = random_state(robot, rng)
        qdd = rng.normal(size=7)
        M = robot.mass_matrix(q)
        assert np.allclose(M, plant.mass_matrix(q), atol=1e-9)
        tau_pb = plant.inverse_dynamics(q, qd, qdd)
        assert np.allclose(M @ qdd + robot.nonlinear_effects(q, qd), tau_pb, atol=1e-8)


def test_mass_matrix_is_symmetric_positive_definite(robot, rng):
    for _ in range(50):
        q, _ = random_state(robot, rng)
        M = robot.mass_matrix(q)
        assert np.allclose(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0


def test_jacobian_and_bias_acceleration_by_finite_differences(robot, rng):
    fid = robot.frame_id("lwr_ee")
    offset = np.array([0.02, -0.01, 0.03])
    h = 1e-6
    for _ in range(20):
        q, qd = random_state(robot, rng)
        robot.update(q, qd)
        k0 = robot.frame_kinematics(fid, offset)
        robot.update(q + h * qd, qd)
        k1 = robot.frame_kinematics(fid, offset)
        assert np.allclose((k1.position - k0.position) / h, k0.jacobian[:3] @ qd, atol=1e-4)
        assert np.allclose((k1.jacobian @ qd - k0.jacobian @ qd) / h, k0.bias_acceleration, atol=1e-3)


def test_control_point_matches_pybullet_link_state(robot, plant, rng):
    import pybullet as pb
    fid = robot.frame_id("lwr_ee")
    for _ in range(10):
        q, qd = random_state(robot, rng)
        for j, qj, vj in zip(plant.joints, q, qd):
            pb.resetJointState(plant.robot, j, qj, vj, physicsClientId=plant.client)
        robot.update(q, qd)
        k = robot.frame_kinematics(fid)
        p, v, R = plant.link_point("lwr_ee")
        assert np.allclose(k.position, p, atol=1e-9)
        assert np.allclose(k.jacobian[:3] @ qd, v, atol=1e-8)
        assert np.allclose(k.rotation, R, atol=1e-9)


def test_equivalent_mass_is_the_least_kinetic_energy_for_a_point_speed(robot, rng):
    """½ m_eq v² = min ½ q̇ᵀMq̇ subject to nᵀJq̇ = v (Khatib's effective mass, eq. 2)."""
    fid = robot.frame_id("lwr_ee")
    for _ in range(30):
        q, _ = random_state(robot, rng)
        robot.update(q, np.zeros(7))
        J = robot.frame_kinematics(fid).jacobian[:3]
        M = robot.mass_matrix(q)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        m_eq = equivalent_mass(M, J, n)
        a = n @ J
        qd_min = np.linalg.solve(M, a) / (a @ np.linalg.solve(M, a))  # v = 1 m/s, least energy
        assert np.isclose(a @ qd_min, 1.0)
        assert np.isclose(0.5 * qd_min @ M @ qd_min, 0.5 * m_eq, rtol=1e-9)
        for _ in range(5):  # any other q̇ with the same point speed has more energy
            z = rng.normal(size=7)
            z -= a * (a @ z) / (a @ a)
            other = qd_min + 0.1 * z
            assert 0.5 * other @ M @ other >= 0.5 * m_eq - 1e-12


def test_equivalent_mass_of_a_single_body_is_its_mass():
    M = np.diag([3.0, 3.0, 3.0])
    assert np.isclose(equivalent_mass(M, np.eye(3), np.array([0.0, 0.0, 1.0])), 3.0)


def test_urdf_limits_and_mass_are_the_datasheet_values(robot):
    deg = np.pi / 180
    assert np.allclose(robot.position_upper, np.array([170, 120, 170, 120, 170, 120, 170]) * deg)
    assert np.allclose(robot.velocity_limit, np.array([110, 110, 128, 128, 204, 184, 184]) * deg)
    assert np.allclose(robot.torque_limit, [176, 176, 100, 100, 100, 38, 38])
    total = sum(i.mass for i in robot.model.inertias)
    assert 12.0 < total < 18.0


@pytest.fixture(scope="module")
def compiled():
    from energy_safety_controller.dynamics import CompiledRobotModel
    return CompiledRobotModel(URDF)


def test_the_compiled_model_stage_equals_pinocchios_python_bindings_at_random_states(robot, compiled, rng):
    """src/arm_model.cpp against the reference: M, b, and every frame's placement, Jacobian, J̇q̇
    and point Jacobian (at offsets too), at the state (q, q̇) and at a predicted q̂."""
    worst = 0.0
    for _ in range(30):
        q, qd = random_state(robot, rng)
        for a, b in zip(robot.state_terms(q, qd), compiled.state_terms(q, qd)):
            worst = max(worst, float(np.max(np.abs(a - b))))
        for f in range(robot.model.nframes):
            off = rng.normal(size=3) * 0.1 if f % 2 else None
            A, B = robot.frame_kinematics(f, off), compiled.frame_kinematics(f, off)
            for x, y in zip((A.position, A.rotation, A.jacobian, A.bias_acceleration),
                            (B.position, B.rotation, B.jacobian, B.bias_acceleration)):
                worst = max(worst, float(np.max(np.abs(x - y))))
        q_hat = q + 1e-3 * qd
        worst = max(worst, float(np.max(np.abs(robot.predicted_terms(q_hat) - compiled.predicted_terms(q_hat)))))
        for f in range(robot.model.nframes):
            off = rng.normal(size=3) * 0.1
            for x, y in zip(robot.point_jacobian(f, off), compiled.point_jacobian(f, off)):
                worst = max(worst, float(np.max(np.abs(x - y))))
            worst = max(worst, float(np.max(np.abs(robot.frame_position(f) - compiled.frame_position(f)))))
        worst = max(worst, float(np.max(np.abs(robot.mass_matrix(q) - compiled.mass_matrix(q)))),
                    float(np.max(np.abs(robot.nonlinear_effects(q, qd) - compiled.nonlinear_effects(q, qd)))))
    assert worst <= 1e-12


def test_the_compiled_model_refuses_bad_sizes_frames_joints_and_stale_reads(compiled):
    from energy_safety_controller._arm_model import ArmModel
    from energy_safety_controller.dynamics import model_numbers
    with pytest.raises(ValueError, match="q needs one entry per joint"):
        compiled.mass_matrix(np.zeros(6))
    with pytest.raises(ValueError, match="qd needs one entry per joint"):
        compiled.state_terms(np.zeros(7), np.zeros(8))
    with pytest.raises(ValueError, match="frame index out of range"):
        compiled.point_jacobian(compiled.model.nframes)
    numbers = model_numbers(compiled.model)
    numbers["types"] = ["JointModelPZ"] + numbers["types"][1:]
    with pytest.raises(ValueError, match="JointModelPZ is not supported.*solver.kernels: python"):
        ArmModel(**numbers)
    with pytest.raises(RuntimeError, match="keeps no Pinocchio Python data"):
        compiled.data   # noqa: B018 - the read is the test


def test_a_runs_cartesian_energies_at_once_equal_each_states_own_to_the_bit(robot, rng):
    """½vᵀΛv of T states × K points in one worst_direction_energy call (the harness, after a run)
    equals cartesian_energy state by state, and is the largest ½ m_eq(n)(nᵀv)² over directions."""
    from energy_safety_controller.dynamics import cartesian_energy, cartesian_mobility, worst_direction_energy
    frames = ["lwr_ee", "lwr_link_4", "lwr_link_6"]
    mob, vel, each = [], [], []
    for _ in range(20):
        q, qd = random_state(robot, rng)
        M = robot.predicted_terms(q)
        J = np.array([robot.point_jacobian(robot.frame_id(f))[1] for f in frames])
        mob.append(cartesian_mobility(M, J))
        vel.append(J @ qd)
        each.append(cartesian_energy(M, J, qd))
        for k in range(len(frames)):     # no direction carries more than ½vᵀΛv
            for u in rng.normal(size=(50, 3)):
                u /= np.linalg.norm(u)
                assert 0.5 * equivalent_mass(M, J[k], u) * float(u @ vel[-1][k]) ** 2 <= each[-1][k] * (1 + 1e-9)
    assert np.array_equal(worst_direction_energy(np.array(mob), np.array(vel)), np.array(each))
