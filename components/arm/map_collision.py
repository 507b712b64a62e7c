"""Collisions against what the robot has mapped: the mapper's occupancy grids, kept as replicas.

A configuration collides when a sample of the robot's body (``body.RobotBody``, its collision
solids' surfaces, grown by a margin) falls in an occupied voxel, or, while exploring
(``avoid_unknown``), in one nobody has seen yet: the unknown is treated as occupied, since a real
robot cannot know what it would hit there. Samples outside the mapped box (the site's bounds, given
by the mission) count as unknown that will never be seen: ``Blocked.lasting``.

Two layers: the coarse grid of the whole site (5 cm) and, when wired, the fine grid of the target
volume (2 cm). A 5 cm voxel holding a wall's surface stands up to 5 cm proud of it; with the margin
and a goal's clearance the kit then kept 7-10 cm off every surface, and no posture could put the
laser on a screw 2 cm from an inside corner (seed 5's screw_21: every one of ~2000 tried). So the
parts that go close to surfaces (``FINE_SOLIDS``: forearm, wrist, flange, kit) are judged by the
fine grid wherever it knows the voxel, sampled at its finer spacing; where it has not seen, and
for the rest of the body, the coarse grid decides as before.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from components.arm.body import RobotBody
from components.arm.kinematics import Kinematics
from components.mapping.grid import OCCUPIED, UNKNOWN
from components.mapping.replica import MapReplica
from schemas.map import MapInfo
from schemas.sensors import PointCloud

FINE_SOLIDS = ("link_4_0", "link_5_0", "link_6_0", "kit_plate_0")  # what reaches in close to a surface
EMPTY = np.zeros(0, np.int64)


@dataclass(frozen=True)
class Blocked:
    """The first configuration of a path in collision with the map (its index), and why; ``lasting``
    when the body leaves the site's bounds there (no later map will clear that)."""

    index: int
    reason: str
    lasting: bool = False


@dataclass(frozen=True)
class Excused:
    """Voxels (sorted flat indices, per grid) that do not count: where the body is now."""

    coarse: np.ndarray = field(default_factory=lambda: EMPTY)
    fine: np.ndarray = field(default_factory=lambda: EMPTY)


def _excused(here) -> Excused:
    if here is None:
        return Excused()
    return here if isinstance(here, Excused) else Excused(np.asarray(here, np.int64))


def _not_in(flat: np.ndarray, sorted_ids: np.ndarray) -> np.ndarray:
    """Which of ``flat`` are not in ``sorted_ids`` (a binary search: np.isin sorts both)."""
    if not len(sorted_ids) or not len(flat):
        return np.ones(len(flat), bool)
    pos = np.minimum(np.searchsorted(sorted_ids, flat), len(sorted_ids) - 1)
    return sorted_ids[pos] != flat


