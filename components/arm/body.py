"""The robot's body as points: what a voxel map can be checked against, and carved free by.

Each collision solid of the robot model (boxes and cylinders, ``qam_arm.urdf``) is sampled on its
surface and through its volume at a spacing finer than the map's voxels, once; at a configuration
the samples are placed by forward kinematics (Pinocchio's geometry placements). A map voxel that
holds a sample is a voxel the robot is in: the mapper marks those free (the robot is there, so
nothing else is) and the arm controller refuses configurations whose samples fall in occupied (or,
while exploring, unknown) voxels. ``inflate_m`` grows every solid, as a safety margin.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from components.arm.kinematics import Kinematics
from components.robot import URDF


def _box_points(half: np.ndarray, spacing: float, solid: bool) -> np.ndarray:
    axes = [np.linspace(-h, h, max(2, int(np.ceil(2 * h / spacing)) + 1)) for h in half]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    if solid:
        return g
    on_face = np.any(np.isclose(np.abs(g), half), axis=1)
    return g[on_face]


def _cylinder_points(radius: float, half_length: float, spacing: float, solid: bool) -> np.ndarray:
    zs = np.linspace(-half_length, half_length, max(2, int(np.ceil(2 * half_length / spacing)) + 1))
    rings = [np.zeros((1, 2))]
    for r in np.linspace(spacing, radius, max(1, int(np.ceil(radius / spacing)))):
        n = max(6, int(np.ceil(2 * np.pi * r / spacing)))
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        rings.append(np.column_stack([r * np.cos(a), r * np.sin(a)]))
    disc = np.vstack(rings)
    if solid:
        return np.column_stack([np.tile(disc, (len(zs), 1)), np.repeat(zs, len(disc))])
    rim = rings[-1]
    side = np.column_stack([np.tile(rim, (len(zs), 1)), np.repeat(zs, len(rim))])
    caps = np.vstack([np.column_stack([disc, np.full(len(disc), z)]) for z in (-half_length, half_length)])
    return np.vstack([side, caps])


class RobotBody:
    def __init__(self, kin: Kinematics, spacing_m: float = 0.025, inflate_m: float = 0.0, solid: bool = False,
                 skip: tuple[str, ...] = ("track_base_0",), only: tuple[str, ...] | None = None):
        """``solid``: sample the volumes (to carve a map free), else the surfaces (to check for
        collisions: enough when the path is sampled finer than the solids); ``skip``: solids not
        to sample (the track's rail lies on the floor, it never moves); ``only``: just these."""
        self.kin = kin
        self.geom = pin.buildGeomFromUrdf(kin.model, str(URDF), pin.COLLISION)
        self.gdata = pin.GeometryData(self.geom)
        self.local: list[tuple[int, np.ndarray]] = []
        for i, g in enumerate(self.geom.geometryObjects):
            if g.name in skip or (only is not None and g.name not in only):
                continue
            geo = g.geometry
            if hasattr(geo, "halfSide"):
                pts = _box_points(np.asarray(geo.halfSide) + inflate_m, spacing_m, solid)
            else:
                pts = _cylinder_points(geo.radius + inflate_m, geo.halfLength + inflate_m, spacing_m, solid)
            self.local.append((i, pts))
        self.names = [self.geom.geometryObjects[i].name for i, _ in self.local]
        self.count = sum(len(p) for _, p in self.local)
        self._parts: dict[tuple[str, ...], np.ndarray] = {}

    def points(self, q: np.ndarray) -> np.ndarray:
        """(n, 3) world points of the body at configuration ``q``."""
        pin.updateGeometryPlacements(self.kin.model, self.kin.data, self.geom, self.gdata, np.asarray(q, float))
        out = np.empty((self.count, 3))
        start = 0
        for i, pts in self.local:  # each solid's samples placed straight into their rows
            M = self.gdata.oMg[i]
            rows = out[start:start + len(pts)]
            np.matmul(pts, M.rotation.T, out=rows)
            rows += M.translation
            start += len(pts)
        return out

    def part(self, names: tuple[str, ...]) -> np.ndarray:
        """Which of ``points()``'s rows belong to the named solids (a boolean mask, cached)."""
        key = tuple(names)
        if key not in self._parts:
            self._parts[key] = np.concatenate([np.full(len(p), n in key) for n, (_, p) in zip(self.names, self.local)])
        return self._parts[key]

    def points_along(self, path: np.ndarray) -> np.ndarray:
        """All body points of every configuration of a path (k, 7)."""
        return np.vstack([self.points(q) for q in path])
