"""Where a frame does not show the wall it is looking at: the other wall of an inside corner, the
floor. From the depth alone: the surface normals of the smoothed depth, and the large pieces of
surface facing away from the camera, with a margin around them."""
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


def facing(depth: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """Unit world normals (n, 3), towards the camera, at the flat ``pixel`` indices."""
    n = camera_normals(depth, K).reshape(-1, 3)[pixel]
    return n @ world_from_camera[:3, :3].T
