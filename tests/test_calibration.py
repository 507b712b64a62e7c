"""The robot's self-calibration from screw heads seen from several postures: where the believed
poses put a wall point along the wall, before and after; nothing invented for a perfect robot;
nothing estimated from too few screws. Real kinematics (Pinocchio, the project's URDF), the
simulator's own error draw, IK postures of a scan of one wall."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from components.arm.kinematics import Kinematics
from components.registration.calibration import AlongSurface, CalibrationConfig, self_calibrate
from components.registration.masks import moved_masks
from components.robot.origins import Corrected, OriginErrors
from components.sim.robot_errors import draw_errors, real_urdf
from components.sweep.node import look_at_face
from schemas.inspection import AnomalyDetection, AnomalyDetections, SurfaceGrid, mask_png
from schemas.robot import RobotSpec
from schemas.site import NominalSurface

WALL = NominalSurface(id="wall_a", start_m=(2.1, 1.6), end_m=(3.6, 1.6), height_m=1.98)
SCREWS = [WALL.origin + s * WALL.e_s + t * WALL.e_t for s in np.arange(0.1, 1.45, 0.2) for t in np.arange(0.3, 1.85, 0.3)]


def _views(kin: Kinematics) -> list[np.ndarray]:
    """Joint postures of a scan: square tiles at 0.38 m, views turned 20-40 degrees at 0.5-0.6 m, and
    five spots seen with the camera rolled by 90, 180 and 270 degrees (the close scan's calibration
    views)."""
    rng = np.random.default_rng(0)
    poses = [look_at_face(WALL, s, t, 0.38) for s in np.arange(0.15, 1.4, 0.2) for t in np.arange(0.4, 1.7, 0.25)]
    for s, t in [(0.3, 0.6), (1.1, 0.6), (0.3, 1.5), (1.1, 1.5), (0.7, 1.0)]:
        eye, R = look_at_face(WALL, s, t, 0.42)
        poses += [(eye, R @ pin.rpy.rpyToMatrix(0.0, 0.0, np.radians(roll))) for roll in (90, 180, 270)]
    for s, t, yaw, pitch, d in [(0.3, 0.6, 35, 0, 0.5), (0.7, 1.1, -35, 0, 0.5), (1.1, 0.6, 20, 20, 0.6),
                                (0.5, 1.4, -20, -20, 0.6), (1.2, 1.3, 40, 0, 0.5), (0.2, 1.0, 0, 25, 0.55)]:
        eye, R = look_at_face(WALL, s, t, d)
        turn = pin.rpy.rpyToMatrix(np.radians(pitch), np.radians(yaw), 0.0)
        target = WALL.origin + s * WALL.e_s + t * WALL.e_t
        R = R @ turn
        poses.append((target - d * R[:, 2], R))
    out = []
    for eye, R in poses:
        res = kin.ik(pin.SE3(R, eye), "d415_optical", rng=rng)
        if res.ok:
            out.append(res.q)
    return out


@pytest.fixture(scope="module")
def scan():
    kin = Kinematics()
    return kin, _views(kin)


def _sightings(kin, real, views, rng, across_mm=0.3, along_mm=1.5):
    """What the D415 would report: each screw in view, at its true place in the real camera's frame
    (plus the sighting's noise), carried to the world through the believed pose."""
    out, joints = [], {}
    for i, q in enumerate(views):
        cid = f"close_scan_{i:04d}"
        joints[cid] = list(q)
        true, believed = real.fk(q, "d415_optical").homogeneous, kin.fk(q, "d415_optical").homogeneous
        for P in SCREWS:
            x = np.linalg.inv(true) @ np.append(P, 1.0)
            if not (0.2 < x[2] < 1.0 and abs(x[0] / x[2]) < 0.6 and abs(x[1] / x[2]) < 0.35):
                continue
            out.append((cid, _reported(x[:3], believed, rng, across_mm, along_mm)))
    return out, joints


def _reported(x: np.ndarray, believed: np.ndarray, rng, across_mm: float, along_mm: float) -> np.ndarray:
    """A point at ``x`` in the real camera's frame, plus a sighting's noise (across and along its
    ray), carried to the world through the believed pose."""
    ray = x / np.linalg.norm(x)
    noise = rng.normal(0, across_mm / 1000, 3)
    noise += (rng.normal(0, along_mm / 1000) - noise @ ray) * ray
    return (believed @ np.append(x + noise, 1.0))[:3]


def _along_wall_error(kin, real, views, correction=None) -> np.ndarray:
    """Per view, how far along the wall the believed (or corrected) pose puts the wall point
    0.38 m in front of the camera (mm)."""
    out = []
    for q in views:
        true, believed = real.fk(q, "d415_optical").homogeneous, kin.fk(q, "d415_optical").homogeneous
        X = true[:3, 3] + 0.38 * true[:3, 2]
        p = (believed @ np.linalg.inv(true) @ np.append(X, 1.0))[:3]
        if correction is not None:
            C = correction(q)
            p = C[:3, :3] @ p + C[:3, 3]
        e = p - X
        out.append(np.linalg.norm(e - (e @ WALL.normal) * WALL.normal) * 1e3)
    return np.array(out)


def _screws(sightings) -> list[np.ndarray]:
    """The screws as the detector merged them (sightings within 1 cm)."""
    merged: list[list[np.ndarray]] = []
    for _, p in sightings:
        for m in merged:
            if np.linalg.norm(m[0] - p) < 0.01:
                m.append(p)
                break
        else:
            merged.append([p])
    return [np.mean(m, axis=0) for m in merged]


def test_screws_seen_from_several_postures_tell_where_along_the_wall_the_frames_are(scan):
    """Over a dozen robots drawn as the simulator draws them: the frames' error along the wall
    falls by well over a third on average, and no robot is made much worse (what moves every
    posture alike, the track's placement above all, no sighting can tell)."""
    kin, views = scan
    assert len(views) >= 60
    spec = RobotSpec()
    before, after, applied = [], [], []
    for seed in range(12):
        real = Kinematics(xml=real_urdf(draw_errors(spec, seed)))
        sightings, joints = _sightings(kin, real, views, np.random.default_rng(seed))
        cal = self_calibrate(sightings, _screws(sightings), joints, spec)
        assert cal is not None and cal.report.screws >= 30
        assert cal.report.residual_after_mm < cal.report.residual_before_mm
        applied.append(cal.applied)
        if cal.applied:
            kept = cal, sightings, joints
        before.append(_along_wall_error(kin, real, views).mean())
        after.append(_along_wall_error(kin, real, views, cal.correction).mean())
    before, after = np.array(before), np.array(after)
    assert after.mean() < 0.7 * before.mean(), (before.round(2), after.round(2))
    assert np.all(after < before + 0.3), (before.round(2), after.round(2))
    assert sum(applied) >= 9, applied  # the screws left out agree better: the estimate holds beyond its data
    # the along-surface correction of one sighting is its capture's, without the part across the wall
    cal, sightings, joints = kept
    along = AlongSurface(cal, joints, {c: kin.fk(np.array(q), "d415_optical").translation for c, q in joints.items()})
    cid, p = sightings[0]
    C = cal.correction(joints[cid])
    full = C[:3, :3] @ p + C[:3, 3] - p
    shift = along.shift(p, WALL.normal, cid)
    assert abs(shift @ WALL.normal) < 1e-12
    assert np.allclose(shift, full - (full @ WALL.normal) * WALL.normal)
    # a detection blended from named frames moves by their corrections, as weighted, whatever
    # frames' centres are nearest it
    others = sorted(c for c in joints if c != cid)
    a, b = others[0], others[-1]  # the scan's first and last postures
    moved = {c: cal.correction(joints[c])[:3, :3] @ p + cal.correction(joints[c])[:3, 3] - p for c in (a, b)}
    assert np.linalg.norm(moved[a] - moved[b]) > 1e-4  # their corrections differ: the weights matter
    expected = 0.75 * moved[a] + 0.25 * moved[b]
    expected -= (expected @ WALL.normal) * WALL.normal
    assert np.allclose(along.shift(p, WALL.normal, views=[(a, 0.75), (b, 0.25)]), expected, atol=1e-9)
    assert np.allclose(along.shift(p, WALL.normal, views=[("no such frame", 1.0)]), along.shift(p, WALL.normal))


def test_a_perfect_robot_is_not_corrected(scan):
    """The spec says the robot may be off, the robot is not: what the sightings' noise makes of
    it stays a fraction of a millimetre."""
    kin, views = scan
    sightings, joints = _sightings(kin, kin, views, np.random.default_rng(4))
    cal = self_calibrate(sightings, _screws(sightings), joints, RobotSpec())
    assert cal is not None
    assert cal.report.correction_max_mm < 0.35, cal.report.correction_max_mm
    assert _along_wall_error(kin, kin, views, cal.correction).max() < 0.35


@pytest.mark.parametrize("across_mm", [0.3, 2.0])
def test_an_estimate_the_screws_left_out_do_not_confirm_is_not_applied(scan, across_mm):
    """A perfect robot whose sightings are only noise (up to four times what the calibration
    assumes): fitted, the noise always explains a little of itself; on screws left out of the
    fit it explains nothing, so the believed poses are kept and nothing is published to correct."""
    kin, views = scan
    sightings, joints = _sightings(kin, kin, views, np.random.default_rng(4), across_mm=across_mm, along_mm=3.0)
    cal = self_calibrate(sightings, _screws(sightings), joints, RobotSpec())
    r = cal.report
    assert r.residual_after_mm < r.residual_before_mm  # in-sample it always "helps"
    assert r.held_out_after_mm > 0.9 * r.held_out_before_mm
    assert not cal.applied and r.origins == [] and r.correction_max_mm < 1e-6
    assert np.allclose(cal.correction(joints[sightings[0][0]]), np.eye(4))
    assert self_calibrate(sightings, _screws(sightings), joints, RobotSpec(),
                          CalibrationConfig(folds=0)).applied  # unchecked, it would have been


def test_too_few_screws_seen_twice_give_no_calibration(scan):
    kin, views = scan
    real = Kinematics(xml=real_urdf(draw_errors(RobotSpec(), 3)))
    sightings, joints = _sightings(kin, real, views, np.random.default_rng(5))
    screws = _screws(sightings)[:2]
    assert self_calibrate(sightings, screws, joints, RobotSpec()) is None
    assert self_calibrate(sightings, _screws(sightings), joints, RobotSpec.perfect()) is None  # nothing to estimate
    assert self_calibrate(sightings, _screws(sightings), joints, RobotSpec(), CalibrationConfig(enabled=False)) is None


def test_a_published_calibration_corrects_as_the_estimate_does(scan):
    kin, views = scan
    spec = RobotSpec()
    real = Kinematics(xml=real_urdf(draw_errors(spec, 2)))
    sightings, joints = _sightings(kin, real, views, np.random.default_rng(2))
    cal = self_calibrate(sightings, _screws(sightings), joints, spec)
    again = Corrected.of(cal.report)
    for q in views[:5]:
        assert np.abs(again.correction(q) - cal.correction(q)).max() < 1e-9
    assert np.allclose(Corrected(OriginErrors({}), "d415_optical").correction(views[0]), np.eye(4))


def test_an_anomaly_mask_moves_by_the_shift_along_its_surface():
    grid = SurfaceGrid(surface="wall_a", origin_m=(2.1, 1.6, 0.0), axis_s=(1.0, 0.0, 0.0), axis_t=(0.0, 0.0, 1.0),
                       normal=(0.0, -1.0, 0.0), mm_per_px=1.0, width_px=200, height_px=100)
    labels = np.zeros((100, 200), np.uint16)
    labels[40:44, 50:150] = 1  # a crack 4 mm wide along s
    labels[70:90, 20:40] = 2  # a stain the detector rejected
    crack = AnomalyDetection(id="a0", kind="crack", surface="wall_a", label=1, centroid_m=(2.2, 1.6, 0.058),
                             area_mm2=400, length_mm=100, mean_width_mm=4, frames=2, support=1.0)
    stain = crack.model_copy(update={"id": "a1", "label": 2, "kind": "discoloration", "accepted": False})
    dets = AnomalyDetections(grids=[grid], masks_png=[mask_png(labels)], seen_png=[mask_png(np.ones_like(labels, np.uint8))],
                             anomalies=[crack, stain])
    moved = moved_masks(dets, lambda p, n, views: np.array([0.0025, 0.004, -0.002]))  # 2.5 mm along s, 2 mm down
    out = moved.mask(0)
    assert moved.registered and not dets.registered
    rows, cols = np.nonzero(out == 1)
    assert abs(rows.mean() - (41.5 + 2)) < 0.6 and abs(cols.mean() - (99.5 + 2.5)) < 0.6
    assert (out == 1).sum() == pytest.approx(400, rel=0.05)
    assert np.array_equal(out == 2, labels == 2)  # not in the report: left where it was
    assert np.allclose(moved.anomalies[0].centroid_m, (2.2025, 1.604, 0.056))
    unmoved = moved_masks(dets, lambda p, n, views: np.zeros(3))
    assert np.array_equal(unmoved.mask(0), labels)
    # a crack one cell wide running diagonally keeps its cells when moved by a fraction of one
    thin = np.zeros((100, 200), np.uint16)
    thin[np.arange(10, 90), np.arange(30, 110)] = 1
    one = dets.model_copy(update={"masks_png": [mask_png(thin)], "anomalies": [crack]})
    out = moved_masks(one, lambda p, n, views: np.array([0.0004, 0.0, -0.0004])).mask(0)
    assert (out == 1).sum() == 80


def test_a_calibration_view_goes_to_the_screws_not_to_the_anomaly_mosaic():
    """A rolled view's pose error is not its neighbours' (the hand-eye error turns with it): the
    anomaly detector leaves it out of its mosaic; the flag travels from the request to the
    capture the detectors receive."""
    from types import SimpleNamespace

    from components.anomalies.node import AnomalyDetector
    from schemas.capture import Capture
    from schemas.header import Header
    from schemas.robot import CaptureInfo, CaptureRequest

    assert CaptureRequest(capture_id="c", sensors=["d415"], calibration=True).calibration
    info = CaptureInfo(header=Header(stamp_ns=1), capture_id="c", sensors=[], calibration=True)
    assert Capture.assemble(info, {}).calibration
    frame = SimpleNamespace(color=True, depth=True, calibration=True)
    added = []
    node = AnomalyDetector.__new__(AnomalyDetector)  # the capture gate only: no bus
    node.collecting, node.config = True, AnomalyDetector.Config()
    node.pipeline = SimpleNamespace(add=lambda *a: added.append(a))
    node.on_capture(SimpleNamespace(get=lambda sensor: frame, steering=False, laser_cross=False, calibration=True))
    assert not added


CONTROL_POINTS = [np.array([2.5, 1.1, 0.0005]), np.array([3.3, 1.15, 0.0005])]


def _survey_views(kin: Kinematics) -> list[np.ndarray]:
    """Postures looking down at each control point from 0.45-0.55 m, tilted and rolled three ways."""
    from components.planning.stage import look_at

    rng = np.random.default_rng(1)
    out = []
    for C in CONTROL_POINTS:
        for dx, dy, h, roll in [(0.0, -0.15, 0.45, 0), (0.12, -0.2, 0.5, 90), (-0.12, -0.1, 0.55, -90)]:
            eye = C + np.array([dx, dy, h])
            R = look_at(eye, C) @ pin.rpy.rpyToMatrix(0.0, 0.0, np.radians(roll))
            res = kin.ik(pin.SE3(R, eye), "d415_optical", rng=rng)
            if res.ok:
                out.append(res.q)
    return out


def _references(kin, real, views, rng, survey_mm=0.1, across_mm=0.2, along_mm=1.5):
    """The control points as the finder reports them (see ``_sightings``), from their own captures."""
    from components.registration.calibration import Reference

    out, joints = [], {}
    for i, q in enumerate(views):
        cid = f"survey_{i:04d}"
        joints[cid] = list(q)
        true, believed = real.fk(q, "d415_optical").homogeneous, kin.fk(q, "d415_optical").homogeneous
        for k, C in enumerate(CONTROL_POINTS):
            real_C = C + np.append(np.random.default_rng(100 + k).normal(0, survey_mm / 1000, 2), 0.0)
            x = np.linalg.inv(true) @ np.append(real_C, 1.0)
            if not (0.2 < x[2] < 1.0 and abs(x[0] / x[2]) < 0.5 and abs(x[1] / x[2]) < 0.3):
                continue
            out.append(Reference(cid, _reported(x[:3], believed, rng, across_mm, along_mm), C, survey_mm / 1000))
    return out, joints


def test_control_points_tell_where_the_robot_stands_which_screws_cannot(scan):
    """Over eight robots: with two surveyed targets on the floor, each seen from three postures,
    the frames' error along the wall falls far below what the screws alone leave (their common
    part, the track's placement, is now seen), and the held-out check sees it."""
    kin, views = scan
    survey = _survey_views(kin)
    assert len(survey) == 6
    spec = RobotSpec()
    alone, tied, errors = [], [], []
    for seed in range(8):
        real = Kinematics(xml=real_urdf(draw_errors(spec, seed)))
        rng = np.random.default_rng(seed)
        sightings, joints = _sightings(kin, real, views, rng)
        refs, survey_joints = _references(kin, real, survey, rng)
        assert len(refs) == 6
        screws_only = self_calibrate(sightings, _screws(sightings), joints, spec)
        cal = self_calibrate(sightings, _screws(sightings), {**joints, **survey_joints}, spec, references=refs)
        assert cal.report.control_points == 2
        assert cal.report.control_point_error_after_mm < cal.report.control_point_error_mm
        errors.append((cal.report.control_point_error_mm, cal.report.control_point_error_after_mm))
        alone.append(_along_wall_error(kin, real, views, screws_only.correction).mean())
        tied.append(_along_wall_error(kin, real, views, cal.correction).mean() if cal.applied else np.inf)
    alone, tied = np.array(alone), np.array(tied)
    print("screws alone", alone.round(2), "with control points", tied.round(2), "control point error", errors)
    assert np.isfinite(tied).sum() >= 7, tied  # applied: the held-out control point agrees better
    assert np.median(tied) < 0.6 * np.median(alone), (alone.round(2), tied.round(2))
