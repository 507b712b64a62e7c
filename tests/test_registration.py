"""Registration: ICP and CICP on sim clouds with known transforms, the degeneracy-aware frame
correction, the world lock, and the registrar end to end (missions/registration_small.yaml: real
processes, zenoh, MCAP read back, replay --verify)."""
from __future__ import annotations

import numpy as np
import pytest

from components.registration.cicp import CICPConfig, cicp, representatives
from components.registration.icp import (constrained, estimate_normals, point_to_plane, pose_error,
                                         transform_of_twist, transform_points)
from components.registration.local_model import LocalModel
from components.registration.world_lock import fuse, prior_sigma
from components.scene.generator import generate
from components.sim.clouds import CORNER_VIEWS, local_model, perturbation
from components.sim.render import Raycaster
from schemas.robot import RobotSpec
from schemas.scene import SceneSpec


@pytest.fixture(scope="module")
def corner():
    """A dense model of the mockup's corner (one column of views per wall, floor to top, 4 mm) and
    the scene it came from."""
    scene = generate(SceneSpec(room={"obstacles": 0}), 7)
    caster = Raycaster(scene.meshes)
    rng = np.random.default_rng(3)
    views = [v for v in CORNER_VIEWS if v[1] in (1.3, 0.2)]
    return scene, caster, local_model(scene, caster, rng, views=views, dense_m=0.004)


def test_icp_and_cicp_recover_a_known_transform(corner):
    _, _, dense = corner
    target, source = dense[::2], dense[1::2]  # two samplings of one surface
    rng = np.random.default_rng(11)
    centre = dense.mean(axis=0)
    for _ in range(2):
        P = perturbation(1.5, 0.027, centre, rng)
        moved = transform_points(P, source)
        icp = point_to_plane(moved, target, estimate_normals(target, 0.02)).transform
        clustered = cicp(moved, target, config=CICPConfig(voxel_m=0.03)).transform
        for T in (icp, clustered):
            rot, trans = pose_error(T, np.linalg.inv(P), centre)
            assert rot < 0.03 and trans < 5e-4, (rot, trans)


def test_cicp_keeps_one_representative_per_surface_and_voxel():
    """Two walls meeting inside one voxel give two clusters; density does not change how many."""
    rng = np.random.default_rng(0)
    for n in (200, 20_000):
        a = np.column_stack([rng.uniform(0, 0.1, n), np.zeros(n), rng.uniform(0, 0.1, n)])  # y = 0 wall
        b = np.column_stack([np.full(n, 0.1), rng.uniform(0, 0.1, n), rng.uniform(0, 0.1, n)])  # x = 0.1 wall
        pts = np.vstack([a, b])
        normals = np.vstack([np.tile([0, 1.0, 0], (n, 1)), np.tile([1.0, 0, 0], (n, 1))])
        s = representatives(pts, normals, voxel_m=0.2)
        assert len(s) == 2
        assert sorted(np.argmax(np.abs(s.normals), axis=1).tolist()) == [0, 1]


def test_cicp_voxels_follow_the_sparser_cloud_so_a_4_cm_site_still_registers(corner):
    """A site model at 4 cm spacing (100:1 against a 4 mm local model): in fixed 3 cm voxels most
    of its voxels hold one or two points, its clusters fall under ``min_points``, and CICP turned
    the model by degrees (measured 7.5 and 29 degrees, 0.4-0.6 m); with the voxel three times the
    sparser cloud's spacing it recovers the transform to a tenth of a degree and a few mm."""
    from components.registration.cicp import spacing
    from components.sim.clouds import spaced

    _, _, dense = corner
    site = spaced(dense[1::2], 0.04)
    assert spacing(site) == pytest.approx(0.04, rel=0.35)
    rng = np.random.default_rng(11)
    centre = dense.mean(axis=0)
    fixed = []
    for _ in range(2):
        P = perturbation(1.5, 0.027, centre, rng)
        moved = transform_points(P, dense[::2])
        rot, trans = pose_error(cicp(moved, site).transform, np.linalg.inv(P), centre)
        assert rot < 0.3 and trans < 3e-3, (rot, trans)
        fixed.append(pose_error(cicp(moved, site, config=CICPConfig(spacing_voxels=0.01)).transform,
                                np.linalg.inv(P), centre)[0])
    assert min(fixed) > 2.0, fixed  # the twin: the fixed 3 cm voxel, as before


