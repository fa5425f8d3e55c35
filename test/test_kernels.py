"""The compiled kernels (src/tick_kernels.cpp) against their Python references in qp.py: the same
numbers on random ticks and on the edge cases (beyond the limits, NaN, l > u, a singular cost, a
mass matrix that is not positive definite), and the same closed-loop trajectory in the plant."""
import dataclasses
import io
import sys
from contextlib import redirect_stdout

import numpy as np
import pytest

from energy_safety_controller import qp as Q
from energy_safety_controller.qp import StackedRows, TorqueQP, load_kernels
from conftest import URDF
from test_qp import DT, random_problems

PY, CC = load_kernels("python"), load_kernels("compiled")


def _close(a, b, rtol=1e-10):
    """Equal to round-off: relative to the larger of the two arrays' scales (infinities equal)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.array_equal(np.isinf(a), np.isinf(b))
    fin = np.isfinite(a)
    assert np.array_equal(a[~fin & ~np.isnan(a)], b[~fin & ~np.isnan(b)])
    scale = max(1.0, float(np.abs(a[fin]).max(initial=0.0)))
    np.testing.assert_allclose(a[fin], b[fin], rtol=0.0, atol=rtol * scale)


def _assembled(kernels, pb, w, indicator):
    qp = TorqueQP(len(pb.b), len(pb.energy_rows), DT, indicator, kernels=kernels.name)
    f = qp.formulation
    rows = StackedRows.of(pb.energy_rows, f.n)
    use = rows.active & (rows.linear | (indicator == "signed"))
    _, u_E = f._energy_bounds(rows, use, None)
    code = kernels.assemble(f, pb, w, rows, u_E)
    return code, f


@pytest.mark.parametrize("indicator", ["signed", "unsigned"])
def test_assembly_verification_and_data_check_equal_the_reference_on_random_ticks(robot, rng, indicator):
    for pb, w, _ in random_problems(robot, rng, 150, indicator):
        if rng.random() < 0.5:     # the optional terms: a posture task, a takeover's continuity
            pb.posture_acceleration = rng.normal(0, 2.0, 7)
            pb.continuity_weight, pb.torque_previous = float(rng.uniform(1e-6, 1.0)), rng.normal(0, 20.0, 7)
        rows = StackedRows.of(pb.energy_rows, 7)
        assert PY.data_valid(pb, rows) and CC.data_valid(pb, rows)
        (cp, fp), (cc, fc) = _assembled(PY, pb, w, indicator), _assembled(CC, pb, w, indicator)
        assert cp == cc == Q.ASSEMBLED
        for name in ("_T", "_c", "_l", "_u", "_Ad"):
            _close(getattr(fp, name), getattr(fc, name))
        _close(fp._A[:, :7], fc._A[:, :7])
        tau = rng.uniform(-1, 1, 7) * pb.torque_limit * 1.2
        for got, ref in zip(CC.verify(pb, tau, DT, indicator == "signed", rows),
                            PY.verify(pb, tau, DT, indicator == "signed", rows)):
            _close(got, ref)


def test_whole_solves_agree_to_the_solvers_round_off(robot, rng):
    """A TorqueQP with each kernel set on the same ticks: the same outcome and τ (DAQP, exact)."""
    problems = random_problems(robot, rng, 200, "signed")
    m = len(problems[0][0].energy_rows)
    qps = {k.name: TorqueQP(7, m, DT, backend="daqp", kernels=k.name) for k in (PY, CC)}
    for pb, w, _ in problems:
        rp, rc = qps["python"].solve(pb, w), qps["compiled"].solve(pb, w)
        assert rp.outcome is rc.outcome
        assert np.max(np.abs(rp.tau - rc.tau)) <= 1e-7


def _daqp_pass(kernels, pb, w, rows):
    f = TorqueQP(7, len(rows), DT, backend="daqp", kernels=kernels.name).formulation
    return kernels.daqp_signed(f, pb, w, rows), f


def _same_daqp_pass(pb, w, rows):
    """Both passes on one QP, held equal: iterations, passes, status; τ, excesses and torque
    projection (1e-9) where solved. Returns them, (result, formulation) each."""
    (rp, fp), (rc, fc) = _daqp_pass(PY, pb, w, rows), _daqp_pass(CC, pb, w, rows)
    assert rp[1:4] == rc[1:4]                       # iterations, passes, status
    assert (rp[0] is None) == (rc[0] is None) and (rp[4] is None) == (rc[4] is None)
    if rp[0] is not None:
        _close(rp[0], rc[0], 1e-9)
        for got, ref in zip(rc[4], rp[4]):
            _close(got, ref, 1e-9)
        assert abs(fp.torque_projection - fc.torque_projection) <= 1e-9
    return (rp, fp), (rc, fc)


def test_the_signed_daqp_pass_equals_the_reference(robot, rng):
    """Bounds, assembly, DAQP, τ and its verification in one compiled call: the same status,
    iterations, τ, torque projection and excesses as the Python pass (qp.daqp_signed)."""
    seen = set()
    for pb, w, _ in random_problems(robot, rng, 150, "signed"):
        if rng.random() < 0.5:
            pb.posture_acceleration = rng.normal(0, 2.0, 7)
            pb.continuity_weight, pb.torque_previous = float(rng.uniform(1e-6, 1.0)), rng.normal(0, 20.0, 7)
        rows = StackedRows.of(pb.energy_rows, 7)
        if rng.random() < 0.3:     # rows no torque can meet: DAQP's infeasible exit, in both
            rows = rows.replace(E=np.where(rows.active, -50.0, rows.E))
        (rp, fp), (rc, fc) = _same_daqp_pass(pb, w, rows)
        seen.add(rp[3].split(" (")[0])
        for name in ("_c", "_l", "_u"):
            _close(getattr(fp, name), getattr(fc, name))
    assert {"solved", "DAQP: exit flag -1"} <= seen    # both branches were exercised


def test_the_signed_daqp_pass_without_energy_rows_equals_the_reference(robot, rng):
    """No obstacle (free_motion): zero energy rows, only the torque bounds; the compiled pass
    must size its bounds and its verification to m = 0 as the reference does."""
    for pb, w, _ in random_problems(robot, rng, 30, "signed"):
        rows = StackedRows.of(pb.energy_rows, 7)
        none = StackedRows.from_arrays(rows.G[:0], rows.a[:0], rows.mass[:0], rows.E[:0], rows.linear[:0])
        pb.energy_rows = []
        (rp, _), (rc, _) = _same_daqp_pass(pb, w, none)
        assert rp[3].startswith("solved")
        assert len(rc[4][2]) == len(rp[4][2]) == 0     # no energy row, no energy excess


def test_the_signed_daqp_pass_refuses_as_the_reference(robot, rng):
    pb, w, _ = random_problems(robot, rng, 1, "signed")[0]
    rows = StackedRows.of(pb.energy_rows, 7)
    indefinite = dataclasses.replace(w, epsilon=0.0, damping_weight=-1e-3)
    assert _daqp_pass(PY, pb, indefinite, rows)[0] == _daqp_pass(CC, pb, indefinite, rows)[0] \
        == (None, 0, 0, "cost not positive definite", None)
    crossed = dataclasses.replace(pb, joint_lower=pb.joint_upper + 1.0)     # l > u
    assert _daqp_pass(PY, crossed, w, rows)[0] == _daqp_pass(CC, crossed, w, rows)[0] \
        == (None, 0, 1, "invalid QP data (non-finite or l > u)", None)
    f = TorqueQP(7, len(rows), DT, backend="daqp", kernels="compiled").formulation
    with pytest.raises(ValueError, match="mismatched"):
        CC.daqp_signed(f, pb, w, StackedRows.from_arrays(rows.G, rows.a, rows.mass[:0], rows.E, rows.linear))


def test_joint_bounds_equal_the_reference_beyond_the_limits_and_with_nan(robot, rng):
    for _ in range(300):
        q = rng.uniform(robot.position_lower - 0.3, robot.position_upper + 0.3)
        qd = rng.uniform(-3, 3, 7) * robot.velocity_limit
        if rng.random() < 0.1:
            q[rng.integers(7)] = np.nan
        a = rng.uniform(1.0, 20.0, 7)
        args = (q, qd, DT, robot.position_lower, robot.position_upper, robot.velocity_limit, a)
        for got, ref in zip(CC.joint_acceleration_bounds(*args), PY.joint_acceleration_bounds(*args)):
            _close(got, ref)
    lo_p, up_p = PY.joint_acceleration_bounds(q, qd, DT, robot.position_lower, robot.position_upper,
                                              robot.velocity_limit, 10.0)   # a scalar braking acceleration
    lo_c, up_c = CC.joint_acceleration_bounds(q, qd, DT, robot.position_lower, robot.position_upper,
                                              robot.velocity_limit, 10.0)
    _close(lo_p, lo_c)
    _close(up_p, up_c)


@pytest.mark.parametrize("fault", ["nan_G", "nan_E", "l_gt_u", "nan_bound", "zero_mass", "inf_M"])
def test_invalid_data_is_refused_by_both(robot, rng, fault):
    pb, w, _ = random_problems(robot, rng, 1, "signed")[0]
    rows = StackedRows.of(pb.energy_rows, 7)
    if fault == "nan_G":
        rows.G[0, 2] = np.nan
    elif fault == "nan_E":
        rows.E[0] = np.nan
    elif fault == "l_gt_u":
        pb.joint_lower[3] = pb.joint_upper[3] + 1.0
    elif fault == "nan_bound":
        pb.joint_upper[1] = np.nan
    elif fault == "zero_mass":
        rows.mass[0] = 0.0
    else:
        pb.M[2, 2] = np.inf
    assert not PY.data_valid(pb, rows) and not CC.data_valid(pb, rows)
    assert Q.invalid_data(pb, rows, CC.data_valid) == Q.invalid_data(pb, rows, PY.data_valid) is not None


def test_an_indefinite_cost_and_a_bad_mass_matrix_are_refused_by_both(robot, rng):
    pb, w, _ = random_problems(robot, rng, 1, "signed")[0]
    # JᵀQtJ (rank 6) − 1e-3 I: an eigenvalue of −1e-3, beyond round-off (an exactly singular
    # cost is decided by round-off, in LAPACK as in Eigen)
    indefinite = dataclasses.replace(w, epsilon=0.0, damping_weight=-1e-3)
    assert _assembled(PY, pb, indefinite, "signed")[0] == _assembled(CC, pb, indefinite, "signed")[0] \
        == Q.NOT_POSITIVE_DEFINITE
    rows = StackedRows.of(pb.energy_rows, 7)
    bad = dataclasses.replace(pb, M=-pb.M)
    for k in (PY, CC):
        with pytest.raises(np.linalg.LinAlgError):
            k.verify(bad, pb.b, DT, True, rows)


def test_mismatched_sizes_are_a_value_error_not_a_read_out_of_bounds(robot, rng):
    pb, w, _ = random_problems(robot, rng, 1, "signed")[0]
    rows = StackedRows.of(pb.energy_rows, 7)
    with pytest.raises(ValueError, match="mismatched"):
        CC.verify(dataclasses.replace(pb, joint_lower=pb.joint_lower[:5]), pb.b, DT, True, rows)
    with pytest.raises(ValueError, match="one entry per joint"):
        CC.joint_acceleration_bounds(np.zeros(7), np.zeros(6), DT, robot.position_lower, robot.position_upper,
                                     robot.velocity_limit, np.full(7, 10.0))
    f = TorqueQP(7, len(rows), DT, kernels="compiled").formulation
    with pytest.raises(ValueError, match="posture"):
        CC.assemble(f, dataclasses.replace(pb, posture_acceleration=np.zeros(3)), w, rows, rows.upper(DT))


def test_unknown_or_unbuilt_kernels_are_refused_in_one_line(monkeypatch):
    with pytest.raises(ValueError, match="one of"):
        load_kernels("fortran")
    import energy_safety_controller as pkg
    monkeypatch.delattr(pkg, "_tick_kernels", raising=False)                           # as if not built
    monkeypatch.setitem(sys.modules, "energy_safety_controller._tick_kernels", None)
    with pytest.raises(RuntimeError, match="not built.*solver.kernels: python"):
        load_kernels("compiled")
    from energy_safety_controller.params import Config, ParameterError
    with pytest.raises(ParameterError, match="not built.*set solver.kernels: python"):   # at start, and live
        Config("controller_node", {"solver.kernels": "compiled"})
    assert Config("controller_node", {"solver.kernels": "python"})["solver.kernels"] == "python"


def test_an_unbuilt_compiled_model_stage_is_refused_in_one_line(monkeypatch):
    import energy_safety_controller as pkg
    from energy_safety_controller.dynamics import CompiledRobotModel
    from energy_safety_controller.params import Config, ParameterError
    monkeypatch.delattr(pkg, "_arm_model", raising=False)
    monkeypatch.setitem(sys.modules, "energy_safety_controller._arm_model", None)
    with pytest.raises(RuntimeError, match="_arm_model is not built.*solver.kernels: python"):
        CompiledRobotModel(URDF)
    with pytest.raises(ParameterError, match="_arm_model is not built.*set solver.kernels: python"):
        Config("controller_node", {"solver.kernels": "compiled"})


@pytest.mark.parametrize("name, seconds", [("nearby_constrained", 2.5), ("human_reaches_in", 4.0),
                                           # points mode again, nearby_constrained's path: make test-all
                                           pytest.param("collision_constrained", 2.5, marks=pytest.mark.slow)])
def test_closed_loop_runs_in_the_plant_are_the_same_with_either_kernels(name, seconds):
    """In process, PyBullet's states: the compiled tick follows the Python tick to 1e-9 rad
    (human_reaches_in: the whole arm, its pairs by coal's C++ against PairQueries, with the
    person within d_max for part of the run)."""
    from energy_safety_controller.experiments import load_scenario
    from energy_safety_controller.simulation import run
    q, pairs = {}, {}
    for kern in ("python", "compiled"):
        scn = load_scenario(name, seconds)
        scn = dataclasses.replace(scn, controller=scn.controller.replace({"solver.kernels": kern}))
        with redirect_stdout(io.StringIO()):
            out = run(scn, progress=False)
        q[kern] = np.asarray(out["log"]["q"])
        pairs[kern] = np.isfinite(np.asarray(out["log"]["distance"], float)).any(axis=1)   # a pair within d_max
    assert q["python"].shape == q["compiled"].shape and len(q["python"]) >= 2000
    assert float(np.max(np.abs(q["python"] - q["compiled"]))) <= 1e-9
    assert np.array_equal(pairs["python"], pairs["compiled"]) and (name != "human_reaches_in" or pairs["python"].sum() > 500)


def _point_pair_inputs(robot, rng, n_points, n_obstacles):
    """A random state's safety points (at q and at q̂) against random spheres, some unseen, some not live."""
    from energy_safety_controller.safety import EnergyLimitParams
    q = rng.uniform(robot.position_lower, robot.position_upper)
    qd = rng.uniform(-1, 1, 7) * robot.velocity_limit
    frames = rng.choice(robot.model.nframes, n_points)
    M = robot.state_terms(q, qd)[0]
    now = [robot.point_jacobian(int(f), rng.normal(0, 0.05, 3)) for f in frames]
    M_hat = robot.predicted_terms(q + DT * qd)
    hat = [robot.point_jacobian(int(f), rng.normal(0, 0.05, 3)) for f in frames]
    centre = rng.normal([0.4, 0.0, 0.6], 0.4, (n_obstacles, 3))
    if n_obstacles:
        centre[0] = now[0][0]                                # a centre at the point: direction +z
    vel = rng.normal(0, 1.0, (n_obstacles, 3))
    lp = EnergyLimitParams(0.2, 2.0, 0.1, 0.6)
    return (np.array([p for p, _ in now]), np.array([J for _, J in now]), np.array([p for p, _ in hat]),
            np.array([J for _, J in hat]), qd, M, M_hat, centre, vel, centre + DT * vel, vel,
            rng.uniform(0.0, 0.2, n_obstacles), rng.uniform(0.0, 0.5, n_obstacles), rng.uniform(0.0, 0.05, n_obstacles),
            rng.random(n_obstacles) < 0.8, rng.random(n_obstacles) < 0.7, lp)


