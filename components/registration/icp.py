"""Plain ICP on whole clouds, point-to-plane: the common-source step, and the baseline Cluster ICP
is measured against (Open3D's legacy ICP; ``gauss_newton``, the same iterations, in the nodes).

Point-to-plane, not point-to-point: on walls point-to-point slides along the plane (centimetres
here, stack notes); point-to-plane does not, given good target normals. A robust kernel (Tukey)
keeps the returns of things only one cloud saw (the arm, the floor beyond the frame) from pulling.
The correspondence distance shrinks over ``schedule_m`` (coarse to fine), as is usual when the
initial error is a few centimetres.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

REG = o3d.pipelines.registration


@dataclass
class Alignment:
    """``transform`` maps the source into the target's frame (4x4)."""

    transform: np.ndarray
    fitness: float = 0.0  # share of source points with a correspondence at the last distance
    rmse_m: float = 0.0  # of those correspondences
    correspondences: int = 0
    source_points: int = 0
    target_points: int = 0
    method: str = ""
    stages: list[dict] = field(default_factory=list)
    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (source, target) of the last stage

    def summary(self) -> dict:
        return {"method": self.method, "fitness": self.fitness, "rmse_mm": 1e3 * self.rmse_m,
                "correspondences": self.correspondences, "source_points": self.source_points,
                "target_points": self.target_points}


def o3d_cloud(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    return pc


def estimate_normals(points: np.ndarray, radius_m: float, max_nn: int = 30) -> np.ndarray:
    """Unit normals from a hybrid radius/k neighbourhood (Open3D), unoriented."""
    pc = o3d_cloud(points)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    return np.asarray(pc.normals)


def point_to_plane(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray,
                   init: np.ndarray | None = None, schedule_m: tuple[float, ...] = (0.08, 0.03, 0.01),
                   kernel_m: float | None = None, iterations: int = 30, method: str = "icp") -> Alignment:
    """Open3D point-to-plane ICP of ``source`` onto ``target`` (with its normals), coarse to fine:
    the library baseline (benchmarks). Its sums run in parallel, so its last digits change from
    run to run: nodes use :func:`gauss_newton` instead, which replays bit for bit."""
    src, tgt = o3d_cloud(source), o3d_cloud(target, target_normals)
    T = np.eye(4) if init is None else np.asarray(init, float).copy()
    stages, result = [], None
    for dist in schedule_m:
        loss = REG.TukeyLoss(k=kernel_m or dist / 2)
        result = REG.registration_icp(src, tgt, dist, T, REG.TransformationEstimationPointToPlane(loss),
                                      REG.ICPConvergenceCriteria(1e-7, 1e-7, iterations))
        T = np.asarray(result.transformation).copy()
        stages.append({"distance_m": dist, "fitness": result.fitness, "rmse_m": result.inlier_rmse})
    pairs = np.asarray(result.correspondence_set, np.int64).reshape(-1, 2) if result is not None else np.zeros((0, 2), np.int64)
    return Alignment(T, float(result.fitness) if result else 0.0, float(result.inlier_rmse) if result else 0.0,
                     len(pairs), len(source), len(target), method, stages, pairs)


def point_to_point(source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None,
                   schedule_m: tuple[float, ...] = (0.08, 0.03, 0.01), iterations: int = 30) -> np.ndarray:
    """Open3D's point-to-point ICP (Besl and McKay's), coarse to fine: the plain ICP the paper and
    Tazir et al. measure CICP against (no normals: every source point pulled to its nearest target
    point, which on a sparse target is rarely the foot of its perpendicular). Benchmarks only."""
    src, tgt = o3d_cloud(source), o3d_cloud(target)
    T = np.eye(4) if init is None else np.asarray(init, float).copy()
    for dist in schedule_m:
        result = REG.registration_icp(src, tgt, dist, T, REG.TransformationEstimationPointToPoint(),
                                      REG.ICPConvergenceCriteria(1e-7, 1e-7, iterations))
        T = np.asarray(result.transformation).copy()
    return T


def gauss_newton(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray,
                 init: np.ndarray | None = None, schedule_m: tuple[float, ...] = (0.08, 0.03, 0.01),
                 kernel_m: float | None = None, iterations: int = 30, method: str = "icp",
                 tree: cKDTree | None = None, prior: tuple[float, float] | None = None,
                 noise_m: float = 0.001) -> Alignment:
    """Point-to-plane ICP, the same algorithm as Open3D's (nearest neighbours within the distance,
    Tukey-weighted Gauss-Newton steps on the linearised point-to-plane error, coarse to fine), with
    numpy's sums in a fixed order: deterministic, so a node using it replays exactly. Written here
    for that reason only; neighbours are scipy's cKDTree (each query independent of the threads).

    ``prior`` (rotation rad, translation m, 1 sigma per axis): the source's pose is known that well
    before matching (a believed pose and its calibration), so the solve is the MAP one: the prior's
    information, in the units of the point residuals (``noise_m``), is added to the normal equations
    and pulls the total correction towards none. Small overlaps then cannot tilt a frame far."""
    source, target = np.asarray(source, float), np.asarray(target, float)
    normals = np.asarray(target_normals, float)
    tree = tree if tree is not None else cKDTree(target)
    T = np.eye(4) if init is None else np.asarray(init, float).copy()
    T0 = T.copy()
    stages, pairs, fitness, rmse = [], np.zeros((0, 2), np.int64), 0.0, 0.0
    for dist in schedule_m:
        k = kernel_m or dist / 2
        for _ in range(iterations):
            moved = transform_points(T, source)
            d, j = tree.query(moved, distance_upper_bound=dist, workers=2)
            ok = np.flatnonzero(np.isfinite(d))
            if len(ok) < 6:
                break
            p, q, n = moved[ok], target[j[ok]], normals[j[ok]]
            r = np.einsum("ij,ij->i", p - q, n)
            w = np.where(np.abs(r) < k, (1 - (r / k) ** 2) ** 2, 0.0)
            c = p.mean(axis=0)
            J = np.hstack([np.cross(p - c, n), n])
            H = (J * w[:, None]).T @ J + 1e-9 * np.eye(6)
            g = (J * w[:, None]).T @ r
            if prior is not None:  # the correction so far, about c, is penalised by the prior
                P = noise_m ** 2 * np.diag([1 / prior[0] ** 2] * 3 + [1 / prior[1] ** 2] * 3)
                so_far = twist_about(T @ np.linalg.inv(T0), c)
                H, g = H + P, g + P @ so_far
            step = -np.linalg.solve(H, g)
            T = transform_of_twist(step, c) @ T
            pairs, fitness = np.column_stack([ok, j[ok]]), len(ok) / len(source)
            rmse = float(np.sqrt(np.mean(r ** 2)))
            if np.linalg.norm(step[:3]) < 1e-7 and np.linalg.norm(step[3:]) < 1e-7:
                break
        stages.append({"distance_m": dist, "fitness": fitness, "rmse_m": rmse})
    return Alignment(T, fitness, rmse, len(pairs), len(source), len(target), method, stages, pairs)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points) @ T[:3, :3].T + T[:3, 3]


