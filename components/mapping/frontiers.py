"""Frontiers: free voxels next to unknown ones, kept up to date from what each update changed.

The paper's planner rescans every cell for frontiers after every scan and names that as its
weakness (Sec. III). Here the frontier set is maintained incrementally, as Keidar & Kaminka's
frontier detection (IJRR 2014) and FUEL do: a voxel's frontier status depends only on itself and
its 6 neighbours, so after an update only the changed voxels and their neighbours are looked at
(``FrontierMap.update``, which keeps each voxel's count of unknown neighbours so that a change
costs a constant amount of work); ``full_frontiers`` is the whole-grid scan it must always agree with
(``tests/test_frontiers.py``, thousands of random updates; ``bench/mapping.py`` for the speed).
Clusters are 26-connected components (scipy.ndimage.label over the frontiers' bounding box), and
the paper's information gain of a frontier cell is
    I_f = (N0 / N) * 1 / |P_f - P0|
with N0 the unknown voxels among the N voxels of a sphere of radius R around it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from components.mapping.grid import FREE, UNKNOWN, GridSpec

NEIGHBOURS_6 = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])


def full_frontiers(state: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """Boolean frontier mask (flat) from a state array, scanning the whole grid."""
    s = state.reshape(shape)
    unknown = s == UNKNOWN
    near_unknown = np.zeros(shape, bool)
    near_unknown[1:] |= unknown[:-1]
    near_unknown[:-1] |= unknown[1:]
    near_unknown[:, 1:] |= unknown[:, :-1]
    near_unknown[:, :-1] |= unknown[:, 1:]
    near_unknown[:, :, 1:] |= unknown[:, :, :-1]
    near_unknown[:, :, :-1] |= unknown[:, :, 1:]
    return ((s == FREE) & near_unknown).reshape(-1)


def _unknown_neighbour_counts(unknown: np.ndarray) -> np.ndarray:
    """Per voxel: how many of its 6 in-grid neighbours are unknown (3-D)."""
    u = unknown.astype(np.uint8)
    c = np.zeros(u.shape, np.uint8)
    c[1:] += u[:-1]
    c[:-1] += u[1:]
    c[:, 1:] += u[:, :-1]
    c[:, :-1] += u[:, 1:]
    c[:, :, 1:] += u[:, :, :-1]
    c[:, :, :-1] += u[:, :, 1:]
    return c


@numba.njit(cache=True, nogil=True)
def _apply_changes(state, unknown, count, mask, changed, nx, ny, nz, flipped):  # pragma: no cover - compiled
    """Written by hand (no library keeps frontiers incrementally), compiled with numba because
    the work is a scatter of random reads and writes that numpy can only do with temporaries.
    Pass 1: a voxel whose unknown-ness changed moves its 6 neighbours' unknown counts by one.
    Pass 2 (after all counts are final, so no voxel flips twice): each changed voxel is
    re-evaluated, and its neighbours too when their counts moved; frontier = free with at least
    one unknown neighbour. Returns how many entries of ``flipped`` it filled."""
    sy, sx = nz, ny * nz
    moved = np.zeros(len(changed), np.bool_)
    for idx in range(len(changed)):
        v = changed[idx]
        u = state[v] == UNKNOWN
        if u == unknown[v]:
            continue
        unknown[v] = u
        moved[idx] = True
        step = 1 if u else -1
        i, j, k = v // sx, (v // sy) % ny, v % nz
        if i + 1 < nx:
            count[v + sx] += step
        if i > 0:
            count[v - sx] += step
        if j + 1 < ny:
            count[v + sy] += step
        if j > 0:
            count[v - sy] += step
        if k + 1 < nz:
            count[v + 1] += step
        if k > 0:
            count[v - 1] += step
    n = 0
    for idx in range(len(changed)):
        v = changed[idx]
        i, j, k = v // sx, (v // sy) % ny, v % nz
        for d in range(7 if moved[idx] else 1):
            if d == 0:
                w = v
            elif d == 1:
                if i + 1 >= nx:
                    continue
                w = v + sx
            elif d == 2:
                if i == 0:
                    continue
                w = v - sx
            elif d == 3:
                if j + 1 >= ny:
                    continue
                w = v + sy
            elif d == 4:
                if j == 0:
                    continue
                w = v - sy
            elif d == 5:
                if k + 1 >= nz:
                    continue
                w = v + 1
            else:
                if k == 0:
                    continue
                w = v - 1
            now = state[w] == FREE and count[w] > 0
            if now != mask[w]:
                mask[w] = now
                flipped[n] = w
                n += 1
    return n


class FrontierMap:
    """Frontier mask kept from the state changes, with per-voxel unknown-neighbour counts so a
    change costs 6 count updates and 7 re-evaluations, independent of the map's size."""

    def __init__(self, spec: GridSpec):
        self.spec = spec
        self.rebuild(np.full(spec.size, UNKNOWN, np.uint8))  # a new map knows nothing

    def update(self, state: np.ndarray, changed: np.ndarray) -> np.ndarray:
        """Re-evaluate around the voxels whose state changed; returns the voxels whose frontier
        status flipped, each once (counts are final before any voxel is re-evaluated)."""
        changed = np.ascontiguousarray(changed, np.int64)
        if len(changed) == 0:
            return changed
        flipped = np.empty(7 * len(changed), np.int64)
        n = _apply_changes(np.ascontiguousarray(state), self._unknown, self._count, self.mask, changed,
                           *self.spec.shape, flipped)
        return flipped[:n]

    def rebuild(self, state: np.ndarray) -> None:
        self.mask = full_frontiers(state, self.spec.shape)
        self._unknown = state == UNKNOWN
        self._count = _unknown_neighbour_counts(self._unknown.reshape(self.spec.shape)).reshape(-1).astype(np.int16)

    @property
    def cells(self) -> np.ndarray:
        return np.flatnonzero(self.mask)


