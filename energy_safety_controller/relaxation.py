"""An infeasible tick's rows, relaxed level by level, each row by its least violation.

Priorities: torque > joint limits > energy > task. In u = τ/τmax (the torque box |u| ≤ 1, always
hard) every row is linear, through q̈ = M⁻¹(S u − b) with S = diag(τmax):
  joint rows   q̇' = q̇ + δt q̈ within the q̈ box times δt [rad/s];
  energy rows  v' = a + δt gᵀq̈ ≤ v_max [m/s], the signed (exact) form.
At a level, one slack s ≥ 0 per row, in the row's own speed unit, minimises ½‖s‖² with every
level above held at its relaxed bounds (a lexicographic, elastic solve; DAQP, exact):
  1. the joint rows, only where they conflict with the torque box;
  2. the energy rows that no torque within the box can meet (their least value over the box is
     above their bound) get slacks; every other energy row is held exactly. Only if these
     conflict among themselves does every energy row get a slack (`conflicting`).
The task is then solved on the relaxed bounds (qp.TorqueQP). No row is widened by a factor
shared with another row.
"""
from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np

DAQP_INFTY = 1e30
DAQP_FLAGS = {1: "optimal", 2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
              -4: "iteration limit", -5: "non-convex", -6: "initial working set overdetermined"}
REGULARISATION = 1e-9   # ½ε‖u‖² makes the slack QP strictly convex; it moves s by ~ε
RETRY_REGULARISATION = 1e-8  # where DAQP calls level 2's hard rows infeasible at ε: it can be wrong
                             # (TEST_SEED=11: a hard set with 1.3e-4 m/s of room), so ask again
SLACK_PRIMAL_TOL = 1e-9  # DAQP's primal tolerance in the slack stage (its default, 1e-6, let the
                        # stage's point miss its rows by up to 1e-6 m/s, over the verification's 1e-6 J)
SLACK_MARGIN = 1e-9     # a relaxed row's bound: v_max + s + margin·max(1, |v_max|), so that the
                        # task stage is not infeasible by round-off where relaxed rows meet


DAQP_SOLVED = "solved (DAQP)"


def daqp_failure(flag: int) -> str:
    """The status of a DAQP exit that gave no solution."""
    return f"DAQP: exit flag {flag} ({DAQP_FLAGS.get(flag, 'unknown')})"


def daqp_solve(H, f, A, lower, upper, sense=None, primal_tol=1e-6):
    """(x or None, iterations, status) of min ½xᵀHx + fᵀx, lower ≤ [x; A x] ≤ upper (bounds on x
    first where lower/upper are longer than A), infinities clamped to DAQP_INFTY."""
    if sense is None:
        sense = np.zeros(len(upper), dtype=np.intc)
    x, _, flag, info = daqp.solve(H, f, A, np.minimum(upper, DAQP_INFTY), np.maximum(lower, -DAQP_INFTY), sense,
                                  primal_tol=primal_tol)
    iters = int(info.get("iterations", 0))
    if flag != 1 or not np.all(np.isfinite(x)):
        return None, iters, daqp_failure(flag)
    return x, iters, DAQP_SOLVED


def least_violation(hard_A, hard_b, soft_A, soft_b, regularisation: float = REGULARISATION):
    """(u, s, iterations) of min ½‖s‖² + ½ε‖u‖² s.t. |u| ≤ 1, hard_A u ≤ hard_b,
    soft_A u − s ≤ soft_b, s ≥ 0; None if DAQP finds the hard rows in conflict."""
    n = hard_A.shape[1]
    m, h = len(soft_b), len(hard_b)
    H = np.diag(np.concatenate([np.full(n, regularisation), np.ones(m)]))
    A = np.zeros((h + m, n + m))
    A[:h, :n], A[h:, :n] = hard_A, soft_A
    A[h:, n:] = -np.eye(m)
    upper = np.concatenate([np.ones(n), np.full(m, np.inf), hard_b, soft_b])
    lower = np.concatenate([-np.ones(n), np.zeros(m), np.full(h + m, -np.inf)])
    x, iters, _ = daqp_solve(H, np.zeros(n + m), A, lower, upper, primal_tol=SLACK_PRIMAL_TOL)
    if x is None:
        return None
    return x[:n], np.maximum(x[n:], 0.0), iters


