"""The geometry detector's measures (components/geometry) on clouds with a known answer: a board
with a bulge, tilted; two boards meeting at a known angle; and the twin without the defect."""
from __future__ import annotations

import numpy as np
import pytest

from components.geometry.flatness import flatness_map
from components.geometry.plane import corner_angle_deg, fit_plane, pca_plane, robust_plane


def rotation(axis, deg) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def board(rng, bulge_mm: float, n: int = 200_000, noise_mm: float = 0.4, flying: float = 0.002):
    """A 1.5 x 2.0 m board in its own (s, t, w) frame with a Gaussian bulge, sampled like a dense
    cloud (uniform in area, D415-like noise, a few flying pixels metres-scale off), and the exact
    bulge function for the truth."""
    def w_of(s, t):
        return bulge_mm * 1e-3 * np.exp(-((s - 0.5) ** 2 + (t - 1.2) ** 2) / (2 * 0.15 ** 2))
    s, t = rng.uniform(0, 1.5, n), rng.uniform(0, 2.0, n)
    w = w_of(s, t) + rng.normal(0, noise_mm * 1e-3, n)
    fly = rng.random(n) < flying
    w[fly] += rng.uniform(0.08, 0.5, fly.sum())  # returns from behind or in front, far off
    return np.stack([s, t, w], -1), w_of


def truth(w_of, threshold_m: float):
    """The truth's definition on a fine regular grid: area-weighted PCA plane of the true surface,
    fraction of area beyond the threshold, largest |deviation|."""
    s, t = np.meshgrid(np.linspace(0, 1.5, 751), np.linspace(0, 2.0, 1001))
    pts = np.stack([s.ravel(), t.ravel(), w_of(s.ravel(), t.ravel())], -1)
    plane = pca_plane(pts)
    d = np.abs(plane.distance(pts))
    return float((d > threshold_m).mean()), float(d.max()), plane


@pytest.mark.parametrize("bulge_mm", [28.0, 0.0])
def test_flatness_of_a_tilted_board_with_and_without_a_bulge(bulge_mm):
    rng = np.random.default_rng(5)
    local, w_of = board(rng, bulge_mm)
    R, t0 = rotation([0.3, 1.0, 0.2], 7.0), np.array([2.1, 1.6, 0.0])
    world = local @ R.T + t0
    plane, kept = fit_plane(world)
    assert kept.mean() > 0.99 and not kept[np.abs(local[:, 2]) > 0.07].any()  # the flying pixels are out
    fmap = flatness_map(world[kept], plane, cell_m=0.01)  # ~7 points a cell, as the dense cloud at 5 mm
    frac, max_dev = fmap.not_flat_fraction(0.010), fmap.max_deviation_m()
    true_frac, true_max, true_plane = truth(w_of, 0.010)
    assert abs(abs(plane.normal @ (R @ true_plane.normal)) - 1) < 1e-5  # within 0.26 deg of the truth's plane
    if bulge_mm:
        assert true_frac > 0.03
        assert abs(frac - true_frac) < 0.005, (frac, true_frac)  # ±0.5 pp
        assert abs(max_dev - true_max) < 0.001, (max_dev, true_max)  # ±1 mm
    else:  # the twin: a flat board is flat, noise and flying pixels notwithstanding
        assert frac == 0.0 and max_dev < 0.002, (frac, max_dev)
    assert abs(fmap.area_m2 - 3.0) < 0.05


