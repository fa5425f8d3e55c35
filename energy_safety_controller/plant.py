"""PyBullet stand-in for the LWR4 under pure torque control, fixed step, semi-implicit Euler."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pybullet as pb

from .configs import urdf_path

if TYPE_CHECKING:
    from .params import Config


@dataclass(frozen=True)
class Mismatch:
    """How the plant departs from the controller's model (all off by default: model = plant)."""

    payload_kg: float = 0.0                  # point mass at payload_link
    payload_link: str = "lwr_ee"
    link_mass_scale: tuple = ()              # per joint's child link: mass and inertia ×
    viscous_N_m_s_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    coulomb_N_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def from_config(cls, sim) -> "Mismatch":
        return cls(sim["sim.payload_kg"], "lwr_ee", tuple(sim["sim.link_mass_scale"]),
                   np.asarray(sim["sim.viscous_friction_N_m_s_rad"], float),
                   np.asarray(sim["sim.coulomb_friction_N_m"], float))

    @property
    def any(self) -> bool:
        return bool(self.payload_kg > 0 or any(x != 1.0 for x in self.link_mass_scale)
                    or np.any(self.viscous_N_m_s_rad) or np.any(self.coulomb_N_m))


@dataclass
class PlantState:
    t_s: float
    q: np.ndarray
    qd: np.ndarray
    tau_applied: np.ndarray
    tau_commanded: np.ndarray
    contact_force_N: np.ndarray  # summed normal force per obstacle