@dataclass
class Relaxation:
    """The relaxed bounds of one tick and how they came about."""

    joint_lower: np.ndarray    # q̈ box, each side widened by its own least violation / δt
    joint_upper: np.ndarray
    speed_bound: np.ndarray    # per energy row (active ones), v_max + s (+ margin where s > 0)
    energy_slack: np.ndarray   # s per energy row [m/s], 0 for the rows held exactly
    joint_slack: np.ndarray    # s per joint [rad/s] (the larger of its two sides)
    impossible: np.ndarray     # energy rows no torque within the box can meet
    conflicting: bool          # the energy rows that can be met conflict: all got slacks
    u: np.ndarray              # the last level's point, τ/τmax: meets every relaxed bound
    iterations: int

    def describe(self) -> str:
        parts = []
        if np.any(self.joint_slack > 0):
            parts.append(f"{int(np.sum(self.joint_slack > 0))} joint rows")
        k = int(np.sum(self.energy_slack > 0))
        if k:
            parts.append(f"{k} energy rows ({int(np.sum(self.impossible))} beyond the torque box"
                         + (", the others in conflict" if self.conflicting else "") + ")")
        return "relaxed by least violation: " + (", ".join(parts) or "nothing (met at the box's edge)")


def relax(M_inv, b, torque_limit, dt, joint_lower, joint_upper, G, a, v_max) -> Relaxation | None:
    """The relaxed bounds (module doc). G (m, n), a, v_max (m,): the active energy rows."""
    n = len(b)
    S = torque_limit
    drift = M_inv @ b
    AJ = dt * M_inv * S[None, :]
    A_joint = np.vstack([AJ, -AJ])
    b_joint = np.concatenate([dt * (joint_upper + drift), -dt * (joint_lower + drift)])
    GM = G @ M_inv
    AE = dt * GM * S[None, :]
    bE = v_max - a + dt * (GM @ b)
    impossible = -np.abs(AE).sum(axis=1) > bE
    iters = 0
    s_joint = np.zeros(2 * n)
    conflicting = False

    def impossible_rows_only(b_joint):   # level 2: slacks on the impossible rows, the others exact
        args = (np.vstack([A_joint, AE[~impossible]]), np.concatenate([b_joint, bE[~impossible]]),
                AE[impossible], bE[impossible])
        return least_violation(*args) or least_violation(*args, regularisation=RETRY_REGULARISATION)

    out = impossible_rows_only(b_joint)
    if out is None:    # the joint rows conflict with the torque box, or energy rows with each other
        joint = least_violation(np.zeros((0, n)), np.zeros(0), A_joint, b_joint)
        if joint is None:
            return None
        s_joint = joint[1]
        iters += joint[2]
        b_joint = b_joint + np.where(s_joint > 0, s_joint + SLACK_MARGIN * np.maximum(1.0, np.abs(b_joint)), 0.0)
        if np.any(s_joint > 0):
            out = impossible_rows_only(b_joint)
        if out is None:
            conflicting = True
            out = least_violation(A_joint, b_joint, AE, bE)
            if out is None:
                return None
    u, s, it = out
    iters += it
    s_energy = np.zeros(len(bE))
    s_energy[impossible if not conflicting else slice(None)] = s
    widen = np.where(s_energy > 0, s_energy + SLACK_MARGIN * np.maximum(1.0, np.abs(v_max)), 0.0)
    # the joint box back from the (relaxed) rows: upper = b/δt − M⁻¹b, lower likewise
    upper_J = np.where(s_joint[:n] > 0, b_joint[:n] / dt - drift, joint_upper)
    lower_J = np.where(s_joint[n:] > 0, -b_joint[n:] / dt - drift, joint_lower)
    return Relaxation(lower_J, upper_J, v_max + widen, s_energy, np.maximum(s_joint[:n], s_joint[n:]),
                      impossible, conflicting, u, iters)
