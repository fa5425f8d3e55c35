"""Zones of E_limit(d) (Fig. 3), the signed indicator (eq. 8), pair geometry and obstacle tracks."""
import math

import numpy as np
import pytest

from energy_safety_controller.safety import (EnergyLimitParams, Zone, energy_limit,
                                             max_approach_speed, pair_geometry, signed_indicator,
                                             unsigned_indicator, zone)

P = EnergyLimitParams(E_safe_J=0.01, k_N=0.44, d_safe_m=0.8, d_max_m=1.5)


def test_three_zones():
    assert zone(0.0, P) is Zone.SAFE and zone(0.8, P) is Zone.SAFE
    assert zone(0.81, P) is Zone.WORKING and zone(1.5, P) is Zone.WORKING
    assert zone(1.51, P) is Zone.FREE


def test_the_zones_of_an_array_are_each_distances_zone(rng):
    """zone on arrays (whole-arm and points-mode telemetry) is the scalar zone of every element:
    the thresholds themselves, their neighbours, NaN (FREE, as the scalar's comparisons give),
    ±inf, any shape."""
    d = np.concatenate([rng.uniform(-0.5, 2.0, 500), [0.8, 1.5, np.nextafter(0.8, 2.0), np.nextafter(1.5, 2.0),
                                                      np.nextafter(0.8, 0.0), np.nan, np.inf, -np.inf]])
    z = zone(d, P)
    assert z.dtype.kind == "i" and z.tolist() == [int(zone(float(x), P)) for x in d]
    assert np.array_equal(zone(d[:504].reshape(-1, 4), P), z[:504].reshape(-1, 4))
    assert zone(np.zeros(0), P).shape == (0,)


def test_energy_limit_is_flat_then_linear_then_unbounded():
    assert energy_limit(0.0, P) == energy_limit(0.5, P) == 0.01
    assert math.isclose(energy_limit(1.0, P), 0.01 + 0.44 * 0.2)
    assert math.isclose(energy_limit(0.8 + 1e-9, P), 0.01, abs_tol=1e-9)  # continuous at d_safe
    assert math.isclose(energy_limit(1.5, P), 0.01 + 0.44 * 0.7)
    assert energy_limit(1.5 + 1e-9, P) == math.inf                       # the jump at d_max
    d = np.linspace(0.8, 1.5, 50)
    E = [energy_limit(x, P) for x in d]
    assert np.allclose(np.diff(E) / np.diff(d), 0.44)                      # slope k = braking force


def test_signed_indicator_is_positive_when_closing_in():
    assert signed_indicator(2.0, 0.5) == pytest.approx(0.25)
    assert signed_indicator(2.0, -0.5) == pytest.approx(-0.25)
    assert unsigned_indicator(2.0, -0.5) == pytest.approx(0.25)


def test_max_approach_speed_inverts_the_signed_indicator():
    for E in (0.0, 0.01, 0.3):
        v = max_approach_speed(E, 1.7)
        assert signed_indicator(1.7, v) == pytest.approx(E)
    assert max_approach_speed(math.inf, 1.0) == math.inf


def test_pair_geometry_distance_to_surface_and_relative_speed():
    g = pair_geometry(np.zeros(3), np.array([1.0, 0, 0]), np.array([2.0, 0, 0]), 0.5, np.array([-0.5, 0, 0]))
    assert g.distance_m == pytest.approx(1.5)
    assert np.allclose(g.direction, [1, 0, 0])
    assert g.approach_speed_m_s == pytest.approx(1.5)   # both closing in
    g = pair_geometry(np.zeros(3), np.array([0, 1.0, 0]), np.array([2.0, 0, 0]), 0.5, np.zeros(3))
    assert g.approach_speed_m_s == pytest.approx(0.0)   # tangential motion


def test_pair_geometry_of_many_pairs_is_the_geometry_of_each(rng):
    K = 50
    p, w, c, v = (rng.normal(size=(K, 3)) for _ in range(4))
    r = rng.uniform(0.0, 0.2, K)
    c[7] = p[7]                                   # a centre at the point: the +z convention
    g = pair_geometry(p, w, c, r, v)
    for k in range(K):
        one = pair_geometry(p[k], w[k], c[k], r[k], v[k])
        assert g.distance_m[k] == pytest.approx(one.distance_m, rel=1e-14, abs=1e-15)
        assert np.allclose(g.direction[k], one.direction, rtol=0, atol=1e-15)
        assert g.approach_speed_m_s[k] == pytest.approx(one.approach_speed_m_s, rel=1e-13, abs=1e-14)
    assert np.array_equal(g.direction[7], [0.0, 0.0, 1.0])


def test_parameters_are_validated():
    with pytest.raises(ValueError):
        EnergyLimitParams(0.01, 0.44, 1.5, 0.8)
    with pytest.raises(ValueError):
        EnergyLimitParams(-0.1, 0.44, 0.2, 0.8)
    with pytest.raises(ValueError):
        EnergyLimitParams(0.0, 0.0, 0.2, 0.8)