class LWRPlant:
    def __init__(self, urdf_path: str, joint_names: list[str], dt: float, q0,
                 gui: bool = False, contact_stiffness: float = 1e4, contact_damping: float = 100.0,
                 mismatch: "Mismatch | None" = None):
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(dt, physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=dt, numSubSteps=0, deterministicOverlappingPairs=1,
                                     physicsClientId=c)
        self.dt = dt
        # implicit cylinders: the URDF's exact cylinders, not convex hulls of them (which are
        # ~1 mm off in getClosestPoints); no collision margin either
        self.robot = pb.loadURDF(str(urdf_path), useFixedBase=True,
                                 flags=pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_IMPLICIT_CYLINDER,
                                 physicsClientId=c)
        by_name, urdf_limits = {}, {}
        self.link_index = {pb.getBodyInfo(self.robot, physicsClientId=c)[0].decode(): -1}
        for i in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, i, physicsClientId=c)
            by_name[info[1].decode()] = i
            urdf_limits[i] = (info[8], info[9], info[11])    # position, velocity (before the release below)
            self.link_index[info[12].decode()] = i
            # zero damping; release the joint stops (jointLimitForce=0 alone still bounces the
            # joint back at the URDF limit in 3.2.7, so the stop is also moved out of reach)
            pb.changeDynamics(self.robot, i, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              jointLimitForce=0.0, maxJointVelocity=1e4, physicsClientId=c)
            pb.changeDynamics(self.robot, i, jointLowerLimit=-1e6, jointUpperLimit=1e6,
                              physicsClientId=c)
        pb.changeDynamics(self.robot, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        for i in range(-1, pb.getNumJoints(self.robot, physicsClientId=c)):
            pb.changeDynamics(self.robot, i, collisionMargin=0.0, physicsClientId=c)
        self.link_names = {i: n for n, i in self.link_index.items()}
        missing = [n for n in joint_names if n not in by_name]
        if missing:
            raise ValueError(f"joints {missing} not in {urdf_path}")
        self.joints = [by_name[n] for n in joint_names]
        self.joint_names = list(joint_names)
        n = len(self.joints)
        self.torque_limit = np.array([pb.getJointInfo(self.robot, j, physicsClientId=c)[10]
                                      for j in self.joints])
        self._torque_limits = self.torque_limit.tolist()
        # the URDF's limits (the robot side's own check of a held command; PyBullet's stops are released)
        self.position_lower, self.position_upper, self.velocity_limit = (
            np.array(col, float) for col in zip(*(urdf_limits[j] for j in self.joints)))
        # release the default velocity motors: pure torque control from here on
        pb.setJointMotorControlArray(self.robot, self.joints, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * n, physicsClientId=c)
        for j, qj in zip(self.joints, q0):
            pb.resetJointState(self.robot, j, float(qj), 0.0, physicsClientId=c)
        self.contact_stiffness, self.contact_damping = contact_stiffness, contact_damping
        self.obstacles: dict[str, int] = {}
        self.segments: dict[str, int] = {}     # a person's capsules
        self._segment_ends: dict[str, tuple] = {}
        self.link_contacts: dict[str, np.ndarray] = {}   # body → normal force per robot link index + 1
        self.unseen: dict[str, int] = {}       # bodies nobody publishes
        self.contact_vectors: dict[str, np.ndarray] = {}  # unseen body → (links + 1, 3) force on the arm [N]
        self.mismatch = mismatch or Mismatch()
        self._apply_mismatch()
        self._viscous = bool(np.any(self.mismatch.viscous_N_m_s_rad))
        self._bodies: dict[str, int] = {}
        # kept once the masses are final: M(q) of the last q asked, each link's inertial frame (and stacked per link list)
        self._mass_cache, self._inertial_frames, self._inertial_stacks = None, {}, {}
        self._jacobian_offsets = {}        # (link index, offset bytes) → calculateJacobian's localPosition
        self._chain_numbers = None         # the joints' child links, axes and parents (_chain)
        self._frame_rows = {}              # link_poses_and_joint_axes: links asked → getLinkStates rows
        self._obstacle_at: dict[str, list] = {}   # move_obstacle: where each sphere was last put
        self.steps = 0
        self._tau_cmd = np.zeros(n)
        self._tau = np.zeros(n)
        self._contacts: dict[str, float] = {}

    def _apply_mismatch(self) -> None:
        """The plant's departures from the controller's model (Mismatch)."""
        mm, c = self.mismatch, self.client
        for j, scale in zip(self.joints, mm.link_mass_scale):
            info = pb.getDynamicsInfo(self.robot, j, physicsClientId=c)
            pb.changeDynamics(self.robot, j, mass=info[0] * scale,
                              localInertiaDiagonal=[x * scale for x in info[2]], physicsClientId=c)
        if mm.payload_kg > 0.0:
            tip = self.link_index[mm.payload_link]
            info = pb.getDynamicsInfo(self.robot, tip, physicsClientId=c)
            pb.changeDynamics(self.robot, tip, mass=info[0] + mm.payload_kg, physicsClientId=c)
        if np.any(mm.coulomb_N_m):   # a velocity motor at 0 with the friction as its force bound: implicit, no chatter
            pb.setJointMotorControlArray(self.robot, self.joints, pb.VELOCITY_CONTROL,
                                         targetVelocities=[0.0] * len(self.joints),
                                         forces=list(map(float, mm.coulomb_N_m)), physicsClientId=c)

    def _sphere(self, radius: float, position, rgba) -> int:
        """A kinematic (massless) sphere body at `position`."""
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=radius, rgbaColor=rgba, physicsClientId=c)
        return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                  basePosition=list(map(float, position)), physicsClientId=c)

    def add_unseen(self, name: str, radius: float, position, stiffness_N_m: float) -> None:
        """A kinematic sphere that nobody publishes (an unseen hand), frictionless so that the
        force it puts on the arm is its normal force alone (contact_vectors)."""
        c = self.client
        body = self._sphere(radius, position, [0.95, 0.75, 0.55, 1.0])
        pb.changeDynamics(body, -1, restitution=0.0, lateralFriction=0.0, contactStiffness=stiffness_N_m,
                          contactDamping=self.contact_damping, collisionMargin=0.0, physicsClientId=c)
        self._add_body(self.unseen, name, body)

    # -- obstacles ----------------------------------------------------------------------------------
    def add_obstacle(self, name: str, radius: float, position, ghost: bool = False) -> None:
        """A kinematic sphere; a ghost is seen (and measured) but collides with nothing."""
        c = self.client
        body = self._sphere(radius, position, [0.9, 0.2, 0.2, 0.6])
        pb.changeDynamics(body, -1, restitution=0.0, contactStiffness=self.contact_stiffness,
                          contactDamping=self.contact_damping, physicsClientId=c)
        if ghost:
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
        self._add_body(self.obstacles, name, body)

    def add_segment(self, name: str, radius: float, length: float, ghost: bool = False) -> None:
        """A kinematic capsule (a person's segment) of fixed length, placed by move_segment."""
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_CAPSULE, radius=radius, height=length, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_CAPSULE, radius=radius, length=length,
                                   rgbaColor=[0.95, 0.75, 0.55, 0.7], physicsClientId=c)
        body = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                  basePosition=[100.0 + 10 * len(self.segments), 50.0, 0.0],
                                  physicsClientId=c)
        pb.changeDynamics(body, -1, restitution=0.0, contactStiffness=self.contact_stiffness,
                          contactDamping=self.contact_damping, collisionMargin=0.0, physicsClientId=c)
        if ghost:
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
        self._add_body(self.segments, name, body)

    def move_segment(self, name: str, a, b) -> None:
        """Centre the capsule between keypoints a and b, its axis along b − a."""
        self.move_segments([name], np.asarray(a, float)[None], np.asarray(b, float)[None])

    def move_segments(self, names, a: np.ndarray, b: np.ndarray) -> None:
        """move_segment for each of `names` with its ends a[i], b[i] ((S, 3) each): the rotation of
        z onto u = (b − a)/|b − a| about z × u (about x where u = ±z; z where a = b), by
        atan2(|z × u|, z·u). On Python floats: numpy's per-call cost on a few 3-vectors is most
        of a keypoint frame's time."""
        a, b = np.asarray(a, float).reshape(-1, 3), np.asarray(b, float).reshape(-1, 3)
        if len(a) != len(names) or len(b) != len(names):
            raise ValueError(f"move_segments: {len(names)} segments, {len(a)} and {len(b)} end points")
        ends = list(zip(a.tolist(), b.tolist()))
        bad = [n for n, (x, y) in zip(names, ends) if not all(map(math.isfinite, x + y))]
        if bad:
            raise ValueError(f"segments {bad}: keypoints must be finite")
        c, placed = self.client, self._segment_ends
        for name, end in zip(names, ends):
            if placed.get(name) == end:   # already there (a person standing still): nothing to reset
                continue
            placed[name] = end
            (a0, a1, a2), (b0, b1, b2) = end
            u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
            n = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            u0, u1, u2 = (u0 / n, u1 / n, u2 / n) if n > 1e-12 else (0.0, 0.0, 1.0)
            x, y = -u1, u0                                   # z × u
            s = math.sqrt(x * x + y * y + 0.0 * 0.0)
            x, y, z = (x / s, y / s, 0.0 / s) if s >= 1e-12 else (1.0, 0.0, 0.0)
            half = 0.5 * math.atan2(s, u2)
            sh = math.sin(half)
            pb.resetBasePositionAndOrientation(self.segments[name], [0.5 * (a0 + b0), 0.5 * (a1 + b1), 0.5 * (a2 + b2)],
                                               [x * sh, y * sh, z * sh, math.cos(half)], physicsClientId=c)

    def _add_body(self, kind: dict, name: str, body: int) -> None:
        """A new body in its kind's dict (obstacles, unseen, segments), with no contact yet."""
        kind[name] = body
        self._contacts[name] = 0.0
        self._bodies = {**self.obstacles, **self.unseen, **self.segments}

    def bodies(self) -> dict[str, int]:
        """Every body: the obstacle spheres, the unseen bodies, then the person's segments (a person
        sized late: appended). Kept as the bodies are added; shared: not to be modified."""
        return self._bodies

    def closest_points(self, body_name: str, max_distance_m: float) -> dict:
        """PyBullet's closest points between each robot link and a part, within max_distance_m:
        link name → (signed distance, point on the link, point on the part, unit normal link→part)."""
        out = {}
        for p in pb.getClosestPoints(self.robot, self.bodies()[body_name], max_distance_m,
                                     physicsClientId=self.client):
            link = self.link_names[p[3]]
            if link not in out or p[8] < out[link][0]:
                out[link] = (p[8], np.array(p[5]), np.array(p[6]), -np.array(p[7]))
        return out

    def link_pose(self, link: str):
        """World origin and rotation of a link's URDF frame."""
        if self.link_index[link] < 0:
            pos, orn = pb.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
            return np.array(pos), np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        origins, rotations = self.link_poses([link])
        return origins[0], rotations[0]

    def link_poses(self, links):
        """World origins (K, 3) and rotations (K, 3, 3) of moving links' URDF frames, in one call."""
        idx = [self.link_index[n] for n in links]
        states = pb.getLinkStates(self.robot, idx, computeForwardKinematics=1, physicsClientId=self.client)
        return self._urdf_frames(idx, states)

    def _inertial_frame(self, i: int):
        """(position, rotation) of link i's inertial frame in its URDF frame (fixed once built)."""
        frame = self._inertial_frames.get(i)
        if frame is None:
            info = pb.getDynamicsInfo(self.robot, i, physicsClientId=self.client)
            frame = self._inertial_frames[i] = (np.array(info[3]),
                                                np.array(pb.getMatrixFromQuaternion(info[4])).reshape(3, 3))
        return frame

    def _urdf_frames(self, idx, states):
        """World (origins (K, 3), rotations (K, 3, 3)) of links idx's URDF frames from their
        getLinkState results: the inertial frame's pose (exact) composed with the URDF's inertial
        offset. getLinkState's own worldLinkFrame is float-rounded, ~1e-7 m and rad."""
        R_com = np.array([pb.getMatrixFromQuaternion(st[1]) for st in states]).reshape(-1, 3, 3)
        key = tuple(idx)
        stack = self._inertial_stacks.get(key)
        if stack is None:   # (K, 3), (K, 3, 3), fixed once built
            stack = self._inertial_stacks[key] = tuple(np.array(x) for x in zip(*(self._inertial_frame(i) for i in idx)))
        p_in, R_in = stack
        R = R_com @ np.swapaxes(R_in, 1, 2)
        return np.array([st[0] for st in states]) - np.matvec(R, p_in), R

    def collision_frame(self, link: str):
        """World origin and rotation of a link's (first) collision shape: PyBullet gives the shape's
        frame relative to the link's inertial frame, not its URDF frame (link_pose)."""
        c, i = self.client, self.link_index[link]
        st = pb.getLinkState(self.robot, i, computeForwardKinematics=1, physicsClientId=c)
        shape = pb.getCollisionShapeData(self.robot, i, physicsClientId=c)[0]
        pos, orn = pb.multiplyTransforms(st[0], st[1], shape[5], shape[6])
        return np.array(pos), np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)

    def joint_axis(self, j: int):
        """(a world point on joint j's axis, its world unit axis), j 0-based (link_poses_and_joint_axes)."""
        _, _, origins, axes = self.link_poses_and_joint_axes([])
        return origins[j], axes[j]

    def move_obstacle(self, name: str, position) -> None:
        """Put a sphere at `position` (a kinematic body: where it is put, it stays; put again at the
        same place, PyBullet is not asked)."""
        p = np.asarray(position, float)
        values = p.tolist() if p.shape == (3,) else None
        if values is None or not all(map(math.isfinite, values)):
            raise ValueError(f"obstacle '{name}': position must be 3 finite values, got {position}")
        if self._obstacle_at.get(name) == values:
            return
        pb.resetBasePositionAndOrientation(self.obstacles[name], values, [0, 0, 0, 1], physicsClientId=self.client)
        self._obstacle_at[name] = values

    def obstacle_position(self, name: str) -> np.ndarray:
        return np.array(pb.getBasePositionAndOrientation(self.obstacles[name],
                                                         physicsClientId=self.client)[0])

    @property
    def t(self) -> float:
        """Simulated time [s] = steps · δt (no accumulated rounding)."""
        return self.steps * self.dt

    # -- stepping ---------------------------------------------------------------------------------------
    def state(self) -> PlantState:
        js = pb.getJointStates(self.robot, self.joints, physicsClientId=self.client)
        return PlantState(self.t, np.array([s[0] for s in js]), np.array([s[1] for s in js]),
                          self._tau.copy(), self._tau_cmd.copy(), np.array([self._contacts[n] for n in self._bodies]))

    def step(self, tau_cmd) -> PlantState:
        """Apply clip(τ_cmd) for one step; PyBullet ignores URDF effort limits, so we clip here.
        (On Python floats: numpy's per-call cost on 7 numbers is most of a step's own time.)"""
        tau_cmd = np.array(tau_cmd, float)
        values = tau_cmd.tolist() if tau_cmd.shape == (len(self.joints),) else None
        if values is None or not all(map(math.isfinite, values)):
            raise ValueError(f"torque command must be {len(self.joints)} finite values, got {tau_cmd}")
        self._tau_cmd = tau_cmd
        forces = [min(max(x, -lim), lim) for x, lim in zip(values, self._torque_limits)]   # np.clip's values
        self._tau = np.array(forces)
        if self._viscous:   # unmodelled: not in the torque reported applied
            qd = np.array([s[1] for s in pb.getJointStates(self.robot, self.joints, physicsClientId=self.client)])
            forces = (self._tau - self.mismatch.viscous_N_m_s_rad * qd).tolist()
        pb.setJointMotorControlArray(self.robot, self.joints, pb.TORQUE_CONTROL,
                                     forces=forces, physicsClientId=self.client)
        pb.stepSimulation(physicsClientId=self.client)
        self.steps += 1
        nl = len(self.link_names)
        bodies = self._bodies
        touching = {body: [] for body in bodies.values()}
        for p in pb.getContactPoints(self.robot, physicsClientId=self.client):   # one query: every body
            if p[2] in touching:          # as pair queries give them: the arm as body A, in their order
                touching[p[2]].append(p)
        for name, body in bodies.items():
            pts = touching[body]
            self._contacts[name] = float(sum(p[9] for p in pts))
            per_link = np.zeros(nl)
            for p in pts:
                per_link[p[3] + 1] += p[9]
            self.link_contacts[name] = per_link
            if name in self.unseen:
                vec = np.zeros((nl, 3))
                for p in pts:
                    vec[p[3] + 1] += p[9] * np.asarray(p[7])   # normal on B, towards the arm
                self.contact_vectors[name] = vec
        return self.state()

    # -- plant-side measurements (independent of the controller's Pinocchio model) -----------------------
    def link_point(self, link: str, offset=(0.0, 0.0, 0.0)):
        """World position, linear velocity and link rotation of a point of a link (offset in the
        URDF link frame), from PyBullet: `link_points` for one."""
        (p,), (v,), (R,) = self.link_points([link], np.asarray(offset, float)[None, :])
        return p, v, R

    def link_points(self, links, offsets):
        """World positions (K, 3), linear velocities (K, 3) and link rotations (K, 3, 3) of a point
        of each link (offsets (K, 3) in the URDF link frames), from one getLinkStates call.
        getLinkState's velocity is that of the link's centre of mass, so it is carried to the
        point: v_p = v_com + ω × (p − p_com)."""
        idx = [self.link_index[n] for n in links]
        states = pb.getLinkStates(self.robot, idx, computeLinkVelocity=1, computeForwardKinematics=1,
                                  physicsClientId=self.client)
        pos, R = self._urdf_frames(idx, states)
        p = pos + np.matvec(R, np.asarray(offsets, float))
        com, v_com = (np.array([st[k] for st in states]) for k in (0, 6))
        # ω × r written out on floats: np.cross costs 20–95 µs here, more than the rest
        w_r = [(wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx)
               for (wx, wy, wz), (rx, ry, rz) in zip((st[7] for st in states), (p - com).tolist())]
        return p, v_com + np.array(w_r), R

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) from PyBullet; the last one is kept (several plant-side measures per state ask)."""
        key = np.asarray(q, float).tobytes()
        if self._mass_cache is None or self._mass_cache[0] != key:
            self._mass_cache = (key, np.array(pb.calculateMassMatrix(self.robot, _floats(q),
                                                                     physicsClientId=self.client)))
        return self._mass_cache[1].copy()

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        return np.array(pb.calculateInverseDynamics(self.robot, _floats(q),
                                                    _floats(qd), _floats(qdd),
                                                    physicsClientId=self.client))

    def point_jacobian(self, link: str, q, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Linear Jacobian of a point of a link (offset in the URDF link frame), from PyBullet.

        calculateJacobian's localPosition is taken from the link frame's origin but along the
        axes of the link's inertial frame (found against the model): offset rotated by R_inᵀ."""
        i = self.link_index[link]
        offset = np.asarray(offset, float)
        key = (i, offset.tobytes())
        local = self._jacobian_offsets.get(key)
        if local is None:   # fixed once built
            local = self._jacobian_offsets[key] = (self._inertial_frame(i)[1].T @ offset).tolist()
        zeros = [0.0] * len(self.joints)
        Jl, _ = pb.calculateJacobian(self.robot, i, local, _floats(q), zeros, zeros, physicsClientId=self.client)
        return np.array(Jl)

    def link_poses_and_joint_axes(self, links):
        """link_poses of `links` and the arm's joint axes, from one getLinkStates call: (origins
        (K, 3), rotations (K, 3, 3), a point on each joint's axis (n, 3), its world unit axis (n, 3)),
        at the plant's state. PyBullet gives an axis in its child link's inertial frame; the child's
        URDF origin is on it."""
        chain = self._chain()
        key = tuple(self.link_index[n] for n in links)
        rows = self._frame_rows.get(key)
        if rows is None:   # each link once: (the links asked, the joints' child links) → rows
            unique = list(dict.fromkeys(key + tuple(chain["links"])))
            rows = self._frame_rows[key] = (unique, _rows([unique.index(i) for i in key]),
                                            _rows([unique.index(i) for i in chain["links"]]))
        unique, asked, joints = rows
        states = pb.getLinkStates(self.robot, unique, computeForwardKinematics=1, physicsClientId=self.client)
        origins, R = self._urdf_frames(unique, states)
        return origins[asked], R[asked], origins[joints], np.matvec(R[joints], chain["axes"])

    def joint_support(self, links) -> np.ndarray:
        """(K, n) 1 where the arm's joint moves the link (its own joint and those before it), else 0."""
        chain = self._chain()
        out = np.zeros((len(links), len(self.joints)))
        for k, name in enumerate(links):
            i = self.link_index[name]
            while i >= 0:
                if i in chain["column"]:
                    out[k, chain["column"][i]] = 1.0
                i = chain["parent"][i]
        return out

    def _chain(self) -> dict:
        """The arm's joints as link_poses_and_joint_axes reads them (fixed once built): their child
        links, their axes in those links' URDF frames, each link's parent link; revolute joints only."""
        if self._chain_numbers is None:
            c, axes, parent = self.client, [], {}
            for i in range(pb.getNumJoints(self.robot, physicsClientId=c)):
                parent[i] = pb.getJointInfo(self.robot, i, physicsClientId=c)[16]
            for j, li in zip(self.joint_names, self.joints):
                info = pb.getJointInfo(self.robot, li, physicsClientId=c)
                if info[2] != pb.JOINT_REVOLUTE:
                    raise ValueError(f"joint {j}: the plant-side Jacobians take revolute joints only")
                axes.append(self._inertial_frame(li)[1] @ np.array(info[13]))   # inertial → URDF frame
            self._chain_numbers = {"links": list(self.joints), "axes": np.array(axes), "parent": parent,
                                   "column": {li: k for k, li in enumerate(self.joints)}}
        return self._chain_numbers

    def close(self) -> None:
        try:
            pb.disconnect(physicsClientId=self.client)
        except pb.error:
            pass


