"""3-D evidence: the fused depth of a frame (stereo + laser range finders) and its sharp changes.

The fused depth itself (stereo corrected by the laser finders) is ``components.sensing.depth``.
``depth_residual``: per frame, where the fused depth departs from its own smooth surface (a
hole-aware Gaussian, ``smooth_mm`` wide: bulges and warps pass, a screw head or a gouge does not);
``relief_map``: those residuals lifted onto a surface's (s, t) grid and averaged over the views,
beyond ``relief_mm``: volumetric defects, and the 3-D source of the anomaly fusion.
Written here: no library has it.
"""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage



class ReliefConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    relief_mm: float = Field(2.0, gt=0, description="off the smooth surface by more: a sharp depth change "
                             "(the merged height map's noise is ~1.3 mm at its 99.9th percentile at 0.38 m)")
    smooth_mm: float = Field(25.0, gt=0, description="the smooth surface's Gaussian sigma, on the wall")
    denoise_px: int = Field(3, ge=1, description="Gaussian kernel (cells) on the height map before the test")
    min_area_mm2: float = Field(25.0, ge=0, description="smaller departures are noise: the stereo's own blobs, "
                                "its matching window wide, reach 10-20 mm2 beyond 2 mm on seed 7's plain board "
                                "(three false 3-D defects at 8 mm2); a screw head 8.5 mm across is 57 mm2")
    corner_margin_mm: float = Field(35.0, ge=0, description="no 3-D evidence this near an inside corner (stereo "
                                    "rounds it off over its matching window) or a long depth step")
    min_views: int = Field(2, ge=1, description="a piece most of whose cells fewer frames measured is the stereo's "
                           "own (a frame's blob does not repeat in the next; seeds 3 and 7's false 3-D defects "
                           "were one frame's, the loose screw's two to five)")
    min_support: float = Field(0.6, gt=0, lt=1, description="a pixel is judged only where this share of its "
                               "smooth surface's Gaussian window has depth: nearer a frame's border, an excluded "
                               "corner or a hole the local plane is fitted from one side and extrapolates the "
                               "noise (0.6: ~6 mm off a straight border)")
    step_mm: float = Field(6.0, gt=0, description="a jump between neighbouring pixels beyond this, running 30 mm or "
                           "more, is a surface's edge, not a defect (a loose screw's head stands 2.5-5 mm proud)")


def depth_residual(fused: np.ndarray, K: np.ndarray, cfg: ReliefConfig) -> np.ndarray:
    """Per pixel, mm: how far the fused depth stands out of (+) or sinks into (-) its own smooth
    surface: a local plane fitted at every pixel to the valid depth around it with Gaussian weights
    ``smooth_mm`` wide on the wall (first-order normalised convolution: a zero-order, plain
    hole-aware blur would be biased by the wall's slope where its neighbourhood is one-sided, at
    an edge or an excluded corner). Fitted in inverse depth, which is linear in the pixel
    coordinates for a plane seen at any angle: depth itself curves across an oblique view (by
    2 (dz/du)^2 / z per pixel^2, ~1 mm over the window for seed 11's views turned towards the
    inside corner, and more from one side at a border). Relative to each frame's own surface, so
    the frames' small pose errors (a millimetre or two between views) do not show as steps where
    they overlap. NaN where not judged: no depth, or less than ``min_support`` of the window has
    depth (a one-sided fit, near the image's border or an excluded region)."""
    valid = fused > 0
    out = np.full(fused.shape, np.nan)
    if valid.sum() < 100:
        return out
    z0 = float(np.median(fused[valid]))
    sigma = cfg.smooth_mm / (1000 * z0 / K[0, 0])
    h, w = fused.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (x - w / 2) / sigma, (y - h / 2) / sigma  # conditioned
    f = valid.astype(np.float64)
    z = np.where(valid, 1.0 / np.where(valid, fused, 1.0) - 1.0 / z0, 0.0)  # inverse depth, 1/m
    # zeros beyond the image: its border is one-sided too (reflected data would hide it)
    g = lambda a: cv2.GaussianBlur(a, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)  # noqa: E731
    s1, sx, sy, sxx, sxy, syy = g(f), g(x * f), g(y * f), g(x * x * f), g(x * y * f), g(y * y * f)
    sz, sxz, syz = g(z), g(x * z), g(y * z)
    A = np.stack([np.stack([s1, sx, sy], -1), np.stack([sx, sxx, sxy], -1), np.stack([sy, sxy, syy], -1)], -2)
    b = np.stack([sz, sxz, syz], -1)
    A += np.eye(3) * 1e-9
    judged = valid & (s1 >= cfg.min_support)
    coef = np.linalg.solve(A[judged], b[judged][..., None])[..., 0]
    smooth = 1.0 / (1.0 / z0 + coef[:, 0] + coef[:, 1] * x[judged] + coef[:, 2] * y[judged])
    out[judged] = 1000 * (smooth - fused[judged])
    return out


def relief_map(residual_sum: np.ndarray, count: np.ndarray, px_mm: float, cfg: ReliefConfig) -> tuple[np.ndarray, np.ndarray]:
    """(bool mask of sharp changes, residual mm: + standing out) of a surface: the frames' depth
    residuals (``depth_residual``) lifted onto its (s, t) grid and averaged per cell (the views'
    noise averages out), lightly denoised, beyond ``relief_mm``, in pieces of ``min_area_mm2`` most
    of which ``min_views`` frames or more measured."""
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
    views = np.asarray(ndimage.median(count, labels, np.arange(1, n)), float).reshape(-1)  # per piece, one pass
    lone = np.flatnonzero(views < cfg.min_views) + 1
    mask[np.isin(labels, np.concatenate([small, lone]))] = False
    return mask, residual
