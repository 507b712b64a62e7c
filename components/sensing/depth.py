"""The D415's depth as the detectors use it: stereo, hole-filled, optionally corrected by the laser
range finders.

Stereo depth is dense, noisy and holed where the board has no texture (and in the D415's left
band); a real unit's may be biased by its depth-scale calibration. The finders' few readings are
exact to half a millimetre along their beams but reach the D415's image only through the believed
poses of both sensors (paper Sec. II-B, after Huber and Kanade 2011: lidar into stereo).
``fused_depth``: each finder's reading is projected into the image, the stereo there compared with
it, and the differences (``correction``: a plane in the image through three or more, their median
offset, or none) added to the stereo; holes are filled from the plane through the result (a wall
is locally flat). Which correction places pixels best is measured (``evaluate.depth``, README:
on the recorded runs the finders' chains err more than the stereo at the close scan's standoff).
Written here: no library does the finder-to-stereo correction.
"""
from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from schemas.robot import LaserRanges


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


Correction = Literal["plane", "offset", "none"]


def fused_depth(depth: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray,
                ranges: LaserRanges | None, max_depth_m: float = 0.5,
                correction: Correction = "plane") -> tuple[np.ndarray, int]:
    """(stereo depth corrected by the finders and hole-filled, readings used). ``correction``:
    "plane" through three or more readings' differences; "offset", their median difference even
    with three (far from the finders' spots, near the image's edge, a plane through three readings
    extrapolates their errors); "none", the stereo as measured (the readings are still counted)."""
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
    if correction == "none":
        coef = np.zeros(3)
    elif len(used) >= 3 and correction == "plane":
        A = np.array([[1.0, u, v] for u, v, _ in used])
        coef = np.linalg.lstsq(A, np.array([d for *_, d in used]), rcond=None)[0]
    elif used:
        coef = np.array([np.median([d for *_, d in used]), 0.0, 0.0])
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
