"""The torque QP (eq. 16 s.t. 12-15), solved by OSQP with a fixed sparsity pattern.

Decision variable q̈ (joint accelerations): better conditioned than τ (J M⁻¹ has entries of
1e2 at the wrist); τ = M q̈ + b is affine, so the problem in τ is the same problem.
Cost (halved):  ‖Ẍc − J q̈ − J̇q̇‖²_Qt + ε‖M q̈ + b‖²_Qr + w_d‖q̈ + K_d q̇‖²
Constraints:    l_joint ≤ q̈ ≤ u_joint            joint position/velocity/braking, one step (12-13)
                −τmax − b ≤ M q̈ ≤ τmax − b        torque limits, always hard
                σ (J_C n̂)ᵀ q̈ ≤ u_E               energy constraint per pair, linearised (15)
Priority when infeasible: torque > joint position/velocity > energy > task (see TorqueQP).
Every answer is verified against this tick's data before it leaves (`verify`).
"""
from __future__ import annotations

import dataclasses
import math
import operator
import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import lapack

from .dynamics import cartesian_energy, solve_spd
from .failsafe import Outcome, brake_torque
from .momentum_observer import observer_step
from .relaxation import DAQP_SOLVED, daqp_failure, daqp_solve, relax
from .safety import (AUTHORITY_M_S, CONSERVATIVE_SHARE, FLOOR_SLACK_M_S, EnergyRow, arm_stage,  # noqa: F401 - EnergyRow is part of the QP API
                     cartesian_energy_row_arrays, max_approach_speed, point_pairs, signed_indicator)
from .task import task_acceleration, task_errors
from .tracks import estimate_tracks
from .trajectory import leg_reference

INF = np.inf
NOT_POSITIVE_DEFINITE_STATUS = "cost not positive definite"   # statuses of _Formulation.solve and
INVALID_STATUS = "invalid QP data (non-finite or l > u)"        # of the compiled DAQP pass alike
_SOLVED = osqp.SolverStatus.OSQP_SOLVED.value
_OSQP_INFTY = osqp.constant("OSQP_INFTY")
BACKENDS = ("osqp", "daqp")
KERNELS = ("compiled", "python")     # the tick's arithmetic stages: C++ (src/tick_kernels.cpp) or this module's
ASSEMBLED, NOT_POSITIVE_DEFINITE, INVALID = 0, 1, 2     # assemble's outcomes
# Verification tolerances of a returned τ against this tick's rows (solver round-off, far below
# what the plant can resolve: the acceptance excess is 1e-4 J).
VERIFY_ENERGY_J = 1e-6
VERIFY_JOINT_REL = 1e-6      # of max(1, |bound|) [rad/s²]
VERIFY_TORQUE_N_M = 1e-9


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
    energy_rows: list[EnergyRow] | StackedRows = field(default_factory=list)
    brake_gain_1_s: float = 10.0
    torque_previous: np.ndarray | None = None   # the torque applied now (takeover continuity)
    continuity_weight: float = 0.0              # weight of ‖τ − τ_previous‖² [1/(N·m)²]
    posture_acceleration: np.ndarray | None = None  # K_p (q_home − q), added to the damping task's −K_d q̇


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
    qdd: np.ndarray            # M⁻¹(τ − b) of the returned τ
    outcome: Outcome
    status: str                # what happened, in words
    iterations: int            # OSQP iterations summed over passes and stages
    linearisations: int
    solve_time_s: float
    joint_slack: np.ndarray    # violation of the joint box at the returned τ [rad/s²], ≥ 0
    energy_slack: np.ndarray   # S_{k+1} − E_limit left at the returned τ, per row [J], ≥ 0
    torque_projection_N_m: float  # |τ − clip(τ)|∞ removed after the solve (numerical)

    @property
    def solved(self) -> bool:
        return self.outcome is Outcome.SOLVED


def joint_acceleration_bounds(q, qd, dt, q_lower, q_upper, qd_limit, braking_acceleration):
    """q̈ box so that q, q̇ stay within limits at k+1 and the arm can still brake before a stop.

    Semi-implicit Euler as in the plant: q̇' = q̇ + δt q̈, q' = q + δt q̇'. Braking bound
    (cf. Rubrecht et al. [17]): q' + q̇'²/(2a) ≤ q_max, i.e. with D = q_max − q,
    q̇' ≤ a(−δt + √(δt² + 2D/a)); mirrored at q_min. Always l ≤ u: a joint beyond a position
    limit (after a contact, say) gets the brake-back box q̇' ∈ [−q̇_max, 0] (mirrored), which
    returns it at up to its velocity limit instead of asking for the impossible in one step.
    """
    a = braking_acceleration
    d_up = np.maximum(q_upper - q, 0.0)
    d_lo = np.maximum(q - q_lower, 0.0)
    v_up = np.minimum(qd_limit, a * (-dt + np.sqrt(dt * dt + 2.0 * d_up / a)))
    v_lo = np.minimum(qd_limit, a * (-dt + np.sqrt(dt * dt + 2.0 * d_lo / a)))
    upper = np.minimum((v_up - qd) / dt, (q_upper - q - dt * qd) / dt ** 2)
    lower = np.maximum((-v_lo - qd) / dt, (q_lower - q - dt * qd) / dt ** 2)
    conflict = lower > upper
    if np.any(conflict):
        beyond_up = q > q_upper
        v_hi = np.where(beyond_up, 0.0, qd_limit)
        v_lo_ = np.where(q < q_lower, 0.0, -qd_limit)
        upper = np.where(conflict, (np.maximum(v_hi, v_lo_) - qd) / dt, upper)
        lower = np.where(conflict, (np.minimum(v_lo_, v_hi) - qd) / dt, lower)
    return lower, upper


