"""What a run could have found at all: the screws its D415 frames really saw.

A true screw head is *expected* when at least ``min_frames`` recorded D415 frames had it inside
the image (``margin`` of the frame's size kept clear of the border), in front of the camera
within the screw detector's range, on the side of the wall the camera faced, in its line of
sight (a ray cast in the run's scene from the true camera meets nothing before the head) and
large enough for the detector's Hough transform to propose it (its radius in the image, shrunk
by the view's obliquity, at least the smallest radius the detector searches: the paper's image
height / 150). Seed 3's and seed 7's screw_00, at the foot of a wall behind a box 10-30 cm in
front of it, was "expected" without the last two: from where it was in sight it was 2 px across
at 0.8-1.3 m and 46-69 deg. From the sim's true capture poses (``sim/_truth/captures``) and the published
calibration. A mission that sweeps one wall is measured on that wall's screws, plus whichever of
its neighbour's the frames caught. A head inside some frame but in none both in sight and large
enough is reported by the table on a row of its own (``screw_sightlines``). Only the frames the
detector had looked at when its judged detections were published count (``detector_frames``).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from components.evaluate.coverage import _frames
from runtime.recording import Recording
from schemas.inspection import InspectionReport


def in_image(cam: np.ndarray, K: np.ndarray, D: np.ndarray, w: int, h: int, margin: float) -> np.ndarray:
    """(n,) camera-frame points (in front) that the lens puts inside the image, ``margin`` of its
    size clear of the border, and that lie in its field of view at all (pinhole, 10 % to spare):
    far outside it the distortion polynomial folds points back into the image (seed 7's
    screw_00, 67 deg off the axis, came out at pixel 579 of 640)."""
    z = np.maximum(cam[:, 2:], 1e-9)
    ideal = cam[:, :2] / z * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    in_fov = (ideal[:, 0] > -0.1 * w) & (ideal[:, 0] < 1.1 * w) & (ideal[:, 1] > -0.1 * h) & (ideal[:, 1] < 1.1 * h)
    px, _ = cv2.projectPoints(cam.reshape(-1, 1, 3).astype(np.float64), np.zeros(3), np.zeros(3), K, D)
    px = px.reshape(-1, 2)
    return in_fov & (px[:, 0] > margin * w) & (px[:, 0] < (1 - margin) * w) & (px[:, 1] > margin * h) & \
        (px[:, 1] < (1 - margin) * h)


def _image_radius(heads: np.ndarray, normals: np.ndarray, radius_m: float, T: np.ndarray, cal) -> np.ndarray:
    """(n,) each head's radius in the image: its rim (a circle on its wall) projected, the radius of
    the circle of the same area (an oblique view sees an ellipse; far off the axis, a stretched one)."""
    phi = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    out = np.zeros(len(heads))
    for i, (p, n) in enumerate(zip(heads, normals)):
        a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        rim = p + radius_m * (np.outer(np.cos(phi), a) + np.outer(np.sin(phi), np.cross(n, a)))
        cam = (rim - T[:3, 3]) @ T[:3, :3]
        px, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.matrix(),
                                  np.array(cal.D or [0, 0, 0, 0, 0], float))
        out[i] = np.sqrt(abs(cv2.contourArea(px.reshape(-1, 2).astype(np.float32))) / np.pi)
    return out


def capture_ids(run_dir: Path, sensor: str) -> list[str]:
    from schemas.robot import CaptureTruth

    out = []
    with Recording(run_dir) as rec:
        for m in rec.messages(topics=["sim/_truth/captures"]):
            t = CaptureTruth.codec().decode(m.data)
            if t.sensor == sensor:
                out.append(t.capture_id)
    return out


def detector_frames(run_dir: Path, until_ns: int | None = None, topic: str = "screws/frame") -> set[str]:
    """The captures the screw detector looked at (its ``frame`` topic), up to ``until_ns``: the
    highlight's frames, after the checked detections were final, do not count for them."""
    from schemas.inspection import ScrewFrame

    with Recording(run_dir) as rec:
        if topic not in rec.topics:
            return set()
        frames = [ScrewFrame.codec().decode(m.data) for m in rec.messages(topics=[topic])]
    return {f.capture_id for f in frames if until_ns is None or f.header.stamp_ns <= until_ns}


def screw_sightlines(run_dir: Path, truth: InspectionReport, captures: set[str] | None = None, max_range_m: float = 1.0,
                     margin: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """Per true screw: (frames that had it in view, in sight and large enough, frames that had it
    in view), over the D415 frames ``captures`` (None: all)."""
    from components.evaluate.run_scene import run_scene
    from components.screws.hough import HoughConfig, radius_range
    from components.sim.render import Raycaster

    faces = {s.id: np.array(s.normal) for s in truth.surfaces}
    heads = np.array([s.position_m for s in truth.screws]).reshape(-1, 3)
    normals = np.array([faces.get(s.surface, np.zeros(3)) for s in truth.screws]).reshape(-1, 3)
    counts, in_view = np.zeros(len(heads), int), np.zeros(len(heads), int)
    scene = run_scene(run_dir) if len(heads) else None
    caster = Raycaster(scene.meshes) if scene is not None else None
    head_r = scene.spec.screws.head_diameter_mm / 2000 if scene is not None else 0.0
    with Recording(run_dir) as rec:
        for _, depth, cal, T in _frames(rec, "d415", captures):
            h, w = depth.shape[:2]
            valid = depth[depth > 0]
            if not len(valid) or float(np.median(valid)) > max_range_m:  # the detector skips such frames
                continue
            cam = (heads - T[:3, 3]) @ T[:3, :3]
            facing = normals @ T[:3, 2] < 0
            front = (cam[:, 2] > 0.05) & (cam[:, 2] < max_range_m) & facing
            k = np.flatnonzero(front & in_image(cam, cal.matrix(), np.array(cal.D or [0, 0, 0, 0, 0], float), w, h, margin))
            in_view[k] += 1
            if len(k):
                to = heads[k] - T[:3, 3]
                dist = np.linalg.norm(to, axis=1)
                first = caster.cast(np.repeat(T[None, :3, 3], len(k), 0), to / dist[:, None])["t"]
                in_sight = first >= dist - 0.006  # the head itself, or the board right at it
                radius_px = _image_radius(heads[k], normals[k], head_r, T, cal)
                counts[k[in_sight & (radius_px >= radius_range(h, HoughConfig())[0])]] += 1
    return counts, in_view
