"""Where a frame does not show the wall it is looking at: the other wall of an inside corner, the
floor (``creases``: the large pieces of surface facing away from the camera, from the normals of
the smoothed depth), and the long depth steps of a board's free edge or an occluding box's outline
(``steps``); each with a margin around it. From the depth alone."""
from __future__ import annotations

import cv2
import numpy as np


def camera_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(h, w, 3) unit normals in the camera frame, towards the camera, from the smoothed depth's
    gradient (the other wall of an inside corner, or the floor, faces elsewhere)."""
    z = cv2.GaussianBlur(depth.astype(np.float32), (7, 7), 0)
    dzdu = cv2.Sobel(z, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    dzdv = cv2.Sobel(z, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    zf = np.maximum(z, 1e-3)
    n = np.stack([dzdu * K[0, 0] / zf, dzdv * K[1, 1] / zf, -np.ones_like(z)], axis=2)
    return n / np.linalg.norm(n, axis=2, keepdims=True)


def creases(depth: np.ndarray, K: np.ndarray, max_angle_deg: float = 45.0, margin_mm: float = 15.0,
            min_mm: float = 30.0) -> np.ndarray:
    """Pixels on or within ``margin_mm`` of surface facing more than ``max_angle_deg`` away from the
    camera: an inside corner's other wall, the floor. Their edges and their smoothed depth there are
    not the wall's."""
    valid = depth > 0
    away = valid & (-camera_normals(depth, K)[..., 2] < np.cos(np.radians(max_angle_deg)))
    if not away.any():
        return away
    z = float(np.median(depth[valid])) if valid.any() else 0.4
    px_mm = 1000 * z / K[0, 0]
    # a surface, not a screw head's rim: pieces smaller than min_mm x min_mm are no crease
    n, labels, stats, _ = cv2.connectedComponentsWithStats(away.astype(np.uint8), connectivity=8)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] * px_mm ** 2 >= min_mm ** 2) + 1
    away = np.isin(labels, big)
    if not away.any():
        return away
    r = max(1, int(round(margin_mm / px_mm)))
    return cv2.dilate(away.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0


def steps(depth: np.ndarray, K: np.ndarray, step_mm: float = 6.0, min_mm: float = 30.0,
          margin_mm: float = 15.0, rim_px: int = 2) -> np.ndarray:
    """Depth that is no wall to measure relief on: every pixel differing from a neighbour by more
    than ``step_mm`` (flying pixels, mixed depths at an edge), the ``rim_px`` next to missing depth
    (where they live: seed 3's wall_b edge had three in a row, ~40 mm deep, that pulled the smooth
    surface of the millimetres beside them down by 2 mm, a 165 mm2 false 3-D defect), and within
    ``margin_mm`` of a step running ``min_mm`` or more, or on beyond the frame's edge (a board's free
    edge with the frame behind it, an occluding box's outline; seed 3: an 18 mm step across a close
    frame's corner gave a 51 mm2 false 3-D defect). A screw head's rim, a few mm high and 8.5 mm
    across, is no step."""
    valid = depth > 0
    if not valid.any():
        return valid
    z = depth.astype(np.float32)
    square = np.ones((3, 3), np.uint8)
    high = cv2.dilate(np.where(valid, z, 0.0).astype(np.float32), square)
    low = cv2.erode(np.where(valid, z, np.float32(1e6)).astype(np.float32), square)
    jump = valid & ((high - z > step_mm / 1000) | (z - low > step_mm / 1000))
    rim = valid & (cv2.erode(valid.astype(np.uint8), np.ones((2 * rim_px + 1,) * 2, np.uint8),
                             borderValue=1) == 0)
    out = jump | rim
    if not jump.any():
        return out
    px_mm = 1000 * float(np.median(depth[valid])) / K[0, 0]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(jump.astype(np.uint8), connectivity=8)
    extent = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]) * px_mm
    x0, y0 = stats[1:, cv2.CC_STAT_LEFT], stats[1:, cv2.CC_STAT_TOP]
    x1, y1 = x0 + stats[1:, cv2.CC_STAT_WIDTH], y0 + stats[1:, cv2.CC_STAT_HEIGHT]
    h, w = depth.shape
    cut = (x0 == 0) | (y0 == 0) | (x1 == w) | (y1 == h)  # the frame's edge cuts it: it goes on beyond
    long = np.isin(labels, np.flatnonzero((extent >= min_mm) | cut) + 1)
    if long.any():
        r = max(1, int(round(margin_mm / px_mm)))
        out |= cv2.dilate(long.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0
    return out


def facing(depth: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """Unit world normals (n, 3), towards the camera, at the flat ``pixel`` indices."""
    n = camera_normals(depth, K).reshape(-1, 3)[pixel]
    return n @ world_from_camera[:3, :3].T