def test_a_flat_frame_is_corrected_only_where_its_geometry_pins_it():
    rng = np.random.default_rng(1)
    plane = np.column_stack([rng.uniform(-0.3, 0.3, 5000), rng.uniform(-0.2, 0.2, 5000), np.zeros(5000)])
    normals = np.tile([0, 0, 1.0], (len(plane), 1))
    centre = plane.mean(axis=0)
    slide_and_lift = transform_of_twist(np.array([0.0, 0.0, 0.01, 0.004, -0.003, 0.002]), centre)
    T, dof = constrained(slide_and_lift, plane, normals, centre)
    assert dof == 3  # the offset along the normal and the two tilts; not the slide, not the turn
    assert np.allclose(T[:3, 3] - (T[:3, :3] @ centre - centre), [0, 0, 0.002], atol=1e-9)
    assert np.allclose(T[:3, :3], np.eye(3))
    box = np.vstack([plane, plane[:, [2, 0, 1]] + [0.3, 0, 0.2], plane[:, [1, 2, 0]] + [0, 0.2, 0.2]])
    box_normals = np.vstack([normals, normals[:, [2, 0, 1]], normals[:, [1, 2, 0]]])
    T, dof = constrained(slide_and_lift, box, box_normals, box.mean(axis=0))
    assert dof == 6 and np.allclose(T, slide_and_lift)


def test_frames_registered_onto_the_model_come_closer_to_the_truth(corner):
    """Overlapping frames of the corner, each put 1.5 mm / 0.05 deg off (as a believed pose is),
    registered one after the other onto the model: off the surface (what flatness and relief
    measure) they end up much nearer the truth than they were believed."""
    scene, caster, _ = corner
    rng = np.random.default_rng(5)
    views = [(face, s, t) for face, s in (("wall_a", 1.25), ("wall_b", 0.25)) for t in (0.15, 0.45, 0.75, 1.05)]
    model = LocalModel()
    before, after = [], []
    for k, view in enumerate(views):
        true_pts = local_model(scene, caster, rng, views=[view], dense_m=0.003)
        error = np.eye(4) if k == 0 else perturbation(0.05, 0.0015, true_pts.mean(axis=0), rng)
        fc = model.add(f"f{k}", transform_points(error, true_pts))
        if k:
            normals = estimate_normals(true_pts, 0.015)
            off = lambda T: np.median(np.abs(np.einsum("ij,ij->i", transform_points(T, true_pts) - true_pts, normals)))  # noqa: E731
            before.append(off(error))
            after.append(off(np.array(fc.transform) @ error))
    assert np.median(after) < 0.5 * np.median(before), (before, after)
    assert all(f.constrained >= 3 for f in model.frames[1:]), [f.constrained for f in model.frames]


def test_the_world_lock_weighs_the_site_against_the_calibration():
    centre = np.array([3.0, 1.2, 1.0])
    measured = transform_of_twist(np.array([0.0, 0.0, 0.004, 0.02, 0.0, 0.0]), centre)  # 20 mm, 0.23 deg
    track_mm, track_deg = prior_sigma(RobotSpec())
    assert 0.5 < track_mm < 2.0 and 0.03 < track_deg < 0.1
    kept = fuse(measured, centre, track_mm, track_deg, site_mm=20.0, radius_m=0.8)
    assert pose_error(kept, np.eye(4), centre)[1] < 1e-4  # a calibrated track robot keeps its frame
    mobile = fuse(measured, centre, 100.0, 5.0, site_mm=20.0, radius_m=0.8)
    assert abs(pose_error(mobile, np.eye(4), centre)[1] - 0.02 * 100 ** 2 / (100 ** 2 + 20 ** 2)) < 1e-4
    assert np.allclose(fuse(measured, centre, track_mm, track_deg, 20.0, 0.8, lock="site"), measured)


