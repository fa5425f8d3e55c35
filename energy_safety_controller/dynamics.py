"""Rigid-body dynamics of the arm (Pinocchio): M, b, J, J̇q̇ and equivalent mass."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass
class FrameKinematics:
    """A point of a frame: world position/orientation, 6D Jacobian and J̇q̇ (linear first)."""

    position: np.ndarray  # (3,) m, world
    rotation: np.ndarray  # (3, 3) world_R_frame
    jacobian: np.ndarray  # (6, n) [m/rad; 1]
    bias_acceleration: np.ndarray  # (6,) J̇q̇, classical, [m/s², rad/s²]

    @property
    def linear_velocity_jacobian(self) -> np.ndarray:
        return self.jacobian[:3]


class RobotModel:
    """Pinocchio model of a fixed-base serial arm loaded from a URDF."""

    def __init__(self, urdf_path: str, joint_names: list[str] | None = None):
        self.model = pin.buildModelFromUrdf(str(urdf_path))
        self.data = self.model.createData()
        self.nv = self.model.nv
        names = list(self.model.names)[1:]
        if joint_names is not None and list(joint_names) != names:
            raise ValueError(
                f"joint_names {list(joint_names)} do not match the URDF's joint order {names}")
        self.joint_names = names
        self.position_lower = self.model.lowerPositionLimit.copy()
        self.position_upper = self.model.upperPositionLimit.copy()
        self.velocity_limit = self.model.velocityLimit.copy()
        self.torque_limit = self.model.effortLimit.copy()
        if np.any(self.torque_limit <= 0) or np.any(self.velocity_limit <= 0):
            raise ValueError(f"{urdf_path}: every joint needs positive velocity and effort limits")
        self._zero = np.zeros(self.nv)
        il = np.tril_indices(self.nv, -1)   # flat indices: M's lower triangle from its upper
        self._lower = np.ravel_multi_index(il, (self.nv, self.nv))
        self._upper = np.ravel_multi_index(il[::-1], (self.nv, self.nv))

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise ValueError(f"frame '{name}' is not in the URDF; frames: "
                             f"{[f.name for f in self.model.frames]}")
        return self.model.getFrameId(name)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        M = pin.crba(self.model, self.data, q).copy()   # upper triangle filled
        f = M.ravel()
        f[self._lower] = f[self._upper]
        return M

    def state_terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One pass at (q, q̇): M(q) and b(q, q̇), then everything update() computes."""
        M = self.mass_matrix(q)
        b = pin.nonLinearEffects(self.model, self.data, q, qd).copy()
        self.update(q, qd)
        return M, b

    def predicted_terms(self, q: np.ndarray) -> np.ndarray:
        """At a predicted configuration: placements and joint Jacobians (no velocities), and M."""
        M = self.mass_matrix(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return M

    def nonlinear_effects(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """b(q, q̇): gravity, Coriolis and centrifugal generalised forces [N·m]."""
        return pin.nonLinearEffects(self.model, self.data, q, qd).copy()

    def update(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Kinematics (with zero q̈, so frame accelerations are J̇q̇) and Jacobians at (q, q̇)."""
        pin.forwardKinematics(self.model, self.data, q, qd, self._zero)
        pin.computeJointJacobians(self.model, self.data)   # from the placements just computed
        pin.updateFramePlacements(self.model, self.data)

    def frame_kinematics(self, frame_id: int, offset: np.ndarray | None = None) -> FrameKinematics:
        """Kinematics of point `offset` (in frame coordinates) of a frame; call update() first."""
        oMf = self.data.oMf[frame_id]
        J = pin.getFrameJacobian(self.model, self.data, frame_id, _LWA).copy()
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, frame_id, _LWA)
        a = np.concatenate([acc.linear, acc.angular])
        p = oMf.translation.copy()
        if offset is not None and (offset[0] or offset[1] or offset[2]):
            r = oMf.rotation @ offset
            w = pin.getFrameVelocity(self.model, self.data, frame_id, _LWA).angular
            J[:3] -= pin.skew(r) @ J[3:]
            W = pin.skew(w)
            a[:3] += pin.skew(a[3:]) @ r + W @ (W @ r)   # α×r + ω×(ω×r)
            p = p + r
        return FrameKinematics(p, oMf.rotation.copy(), J, a)

    def point_jacobian(self, frame_id: int, offset: np.ndarray | None = None):
        """(position, linear Jacobian (3, n)) of a frame's point from placements and joint
        Jacobians alone (predicted_terms is enough)."""
        oMf = self.data.oMf[frame_id]
        J = pin.getFrameJacobian(self.model, self.data, frame_id, _LWA)
        Jv = J[:3].copy()
        p = oMf.translation.copy()
        if offset is not None and (offset[0] or offset[1] or offset[2]):
            r = oMf.rotation @ offset
            Jv -= pin.skew(r) @ J[3:]
            p += r
        return p, Jv

    def point_velocity(self, frame_id: int, qd: np.ndarray, offset=None) -> np.ndarray:
        return self.frame_kinematics(frame_id, offset).jacobian[:3] @ qd


def solve_spd(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A⁻¹x for a symmetric positive-definite A (a mass matrix): LAPACK Cholesky, no numpy overhead."""
    c, info = lapack.dpotrf(A, lower=1, clean=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix not positive definite (dpotrf info {info})")
    return lapack.dpotrs(c, x, lower=1)[0]


MAX_MASS_KG = 1e12  # a point that cannot move along a direction presents this mass (not inf)


def equivalent_mass(M: np.ndarray, J_linear: np.ndarray, direction: np.ndarray) -> float:
    """m_eq = 1 / (nᵀ J M⁻¹ Jᵀ n): the mass the point presents along unit `direction` (eq. 2) [kg]."""
    return equivalent_mass_along(M, direction @ J_linear)


def equivalent_mass_along(M: np.ndarray, g: np.ndarray):
    """m_eq = 1 / (gᵀ M⁻¹ g) for g = Jᵀn (n,), or one per row of g (P, n) [kg]."""
    if g.ndim == 1:
        return 1.0 / max(float(g @ solve_spd(M, g)), 1.0 / MAX_MASS_KG)
    return 1.0 / np.maximum(np.vecdot(g, solve_spd(M, g.T).T), 1.0 / MAX_MASS_KG)


def cartesian_inertia_sqrt(M: np.ndarray, J_linear: np.ndarray) -> np.ndarray:
    """Λ^½ with Λ = (J M⁻¹ Jᵀ)⁻¹, the point's Cartesian inertia [√kg]; singular directions capped."""
    K = J_linear @ solve_spd(M, J_linear.T)
    k, U = np.linalg.eigh(0.5 * (K + K.T))
    return (U / np.sqrt(np.maximum(k, 1.0 / MAX_MASS_KG))) @ U.T


def cartesian_energy(M: np.ndarray, J_linear: np.ndarray, qd: np.ndarray) -> float:
    """½ vᵀΛv: the point's kinetic energy toward the worst direction, max over n of ½ m_eq(n)(nᵀv)² [J]."""
    w = cartesian_inertia_sqrt(M, J_linear) @ (J_linear @ qd)
    return 0.5 * float(w @ w)