def revolute_point_jacobians(joint_origins, joint_axes, support, points) -> np.ndarray:
    """(P, 3, n) linear Jacobians, world axes, of world points (P, 3), each moved by the joints
    `support` (P, n) marks (LWRPlant.joint_support): column i = z_i × (p − o_i), joint i revolute
    about the unit axis z_i through o_i (LWRPlant.link_poses_and_joint_axes). calculateJacobian,
    one point at a time (LWRPlant.point_jacobian), gives the same."""
    r = points[:, None, :] - joint_origins[None]          # (P, n, 3)
    z = joint_axes[None]
    cross = np.stack([z[..., 1] * r[..., 2] - z[..., 2] * r[..., 1], z[..., 2] * r[..., 0] - z[..., 0] * r[..., 2],
                      z[..., 0] * r[..., 1] - z[..., 1] * r[..., 0]], axis=1)
    return cross * support[:, None, :]


def _rows(index: list):
    """An index list as a slice where it is a run (a view, no copy), else an index array."""
    start = index[0] if index else 0
    if index == list(range(start, start + len(index))):
        return slice(start, start + len(index))
    return np.array(index, int)


def _floats(v) -> list:
    """A vector as the Python floats PyBullet takes (ndarray.tolist: a quarter of a comprehension's cost)."""
    return np.asarray(v, float).tolist()