_ROW_G = operator.attrgetter("g")
_ROW_SCALARS = operator.attrgetter("a", "equivalent_mass_kg", "energy_limit_J", "linear")


class StackedRows:
    """The energy rows of one tick as arrays: G (m, n), and a, m_eq, E_limit, linear."""

    __slots__ = ("G", "a", "mass", "E", "linear", "active")

    def __init__(self, rows: list[EnergyRow], n: int):
        m = len(rows)
        self.G = np.array(list(map(_ROW_G, rows)), float).reshape(m, n)
        scal = np.array(list(map(_ROW_SCALARS, rows)), float).reshape(m, 4)
        self.a, self.mass, self.E = scal[:, 0], scal[:, 1], scal[:, 2]
        self.linear = scal[:, 3] > 0.0
        self.active = np.isfinite(self.E)

    @classmethod
    def of(cls, rows, n: int) -> StackedRows:
        """`rows` stacked (a list of EnergyRow), or as given (already a StackedRows)."""
        return rows if isinstance(rows, StackedRows) else cls(rows, n)

    @classmethod
    def from_arrays(cls, G: np.ndarray, a: np.ndarray, mass: np.ndarray, E: np.ndarray,
                    linear: np.ndarray) -> StackedRows:
        """Rows given as arrays (G (m, n); the rest (m,))."""
        out = cls.__new__(cls)
        out.G, out.a, out.mass, out.E, out.linear = G, a, mass, E, linear
        out.active = np.isfinite(E)
        return out

    @classmethod
    def concatenate(cls, blocks) -> StackedRows:
        """The rows of `blocks` (StackedRows) one after the other."""
        out = cls.__new__(cls)
        for name in cls.__slots__:
            setattr(out, name, np.concatenate([getattr(x, name) for x in blocks]))
        return out

    def __len__(self) -> int:
        return len(self.a)

    def __iter__(self):
        """Each row as an EnergyRow of its own (a copy: the stack is not changed through it)."""
        for g, a, m, E, linear in zip(self.G, self.a.tolist(), self.mass.tolist(), self.E.tolist(), self.linear.tolist()):
            yield EnergyRow(g.copy(), a, m, E, linear)

    def replace(self, E: np.ndarray) -> StackedRows:
        """The same rows with other limits (the other arrays are shared)."""
        out = StackedRows.__new__(StackedRows)
        out.G, out.a, out.mass, out.linear = self.G, self.a, self.mass, self.linear
        out.E = E
        out.active = np.isfinite(E)
        return out

    def upper(self, dt: float) -> np.ndarray:
        """u of gᵀq̈ ≤ u for the exact (signed) rows; +inf where inactive."""
        u = (max_approach_speed(self.E, self.mass) - self.a) / dt
        return np.where(self.active, u, INF)

    def excess(self, qdd: np.ndarray, dt: float, signed: bool) -> np.ndarray:
        """(S_{k+1} − E_limit) per row at q̈ [J] (−inf where inactive)."""
        v = self.a + dt * (self.G @ qdd)
        S = 0.5 * self.mass * v * v
        S = np.where(self.linear | signed, np.copysign(S, v), S)
        return np.where(self.active, S - self.E, -INF)


def energy_excess(rows: list[EnergyRow] | StackedRows, qdd: np.ndarray, dt: float, signed: bool) -> np.ndarray:
    """(S_{k+1} − E_limit) per row at q̈ [J] (−inf where inactive)."""
    return StackedRows.of(rows, len(qdd)).excess(qdd, dt, signed)


def _joint_torque_excess(M, b, lower, upper, torque_limit, tau):
    """(qdd, joint excess, torque excess) of τ against a q̈ box and the torque limits."""
    qdd = solve_spd(M, tau - b)
    joint = np.maximum(np.maximum(lower - qdd, qdd - upper), 0.0)
    torque = max(float((np.abs(tau) - torque_limit).max()), 0.0)
    return qdd, joint, torque


def verify(pb: QPProblem, tau: np.ndarray, dt: float, signed: bool, stacked: StackedRows | None = None):
    """(qdd, joint excess, energy excess, torque excess) of τ against this tick's own rows."""
    qdd, joint, torque = _joint_torque_excess(pb.M, pb.b, pb.joint_lower, pb.joint_upper, pb.torque_limit, tau)
    rows = stacked if stacked is not None else StackedRows.of(pb.energy_rows, len(qdd))
    energy = np.maximum(rows.excess(qdd, dt, signed), 0.0)
    return qdd, joint, energy, torque