def test_the_array_forms_are_the_scalar_formulas_pair_by_pair(rng):
    """Whole-arm evaluates every pair at once; each formula has one function, scalar or array."""
    from energy_safety_controller.safety import reduced_mass
    p = EnergyLimitParams(0.2, 0.5, 0.1, 0.6)
    d = np.concatenate([rng.uniform(-0.1, 0.9, 200), [0.1, 0.6, 0.6 + 1e-12]])
    e_safe = rng.uniform(0.05, 2.0, d.size)
    m = rng.uniform(0.1, 30.0, d.size)
    v = np.concatenate([rng.normal(0.0, 1.0, d.size - 2), [0.0, -0.0]])
    m_h = np.where(rng.random(d.size) < 0.5, math.inf, rng.uniform(0.5, 80.0, d.size))
    E, E_global = energy_limit(d, p, e_safe), energy_limit(d, p)
    S, S_unsigned, mu, v_max = signed_indicator(m, v), unsigned_indicator(m, v), reduced_mass(m, m_h), max_approach_speed(E, m)
    zones = zone(np.append(d, math.nan), p)
    assert zones[-1] == zone(math.nan, p) == Zone.FREE
    for i in range(d.size):
        assert zones[i] == zone(float(d[i]), p)
        pi = EnergyLimitParams(float(e_safe[i]), 0.5, 0.1, 0.6)
        assert E[i] == energy_limit(float(d[i]), pi)
        assert E_global[i] == energy_limit(float(d[i]), p)
        assert S[i] == pytest.approx(signed_indicator(float(m[i]), float(v[i])), rel=1e-15, abs=0)
        assert S_unsigned[i] == pytest.approx(unsigned_indicator(float(m[i]), float(v[i])), rel=1e-15, abs=0)
        assert mu[i] == reduced_mass(float(m[i]), float(m_h[i]))
        if math.isfinite(E[i]):
            assert v_max[i] == max_approach_speed(float(E[i]), float(m[i]))


@pytest.mark.parametrize("kernels", ["python", "compiled"])
def test_conservative_rows_of_many_points_in_one_call_are_each_points_rows(robot, rng, kernels):
    """cartesian_energy_row_arrays over K points (one factorisation of M, batched eigh and QR),
    and its compiled kernel, equal, row by row, each point's rows written out one at a time (Λ^½
    from its own eigh, e₁ along w, QR for e₂, e₃, ±eᵢ in order), a point that cannot move (e₁ =
    x) among them; a near-singular point in the batch (its capped direction is ill-conditioned
    either way) leaves the others' rows as they are alone. So do the points' energies."""
    from energy_safety_controller.dynamics import cartesian_inertia_sqrt
    from energy_safety_controller.qp import load_kernels
    from energy_safety_controller.safety import CONSERVATIVE_SHARE
    k_ = load_kernels(kernels)
    cartesian_energy_row_arrays, cartesian_energy = k_.conservative_rows, k_.cartesian_energy
    for trial in range(10):
        q = rng.uniform(robot.position_lower, robot.position_upper) * 0.9
        M = robot.mass_matrix(q)
        J = rng.normal(size=(5, 3, 7))
        J[1, 2] = J[1, 1] * (1 + 1e-9)          # near-singular: two rows almost equal
        qd = rng.normal(size=7)
        J[3] = 0.0                               # a point that cannot move: w = 0
        G, a, E = cartesian_energy_row_arrays(M, J, qd, 0.2)
        assert G.shape == (30, 7) and a.shape == E.shape == (30,)
        np.testing.assert_allclose(cartesian_energy_row_arrays(M, J[[0, 2, 3, 4]], qd, 0.2)[0],
                                   np.delete(G, np.s_[6:12], axis=0), atol=1e-12)
        assert np.all(np.isfinite(G[6:12])) and np.all(np.isfinite(a[6:12]))
        for k in (0, 2, 3, 4):
            K = J[k] @ np.linalg.solve(M, J[k].T)
            lam, U = np.linalg.eigh(0.5 * (K + K.T))
            L = (U / np.sqrt(np.maximum(lam, 1e-12))) @ U.T
            np.testing.assert_allclose(cartesian_inertia_sqrt(M, J)[k], L, rtol=1e-9, atol=1e-9 * np.abs(L).max())
            Gk = L @ J[k]
            w0 = Gk @ qd
            e1 = w0 / np.linalg.norm(w0) if np.linalg.norm(w0) > 1e-9 else np.array([1.0, 0.0, 0.0])
            basis = np.linalg.qr(np.column_stack([e1, np.eye(3)]))[0][:, :3].T
            i = 6 * k
            for e, share in zip(basis, CONSERVATIVE_SHARE):
                for sign in (1.0, -1.0):
                    scale = 1e-9 * max(1.0, np.abs(Gk).max())
                    np.testing.assert_allclose(G[i], sign * (Gk.T @ e), atol=scale)
                    assert a[i] == pytest.approx(sign * float(e @ w0), abs=scale)
                    assert E[i] == share * 0.2
                    i += 1
            single = cartesian_energy_row_arrays(M, J[k][None], qd, 0.2)
            np.testing.assert_allclose(single[0], G[6 * k:6 * k + 6], atol=1e-12)
            assert cartesian_energy(M, J, qd)[k] == pytest.approx(0.5 * float(w0 @ w0), rel=1e-9, abs=1e-15)
