"""The torque QP (eq. 16 s.t. 12-15), solved by OSQP with a fixed sparsity pattern.

Decision variable q̈ (joint accelerations): better conditioned than τ (J M⁻¹ has entries of
1e2 at the wrist); τ = M q̈ + b is affine, so the problem in τ is the same problem.
Cost (halved):  ‖Ẍc − J q̈ − J̇q̇‖²_Qt + ε‖M q̈ + b‖²_Qr + w_d‖q̈ + K_d q̇‖²
Constraints:    l_joint ≤ q̈ ≤ u_joint            joint position/velocity/braking, one step (12-13)
                −τmax − b ≤ M q̈ ≤ τmax − b        torque limits, always hard
                σ (J_C n̂)ᵀ q̈ ≤ u_E               energy constraint per pair, linearised (15)
Priority when infeasible: torque > energy > joint position/velocity > task (see TorqueQP).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

INF = np.inf
_SOLVED = osqp.SolverStatus.OSQP_SOLVED.value


@dataclass
class EnergyRow:
    """One energy pair, linear in q̈ at the predicted state: v_{k+1} = a + δt·gᵀq̈ along n̂.

    g = J_C(q̂)ᵀ n̂ [m/rad], a = n̂ᵀ(J_C(q̂) q̇ − v_obs) [m/s].
    """

    g: np.ndarray
    a: float
    equivalent_mass_kg: float
    energy_limit_J: float  # +inf: inactive (free zone or unknown obstacle)
    relaxation: float = 0.0  # widening of the row bound [m/s²], set only on infeasible ticks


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


@dataclass
class QPResult:
    tau: np.ndarray
    qdd: np.ndarray
    solved: bool
    status: str
    iterations: int            # OSQP iterations summed over linearisation passes
    linearisations: int
    solve_time_s: float
    joint_slack: np.ndarray    # violation of the joint box at the solution [rad/s²]
    energy_slack: np.ndarray   # predicted S_{k+1} − E_limit left at the solution, per pair [J]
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


def relax_to_torque_reach(pb: QPProblem, dt: float) -> QPProblem:
    """Widen each joint-box and energy row just enough that the torque box alone can meet it.

    For a row aᵀq̈ ≤ u with q̈ = M⁻¹(τ − b) and |τ| ≤ τmax, the least reachable value is
    −Σ|(aᵀM⁻¹)_k| τmax_k − aᵀM⁻¹b (closed form). The widened rows are individually feasible, so
    only their interplay can still make the problem infeasible.
    """
    Minv = np.linalg.inv(pb.M)
    reach = np.abs(Minv) @ pb.torque_limit
    drift = Minv @ pb.b
    margin = 1e-2 * reach + 1e-6   # keep a sliver (1 % of the reach) inside each widened row
    lower = np.minimum(pb.joint_lower, reach - drift - margin)
    upper = np.maximum(pb.joint_upper, -reach - drift + margin)
    rows = []
    for r in pb.energy_rows:
        if math.isfinite(r.energy_limit_J):
            gM = r.g @ Minv
            span = np.abs(gM) @ pb.torque_limit
            least = -span - gM @ pb.b                             # min of gᵀq̈ over the torque box
            v_max = math.copysign(math.sqrt(2 * abs(r.energy_limit_J) / r.equivalent_mass_kg),
                                  r.energy_limit_J)
            need = (v_max - r.a) / dt
            r = EnergyRow(r.g, r.a, r.equivalent_mass_kg, r.energy_limit_J,
                          max(0.0, least + 1e-2 * span + 1e-6 - need))
        rows.append(r)
    return QPProblem(pb.M, pb.b, pb.J, pb.task_bias, pb.task_acceleration, pb.qd, lower, upper,
                     pb.torque_limit, rows)


class TorqueQP:
    """The torque QP for n joints and m energy pairs, OSQP set up once and warm-started each tick.

    Infeasible ticks (not enough torque to brake, or to keep q/q̇ within limits) keep the torque
    limits hard and meet the rest in priority order, energy before joint limits before task:
      1. the QP with the torque box only gives τ_task (always feasible);
      2. τ_task is projected, in τ/τmax, onto the torque box ∩ energy rows ∩ joint rows, each
         row first widened to what the torque box can reach (else the set may be empty);
      3. if that set is still empty (rows conflict), the joint rows are dropped;
      4. if even that fails, τ_task (torque box only) is used.
    The violation left at the result is reported per row (joint_slack, energy_slack).
    """

    def __init__(self, n: int, m: int, dt: float, indicator: str = "signed",
                 eps_abs: float = 1e-7, eps_rel: float = 1e-7, max_iter: int = 20000,
                 polish: bool = True, max_linearisations: int = 20,
                 linearisation_tolerance_J: float = 1e-7, torque_margin_N_m: float = 1e-7):
        self.n, self.m, self.dt, self.indicator = n, m, dt, indicator
        self.formulation = _Formulation(n, m, dt, indicator, eps_abs, eps_rel, max_iter, polish,
                                        max_linearisations, linearisation_tolerance_J,
                                        torque_margin_N_m)
        self.projection = _Projection(n, m, dt, eps_abs, eps_rel, max_iter)

    def energy_values(self, pb, qdd):
        return self.formulation.energy_values(pb, qdd)

    def solve(self, pb: QPProblem, w: QPWeights) -> QPResult:
        f = self.formulation
        res = f.solve(pb, w)
        if res.solved:
            return res
        free = QPProblem(**{**pb.__dict__, "joint_lower": np.full(self.n, -INF),
                            "joint_upper": np.full(self.n, INF), "energy_rows": [
                                EnergyRow(r.g, r.a, r.equivalent_mass_kg, math.inf) for r in pb.energy_rows]})
        task = f.solve(free, w)
        iters, elapsed = res.iterations + task.iterations, res.solve_time_s + task.solve_time_s
        if not task.solved:
            return f.fallback(pb, f"{res.status} -> torque-box QP: {task.status}", iters, 0, elapsed)
        relaxed = relax_to_torque_reach(pb, self.dt)
        out, stage = task, "energy and joint rows dropped"
        for with_joints, name in ((True, "projected onto widened rows"),
                                  (False, "projected, joint rows dropped")):
            p = self.projection.solve(relaxed, task.tau, with_joints)
            iters += p[1]
            elapsed += p[2]
            if p[0] is not None:
                tau = np.clip(p[0], -pb.torque_limit, pb.torque_limit)
                qdd = np.linalg.solve(pb.M, tau - pb.b)
                out = QPResult(tau, qdd, True, "", 0, task.linearisations, 0.0, np.zeros(self.n),
                               np.zeros(self.m), 0.0)
                stage = name
                break
        out.status = f"{res.status} -> {stage}"
        out.iterations, out.solve_time_s = iters, elapsed
        out.joint_slack = np.maximum(np.maximum(pb.joint_lower - out.qdd, out.qdd - pb.joint_upper), 0.0)
        out.energy_slack = np.maximum(f.energy_values(pb, out.qdd), 0.0)
        return out


class _Projection:
    """min ½‖u − u_task‖² over u = τ/τmax: box |u| ≤ 1, joint rows and signed energy rows.

    P is the identity and every row is in units of the torque box, so ADMM converges well even
    where the widened rows leave only a corner of the box.
    """

    def __init__(self, n, m, dt, eps_abs, eps_rel, max_iter):
        self.n, self.m, self.dt = n, m, dt
        self.nc = 2 * n + m + 1          # + the pinned z row (see _Formulation)
        mask = np.zeros((self.nc, n + 1), bool)
        mask[np.arange(n), np.arange(n)] = True
        mask[n:-1, :n] = True
        mask[-1, n] = True
        cols, rows = np.nonzero(mask.T)
        self._idx = (rows, cols)
        self._A = np.zeros((self.nc, n + 1))
        self._A[np.arange(n), np.arange(n)] = 1.0
        self._A[-1, n] = 1.0
        self._settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, polishing=True,
                              warm_starting=True, verbose=False)
        self._solver = None

    def solve(self, pb: QPProblem, tau_task, with_joints: bool):
        t0 = time.perf_counter()
        n = self.n
        S = pb.torque_limit
        Minv = np.linalg.inv(pb.M)
        drift = Minv @ pb.b
        A = self._A
        A[n:2 * n, :n] = Minv * S[None, :]
        l = np.full(self.nc, -INF)
        u = np.full(self.nc, INF)
        l[:n], u[:n] = -1.0, 1.0
        l[-1] = u[-1] = 0.0
        if with_joints:
            l[n:2 * n] = pb.joint_lower + drift
            u[n:2 * n] = pb.joint_upper + drift
        for j, r in enumerate(pb.energy_rows):
            gM = r.g @ Minv
            A[2 * n + j, :n] = gM * S
            if math.isfinite(r.energy_limit_J):
                v_max = math.copysign(math.sqrt(2 * abs(r.energy_limit_J) / r.equivalent_mass_kg),
                                      r.energy_limit_J)
                u[2 * n + j] = (v_max - r.a) / self.dt + r.relaxation + gM @ pb.b
        q = np.append(-np.asarray(tau_task, float) / S, 0.0)
        Ad = A[self._idx]
        if self._solver is None:
            self._solver = osqp.OSQP()
            self._solver.setup(sp.identity(n + 1, format="csc"), q,
                               sp.csc_matrix((Ad, self._idx), shape=A.shape), l, u, **self._settings)
        else:
            self._solver.update(q=q, Ax=Ad, l=l, u=u)
        res = self._solver.solve(raise_error=False)
        ok = res.info.status_val == _SOLVED and np.all(np.isfinite(res.x))
        return (res.x[:n] * S if ok else None), res.info.iter, time.perf_counter() - t0


class _Formulation:
    """One OSQP instance with a fixed sparsity pattern, in whitened variables.

    x = [y, z], q̈ = L⁻ᵀy; rows [joint box (n); torque (n); energy (m); z = 0].
    The q̈ block of the cost, H = JᵀQtJ + εMQrM + w_d I, has a condition number of ~1e4 (the
    null-space direction is weighted only by ε and w_d). With H = LLᵀ, OSQP sees the identity as
    cost Hessian, so its tolerances mean the same in every direction. z, pinned by the row
    z = 0, gives polishing an active set always: OSQP 1.x otherwise prints "Polishing not
    needed" on every unconstrained solve (osqp/osqp#785).
    """

    def __init__(self, n: int, m: int, dt: float, indicator: str, eps_abs: float, eps_rel: float,
                 max_iter: int, polish: bool, max_linearisations: int,
                 linearisation_tolerance_J: float, torque_margin_N_m: float):
        if indicator not in ("signed", "unsigned"):
            raise ValueError(f"indicator must be 'signed' or 'unsigned', got '{indicator}'")
        self.n, self.m, self.dt, self.indicator = n, m, dt, indicator
        self.max_linearisations = max_linearisations
        self.tol_J = linearisation_tolerance_J
        self.torque_margin = torque_margin_N_m
        self.nx, self.z = n + 1, n
        self.r_box, self.r_tau, self.r_E, self.r_z = 0, n, 2 * n, 2 * n + m
        self.nc = self.r_z + 1
        mask = np.zeros((self.nc, self.nx), bool)
        mask[:self.r_z, :n] = True
        mask[self.r_z, self.z] = True
        cols, rows = np.nonzero(mask.T)  # CSC order: column-major
        self._A_idx = (rows, cols)
        self._A = np.zeros((self.nc, self.nx))
        self._A[self.r_z, self.z] = 1.0
        self._Aq = np.zeros((self.nc, n))  # q̈ columns before whitening
        self._Aq[np.arange(n), np.arange(n)] = 1.0
        self._P = sp.diags(np.ones(self.nx), format="csc")
        self._settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
                              polishing=polish, warm_starting=True, verbose=False)
        self._solver = None

    def _cost(self, pb: QPProblem, w: QPWeights):
        """H and c of the q̈ block of ½q̈ᵀHq̈ + cᵀq̈ (the task, ε and damping terms of eq. 16)."""
        n = self.n
        QtJ = w.task[:, None] * pb.J
        MQr = pb.M * w.torque[None, :]  # M Q_r (M symmetric)
        H = pb.J.T @ QtJ + w.epsilon * (MQr @ pb.M) + w.damping_weight * np.eye(n)
        c = (-QtJ.T @ (pb.task_acceleration - pb.task_bias) + w.epsilon * (MQr @ pb.b)
             + w.damping_weight * w.damping_gain * pb.qd)
        return H, c

    def _energy_row(self, row: EnergyRow, qdd_lin: np.ndarray | None):
        """(σ, upper bound) of σ gᵀq̈ − s ≤ u for one pair; None if inactive at this iterate."""
        if not math.isfinite(row.energy_limit_J):
            return None
        dt = self.dt
        if self.indicator == "signed":
            v_max = math.copysign(math.sqrt(2 * abs(row.energy_limit_J) / row.equivalent_mass_kg),
                                  row.energy_limit_J)
            return 1.0, (v_max - row.a) / dt + row.relaxation
        if qdd_lin is None:
            return None
        # Unsigned S = ½ m v² (eq. 3) is convex in q̈; so is √S = √(m/2)|v|, a norm of an affine
        # map. Linearising √S at the iterate instead of S gives sign(v0)·v ≤ √(2E/m): exact along
        # v, so passes settle in 1-3 instead of halving v per pass when E = 0.
        v0 = row.a + dt * float(row.g @ qdd_lin)
        if v0 == 0.0:
            return None
        s = 1.0 if v0 > 0 else -1.0
        v_bound = math.sqrt(2 * max(row.energy_limit_J, 0.0) / row.equivalent_mass_kg)
        return s, (v_bound - s * row.a) / dt + row.relaxation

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
        H, c_q = self._cost(pb, w)
        try:
            L = np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            return self.fallback(pb, "cost not positive definite", 0, 0, time.perf_counter() - t0)
        T = np.linalg.inv(L).T                 # q̈ = T y
        c = np.append(T.T @ c_q, 0.0)
        Aq = self._Aq
        Aq[self.r_tau:self.r_E] = pb.M
        l = np.full(self.nc, -INF)
        u = np.full(self.nc, INF)
        l[:n] = np.clip(pb.joint_lower, -INF, INF)
        u[:n] = np.clip(pb.joint_upper, -INF, INF)
        tl = pb.torque_limit - self.torque_margin
        l[self.r_tau:self.r_E] = -tl - pb.b
        u[self.r_tau:self.r_E] = tl - pb.b
        l[self.r_z] = u[self.r_z] = 0.0
        active = [self.indicator == "signed"] * m

        def set_energy_rows(qdd_ref):
            for j, row in enumerate(pb.energy_rows):
                r = self.r_E + j
                lin = self._energy_row(row, qdd_ref) if active[j] else None
                Aq[r] = row.g if lin is None else lin[0] * row.g
                u[r] = INF if lin is None else lin[1]

        set_energy_rows(None)
        iters, passes, status = 0, 0, "unsolved"
        qdd = None
        while True:
            passes += 1
            self._A[:, :n] = Aq @ T
            Ad = self._A[self._A_idx]
            if self._solver is None:
                self._solver = osqp.OSQP()
                self._solver.setup(self._P, c, sp.csc_matrix((Ad, self._A_idx), shape=self._A.shape),
                                   l, u, **self._settings)
            else:
                self._solver.update(q=c, Ax=Ad, l=l, u=u)
            res = self._solver.solve(raise_error=False)
            iters += res.info.iter
            status = res.info.status
            if res.info.status_val != _SOLVED or not np.all(np.isfinite(res.x)):
                qdd = None
                break
            qdd = T @ res.x[:n]
            if self.indicator == "signed" or passes >= self.max_linearisations:
                break
            redo = [j for j, e in enumerate(self.energy_values(pb, qdd)) if e > self.tol_J]
            if not redo:
                break
            for j in redo:
                active[j] = True
            set_energy_rows(qdd)
        dt_solve = time.perf_counter() - t0
        if qdd is None:
            return QPResult(np.zeros(n), np.zeros(n), False, status, iters, passes, dt_solve,
                            np.zeros(n), np.zeros(m), 0.0)
        tau_raw = pb.M @ qdd + pb.b
        tau = np.clip(tau_raw, -pb.torque_limit, pb.torque_limit)
        excess = np.maximum(self.energy_values(pb, qdd), 0.0)
        if self.indicator == "unsigned" and np.any(excess > self.tol_J):
            status = f"{status}, linearisation not converged after {passes} passes"
        else:
            excess[:] = 0.0
        return QPResult(tau, qdd, True, status, iters, passes, dt_solve, np.zeros(n), excess,
                        float(np.max(np.abs(tau_raw - tau))))

    def fallback(self, pb: QPProblem, status, iters, passes, dt_solve) -> QPResult:
        """No stage solved: gravity/Coriolis compensation plus joint damping, clipped, flagged."""
        tau = np.clip(pb.b - 10.0 * (pb.M @ pb.qd), -pb.torque_limit, pb.torque_limit)
        qdd = np.linalg.solve(pb.M, tau - pb.b)
        self._solver = None  # rebuild from scratch next tick
        return QPResult(tau, qdd, False, status, iters, passes, dt_solve,
                        np.full(self.n, np.nan), np.full(self.m, np.nan), 0.0)