class _Layer:
    """One grid's replica and the body sampled finer than its voxels (plain, and grown by the clearance)."""

    def __init__(self, kin: Kinematics, info: MapInfo, margin_m: float, clearance_m: float,
                 only: tuple[str, ...] | None = None):
        self.replica = MapReplica(info)
        spacing = info.resolution_m * 0.75
        self.body = RobotBody(kin, spacing_m=spacing, inflate_m=margin_m, only=only)
        self.clear_body = RobotBody(kin, spacing_m=spacing, inflate_m=margin_m + clearance_m, only=only)

    def states(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per point: its flat index (where inside), whether it is inside, its state (UNKNOWN outside)."""
        spec = self.replica.spec
        ijk, inside = spec.ijk(pts)
        # every point's index at once, the outside ones then overwritten (cheaper than a masked gather)
        flat = np.where(inside, spec.flat(ijk), -1)
        state = np.where(inside, self.replica.grid.state(np.where(inside, flat, 0)), UNKNOWN).astype(np.uint8)
        return flat, inside, state


class MapCollision:
    def __init__(self, kin: Kinematics, margin_m: float = 0.02, clearance_m: float = 0.03):
        self.kin, self.margin_m, self.clearance_m = kin, margin_m, clearance_m
        self.coarse: _Layer | None = None
        self.fine: _Layer | None = None

    # the coarse layer's parts, as callers (planners sharing their own replica) know them
    @property
    def replica(self) -> MapReplica | None:
        return None if self.coarse is None else self.coarse.replica

    @replica.setter
    def replica(self, replica: MapReplica) -> None:
        self.coarse.replica = replica

    @property
    def body(self) -> RobotBody | None:
        return None if self.coarse is None else self.coarse.body

    @property
    def ready(self) -> bool:
        return self.coarse is not None

    def on_info(self, info: MapInfo) -> None:
        self.coarse = _Layer(self.kin, info, self.margin_m, self.clearance_m)

    def on_update(self, cloud: PointCloud) -> None:
        if self.coarse is not None:
            self.coarse.replica.apply(cloud)

    def on_fine_info(self, info: MapInfo) -> None:
        self.fine = _Layer(self.kin, info, self.margin_m, self.clearance_m, only=FINE_SOLIDS)

    def on_fine_update(self, cloud: PointCloud) -> None:
        if self.fine is not None:
            self.fine.replica.apply(cloud)

    # --- queries --------------------------------------------------------------------------------
    def touched(self, q: np.ndarray, grow: int = 0) -> Excused:
        """The voxels (each grid's, sorted flat indices) the body (with its margin) is in at ``q``,
        and with ``grow`` their neighbours that many voxels out."""
        if self.coarse is None:
            return Excused()
        return Excused(self._touched(self.coarse, q, grow),
                       EMPTY if self.fine is None else self._touched(self.fine, q, grow))

    @staticmethod
    def _touched(layer: _Layer, q: np.ndarray, grow: int) -> np.ndarray:
        spec = layer.replica.spec
        ijk, inside = spec.ijk(layer.body.points(q))
        flat = np.unique(spec.flat(ijk[inside]))  # 1-D uniques: np.unique(axis=0) on rows is slow
        if not grow:
            return flat
        r = np.arange(-grow, grow + 1)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        near = (spec.unflat(flat)[:, None] + offsets[None]).reshape(-1, 3)
        near = near[np.all((near >= 0) & (near < np.array(spec.shape)), axis=1)]
        return np.unique(spec.flat(near))

    def _judged_fine(self, body: RobotBody, pts: np.ndarray) -> np.ndarray:
        """Which of a coarse body's points the fine grid judges instead: its parts', where it knows
        the voxel."""
        out = np.zeros(len(pts), bool)
        if self.fine is None:
            return out
        part = body.part(FINE_SOLIDS)
        _, inside, state = self.fine.states(pts[part])
        out[np.flatnonzero(part)] = inside & (state != UNKNOWN)
        return out

    def _hits(self, q: np.ndarray, avoid_unknown: bool, here: Excused, clear: bool):
        """The offending body points at ``q``: (points, states, outside-the-site flags), coarse then fine."""
        c = self.coarse
        body = c.clear_body if clear else c.body
        pts = body.points(q)
        flat, inside, state = c.states(pts)
        bad = (state == OCCUPIED) | ((state == UNKNOWN) if avoid_unknown else False)
        bad &= ~self._judged_fine(body, pts)
        idx = np.flatnonzero(bad & inside)  # only the offending points are looked up among the excused
        bad[idx] = _not_in(flat[idx], here.coarse)
        found = [(pts[bad], state[bad], ~inside[bad])]
        if self.fine is not None:
            f = self.fine
            fpts = (f.clear_body if clear else f.body).points(q)
            fflat, finside, fstate = f.states(fpts)
            fbad = fstate == OCCUPIED  # unknown or outside the fine box: the coarse grid's call
            fidx = np.flatnonzero(fbad & finside)
            fbad[fidx] = _not_in(fflat[fidx], here.fine)
            if fbad.any() and len(here.coarse):
                # what the coarse grid excuses (its voxels around the body where it is now, 5 cm each)
                # stays excused: with the fine grid's 2 cm alone, seed 3's arm, its kit by wall_b's
                # free end, found every way out blocked within 0.2 s and the explorer gave up
                idx = np.flatnonzero(fbad)
                cflat, cinside, _ = c.states(fpts[idx])
                fbad[idx[cinside & ~_not_in(cflat, here.coarse)]] = False
            found.append((fpts[fbad], fstate[fbad], np.zeros(int(fbad.sum()), bool)))
        return found

    def too_close(self, q: np.ndarray, here) -> str | None:
        """An occupied voxel within ``clearance_m`` of the body (beyond its margin) at ``q``, not
        counting ``here``: a goal posture must keep this clearance, or a later, better look at the
        obstacle (or any motion out) could find the arm inside it."""
        if self.coarse is None:
            return None
        for pts, state, _ in self._hits(q, False, _excused(here), clear=True):
            if len(pts):
                p = pts[0]
                return f"map: occupied voxel within {self.clearance_m:.2f} m at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
        return None

    def blocked(self, path: np.ndarray, avoid_unknown: bool, start: np.ndarray | None = None,
                here=None) -> Blocked | None:
        """The first configuration of ``path`` (k, 7) in collision with the map; None: free.
        Voxels the body is in at ``start`` (where the arm is now) do not count: the robot is there,
        so whatever the map says of them, moving out of them is safe."""
        if self.coarse is None:
            return None
        if here is None:
            here = self.touched(start) if start is not None else Excused()
        here = _excused(here)
        for i, q in enumerate(np.atleast_2d(path)):
            for pts, state, outside in self._hits(q, avoid_unknown, here, clear=False):
                if not len(pts):
                    continue
                k = int(np.argmax(outside)) if outside.any() else 0
                p = pts[k]
                if outside[k]:
                    return Blocked(i, f"map: outside the site's bounds at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})", True)
                what = "occupied" if state[k] == OCCUPIED else "unknown"
                return Blocked(i, f"map: {what} voxel at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})")
        return None
