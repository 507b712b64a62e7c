"""An orthophoto of each inspected surface, from the recorded D415 colour frames.

The surface's raster (its ``SurfaceGrid``: origin, s along, t up, the truth masks' layout with row 0
at the top edge) is sampled every ``px_mm``; every cell's point on the plane is projected into
each colour frame through its calibration and believed pose, and takes its colour from the frame
that sees it nearest the image's centre (least lens falloff and perspective). Cells no frame saw
stay grey. OpenCV projects; the rest is numpy.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from runtime.bundles import recorded_captures
from runtime.recording import Recording
from schemas.inspection import SurfaceGrid


def cell_points(grid: SurfaceGrid, px_mm: float) -> tuple[np.ndarray, tuple[int, int]]:
    """World points (h*w, 3) of the raster resampled at ``px_mm``, row 0 at the top edge."""
    scale = grid.mm_per_px / px_mm
    w, h = max(1, int(grid.width_px * scale)), max(1, int(grid.height_px * scale))
    height_m = grid.height_px * grid.mm_per_px / 1000
    s = (np.arange(w) + 0.5) * px_mm / 1000
    t = height_m - (np.arange(h) + 0.5) * px_mm / 1000
    S, T = np.meshgrid(s, t)
    pts = np.asarray(grid.origin_m) + S[..., None] * np.asarray(grid.axis_s) + T[..., None] * np.asarray(grid.axis_t)
    return pts.reshape(-1, 3), (h, w)


def orthophotos(run_dir: Path, grids: list[SurfaceGrid], px_mm: float = 4.0,
                sensor: str = "d415") -> dict[str, tuple[np.ndarray, float]]:
    """Surface name -> ((h, w, 3) uint8 RGB, share of its cells some frame saw)."""
    cells = {g.surface: cell_points(g, px_mm) for g in grids}
    best = {name: np.full(len(p), np.inf) for name, (p, _) in cells.items()}
    colour = {name: np.full((len(p), 3), 128, np.uint8) for name, (p, _) in cells.items()}
    normals = {g.surface: np.asarray(g.normal) for g in grids}
    with Recording(run_dir) as rec:
        for cap in recorded_captures(rec, frozenset({sensor})):
            f = cap.get(sensor)
            if f is None or f.color is None or f.calibration is None:
                continue
            rgb, K, D = f.color_array(), f.K(), f.distortion()
            h, w = rgb.shape[:2]
            R, t = f.pose[:3, :3], f.pose[:3, 3]
            for name, (pts, _) in cells.items():
                if R[:, 2] @ normals[name] > -0.3:  # not looking at this surface's face
                    continue
                cam = (pts - t) @ R
                front = np.flatnonzero((cam[:, 2] > 0.1) & (cam[:, 2] < 2.0))
                if not len(front):
                    continue
                px, _ = cv2.projectPoints(cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
                px = px.reshape(-1, 2)
                inside = (px[:, 0] >= 0) & (px[:, 0] < w - 1) & (px[:, 1] >= 0) & (px[:, 1] < h - 1)
                idx, px = front[inside], px[inside]
                off = np.hypot(px[:, 0] / w - 0.5, px[:, 1] / h - 0.5)
                better = off < best[name][idx]
                idx, px, off = idx[better], px[better], off[better]
                best[name][idx] = off
                colour[name][idx] = rgb[px[:, 1].astype(int), px[:, 0].astype(int)]
    return {name: (colour[name].reshape(*shape, 3), float(np.isfinite(best[name]).mean()))
            for name, (_, shape) in cells.items()}
