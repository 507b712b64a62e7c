"""Time-of-flight multipath: why a Kinect V2 sees inside corners rounded and too far away.

The camera measures the phase of all the light returning to a pixel. Besides the direct return
from the surface point p, light from the emitter reaches p by way of other surfaces q that it lit
first; that light travelled further, so the phase, and the depth, are biased long. Users report
inside corners "warped"/"rounded" by the Kinect V2 (libfreenect2 #319, iai_kinect2 #121); the
Azure Kinect, the same principle, shows a box face ~5 cm concave over a floor and invalidates
pixels near corners (Azure-Kinect-Sensor-SDK #1272, #707); no per-distance figure is published
for the V2, so the size follows from the physics below, with a gypsum albedo of 0.6.

One bounce, estimated on a coarse grid of pixels: from p, rays go out over the hemisphere around
its normal (cosine-weighted, so each carries the same share of the light p receives); a ray that
meets a surface q the emitter sees returns, relative to the direct light, the fraction
    m = albedo * (cos theta_q / d_q^2) / (cos theta_p / d_p^2)
(the emitter's irradiance at q over that at p, q's own albedo) and travels (d_q + |q - p| - d_p)
further. The measured distance is the phase of the sum of the returns' phasors at the modulation
frequency (80 MHz, the middle of the V2's three): a long detour turns its phasor away and counts
for less than a short one, so it is the near surfaces (the other side of a corner) that bias a
pixel. At grazing view the direct return (cos theta_p) is weak and the bias grows, as it should.
Where the indirect light is strong (more than ``REJECT_RATIO`` of the direct), the V2's three
modulation frequencies disagree on the phase and its unwrapping rejects the pixel (it reports no
depth: Sarbolandi et al. still saw up to 800 mm errors at grazing incidence where it did not).
Written here: no library simulates ToF multipath.
"""
from __future__ import annotations

import cv2
import numpy as np

MODULATION_HZ = 80e6
LIGHT_SPEED = 299_792_458.0
GRID_PX = 8  # one estimate per 8x8 pixels (4 cm at 2 m), interpolated: the bias is smooth
N_DIRECTIONS = 24
REJECT_RATIO = 0.3


def hemisphere_directions(n: int) -> np.ndarray:
    """Fixed cosine-weighted directions about +z (a Fibonacci spiral: even, deterministic)."""
    i = np.arange(n) + 0.5
    r = np.sqrt(i / n)
    phi = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - r * r)], axis=-1)


def multipath_bias(points: np.ndarray, normals: np.ndarray, depth: np.ndarray, valid: np.ndarray,
                   camera_origin: np.ndarray, camera_rotation: np.ndarray, K: np.ndarray,
                   caster) -> tuple[np.ndarray, np.ndarray]:
    """(h, w) extra distance (m) that multipath adds to each pixel's depth, and (h, w) the pixels
    it makes the camera reject."""
    h, w = depth.shape
    sub = (slice(GRID_PX // 2, None, GRID_PX), slice(GRID_PX // 2, None, GRID_PX))
    p, n, ok = points[sub], normals[sub], valid[sub]
    gh, gw = ok.shape
    idx = np.nonzero(ok.reshape(-1))[0]
    bias = np.zeros(gh * gw)
    if len(idx) == 0:
        return np.zeros((h, w), np.float32), np.zeros((h, w), bool)
    p, n = p.reshape(-1, 3)[idx], n.reshape(-1, 3)[idx]
    # a tangent frame per point, then the fixed hemisphere in it
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    local = hemisphere_directions(N_DIRECTIONS)
    dirs = local[None, :, 0:1] * t1[:, None] + local[None, :, 1:2] * t2[:, None] + local[None, :, 2:3] * n[:, None]
    origins = np.repeat((p + 2e-3 * n)[:, None], N_DIRECTIONS, axis=1)
    r = caster.cast(origins.reshape(-1, 3), dirs.reshape(-1, 3))
    t = r["t"].reshape(len(idx), N_DIRECTIONS).astype(np.float64)
    hit = np.isfinite(t)
    q = origins + dirs * np.where(hit, t, 0)[..., None]
    nq = r["normal"].reshape(len(idx), N_DIRECTIONS, 3).astype(np.float64)
    to_cam_q = camera_origin - q
    d_q = np.linalg.norm(to_cam_q, axis=-1)
    cos_q = np.abs(np.einsum("...i,...i->...", nq, to_cam_q / np.maximum(d_q, 1e-9)[..., None]))
    to_cam_p = camera_origin - p
    d_p = np.linalg.norm(to_cam_p, axis=-1)
    cos_p = np.clip(np.einsum("ij,ij->i", n, to_cam_p / d_p[:, None]), 0.05, 1.0)
    # q must be lit by the emitter: inside the camera's field of view (the emitter's cone)
    q_cam = (q - camera_origin) @ np.asarray(camera_rotation, float)
    z = q_cam[..., 2]
    uv = q_cam[..., :2] / np.maximum(z, 1e-9)[..., None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    lit = hit & (z > 0.05) & (uv[..., 0] >= -0.5) & (uv[..., 0] < w - 0.5) & (uv[..., 1] >= -0.5) & \
        (uv[..., 1] < h - 0.5)  # the image's extent: its pixel centres run 0..w-1
    albedo = caster.albedo_of_objects()[r["object"].reshape(len(idx), N_DIRECTIONS)]
    m = np.where(lit, albedo * (cos_q / d_q ** 2) / (cos_p / d_p ** 2)[:, None], 0.0) / N_DIRECTIONS
    excess = np.where(lit, d_q + t - d_p[:, None], 0.0)
    k = 2 * np.pi * MODULATION_HZ / LIGHT_SPEED
    phasor = 1.0 + (m * np.exp(1j * k * excess)).sum(axis=1)
    bias[idx] = np.angle(phasor) / k / 2  # the round trip's extra phase, as one-way distance
    ratio = np.zeros(gh * gw)
    ratio[idx] = m.sum(axis=1)
    full = cv2.resize(bias.reshape(gh, gw).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    reject = cv2.resize(ratio.reshape(gh, gw).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) > REJECT_RATIO
    return np.where(valid, full, 0.0).astype(np.float32), reject & valid
