"""Integrating a depth frame into the occupancy grid, from the sensor's believed pose.

Two halves, each vectorised over the whole frame:

- *hits*: every valid pixel is back-projected (through the published lens model: the depth image
  is first undistorted to a pinhole one) and the voxel it lands in is seen occupied;
- *misses*: every voxel in the camera's frustum, up to the farthest return, is projected into the
  image; when the pixel there has a return farther than the voxel (by more than half a voxel's
  diagonal), the ray went through it: seen free. Pixels without a return say nothing.

This is a projective update (cost per voxel in the frustum, as KinectFusion does for TSDFs), not
OctoMap's ray casting (cost per point per voxel crossed): measured against OctoMap's
``insertPointCloud`` on the same frames in ``bench/mapping.py``. Written here: no maintained library
does a dense occupancy (log-odds) update; Open3D's voxel grids are TSDF or colour.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from components.mapping.grid import GridSpec


@dataclass
class Camera:
    """A depth camera as its calibration describes it (what the robot knows)."""

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int
    _maps: tuple | None = field(default=None, repr=False)

    def undistort(self, depth: np.ndarray) -> np.ndarray:
        """The depth image as a pinhole camera with the same K would have seen it."""
        if not np.any(self.D):
            return depth
        if self._maps is None:
            self._maps = cv2.initUndistortRectifyMap(self.K, self.D, None, self.K, (self.width, self.height),
                                                     cv2.CV_32FC1)
        return cv2.remap(depth, self._maps[0], self._maps[1], cv2.INTER_NEAREST, borderValue=0)


def drop_edges(depth: np.ndarray, window: int = 5, jump_m: float = 0.03, jump_rel: float = 0.03) -> np.ndarray:
    """Depth with the pixels at depth steps removed: where the returns within ``window`` differ by
    more than ``jump_m`` (or ``jump_rel`` of the depth), a pixel may be a mixed ("flying") one
    floating between the two surfaces, as ToF and stereo both produce (what RealSense's and
    libfreenect2's edge filters do). True edge pixels go too: the map loses a little at edges and
    gains no obstacles in mid-air."""
    k = np.ones((window, window), np.uint8)
    valid = depth > 0
    zmax = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), k)
    zmin = cv2.erode(np.where(valid, depth, 1e6).astype(np.float32), k)
    edge = valid & (zmax - zmin > np.maximum(jump_m, jump_rel * depth))
    return np.where(edge, 0, depth).astype(depth.dtype)


def back_project(depth: np.ndarray, K: np.ndarray, step: int = 1) -> np.ndarray:
    """(n, 3) camera-frame points of the valid pixels of a pinhole depth image (every ``step``-th)."""
    d = depth[::step, ::step]
    v, u = np.nonzero(d > 0)
    z = d[v, u].astype(np.float64)
    u = (u * step - K[0, 2]) / K[0, 0]  # pixel centres at integer coordinates (OpenCV's, as the renderer)
    v = (v * step - K[1, 2]) / K[1, 1]
    return np.column_stack([u * z, v * z, z])


def frustum_box(spec: GridSpec, T: np.ndarray, K: np.ndarray, width: int, height: int,
                far_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel index box [lo, hi) around the camera's frustum, cut at ``far_m``."""
    corners = np.array([[0, 0], [width, 0], [0, height], [width, height]], float) - 0.5  # pixel edges
    rays = np.column_stack([(corners[:, 0] - K[0, 2]) / K[0, 0], (corners[:, 1] - K[1, 2]) / K[1, 1], np.ones(4)])
    pts = np.vstack([np.zeros(3), rays * far_m]) @ T[:3, :3].T + T[:3, 3]
    lo, _ = spec.ijk(pts.min(axis=0))
    hi, _ = spec.ijk(pts.max(axis=0))
    return np.maximum(lo, 0), np.minimum(hi + 1, spec.shape)


def pinhole_depth(camera: Camera, depth: np.ndarray, max_range_m: float, edge_filter: bool = True) -> np.ndarray:
    """The frame's usable depth as a pinhole image: beyond ``max_range_m`` dropped, flying pixels at
    depth steps dropped, undistorted."""
    depth = np.where(np.isfinite(depth) & (depth <= max_range_m), depth, 0).astype(np.float32)
    return camera.undistort(drop_edges(depth) if edge_filter else depth)


def world_points(camera: Camera, depth: np.ndarray, T_world_cam: np.ndarray, max_range_m: float = 4.5,
                 edge_filter: bool = True) -> np.ndarray:
    """(n, 3) world points of a depth frame, through the pose ``T_world_cam``."""
    pts = back_project(pinhole_depth(camera, depth, max_range_m, edge_filter), camera.K)
    return pts @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def measure(spec: GridSpec, camera: Camera, depth: np.ndarray, T_world_cam: np.ndarray,
            max_range_m: float = 4.5, edge_filter: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(hits, misses): flat voxel indices a frame saw occupied, and saw through."""
    depth = pinhole_depth(camera, depth, max_range_m, edge_filter)
    K = camera.K
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    pts = back_project(depth, K) @ R.T + t
    hits = np.unique(spec.flat_of_points(pts))
    if not len(pts):
        return hits, np.zeros(0, np.int64)
    lo, hi = frustum_box(spec, T_world_cam, K, camera.width, camera.height, float(depth.max()))
    if np.any(hi <= lo):
        return hits, np.zeros(0, np.int64)
    # voxel centres in the camera frame, separably: c[i, j, k] = a[i] + b[j] + g[k] (float32, no index lists)
    res, o = spec.resolution, np.asarray(spec.origin)
    axes = [((np.arange(lo[d], hi[d]) + 0.5) * res + o[d] - t[d]).astype(np.float32) for d in range(3)]
    Rt = R.T.astype(np.float32)
    cx, cy, cz = (axes[0][:, None, None] * Rt[r, 0] + axes[1][None, :, None] * Rt[r, 1]
                  + axes[2][None, None, :] * Rt[r, 2] for r in range(3))
    ok = cz > 1e-3
    inv = np.where(ok, 1.0 / np.where(ok, cz, 1.0), 0.0).astype(np.float32)
    # pixel (col, row) spans [col - 0.5, col + 0.5) (OpenCV's convention, as K states): + 0.5 then
    # truncation (the image coordinate is >= 0 where kept) is the pixel it lands in
    uf = cx * inv * np.float32(K[0, 0]) + np.float32(K[0, 2] + 0.5)
    vf = cy * inv * np.float32(K[1, 1]) + np.float32(K[1, 2] + 0.5)
    ok &= (uf >= 0) & (uf < camera.width) & (vf >= 0) & (vf < camera.height)
    u, v = uf.astype(np.int32), vf.astype(np.int32)
    idx = np.nonzero(ok)
    d = depth[v[idx], u[idx]]
    margin = np.float32(0.87 * res)  # the voxel's half diagonal: its surface could be anywhere in it
    free = (d > 0) & (cz[idx] < d - margin)
    sel = tuple(a[free] + l for a, l in zip(idx, lo))
    return hits, np.ravel_multi_index(sel, spec.shape)
