"""Regions of interest around candidate circles, as the CNN sees them.

Each crop is a square of fixed *metric* size (``CROP_HALF_M`` each side of the centre) in front
of the surface, its size in pixels from the D415 depth at the candidate and the focal length, so
that the network sees how big a mark is (a screw head is 8.5 mm, a nail head smaller). Where the
depth has no return near the candidate, the image's median depth stands in. Resampled to
``CROP_PX`` pixels (sub-pixel, borders replicated) and divided by the crop's median colour (the
board around the mark), so that the exposure and the light's colour do not decide, but a mark's
darkness against the board does.
"""
from __future__ import annotations

import cv2
import numpy as np

CROP_PX = 32
CROP_HALF_M = 0.012


def half_size_px(depth: np.ndarray, centers: np.ndarray, fx: float, half_m: float = CROP_HALF_M,
                 window_px: int = 3) -> np.ndarray:
    """(n,) crop half-size in pixels from the median valid depth within ``window_px`` of each centre."""
    valid = np.isfinite(depth) & (depth > 0)
    fallback = float(np.median(depth[valid])) if valid.any() else 0.5
    h, w = depth.shape
    out = np.empty(len(centers))
    for i, (u, v) in enumerate(np.asarray(centers)[:, :2]):
        r0, r1 = max(0, int(v) - window_px), min(h, int(v) + window_px + 1)
        c0, c1 = max(0, int(u) - window_px), min(w, int(u) + window_px + 1)
        z = depth[r0:r1, c0:c1][valid[r0:r1, c0:c1]]
        out[i] = half_m * fx / (float(np.median(z)) if len(z) else fallback)
    return out


def crops(rgb: np.ndarray, centers: np.ndarray, half_px: np.ndarray, size: int = CROP_PX) -> np.ndarray:
    """(n, 3, size, size) float32 crops centred at ``centers`` (n, >=2 px) of ``half_px`` (n,)."""
    out = np.zeros((len(centers), 3, size, size), np.float32)
    img = rgb.astype(np.float32)
    for i, ((x, y), half) in enumerate(zip(np.asarray(centers)[:, :2], half_px)):
        s = size / (2 * max(float(half), 1.0))  # output pixels per input pixel
        A = np.array([[s, 0, size / 2 - s * x], [0, s, size / 2 - s * y]], np.float32)
        patch = cv2.warpAffine(img, A, (size, size), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
        board = np.median(patch.reshape(-1, 3), axis=0)
        out[i] = (4.0 * (patch / (board + 1.0) - 1.0)).transpose(2, 0, 1)
    return out
