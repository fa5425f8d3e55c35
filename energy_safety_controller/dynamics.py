"""Rigid-body dynamics of the arm (Pinocchio): M, b, J, J̇q̇ and equivalent mass."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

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

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise ValueError(f"frame '{name}' is not in the URDF; frames: "
                             f"{[f.name for f in self.model.frames]}")
        return self.model.getFrameId(name)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def nonlinear_effects(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """b(q, q̇): gravity, Coriolis and centrifugal generalised forces [N·m]."""
        return pin.nonLinearEffects(self.model, self.data, q, qd).copy()

    def update(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Kinematics (with zero q̈, so frame accelerations are J̇q̇) and Jacobians at (q, q̇)."""
        pin.forwardKinematics(self.model, self.data, q, qd, np.zeros(self.nv))
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def frame_kinematics(self, frame_id: int, offset: np.ndarray | None = None) -> FrameKinematics:
        """Kinematics of point `offset` (in frame coordinates) of a frame; call update() first."""
        oMf = self.data.oMf[frame_id]
        J = pin.getFrameJacobian(self.model, self.data, frame_id, _LWA).copy()
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, frame_id, _LWA)
        a = np.concatenate([acc.linear, acc.angular])
        p = oMf.translation.copy()
        if offset is not None and np.any(offset):
            r = oMf.rotation @ offset
            w = pin.getFrameVelocity(self.model, self.data, frame_id, _LWA).angular
            J[:3] -= pin.skew(r) @ J[3:]
            a[:3] += np.cross(a[3:], r) + np.cross(w, np.cross(w, r))
            p = p + r
        return FrameKinematics(p, oMf.rotation.copy(), J, a)

    def point_velocity(self, frame_id: int, qd: np.ndarray, offset=None) -> np.ndarray:
        return self.frame_kinematics(frame_id, offset).jacobian[:3] @ qd


MAX_MASS_KG = 1e12  # a point that cannot move along a direction presents this mass (not inf)


def equivalent_mass(M: np.ndarray, J_linear: np.ndarray, direction: np.ndarray) -> float:
    """m_eq = 1 / (nᵀ J M⁻¹ Jᵀ n): the mass the point presents along unit `direction` (eq. 2) [kg]."""
    Jn = direction @ J_linear
    inv = float(Jn @ np.linalg.solve(M, Jn))
    return 1.0 / max(inv, 1.0 / MAX_MASS_KG)


def cartesian_inertia_sqrt(M: np.ndarray, J_linear: np.ndarray) -> np.ndarray:
    """Λ^½ with Λ = (J M⁻¹ Jᵀ)⁻¹, the point's Cartesian inertia [√kg]; singular directions capped."""
    K = J_linear @ np.linalg.solve(M, J_linear.T)
    k, U = np.linalg.eigh(0.5 * (K + K.T))
    return (U / np.sqrt(np.maximum(k, 1.0 / MAX_MASS_KG))) @ U.T


def cartesian_energy(M: np.ndarray, J_linear: np.ndarray, qd: np.ndarray) -> float:
    """½ vᵀΛv: the point's kinetic energy toward the worst direction, max over n of ½ m_eq(n)(nᵀv)² [J]."""
    w = cartesian_inertia_sqrt(M, J_linear) @ (J_linear @ qd)
    return 0.5 * float(w @ w)
