"""Where a registered anomaly is in a frame of the highlight: its registered cells laid onto that
frame's own anomaly pixels (the laser module off), so that the cross is servoed onto the anomaly
itself, as it is onto a screw's head.

The frame's anomaly pixels are the detector's own segmentation (``anomalies.edges.detect`` within
its depth range, an inside corner's other wall set aside), lifted onto the anomaly's surface grid
through the frame's believed pose (``frame_cells``). The registered cells (the registrar's moved
mask) are tried at every whole-cell shift within ``reach_mm`` (``mark``): the shift under which the
fewest cells disagree with the frame's (over what the frame judged), refined to a fraction of a
cell by a parabola through its neighbours, carries the registered cells' centroid into the frame's
believed pose. The centroid, not the defect map's place: that one has the frames' ICP move on top
of the calibration's (seed 7's crack_01: 3.2 mm along the track), and the cells are where the
calibration alone put them (the same frame as the frame's cells, but for its pose's error). The
cross is then seen through the same pose (the module switched on, the arm not moved): the pose's
error moves both alike and drops out of their difference. Where the frame cannot place the anomaly
there is no mark: too little agreement (IoU under ``min_iou``), or a shift the agreement does not
pin (moving ``flat_cells`` either way along s or t makes fewer than ``min_cells`` more cells
disagree: a view inside a large stain sees no outline). Written here: a small 2-D search of binary
overlap (cf. ``anomalies.merge.aligned``); no library registers masks so.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from components.anomalies.creases import creases
from components.anomalies.edges import EdgeConfig, detect
from components.anomalies.grid import Surface, lift_pixels, shifted
from components.sensing.depth import fused_depth


@dataclass
class Mark:
    point: np.ndarray  # the registered cells' centroid moved into the frame's believed pose (world, m)
    shift_mm: tuple[float, float]  # the move along s and along t
    iou: float  # the registered cells' agreement with the frame's there


def frame_cells(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray,
                surface: Surface, edges: EdgeConfig, assign_m: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """(judged, flagged), each (height, width) bool on ``surface``: the cells the frame's wall pixels
    fell in, and those most of whose pixels it segmented as an anomaly (closed 3 x 3, as the
    detector's vote: a cell its pixels skipped is no hole)."""
    fused, _ = fused_depth(depth, K, D, world_from_camera, None, edges.max_depth_m, "none")
    regions = detect(rgb, fused, K, edges, exclude=creases(fused, K))
    shape = (surface.height, surface.width)
    if not regions.valid.any():
        return np.zeros(shape, bool), np.zeros(shape, bool)
    points, pixel = lift_pixels(fused, K, D, world_from_camera, regions.valid)
    idx, cell = surface.cells(points, assign_m)
    size = surface.width * surface.height
    pixels = np.bincount(cell, minlength=size)
    flagged = np.bincount(cell[regions.mask.ravel()[pixel[idx]]], minlength=size)
    hit = (flagged * 2 > pixels).reshape(shape).astype(np.uint8)
    return (pixels > 0).reshape(shape), cv2.morphologyEx(hit, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0


def _refined(disagree: dict[tuple[int, int], int], best: tuple[int, int], axis: int) -> float:
    """The minimum's offset along ``axis`` (0: rows, 1: cols) to a fraction of a cell: a parabola
    through the best shift and its two neighbours (0 where a neighbour was not tried)."""
    step = (1, 0) if axis == 0 else (0, 1)
    lo = disagree.get((best[0] - step[0], best[1] - step[1]))
    hi = disagree.get((best[0] + step[0], best[1] + step[1]))
    if lo is None or hi is None:
        return 0.0
    curve = lo - 2 * disagree[best] + hi
    return float(np.clip(0.5 * (lo - hi) / curve, -0.5, 0.5)) if curve > 0 else 0.0


def mark(registered: np.ndarray, judged: np.ndarray, flagged: np.ndarray, surface: Surface,
         reach_mm: float = 8.0, min_iou: float = 0.3, flat_cells: int = 2, min_cells: int = 20) -> Mark | None:
    """The registered anomaly (its cells ``registered`` on ``surface``) as the frame whose cells
    these are saw it, or None (see the module's docstring)."""
    if not registered.any():
        return None
    reach = max(1, int(round(reach_mm / (surface.px_m * 1000))))
    rows, cols = np.nonzero(registered)
    h, w = registered.shape
    r0, r1 = max(int(rows.min()) - 2 * reach, 0), min(int(rows.max()) + 2 * reach + 1, h)
    c0, c1 = max(int(cols.min()) - 2 * reach, 0), min(int(cols.max()) + 2 * reach + 1, w)
    R, J = registered[r0:r1, c0:c1], judged[r0:r1, c0:c1]
    near = cv2.dilate(R.astype(np.uint8), np.ones((2 * reach + 1,) * 2, np.uint8)) > 0
    F = flagged[r0:r1, c0:c1] & near  # another anomaly beside it is not it
    if not F.any():
        return None
    disagree = {}
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            disagree[(dr, dc)] = int(((shifted(R, dr, dc) & J) ^ F).sum())
    best = min(sorted(disagree, key=lambda rc: rc[0] ** 2 + rc[1] ** 2), key=disagree.get)  # ties: the smallest
    S = shifted(R, *best) & J
    iou = float((S & F).sum() / max(int((S | F).sum()), 1))
    if iou < min_iou:
        return None
    for step in ((flat_cells, 0), (0, flat_cells)):
        aside = [disagree.get((best[0] + k * step[0], best[1] + k * step[1])) for k in (-1, 1)]
        if any(a is not None and a - disagree[best] < min_cells for a in aside):
            return None
    dr, dc = best[0] + _refined(disagree, best, 0), best[1] + _refined(disagree, best, 1)
    point = surface.world(np.array([rows.mean() + dr]), np.array([cols.mean() + dc]))[0]
    return Mark(point, (1e3 * dc * surface.px_m, -1e3 * dr * surface.px_m), iou)  # rows run down the surface
