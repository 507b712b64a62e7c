"""The sensor kit's models: what each sensor returns for a rendered view, noise included.

- Kinect V2 (exploration): 512x424 time-of-flight depth, 70.6 x 60 degrees, 0.5-4.5 m; noise grows
  with distance, grazing returns are dropped.
- RealSense D415 (inspection): colour and depth registered to it, 69.4 x 42.5 degrees. Active
  stereo: depth noise sigma_z = z^2 * sigma_d / (f * B) (disparity noise sigma_d, baseline B); it
  fails where the image has too little texture for matching, and its projector's pattern, which
  supplies texture, fades with distance and with ambient light.
- Laser range finders: one beam each, +-0.5 mm (3 sigma), 0.05-2 m.
- Laser cross-line module: the first surface its beam meets.
Every random draw comes from the generator the caller passes (the sim node's seeded rng).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from components.sim.render import Hits, Light, Raycaster


@dataclass(frozen=True)
class CameraModel:
    name: str
    frame: str  # optical frame in the URDF
    width: int
    height: int
    hfov_deg: float
    vfov_deg: float
    min_m: float
    max_m: float
    color: bool

    def K(self) -> np.ndarray:
        fx = self.width / 2 / np.tan(np.radians(self.hfov_deg) / 2)
        fy = self.height / 2 / np.tan(np.radians(self.vfov_deg) / 2)
        return np.array([[fx, 0, self.width / 2], [0, fy, self.height / 2], [0, 0, 1.0]])

    def scaled(self, factor: float) -> "CameraModel":
        return CameraModel(self.name, self.frame, int(round(self.width * factor)), int(round(self.height * factor)),
                           self.hfov_deg, self.vfov_deg, self.min_m, self.max_m, self.color)


KINECT = CameraModel("kinect", "kinect_optical", 512, 424, 70.6, 60.0, 0.5, 4.5, color=False)
D415 = CameraModel("d415", "d415_optical", 1280, 720, 69.4, 42.5, 0.3, 10.0, color=True)

D415_BASELINE_M = 0.055
D415_SUBPIXEL = 0.08  # disparity noise, pixels (Intel's RMS-error model)
D415_CONTRAST_NEEDED = 4.0  # local grey-level std below which matching starts to fail
D415_PROJECTOR_CONTRAST_AT_HALF_M = 6.0
LRF_SIGMA_M = 0.5e-3 / 3
LRF_RANGE_M = (0.05, 2.0)


def kinect_sigma_m(z: np.ndarray) -> np.ndarray:
    return 0.0015 + 0.0012 * np.asarray(z) ** 2


def d415_sigma_m(z: np.ndarray, fx: float) -> np.ndarray:
    return np.asarray(z) ** 2 * D415_SUBPIXEL / (fx * D415_BASELINE_M)


def kinect_depth(hits: Hits, model: CameraModel, rng: np.random.Generator) -> np.ndarray:
    z = hits.depth.astype(np.float64)
    valid = np.isfinite(z) & (z >= model.min_m) & (z <= model.max_m) & (hits.incidence > 0.15)
    noisy = z + rng.normal(0.0, 1.0, z.shape) * kinect_sigma_m(np.where(valid, z, 0))
    return np.where(valid, noisy, 0.0).astype(np.float32)


def local_contrast(gray: np.ndarray, window: int = 7) -> np.ndarray:
    g = gray.astype(np.float32)
    mean = cv2.blur(g, (window, window))
    sq = cv2.blur(g * g, (window, window))
    return np.sqrt(np.maximum(sq - mean * mean, 0))


def d415_depth(hits: Hits, color: np.ndarray, model: CameraModel, light: Light, rng: np.random.Generator) -> np.ndarray:
    """Stereo depth: noise grows with z^2, matching fails on textureless, far or washed-out areas."""
    fx = model.K()[0, 0] * 1.0
    z = hits.depth.astype(np.float64)
    valid = np.isfinite(z) & (z >= model.min_m) & (z <= model.max_m)
    gray = cv2.cvtColor(np.clip(color * 255, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    projector = D415_PROJECTOR_CONTRAST_AT_HALF_M * (0.5 / np.maximum(z, 0.1)) ** 2 / (1 + 2 * light.ambient)
    contrast = local_contrast(gray) + np.where(valid, projector, 0)
    p_match = np.clip(contrast / D415_CONTRAST_NEEDED, 0, 1) * np.clip(hits.incidence / 0.3, 0, 1)
    valid &= rng.random(z.shape) < p_match
    sigma = d415_sigma_m(np.where(valid, z, 0), fx) * np.sqrt(1 + D415_CONTRAST_NEEDED / np.maximum(contrast, 0.5))
    noisy = z + rng.normal(0.0, 1.0, z.shape) * sigma
    return np.where(valid, noisy, 0.0).astype(np.float32)


def camera_image(color: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour as a camera delivers it: read noise, 8-bit."""
    noisy = color * 255 + rng.normal(0, 1.5, color.shape)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def laser_ranges(caster: Raycaster, origins: np.ndarray, directions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Distances along unit ``directions`` (k, 3); 0 where there is no return in range."""
    r = caster.cast(origins, directions)
    d = r["t"].astype(np.float64)
    ok = np.isfinite(d) & (d >= LRF_RANGE_M[0]) & (d <= LRF_RANGE_M[1])
    noise = np.clip(rng.normal(0, LRF_SIGMA_M, d.shape), -0.5e-3, 0.5e-3)
    return np.where(ok, d + noise, 0.0)


def laser_hit(caster: Raycaster, origin: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, float, str] | None:
    r = caster.cast(origin[None], direction[None])
    t = float(r["t"][0])
    if not np.isfinite(t):
        return None
    return origin + t * direction, t, caster.object_names[int(r["object"][0])]


def random_light(rng: np.random.Generator, room_origin, room_size) -> Light:
    """A work light somewhere under the ceiling, of varying strength, over varying ambient light."""
    ox, oy = room_origin
    sx, sy, sz = room_size
    pos = (float(rng.uniform(ox + 0.5, ox + sx - 0.5)), float(rng.uniform(oy + 0.3, oy + sy - 0.3)),
           float(rng.uniform(0.75 * sz, 0.95 * sz)))
    return Light(pos, float(rng.uniform(0.45, 1.15)), float(rng.uniform(0.12, 0.40)))