def make_plant(sim: Config, controller: Config, keypoints=None) -> LWRPlant:
    """The plant with its obstacle spheres and, if configured, the person's capsules (lengths
    from `keypoints`, the person's first frame, or else human.initial_keypoints_m)."""
    plant = LWRPlant(urdf_path(sim), sim["joint_names"], sim["control_period_s"],
                     sim["initial_positions_rad"], gui=sim["sim.gui"],
                     contact_stiffness=sim["sim.contact_stiffness_N_m"],
                     contact_damping=sim["sim.contact_damping_N_s_m"], mismatch=Mismatch.from_config(sim))
    where = np.asarray(sim["sim.unseen_positions_m"], float).reshape(-1, 3)
    for name, r, p in zip(sim["sim.unseen_names"], sim["sim.unseen_radii_m"], where):
        plant.add_unseen(name, r, p, sim["sim.unseen_stiffness_N_m"])
    init = np.asarray(sim["obstacles.initial_positions_m"], float).reshape(-1, 3)
    for i, (name, r) in enumerate(zip(sim["obstacles.names"], sim["obstacles.radii_m"])):
        plant.add_obstacle(name, r, init[i] if i < len(init) else [100.0 + 10 * i, 0.0, 0.0],
                           ghost=name in sim["sim.ghost_obstacles"])
    add_person(plant, sim, keypoints)
    return plant