def test_smoothing_the_map_removes_the_noise_in_the_max_and_keeps_the_fraction():
    """A bulge seen with the whole mission's noise (1.5 mm a point, one or two points a 5 mm cell):
    unsmoothed, the max displacement is the noise's extreme (> 1 mm over the truth); averaged over
    35 mm it is back within 1 mm and the not-flat fraction stays within its ±0.5 pp; a flat noisy
    board stays flat."""
    rng = np.random.default_rng(11)
    for bulge_mm in (16.0, 0.0):
        local, w_of = board(rng, bulge_mm, n=240_000, noise_mm=1.5, flying=0.0)
        plane = pca_plane(local)
        raw = flatness_map(local, plane, cell_m=0.005)
        smooth = flatness_map(local, plane, cell_m=0.005, smooth_cells=7)
        true_frac, true_max, _ = truth(w_of, 0.010)
        if bulge_mm:
            assert raw.max_deviation_m() - true_max > 0.001  # the noise's extreme, left in
            assert abs(smooth.max_deviation_m() - true_max) < 0.0005
            assert abs(smooth.not_flat_fraction(0.010) - true_frac) < 0.005
        else:
            assert smooth.not_flat_fraction(0.010) == 0.0 and smooth.max_deviation_m() < 0.001


def test_the_robust_plane_is_the_board_not_the_bulge():
    rng = np.random.default_rng(6)
    local, _ = board(rng, 28.0, flying=0.0)
    board_plane = robust_plane(local, scale_m=0.002)
    assert abs(board_plane.normal[2]) > 1 - 1e-6 and abs(board_plane.centroid[2]) < 0.0005  # w = 0: the board
    plain = pca_plane(local)
    assert plain.centroid[2] > 2 * abs(board_plane.centroid[2]) + 0.0005  # the plain fit is pulled towards the bulge


@pytest.mark.parametrize("angle", [90.54, 90.0])
def test_corner_angle_between_two_measured_boards(angle):
    """An L like the mockup's: leg A along +x facing -y, leg B from the corner along -y facing -x,
    B turned about the corner's vertical edge so that the inside angle is ``angle``."""
    rng = np.random.default_rng(7)
    a, _ = board(rng, 0.0, n=60_000)
    b, _ = board(rng, 0.0, n=60_000)
    to_a = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float).T  # (s, t, w) -> (x, z, -y)
    to_b = np.array([[0, -1, 0], [0, 0, 1], [-1, 0, 0]], float).T  # (s, t, w) -> (-y, z, -x)
    corner = np.array([1.5, 0.0, 0.0])
    turn = rotation([0, 0, 1], angle - 90.0)
    A = a @ to_a.T
    B = (b @ to_b.T) @ turn.T + corner
    inspector = np.array([0.7, -1.0, 1.0])
    true_na, true_nb = to_a @ [0, 0, 1.0], turn @ to_b @ [0, 0, 1.0]
    assert abs(corner_angle_deg(true_na, true_nb) - angle) < 1e-9  # the construction
    na = fit_plane(A)[0].facing(inspector).normal
    nb = fit_plane(B)[0].facing(inspector).normal
    assert abs(corner_angle_deg(na, nb) - angle) < 0.05