def _meets(lower, upper, joint, energy, torque) -> bool:
    """Excesses within the verification tolerances (joint ones relative to the q̈ box's scale)."""
    if torque > VERIFY_TORQUE_N_M or energy.max(initial=0.0) > VERIFY_ENERGY_J:
        return False
    if joint.max(initial=0.0) <= VERIFY_JOINT_REL:    # ≤ the tolerance at the smallest scale
        return True
    scale = np.maximum(1.0, np.maximum(np.abs(np.clip(lower, -1e12, 1e12)),
                                       np.abs(np.clip(upper, -1e12, 1e12))))
    return bool(np.all(joint <= VERIFY_JOINT_REL * scale))


def joint_bounds_met(M, b, lower, upper, torque_limit, tau) -> bool:
    """Whether τ meets a q̈ box and the torque limits to the verification's tolerances (the joint
    and torque part of what a SOLVED answer meets)."""
    _, joint, torque = _joint_torque_excess(M, b, lower, upper, torque_limit, tau)
    return _meets(lower, upper, joint, _NO_ENERGY_ROWS, torque)


_NO_ENERGY_ROWS = np.zeros(0)


def _finite(*arrays) -> bool:
    """All entries finite (one dot product per array: NaN and inf propagate; an overflow of
    huge finite entries also says False, and the caller then looks entry by entry)."""
    r = np.concatenate([x.ravel() for x in arrays])
    return math.isfinite(float(r @ r))


def data_valid(pb: QPProblem, rows: StackedRows) -> bool:
    """Every entry finite, l ≤ u, positive masses, no NaN limit (the reference of the compiled
    `qp_data_valid`; an overflow of huge finite entries says False here, and invalid_data then
    looks entry by entry)."""
    gap = pb.joint_upper - pb.joint_lower     # NaN (a NaN bound), < 0 (l > u)
    return bool(_finite(pb.M, pb.b, pb.J, pb.task_bias, pb.task_acceleration, pb.qd, pb.torque_limit,
                        rows.G, rows.a) and gap.min(initial=0.0) >= 0.0
                and rows.mass.min(initial=1.0) > 0.0 and not np.isnan(rows.E).any())


def invalid_data(pb: QPProblem, stacked: StackedRows | None = None, valid=data_valid) -> str | None:
    """Why this tick's QP data cannot be handed to a solver (None: it can). `valid`: the fast
    test (data_valid, or the compiled kernel's)."""
    rows = stacked if stacked is not None else StackedRows.of(pb.energy_rows, len(pb.b))
    if valid(pb, rows):
        return None
    for name in ("M", "b", "J", "task_bias", "task_acceleration", "qd", "torque_limit"):
        if not np.all(np.isfinite(getattr(pb, name))):
            return f"non-finite {name}"
    if np.any(np.isnan(pb.joint_lower)) or np.any(np.isnan(pb.joint_upper)):
        return "NaN joint bounds"
    if np.any(pb.joint_lower > pb.joint_upper):
        j = int(np.argmax(pb.joint_lower - pb.joint_upper))
        return f"joint {j + 1}: q̈ lower bound {pb.joint_lower[j]:.4g} > upper {pb.joint_upper[j]:.4g}"
    bad = ~(np.all(np.isfinite(rows.G), axis=1) & np.isfinite(rows.a)
            & (rows.mass > 0) & ~np.isnan(rows.E))
    if bad.any():
        return f"energy row {int(np.argmax(bad))}: non-finite data"
    return None


