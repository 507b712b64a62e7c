"""The sensor kit's models: what each sensor returns for a rendered view, errors included.

- Kinect V2 (exploration): time-of-flight depth. Noise after Fankhauser et al., "Kinect v2 for
  mobile robot navigation: evaluation and modeling" (ICAR 2015), fitted over 0.7-3.1 m and 0-75 deg:
  sigma_z [mm] = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 theta^2 / (pi/2 - theta)^2 (z in m, theta the
  incidence angle), independent per pixel (shot noise). Multipath bias near inside corners and at
  grazing view (``multipath``). Mixed ("flying") pixels at depth edges, between foreground and
  background (PMD's ToF FAQ; Sarbolandi, Lefloch & Kolb, CVIU 2015, found 10.9 % of edge pixels
  invalid): half of the edge pixels fly, a fifth are dropped. Returns at grazing incidence
  (< ~9 deg to the surface) are dropped.
- RealSense D415 (inspection): active stereo. RMS depth error = z^2 * subpixel / (f * baseline)
  (Grunnet-Jepsen, Sweetser, Woodfill, "Tuning depth cameras for best performance", Intel 2018),
  baseline 55 mm (D400 datasheet), subpixel 0.08 (Intel's advice, librealsense #3904), more where
  texture is poor. The noise is spatially correlated: stereo matching aggregates its cost over a
  window (7x7 box in the RealSense R200, Keselman et al., CVPR-W 2017; the D4 ASIC's window is not
  published), so the disparity error is the window average of per-pixel matching noise (85 %) plus
  a per-pixel part. Matching fails on textureless, far or washed-out areas; depth edges fatten
  (the window straddles the edge: Veksler, CVPR 2003) into flying pixels two pixels wide.
- Laser range finders: one beam each, +-0.5 mm (3 sigma), 0.05-2 m.
- Laser cross-line module: the first surface its beam meets (truth: which object).
Every random draw comes from the generator the caller passes (the sim node's seeded rng).
"""
from __future__ import annotations

import cv2
import numpy as np

from components.sim.cameras import CameraUnit
from components.sim.color import Light
from components.sim.multipath import multipath_bias
from components.sim.render import Hits, Raycaster

D415_BASELINE_M = 0.055
D415_SUBPIXEL = 0.08  # disparity noise, pixels RMS
D415_WINDOW_PX = 7  # matching-cost aggregation window
D415_CORRELATED = 0.85  # share of the noise variance that is window-correlated
D415_CONTRAST_NEEDED = 4.0  # local grey-level std below which matching starts to fail
D415_PROJECTOR_CONTRAST_AT_1M = 12.0  # the dot pattern's contrast, fading as 1/z^2
KINECT_MIN_INCIDENCE = 0.15  # cos of the angle to the normal below which returns are lost
LRF_SIGMA_M = 0.5e-3 / 3
LRF_RANGE_M = (0.05, 2.0)


def kinect_sigma_m(z: np.ndarray, theta: np.ndarray | float = 0.0) -> np.ndarray:
    """Fankhauser et al. 2015: axial noise of the Kinect V2 at depth z (m), incidence theta (rad)."""
    z, theta = np.asarray(z, float), np.minimum(np.asarray(theta, float), np.radians(85))
    mm = 1.5 - 0.5 * z + 0.3 * z ** 2 + 0.1 * z ** 1.5 * theta ** 2 / (np.pi / 2 - theta) ** 2
    return mm / 1000.0


def d415_sigma_m(z: np.ndarray, fx: float) -> np.ndarray:
    """Intel's RMS depth error of a D415 for focal length ``fx`` (px) at depth z (m)."""
    return np.asarray(z) ** 2 * D415_SUBPIXEL / (fx * D415_BASELINE_M)


