"""Screw candidates: Hough circles on the colour image (OpenCV's gradient Hough transform).

The radius range follows the paper's finding for the D415 (Sec. II-B): the smallest radius is the
image height / 150 and the largest 15 times that. The range is searched in a few geometric bands
(one transform each): over the whole range at once, the accumulator of a 4 px head drowns beside
the larger radii (on the sim's frames of leg B: 15 of 16 screws proposed in one band, 16 of 16 in
four, with fewer candidates). Candidates are many on purpose; the CNN decides.
"""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel, Field


class HoughConfig(BaseModel):
    min_radius_of_height: float = Field(1 / 150, gt=0, description="smallest radius as a share of the image height")
    max_radius_factor: float = Field(15.0, ge=1, description="largest radius = this x the smallest")
    canny_high: float = Field(60.0, gt=0, description="the gradient Hough's edge threshold")
    votes: float = Field(7.0, gt=0, description="accumulator threshold: lower = more candidates (9 proposed a "
                         "true screw in 64-68 % of the frames that saw it; 7 found one to two more screws a run, "
                         "none false, on four recorded whole missions)")
    min_distance_px: float = Field(6.0, gt=0)
    blur_px: int = Field(3, ge=1, description="Gaussian kernel before the transform (odd)")
    bands: int = Field(4, ge=1, le=8, description="the radius range is searched in this many geometric bands")


def radius_range(height_px: int, config: HoughConfig) -> tuple[int, int]:
    lo = max(1, int(round(height_px * config.min_radius_of_height)))
    return lo, int(round(lo * config.max_radius_factor))


def propose(rgb: np.ndarray, config: HoughConfig = HoughConfig()) -> np.ndarray:
    """(n, 3) float32 circles (x, y, r) in pixels, strongest first."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    k = config.blur_px | 1
    gray = cv2.GaussianBlur(gray, (k, k), 0)
    lo, hi = radius_range(rgb.shape[0], config)
    edges = np.unique(np.round(np.geomspace(lo, hi, config.bands + 1)).astype(int))
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        found = cv2.HoughCircles(gray, cv2.HOUGH_GRADIENT, dp=1, minDist=config.min_distance_px,
                                 param1=config.canny_high, param2=config.votes, minRadius=int(a), maxRadius=int(b))
        if found is not None:
            out.append(found[0])
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, 3), np.float32)
