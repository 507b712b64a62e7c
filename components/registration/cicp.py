"""Cluster ICP (CICP, Tazir et al., RAS 2018): registration of a dense cloud to a sparse one.

Plain ICP pairs every source point with its nearest target point, so a dense local model (mm
spacing, D415) against a sparse site model (cm spacing, Kinect, other noise and other scan
pattern) is weighted by wherever the dense cloud happens to be densest, and each sparse point
stands for a whole patch of the dense one. CICP first selects the points to match, the same way
in both clouds:

1. both clouds are voxelised with one voxel size (``voxel_m``, or ``spacing_voxels`` times the
   sparser cloud's point spacing when that is larger: a voxel must hold a few points of each
   cloud's surface, or the sparse cloud's clusters fall under ``min_points`` and vanish — at a
   4 cm site spacing and 3 cm voxels the match turned by 9-44 degrees);
2. inside each voxel the points are clustered by the orientation of their local surface (13
   sign-free directions: the faces, edges and corners of a cube, each ~27 degrees wide at most),
   so that a voxel across a corner gives one cluster per wall;
3. each cluster is represented by one point (the measured point nearest its centroid, as in the
   paper, or the centroid itself) and the normal of the cluster's own PCA;
4. ICP (point-to-plane, coarse to fine, Tukey kernel: ``icp.gauss_newton``) runs on the
   representatives alone.

One representative per local surface per voxel in both clouds: the match no longer depends on the
density or the scan pattern. The selection (voxels, clusters, representatives, batched PCA) is
written here (no library has it), vectorised with numpy; the thinning and the normals are Open3D's.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import open3d as o3d
from pydantic import BaseModel, ConfigDict, Field

from components.registration.icp import Alignment, estimate_normals, gauss_newton

_S2, _S3 = 1 / np.sqrt(2), 1 / np.sqrt(3)
ORIENTATIONS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1],
                         [_S2, _S2, 0], [_S2, -_S2, 0], [_S2, 0, _S2], [_S2, 0, -_S2], [0, _S2, _S2], [0, _S2, -_S2],
                         [_S3, _S3, _S3], [_S3, _S3, -_S3], [_S3, -_S3, _S3], [_S3, -_S3, -_S3]])


class CICPConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    voxel_m: float = Field(0.03, gt=0.002, description="the voxels both clouds are clustered in (at least)")
    spacing_voxels: float = Field(3.0, gt=0, description="... and at least this many times the sparser "
                                  "cloud's point spacing (its median nearest-neighbour distance)")
    min_points: int = Field(3, ge=3, description="a cluster with fewer points is noise, not a surface")
    thin_m: float | None = Field(0.006, gt=0, description="clouds are first thinned to this spacing "
                                 "(Open3D voxel means; millions of dense points cost seconds for the same clusters)")
    representative: Literal["nearest", "centroid"] = "nearest"
    schedule: tuple[float, ...] = Field((2.0, 1.0, 0.5), description="correspondence distances, in voxels")
    iterations: int = Field(30, ge=1, description="ICP iterations per distance")


@dataclass
class Surfels:
    """One representative per (voxel, orientation) cluster."""

    points: np.ndarray  # (n, 3)
    normals: np.ndarray  # (n, 3) unit, from the cluster's PCA
    counts: np.ndarray  # (n,) points in the cluster
    voxel_m: float = 0.0  # the voxel they were clustered in
    spacing_m: float = 0.0  # the cloud's point spacing (after thinning)

    def __len__(self) -> int:
        return len(self.points)


def thinned(points: np.ndarray, spacing_m: float | None) -> np.ndarray:
    if not spacing_m:
        return np.asarray(points, np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(pc.voxel_down_sample(spacing_m).points)


def representatives(points: np.ndarray, normals: np.ndarray, voxel_m: float, min_points: int = 3,
                    representative: str = "nearest") -> Surfels:
    """CICP's selection: voxels, orientation clusters inside them, one point + normal per cluster."""
    p = np.asarray(points, np.float64)
    ijk = np.floor(p / voxel_m).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    voxel = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    orientation = np.argmax(np.abs(np.asarray(normals) @ ORIENTATIONS.T), axis=1)
    _, cluster, counts = np.unique(voxel * len(ORIENTATIONS) + orientation, return_inverse=True, return_counts=True)
    n = len(counts)
    centroid = np.stack([np.bincount(cluster, p[:, k], n) for k in range(3)], -1) / counts[:, None]
    d = p - centroid[cluster]
    cov = np.empty((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(cluster, d[:, a] * d[:, b], n) / counts
    keep = counts >= min_points
    normal = np.linalg.eigh(cov[keep])[1][:, :, 0]
    if representative == "centroid":
        rep = centroid[keep]
    else:  # the measured point nearest each cluster's centroid
        order = np.lexsort((np.einsum("ij,ij->i", d, d), cluster))
        first = order[np.r_[0, np.flatnonzero(np.diff(cluster[order])) + 1]]
        rep = p[first[keep]]
    return Surfels(rep, normal, counts[keep], voxel_m)


def spacing(points: np.ndarray, sample: int = 20000) -> float:
    """The cloud's point spacing: the median distance to the nearest other point, over an evenly
    strided sample (deterministic)."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, np.float64)
    if len(p) < 2:
        return 0.0
    probe = p[:: max(1, len(p) // sample)]
    return float(np.median(cKDTree(p).query(probe, k=2)[0][:, 1]))


def voxel_for(config: CICPConfig, *spacings: float) -> float:
    return max(config.voxel_m, config.spacing_voxels * max(spacings))


def surfels_of(points: np.ndarray, config: CICPConfig, voxel_m: float | None = None) -> Surfels:
    """The cloud's representatives, in ``voxel_m`` (default: the config's rule for this cloud alone)."""
    p = thinned(points, config.thin_m)
    return _clustered(p, spacing(p), config, voxel_m)


def _clustered(p: np.ndarray, gap: float, config: CICPConfig, voxel_m: float | None) -> Surfels:
    """``surfels_of`` on a cloud already thinned, whose spacing is ``gap``."""
    voxel = voxel_m if voxel_m is not None else voxel_for(config, gap)
    normals = estimate_normals(p, radius_m=max(voxel / 2, 3 * (config.thin_m or 0.0)))
    out = representatives(p, normals, voxel, config.min_points, config.representative)
    out.spacing_m = gap
    return out


def cicp(source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None,
         config: CICPConfig = CICPConfig(), target_surfels: Surfels | None = None) -> Alignment:
    """The transform taking ``source`` onto ``target`` (both (n, 3) world points), by CICP.
    ``target_surfels``: the target's representatives, when it is registered against repeatedly
    (the sparse one: its voxel is used for the source too, unless the source is the sparser)."""
    tgt = target_surfels if target_surfels is not None else surfels_of(target, config)
    source_points = thinned(source, config.thin_m)
    source_gap = spacing(source_points)
    voxel = voxel_for(config, tgt.spacing_m, source_gap)
    if voxel > tgt.voxel_m + 1e-12:  # the source is the sparser: both again in its voxel
        tgt = surfels_of(target, config, voxel)
    src = _clustered(source_points, source_gap, config, voxel)
    schedule = tuple(voxel * s for s in config.schedule)
    out = gauss_newton(src.points, tgt.points, tgt.normals, init, schedule, iterations=config.iterations,
                         method="cicp")
    out.source_points, out.target_points = len(src), len(tgt)
    return out
