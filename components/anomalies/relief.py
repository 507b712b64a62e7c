"""3-D evidence: the fused depth of a frame (stereo + laser range finders) and its sharp changes.

Stereo depth is dense but biased and holed where the board has no texture; the finders' few
readings are exact to half a millimetre but sparse (paper Sec. II-B, after Huber and Kanade 2011:
lidar into stereo). ``fused_depth``: each finder's reading is projected into the D415 image
through the believed poses, the stereo depth there is compared with it, and the difference (a
plane in the image with three or more readings, an offset with fewer) is added to the stereo
depth; holes in it are filled from the plane through the corrected depth (a wall is locally flat).
``depth_residual``: per frame, where the fused depth departs from its own smooth surface (a
hole-aware Gaussian, ``smooth_mm`` wide: bulges and warps pass, a screw head or a gouge does not);
``relief_map``: those residuals lifted onto a surface's (s, t) grid and averaged over the views,
beyond ``relief_mm``: volumetric defects, and the 3-D source of the anomaly fusion.
Written here: no library does the finder-to-stereo correction.
"""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.robot import LaserRanges


class ReliefConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    relief_mm: float = Field(2.0, gt=0, description="off the smooth surface by more: a sharp depth change "
                             "(the merged height map's noise is ~1.3 mm at its 99.9th percentile at 0.38 m)")
    smooth_mm: float = Field(25.0, gt=0, description="the smooth surface's Gaussian sigma, on the wall")
    denoise_px: int = Field(3, ge=1, description="Gaussian kernel (cells) on the height map before the test")
    min_area_mm2: float = Field(8.0, ge=0, description="smaller departures are noise")
    corner_margin_mm: float = Field(35.0, ge=0, description="no 3-D evidence this near an inside corner (stereo "
                                    "rounds it off over its matching window)")


def finder_pixels(ranges: LaserRanges, world_from_camera: np.ndarray, K: np.ndarray, D: np.ndarray):
    """(pixels (n, 2), camera z (n,)) of the finders' measured points, as the camera sees them."""
    pts = []
    for o, d, r in zip(ranges.origins_m, ranges.directions, ranges.distances_m):
        if r > 0:
            pts.append(np.array(o) + r * np.array(d))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0)
    R, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
    cam = (np.array(pts) - t) @ R
    front = cam[:, 2] > 0.05
    cam = cam[front]
    if not len(cam):
        return np.zeros((0, 2)), np.zeros(0)
    px, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    return px.reshape(-1, 2), cam[:, 2]


def fused_depth(depth: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray,
                ranges: LaserRanges | None, max_depth_m: float = 0.5) -> tuple[np.ndarray, int]:
    """(stereo depth corrected by the finders and hole-filled, readings used)."""
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0) & (depth <= max_depth_m)
    out = np.where(valid, depth, 0.0).astype(np.float64)
    used = []
    if ranges is not None:
        px, z = finder_pixels(ranges, world_from_camera, K, D)
        for (u, v), zl in zip(px, z):
            if not (2 <= u < w - 2 and 2 <= v < h - 2):
                continue
            win = out[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3]
            win = win[win > 0]
            if len(win) >= 5:
                used.append((u, v, zl - float(np.median(win))))
    if len(used) >= 3:
        A = np.array([[1.0, u, v] for u, v, _ in used])
        coef = np.linalg.lstsq(A, np.array([d for *_, d in used]), rcond=None)[0]
    elif used:
        coef = np.array([np.mean([d for *_, d in used]), 0.0, 0.0])
    else:
        coef = np.zeros(3)
    vv, uu = np.mgrid[0:h, 0:w]
    out = np.where(valid, out + coef[0] + coef[1] * uu + coef[2] * vv, 0.0)
    holes = ~valid
    if holes.any() and valid.sum() > 100:
        sub = np.flatnonzero(valid.ravel())[::17]
        A = np.column_stack([np.ones(len(sub)), uu.ravel()[sub], vv.ravel()[sub]])
        plane = np.linalg.lstsq(A, out.ravel()[sub], rcond=None)[0]
        fill = plane[0] + plane[1] * uu + plane[2] * vv
        # stereo's holes (no depth), not the background it measured beyond the wall
        failed = holes & ~(np.isfinite(depth) & (depth > max_depth_m))
        out = np.where(failed & (fill > 0) & (fill <= max_depth_m), fill, out)
    return out, len(used)