@dataclass
class Cluster:
    id: int
    cells: np.ndarray  # flat indices
    center: np.ndarray  # world, mean of the cells' centres
    representative: int  # the cell nearest the centre (a frontier cell itself)


def clusters(spec: GridSpec, frontier_cells: np.ndarray, min_size: int = 1) -> list[Cluster]:
    """26-connected components of the frontier cells, largest first (ties by position)."""
    if len(frontier_cells) == 0:
        return []
    ijk = spec.unflat(frontier_cells)
    lo, hi = ijk.min(axis=0), ijk.max(axis=0) + 1
    box = np.zeros(tuple(hi - lo), bool)
    box[tuple((ijk - lo).T)] = True
    labels, n = ndimage.label(box, structure=np.ones((3, 3, 3), bool))
    lab = labels[tuple((ijk - lo).T)]
    out = []
    for k in range(1, n + 1):
        cells = frontier_cells[lab == k]
        if len(cells) < min_size:
            continue
        centers = spec.centers(cells)
        c = centers.mean(axis=0)
        rep = int(cells[np.argmin(np.linalg.norm(centers - c, axis=1))])
        out.append(Cluster(0, np.sort(cells), c, rep))
    out.sort(key=lambda cl: (-len(cl.cells), tuple(np.round(cl.center, 6))))
    for i, cl in enumerate(out):
        cl.id = i
    return out


def sphere_offsets(radius_m: float, resolution: float) -> np.ndarray:
    """Voxel offsets (k, 3) whose centres lie within ``radius_m`` of the central voxel's."""
    r = int(np.floor(radius_m / resolution))
    g = np.arange(-r, r + 1)
    off = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return off[np.linalg.norm(off * resolution, axis=1) <= radius_m + 1e-9]


def information_gain(spec: GridSpec, state: np.ndarray, cells: np.ndarray, sensor_position: np.ndarray,
                     radius_m: float) -> np.ndarray:
    """The paper's I_f = (N0/N) / |P_f - P0| for each frontier cell (N: sphere voxels inside the
    grid, N0: the unknown ones among them)."""
    off = sphere_offsets(radius_m, spec.resolution)
    ijk = spec.unflat(cells)
    n = ijk[:, None, :] + off[None, :, :]
    inside = np.all((n >= 0) & (n < spec.shape), axis=2)
    flat = np.ravel_multi_index(tuple(np.where(inside[..., None], n, 0).transpose(2, 0, 1)), spec.shape)
    unknown = (state[flat] == UNKNOWN) & inside
    ratio = unknown.sum(axis=1) / np.maximum(inside.sum(axis=1), 1)
    dist = np.linalg.norm(spec.centers(cells) - np.asarray(sensor_position), axis=1)
    return ratio / np.maximum(dist, spec.resolution)
