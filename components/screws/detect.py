"""One D415 frame to screw sightings: Hough candidates, metric crops, the CNN, lifted to the world.

A sighting keeps the CNN's probability even when it is low (above ``keep``, by default 0), so that merging
across views (``merge``) can weigh a mark seen as a screw in one frame against the frames that saw
it as something else.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from components.screws.crops import crops, half_size_px
from components.screws.hough import HoughConfig, propose
from components.screws.model import WEIGHTS_DIR, load
from components.screws.train import predict
from schemas.inspection import ScrewSighting


def lift(pixels: np.ndarray, depth: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray,
         window_px: int = 2) -> list[np.ndarray | None]:
    """World points of pixels (n, 2) from the median valid depth around each (None: no depth)."""
    if not len(pixels):
        return []
    rays = cv2.undistortPoints(np.asarray(pixels, np.float64).reshape(-1, 1, 2), K, D).reshape(-1, 2)
    h, w = depth.shape
    out: list[np.ndarray | None] = []
    for (u, v), (x, y) in zip(pixels, rays):
        r0, r1 = max(0, int(v) - window_px), min(h, int(v) + window_px + 1)
        c0, c1 = max(0, int(u) - window_px), min(w, int(u) + window_px + 1)
        z = depth[r0:r1, c0:c1]
        z = z[np.isfinite(z) & (z > 0)]
        if not len(z):
            out.append(None)
            continue
        p = np.array([x, y, 1.0]) * float(np.median(z))
        out.append(world_from_camera[:3, :3] @ p + world_from_camera[:3, 3])
    return out


class FrameDetector:
    def __init__(self, weights: Path = WEIGHTS_DIR / "screw_cnn.pt", hough: HoughConfig = HoughConfig(),
                 keep: float = 0.0, threads: int = 1):
        torch.set_num_threads(threads)
        self.model = load(weights)
        self.hough, self.keep = hough, keep

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        return predict(self.model, x)

    def detect(self, capture_id: str, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, D: np.ndarray,
               world_from_camera: np.ndarray) -> tuple[int, list[ScrewSighting]]:
        """(Hough candidates, sightings kept)."""
        circles = propose(rgb, self.hough)
        p = self.probabilities(crops(rgb, circles, half_size_px(depth, circles, K[0, 0])))
        keep = np.flatnonzero(p >= self.keep)
        points = lift(circles[keep, :2], depth, K, D, world_from_camera)
        return len(circles), [ScrewSighting(capture_id=capture_id, pixel=(float(circles[k, 0]), float(circles[k, 1])),
                                            radius_px=float(circles[k, 2]), probability=float(p[k]),
                                            position_m=None if pt is None else tuple(float(v) for v in pt),
                                            camera_m=tuple(float(v) for v in world_from_camera[:3, 3]))
                              for k, pt in zip(keep, points)]
