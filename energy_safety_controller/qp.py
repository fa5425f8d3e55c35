"""The torque QP (eq. 16 s.t. 12-15), solved by OSQP with a fixed sparsity pattern.

Decision variables x = [q̈ (n), s_joint (n), s_energy (m)]: joint accelerations plus
non-negative slacks. q̈ is better conditioned than τ (J M⁻¹ has entries of 1e2 at the wrist);
τ = M q̈ + b is an affine map, so the problem in τ is the same problem.

Cost ½xᵀPx + cᵀx, with (halved)
  ‖Ẍc − J q̈ − J̇q̇‖²_Qt + ε‖M q̈ + b‖²_Qr + w_d‖q̈ + K_d q̇‖² + Σ (½ w2 s² + w1 s)
Constraints
  l_joint ≤ q̈ ± s_joint            joint position/velocity/braking one step ahead (12-13)
  −τmax − b ≤ M q̈ ≤ τmax − b        torque limits, hard
  σ (J_C n̂)ᵀ q̈ − s_energy ≤ u_E     energy constraint, linearised (15)
  s ≥ 0
Slack priority: torque (hard) > energy (w1 = slack.energy_weight) > joint limits
(w1 = slack.joint_weight) > task.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

INF = 1e30
_SOLVED = {osqp.SolverStatus.OSQP_SOLVED.value, osqp.SolverStatus.OSQP_SOLVED_INACCURATE.value}


@dataclass
class EnergyRow:
    """One energy pair, linear in q̈ at the predicted state: v_{k+1} = a + δt·gᵀq̈ along n̂.

    g = J_C(q̂)ᵀ n̂ (1/m·s... per rad/s²), a = n̂ᵀ(J_C(q̂) q̇ − v_obs) [m/s].
    """

    g: np.ndarray
    a: float
    equivalent_mass_kg: float
    energy_limit_J: float  # +inf: inactive (free zone or unknown obstacle)


@dataclass
class QPProblem:
    """Everything the QP needs at one tick (already at the right states)."""

    M: np.ndarray
    b: np.ndarray
    J: np.ndarray              # (6, n) task Jacobian at q_k
    task_bias: np.ndarray      # (6,) J̇q̇
    task_acceleration: np.ndarray  # (6,) Ẍc
    qd: np.ndarray
    joint_lower: np.ndarray    # (n,) q̈ bounds from position/velocity/braking
    joint_upper: np.ndarray
    torque_limit: np.ndarray
    energy_rows: list[EnergyRow] = field(default_factory=list)


@dataclass
class QPWeights:
    task: np.ndarray           # (6,) diag Q_t
    epsilon: float
    torque: np.ndarray         # (n,) diag Q_r
    damping_weight: float
    damping_gain: float        # K_d [1/s]
    joint_slack_weight: float
    energy_slack_weight: float
    slack_quadratic_weight: float = 1.0


@dataclass
class QPResult:
    tau: np.ndarray
    qdd: np.ndarray
    solved: bool
    status: str
    iterations: int            # OSQP iterations summed over linearisation passes
    linearisations: int
    solve_time_s: float
    joint_slack: np.ndarray
    energy_slack: np.ndarray
    torque_projection_N_m: float  # |τ − clip(τ)|∞ removed after the solve (numerical)


def joint_acceleration_bounds(q, qd, dt, q_lower, q_upper, qd_limit, braking_acceleration):
    """q̈ box so that q, q̇ stay within limits at k+1 and the arm can still brake before a stop.

    Semi-implicit Euler as in the plant: q̇' = q̇ + δt q̈, q' = q + δt q̇'. Braking bound
    (cf. Rubrecht et al. [17]): q' + q̇'²/(2a) ≤ q_max, i.e. with D = q_max − q,
    q̇' ≤ a(−δt + √(δt² + 2D/a)); mirrored at q_min.
    """
    a = braking_acceleration
    d_up = np.maximum(q_upper - q, 0.0)
    d_lo = np.maximum(q - q_lower, 0.0)
    v_up = np.minimum(qd_limit, a * (-dt + np.sqrt(dt * dt + 2.0 * d_up / a)))
    v_lo = np.minimum(qd_limit, a * (-dt + np.sqrt(dt * dt + 2.0 * d_lo / a)))
    upper = np.minimum((v_up - qd) / dt, (q_upper - q - dt * qd) / dt ** 2)
    lower = np.maximum((-v_lo - qd) / dt, (q_lower - q - dt * qd) / dt ** 2)
    return lower, upper


class TorqueQP:
    """OSQP set up once for n joints and m energy pairs; updated and warm-started each tick.

    Two instances share the formulation: the hard one (no slacks; the usual case, fast) and the
    soft one (with slacks) that runs only on ticks where the hard one is infeasible.
    """

    def __init__(self, n: int, m: int, dt: float, indicator: str = "signed",
                 eps_abs: float = 1e-7, eps_rel: float = 1e-7, max_iter: int = 4000,
                 polish: bool = True, max_linearisations: int = 20,
                 linearisation_tolerance_J: float = 1e-7, torque_margin_N_m: float = 1e-7):
        kw = dict(indicator=indicator, eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
                  polish=polish, max_linearisations=max_linearisations,
                  linearisation_tolerance_J=linearisation_tolerance_J, torque_margin_N_m=torque_margin_N_m)
        self.n, self.m, self.dt, self.indicator = n, m, dt, indicator
        self.hard = _Formulation(n, m, dt, slacks=False, **kw)
        self.soft = _Formulation(n, m, dt, slacks=True, **kw)

    def energy_values(self, pb, qdd):
        return self.hard.energy_values(pb, qdd)

    def solve(self, pb: QPProblem, w: QPWeights) -> QPResult:
        res = self.hard.solve(pb, w)
        if res.solved:
            return res
        soft = self.soft.solve(pb, w)
        soft.iterations += res.iterations
        soft.solve_time_s += res.solve_time_s
        soft.status = f"{res.status} -> slack: {soft.status}"
        return soft


class _Formulation:
    """One OSQP instance with a fixed sparsity pattern.

    Hard: x = q̈, rows [joint box (n); torque (n); energy (m)].
    Soft: x = [q̈, s_joint, s_energy], rows [joint lower (n); joint upper (n); torque (n);
    energy (m); s ≥ 0 (n+m)].
    """

    def __init__(self, n: int, m: int, dt: float, slacks: bool, indicator: str,
                 eps_abs: float, eps_rel: float, max_iter: int, polish: bool,
                 max_linearisations: int, linearisation_tolerance_J: float, torque_margin_N_m: float):
        if indicator not in ("signed", "unsigned"):
            raise ValueError(f"indicator must be 'signed' or 'unsigned', got '{indicator}'")
        self.slacks = slacks
        self.n, self.m, self.dt, self.indicator = n, m, dt, indicator
        self.max_linearisations = max_linearisations
        self.tol_J = linearisation_tolerance_J
        self.torque_margin = torque_margin_N_m
        # One extra variable z, pinned by the row z = 0: polishing then always has an active set.
        # OSQP 1.x prints "Polishing not needed" unconditionally otherwise (osqp/osqp#785).
        nx = (2 * n + m if slacks else n) + 1
        self.nx = nx
        self.z = nx - 1
        pr, pc = [], []
        for j in range(nx):
            for i in range(j + 1 if j < n else 0):
                pr.append(i); pc.append(j)
            if j >= n:
                pr.append(j); pc.append(j)
        self._P_idx = (np.array(pr), np.array(pc))
        I = np.arange(n)
        if slacks:
            self.r_jl, self.r_ju, self.r_tau, self.r_E = 0, n, 2 * n, 3 * n
            self.r_s = 3 * n + m
            self.r_z = self.r_s + n + m
        else:
            self.r_jl = self.r_ju = 0
            self.r_tau, self.r_E = n, 2 * n
            self.r_s = self.r_z = 2 * n + m
        self.nc = self.r_z + 1
        A = np.zeros((self.nc, nx))
        mask = np.zeros((self.nc, nx), bool)
        mask[self.r_jl + I, I] = mask[self.r_ju + I, I] = True
        A[self.r_jl + I, I] = A[self.r_ju + I, I] = 1.0
        mask[self.r_tau:self.r_tau + n, :n] = True
        mask[self.r_E:self.r_E + m, :n] = True
        if slacks:
            mask[self.r_jl + I, n + I] = mask[self.r_ju + I, n + I] = True
            A[self.r_jl + I, n + I] = 1.0
            A[self.r_ju + I, n + I] = -1.0
            for j in range(m):
                mask[self.r_E + j, 2 * n + j] = True
                A[self.r_E + j, 2 * n + j] = -1.0
            mask[self.r_s + np.arange(n + m), n + np.arange(n + m)] = True
            A[self.r_s + np.arange(n + m), n + np.arange(n + m)] = 1.0
        mask[self.r_z, self.z] = True
        A[self.r_z, self.z] = 1.0
        cols, rows = np.nonzero(mask.T)  # CSC order: column-major
        self._A_idx = (rows, cols)
        self._A = A
        self._settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
                              polishing=polish, warm_starting=True, verbose=False)
        self._solver = None
        self._last_x = np.zeros(nx)

    # -- assembly -------------------------------------------------------------------------------
    def _cost(self, pb: QPProblem, w: QPWeights):
        n = self.n
        P = np.zeros((self.nx, self.nx))
        c = np.zeros(self.nx)
        QtJ = w.task[:, None] * pb.J
        MQr = pb.M * w.torque[None, :]  # M Q_r (M symmetric)
        P[:n, :n] = pb.J.T @ QtJ + w.epsilon * (MQr @ pb.M) + w.damping_weight * np.eye(n)
        c[:n] = (-QtJ.T @ (pb.task_acceleration - pb.task_bias) + w.epsilon * (MQr @ pb.b)
                 + w.damping_weight * w.damping_gain * pb.qd)
        P[self.z, self.z] = 1.0
        if self.slacks:
            P[n:self.z, n:self.z] = np.eye(n + self.m) * w.slack_quadratic_weight
            c[n:2 * n] = w.joint_slack_weight
            c[2 * n:] = w.energy_slack_weight
        return P, c

    def _energy_row(self, row: EnergyRow, x_lin: np.ndarray | None):
        """(σ, upper bound) of σ gᵀq̈ − s ≤ u for one pair; None if inactive at this iterate."""
        if not math.isfinite(row.energy_limit_J):
            return None
        dt = self.dt
        if self.indicator == "signed":
            v_max = math.copysign(math.sqrt(2 * abs(row.energy_limit_J) / row.equivalent_mass_kg),
                                  row.energy_limit_J)
            return 1.0, (v_max - row.a) / dt
        if x_lin is None:
            return None
        v0 = row.a + dt * float(row.g @ x_lin[:self.n])
        m = row.equivalent_mass_kg
        g0 = 0.5 * m * v0 * v0
        if g0 <= row.energy_limit_J and abs(v0) < 1e-12:
            return None
        # g(v) ≈ g0 + m v0 (v − v0) ≤ E  →  sign(v0)·v ≤ sign(v0)·v0 + (E − g0)/(m |v0|)
        s = 1.0 if v0 >= 0 else -1.0
        v_bound = s * v0 + (row.energy_limit_J - g0) / (m * abs(v0))
        return s, (v_bound - s * row.a) / dt

    def energy_values(self, pb: QPProblem, qdd: np.ndarray) -> np.ndarray:
        """(S_{k+1} − E_limit) per pair at a candidate q̈ [J] (−inf where inactive)."""
        out = np.full(self.m, -np.inf)
        for j, row in enumerate(pb.energy_rows):
            if not math.isfinite(row.energy_limit_J):
                continue
            v = row.a + self.dt * float(row.g @ qdd)
            S = 0.5 * row.equivalent_mass_kg * v * v
            if self.indicator == "signed":
                S = math.copysign(S, v)
            out[j] = S - row.energy_limit_J
        return out

    def solve(self, pb: QPProblem, w: QPWeights) -> QPResult:
        n, m = self.n, self.m
        if len(pb.energy_rows) != m:
            raise ValueError(f"expected {m} energy rows, got {len(pb.energy_rows)}")
        t0 = time.perf_counter()
        P, c = self._cost(pb, w)
        A = self._A
        A[self.r_tau:self.r_tau + n, :n] = pb.M
        l = np.full(self.nc, -INF)
        u = np.full(self.nc, INF)
        l[self.r_jl:self.r_jl + n] = np.clip(pb.joint_lower, -INF, INF)
        u[self.r_ju:self.r_ju + n] = np.clip(pb.joint_upper, -INF, INF)
        tl = pb.torque_limit - self.torque_margin
        l[self.r_tau:self.r_tau + n] = -tl - pb.b
        u[self.r_tau:self.r_tau + n] = tl - pb.b
        if self.slacks:
            l[self.r_s:] = 0.0
        l[self.r_z] = u[self.r_z] = 0.0
        active = [False] * m
        x_lin = None if self.indicator == "signed" else self._last_x

        def set_energy_rows(x_ref):
            for j, row in enumerate(pb.energy_rows):
                r = self.r_E + j
                lin = self._energy_row(row, x_ref) if (active[j] or self.indicator == "signed") else None
                if lin is None:
                    A[r, :n] = row.g if row.g is not None else 0.0
                    u[r] = INF
                else:
                    A[r, :n] = lin[0] * row.g
                    u[r] = lin[1]

        if self.indicator == "signed":
            set_energy_rows(None)
        else:
            set_energy_rows(x_lin)
        iters, passes, status_val, status = 0, 0, 0, "unsolved"
        x = None
        while True:
            passes += 1
            Pd = sp.csc_matrix((P[self._P_idx], self._P_idx), shape=(self.nx, self.nx))
            Ad = A[self._A_idx]
            if self._solver is None:
                self._solver = osqp.OSQP()
                Asp = sp.csc_matrix((Ad, self._A_idx), shape=A.shape)
                self._solver.setup(Pd, c, Asp, l, u, **self._settings)
            else:
                self._solver.update(Px=Pd.data, q=c, Ax=Ad, l=l, u=u)
            res = self._solver.solve()
            iters += res.info.iter
            status_val, status = res.info.status_val, res.info.status
            accepted = _SOLVED if self.slacks else {osqp.SolverStatus.OSQP_SOLVED.value}
            if status_val not in accepted or not np.all(np.isfinite(res.x)):
                x = None
                break
            x = res.x
            if self.indicator == "signed" or passes >= self.max_linearisations:
                break
            excess = self.energy_values(pb, x[:n])
            newly = [j for j in range(m) if not active[j] and excess[j] > self.tol_J]
            unconverged = [j for j in range(m) if active[j] and excess[j] > self.tol_J
                           and (not self.slacks or x[2 * n + j] <= 1e-9)]
            if not newly and not unconverged:
                break
            for j in newly:
                active[j] = True
            set_energy_rows(x)
        dt_solve = time.perf_counter() - t0
        if x is None:
            return self._fallback(pb, status, iters, passes, dt_solve)
        self._last_x = x.copy()
        qdd = x[:n]
        tau_raw = pb.M @ qdd + pb.b
        tau = np.clip(tau_raw, -pb.torque_limit, pb.torque_limit)
        if self.slacks:
            s_joint, s_energy = np.maximum(x[n:2 * n], 0.0), np.maximum(x[2 * n:self.z], 0.0)
        else:
            s_joint, s_energy = np.zeros(n), np.zeros(m)
        return QPResult(tau, qdd, True, status, iters, passes, dt_solve, s_joint, s_energy,
                        float(np.max(np.abs(tau_raw - tau))))

    def _fallback(self, pb: QPProblem, status, iters, passes, dt_solve) -> QPResult:
        """Solver failure: gravity/Coriolis compensation plus joint damping, clipped, flagged."""
        tau = np.clip(pb.b - 10.0 * (pb.M @ pb.qd), -pb.torque_limit, pb.torque_limit)
        qdd = np.linalg.solve(pb.M, tau - pb.b)
        if self.slacks:
            self._solver = None  # rebuild from scratch next tick
        return QPResult(tau, qdd, False, status, iters, passes, dt_solve,
                        np.full(self.n, np.nan), np.full(self.m, np.nan), 0.0)