def test_the_defect_map_has_one_entry_per_physical_defect():
    """Not-flat regions from a flatness map (two bulges beyond 10 mm: two regions with their areas and
    peaks; the same wall flat: none), and a volumetric defect at a screw folded into the screw."""
    from components.registration.defects import DefectMapper
    from schemas.inspection import GeometryReport, SurfaceReport
    from schemas.map import voxel_cloud
    from schemas.registration import Defect

    s, t = np.meshgrid(np.arange(0, 1.0, 0.005) + 0.0025, np.arange(0, 1.0, 0.005) + 0.0025)
    cells = np.column_stack([s.ravel(), np.full(s.size, 1.6), t.ravel()])  # a wall at y = 1.6, normal -y
    bump = lambda cs, ct, r: 18 * np.exp(-((s - cs) ** 2 + (t - ct) ** 2) / (2 * r ** 2))  # noqa: E731
    dev = (bump(0.3, 0.3, 0.06) + bump(0.7, 0.7, 0.05)).ravel()
    surface = SurfaceReport(id="patch_0", normal=(0, -1.0, 0), centroid_m=(0.5, 1.6, 0.5), area_mm2=1e6,
                            not_flat_fraction=0.1, max_deviation_mm=18.0)
    report = GeometryReport(surfaces=[surface])
    mapper = DefectMapper(LocalModel(), np.eye(4), 1.0)
    regions = mapper.not_flat(report, voxel_cloud(cells, dev, field="deviation_mm"), "geometry")
    assert len(regions) == 2 and all(r.kind == "not_flat" and 17 < r.size_mm <= 18 for r in regions)
    for r, (cs, ct, rad) in zip(sorted(regions, key=lambda r: r.position_m[0]), ((0.3, 0.3, 0.06), (0.7, 0.7, 0.05))):
        expected = np.pi * 2 * rad ** 2 * np.log(18 / 10) * 1e6  # the disc where the Gaussian exceeds 10 mm
        assert abs(r.area_mm2 / expected - 1) < 0.1 and abs(r.position_m[0] - cs) < 0.005
        assert abs(r.position_m[1] - (1.6 - 0.0125)) < 0.003  # on the bulge, not on the plane
    assert mapper.not_flat(report, voxel_cloud(cells, 0.2 * dev / 18 * 9, field="deviation_mm"), "geometry") == []
    screw = Defect(id="s0", kind="screw", source="x", position_m=(0.5, 1.597, 0.5), believed_m=(0.5, 1.597, 0.5),
                   position_std_mm=1.0)
    relief = Defect(id="v0", kind="volumetric", source="y", position_m=(0.502, 1.597, 0.5),
                    believed_m=(0.502, 1.597, 0.5), position_std_mm=1.0, size_mm=3.1)
    elsewhere = relief.model_copy(update={"id": "v1", "position_m": (0.8, 1.6, 0.2)})
    merged = mapper.one_per_defect([screw, relief, elsewhere])
    assert [d.id for d in merged] == ["s0", "v1"] and merged[0].size_mm == 3.1


def test_an_anomaly_on_a_bulge_is_placed_at_the_centroid_of_its_points_on_the_wall():
    """A stain 20 cm across on an 18 mm bulge: the truth's centroid is the mean of its
    points on the wall, which lies ~3 mm behind the wall's point at the centroid (the wall curves
    under the stain). Lifting the detector's plane centroid alone lands there; lifting its cells
    lands on the mean."""
    from components.registration.defects import DefectMapper
    import cv2

    from schemas.inspection import AnomalyDetection, AnomalyDetections, SurfaceGrid

    png = lambda a: cv2.imencode(".png", a.astype(np.uint16))[1].tobytes()  # noqa: E731

    bulge = lambda s, t: 0.018 * np.exp(-((s - 0.5) ** 2 + (t - 0.5) ** 2) / (2 * 0.12 ** 2))  # noqa: E731
    s, t = np.meshgrid(np.arange(0, 1.0, 0.003), np.arange(0, 1.0, 0.003))
    wall = np.column_stack([s.ravel(), 1.6 - bulge(s, t).ravel(), t.ravel()])  # y = 1.6, normal -y, bulging out
    model = LocalModel()
    model.add("f0", wall)
    grid = SurfaceGrid(surface="patch_0", origin_m=(0.0, 1.6, 0.0), axis_s=(1.0, 0, 0), axis_t=(0, 0, 1.0),
                       normal=(0, -1.0, 0), mm_per_px=2.0, width_px=500, height_px=500)
    rows, cols = np.mgrid[0:500, 0:500]
    cs, ct = (cols + 0.5) * 0.002, (500 - rows - 0.5) * 0.002
    stain = (cs - 0.5) ** 2 + (ct - 0.5) ** 2 <= 0.1 ** 2
    centroid = grid.world(*np.nonzero(stain)).mean(axis=0)
    a = AnomalyDetection(id="anomaly_00", kind="discoloration", surface="patch_0", label=1,
                         centroid_m=tuple(centroid), area_mm2=float(stain.sum() * 4), length_mm=200, mean_width_mm=150,
                         frames=3, support=1.0)
    dets = AnomalyDetections(grids=[grid], masks_png=[png(stain)],
                             seen_png=[png(np.ones(stain.shape))], anomalies=[a])
    truth = np.column_stack([cs[stain], 1.6 - bulge(cs[stain], ct[stain]), ct[stain]]).mean(axis=0)
    at_centroid = model.onto_surface(centroid, np.array(grid.normal))
    placed = np.array(DefectMapper(model, np.eye(4), 1.0).anomalies(dets, "anomalies")[0].position_m)
    assert np.linalg.norm(at_centroid - truth) > 1.5e-3  # what the test tells apart
    assert np.linalg.norm(placed - truth) < 0.4e-3, (placed - truth) * 1e3