def add_person(plant: LWRPlant, sim: Config, keypoints=None) -> None:
    sk = sim["human.skeleton"]
    if not sk or (keypoints is None and not sim["human.initial_keypoints_m"]):
        return     # no person, or sized later from the first complete keypoint frame
    kp = np.asarray(keypoints if keypoints is not None else sim["human.initial_keypoints_m"],
                    float).reshape(-1, 3)
    if len(kp) != sim["human.keypoint_count"] or not np.all(np.isfinite(kp)):
        raise ValueError("the sim needs every keypoint once (human.initial_keypoints_m or the first "
                         "PoseArray) to size the person's capsules")
    for j, (name, r) in enumerate(zip(sim["human.segment_names"], sim["human.segment_radii_m"])):
        a, b = kp[sk[2 * j]], kp[sk[2 * j + 1]]
        plant.add_segment(name, r, float(np.linalg.norm(b - a)), ghost=sim["sim.ghost_human"])
        plant.move_segment(name, a, b)


def move_person(plant: LWRPlant, sim: Config, keypoints) -> None:
    """Place each capsule on its keypoints; a segment with an occluded (NaN) end stays put (on
    Python lists: a frame's few 3-vectors cost numpy more per call than their arithmetic)."""
    sk = sim["human.skeleton"]
    kp = np.asarray(keypoints, float).reshape(-1, 3).tolist()
    names, a, b = [], [], []
    for j, name in enumerate(sim["human.segment_names"]):
        x, y = kp[sk[2 * j]], kp[sk[2 * j + 1]]
        if all(map(math.isfinite, x + y)):
            names.append(name)
            a.append(x)
            b.append(y)
    plant.move_segments(names, np.array(a, float).reshape(-1, 3), np.array(b, float).reshape(-1, 3))
