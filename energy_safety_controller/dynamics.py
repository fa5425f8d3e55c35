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
        w = pin.getFrameVelocity(self.model, self.data, frame_id, _LWA).angular if _is_offset(offset) else None
        return _offset_kinematics(oMf.translation.copy(), oMf.rotation.copy(), J, a, w, offset)

    def point_jacobian(self, frame_id: int, offset: np.ndarray | None = None):
        """(position, linear Jacobian (3, n)) of a frame's point from placements and joint
        Jacobians alone (predicted_terms is enough)."""
        oMf = self.data.oMf[frame_id]
        J = pin.getFrameJacobian(self.model, self.data, frame_id, _LWA)
        return _offset_point(oMf.translation.copy(), oMf.rotation, J, offset)

    def frame_position(self, frame_id: int) -> np.ndarray:
        """A frame's origin in the world (a copy); call update() or predicted_terms() first."""
        return self.data.oMf[frame_id].translation.copy()

    def point_velocity(self, frame_id: int, qd: np.ndarray, offset=None) -> np.ndarray:
        return self.frame_kinematics(frame_id, offset).jacobian[:3] @ qd

    def joint_placements(self, joints) -> np.ndarray:
        """(len(joints), 4, 4) world placements of the joints (update or predicted_terms done)."""
        return np.array([self.data.oMi[j].homogeneous for j in joints])

    def joint_jacobian(self) -> np.ndarray:
        """(6, n) the joints' Jacobians in the world frame, linear first (data.J: each column the
        velocity of the body point at the world origin; update or predicted_terms done)."""
        return np.asarray(self.data.J)


class CompiledRobotModel(RobotModel):
    """RobotModel with its model stage in C++ (src/arm_model.cpp: Pinocchio's algorithms, one call
    per state): the same model, handed over as numbers from the reference's pinocchio.Model, and
    the same interface. Pinocchio's Python `data` is not updated; reading it is refused."""

    def __init__(self, urdf_path: str, joint_names: list[str] | None = None):
        super().__init__(urdf_path, joint_names)
        try:
            from . import _arm_model  # noqa: PLC0415
        except ImportError:
            raise RuntimeError("the compiled model stage energy_safety_controller._arm_model is not built "
                               "(make install, colcon build); set solver.kernels: python") from None
        self._arm = _arm_model.ArmModel(**model_numbers(self.model))
        self.mass_matrix = self._arm.mass_matrix
        self.nonlinear_effects = self._arm.nonlinear_effects
        self.state_terms = self._arm.state_terms
        self.predicted_terms = self._arm.predicted_terms
        self.update = self._arm.update

    @property
    def data(self):
        raise RuntimeError("CompiledRobotModel keeps no Pinocchio Python data (its state is in C++); "
                           "use RobotModel where data is read")

    @data.setter
    def data(self, value) -> None:
        self._reference_data = value

    def frame_kinematics(self, frame_id: int, offset: np.ndarray | None = None) -> FrameKinematics:
        p, R, J, a, w = self._arm.frame_kinematics(frame_id)
        return _offset_kinematics(p, R, J, a, w, offset)

    def point_jacobian(self, frame_id: int, offset: np.ndarray | None = None):
        if not _is_offset(offset):
            return self._arm.point_jacobian(frame_id)
        p, R, J, _, _ = self._arm.frame_kinematics(frame_id)
        return _offset_point(p, R, J, offset)

    def frame_position(self, frame_id: int) -> np.ndarray:
        return self._arm.point_jacobian(frame_id)[0]

    def joint_placements(self, joints) -> np.ndarray:
        return np.array(self._arm.joint_placements(list(joints)))

    def joint_jacobian(self) -> np.ndarray:
        return self._arm.joint_jacobian()

    def register_collision(self, numbers: dict) -> None:
        """The whole arm's collision objects and parts (collision.compiled_numbers), for arm_pairs."""
        self._arm.set_collision(**numbers["objects"])
        self._arm.set_parts(**numbers["parts"])

    def conservative_points(self, held: np.ndarray, probe_radius_m: float):
        """The compiled ArmProtection.conservative_points at the last placements: (K, 3) points,
        (K, 3, n) linear Jacobians, (K, 3) the points in their objects' frames."""
        C, J, local = self._arm.conservative_points(held.reshape(-1, 3), probe_radius_m)
        return C, J.reshape(len(C), 3, -1), local

    def arm_pairs(self, live, a, b, position_margins, d_max: float):
        """The compiled PairQueries pass at the last placements (collision.PairQueries.near_pairs)."""
        return self._arm.arm_pairs(live, a, b, position_margins, d_max)


