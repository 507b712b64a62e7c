"""What the scan has really measured of the chosen patches, and views aimed at what it has not.

The tiling (``viewpoints``) covers a patch on paper; the measured cloud says what was seen: an
obstacle in front of the surface, a view moved back or skipped, a corner that hides a strip. Each
patch gets a grid of ``cell_m`` cells on its plane; a cell is covered once a point of the mapper's
dense cloud lies within ``tolerance_m`` of the plane above it. The region to cover starts as the
patch's rectangle and grows where the dense cloud shows the surface going on past it
(``PatchCoverage.expected``). Its uncovered cells group into gaps (``scipy.ndimage.label``).

For each gap, candidate views look at it from around its normal (tilted by up to ``max_tilt_deg``
at a few distances); a candidate's worth is how many of the gap's cells it would see: inside a
cone that fits the camera's narrower field of view at any roll, within range, and not hidden
behind an occupied voxel of the map (``visible_from``: each line of sight sampled at half a voxel,
the last ``clearance_m`` before the surface exempt, as the surface itself is occupied). Views are
picked greedily (the best that is reachable, then the best for what is left; at most
``max_ik_tries`` reachability checks a round, over all gaps). Written here: the
set cover over a voxel map's lines of sight is specific to this planner.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from components.mapping.grid import OCCUPIED, GridSpec
from components.planning.stage import look_at
from schemas.planning import Patch


@dataclass
class Gap:
    patch: int
    points: np.ndarray  # (n, 3) world centres of its uncovered cells
    normal: np.ndarray

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)


class PatchCoverage:
    """Per chosen patch, which cells of its plane the dense cloud has points on.

    The segmenter's patch comes from the coarse and fine models, so its rectangle can stop short of
    the real surface (a free end seen only obliquely in stage 1). The grid therefore spans the
    rectangle plus ``margin_m`` on each side, and the region the scan must cover grows with what
    the dense cloud shows: outwards over each next pair of columns (rows) that are covered along at
    least ``support`` of the rectangle's span (less a ``border_cells`` ring, where a box overhangs
    the real edge). A surface that goes on past the rectangle is followed by the gap rounds; beyond
    a real edge nothing is measured, so nothing is added."""

    def __init__(self, patches: list[Patch], cell_m: float = 0.03, tolerance_m: float = 0.04, border_cells: int = 1,
                 margin_m: float = 0.45, support: float = 0.3):
        self.patches = patches
        self.support = support
        self.cell, self.tolerance, self.border = cell_m, tolerance_m, border_cells
        self.pad = int(np.ceil(margin_m / cell_m))
        self.grids, self.rects = [], []
        for p in patches:
            nu = max(1, int(np.ceil((p.extent_u_m[1] - p.extent_u_m[0]) / cell_m)))
            nv = max(1, int(np.ceil((p.extent_v_m[1] - p.extent_v_m[0]) / cell_m)))
            self.grids.append(np.zeros((nv + 2 * self.pad, nu + 2 * self.pad), bool))
            self.rects.append((self.pad, self.pad + nv, self.pad, self.pad + nu))  # rows, cols of the rectangle

    def _axes(self, p: Patch):
        return (np.array(p.centroid_m), np.array(p.normal), np.array(p.axis_u), np.array(p.axis_v))

    def _origin(self, p: Patch) -> tuple[float, float]:
        """(u, v) of the grid's first cell corner."""
        return p.extent_u_m[0] - self.pad * self.cell, p.extent_v_m[0] - self.pad * self.cell

    def add(self, points: np.ndarray) -> None:
        if not len(points):
            return
        for p, grid in zip(self.patches, self.grids):
            c, n, u, v = self._axes(p)
            u0, v0 = self._origin(p)
            rel = points - c
            near = np.abs(rel @ n) <= self.tolerance
            a = ((rel[near] @ u) - u0) / self.cell
            b = ((rel[near] @ v) - v0) / self.cell
            ok = (a >= 0) & (b >= 0) & (a < grid.shape[1]) & (b < grid.shape[0])
            grid[b[ok].astype(int), a[ok].astype(int)] = True

    def expected(self, k: int) -> np.ndarray:
        """The cells patch ``k``'s scan must cover (see the class docstring)."""
        grid, (r0, r1, c0, c1) = self.grids[k], self.rects[k]
        r0, r1, c0, c1 = self._grown(grid, r0, r1, c0, c1)
        out = np.zeros_like(grid)
        b = self.border
        if r1 - r0 > 2 * b and c1 - c0 > 2 * b:
            out[r0 + b:r1 - b, c0 + b:c1 - b] = True
        return out

    def _grown(self, grid: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> tuple[int, int, int, int]:
        """The rectangle pushed out, side by side, over each next column (row) of cells that the
        dense cloud covers along at least ``support`` of the rectangle's span: a surface going on
        shows as a band, flying pixels at an edge and the other face's cells at a corner as specks
        or a single line."""
        need = self.support
        while c0 > 0 and grid[r0:r1, c0 - 1].mean() >= need and grid[r0:r1, c0 - 2 if c0 > 1 else 0].mean() >= need:
            c0 -= 1
        while c1 < grid.shape[1] and grid[r0:r1, c1].mean() >= need and grid[r0:r1, min(c1 + 1, grid.shape[1] - 1)].mean() >= need:
            c1 += 1
        while r0 > 0 and grid[r0 - 1, c0:c1].mean() >= need and grid[r0 - 2 if r0 > 1 else 0, c0:c1].mean() >= need:
            r0 -= 1
        while r1 < grid.shape[0] and grid[r1, c0:c1].mean() >= need and grid[min(r1 + 1, grid.shape[0] - 1), c0:c1].mean() >= need:
            r1 += 1
        return r0, r1, c0, c1

    def fraction(self) -> float:
        """Covered share of all patches' expected cells (the planner's own measure)."""
        expected = [self.expected(k) for k in range(len(self.grids))]
        total = sum(int(e.sum()) for e in expected)
        return sum(int((g & e).sum()) for g, e in zip(self.grids, expected)) / total if total else 0.0

    def gaps(self, min_cells: int = 3) -> list[Gap]:
        out = []
        for k, (p, grid) in enumerate(zip(self.patches, self.grids)):
            c, n, u, v = self._axes(p)
            u0, v0 = self._origin(p)
            labels, count = ndimage.label(~grid & self.expected(k))
            for lab in range(1, count + 1):
                rows, cols = np.nonzero(labels == lab)
                if len(rows) < min_cells:
                    continue
                a = u0 + (cols + 0.5) * self.cell
                b = v0 + (rows + 0.5) * self.cell
                out.append(Gap(p.id, c + a[:, None] * u + b[:, None] * v, n))
        return out


def tile_gaps(patch: Patch, spot: np.ndarray, size_m: tuple[float, float], cell_m: float,
              min_cells: int = 3, parts: int = 2) -> list[Gap]:
    """A tile's footprint (``size_m`` wide and high about ``spot``, on the patch) as ``parts`` x
    ``parts`` gaps, clipped to the patch: for a tile no view can take square, each part is aimed at
    on its own, from wherever it is seen past what is in front of the tile."""
    c, n, u, v = (np.array(x, float) for x in (patch.centroid_m, patch.normal, patch.axis_u, patch.axis_v))
    a, b = float((spot - c) @ u), float((spot - c) @ v)
    (u0, u1), (v0, v1) = patch.extent_u_m, patch.extent_v_m
    a_edges = a + size_m[0] * (np.arange(parts + 1) / parts - 0.5)
    b_edges = b + size_m[1] * (np.arange(parts + 1) / parts - 0.5)
    out = []
    for a_lo, a_hi in zip(a_edges[:-1], a_edges[1:]):
        for b_lo, b_hi in zip(b_edges[:-1], b_edges[1:]):
            us = np.arange(max(a_lo, u0) + cell_m / 2, min(a_hi, u1), cell_m)
            vs = np.arange(max(b_lo, v0) + cell_m / 2, min(b_hi, v1), cell_m)
            if len(us) * len(vs) < min_cells:
                continue
            A, B = (g.ravel() for g in np.meshgrid(us, vs))
            out.append(Gap(patch.id, c + A[:, None] * u + B[:, None] * v, n))
    return out


def visible_from(eye: np.ndarray, points: np.ndarray, spec: GridSpec, state: np.ndarray,
                 clearance_m: float = 0.08) -> np.ndarray:
    """(n,) bool: the line of sight from ``eye`` to each point crosses no occupied voxel (its last
    ``clearance_m`` exempt)."""
    d = points - eye
    length = np.linalg.norm(d, axis=1)
    step = spec.resolution / 2
    t = np.arange(step, max(float(length.max()) - clearance_m, step) + 1e-9, step)
    samples = eye + d[:, None, :] * (t[None, :, None] / length[:, None, None])
    valid = t[None, :] < (length - clearance_m)[:, None]
    ijk = np.floor((samples - np.asarray(spec.origin)) / spec.resolution).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < spec.shape), axis=2) & valid
    flat = np.ravel_multi_index(tuple(np.where(inside[..., None], ijk, 0).transpose(2, 0, 1)), spec.shape)
    return ~np.any(inside & (state[flat] == OCCUPIED), axis=1)


