"""The anomaly detector's masks moved where the registration says they are.

Each accepted anomaly's cells are moved by the calibration's correction along its surface
(``calibration.AlongSurface``) where they are: a long crack runs across frames whose poses the
calibration corrects differently (seed 3: 2.5 mm median, 3.1 mm at most), so the correction is
taken on a lattice over the anomaly's box (every ``lattice_cells`` or closer),
interpolated to every cell, and the mask resampled through it bilinearly, to the sub-cell; as many
cells are kept as it had, those the moved mask covers most (a cut at one half would erase a crack
one cell wide running diagonally: shifted by (0.4, 0.4) no cell is half covered). Its centroid moves
by the correction there; area, kind and evidence stay the detector's. Anomalies rejected by the
detector stay where they were (they are in no report)."""
from __future__ import annotations

import cv2
import numpy as np

from schemas.inspection import AnomalyDetections, SurfaceGrid, mask_png


def moved_masks(dets: AnomalyDetections, shift, lattice_cells: int = 32) -> AnomalyDetections:
    """``shift(point, normal) -> world displacement`` along the surface."""
    grids = {g.surface: k for k, g in enumerate(dets.grids)}
    labels = [dets.mask(k) for k in range(len(dets.grids))]
    out = [np.where(np.isin(m, [a.label for a in dets.accepted if a.surface == g.surface]), 0, m).astype(np.uint16)
           for m, g in zip(labels, dets.grids)]
    anomalies = []
    for a in dets.anomalies:
        if not a.accepted or a.surface not in grids:
            anomalies.append(a)
            continue
        k = grids[a.surface]
        g = dets.grids[k]
        mine = labels[k] == a.label
        moved = _moved(mine, g, shift, lattice_cells)
        out[k][moved & (out[k] == 0)] = a.label
        d = shift(np.array(a.centroid_m), g.normal)
        anomalies.append(a.model_copy(update={"centroid_m": tuple(float(v) for v in np.array(a.centroid_m) + d)}))
    return dets.model_copy(update={"masks_png": [mask_png(m) for m in out], "anomalies": anomalies, "registered": True})


def _moved(mine: np.ndarray, g: SurfaceGrid, shift, lattice: int) -> np.ndarray:
    """``mine`` moved by the correction field over its bounding box (cells: cols right, rows down)."""
    rows, cols = np.nonzero(mine)
    if not len(rows):
        return mine
    pad = 8  # the correction is a few mm: cells it can move into
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, mine.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, mine.shape[1])
    nr, nc = max(int(np.ceil((r1 - r0) / lattice)), 1) + 1, max(int(np.ceil((c1 - c0) / lattice)), 1) + 1
    lr, lc = np.linspace(r0, r1 - 1, nr), np.linspace(c0, c1 - 1, nc)
    R, C = np.meshgrid(lr, lc, indexing="ij")
    points = g.world(R.ravel(), C.ravel())
    s_axis, t_axis = np.array(g.axis_s), np.array(g.axis_t)
    d = np.array([shift(p, g.normal) for p in points])
    dcol = (d @ s_axis * 1e3 / g.mm_per_px).reshape(nr, nc).astype(np.float32)
    drow = (-(d @ t_axis) * 1e3 / g.mm_per_px).reshape(nr, nc).astype(np.float32)
    h, w = r1 - r0, c1 - c0
    size = (w, h)
    dcol, drow = (cv2.resize(f, size, interpolation=cv2.INTER_LINEAR) for f in (dcol, drow))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    box = mine[r0:r1, c0:c1].astype(np.float32)
    cover = cv2.remap(box, xx - dcol, yy - drow, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0).ravel()
    keep = np.argsort(-cover, kind="stable")[: int(box.sum())]
    moved_box = np.zeros(cover.shape, bool)
    moved_box[keep[cover[keep] > 0]] = True
    moved = np.zeros_like(mine)
    moved[r0:r1, c0:c1] = moved_box.reshape(h, w)
    return moved