def flying_pixels(z: np.ndarray, valid: np.ndarray, rng: np.random.Generator, width_px: int, p_fly: float,
                  p_drop: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels within ``width_px`` of a depth step take a depth between its two sides (or none)."""
    k = np.ones((2 * width_px + 1, 2 * width_px + 1), np.uint8)
    zmax = cv2.dilate(np.where(valid, z, 0.0).astype(np.float32), k)
    zmin = cv2.erode(np.where(valid, z, 1e6).astype(np.float32), k)
    edge = valid & (zmax - zmin > np.maximum(0.03, 0.03 * z))
    rows, cols = np.nonzero(edge)  # draws only for the (few) edge pixels
    u, alpha = rng.random(len(rows)), rng.random(len(rows))
    out, valid = z.copy(), valid.copy()
    fly = u < p_fly
    out[rows[fly], cols[fly]] = zmin[rows[fly], cols[fly]] + alpha[fly] * (zmax - zmin)[rows[fly], cols[fly]]
    drop = (u >= p_fly) & (u < p_fly + p_drop)
    valid[rows[drop], cols[drop]] = False
    return out, valid


def correlated_noise(shape: tuple[int, int], window_px: int, correlated: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance noise: the ``window_px`` box average of white noise (triangular
    autocorrelation reaching zero at the window size) mixed with a white part."""
    white = rng.standard_normal(shape, dtype=np.float32)
    box = cv2.blur(rng.standard_normal(shape, dtype=np.float32), (window_px, window_px),
                   borderType=cv2.BORDER_REFLECT) * window_px
    return np.sqrt(correlated) * box + np.sqrt(1 - correlated) * white


def kinect_depth(hits: Hits, unit: CameraUnit, caster: Raycaster, origin: np.ndarray, rotation: np.ndarray,
                 rng: np.random.Generator, multipath: bool = True) -> np.ndarray:
    """``multipath`` False: noise and flying pixels only (benchmarks isolating other effects)."""
    m = unit.model
    z = hits.depth.astype(np.float64)
    valid = np.isfinite(z) & (z >= m.min_m) & (z <= m.max_m) & (hits.incidence > KINECT_MIN_INCIDENCE)
    z = np.where(valid, z, 0.0)
    bias = 0.0
    if multipath:
        bias, rejected = multipath_bias(hits.points, hits.normals, z, valid, origin, rotation, unit.true_K, caster)
        valid &= ~rejected
    theta = np.arccos(np.clip(hits.incidence, 0, 1))
    noisy = z + bias + rng.normal(0.0, 1.0, z.shape) * kinect_sigma_m(z, theta)
    noisy, valid = flying_pixels(noisy, valid, rng, 1, 0.5, 0.2)
    return np.where(valid, noisy, 0.0).astype(np.float32)


def local_contrast(gray: np.ndarray, window: int = 7) -> np.ndarray:
    g = gray.astype(np.float32)
    mean = cv2.blur(g, (window, window))
    sq = cv2.blur(g * g, (window, window))
    return np.sqrt(np.maximum(sq - mean * mean, 0))


def d415_contrast(radiance: np.ndarray, z: np.ndarray, valid: np.ndarray, light: Light) -> np.ndarray:
    """What the matcher has to work with: the scene's texture plus the projector's dots, which
    fade with distance and drown in ambient light."""
    gray = cv2.cvtColor(np.clip(radiance * 255, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    projector = D415_PROJECTOR_CONTRAST_AT_1M / np.maximum(z, 0.1) ** 2 / (1 + 4 * light.ambient)
    return local_contrast(gray) + np.where(valid, projector, 0)


def d415_depth(hits: Hits, radiance: np.ndarray, unit: CameraUnit, light: Light, rng: np.random.Generator) -> np.ndarray:
    """Stereo depth: correlated noise growing with z^2, failures on poor texture, fat edges."""
    m = unit.model
    fx = unit.true_K[0, 0]
    z = hits.depth.astype(np.float64)
    valid = np.isfinite(z) & (z >= m.min_m) & (z <= m.max_m)
    z = np.where(valid, z, 0.0)
    contrast = d415_contrast(radiance, z, valid, light)
    p_match = np.clip(contrast / D415_CONTRAST_NEEDED, 0, 1) * np.clip(hits.incidence / 0.3, 0, 1)
    valid &= rng.random(z.shape) < p_match
    sigma = d415_sigma_m(z, fx) * np.sqrt(1 + (D415_CONTRAST_NEEDED / np.maximum(contrast, 0.5)) ** 2)
    noisy = z + correlated_noise(z.shape, D415_WINDOW_PX, D415_CORRELATED, rng) * sigma
    noisy, valid = flying_pixels(noisy, valid, rng, 2, 0.6, 0.2)
    return np.where(valid, noisy, 0.0).astype(np.float32)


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
