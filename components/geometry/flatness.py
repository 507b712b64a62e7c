"""A surface's flatness from its measured points: a deviation map on the plane, its not-flat area
and its largest displacement.

Points are binned on the plane (``cell_m``, a few millimetres: the dense cloud's spacing or a
little more) and each cell keeps the *median* deviation of its points, so a single noisy pixel or
a flying pixel at an edge cannot make a cell not flat, and the D415's correlated noise (a few
tenths of a millimetre at the standoff) averages out within a cell. The not-flat fraction is the
share of the measured cells beyond the threshold (cells are equal areas of the plane, as the truth
weights by area); the max displacement is the largest |median| among cells with at least
``min_points`` points, then the ``robust_top``-th largest, so one bad cell does not make it.

A board is one continuous sheet: next to it, within the patch's margin and centimetres off its
plane, the dense cloud also has the frame's edge, a stud, the next board's end. ``main_sheet``
keeps the largest set of cells connected through neighbours whose deviations differ by less than
``step_m`` (a bulge changes by well under a millimetre from one 5 mm cell to the next; an edge by
centimetres) and drops the rest (scipy's connected components on the cell graph).

``smooth_cells``: the kept cells' deviations are then averaged over a window of that many cells a
side (measured cells only). A wall's bulges change over decimetres, the D415's noise and the
millimetre offsets between overlapping frames over a few centimetres; left in, that noise lifts
the max by the noise's extreme (tests/test_geometry.py) and, where frames disagree by a millimetre
or two on a bulge's flank, pushes cells across the threshold. Measured on the whole mission
(seed 7, the mapper's cloud offline): wall_b not flat +1.95 pp off the truth unsmoothed, +0.90
over 35 mm; max +1.25 / +0.79 mm (wall_a +1.02 / +0.33 mm).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scipy.ndimage import uniform_filter
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from components.geometry.plane import Plane


@dataclass
class FlatnessMap:
    plane: Plane
    axis_u: np.ndarray
    axis_v: np.ndarray
    origin_uv: np.ndarray  # (2,) the corner of cell (0, 0), metres along (u, v)
    cell_m: float
    deviation_m: np.ndarray  # (rows, cols) median signed deviation per cell, NaN where nothing was measured
    counts: np.ndarray  # (rows, cols) points per cell

    @property
    def measured(self) -> np.ndarray:
        return np.isfinite(self.deviation_m)

    @property
    def area_m2(self) -> float:
        return float(self.measured.sum() * self.cell_m ** 2)

    def not_flat_fraction(self, threshold_m: float) -> float:
        m = self.measured
        return float((np.abs(self.deviation_m[m]) > threshold_m).mean()) if m.any() else 0.0

    def max_deviation_m(self, min_points: int = 3, robust_top: int = 2) -> float:
        ok = self.measured & (self.counts >= min_points)
        if not ok.any():
            return 0.0
        d = np.sort(np.abs(self.deviation_m[ok]))[::-1]
        return float(d[min(robust_top, len(d)) - 1])

    def on_sheet(self, points: np.ndarray) -> np.ndarray:
        """Which points fall in a cell the map kept (measured, on the main sheet)."""
        d = np.asarray(points, float) - self.plane.centroid
        ij = np.floor((np.stack([d @ self.axis_u, d @ self.axis_v], -1) - self.origin_uv) / self.cell_m).astype(np.int64)
        rows, cols = self.deviation_m.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < cols) & (ij[:, 1] >= 0) & (ij[:, 1] < rows)
        out = np.zeros(len(d), bool)
        out[inside] = self.measured[ij[inside, 1], ij[inside, 0]]
        return out

    def cell_points(self) -> np.ndarray:
        """The measured surface, one point per measured cell (its centre moved by its median
        deviation along the normal): equal areas, whatever the density of the raw points."""
        return self.cell_centres() + self.deviation_m[self.measured][:, None] * self.plane.normal

    def cell_centres(self) -> np.ndarray:
        """World positions (on the plane) of the measured cells, (n, 3), row-major order."""
        r, c = np.nonzero(self.measured)
        uv = self.origin_uv + (np.stack([c, r], -1) + 0.5) * self.cell_m
        return self.plane.centroid + uv[:, :1] * self.axis_u + uv[:, 1:] * self.axis_v


def main_sheet(deviation_m: np.ndarray, step_m: float) -> np.ndarray:
    """Mask of the largest group of measured cells joined by 4-neighbours within ``step_m``."""
    rows, cols = deviation_m.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    measured = np.isfinite(deviation_m)
    a_list, b_list = [], []
    for a, b, da, db in ((idx[:, :-1], idx[:, 1:], deviation_m[:, :-1], deviation_m[:, 1:]),
                         (idx[:-1], idx[1:], deviation_m[:-1], deviation_m[1:])):
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(da) & np.isfinite(db) & (np.abs(da - db) < step_m)
        a_list.append(a[ok])
        b_list.append(b[ok])
    a, b = np.concatenate(a_list), np.concatenate(b_list)
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(rows * cols, rows * cols))
    _, label = connected_components(graph, directed=False)
    label = label.reshape(rows, cols)
    if not measured.any():
        return measured
    sizes = np.bincount(label[measured])
    return measured & (label == np.argmax(sizes))


def in_plane_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u horizontal (unless the plane is), v completing a right-handed (u, v, normal)."""
    n = np.asarray(normal, float)
    up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(up, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def smoothed(deviation_m: np.ndarray, cells: int) -> np.ndarray:
    """The mean of the measured cells in a ``cells`` x ``cells`` window around each measured cell."""
    if cells <= 1:
        return deviation_m
    ok = np.isfinite(deviation_m)
    total = uniform_filter(np.where(ok, deviation_m, 0.0), cells, mode="constant")
    share = uniform_filter(ok.astype(np.float64), cells, mode="constant")
    return np.where(ok, total / np.maximum(share, 1e-12), np.nan)


def flatness_map(points: np.ndarray, plane: Plane, cell_m: float = 0.005, step_m: float | None = 0.003,
                 smooth_cells: int = 1) -> FlatnessMap:
    p = np.asarray(points, float)
    u_axis, v_axis = in_plane_axes(plane.normal)
    d = p - plane.centroid
    uv = np.stack([d @ u_axis, d @ v_axis], -1)
    dev = d @ plane.normal
    lo = np.floor(uv.min(0) / cell_m) * cell_m
    ij = np.floor((uv - lo) / cell_m).astype(np.int64)
    cols, rows = ij.max(0) + 1
    flat = ij[:, 1] * cols + ij[:, 0]
    order = np.lexsort((dev, flat))  # by cell, then by deviation: medians by index
    flat_sorted, dev_sorted = flat[order], dev[order]
    cells, start, counts = np.unique(flat_sorted, return_index=True, return_counts=True)
    lower = dev_sorted[start + (counts - 1) // 2]
    upper = dev_sorted[start + counts // 2]
    grid = np.full(rows * cols, np.nan)
    grid[cells] = 0.5 * (lower + upper)
    n = np.zeros(rows * cols, np.int64)
    n[cells] = counts
    grid, n = grid.reshape(rows, cols), n.reshape(rows, cols)
    if step_m is not None:  # the board's sheet only
        off = ~main_sheet(grid, step_m)
        grid[off], n[off] = np.nan, 0
    return FlatnessMap(plane, u_axis, v_axis, lo, cell_m, smoothed(grid, smooth_cells), n)
