"""Where the laser cross is: its two lines' crossing in a colour image, then on the wall.

``find_cross``: the pixels of thin lines bright in red (``laser_pixels``: the board, its stains
and screws have no such lines) are the cross's; OpenCV's standard Hough
transform proposes the strongest line and the strongest at least ``min_angle_deg`` from it, each
is refitted to the pixels within ``band_px`` of it (``cv2.fitLine``, Huber), and the two fits'
intersection is the cross, to a fraction of a pixel, if both lines' pixels reach it (else the
next strongest pair). ``nearest_head``: the screw head in the
same frame, the lines painted out first (``cv2.inpaint``), as the screw detector's Hough
circles propose them, nearest where the head is expected. ``on_wall``: a pixel's ray, through
the published intrinsics and the believed camera pose, meets the wall's plane. Written here: the
line-pair intersection and the ray-plane step are a few lines no library packages.
"""
from __future__ import annotations

import cv2
import numpy as np

from components.screws.hough import HoughConfig, propose


def laser_pixels(rgb: np.ndarray, min_excess: int = 60) -> np.ndarray:
    """(h, w) uint8: 1 on thin lines brighter in red than their surroundings by ``min_excess`` (a
    white top-hat of the red channel: a bright work light saturates the line to white, which a
    red-over-green test would miss, and a broad bright area is no line)."""
    red = np.ascontiguousarray(rgb[..., 0])
    tophat = cv2.morphologyEx(red, cv2.MORPH_TOPHAT, np.ones((7, 7), np.uint8))
    return (tophat >= min_excess).astype(np.uint8)


