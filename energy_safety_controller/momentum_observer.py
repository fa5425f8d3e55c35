"""The generalised-momentum observer (De Luca, Albu-Schäffer, Haddadin, Hirzinger, IROS 2006):
an estimate r of the external joint torque τ_ext from the applied torque and the state alone — no
acceleration, no M⁻¹.

Continuous: p = M(q)q̇, r = K_O [p − p(0) − ∫(τ + Cᵀq̇ − g + r) dt], so ṙ = K_O (τ_ext − r).

Discrete, exact for the plant's integrator (semi-implicit Euler, PyBullet's: M_k (q̇_{k+1} − q̇_k)
= δt (τ_k + τ_ext,k − b_k), q_{k+1} = q_k + δt q̇_{k+1}). Then
    p_{k+1} − p_k = δt (τ_k + τ_ext,k − b_k) + (M_{k+1} − M_k) q̇_{k+1},
the last term being the discrete (C + Cᵀ)q̇, and the observer integrates the same right-hand side
with r in place of τ_ext:
    I_{k+1} = I_k + δt (τ_k − b_k + r_k) + (M_{k+1} − M_k) q̇_{k+1},   r_{k+1} = K_O (p_{k+1} − p_0 − I_{k+1}),
so that r_{k+1} = r_k + K_O δt (τ_ext,k − r_k): a first-order filter of τ_ext with bandwidth K_O
(stable for K_O δt < 2; exact, without drift, when the model is the plant).
"""
from __future__ import annotations

import math

import numpy as np


def detection_delay_s(threshold, tau_ext, gain_1_s: float, dt: float | None = None) -> float:
    """Time for r to reach `threshold` under a constant τ_ext (same sign, |τ_ext| > threshold):
    −ln(1 − r_th/τ_ext)/K_O continuous; with `dt`, the discrete filter's step count times δt."""
    ratio = float(threshold) / float(tau_ext)
    if not 0.0 <= ratio < 1.0:
        return math.inf
    if dt is None:
        return -math.log(1.0 - ratio) / gain_1_s
    return math.ceil(math.log(1.0 - ratio) / math.log(1.0 - gain_1_s * dt) - 1e-9) * dt


class MomentumObserver:
    """r ≈ τ_ext [N·m], updated once per tick with the state's M, b, q̇ and the torque that the step
    into that state applied (the plant's: joint_states effort over ROS)."""

    def __init__(self, gain_1_s: float, dt: float):
        if not gain_1_s > 0.0 or not gain_1_s * dt < 2.0:
            raise ValueError(f"observer gain K_O = {gain_1_s} 1/s must be > 0 and < 2/δt = {2.0 / dt:g} 1/s")
        self.gain_1_s, self.dt = float(gain_1_s), float(dt)
        self.reset()

    def reset(self) -> None:
        self.residual = None          # r [N·m]; None before the first state
        self._p0 = self._integral = self._M = self._b = None

    def update(self, M: np.ndarray, b: np.ndarray, qd: np.ndarray, tau_applied: np.ndarray | None,
               step=None) -> np.ndarray:
        """The residual at this state. `tau_applied`: the torque applied by the step that led here
        (ignored at the first state, which starts the observer with r = 0); `step`: observer_step
        or its compiled kernel (None: observer_step)."""
        M, b, qd = np.asarray(M, float), np.asarray(b, float), np.asarray(qd, float)
        if self.residual is None:
            self._p0, self._integral = M @ qd, np.zeros(len(qd))
            self.residual = np.zeros(len(qd))
        else:
            self._integral, self.residual = (step or observer_step)(
                M, self._M, self._b, qd, np.asarray(tau_applied, float), self.residual, self._integral, self._p0,
                self.gain_1_s, self.dt)
        self._M, self._b = M, b
        return self.residual


def observer_step(M, M_prev, b_prev, qd, tau, residual, integral, p0, gain_1_s: float, dt: float):
    """One step of the discrete observer (the module's equations): (I_{k+1}, r_{k+1}) from the
    state's M and q̇, the previous state's M and b, the torque applied between them, r_k, I_k and
    p_0 = M_0 q̇_0. The reference of the compiled kernel (tick_kernels.observer_step)."""
    integral = integral + (dt * (tau - b_prev + residual) + (M - M_prev) @ qd)
    return integral, gain_1_s * (M @ qd - p0 - integral)
