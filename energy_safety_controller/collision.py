"""Closest points between the arm's collision geometry (URDF, coal) and obstacle parts.

An obstacle part is a sphere (a point obstacle) or a capsule (a segment of a person): the
points within `radius` of the segment a–b. Per (link, part): witness points, unit normal from
the link to the part, signed distance, and the point Jacobian at the link's witness point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

_Z = np.array([0.0, 0.0, 1.0])
_I3 = np.eye(3)


def rotation_z_to(u: np.ndarray) -> np.ndarray:
    """Rotations whose third column is unit vector u: (3, 3) for u (3,), (P, 3, 3) for u (P, 3).
    Frisvad's basis as revised by Duff et al. (JCGT 2017): orthonormal for every u, no branch cut."""
    u = np.asarray(u, float)
    U = u.reshape(-1, 3)
    x, y, z = U[:, 0], U[:, 1], U[:, 2]
    sign = np.copysign(1.0, z)
    a = -1.0 / (sign + z)
    b = x * y * a
    R = np.empty((len(U), 3, 3))
    R[:, 0, 0] = 1.0 + sign * x * x * a
    R[:, 1, 0] = sign * b
    R[:, 2, 0] = -sign * x
    R[:, 0, 1] = b
    R[:, 1, 1] = sign + y * y * a
    R[:, 2, 1] = -y
    R[:, :, 2] = U
    return R.reshape(u.shape[:-1] + (3, 3))


def part_poses(a: np.ndarray, b: np.ndarray):
    """(R (P, 3, 3), middle (P, 3), length (P,)) of parts with end points a, b (P, 3): the
    capsule's axis (z) along a → b about the middle; the identity where a = b (a sphere)."""
    axis = b - a
    length = np.sqrt(np.vecdot(axis, axis))
    along = length > 1e-12
    R = rotation_z_to(axis / np.where(along, length, 1.0)[:, None])
    if not along.all():
        R[~along] = _I3
    return R, 0.5 * (a + b), length


def place_parts(parts, a: np.ndarray, b: np.ndarray) -> None:
    """New end points a, b (P, 3) of parts (b = a for a sphere), coal's poses and capsule half
    lengths with them, in one vector pass."""
    R, middle, length = part_poses(a, b)
    for part, a_i, b_i, R_i, m_i, L_i in zip(parts, a, b, R, middle, length.tolist()):
        part.a, part.b = a_i, b_i
        if part.capsule:
            part.shape.halfLength = 0.5 * L_i
            part.transform.setTransform(R_i, m_i)
        else:
            part.transform.setTransform(_I3, a_i)