class TorqueQP:
    """The torque QP for n joints and m energy rows, OSQP set up once and warm-started each tick.

    Outcomes (failsafe.Outcome), each verified against this tick's data:
      SOLVED   the full QP, every row met (`verify`);
      RELAXED  the rows cannot all be met; torque limits stay hard and the rest is met in
               priority order, joint limits before energy before task: each row relaxed by
               its own least violation, level by level (relaxation.py, DAQP whatever the
               backend), then the task QP on the relaxed bounds;
      FALLBACK nothing above could be verified (or the data was invalid): the brake law.
    The violation left at the returned τ is reported per row (joint_slack, energy_slack).
    """

    def __init__(self, n: int, m: int, dt: float, indicator: str = "signed",
                 eps_abs: float = 1e-7, eps_rel: float = 1e-7, max_iter: int = 20000,
                 polish: bool = True, max_linearisations: int = 20,
                 linearisation_tolerance_J: float = 1e-7, torque_margin_N_m: float = 1e-7,
                 backend: str = "osqp", kernels: str = "python"):
        self.n, self.m, self.dt, self.indicator = n, m, dt, indicator
        self.signed = indicator == "signed"
        self.kernels = load_kernels(kernels)
        self.formulation = _Formulation(n, m, dt, indicator, eps_abs, eps_rel, max_iter, polish,
                                        max_linearisations, linearisation_tolerance_J,
                                        torque_margin_N_m, backend, self.kernels)
        self._no_slack = np.zeros(m)
        self._no_slack.flags.writeable = False

    def energy_values(self, pb, qdd):
        return energy_excess(pb.energy_rows, qdd, self.dt, self.signed)

    def solve(self, pb: QPProblem, w: QPWeights) -> QPResult:
        if len(pb.energy_rows) != self.m:
            raise ValueError(f"expected {self.m} energy rows, got {len(pb.energy_rows)}")
        t0 = time.perf_counter()
        self.formulation.backend_time_s = 0.0     # summed over this tick's backend calls
        rows = StackedRows.of(pb.energy_rows, self.n)
        bad = invalid_data(pb, rows, self.kernels.data_valid)
        if bad is not None:
            return self._fallback(pb, f"invalid QP data ({bad})", 0, 0, t0)
        f = self.formulation
        tau, iters, passes, status, checked = self._verified_pass(pb, w, rows, self.signed)
        if tau is not None:
            qdd, joint, energy, torque = checked
            if _meets(pb.joint_lower, pb.joint_upper, joint, energy, torque):
                return QPResult(tau, qdd, Outcome.SOLVED, status, iters, passes,
                                time.perf_counter() - t0, joint, self._no_slack, f.torque_projection)
            status = f"{status}, not verified (joint {joint.max():.2e}, energy {energy.max(initial=0):.2e} J)"
        return self._relaxed(pb, w, rows, status, iters, passes, t0)

    def _verified_pass(self, pb: QPProblem, w: QPWeights, rows: StackedRows, signed: bool):
        """The QP on `pb`'s bounds and `rows`, and the verification of its τ against them (`signed`:
        the signed rows, else the unsigned indicator's): (τ or None, iterations, passes, status,
        (q̈, joint, energy, torque excess) or None). Signed with DAQP: one pass, verified in the same call."""
        f = self.formulation
        if self.signed and f.backend == "daqp":    # its verification is the signed one
            return self.kernels.daqp_signed(f, pb, w, rows)
        tau, iters, passes, status = f.solve(pb, w, rows)
        return tau, iters, passes, status, None if tau is None else self.kernels.verify(pb, tau, self.dt, signed, rows)

    def _relaxed(self, pb: QPProblem, w: QPWeights, rows: StackedRows, status, iters, passes, t0) -> QPResult:
        """The rows conflict: each relaxed by its least violation, level by level (relaxation.py),
        then the task QP on the relaxed bounds; its τ is verified against them (else the slack
        stage's own point, which meets them, is used)."""
        act = np.flatnonzero(rows.active)
        M_inv = np.linalg.inv(pb.M)
        v_max = max_approach_speed(rows.E[act], rows.mass[act])
        rel = relax(M_inv, pb.b, pb.torque_limit, self.dt, pb.joint_lower, pb.joint_upper,
                    rows.G[act], rows.a[act], v_max)
        if rel is None:
            return self._fallback(pb, f"{status} -> the joint rows conflict with the torque box beyond repair",
                                  iters, passes, t0)
        iters += rel.iterations
        E = rows.E.copy()
        E[act] = signed_indicator(rows.mass[act], rel.speed_bound)
        relaxed_rows = rows.replace(E=E)
        relaxed_pb = dataclasses.replace(pb, joint_lower=rel.joint_lower, joint_upper=rel.joint_upper)
        how = rel.describe()
        tau, it, p2, st2, checked = self._verified_pass(relaxed_pb, w, relaxed_rows, True)   # relaxed rows: signed
        iters, passes = iters + it, passes + p2
        slack_point = np.clip(rel.u * pb.torque_limit, -pb.torque_limit, pb.torque_limit)
        for k, candidate in enumerate((tau, slack_point)):
            if candidate is None:
                continue
            if k:
                checked = self.kernels.verify(relaxed_pb, candidate, self.dt, True, relaxed_rows)
            _, jr, er, tr = checked
            if _meets(rel.joint_lower, rel.joint_upper, jr, er, tr):
                qdd, joint, energy, _ = self.kernels.verify(pb, candidate, self.dt, self.signed, rows)
                if k:
                    how += f" (task stage: {st2}, not verified; the slack stage's torque)"
                return QPResult(candidate, qdd, Outcome.RELAXED, f"{status} -> {how}", iters, passes,
                                time.perf_counter() - t0, joint, energy, 0.0)
        return self._fallback(pb, f"{status} -> {how}: no verified torque", iters, passes, t0)

    def _fallback(self, pb: QPProblem, status, iters, passes, t0) -> QPResult:
        """The brake law; the solvers are rebuilt from scratch next tick."""
        if np.all(np.isfinite(pb.M)) and np.all(np.isfinite(pb.b)) and np.all(np.isfinite(pb.qd)):
            tau = brake_torque(pb.M, pb.b, pb.qd, pb.brake_gain_1_s, pb.torque_limit)
            qdd, joint, energy, _ = verify(pb, tau, self.dt, self.signed)
        else:  # cannot happen for a finite state; kept so that the answer is never NaN
            tau = np.zeros(self.n)
            qdd, joint, energy = np.zeros(self.n), np.full(self.n, np.nan), np.full(self.m, np.nan)
        self.formulation.reset()
        return QPResult(tau, qdd, Outcome.FALLBACK, f"fallback brake: {status}", iters, passes,
                        time.perf_counter() - t0, joint, energy, 0.0)