@dataclass
class GapView:
    position: np.ndarray
    rotation: np.ndarray
    gap: Gap  # the gap it was aimed at
    sees: np.ndarray  # (n,) bool over the cells it was scored on: its gap's, or every gap's when pooled


def candidates(gap: Gap, distances_m: list[float], tilts_deg: list[float], azimuths: int):
    """(eye, target) around the gap's normal: straight on, then tilted on rings of ``azimuths``."""
    target = gap.centroid
    n = gap.normal / np.linalg.norm(gap.normal)
    e1 = np.cross(n, [0.0, 0.0, 1.0])
    e1 = e1 / np.linalg.norm(e1) if np.linalg.norm(e1) > 1e-6 else np.array([1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    for dist in distances_m:
        for tilt in tilts_deg:
            for k in range(azimuths if tilt > 0 else 1):
                phi = 2 * np.pi * k / azimuths
                direction = np.cos(np.radians(tilt)) * n + np.sin(np.radians(tilt)) * (np.cos(phi) * e1 + np.sin(phi) * e2)
                yield target + dist * direction, target


def sees(eye: np.ndarray, target: np.ndarray, points: np.ndarray, spec: GridSpec, state: np.ndarray,
         half_angle_deg: float, range_m: tuple[float, float]) -> np.ndarray:
    axis = (target - eye) / np.linalg.norm(target - eye)
    d = points - eye
    dist = np.linalg.norm(d, axis=1)
    in_cone = (d @ axis) / dist >= np.cos(np.radians(half_angle_deg))
    ok = in_cone & (dist >= range_m[0]) & (dist <= range_m[1])
    if ok.any():
        ok[ok] = visible_from(eye, points[ok], spec, state)
    return ok


def plan_gap_views(gaps: list[Gap], spec: GridSpec, state: np.ndarray, reachable, *, max_views: int,
                   distances_m: list[float], tilts_deg: list[float], azimuths: int, half_angle_deg: float,
                   range_m: tuple[float, float], min_new: int = 3, max_ik_tries: int = 40,
                   pooled: bool = False) -> list[GapView]:
    """Greedy cover of the gaps' cells; ``reachable(position, rotation) -> joints | None``.

    ``pooled``: every candidate, whichever gap it is aimed at, is scored on the cells of all the
    gaps together (the parts of one tile: a view aimed at one part often takes its neighbours
    too, so fewer views cover the tile)."""
    spans = np.cumsum([0] + [len(g.points) for g in gaps])
    cells = np.vstack([g.points for g in gaps]) if gaps else np.zeros((0, 3))
    scopes = [slice(0, len(cells)) if pooled else slice(spans[gi], spans[gi + 1]) for gi in range(len(gaps))]
    pending = np.ones(len(cells), bool)
    scored = []  # (gap index, eye, target, sees over all the cells)
    for gi, g in enumerate(gaps):
        for eye, target in candidates(g, distances_m, tilts_deg, azimuths):
            s = np.zeros(len(cells), bool)
            s[scopes[gi]] = sees(eye, target, cells[scopes[gi]], spec, state, half_angle_deg, range_m)
            if s.sum() >= min_new:
                scored.append((gi, eye, target, s))
    chosen: list[GapView] = []
    rejected: set[int] = set()
    tries = 0  # IK attempts this round, over all gaps: a hard gap must not starve the others
    while len(chosen) < max_views and tries < max_ik_tries:
        gains = np.array([(s & pending).sum() if k not in rejected else -1 for k, (_, _, _, s) in enumerate(scored)])
        picked = False
        for k in np.lexsort((np.arange(len(gains)), -gains)):  # best first, ties by order
            if gains[k] < min_new or tries >= max_ik_tries:
                break
            gi, eye, target, s = scored[k]
            tries += 1
            rejected.add(int(k))
            R = look_at(eye, target)
            if reachable(eye, R) is None:
                continue
            chosen.append(GapView(eye, R, gaps[gi], s[scopes[gi]]))
            pending &= ~s
            picked = True
            break
        if not picked:
            break
    return chosen
