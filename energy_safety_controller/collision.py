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

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_Z = np.array([0.0, 0.0, 1.0])


def rotation_z_to(u: np.ndarray) -> np.ndarray:
    """A rotation whose third column is unit vector u (Frisvad's basis; no branch cut at u_z = 1)."""
    x, y, z = float(u[0]), float(u[1]), float(u[2])
    if z < -0.9999999:
        return np.array([[0.0, -1.0, x], [-1.0, 0.0, y], [0.0, 0.0, z]])
    a = 1.0 / (1.0 + z)
    b = -x * y * a
    return np.array([[1.0 - x * x * a, b, x], [b, 1.0 - y * y * a, y], [-x, -y, z]])


def shifted_linear_jacobians(J6: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(P, 3, n) linear Jacobians of points offset by r (P, 3) from frames with 6D Jacobians
    J6 (P, 6, n), linear first, world axes: J_v − [r]× J_ω (v_C = v_o + ω × r)."""
    Jv, Jw = J6[:, :3], J6[:, 3:]
    rx, ry, rz = r[:, 0, None], r[:, 1, None], r[:, 2, None]
    cross = np.stack([ry * Jw[:, 2] - rz * Jw[:, 1], rz * Jw[:, 0] - rx * Jw[:, 2],
                      rx * Jw[:, 1] - ry * Jw[:, 0]], axis=1)      # [r]× J_ω
    return Jv - cross


class ObstaclePart:
    """A sphere (a = b) or a capsule a–b of a given radius, with coal's shape kept across ticks."""

    def __init__(self, name: str, radius_m: float, capsule: bool):
        self.name, self.radius_m, self.capsule = name, float(radius_m), capsule
        self.shape = coal.Capsule(self.radius_m, 0.0) if capsule else coal.Sphere(self.radius_m)
        self.a = self.b = np.zeros(3)
        self._transform = coal.Transform3s()
        self._posed = True
        self.queries = {}   # robot object index -> coal.ComputeDistance with this part's shape

    def place(self, a: np.ndarray, b: np.ndarray | None = None) -> None:
        """New end points; coal's pose of the shape follows when a distance query needs it."""
        self.a = np.asarray(a, float)
        self.b = self.a if b is None else np.asarray(b, float)
        self._posed = False

    @property
    def transform(self) -> coal.Transform3s:
        if not self._posed:
            if self.capsule:
                axis = self.b - self.a
                length = math.sqrt(float(axis @ axis))
                self.shape.halfLength = 0.5 * length
                R = rotation_z_to(axis / length) if length > 1e-12 else np.eye(3)
                self._transform = coal.Transform3s(R, 0.5 * (self.a + self.b))
            else:
                self._transform = coal.Transform3s(np.eye(3), self.a)
            self._posed = True
        return self._transform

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
        self.names = [model.frames[o.parentFrame].name for o in objs]
        self.joints = [int(o.parentJoint) for o in objs]
        self.placements = [o.placement.copy() for o in objs]          # in the joint's frame
        # in the link's own (URDF) frame: what a link pose from another model places
        self.link_placements = [model.frames[o.parentFrame].placement.actInv(o.placement) for o in objs]
        self.shapes = [o.geometry for o in objs]
        # broad phase: each object inside a sphere about its placement's origin
        radii = []
        for sh in self.shapes:
            kind = type(sh).__name__
            if kind == "Cylinder":
                radii.append(math.hypot(float(sh.halfLength), float(sh.radius)))
            elif kind == "Capsule":
                radii.append(float(sh.halfLength) + float(sh.radius))
            elif kind == "Sphere":
                radii.append(float(sh.radius))
            else:
                sh.computeLocalAABB()
                radii.append(float(sh.aabb_radius + np.linalg.norm(sh.aabb_center)))
        self.bounding_radius_m = np.array(radii)
        self.request = coal.DistanceRequest()
        self.request.gjk_tolerance = 1e-9
        self.request.enable_signed_distance = True
        self.result = coal.DistanceResult()
        self.world: list[pin.SE3] = []
        self._transforms: list[coal.Transform3s] = []

    def __len__(self) -> int:
        return len(self.shapes)

    def update(self, data: pin.Data) -> None:
        """World placements of every object from data.oMi (forward kinematics already done)."""
        self.world = [data.oMi[j] * P for j, P in zip(self.joints, self.placements)]
        self._transforms = [coal.Transform3s(M.rotation, M.translation) for M in self.world]
        self.centres = np.array([M.translation for M in self.world])

    def lower_bounds(self, parts) -> np.ndarray:
        """(objects, parts) lower bounds on the distances: between bounding spheres (a part's
        about the middle of a–b), one vector pass."""
        ends = np.array([(p.a, p.b) for p in parts]).reshape(-1, 2, 3)
        half = ends[:, 1] - ends[:, 0]
        r = 0.5 * np.sqrt(np.einsum("ij,ij->i", half, half)) + np.array([p.radius_m for p in parts])
        gap = self.centres[:, None, :] - 0.5 * (ends[:, 0] + ends[:, 1])[None, :, :]
        d = np.sqrt(np.einsum("ijk,ijk->ij", gap, gap))
        return d - self.bounding_radius_m[:, None] - r[None, :]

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
        dist, c1, c2, nrm = np.empty(P), np.empty((P, 3)), np.empty((P, 3)), np.empty((P, 3))
        res, req = self.result, self.request
        Ts = self._transforms if transforms is None else transforms
        for i, (k, part) in enumerate(zip(objects, parts)):
            query = part.queries.get(k)
            if query is None:   # coal's functor keeps the shapes by reference (half lengths follow)
                query = part.queries[k] = coal.ComputeDistance(self.shapes[k], part.shape)
            res.clear()
            T_part = part.transform            # first: it also sets a capsule's half length
            dist[i] = query(Ts[k if transforms is None else i], T_part, req, res)
            c1[i], c2[i], nrm[i] = res.getNearestPoint1(), res.getNearestPoint2(), res.normal   # copied
        nn = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
        ok = np.isfinite(nn) & (nn >= 0.5)        # coal gives a unit normal; guard anyway
        nrm[ok] /= nn[ok, None]
        for i in np.flatnonzero(~ok):
            delta = c2[i] - c1[i]
            nd = float(np.linalg.norm(delta))
            nrm[i] = delta / nd if nd > 1e-12 else _Z
        return dist, c1, c2, nrm

    def joint_jacobians(self, data: pin.Data) -> dict:
        """LOCAL_WORLD_ALIGNED Jacobian of each object's joint (computeJointJacobians done)."""
        return {j: pin.getJointJacobian(self.model, data, j, _LWA) for j in set(self.joints)}

    def point_jacobian(self, data: pin.Data, k: int, point: np.ndarray) -> np.ndarray:
        """Linear Jacobian (3×n, world axes) of the link point `point`: the joint's
        LOCAL_WORLD_ALIGNED Jacobian shifted from the joint origin to the point."""
        j = self.joints[k]
        J = pin.getJointJacobian(self.model, data, j, _LWA)
        return shifted_linear_jacobians(J[None], (point - data.oMi[j].translation)[None])[0]