def _checked_update(solver, **data) -> bool:
    """OSQP update with its return codes checked (osqp.OSQP.update drops them)."""
    ext = getattr(solver, "_solver", None)
    if ext is None:  # another osqp wrapper: trust its own checks
        solver.update(**data)
        return True
    q, l, u = data.get("q"), data.get("l"), data.get("u")
    l = None if l is None else np.maximum(l, -_OSQP_INFTY)
    u = None if u is None else np.minimum(u, _OSQP_INFTY)
    if ext.update_data_vec(q=q, l=l, u=u) != 0:
        return False
    if "Ax" in data and ext.update_data_mat(P_x=None, P_i=None, A_x=data["Ax"], A_i=None) != 0:
        return False
    return True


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
                 linearisation_tolerance_J: float, torque_margin_N_m: float, backend: str = "osqp",
                 kernels: Kernels | None = None):
        if indicator not in ("signed", "unsigned"):
            raise ValueError(f"indicator must be 'signed' or 'unsigned', got '{indicator}'")
        if backend not in BACKENDS:
            raise ValueError(f"solver backend must be one of {BACKENDS}, got '{backend}'")
        self.backend = backend
        self._sense = np.zeros(2 * n + m, dtype=np.intc)   # DAQP: two-sided inequality rows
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
        self._c = np.zeros(self.nx)
        self._ones = np.ones(m)
        self.backend_time_s = 0.0
        self.unpolished = 0      # OSQP answers whose polishing failed (then solved by DAQP)
        self._eye = np.eye(n)
        self._l = np.full(self.nc, -INF)
        self._u = np.full(self.nc, INF)
        self._l[self.r_z] = self._u[self.r_z] = 0.0
        self.kernels = kernels or load_kernels("python")
        self._T_buf = np.zeros((n, n))            # the compiled assembly's T
        self._Ad_buf = np.zeros(len(rows))        # ... and its A data in CSC order
        self._T, self._Ad = self._T_buf, self._Ad_buf

    def _cost(self, pb: QPProblem, w: QPWeights):
        """H and c of the q̈ block of ½q̈ᵀHq̈ + cᵀq̈ (the task, ε and damping terms of eq. 16)."""
        QtJ = w.task[:, None] * pb.J
        MQr = pb.M * w.torque[None, :]  # M Q_r (M symmetric)
        H = pb.J.T @ QtJ + w.epsilon * (MQr @ pb.M) + w.damping_weight * self._eye
        c = (-QtJ.T @ (pb.task_acceleration - pb.task_bias) + w.epsilon * (MQr @ pb.b)
             + w.damping_weight * w.damping_gain * pb.qd)
        if pb.posture_acceleration is not None:
            c = c - w.damping_weight * pb.posture_acceleration
        if pb.continuity_weight > 0.0 and pb.torque_previous is not None:
            # takeover of an arm already under torque: s‖M q̈ + b − τ_prev‖² (controller.takeover_weight)
            s = pb.continuity_weight
            H = H + s * (pb.M @ pb.M)
            c = c + s * (pb.M @ (pb.b - pb.torque_previous))
        return H, c

    def _energy_bounds(self, rows: StackedRows, use: np.ndarray, qdd_lin: np.ndarray | None):
        """(σ, u) per row of σ gᵀq̈ ≤ u; u = +inf where a row is not used at this iterate.

        Signed (and linear) rows are exact. Unsigned S = ½ m v² (eq. 3) is convex in q̈; so is
        √S = √(m/2)|v|, a norm of an affine map. Linearising √S at the iterate instead of S gives
        sign(v0)·v ≤ √(2E/m): exact along v, so passes settle in 1-3 instead of halving v per
        pass when E = 0."""
        sigma = self._ones
        if self.indicator == "signed":
            return sigma, rows.upper(self.dt)     # every row exact; inactive ones +inf
        exact = rows.linear
        u = np.where(use & exact, rows.upper(self.dt), INF)
        lin = use & ~exact
        if qdd_lin is not None and lin.any():
            v0 = rows.a + self.dt * (rows.G @ qdd_lin)
            lin &= v0 != 0.0
            sigma = np.where(lin & (v0 < 0.0), -1.0, 1.0)
            v_bound = max_approach_speed(np.maximum(np.where(lin, rows.E, 0.0), 0.0), rows.mass)
            u = np.where(lin, (v_bound - sigma * rows.a) / self.dt, u)
        return sigma, u

    def reset(self):
        self._solver = None

    def solve(self, pb: QPProblem, w: QPWeights, rows: StackedRows | None = None):
        """(τ or None, iterations, passes, status) of the QP; τ still to be verified by the caller."""
        n = self.n
        rows = rows if rows is not None else StackedRows.of(pb.energy_rows, n)
        self.torque_projection = 0.0
        use = rows.active & (rows.linear | (self.indicator == "signed"))
        sigma, u_E = self._energy_bounds(rows, use, None)
        code = self.kernels.assemble(self, pb, w, rows, u_E)
        if code == NOT_POSITIVE_DEFINITE:
            return None, 0, 0, NOT_POSITIVE_DEFINITE_STATUS
        T, c, l, u, Aq = self._T, self._c, self._l, self._u, self._Aq
        iters, passes = 0, 0
        qdd = None
        while True:
            passes += 1
            if passes > 1:       # a linearisation pass: the energy rows changed
                Aq[self.r_tau:self.r_E] = pb.M
                np.matmul(Aq, T, out=self._A[:, :n])
                self._Ad = self._A[self._A_idx]
                code = ASSEMBLED if (_finite(self._Ad, c) and (u - l).min() >= 0.0) else INVALID
            Ad = self._Ad
            if code == INVALID:
                self._solver = None
                return None, iters, passes, INVALID_STATUS
            t_b = time.perf_counter()
            if self.backend == "daqp":
                x, info_iter, status = self._daqp(c, l, u)
                self.backend_time_s += time.perf_counter() - t_b
                iters += info_iter
                if x is None:
                    return None, iters, passes, status
                qdd = T @ x
            else:
                x, info_iter, status = self._osqp(Ad, c, l, u)
                unpolished = x is not None and self._ext.info.status_polish != 1
                if x is None or unpolished:
                    # OSQP gave no answer (infeasible, inaccurate, out of iterations: ADMM's
                    # verdicts, not proofs), or one that meets the rows to its tolerance only
                    # (polishing, the exact active set, failed): the same QP by DAQP, exact
                    self.unpolished += unpolished
                    xd, it_d, st_d = self._daqp(c, l, u)
                    if xd is not None or x is None:
                        x, info_iter = (None if xd is None else np.append(xd, 0.0)), info_iter + it_d
                        status = f"{status}{', unpolished' if unpolished else ''} -> {st_d}"
                self.backend_time_s += time.perf_counter() - t_b
                iters += info_iter
                if x is None:
                    return None, iters, passes, status
                qdd = T @ x[:n]
            if self.indicator == "signed" or rows.linear.all() or passes >= self.max_linearisations:
                break
            redo = rows.excess(qdd, self.dt, False) > self.tol_J
            if not redo.any():
                break
            use |= redo
            sigma, u[self.r_E:self.r_z] = self._energy_bounds(rows, use, qdd)
            Aq[self.r_E:self.r_z] = sigma[:, None] * rows.G
        tau_raw = pb.M @ qdd + pb.b
        tau = np.minimum(np.maximum(tau_raw, -pb.torque_limit), pb.torque_limit)
        self.torque_projection = float(np.abs(tau_raw - tau).max())
        if passes >= self.max_linearisations and self.indicator == "unsigned":
            status = f"{status}, {passes} linearisation passes"
        return tau, iters, passes, status

    def _daqp(self, c, l, u):
        """(y or None, iterations, status): DAQP on the whitened QP (cost ½‖y‖² + cᵀy, no z)."""
        r = self.r_z
        return daqp_solve(self._eye, c[:self.n], self._A[:r, :self.n], l[:r], u[:r], self._sense)

    def _osqp(self, Ad, c, l, u):
        """(x or None, iterations, status): OSQP, set up once, then updated and warm-started."""
        if self._solver is None:
            self._solver = osqp.OSQP()
            self._solver.setup(self._P, c, sp.csc_matrix((Ad, self._A_idx), shape=self._A.shape),
                               l, u, **self._settings)
            self._ext = self._solver._solver
        elif not _checked_update(self._solver, q=c, Ax=Ad, l=l, u=u):
            self._solver = None
            return None, 0, "OSQP rejected the update"
        ext = self._ext
        ext.solve()
        info = ext.info
        x = ext.solution.x
        if info.status_val != _SOLVED or not _finite(x):
            return None, info.iter, f"OSQP: {info.status}"
        return x, info.iter, info.status