def pose_error(T_est: np.ndarray, T_true: np.ndarray, at: np.ndarray | None = None) -> tuple[float, float]:
    """(rotation deg, translation m) between two estimates of one transform; the translation is
    how far apart they put the point ``at`` (the cloud's centre: a rotation error about the world
    origin would otherwise read as metres of translation)."""
    D = T_est[:3, :3].T @ T_true[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1)))
    p = np.zeros(3) if at is None else np.asarray(at, float)
    return float(angle), float(np.linalg.norm(transform_points(T_est, p[None]) - transform_points(T_true, p[None])))


def twist_about(T: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(rotation vector, translation of ``centre``) of a rigid transform: 6 numbers in which a
    small correction reads directly (rad, m)."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), transform_points(T, centre[None])[0] - centre])


def transform_of_twist(xi: np.ndarray, centre: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    T[:3, 3] = centre + xi[3:] - T[:3, :3] @ centre
    return T


def constrained(T: np.ndarray, points: np.ndarray, normals: np.ndarray, centre: np.ndarray,
                min_share: float = 0.02) -> tuple[np.ndarray, int]:
    """The part of the correction ``T`` the geometry pins down, and how many degrees of freedom that is.

    Point-to-plane ICP on a flat wall constrains the offset along its normal and the two tilts;
    sliding along the wall and turning about its normal cost nothing, so whatever the solver put
    there is noise. The 6x6 information matrix of the matched points (their lever arms scaled by
    the cloud's radius, so that rotations and translations compare) is split into eigen-directions;
    the correction is kept along those whose information is at least ``min_share`` of the largest
    (degeneracy-aware ICP, Zhang et al. ICRA 2016). Written here: Open3D has no such projection.
    """
    p = np.asarray(points, float) - centre
    n = np.asarray(normals, float)
    radius = max(float(np.sqrt((p ** 2).sum(1).mean())), 1e-3)
    J = np.hstack([np.cross(p, n) / radius, n])
    H = J.T @ J
    w, V = np.linalg.eigh(H)
    keep = w >= min_share * w.max()
    xi = twist_about(T, centre)
    scaled = np.concatenate([xi[:3] * radius, xi[3:]])
    kept = V[:, keep] @ (V[:, keep].T @ scaled)
    return transform_of_twist(np.concatenate([kept[:3] / radius, kept[3:]]), centre), int(keep.sum())
