"""The anomaly detector's masks moved where the registration says they are.

Each accepted anomaly's cells are shifted, as one piece, by the calibration's correction at its
centroid along its surface, blended over the frames its mask was made of (``calibration.AlongSurface``,
the anomaly's ``views``), to the sub-cell: the cell mask is resampled
bilinearly and as many cells kept as it had, those the shifted mask covers most (a cut at one half
would erase a crack one cell wide running diagonally: shifted by (0.4, 0.4) no cell is half covered). Its centroid
moves with it; area, kind and evidence stay the detector's. Anomalies rejected by the detector stay
where they were (they are in no report)."""
from __future__ import annotations

import cv2
import numpy as np

from schemas.inspection import AnomalyDetections, mask_png


def moved_masks(dets: AnomalyDetections, shift) -> AnomalyDetections:
    """``shift(point, normal, views) -> world displacement`` along the surface (``views``: the
    (capture id, weight) of the frames the anomaly was blended from)."""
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
        d = shift(np.array(a.centroid_m), g.normal, [(v.capture_id, v.weight) for v in a.views])
        cols, rows = float(d @ np.array(g.axis_s)) * 1e3 / g.mm_per_px, -float(d @ np.array(g.axis_t)) * 1e3 / g.mm_per_px
        mine = (labels[k] == a.label).astype(np.float32)
        warp = np.array([[1.0, 0.0, cols], [0.0, 1.0, rows]], np.float32)
        cover = cv2.warpAffine(mine, warp, (mine.shape[1], mine.shape[0]), flags=cv2.INTER_LINEAR).ravel()
        keep = np.argsort(-cover, kind="stable")[: int(mine.sum())]
        moved = np.zeros(cover.shape, bool)
        moved[keep[cover[keep] > 0]] = True
        moved = moved.reshape(mine.shape)
        out[k][moved & (out[k] == 0)] = a.label
        anomalies.append(a.model_copy(update={"centroid_m": tuple(float(v) for v in np.array(a.centroid_m) + d)}))
    return dets.model_copy(update={"masks_png": [mask_png(m) for m in out], "anomalies": anomalies, "registered": True})