# -- the kernels: the tick's arithmetic stages, in Python (the reference) or compiled --------------
def assemble(f: _Formulation, pb: QPProblem, w: QPWeights, rows: StackedRows, u_energy: np.ndarray) -> int:
    """The whitened QP of one tick into f's buffers: T (q̈ = T y, H = LLᵀ, T = L⁻ᵀ), c, A and its
    CSC data Ad, l and u (u_energy: the energy rows' upper bounds). ASSEMBLED, NOT_POSITIVE_DEFINITE
    (the cost), or INVALID (non-finite data, or l > u)."""
    n = f.n
    H, c_q = f._cost(pb, w)
    L, info = lapack.dpotrf(H, lower=1)   # H = L Lᵀ (other triangle zeroed)
    if info != 0:
        return NOT_POSITIVE_DEFINITE
    Li, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        return NOT_POSITIVE_DEFINITE
    T = f._T = Li.T
    c = f._c
    c[:n] = T.T @ c_q
    Aq = f._Aq
    Aq[f.r_tau:f.r_E] = pb.M
    l, u = f._l, f._u
    l[:n] = pb.joint_lower
    u[:n] = pb.joint_upper
    tl = pb.torque_limit - f.torque_margin
    l[f.r_tau:f.r_E] = -tl - pb.b
    u[f.r_tau:f.r_E] = tl - pb.b
    u[f.r_E:f.r_z] = u_energy
    Aq[f.r_E:f.r_z] = rows.G
    np.matmul(Aq, T, out=f._A[:, :n])
    f._Ad = f._A[f._A_idx]
    return ASSEMBLED if (_finite(f._Ad, c) and (u - l).min() >= 0.0) else INVALID