def _point_floor_inputs(robot, rng, n_obstacles):
    """point_pairs' inputs after `signed`: δv once the next sample is due, the torque limits, the
    brake law's per-tick decay and δt."""
    return rng.uniform(0.0, 0.8, n_obstacles), robot.torque_limit, rng.uniform(0.9, 1.0), DT


@pytest.mark.parametrize("signed", [True, False])
def test_point_pairs_equal_the_reference_with_unseen_and_dead_obstacles(robot, rng, signed):
    """Every pair's telemetry and energy row, NaN where the obstacle is unseen or not live; the
    rows' bounds and yielding flags (the brake law's floor), each flag seen both ways."""
    zones, flags, floored = set(), set(), 0
    for trial in range(200):
        args = _point_pair_inputs(robot, rng, 1 + trial % 4, trial % 5)
        floor = _point_floor_inputs(robot, rng, trial % 5)
        got, ref = CC.point_pairs(*args, signed, *floor), PY.point_pairs(*args, signed, *floor)
        assert len(got) == len(ref) == 9
        for x, y in zip(got[:8], ref[:8]):
            _close(x, y)
        assert np.array_equal(got[8], ref[8])
        zones |= set(ref[0][:, 5][np.isfinite(ref[0][:, 5])].tolist())
        flags |= set(ref[8].tolist())
        floored += int(np.sum(np.isfinite(ref[7]) & (ref[7] != ref[4])))
    assert zones == {0.0, 1.0, 2.0}     # safe, working and free pairs were all compared
    assert flags == {True, False} and floored > 0


