"""A survey target's centre in one colour frame, and its believed world position.

Written here (the quadrant target's saddle point is what OpenCV's ``cornerSubPix`` refines, but
nothing finds and checks one near a predicted pixel): the target's stated centre is projected
through the frame's believed pose; where that lands in the image, ``cornerSubPix`` walks to the
quadrants' saddle point (sub-pixel; the believed pose is millimetres off, a few pixels); a ring
around it must then read four alternating sectors of clear contrast, else nothing was found (a
target hidden, stained or absent is not sighted). The pixel's ray is met with a plane fitted to the
frame's depth around it (the floor: a flat board, so the plane is far better than one pixel's
stereo depth), in the believed camera frame, then carried to the world.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class FinderConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    min_radius_px: float = Field(8.0, gt=2, description="targets smaller in the image are not looked for")
    min_contrast: float = Field(60.0, ge=0, description="grey levels between the bright and the dark quadrants")
    max_shape_error: float = Field(0.35, gt=0, le=1, description="ring's misfit to four sectors (share of its contrast)")
    max_walk_px: float = Field(0.5, gt=0, le=1, description="the saddle may lie this share of the radius off the prediction")
    plane_ring: tuple[float, float] = Field((1.4, 2.2), description="depth fitted between these radii (the floor "
                                            "around the tile: its own print has the stereo's texture noise)")


@dataclass
class Found:
    pixel: np.ndarray  # (u, v)
    camera_point: np.ndarray  # believed camera frame
    contrast: float


def project(point_world: np.ndarray, world_from_camera: np.ndarray, K: np.ndarray, D: np.ndarray) -> np.ndarray | None:
    """Pixel of a world point through the believed pose and the lens (None: behind the camera)."""
    T = np.linalg.inv(world_from_camera)
    p = T[:3, :3] @ point_world + T[:3, 3]
    if p[2] <= 0.05:
        return None
    px, _ = cv2.projectPoints(p.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    return px.reshape(2)


def _ring(gray: np.ndarray, centre: np.ndarray, radius: float, n: int = 64) -> np.ndarray:
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    xs = (centre[0] + radius * np.cos(phi)).astype(np.float32).reshape(1, -1)
    ys = (centre[1] + radius * np.sin(phi)).astype(np.float32).reshape(1, -1)
    return cv2.remap(gray, xs, ys, cv2.INTER_LINEAR).reshape(-1).astype(float), phi


def quadrant_contrast(gray: np.ndarray, centre: np.ndarray, radius_px: float) -> tuple[float, float]:
    """(contrast in grey levels, misfit) of a ring at ``radius_px`` about ``centre`` to the two-cycle
    pattern of four quadrants: a fit of ``a + b cos 2phi + c sin 2phi``; contrast = twice its
    amplitude, misfit = rms residual over the amplitude scaled to a square wave's own residual."""
    values, phi = _ring(gray, centre, radius_px)
    A = np.stack([np.ones_like(phi), np.cos(2 * phi), np.sin(2 * phi)], axis=1)
    coef, *_ = np.linalg.lstsq(A, values, rcond=None)
    amp = float(np.hypot(coef[1], coef[2]))
    if amp < 1e-6:
        return 0.0, 1.0
    resid = values - A @ coef
    square_wave_rms = amp * np.sqrt(np.pi ** 2 / 16 - 0.5)  # a perfect square wave's residual to its first harmonic
    misfit = max(0.0, float(np.sqrt(np.mean(resid ** 2))) - square_wave_rms) / (2 * amp)
    # a square wave of half-swing h has first-harmonic amplitude 4h/pi: the swing from the amplitude
    return float(2 * amp * np.pi / 4), misfit


def find(gray: np.ndarray, predicted: np.ndarray, radius_px: float, config: FinderConfig = FinderConfig()) -> tuple[np.ndarray, float] | None:
    """(saddle pixel, contrast) near ``predicted``, or None."""
    h, w = gray.shape
    if radius_px < config.min_radius_px:
        return None
    margin = 1.2 * radius_px
    if not (margin <= predicted[0] < w - margin and margin <= predicted[1] < h - margin):
        return None
    win = max(3, int(radius_px * 0.35))
    corner = np.array(predicted, np.float32).reshape(1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.005)
    blurred = cv2.GaussianBlur(gray, (0, 0), 1.0)
    for _ in range(2):
        corner = cv2.cornerSubPix(blurred, corner, (win, win), (-1, -1), criteria)
    pixel = corner.reshape(2).astype(float)
    if np.linalg.norm(pixel - predicted) > config.max_walk_px * radius_px:
        return None
    contrast, misfit = quadrant_contrast(gray.astype(np.float32), pixel, 0.6 * radius_px)
    if contrast < config.min_contrast or misfit > config.max_shape_error:
        return None
    return pixel, contrast


def camera_point(pixel: np.ndarray, depth: np.ndarray, K: np.ndarray, D: np.ndarray, radius_px: float,
                 ring: tuple[float, float]) -> np.ndarray | None:
    """The pixel's ray met with a plane fitted (least squares) to the depth in the ring around it."""
    h, w = depth.shape
    r1 = ring[1] * radius_px
    u0, u1 = int(max(0, pixel[0] - r1)), int(min(w, pixel[0] + r1 + 1))
    v0, v1 = int(max(0, pixel[1] - r1)), int(min(h, pixel[1] + r1 + 1))
    vv, uu = np.mgrid[v0:v1, u0:u1]
    d = np.hypot(uu - pixel[0], vv - pixel[1])
    z = depth[v0:v1, u0:u1]
    sel = (d >= ring[0] * radius_px) & (d <= r1) & np.isfinite(z) & (z > 0)
    if sel.sum() < 30:
        return None
    pix = np.stack([uu[sel], vv[sel]], -1).astype(np.float64).reshape(-1, 1, 2)
    rays = np.hstack([cv2.undistortPoints(pix, K, D).reshape(-1, 2), np.ones((sel.sum(), 1))])
    pts = rays * z[sel][:, None]
    c = pts.mean(axis=0)
    normal = np.linalg.svd(pts - c, full_matrices=False)[2][2]
    ray = np.append(cv2.undistortPoints(np.array(pixel, np.float64).reshape(1, 1, 2), K, D).reshape(2), 1.0)
    denom = float(ray @ normal)
    if abs(denom) < 1e-6:
        return None
    return ray * float(c @ normal) / denom