@dataclass(frozen=True)
class Kernels:
    """The tick's arithmetic stages with one signature each, whatever their implementation."""

    name: str
    joint_acceleration_bounds: object   # as joint_acceleration_bounds
    data_valid: object                  # as data_valid
    assemble: object                    # as assemble
    verify: object                      # as verify
    point_pairs: object                 # as safety.point_pairs
    daqp_signed: object                 # as daqp_signed
    arm_stage: object                   # as safety.arm_stage
    estimate_tracks: object             # as tracks.estimate_tracks
    task_errors: object                 # as task.task_errors
    task_acceleration: object           # as task.task_acceleration
    observer_step: object               # as momentum_observer.observer_step
    leg_reference: object               # as trajectory.leg_reference
    cartesian_energy: object            # as dynamics.cartesian_energy, K points (K, 3, n)
    conservative_rows: object           # as safety.cartesian_energy_row_arrays


def daqp_signed(f: _Formulation, pb: QPProblem, w: QPWeights, rows: StackedRows):
    """The signed QP by DAQP (one pass) and the verification of its τ: (τ or None, iterations,
    passes, status, (q̈, joint, energy, torque excess) or None). The reference of the compiled
    kernel, which does it all in one call."""
    tau, iters, passes, status = f.solve(pb, w, rows)
    return tau, iters, passes, status, None if tau is None else verify(pb, tau, f.dt, True, rows)


PYTHON_KERNELS = Kernels("python", joint_acceleration_bounds, data_valid, assemble, verify, point_pairs, daqp_signed,
                         arm_stage, estimate_tracks, task_errors, task_acceleration, observer_step, leg_reference,
                         cartesian_energy, cartesian_energy_row_arrays)


def load_kernels(name: str) -> Kernels:
    """`python` (the Python functions, the reference) or `compiled` (src/tick_kernels.cpp, and
    src/arm_model.cpp's task kernels: the same arithmetic in C++ with Eigen; test_kernels and
    test_task hold them equal)."""
    if name == "python":
        return PYTHON_KERNELS
    if name != "compiled":
        raise ValueError(f"tick kernels must be one of {KERNELS}, got '{name}'")
    try:
        from . import _tick_kernels as ck  # noqa: PLC0415
    except ImportError as e:
        raise RuntimeError(f"solver.kernels is 'compiled' but the extension energy_safety_controller._tick_kernels "
                           f"is not built ({e}); build the package (make install, colcon build) or set "
                           "solver.kernels: python") from None
    try:
        from . import _arm_model as am  # noqa: PLC0415 - the task's kernels
    except ImportError as e:
        raise RuntimeError(f"solver.kernels is 'compiled' but the compiled model stage energy_safety_controller._arm_model "
                           f"is not built ({e}); build the package (make install, colcon build) or set "
                           "solver.kernels: python") from None
    return Kernels("compiled", partial(_compiled_joint_bounds, ck), partial(_compiled_data_valid, ck),
                   partial(_compiled_assemble, ck), partial(_compiled_verify, ck), partial(_compiled_point_pairs, ck),
                   partial(_compiled_daqp_signed, ck), partial(_compiled_arm_stage, ck), ck.estimate_tracks,
                   am.task_errors, am.task_acceleration, ck.observer_step, am.leg_reference,
                   partial(_compiled_cartesian_energy, ck), partial(_compiled_conservative_rows, ck))


def _compiled_joint_bounds(ck, q, qd, dt, q_lower, q_upper, qd_limit, braking_acceleration):
    a = braking_acceleration
    if np.ndim(a) == 0:
        a = np.full(len(q), float(a))
    return ck.joint_acceleration_bounds(q, qd, dt, q_lower, q_upper, qd_limit, a)


def _compiled_data_valid(ck, pb: QPProblem, rows: StackedRows) -> bool:
    return ck.qp_data_valid(pb.M, pb.b, pb.J, pb.task_bias, pb.task_acceleration, pb.qd, pb.torque_limit,
                            rows.G, rows.a, pb.joint_lower, pb.joint_upper, rows.mass, rows.E)