def test_point_pairs_refuse_a_bad_mass_matrix_and_mismatched_sizes_as_the_reference(robot, rng):
    args = list(_point_pair_inputs(robot, rng, 2, 3))
    floor = _point_floor_inputs(robot, rng, 3)
    bad = list(args)
    bad[5] = -np.eye(7)
    for k in (PY, CC):
        with pytest.raises(np.linalg.LinAlgError):
            k.point_pairs(*bad, True, *floor)
    short = list(args)
    short[11] = short[11][:2]           # two radii for three obstacles
    with pytest.raises(ValueError, match="point_pairs: inputs of mismatched sizes"):
        CC.point_pairs(*short, True, *floor)
    with pytest.raises(ValueError, match="point_pairs: inputs of mismatched sizes"):
        CC.point_pairs(*args, True, floor[0][:2], *floor[1:])   # two δv due for three obstacles


def _arm_pair_inputs(robot, rng, n_pairs, n_slots=5, n_parts=6):
    """Random whole-arm pairs: slots with capsule and sphere ends, parts with rigid and soft bodies
    and their own or the global E_safe, rows of every size (g = 0 too: m_eq capped), distances
    from penetration to beyond d_max − δp."""
    from energy_safety_controller.safety import EnergyLimitParams
    q = rng.uniform(robot.position_lower, robot.position_upper)
    qd = rng.uniform(-1, 1, 7) * robot.velocity_limit
    M, b = robot.state_terms(q, qd)
    M_hat = robot.predicted_terms(q + DT * qd)
    end_a = rng.normal([0.4, 0.0, 0.6], 0.3, (n_slots, 3))
    end_b = end_a + rng.normal(0, 0.2, (n_slots, 3)) * (rng.random(n_slots) < 0.7)[:, None]   # some spheres
    slots, parts = rng.integers(0, n_slots, n_pairs), rng.integers(0, n_parts, n_pairs)
    s = rng.uniform(-0.2, 1.2, n_pairs)[:, None]
    on_part = end_a[slots] + s * (end_b[slots] - end_a[slots]) + rng.normal(0, 0.01, (n_pairs, 3))
    normal = rng.normal(size=(n_pairs, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    G = rng.normal(0, 0.4, (n_pairs, 7)) * (rng.random((n_pairs, 1)) < 0.9)
    scale = 10.0 ** rng.uniform(-4, 0, n_pairs)[:, None]   # a weak row, a strong one
    G *= scale
    body = np.where(rng.random(n_parts) < 0.4, np.inf, rng.uniform(2.0, 40.0, n_parts))
    E_safe = np.where(rng.random(n_parts) < 0.5, np.nan, rng.uniform(0.005, 0.5, n_parts))
    lp = EnergyLimitParams(0.02, 0.5, 0.1, 0.6)
    return (slots, parts, rng.uniform(-0.05, 0.7, n_pairs), on_part, normal, G, end_a, end_b,
            rng.normal(0, 0.5, (n_slots, 3)), rng.normal(0, 0.5, (n_slots, 3)), rng.uniform(0, 0.05, n_slots),
            rng.uniform(0, 0.3, n_slots), rng.uniform(0, 0.4, n_slots), body, E_safe, qd, M_hat, M, b,
            robot.torque_limit, lp)


def _stage_limits(rng, n_parts=6):
    """arm_stage's selection inputs: force limits (some parts none), a contact distance, the
    numbers of rows (from none)."""
    force = np.where(rng.random(n_parts) < 0.5, np.inf, rng.uniform(50.0, 200.0, n_parts))
    return force, rng.uniform(0.0, 0.4), int(rng.integers(0, 7)), int(rng.integers(0, 4))


@pytest.mark.parametrize("signed", [True, False])
def test_arm_stage_equals_the_reference(robot, rng, signed):
    """Whole arm: every pair's values, its floored, yielding and can_bind masks, and the selection
    (the rows by least margin, the dropped pairs, those yielding without a row, their telemetry
    and zones, the pairs near enough for contact and the force rows) on random pairs where each
    mask and each kind of selection is seen both ways."""
    seen = {k: set() for k in ("floored", "yielding", "can_bind", "dropped", "forced", "yield_no_row")}
    for trial in range(300):
        args = _arm_pair_inputs(robot, rng, trial % 12)
        brake = rng.uniform(0.9, 1.0)
        limits = _stage_limits(rng)
        got = CC.arm_stage(*args, signed, brake, DT, *limits)
        ref = PY.arm_stage(*args, signed, brake, DT, *limits)
        _close(got[0], ref[0], rtol=1e-12)
        for name, x, y in zip(("floored", "yielding", "can_bind"), got[1:4], ref[1:4]):
            assert np.array_equal(x, y), name
            seen[name] |= set(y.tolist())
        order, n_kept, n_dropped, values, zone, near, force = ref[4:]
        assert np.array_equal(got[4], order) and (got[5], got[6]) == (n_kept, n_dropped)
        _close(got[7], values, rtol=1e-12)
        for x, y in zip(got[8:], (zone, near, force)):
            assert np.array_equal(x, y)
        assert n_kept <= limits[2] and len(force) <= limits[3]
        seen["dropped"].add(n_dropped > 0)
        seen["forced"].add(len(force) > 0)
        seen["yield_no_row"].add(len(order) > n_kept + n_dropped)
    assert all(v == {True, False} for v in seen.values()), seen
    args, limits = _arm_pair_inputs(robot, rng, 8), _stage_limits(rng)
    bad = list(PY.arm_stage(*args, signed, 0.99, DT, *limits)[0])
    assert not np.allclose(np.asarray(bad) * 1.001, CC.arm_stage(*args, signed, 0.99, DT, *limits)[0], rtol=1e-12)


def test_arm_selection_orders_by_least_margin_and_keeps_the_first_max_pairs():
    """The selection alone, on values made by hand: pairs 0-2 can bind with margins E − S of 0.3,
    0.1 and 0.2 J, pair 3 yields without a row; max_pairs 2 keeps pairs 1 and 2 and drops 0.
    Pairs 0, 2 and 3 are within the contact distance; of the two with a force limit, the
    nearest (3) gets the one force row."""
    from energy_safety_controller.safety import EnergyLimitParams, arm_selection
    cols = np.zeros((4, 11))
    cols[:, 0] = [0.05, 0.2, 0.02, 0.01]     # d
    cols[:, 4] = 1.0                         # μ
    cols[:, 5] = [0.1, 0.3, 0.1, 0.0]        # S
    cols[:, 7] = [0.4, 0.4, 0.3, 1.0]        # E
    can_bind, yielding = np.array([True, True, True, False]), np.array([False, False, False, True])
    order, n_kept, n_dropped, values, zone, near, force = arm_selection(
        cols, yielding, can_bind, np.array([0, 1, 2, 3]), EnergyLimitParams(0.02, 0.5, 0.03, 0.6), True,
        np.array([np.inf, 100.0, 100.0, 100.0]), 0.1, 2, 1)
    assert order.tolist() == [1, 2, 0, 3] and (n_kept, n_dropped) == (2, 1)
    assert near.tolist() == [0, 2, 3] and force.tolist() == [3]
    assert zone.tolist() == [1, 0, 1, 0]
    np.testing.assert_array_equal(values[:, 3], [0.3, 0.1, 0.1, 0.0])   # S, in that order


def test_arm_stage_refuses_a_bad_mass_matrix_and_bad_indices_as_the_reference(robot, rng):
    args = list(_arm_pair_inputs(robot, rng, 6))
    limits = _stage_limits(rng)
    bad = list(args)
    bad[17] = -np.eye(7)
    for k in (PY, CC):
        with pytest.raises(np.linalg.LinAlgError):
            k.arm_stage(*bad, True, 0.99, DT, *limits)
    wrong = list(args)
    wrong[0] = wrong[0] + 5                 # a slot past the live parts
    with pytest.raises(IndexError):
        PY.arm_stage(*wrong, True, 0.99, DT, *limits)
    with pytest.raises(ValueError, match="arm_stage: slot or part out of range"):
        CC.arm_stage(*wrong, True, 0.99, DT, *limits)
    short = list(args)
    short[2] = short[2][:3]                 # three distances for six pairs
    with pytest.raises(ValueError, match="arm_stage: inputs of mismatched sizes"):
        CC.arm_stage(*short, True, 0.99, DT, *limits)
    with pytest.raises(ValueError, match="arm_stage: inputs of mismatched sizes"):
        CC.arm_stage(*args, True, 0.99, DT, limits[0][:2], *limits[1:])   # force limits of two parts for six


def test_conservative_rows_and_cartesian_energy_equal_the_reference(robot, rng):
    """tick_kernels.conservative_rows and cartesian_energy against safety.cartesian_energy_row_arrays
    and dynamics.cartesian_energy on random states' points, points on the first joints' axes
    (K = J M⁻¹ Jᵀ singular, Λ^½ capped at √m_max along it) and resting ones among them: to the
    round-off of K's eigenvectors, by LAPACK or by Eigen, which grows with K's condition number
    (1e-14 cond(K), at least 1e-13, of the rows' scale), and to 1e-8 of it where K is singular (the
    capped directions; measured: 1.5e-9 at most over 2000 points). The signs of e₁, e₂, e₃ are
    LAPACK's in both."""
    from energy_safety_controller.dynamics import cartesian_energy
    from energy_safety_controller.safety import cartesian_energy_row_arrays
    conditioned = singular = 0
    for trial in range(200):
        q = rng.uniform(robot.position_lower, robot.position_upper)
        qd = rng.uniform(-1, 1, 7) * (0.0 if trial % 10 == 0 else 1.0)
        M = robot.state_terms(q, qd)[0]
        frames = rng.choice(robot.model.nframes, 1 + trial % 6)
        J = np.array([robot.point_jacobian(int(f), rng.normal(0, 0.05, 3))[1] for f in frames])
        worst = max(np.linalg.cond(Jk @ np.linalg.solve(M, Jk.T)) for Jk in J)
        tol = min(1e-8, max(1e-13, 1e-14 * worst))
        conditioned, singular = conditioned + (worst < 1e6), singular + (worst >= 1e6)
        for x, y in zip(CC.conservative_rows(M, J, qd, 0.2), cartesian_energy_row_arrays(M, J, qd, 0.2)):
            _close(x, y, tol)
        _close(CC.cartesian_energy(M, J, qd), cartesian_energy(M, J, qd), tol)
    assert conditioned >= 20 and singular >= 20


def test_conservative_rows_refuse_a_bad_mass_matrix_and_mismatched_sizes(robot, rng):
    J = rng.normal(size=(2, 3, 7))
    for k in (PY, CC):
        with pytest.raises(np.linalg.LinAlgError):
            k.conservative_rows(-np.eye(7), J, np.zeros(7), 0.2)
        with pytest.raises(np.linalg.LinAlgError):
            k.cartesian_energy(-np.eye(7), J, np.zeros(7))
    with pytest.raises(ValueError, match="conservative_rows: M n x n, J 3K x n, n velocities"):
        CC.conservative_rows(np.eye(7), J, np.zeros(6), 0.2)
    with pytest.raises(ValueError, match="cartesian_energy: M n x n, J 3K x n, n velocities"):
        CC.cartesian_energy(np.eye(6), J, np.zeros(7))