def depth_residual(fused: np.ndarray, K: np.ndarray, cfg: ReliefConfig) -> np.ndarray:
    """Per pixel, mm: how far the fused depth stands out of (+) or sinks into (-) its own smooth
    surface: a local plane fitted at every pixel to the valid depth around it with Gaussian weights
    ``smooth_mm`` wide on the wall (first-order normalised convolution: a zero-order, plain
    hole-aware blur would be biased by the wall's slope where its neighbourhood is one-sided, at
    an edge or an excluded corner). Relative to each frame's own surface, so the frames' small pose
    errors (a millimetre or two between views) do not show as steps where they overlap."""
    valid = fused > 0
    out = np.zeros(fused.shape)
    if valid.sum() < 100:
        return out
    z0 = float(np.median(fused[valid]))
    sigma = cfg.smooth_mm / (1000 * z0 / K[0, 0])
    h, w = fused.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (x - w / 2) / sigma, (y - h / 2) / sigma  # conditioned
    f = valid.astype(np.float64)
    z = np.where(valid, fused - z0, 0.0)
    g = lambda a: cv2.GaussianBlur(a, (0, 0), sigma)  # noqa: E731
    s1, sx, sy, sxx, sxy, syy = g(f), g(x * f), g(y * f), g(x * x * f), g(x * y * f), g(y * y * f)
    sz, sxz, syz = g(z), g(x * z), g(y * z)
    A = np.stack([np.stack([s1, sx, sy], -1), np.stack([sx, sxx, sxy], -1), np.stack([sy, sxy, syy], -1)], -2)
    b = np.stack([sz, sxz, syz], -1)
    A += np.eye(3) * 1e-9
    coef = np.linalg.solve(A[valid], b[valid][..., None])[..., 0]
    smooth = coef[:, 0] + coef[:, 1] * x[valid] + coef[:, 2] * y[valid]
    out[valid] = 1000 * (smooth - z[valid])
    return out


def relief_map(residual_sum: np.ndarray, count: np.ndarray, px_mm: float, cfg: ReliefConfig) -> tuple[np.ndarray, np.ndarray]:
    """(bool mask of sharp changes, residual mm: + standing out) of a surface: the frames' depth
    residuals (``depth_residual``) lifted onto its (s, t) grid and averaged per cell (the views'
    noise averages out), lightly denoised, beyond ``relief_mm``, in pieces of ``min_area_mm2``."""
    seen = count > 0
    mean = np.where(seen, residual_sum / np.maximum(count, 1), 0.0)
    if seen.sum() < 100:
        return np.zeros(mean.shape, bool), np.zeros(mean.shape)
    f = seen.astype(np.float64)
    k = cfg.denoise_px if cfg.denoise_px % 2 else cfg.denoise_px + 1
    residual = cv2.GaussianBlur(mean * f, (k, k), 0) / np.maximum(cv2.GaussianBlur(f, (k, k), 0), 1e-6)
    residual[~seen] = 0.0
    # not the border of what was seen (small gaps inside it, e.g. a screw head's steep rim, are no border)
    closed = cv2.morphologyEx(seen.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8))
    inner = cv2.erode(closed, np.ones((2 * k + 1, 2 * k + 1), np.uint8)) > 0
    mask = (np.abs(residual) > cfg.relief_mm) & inner
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] * px_mm ** 2 < cfg.min_area_mm2) + 1
    mask[np.isin(labels, small)] = False
    return mask, residual