def _compiled_assemble(ck, f: _Formulation, pb: QPProblem, w: QPWeights, rows: StackedRows, u_energy) -> int:
    f._T, f._Ad = f._T_buf, f._Ad_buf
    return ck.assemble(pb.M, pb.b, pb.J, pb.task_bias, pb.task_acceleration, pb.qd, w.task, w.epsilon,
                       w.torque, w.damping_weight, w.damping_gain, pb.posture_acceleration,
                       pb.continuity_weight, pb.torque_previous, pb.joint_lower, pb.joint_upper,
                       pb.torque_limit, f.torque_margin, rows.G, u_energy,
                       f._T_buf, f._c, f._A, f._Ad_buf, f._l, f._u)


def _compiled_daqp_signed(ck, f: _Formulation, pb: QPProblem, w: QPWeights, rows: StackedRows):
    f._T, f._Ad = f._T_buf, f._Ad_buf
    f.torque_projection = 0.0
    code, flag, iters, backend_s, tau, projection, qdd, joint, energy, torque = ck.daqp_signed(
        pb.M, pb.b, pb.J, pb.task_bias, pb.task_acceleration, pb.qd, w.task, w.epsilon, w.torque, w.damping_weight,
        w.damping_gain, pb.posture_acceleration, pb.continuity_weight, pb.torque_previous, pb.joint_lower,
        pb.joint_upper, pb.torque_limit, f.torque_margin, rows.G, rows.a, rows.mass, rows.E, rows.linear, f.dt,
        f._T_buf, f._c, f._A, f._Ad_buf, f._l, f._u, f._sense)
    f.backend_time_s += backend_s
    if code == NOT_POSITIVE_DEFINITE:
        return None, 0, 0, NOT_POSITIVE_DEFINITE_STATUS, None
    if code == INVALID:
        f._solver = None
        return None, 0, 1, INVALID_STATUS, None
    if tau is None:
        return None, iters, 1, daqp_failure(flag), None
    f.torque_projection = projection
    return tau, iters, 1, DAQP_SOLVED, (qdd, joint, energy, torque)


def _compiled_point_pairs(ck, p_now, J_now, p_hat, J_hat, qd, M, M_hat, centre_now, velocity_now, centre_next,
                          velocity_next, radius, speed_margin, position_margin, seen, live, lp, signed,
                          speed_margin_due, torque_limit, brake_decay, dt):
    n = len(qd)
    return ck.point_pairs(p_now, J_now.reshape(-1, n), p_hat, J_hat.reshape(-1, n), qd, M, M_hat, centre_now,
                          velocity_now, centre_next, velocity_next, radius, speed_margin, position_margin, seen, live,
                          lp.E_safe_J, lp.k_N, lp.d_safe_m, lp.d_max_m, signed, speed_margin_due, torque_limit,
                          brake_decay, dt, FLOOR_SLACK_M_S, AUTHORITY_M_S)


def _compiled_cartesian_energy(ck, M, J_linear, qd):
    J = np.asarray(J_linear, float)
    return ck.cartesian_energy(M, J.reshape(-1, J.shape[-1]), qd)


def _compiled_conservative_rows(ck, M, J_linear, qd, E_safe_J):
    J = np.asarray(J_linear, float)
    return ck.conservative_rows(M, J.reshape(-1, J.shape[-1]), qd, E_safe_J, np.asarray(CONSERVATIVE_SHARE, float))


def _compiled_arm_stage(ck, slots, parts, distance, on_part, normal, G, end_a, end_b, velocity_a, velocity_b,
                        position_margin, speed_margin, speed_margin_due, body_mass, E_safe_J, qd, M_hat, M, b,
                        torque_limit, lp, signed, brake_decay, dt, part_force_N, contact_distance_m, max_pairs,
                        max_force_rows):
    return ck.arm_stage(np.asarray(slots, np.int64), np.asarray(parts, np.int64), distance, on_part, normal, G,
                        end_a, end_b, velocity_a, velocity_b, position_margin, speed_margin, speed_margin_due,
                        body_mass, E_safe_J, qd, M_hat, M, b, torque_limit, lp.E_safe_J, lp.k_N, lp.d_safe_m,
                        lp.d_max_m, signed, brake_decay, dt, FLOOR_SLACK_M_S, AUTHORITY_M_S, part_force_N,
                        contact_distance_m, max_pairs, max_force_rows)


def _compiled_verify(ck, pb: QPProblem, tau: np.ndarray, dt: float, signed: bool, stacked: StackedRows | None = None):
    rows = stacked if stacked is not None else StackedRows.of(pb.energy_rows, len(pb.b))
    return ck.verify(pb.M, pb.b, pb.joint_lower, pb.joint_upper, pb.torque_limit, tau, rows.G, rows.a,
                     rows.mass, rows.E, rows.linear, dt, signed)
