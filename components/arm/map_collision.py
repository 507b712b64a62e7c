"""Collisions against what the robot has mapped: the mapper's occupancy grid, kept as a replica.

A configuration collides when a sample of the robot's body (``body.RobotBody``, its collision
solids' surfaces, grown by a margin) falls in an occupied voxel, or, while exploring
(``avoid_unknown``), in one nobody has seen yet: the unknown is treated as occupied, since a real
robot cannot know what it would hit there. Samples outside the mapped box (the site's bounds, given
by the mission) count as unknown that will never be seen: ``Blocked.lasting``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from components.arm.body import RobotBody
from components.arm.kinematics import Kinematics
from components.mapping.grid import OCCUPIED, UNKNOWN
from components.mapping.replica import MapReplica
from schemas.map import MapInfo
from schemas.sensors import PointCloud


@dataclass(frozen=True)
class Blocked:
    """The first configuration of a path in collision with the map (its index), and why; ``lasting``
    when the body leaves the site's bounds there (no later map will clear that)."""

    index: int
    reason: str
    lasting: bool = False


class MapCollision:
    def __init__(self, kin: Kinematics, margin_m: float = 0.02, clearance_m: float = 0.03):
        self.kin, self.margin_m, self.clearance_m = kin, margin_m, clearance_m
        self.replica: MapReplica | None = None
        self.body: RobotBody | None = None
        self.clear_body: RobotBody | None = None  # the body grown by the clearance a goal must keep

    @property
    def ready(self) -> bool:
        return self.replica is not None

    def on_info(self, info: MapInfo) -> None:
        self.replica = MapReplica(info)
        self.body = RobotBody(self.kin, spacing_m=info.resolution_m * 0.75, inflate_m=self.margin_m)
        self.clear_body = RobotBody(self.kin, spacing_m=info.resolution_m * 0.75,
                                    inflate_m=self.margin_m + self.clearance_m)

    def on_update(self, cloud: PointCloud) -> None:
        if self.replica is not None:
            self.replica.apply(cloud)

    def touched(self, q: np.ndarray, grow: int = 0) -> np.ndarray:
        """Flat indices (sorted) of the map voxels the body (with its margin) is in at ``q``, and with
        ``grow`` their neighbours that many voxels out."""
        if self.replica is None:
            return np.zeros(0, np.int64)
        spec = self.replica.spec
        ijk, inside = spec.ijk(self.body.points(q))
        flat = np.unique(spec.flat(ijk[inside]))  # 1-D uniques: np.unique(axis=0) on rows is slow
        if not grow:
            return flat
        r = np.arange(-grow, grow + 1)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        near = (spec.unflat(flat)[:, None] + offsets[None]).reshape(-1, 3)
        near = near[np.all((near >= 0) & (near < np.array(spec.shape)), axis=1)]
        return np.unique(spec.flat(near))

    def too_close(self, q: np.ndarray, here: np.ndarray) -> str | None:
        """An occupied voxel within ``clearance_m`` of the body (beyond its margin) at ``q``, not
        counting ``here`` (sorted): a goal posture must keep this clearance, or a later, better look
        at the obstacle (or any motion out) could find the arm inside it."""
        if self.replica is None:
            return None
        spec = self.replica.spec
        ijk, inside = spec.ijk(self.clear_body.points(q))
        near = np.unique(spec.flat(ijk[inside]))
        occupied = near[self.replica.grid.state(near) == OCCUPIED]
        if len(here) and len(occupied):
            pos = np.minimum(np.searchsorted(here, occupied), len(here) - 1)
            occupied = occupied[here[pos] != occupied]
        if len(occupied):
            p = self.replica.spec.centers(occupied[:1])[0]
            return f"map: occupied voxel within {self.clearance_m:.2f} m at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
        return None

    def blocked(self, path: np.ndarray, avoid_unknown: bool, start: np.ndarray | None = None,
                here: np.ndarray | None = None) -> Blocked | None:
        """The first configuration of ``path`` (k, 7) in collision with the map; None: free.
        Voxels the body is in at ``start`` (where the arm is now) do not count: the robot is there,
        so whatever the map says of them, moving out of them is safe."""
        if self.replica is None:
            return None
        spec, grid = self.replica.spec, self.replica.grid
        if here is None:
            here = self.touched(start) if start is not None else np.zeros(0, np.int64)
        for i, q in enumerate(np.atleast_2d(path)):
            pts = self.body.points(q)
            ijk, inside = spec.ijk(pts)
            flat = spec.flat(ijk[inside])
            state = np.full(len(pts), UNKNOWN, np.uint8)
            state[inside] = grid.state(flat)
            bad = (state == OCCUPIED) | ((state == UNKNOWN) if avoid_unknown else False)
            if len(here) and bad[inside].any():  # ``here`` is sorted (np.unique): a binary search, not np.isin
                pos = np.minimum(np.searchsorted(here, flat), len(here) - 1)
                bad[np.flatnonzero(inside)[here[pos] == flat]] = False
            if bad.any():
                outside = ~inside & bad
                k = int(np.argmax(outside)) if outside.any() else int(np.argmax(bad))
                p = pts[k]
                if outside.any():
                    return Blocked(i, f"map: outside the site's bounds at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})", True)
                what = "occupied" if state[k] == OCCUPIED else "unknown"
                return Blocked(i, f"map: {what} voxel at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})")
        return None