def find_cross(rgb: np.ndarray, min_excess: int = 60, min_pixels: int = 40, band_px: float = 2.5,
               min_angle_deg: float = 45.0, local_px: float = 40.0, reach_px: float = 8.0,
               candidates: int = 6, min_beyond: int = 3) -> np.ndarray | None:
    """(u, v) of the cross in ``rgb`` (h, w, 3 uint8), or None when its two lines are not both there.
    The lines are fitted within ``local_px`` of the Hough lines' crossing: at an inside corner a
    line bends onto the other wall, and its far part would pull the fit. Both fitted lines must
    have pixels within ``reach_px`` of their crossing: where one fan meets something else first
    (the cross off the board's free end, a line on an object below), two lines that do not meet
    in the image would otherwise give a crossing where there is no cross (seed 11: 67 mm off). The
    strongest lines are tried in pairs (``candidates`` of each direction) until one meets."""
    mask = laser_pixels(rgb, min_excess)
    if int(mask.sum()) < min_pixels:
        return None
    lines = cv2.HoughLines(mask, 1, np.pi / 180, threshold=max(min_pixels // 2, 10))
    if lines is None:
        return None
    lines = lines[:, 0, :]
    ys, xs = np.nonzero(mask)
    for first in lines[:candidates]:
        apart = np.abs(((lines[:, 1] - first[1]) + np.pi / 2) % np.pi - np.pi / 2) >= np.radians(min_angle_deg)
        for second in lines[np.flatnonzero(apart)[:candidates]]:
            found = _crossing(first, second, xs, ys, min_pixels, band_px, local_px, reach_px, min_beyond)
            if found is not None:
                return found
    return None


def _crossing(first, second, xs, ys, min_pixels, band_px, local_px, reach_px, min_beyond) -> np.ndarray | None:
    normals = np.array([[np.cos(t), np.sin(t)] for t in (first[1], second[1])])
    rough = np.linalg.solve(normals, np.array([first[0], second[0]]))
    local = np.hypot(xs - rough[0], ys - rough[1]) <= local_px
    off = [np.abs(xs * np.cos(t) + ys * np.sin(t) - r) for r, t in (first, second)]
    fits = []
    for k, (rho, theta) in enumerate((first, second)):
        # a line's own pixels: not those on the other line (seed 5, a cross by an inside corner: the
        # horizontal line's part on the other wall, ending 15 px short, reached the crossing only
        # through the vertical line's pixels in its band, and the servo aimed 10 mm high)
        near = local & (off[k] <= band_px) & (off[1 - k] > band_px + 1.5)
        if near.sum() < max(min_pixels // 4, 5):
            return None
        pts = np.column_stack([xs[near], ys[near]]).astype(np.float32)
        vx, vy, x0, y0 = cv2.fitLine(pts, cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        d = np.array([vx, vy], float)
        along = (pts - [x0, y0]) @ d
        # a line, along the Hough line: not the other line's few pixels inside this one's band
        if abs(d @ [np.cos(theta), np.sin(theta)]) > np.sin(np.radians(10)) or np.ptp(along) < 2 * reach_px:
            return None
        fits.append((pts, np.array([x0, y0], float), d))
    (pts1, p1, d1), (pts2, p2, d2) = fits
    cross = p1 + np.linalg.solve(np.column_stack([d1, -d2]), p2 - p1)[0] * d1
    if max(np.hypot(*(pts - cross).T).min() for pts in (pts1, pts2)) > reach_px:  # both lines reach it
        return None
    # and each goes on past the other: by an inside corner one line's part on the other wall ends at
    # the bend, a few px from the other line; produced, it meets it off the cross (seed 5's
    # screw_17: 4.6 mm)
    for (pts, _, _), (_, q, e) in ((fits[0], fits[1]), (fits[1], fits[0])):
        side = (pts - q) @ np.array([-e[1], e[0]])
        if min((side < 0).sum(), (side > 0).sum()) < min_beyond:
            return None
    return cross


def nearest_head(rgb: np.ndarray, expected_px: np.ndarray, within_px: float, radius_px: tuple[float, float],
                 hough: HoughConfig = HoughConfig()) -> np.ndarray | None:
    """(u, v) of the Hough circle of a plausible head radius (``radius_px``: (min, max)) nearest
    ``expected_px`` and within ``within_px`` of it, the laser's lines painted out; None if none."""
    lines = cv2.dilate(laser_pixels(rgb), np.ones((5, 5), np.uint8))
    clean = cv2.inpaint(np.ascontiguousarray(rgb), lines, 3, cv2.INPAINT_TELEA) if lines.any() else rgb
    circles = propose(clean, hough)
    if not len(circles):
        return None
    circles = circles[(circles[:, 2] >= radius_px[0]) & (circles[:, 2] <= radius_px[1])]
    if not len(circles):
        return None
    d = np.linalg.norm(circles[:, :2] - np.asarray(expected_px, float), axis=1)
    k = int(np.argmin(d))
    if d[k] > within_px:
        return None
    return dark_centroid(cv2.cvtColor(clean, cv2.COLOR_RGB2GRAY), circles[k, :2], float(circles[k, 2]))


def dark_centroid(gray: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """The head's centre to a fraction of a pixel: the centroid of how much darker than the board
    (the median of a ring around it, beyond three of its robust deviations) each pixel within 1.5
    radii is. The Hough centre is on the
    accumulator's 1 px grid and, for a 5 px head seen obliquely, 2-3 px off."""
    h, w = gray.shape
    r = max(radius, 2.0)
    x0, y0 = int(max(centre[0] - 2.5 * r, 0)), int(max(centre[1] - 2.5 * r, 0))
    x1, y1 = int(min(centre[0] + 2.5 * r + 1, w)), int(min(centre[1] + 2.5 * r + 1, h))
    ys, xs = np.mgrid[y0:y1, x0:x1]
    dist = np.hypot(xs - centre[0], ys - centre[1])
    patch = gray[y0:y1, x0:x1].astype(float)
    ring = (dist >= 1.8 * r) & (dist <= 2.5 * r)
    if ring.sum() < 8:
        return np.asarray(centre, float)
    # the board's level and spread, robustly: by an inside corner part of the ring is the other
    # wall, lit differently (seed 7's screw_17, 2 cm from the corner: a ring std of 32 grey levels
    # against the board's 1.5 left no pixel dark enough, the 2.5 px-off Hough centre was kept and
    # the beam, seen from 40 deg, landed 5.9 mm from the head)
    board = float(np.median(patch[ring]))
    spread = 1.4826 * float(np.median(np.abs(patch[ring] - board)))
    weight = np.clip(board - patch - 3.0 * spread, 0.0, None) * (dist <= 1.5 * r)
    if weight.sum() <= 0:
        return np.asarray(centre, float)
    # only the dark blob nearest the centre: a Hough circle too large for the head reaches other dark
    # things (seed 3: the image's dark bottom rows pulled a head by the border 10 px down, 7 mm)
    count, blobs = cv2.connectedComponents((weight > 0).astype(np.uint8), connectivity=8)
    if count > 2:
        dark = np.flatnonzero(blobs.ravel())
        nearest = dark[np.argmin(dist.ravel()[dark])]
        weight = weight * (blobs == blobs.ravel()[nearest])
    return np.array([(weight * xs).sum(), (weight * ys).sum()]) / weight.sum()


def project(point: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray | None:
    """The pixel a world point appears at (None: behind the camera)."""
    cam = world_from_camera[:3, :3].T @ (np.asarray(point, float) - world_from_camera[:3, 3])
    if cam[2] <= 0.01:
        return None
    px, _ = cv2.projectPoints(cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    return px.ravel()


def on_wall(pixel: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray, point: np.ndarray,
            normal: np.ndarray) -> np.ndarray | None:
    """Where the ray of ``pixel`` meets the plane through ``point`` with ``normal`` (None: parallel or behind)."""
    x, y = cv2.undistortPoints(np.asarray(pixel, np.float64).reshape(1, 1, 2), K, D).ravel()
    R, o = world_from_camera[:3, :3], world_from_camera[:3, 3]
    ray = R @ np.array([x, y, 1.0])
    denom = float(ray @ normal)
    if abs(denom) < 1e-6:
        return None
    s = float((np.asarray(point) - o) @ normal) / denom
    return o + s * ray if s > 0 else None