def shifted_linear_jacobians(J6: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(P, 3, n) linear Jacobians of points offset by r (P, 3) from the points whose 6D Jacobians
    are J6 (P, 6, n), linear first, world axes: J_v − [r]× J_ω (v_C = v_o + ω × r); one point:
    J6 (6, n), r (3,) → (3, n)."""
    Jv, Jw = J6[..., :3, :], J6[..., 3:, :]
    rx, ry, rz = r[..., 0, None], r[..., 1, None], r[..., 2, None]
    wx, wy, wz = Jw[..., 0, :], Jw[..., 1, :], Jw[..., 2, :]
    cross = np.stack([ry * wz - rz * wy, rz * wx - rx * wz, rx * wy - ry * wx], axis=-2)   # [r]× J_ω
    return Jv - cross


class ObstaclePart:
    """A sphere (a = b) or a capsule a–b of a given radius, with coal's shape kept across ticks."""

    def __init__(self, name: str, radius_m: float, capsule: bool):
        self.name, self.radius_m, self.capsule = name, float(radius_m), capsule
        self.shape = coal.Capsule(self.radius_m, 0.0) if capsule else coal.Sphere(self.radius_m)
        self.a = self.b = np.zeros(3)
        self.transform = coal.Transform3s()   # the shape's pose, set by place_parts
        self.queries = {}   # robot object index -> coal.ComputeDistance with this part's shape

    def place(self, a: np.ndarray, b: np.ndarray | None = None) -> None:
        """New end points (b: a capsule's other end; None for a sphere)."""
        a = np.asarray(a, float)
        place_parts([self], a[None], (a if b is None else np.asarray(b, float))[None])

    def axis_parameter(self, point) -> float:
        """s ∈ [0, 1] of the axis point nearest to `point` (0 at a, 1 at b)."""
        a, b = self.a, self.b
        ab0, ab1, ab2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        L2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
        if L2 < 1e-24:
            return 0.0
        s = ((point[0] - a[0]) * ab0 + (point[1] - a[1]) * ab1 + (point[2] - a[2]) * ab2) / L2
        return 0.0 if s < 0.0 else (1.0 if s > 1.0 else float(s))


@dataclass
class Witness:
    distance_m: float          # signed: < 0 in penetration
    on_link: np.ndarray        # C, world [m]
    on_part: np.ndarray        # world [m]
    normal: np.ndarray         # unit, from the link toward the part
    part_parameter: float      # s of the part's witness along its axis


class RobotGeometry:
    """The arm's collision objects from the URDF, the fixed base excluded (it cannot move)."""

    def __init__(self, model: pin.Model, urdf_path: str, links=()):
        gm = pin.buildGeomFromUrdf(model, str(urdf_path), pin.COLLISION)
        self.model = model
        objs = [o for o in gm.geometryObjects if o.parentJoint != 0]
        moving = [model.frames[o.parentFrame].name for o in objs]
        unknown = sorted(set(links) - set(moving))
        if unknown:
            raise ValueError(f"safety.links {unknown}: not moving links with collision geometry; "
                             f"those are {moving}")
        if links:
            objs = [o for o in objs if model.frames[o.parentFrame].name in set(links)]
        if not objs:
            raise ValueError(f"{urdf_path}: no collision geometry on moving links")
        self.objects = objs
        self.names = [model.frames[o.parentFrame].name for o in objs]
        self.joints = [int(o.parentJoint) for o in objs]
        self.placements = [o.placement.copy() for o in objs]          # in the joint's frame
        # in the link's own (URDF) frame: what a link pose from another model places
        self.link_placements = [model.frames[o.parentFrame].placement.actInv(o.placement) for o in objs]
        self.shapes = [o.geometry for o in objs]
        self.request = coal.DistanceRequest()
        self.request.gjk_tolerance = 1e-9
        self.request.enable_signed_distance = True
        self.result = coal.DistanceResult()
        # per tick: object placements from the joints' (a vector pass over the distinct joints)
        self._joint_ids = sorted(set(self.joints))
        self._slot = np.array([self._joint_ids.index(j) for j in self.joints])
        self._R_local = np.array([P.rotation for P in self.placements])
        self._t_local = np.array([P.translation for P in self.placements])
        self._transforms = [coal.Transform3s() for _ in objs]
        self._posed = np.zeros(len(objs), bool)
        self.rotations = np.zeros((len(objs), 3, 3))
        self.centres = np.zeros((len(objs), 3))
        # each object's joint's support: the velocity columns its Jacobian can have
        self.support_masks = np.zeros((len(objs), model.nv))
        for k, j in enumerate(self.joints):
            for s in model.supports[j][1:]:
                self.support_masks[k, model.idx_vs[s]:model.idx_vs[s] + model.nvs[s]] = 1.0

    def __len__(self) -> int:
        return len(self.shapes)

    def update(self, robot) -> None:
        """World placements of every object from the joints' of `robot` (a dynamics.RobotModel,
        kinematics done); coal's poses follow when a query needs them."""
        H = robot.joint_placements(self._joint_ids)[self._slot]
        self.rotations = H[:, :3, :3] @ self._R_local
        self.centres = np.matvec(H[:, :3, :3], self._t_local) + H[:, :3, 3]
        self._posed[:] = False

    @property
    def world(self) -> list[pin.SE3]:
        """The objects' world placements (from the last update)."""
        return [pin.SE3(R, t) for R, t in zip(self.rotations, self.centres)]

    def closest(self, k: int, part: ObstaclePart, link_pose: pin.SE3 | None = None) -> Witness:
        """Closest points of object k and a part; `link_pose`: the link's world pose from another
        model (the plant), instead of this one's kinematics."""
        T = None
        if link_pose is not None:
            M = link_pose * self.link_placements[k]
            T = [coal.Transform3s(M.rotation, M.translation)]
        d, c1, c2, n = self.closest_batch([k], [part], T)
        return Witness(float(d[0]), c1[0], c2[0], n[0], part.axis_parameter(c2[0]) if part.capsule else 0.0)

    def closest_batch(self, objects, parts, transforms=None):
        """Closest points of pairs (objects[i], parts[i]), one coal query each, in one loop.

        Returns (distance (P,) signed, C on the link (P, 3), witness on the part (P, 3), unit
        normal from the link toward the part (P, 3)); `transforms`: the objects' world poses
        (default: this model's, from update)."""
        P = len(objects)
        dist, c1, nrm = np.empty(P), np.empty((P, 3)), np.empty((P, 3))
        res, req = self.result, self.request
        own = transforms is None
        for i, (k, part) in enumerate(zip(objects, parts)):
            query = part.queries.get(k)
            if query is None:   # coal's functor keeps the shapes by reference (half lengths follow)
                query = part.queries[k] = coal.ComputeDistance(self.shapes[k], part.shape)
            if own:
                T = self._transforms[k]
                if not self._posed[k]:
                    T.setTransform(self.rotations[k], self.centres[k])
                    self._posed[k] = True
            else:
                T = transforms[i]
            res.clear()
            dist[i] = query(T, part.transform, req, res)
            c1[i], nrm[i] = res.getNearestPoint1(), res.normal   # copied

        def second_witness(i):
            k, part = objects[i], parts[i]
            res.clear()
            part.queries[k](self._transforms[k] if own else transforms[i], part.transform, req, res)
            return res.getNearestPoint2()

        return (dist,) + _unit_normals(c1, nrm, dist, second_witness)

    def joint_jacobians(self, robot, objects) -> np.ndarray:
        """(P, 6, n) Jacobians of the objects' joints in the world frame (linear part: the
        velocity of the body point at the world origin; robot.joint_jacobian). Shifted to a
        point, their linear part is that point's LOCAL_WORLD_ALIGNED Jacobian."""
        return robot.joint_jacobian()[None] * self.support_masks[objects][:, None, :]

    def point_jacobians(self, robot, objects, points: np.ndarray) -> np.ndarray:
        """(P, 3, n) linear Jacobians (world axes) of points (P, 3) on the objects' links."""
        return shifted_linear_jacobians(self.joint_jacobians(robot, objects), points)

    def normal_jacobians(self, robot, objects, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(P, n) rows g = J_Cᵀ n of points C (P, 3) on the objects' links along unit normals n
        (P, 3): nᵀ(J_v − [C]× J_ω) = nᵀJ_v + (C × n)ᵀJ_ω, from the world-frame Jacobian."""
        J = robot.joint_jacobian()
        cx, cy, cz = points[:, 0], points[:, 1], points[:, 2]
        nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
        c_n = np.stack([cy * nz - cz * ny, cz * nx - cx * nz, cx * ny - cy * nx], axis=1)
        return (normals @ J[:3] + c_n @ J[3:]) * self.support_masks[objects]

    def point_jacobian(self, robot, k: int, point: np.ndarray) -> np.ndarray:
        """Linear Jacobian (3×n, world axes) of the point `point` of object k's link."""
        return self.point_jacobians(robot, [k], np.asarray(point, float)[None])[0]


def _unit_normals(c1: np.ndarray, nrm: np.ndarray, dist: np.ndarray, second_witness):
    """(C, witness on the part, unit normal) from coal's C and normal (P, 3): p₂ = p₁ + d n.
    Where coal's normal is not unit (guard), the normal from the witnesses, p₂ from
    `second_witness(i)`."""
    nn = np.sqrt(np.vecdot(nrm, nrm))
    ok = np.isfinite(nn) & (nn >= 0.5)        # coal gives a unit normal; guard anyway
    if ok.all():
        nrm /= nn[:, None]
        return c1, c1 + dist[:, None] * nrm, nrm
    nrm[ok] /= nn[ok, None]
    c2 = c1 + dist[:, None] * nrm
    for i in np.flatnonzero(~ok):                   # the normal from the witnesses instead
        c2[i] = second_witness(int(i))
        delta = c2[i] - c1[i]
        nd = float(np.linalg.norm(delta))
        nrm[i] = delta / nd if nd > 1e-12 else _Z
    return c1, c2, nrm


class PairQueries:
    """Closest points of every (object, part) pair of a RobotGeometry and obstacle parts, in one
    C++ pass (pin.computeDistances over a GeometryModel holding both): the objects posed from
    the joints, the parts from their end points (the parts lend their coal shapes; their own
    poses, for RobotGeometry.closest, are not used). Pair (k, j) is collision pair k · parts + j."""

    def __init__(self, geometry: RobotGeometry, parts: list[ObstaclePart]):
        self.geometry, self.parts = geometry, parts
        gm = pin.GeometryModel()
        for o in geometry.objects:
            gm.addGeometryObject(pin.GeometryObject(o))
        self._first = gm.ngeoms
        for j, part in enumerate(parts):   # on the universe, posed each tick (the same shapes)
            gm.addGeometryObject(pin.GeometryObject(f"part_{j}_{part.name}", 0, 0, pin.SE3.Identity(), part.shape))
        for k in range(len(geometry)):
            for j in range(len(parts)):
                gm.addCollisionPair(pin.CollisionPair(k, self._first + j))
        self.model, self.data = gm, pin.GeometryData(gm)
        for i in range(len(self.data.distanceRequests)):   # the same queries as closest_batch
            self.data.distanceRequests[i] = geometry.request
        self._results = list(self.data.distanceResults)   # live references, read after each pass
        self._part_poses = [self.data.oMg[self._first + j] for j in range(len(parts))]   # written in place
        self._object_poses = [self.data.oMg[k] for k in range(self._first)]               # (distances_at)
        self._capsule = np.array([part.capsule for part in parts], bool)
        self._active = None

    def _activate(self, live: tuple) -> list[int]:
        """Only the live parts' pairs are computed; their pair indices, object-major."""
        n = len(self.parts)
        if live != self._active:
            self._active, on = live, set(live)
            for i in range(len(self._results)):
                self.data.activeCollisionPairs[i] = i % n in on
            self._live_pairs = [k * n + j for k in range(len(self.geometry)) for j in live]
        return self._live_pairs

    def near_pairs(self, robot, live, a: np.ndarray, b: np.ndarray, position_margins: np.ndarray, d_max_m: float):
        """The pairs of the objects, at the placements of `robot` (a dynamics.RobotModel,
        kinematics done), and the live parts (end points a, b (L, 3), position margins δp (L,))
        with d − δp ≤ d_max, object first: (object k (P,), slot in live (P,), d (P,), C on the
        link (P, 3), witness on the part (P, 3), unit n from C (P, 3), g = J_Cᵀ n (P, n)).
        CompiledRobotModel.arm_pairs computes the same in one compiled call."""
        distances = self.distances(robot.data, live, a, b)
        ks, slots = np.nonzero(distances - position_margins[None, :] <= d_max_m)
        dist = distances[ks, slots]
        C, on_part, N = self.witnesses(ks, live[slots], dist)
        return ks, slots, dist, C, on_part, N, self.geometry.normal_jacobians(robot, ks, C, N)

    def distances(self, data: pin.Data, live, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(objects, len(live)) signed distances of the objects, at data's joint placements
        (forward kinematics done), to the live parts with end points a, b (L, 3) (b = a for a
        sphere); the witnesses of a pair then come from `witnesses`."""
        pin.updateGeometryPlacements(self.geometry.model, data, self.model, self.data)
        return self._distances(live, a, b)

    def distances_at(self, rotations, translations, live, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """`distances` with the objects at given world placements (rotations (K, 3, 3), translations
        (K, 3), in object order: another model's link poses, as the plant-side judge places them)
        instead of a pin.Data's."""
        for pose, R_k, t_k in zip(self._object_poses, rotations, translations):
            pose.rotation, pose.translation = R_k, t_k
        return self._distances(live, a, b)

    def _distances(self, live, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        pairs = self._activate(tuple(live.tolist()))
        gm, gd = self.model, self.data
        capsule = self._capsule[live]
        if capsule.any():
            R, middle, length = part_poses(a[capsule], b[capsule])
            for j, R_j, m_j, L_j in zip(live[capsule].tolist(), R, middle, length.tolist()):
                self.parts[j].shape.halfLength = 0.5 * L_j
                pose = self._part_poses[j]
                pose.rotation, pose.translation = R_j, m_j
        sphere = ~capsule   # about its centre (part_poses' middle: a where b = a), unrotated
        for j, m_j in zip(live[sphere].tolist(), 0.5 * (a[sphere] + b[sphere])):
            pose = self._part_poses[j]
            pose.rotation, pose.translation = _I3, m_j
        pin.computeDistances(gm, gd)
        res = self._results
        return np.array([res[i].min_distance for i in pairs]).reshape(len(self.geometry), len(live))

    def witnesses(self, objects, parts, dist: np.ndarray):
        """(C on the link (P, 3), witness on the part (P, 3), unit normal from the link toward the
        part (P, 3)) of pairs (objects[i], parts[i]) from the last `distances` pass; `dist`: their
        distances."""
        pairs = (np.asarray(objects) * len(self.parts) + np.asarray(parts)).tolist()
        c1, nrm = np.empty((len(pairs), 3)), np.empty((len(pairs), 3))
        res = self._results
        for i, pair in enumerate(pairs):
            r = res[pair]
            c1[i], nrm[i] = r.getNearestPoint1(), r.normal
        return _unit_normals(c1, nrm, dist, lambda i: res[pairs[i]].getNearestPoint2())


_SIZES = {"Cylinder": lambda g: (g.radius, g.halfLength, 0.0), "Capsule": lambda g: (g.radius, g.halfLength, 0.0),
          "Sphere": lambda g: (g.radius, 0.0, 0.0), "Box": lambda g: tuple(g.halfSide)}


_BALLS = {"Cylinder": lambda g: math.hypot(g.radius, g.halfLength), "Capsule": lambda g: g.radius + g.halfLength,
          "Sphere": lambda g: g.radius, "Box": lambda g: math.sqrt(float(np.dot(g.halfSide, g.halfSide)))}


def bounding_radii(shapes) -> np.ndarray:
    """(K,) radius of a ball about each coal shape's own origin that holds the shape (coal's
    primitives are centred there); inf for any other shape (no bound)."""
    return np.array([_BALLS[type(g).__name__](g) if type(g).__name__ in _BALLS else math.inf for g in shapes])


def segment_point_distances(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(K, P) distances of points c (K, 3) to segments a → b (P, 3) (b = a: a point)."""
    ab = b - a
    L2 = np.vecdot(ab, ab)
    ca = c[:, None, :] - a[None]
    s = np.clip(np.vecdot(ca, ab[None]) / np.where(L2 > 0.0, L2, 1.0), 0.0, 1.0)
    r = ca - s[..., None] * ab[None]
    return np.sqrt(np.vecdot(r, r))


def compiled_numbers(geometry: RobotGeometry, parts: list[ObstaclePart]) -> dict:
    """The objects and parts of a PairQueries as the numbers of the compiled pass
    (CompiledRobotModel.register_collision): the same shapes, placements and request."""
    types = [type(s).__name__ for s in geometry.shapes]
    unknown = sorted(set(types) - set(_SIZES))
    if unknown:
        raise ValueError(f"the compiled whole-arm pairs take {sorted(_SIZES)} collision shapes, not {unknown}; "
                         "set solver.kernels: python")
    return {"objects": {"joints": geometry.joints, "placements": [P.homogeneous for P in geometry.placements],
                        "types": types, "sizes": [np.array(_SIZES[t](s), float) for t, s in zip(types, geometry.shapes)],
                        "support_masks": geometry.support_masks, "gjk_tolerance": geometry.request.gjk_tolerance},
            "parts": {"radii": [p.radius_m for p in parts], "capsule": [p.capsule for p in parts]}}
