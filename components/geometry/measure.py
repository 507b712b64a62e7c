"""The geometry of the inspected surfaces, measured on a cloud of their points (paper Sec. II-B).

The cloud is split among the surfaces the mission chose: a point belongs to the chosen patch whose
plane it is nearest, within ``assign_m`` of it and inside its extent, facing its way. Per
surface: the paper's PCA plane (``plane.fit_plane``, gross outliers out first), the flatness map
(``flatness``: median deviation per cell, averaged over ``smooth_m``), the not-flat fraction
beyond ``threshold_mm`` and the largest displacement; the robust (board) plane beside it. The
corner: the two chosen surfaces that meet (their maps come within ``corner_gap_m``), the angle
from their normals towards the inspector, and its deviation from ``expected_angle_deg``.

Used by the geometry detector (on the mapper's dense cloud, believed poses) and by the registrar
(on the dense frames through the self-calibrated poses).
"""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from components.geometry.flatness import FlatnessMap, flatness_map
from components.geometry.plane import corner_angle_deg, fit_plane, pca_plane, robust_plane
from schemas.header import Header
from schemas.inspection import BoardPlane, GeometryReport, SurfaceReport
from schemas.map import voxel_cloud
from schemas.planning import Patch
from schemas.sensors import PointCloud


class GeometryConfig(BaseModel):
    """How the surfaces are measured (the geometry detector's config; the registrar measures again by it)."""

    model_config = ConfigDict(extra="forbid")
    threshold_mm: float = Field(10.0, gt=0, description="not flat: farther than this from the plane (paper: 10)")
    expected_angle_deg: float = Field(90.0, gt=0, lt=180, description="the corner as designed")
    cell_m: float = Field(0.005, gt=0.001, le=0.05, description="the flatness map's cell")
    assign_m: float = Field(0.06, gt=0, description="a point farther than this from every chosen patch is not on them")
    margin_m: float = Field(0.05, ge=0, description="beyond a patch's extent still counts as on it")
    max_normal_deg: float = Field(30.0, gt=0, le=90, description="a point whose local normal is farther "
                                  "from the patch's is not on it (the floor at a wall's foot)")
    outlier_m: float = Field(0.06, gt=0, description="off the robust plane by more: an outlier, not a bulge")
    board_scale_m: float = Field(0.003, gt=0, description="the robust (board) plane's scale")
    min_points: int = Field(3, ge=1, description="a cell needs this many points to count for the max")
    step_m: float = Field(0.003, gt=0, description="neighbouring cells differing more are not one sheet (an edge)")
    smooth_m: float = Field(0.035, ge=0, description="the flatness map is averaged over this window (well under a "
                            "bulge's decimetres, over the sensor noise's few cm; 0: not at all): flatness.smoothed")
    corner_gap_m: float = Field(0.1, gt=0, description="two surfaces whose maps come this close meet")
    inspector_m: tuple[float, float, float] = Field((2.9, 0.0, 1.0), description="normals point to this side")