def test_a_screw_is_placed_from_one_sighting_per_frame_clear_of_the_images_border():
    """Seed 11's screw by the inside corner: one frame saw it twice at the image's right edge,
    6-9 mm off across its ray, and the mean of all sightings put it 5.7 mm from the truth. A
    frame's sightings of one head are one measurement (its likeliest circle); those within two
    radii of the border count only when no frame saw the head clear of it."""
    from components.registration.defects import DefectConfig, DefectMapper
    from schemas.inspection import ScrewDetection, ScrewDetections, ScrewFrame, ScrewSighting

    true = np.array([0.5, 1.597, 0.5])

    def sight(cid, px, off_mm, p=0.99):
        return ScrewSighting(capture_id=cid, pixel=px, radius_px=8.0, probability=p,
                             position_m=tuple(true + np.array(off_mm) / 1000))

    def frame(cid, sightings):
        return ScrewFrame(capture_id=cid, width_px=640, height_px=360, candidates=len(sightings), sightings=sightings)

    frames = [frame("a", [sight("a", (320, 180), (0.4, 0, 0))]),
              frame("b", [sight("b", (200, 100), (-0.4, 0, 0.2))]),
              frame("c", [sight("c", (632, 200), (5, 0, -6), 0.97), sight("c", (630, 201), (6, 0, -7.5), 0.99)])]
    dets = ScrewDetections(screws=[ScrewDetection(id="s0", position_m=tuple(true), position_std_mm=1.0,
                                                  probability=0.99, sightings=4, accepted=True)])
    mapper = DefectMapper(LocalModel(), np.eye(4), 1.0, planes=[((0, -1.0, 0), (0.5, 1.6, 0.5))])
    placed = np.array(mapper.screws(dets, frames, "screws")[0].position_m)
    assert np.linalg.norm(placed - true) < 0.5e-3, (placed - true) * 1e3  # the clear frames' mean
    # seen only at the border it still counts, once per frame: that frame's likeliest circle
    alone = np.array(mapper.screws(dets, frames[2:], "screws")[0].position_m)
    assert np.allclose(alone, true + np.array([6, 0, -7.5]) / 1000)
    everything = DefectMapper(LocalModel(), np.eye(4), 1.0, DefectConfig(border_radii=0.0),
                              planes=[((0, -1.0, 0), (0.5, 1.6, 0.5))])
    assert np.linalg.norm(np.array(everything.screws(dets, frames, "screws")[0].position_m) - true) > 1.5e-3


@pytest.mark.parametrize("calibrated", [True, False])
def test_the_registrar_measures_the_geometry_again_through_each_frames_calibrated_pose(calibrated):
    """Two frames of a flat 1.5 x 1.2 m wall, the second one's believed pose 6 mm off the wall
    (an arm origin's error at its posture): through the self-calibration, each frame's points
    moved by the correction at its own joints, the wall is flat again (nothing beyond a 2 mm
    threshold, the largest displacement under a millimetre). The twin, through the believed
    poses: the 6 mm step between the frames is measured as unevenness (the PCA plane tilts into
    it: a fifth of the wall beyond 2 mm, the largest 3 mm)."""
    from types import SimpleNamespace

    from components.registration.node import Registrar
    from schemas.header import Header
    from schemas.planning import Patch, SurfacePatches
    from schemas.site import NominalSurface

    face = NominalSurface(id="wall_a", start_m=(2.1, 1.6), end_m=(3.6, 1.6), height_m=1.2)
    s, t = np.meshgrid(np.arange(0.0, 1.5, 0.004), np.arange(0.0, 1.2, 0.004))
    wall = face.point(s.ravel(), t.ravel()).reshape(-1, 3)
    wall += np.random.default_rng(0).normal(0.0, 0.0003, wall.shape)  # the stereo's noise
    left = wall[:, 0] < 2.85
    off = np.eye(4)
    off[1, 3] = -0.006  # frame b's believed points 6 mm in front of the wall
    node = Registrar.__new__(Registrar)  # the geometry step only: no bus
    node.config = Registrar.Config()
    node.mission = SimpleNamespace(nodes=[SimpleNamespace(name="geometry")],
                                   node=lambda name: SimpleNamespace(config={"threshold_mm": 2.0}))
    node.patches = SurfacePatches(source="fine", patches=[Patch.of_nominal(0, face)], chosen=[0])
    node.views = {"a": wall[left], "b": transform_points(off, wall[~left])}
    node.joints = {"a": [0.0], "b": [1.0]}
    node.log = lambda *args, **kwargs: None
    corrections = {0.0: np.eye(4), 1.0: np.linalg.inv(off)}
    along = SimpleNamespace(calibration=SimpleNamespace(applied=True, correction=lambda q: corrections[q[0]]))
    report, flatness = node._measure_geometry(along if calibrated else None, Header(stamp_ns=0, frame_id="world"))
    (surface,) = report.surfaces
    assert report.registered and len(flatness.data)
    if calibrated:
        assert surface.not_flat_fraction < 0.01 and surface.max_deviation_mm < 1.0, surface
    else:
        assert surface.not_flat_fraction > 0.15 and surface.max_deviation_mm > 2.5, surface  # the plane tilts into the step
