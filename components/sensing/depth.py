"""The D415's depth as the detectors use it: stereo, hole-filled, optionally corrected by the laser
range finders.

Stereo depth is dense, noisy and holed where the board has no texture (and in the D415's left
band); a real unit's may be biased by its depth-scale calibration. The finders' few readings are
exact to half a millimetre along their beams but reach the D415's image only through the believed
poses of both sensors (paper Sec. II-B, after Huber and Kanade 2011: lidar into stereo).
``fused_depth``: each finder's reading is projected into the image, the stereo there compared with
it, and the differences (``correction``: a plane in the image through three or more, their median
offset, or none) added to the stereo; holes are filled from the plane through the result around
them (a wall is locally flat: ``local_plane_fill``). Which correction places pixels best is measured (``evaluate.depth``, README:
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
    if np.any(coef):
        vv, uu = np.mgrid[0:h, 0:w]
        out = np.where(valid, out + coef[0] + coef[1] * uu + coef[2] * vv, 0.0)
    holes = ~valid
    if holes.any() and valid.sum() > 100:
        # stereo's holes (no depth), not the background it measured beyond the wall
        failed = holes & ~(np.isfinite(depth) & (depth > max_depth_m))
        fill = local_plane_fill(out, valid, failed)
        out = np.where(failed & (fill > 0) & (fill <= max_depth_m), fill, out)
    return out, len(used)


FILL_RADII_PX = (16, 32, 64, 128, 256)
FILL_BLOCK_PX = 4


def local_plane_fill(depth: np.ndarray, valid: np.ndarray, wanted: np.ndarray,
                     radii: tuple[int, ...] = FILL_RADII_PX, min_share: float = 0.1,
                     block: int = FILL_BLOCK_PX) -> np.ndarray:
    """Depth at the ``wanted`` pixels from the plane through the ``valid`` ones around each: the
    smallest window (radius in ``radii``) a tenth of which is valid, the plane fitted in inverse
    depth (1/z is linear in the pixel for a plane seen by a pinhole, z is not: a linear z
    extrapolated across the D415's 67 px left band of an oblique wall errs by millimetres) by
    least squares over the window's sums. The sums are exact, taken per ``block`` x ``block``
    cell and box-filtered over cells (a window is centred on the wanted pixel's cell): the whole
    image for the price of a few small blurs. Local, not one plane through the whole image: a
    frame holding two surfaces (a wall and, beyond its end, another face) put seed 7's screw
    lifted in a hole 7 cm off its wall. 0 where no window has enough (or only collinear) valid
    pixels. Written here: the plane fill is not in OpenCV (its inpainting interpolates the
    image, not a surface)."""
    h, w = depth.shape
    out = np.zeros((h, w))
    if not wanted.any():
        return out
    H, W = -(-h // block) * block, -(-w // block) * block

    def cells(a: np.ndarray) -> np.ndarray:  # per-cell sums (the image padded with zeros)
        if (H, W) != (h, w):
            a = cv2.copyMakeBorder(a, 0, H - h, 0, W - w, cv2.BORDER_CONSTANT, value=0)
        return cv2.resize(a, (W // block, H // block), interpolation=cv2.INTER_AREA) * block * block

    u = np.arange(w, dtype=np.float64)[None, :] / 100.0  # scaled: the normal equations stay well conditioned
    v = np.arange(h, dtype=np.float64)[:, None] / 100.0
    m = valid.astype(np.float64)
    inv = np.divide(1.0, depth, out=np.zeros((h, w)), where=valid)
    mu, mv = m * u, m * v
    moments = [cells(t) for t in (m, mu, mv, mu * u, mu * v, mv * v, inv, inv * u, inv * v)]
    todo = cells(wanted.astype(np.float64)) > 0
    coef = np.zeros(todo.shape + (3,))
    for r in radii:
        if not todo.any():
            break
        k = 2 * max(1, round(r / block)) + 1
        sums = [cv2.boxFilter(t, cv2.CV_64F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT) for t in moments]
        pick = todo & (sums[0] >= max(3.0, min_share * (k * block) ** 2))
        if not pick.any():
            continue
        S = [x[pick] for x in sums]
        A = np.stack([np.stack([S[0], S[1], S[2]], -1), np.stack([S[1], S[3], S[4]], -1),
                      np.stack([S[2], S[4], S[5]], -1)], -2)
        b = np.stack([S[6], S[7], S[8]], -1)
        ok = np.abs(np.linalg.det(A)) > 1e-9 * np.maximum(S[0], 1.0) ** 3  # not all on one line
        found = np.zeros((len(b), 3))
        found[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        rows, cols = np.nonzero(pick)
        coef[rows[ok], cols[ok]] = found[ok]
        todo[rows[ok], cols[ok]] = False
    rows, cols = np.nonzero(wanted)
    c = coef[rows // block, cols // block]
    at = c[:, 0] + c[:, 1] * u[0, cols] + c[:, 2] * v[rows, 0]
    out[rows, cols] = np.divide(1.0, at, out=np.zeros(len(at)), where=at > 0)
    return out
