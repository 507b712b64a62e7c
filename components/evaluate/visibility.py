"""What a run could have found at all: the screws its D415 frames really saw.

A true screw head is *expected* when at least ``min_frames`` recorded D415 frames had it inside
the image (``margin`` of the frame's size kept clear of the border), in front of the camera
within the screw detector's range and on the side of the wall the camera faced, from the sim's
true capture poses (``sim/_truth/captures``) and the published calibration. A mission that
sweeps one wall is measured on that wall's screws, plus whichever of its neighbour's the frames
caught.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from components.evaluate.coverage import _frames
from runtime.recording import Recording
from schemas.inspection import InspectionReport


def capture_ids(run_dir: Path, sensor: str) -> list[str]:
    from schemas.robot import CaptureTruth

    out = []
    with Recording(run_dir) as rec:
        for m in rec.messages(topics=["sim/_truth/captures"]):
            t = CaptureTruth.codec().decode(m.data)
            if t.sensor == sensor:
                out.append(t.capture_id)
    return out


def visible_screws(run_dir: Path, truth: InspectionReport, max_range_m: float = 1.0, margin: float = 0.08,
                   min_frames: int = 1) -> set[str]:
    faces = {s.id: np.array(s.normal) for s in truth.surfaces}
    heads = np.array([s.position_m for s in truth.screws]).reshape(-1, 3)
    normals = np.array([faces.get(s.surface, np.zeros(3)) for s in truth.screws]).reshape(-1, 3)
    counts = np.zeros(len(heads), int)
    with Recording(run_dir) as rec:
        for _, depth, cal, T in _frames(rec, "d415", None):
            h, w = depth.shape[:2]
            valid = depth[depth > 0]
            if not len(valid) or float(np.median(valid)) > max_range_m:  # the detector skips such frames
                continue
            cam = (heads - T[:3, 3]) @ T[:3, :3]
            facing = normals @ T[:3, 2] < 0
            front = (cam[:, 2] > 0.05) & (cam[:, 2] < max_range_m) & facing
            if not front.any():
                continue
            px, _ = cv2.projectPoints(cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.matrix(),
                                      np.array(cal.D or [0, 0, 0, 0, 0], float))
            px = px.reshape(-1, 2)
            inside = (px[:, 0] > margin * w) & (px[:, 0] < (1 - margin) * w) & (px[:, 1] > margin * h) & \
                     (px[:, 1] < (1 - margin) * h)
            counts[np.flatnonzero(front)[inside]] += 1
    return {s.id for s, n in zip(truth.screws, counts) if n >= min_frames}
