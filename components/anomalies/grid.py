"""The surfaces' (s, t) grids, and lifting a frame's pixels onto them.

A surface (a drawn wall, or a patch the segmenter found) is rastered on a grid of ``mm_per_px``
cells in its own plane, s along it and t up it, row 0 at the top: the layout of the ground truth's
anomaly masks (``schemas.inspection.AnomalyMask``), so the two compare cell by cell.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from schemas.inspection import SurfaceGrid
from schemas.planning import Patch


@dataclass
class Surface:
    """A surface's frame and its raster (see ``SurfaceGrid``)."""

    name: str
    origin: np.ndarray
    e_s: np.ndarray
    e_t: np.ndarray
    normal: np.ndarray
    px_m: float
    width: int
    height: int
    margin: int = 0  # cells of the raster beyond the surface's extent, on every side

    def inside(self, row: float, col: float) -> bool:
        """Within the surface's extent (not the margin the raster adds around it)."""
        m = self.margin
        return m <= row < self.height - m and m <= col < self.width - m

    @classmethod
    def of_patch(cls, name: str, patch: Patch, mm_per_px: float, margin_m: float) -> "Surface":
        """The patch's plane, s along its horizontal axis, t up; the raster covers its extent."""
        n, c = np.array(patch.normal), np.array(patch.centroid_m)
        u, v = np.array(patch.axis_u), np.array(patch.axis_v)
        (u0, u1), (v0, v1) = patch.extent_u_m, patch.extent_v_m
        if v[2] < 0:  # t up the wall
            v, (v0, v1) = -v, (-v1, -v0)
        if np.cross(u, v) @ n < 0:  # (s, t, normal) right-handed, as the truth's faces
            u, (u0, u1) = -u, (-u1, -u0)
        origin = c + (u0 - margin_m) * u + (v0 - margin_m) * v
        px = mm_per_px / 1000
        width = int(np.ceil((u1 - u0 + 2 * margin_m) / px))
        height = int(np.ceil((v1 - v0 + 2 * margin_m) / px))
        return cls(name, origin, u, v, n, px, max(width, 1), max(height, 1), int(round(margin_m / px)))

    @classmethod
    def of_grid(cls, grid: SurfaceGrid) -> "Surface":
        """A published grid's surface (its margin unknown: 0)."""
        return cls(grid.surface, np.array(grid.origin_m), np.array(grid.axis_s), np.array(grid.axis_t),
                   np.array(grid.normal), grid.mm_per_px / 1000, grid.width_px, grid.height_px)

    def grid(self) -> SurfaceGrid:
        f = lambda a: tuple(float(x) for x in a)  # noqa: E731
        return SurfaceGrid(surface=self.name, origin_m=f(self.origin), axis_s=f(self.e_s), axis_t=f(self.e_t),
                           normal=f(self.normal), mm_per_px=self.px_m * 1000, width_px=self.width,
                           height_px=self.height)

    def cells(self, points: np.ndarray, assign_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(index of the points on this surface, their flat cell index)."""
        rel = points - self.origin
        on = np.abs(rel @ self.normal) <= assign_m
        col = np.floor(rel @ self.e_s / self.px_m).astype(np.int64)
        row = self.height - 1 - np.floor(rel @ self.e_t / self.px_m).astype(np.int64)
        on &= (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        idx = np.flatnonzero(on)
        return idx, row[idx] * self.width + col[idx]

    def world(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return self.grid().world(rows, cols)


def lift_pixels(depth: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray,
                valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points of the ``valid`` pixels (and their flat pixel index), through the lens model."""
    v, u = np.nonzero(valid)
    rays = cv2.undistortPoints(np.stack([u, v], 1).astype(np.float64).reshape(-1, 1, 2), K, D).reshape(-1, 2)
    z = depth[v, u].astype(np.float64)
    cam = np.column_stack([rays * z[:, None], z])
    return cam @ world_from_camera[:3, :3].T + world_from_camera[:3, 3], v * depth.shape[1] + u


def shifted(mask: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """``mask`` moved by whole cells (what leaves the grid is lost)."""
    out = np.zeros_like(mask)
    h, w = mask.shape
    out[max(rows, 0):h + min(rows, 0), max(cols, 0):w + min(cols, 0)] = \
        mask[max(-rows, 0):h + min(-rows, 0), max(-cols, 0):w + min(-cols, 0)]
    return out