def test_the_detector_splits_the_cloud_among_the_chosen_surfaces_and_measures_each():
    """An L of two boards (a bulge on A, the corner at 90.54 deg) and a floor under them, patches
    as the segmenter would give them (a centimetre and half a degree off): two surfaces, each
    measured to the truth's definition, the floor left out, the corner found."""
    from components.geometry.measure import GeometryConfig, measure
    from schemas.planning import Patch

    rng = np.random.default_rng(8)
    a, w_of = board(rng, 28.0, n=300_000)
    b, _ = board(rng, 0.0, n=150_000)
    b = b[b[:, 0] < 0.75]  # leg B is half as long
    to_a = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float).T
    to_b = np.array([[0, -1, 0], [0, 0, 1], [-1, 0, 0]], float).T
    corner, turn = np.array([3.6, 1.6, 0.0]), rotation([0, 0, 1], 0.54)
    A = a @ to_a.T + np.array([2.1, 1.6, 0.0])
    B = (b @ to_b.T) @ turn.T + corner
    floor = np.column_stack([rng.uniform(2.0, 3.7, 50_000), rng.uniform(0.6, 1.6, 50_000), rng.normal(0, 4e-4, 50_000)])

    def patch(pid, pts, normal):
        n = rotation([1, 0, 0], 0.5) @ np.asarray(normal, float)
        c = pts.mean(0) + 0.01 * n
        u = np.cross([0, 0, 1.0], n)
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        du, dv = (pts - c) @ u, (pts - c) @ v
        return Patch(id=pid, normal=tuple(n), d=float(-n @ c), centroid_m=tuple(c), axis_u=tuple(u), axis_v=tuple(v),
                     extent_u_m=(float(du.min()), float(du.max())), extent_v_m=(float(dv.min()), float(dv.max())),
                     area_m2=1.0, points=len(pts), vertical=True)

    cloud = np.concatenate([A, B, floor])
    report, maps = measure(cloud, [patch(0, A, [0, -1, 0]), patch(3, B, turn @ [-1.0, 0, 0])], GeometryConfig(cell_m=0.01))
    assert [s.id for s in report.surfaces] == ["patch_0", "patch_3"]
    true_frac, true_max, true_plane = truth(w_of, 0.010)
    sa, sb = report.surfaces
    assert abs(sa.not_flat_fraction - true_frac) < 0.005 and abs(sa.max_deviation_mm - true_max * 1e3) < 1.0
    assert sb.not_flat_fraction == 0.0 and sb.max_deviation_mm < 2.0
    assert report.corner_surfaces == ("patch_0", "patch_3")
    true_na = to_a @ true_plane.normal
    true_na = true_na if true_na[1] < 0 else -true_na  # the truth's PCA plane of A, bulge and all
    expected = corner_angle_deg(true_na, turn @ to_b @ [0, 0, 1.0])
    assert abs(expected - 90.54) < 0.2  # the bulge tilts A's plane a little
    assert abs(report.corner_angle_deg - expected) < 0.05, (report.corner_angle_deg, expected)
    assert report.points_rejected >= len(floor) * 0.95  # the floor is on neither surface
    assert report.board_planes[0].max_offset_mm > sa.max_deviation_mm  # the bulge stands off the board more


def test_a_frame_edge_beside_the_board_is_not_taken_for_a_bulge():
    """The board's end stud shows 45 mm behind it for 3 cm beyond its edge (within the patch's margin
    and the outlier band): the map keeps the board's sheet only, so the max and the not-flat area
    are the board's."""
    rng = np.random.default_rng(9)
    local, w_of = board(rng, 20.0, flying=0.0)
    stud = np.column_stack([rng.uniform(1.5, 1.53, 6000), rng.uniform(0, 2.0, 6000), np.full(6000, -0.045)])
    pts = np.concatenate([local, stud])
    plane, kept = fit_plane(pts)
    fmap = flatness_map(pts[kept], plane, cell_m=0.01)
    true_frac, true_max, _ = truth(w_of, 0.010)
    assert abs(fmap.max_deviation_m() - true_max) < 0.001
    assert abs(fmap.not_flat_fraction(0.010) - true_frac) < 0.005
    unfiltered = flatness_map(pts[kept], plane, cell_m=0.01, step_m=None)
    assert unfiltered.max_deviation_m() > true_max + 0.015  # without the sheet rule the stud is the max


def test_the_inspection_measures_the_geometry_on_the_frames_of_both_scans():
    """The geometry stage comes after every stage whose D415 frames reach the dense cloud: each
    frame carries its own posture's pose error (a millimetre), and on seed 7's recorded inspection
    the stage-3 frames alone left a corner patch of wall_b a millimetre deep over 10 x 20 cm
    (not flat +0.60 pp), with the close scan's frames over it +0.20 pp (README, geometry)."""
    from pathlib import Path

    from runtime.mission import load_mission

    mission = load_mission(Path(__file__).resolve().parent.parent / "missions" / "inspect.yaml")
    stages = next(n for n in mission.nodes if n.name == "sequencer").config["stages"]
    assert stages.index("geometry") > stages.index("scan")
    assert stages.index("geometry") > stages.index("close_scan")
    assert stages.index("geometry") < stages.index("register")  # the registrar places its not-flat regions