def model_numbers(model) -> dict:
    """A revolute arm's pinocchio.Model as the numbers _arm_model.ArmModel is built from."""
    joints = list(model.joints)[1:]
    types = [j.shortname() for j in joints]
    axes = [np.asarray(j.extract().axis, float) if t == "JointModelRevoluteUnaligned" else np.zeros(3)
            for j, t in zip(joints, types)]
    inertias = list(model.inertias)[1:]
    frames = list(model.frames)[1:]
    return {"types": types, "axes": axes, "parents": list(model.parents)[1:],
            "placements": [p.homogeneous for p in list(model.jointPlacements)[1:]],
            "masses": [float(i.mass) for i in inertias], "levers": [np.asarray(i.lever) for i in inertias],
            "inertias": [np.asarray(i.inertia) for i in inertias], "armature": np.asarray(model.armature, float),
            "frame_names": [f.name for f in frames], "frame_parents": [int(f.parentJoint) for f in frames],
            "frame_placements": [f.placement.homogeneous for f in frames],
            "gravity": np.asarray(model.gravity.linear, float)}


def _is_offset(offset) -> bool:
    return offset is not None and bool(offset[0] or offset[1] or offset[2])


def _offset_kinematics(p, R, J, a, w, offset) -> FrameKinematics:
    """A frame's kinematics moved to its point `offset` (frame coordinates): r = R·offset,
    J_v −= [r]× J_ω, a += α×r + ω×(ω×r) (`w`: the frame's angular velocity)."""
    if _is_offset(offset):
        r = R @ offset
        J[:3] -= pin.skew(r) @ J[3:]
        W = pin.skew(w)
        a[:3] += pin.skew(a[3:]) @ r + W @ (W @ r)
        p = p + r
    return FrameKinematics(p, R, J, a)


def _offset_point(p, R, J, offset):
    """(position, linear Jacobian) of a frame's point `offset`: J_v − [r]× J_ω, r = R·offset."""
    Jv = J[:3].copy()
    if _is_offset(offset):
        r = R @ offset
        Jv -= pin.skew(r) @ J[3:]
        p = p + r
    return p, Jv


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
    """Λ^½ with Λ = (J M⁻¹ Jᵀ)⁻¹, the point's Cartesian inertia [√kg]; singular directions capped.
    J_linear (3, n): (3, 3); (K, 3, n), K points: (K, 3, 3), one factorisation of M for all."""
    return inertia_sqrt(cartesian_mobility(M, J_linear))


def cartesian_mobility(M: np.ndarray, J_linear: np.ndarray) -> np.ndarray:
    """Λ⁻¹ = J M⁻¹ Jᵀ, symmetrised [1/kg]: (3, 3), or (K, 3, 3) for K points, one factorisation of M."""
    J = np.asarray(J_linear, float)
    X = solve_spd(M, J.reshape(-1, J.shape[-1]).T).T.reshape(J.shape)   # rows of (M⁻¹Jᵀ)ᵀ
    K = J @ np.swapaxes(X, -1, -2)
    return 0.5 * (K + np.swapaxes(K, -1, -2))


def inertia_sqrt(mobility: np.ndarray) -> np.ndarray:
    """Λ^½ from Λ⁻¹ (cartesian_mobility), directions below 1/MAX_MASS_KG capped: any stack (…, 3, 3)."""
    k, U = np.linalg.eigh(mobility)
    return (U / np.sqrt(np.maximum(k, 1.0 / MAX_MASS_KG))[..., None, :]) @ np.swapaxes(U, -1, -2)


def cartesian_energy(M: np.ndarray, J_linear: np.ndarray, qd: np.ndarray):
    """½ vᵀΛv: the point's kinetic energy toward the worst direction, max over n of ½ m_eq(n)(nᵀv)² [J].
    J_linear (3, n): a float; (K, 3, n): one per point (K,)."""
    J = np.asarray(J_linear, float)
    return worst_direction_energy(cartesian_mobility(M, J), J @ qd)


def worst_direction_energy(mobility: np.ndarray, v: np.ndarray):
    """½ vᵀΛv from Λ⁻¹ and the point's velocity v [J]: (3, 3) and (3,): a float; stacks (…, 3, 3)
    and (…, 3): an array (a run's every state at once)."""
    w = np.matvec(inertia_sqrt(mobility), v)
    return 0.5 * float(w @ w) if np.ndim(v) == 1 else 0.5 * np.vecdot(w, w)