def point_normals(points: np.ndarray, neighbours: int = 30, voxel_m: float = 0.004) -> np.ndarray:
    """Unit normals from each point's neighbourhood (Open3D: KD-tree, PCA of the k nearest), estimated
    on a ``voxel_m`` thinning of the cloud (millions of mm-spaced points would cost tens of seconds
    for the same answer) and handed to every point from its nearest thinned point."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    thin = pc.voxel_down_sample(voxel_m) if voxel_m > 0 else pc
    thin.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    _, nearest = cKDTree(np.asarray(thin.points)).query(points, workers=2)
    return np.asarray(thin.normals)[nearest]


def assign(points: np.ndarray, patches: list[Patch], assign_m: float, margin_m: float,
           normals: np.ndarray | None = None, max_normal_deg: float = 30.0) -> np.ndarray:
    """For each point, the index (into ``patches``) of the patch it lies on, -1 for none: near its
    plane, inside its extent and (with ``normals``) facing its way, so that the floor at the foot of
    a wall, within centimetres of its plane, is not taken for the wall."""
    cos_max = np.cos(np.radians(max_normal_deg))
    best = np.full(len(points), -1)
    best_d = np.full(len(points), np.inf)
    for k, p in enumerate(patches):
        n, c = np.array(p.normal), np.array(p.centroid_m)
        d = np.abs(points @ n + p.d)
        rel = points - c
        u, v = rel @ np.array(p.axis_u), rel @ np.array(p.axis_v)
        inside = ((u >= p.extent_u_m[0] - margin_m) & (u <= p.extent_u_m[1] + margin_m)
                  & (v >= p.extent_v_m[0] - margin_m) & (v <= p.extent_v_m[1] + margin_m))
        take = inside & (d <= assign_m) & (d < best_d)
        if normals is not None:
            take &= np.abs(normals @ n) >= cos_max
        best[take], best_d[take] = k, d[take]
    return best


def measure(points: np.ndarray, chosen: list[Patch], c: GeometryConfig) -> tuple[GeometryReport, list[FlatnessMap]]:
    """The surfaces' flatness and the corner, measured on ``points`` (see the module's docstring)."""
    owner = assign(points, chosen, c.assign_m, c.margin_m, point_normals(points), c.max_normal_deg)
    inspector = np.array(c.inspector_m)
    surfaces, boards, maps, used = [], [], [], 0
    for k, patch in enumerate(chosen):
        pts = points[owner == k]
        if len(pts) < 100:
            continue
        plane, kept = fit_plane(pts, c.outlier_m)
        fmap = flatness_map(pts[kept], plane.facing(inspector), c.cell_m, c.step_m)
        # the plane again, of the board's sheet alone (a frame edge beside it would tilt it)
        sheet = pts[kept][fmap.on_sheet(pts[kept])]
        plane = pca_plane(sheet).facing(inspector)
        fmap = flatness_map(sheet, plane, c.cell_m, c.step_m)
        # and once more on one point per cell: the truth's plane weighs by area, raw points weigh
        # by how many frames overlapped there (seed 7's wall_a: 0.5 pp closer to the truth)
        plane = pca_plane(fmap.cell_points()).facing(inspector)
        fmap = flatness_map(sheet, plane, c.cell_m, c.step_m, _smooth_cells(c))
        used += len(sheet)
        sid = f"patch_{patch.id}"
        surfaces.append(SurfaceReport(
            id=sid, normal=tuple(plane.normal.tolist()), centroid_m=tuple(plane.centroid.tolist()),
            area_mm2=fmap.area_m2 * 1e6, not_flat_fraction=fmap.not_flat_fraction(c.threshold_mm * 1e-3),
            max_deviation_mm=fmap.max_deviation_m(c.min_points) * 1e3, flatness_threshold_mm=c.threshold_mm))
        board = robust_plane(sheet, c.board_scale_m).facing(inspector)
        offsets = np.abs(board.distance(fmap.cell_points()))
        boards.append(BoardPlane(surface=sid, normal=tuple(board.normal.tolist()), centroid_m=tuple(board.centroid.tolist()),
                                 max_offset_mm=float(np.sort(offsets)[-min(2, len(offsets))] * 1e3),
                                 tilt_from_pca_deg=float(np.degrees(np.arccos(np.clip(board.normal @ plane.normal, -1, 1))))))
        maps.append(fmap)
    area = np.array([s.area_mm2 for s in surfaces])
    report = GeometryReport(
        surfaces=surfaces, board_planes=boards, points_used=used, points_rejected=int(len(points) - used),
        not_flat_fraction=float((area * [s.not_flat_fraction for s in surfaces]).sum() / area.sum()) if surfaces else 0.0,
        max_deviation_mm=max((s.max_deviation_mm for s in surfaces), default=0.0))
    pair = _corner(maps, c.corner_gap_m)
    if pair is not None:
        i, j = pair
        angle = corner_angle_deg(np.array(surfaces[i].normal), np.array(surfaces[j].normal))
        report.corner_surfaces = (surfaces[i].id, surfaces[j].id)
        report.corner_angle_deg = angle
        report.corner_angle_deviation_deg = angle - c.expected_angle_deg
    return report, maps

def _smooth_cells(c: GeometryConfig) -> int:
    cells = int(round(c.smooth_m / c.cell_m))
    return cells + 1 - cells % 2 if cells > 1 else 1  # odd: centred on the cell

def _corner(maps: list[FlatnessMap], gap_m: float) -> tuple[int, int] | None:
    """The two surfaces that meet (closest approach within corner_gap_m, normals apart)."""
    best, best_gap = None, gap_m
    trees = [cKDTree(m.cell_centres()) for m in maps]
    for i in range(len(maps)):
        for j in range(i + 1, len(maps)):
            if abs(maps[i].plane.normal @ maps[j].plane.normal) > np.cos(np.radians(30)):
                continue  # (nearly) parallel: not a corner
            gap = float(trees[j].query(maps[i].cell_centres(), k=1)[0].min())
            if gap <= best_gap:
                best, best_gap = (i, j), gap
    return best


def flatness_cloud(maps: list[FlatnessMap], header: Header) -> PointCloud:
    """The flatness maps as one cloud: each measured cell's centre with its deviation (mm)."""
    centres = np.concatenate([m.cell_centres() for m in maps])
    deviation = np.concatenate([m.deviation_m[m.measured] for m in maps]) * 1e3
    return voxel_cloud(centres, deviation, header, field="deviation_mm")
