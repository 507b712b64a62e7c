"""``qam evaluate REPORT GROUND_TRUTH`` on reports made from a scene's own truth: a perfect one
passes, one wrong screw state or one anomaly moved by 3 cm fails it, a malformed one is refused
with a clear message (no traceback)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import qam


@pytest.fixture(scope="module")
def truth_file(tmp_path_factory):
    from components.scene.generator import generate
    from schemas.scene import SceneSpec

    folder = tmp_path_factory.mktemp("truth")
    path = folder / "ground_truth.json"
    path.write_text(generate(SceneSpec(), 5).ground_truth.to_json())
    return path


def _report(tmp_path, truth_file, edit=None):
    data = json.loads(truth_file.read_text())
    data["source"], data["observable"] = "measured", None
    if edit:
        edit(data)
    path = tmp_path / "report.json"
    path.write_text(json.dumps(data))
    return path


def test_a_report_equal_to_the_truth_meets_every_target(tmp_path, truth_file):
    proc = qam("evaluate", str(_report(tmp_path, truth_file)), str(truth_file), timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((tmp_path / "evaluation.json").read_text())
    assert result["passed"] and len(result["rows"]) > 20
    sections = {r["section"] for r in result["rows"]}
    assert sections == {"geometry", "anomalies", "screws"}
    assert "accuracy against the truth" in proc.stdout


def test_a_wrong_screw_state_fails_the_evaluation(tmp_path, truth_file):
    def flip(data):
        loose = next(s for s in data["screws"] if s["state"] == "loose")
        loose["state"] = "ok"
    proc = qam("evaluate", str(_report(tmp_path, truth_file, flip)), str(truth_file), timeout=120)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    failed = json.loads((tmp_path / "evaluation.json").read_text())["failed"]
    assert failed == ["screws: states right (laser-checked)", "screws: loose flagged"]
    assert "Traceback" not in proc.stderr


def test_a_shifted_anomaly_fails_the_evaluation(tmp_path, truth_file):
    def shift(data):
        a = data["anomalies"][0]
        a["centroid_m"] = [a["centroid_m"][0], a["centroid_m"][1], a["centroid_m"][2] + 0.03]
    proc = qam("evaluate", str(_report(tmp_path, truth_file, shift)), str(truth_file), timeout=120)
    assert proc.returncode == 1
    failed = json.loads((tmp_path / "evaluation.json").read_text())["failed"]
    first = json.loads(truth_file.read_text())["anomalies"][0]["id"]
    assert failed == [f"anomalies: {first}: position"], failed


def test_a_malformed_report_is_refused_with_its_name_and_the_field(tmp_path, truth_file):
    bad = _report(tmp_path, truth_file, lambda d: d.pop("surfaces"))
    proc = qam("evaluate", str(bad), str(truth_file), timeout=120)
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "surfaces" in proc.stderr and "Traceback" not in proc.stderr
    proc = qam("evaluate", str(tmp_path / "none.json"), str(truth_file), timeout=120)
    assert proc.returncode == 2 and "no such report" in proc.stderr


def test_a_volumetric_defect_away_from_every_screw_is_counted_false(truth_file):
    """The scene's faces have nothing sharp but the screw heads: a 3-D defect at a head is one of
    them (a loose head's relief, seen obliquely, 12 mm off its centre), one 10 cm away is false
    (named), none passes."""
    from types import SimpleNamespace

    from components.evaluate.table import Targets, volumetric_row
    from schemas.inspection import InspectionReport, VolumetricDefect

    truth = InspectionReport.model_validate_json(truth_file.read_text())
    head = np.array(truth.screws[0].position_m)
    at = VolumetricDefect(id="v_at", surface="wall_a", centroid_m=tuple(head + [0.012, -0.003, 0.002]), area_mm2=34,
                          height_mm=3.1)
    off = VolumetricDefect(id="v_off", surface="wall_a", centroid_m=tuple(head + [0.1, 0.0, 0.0]), area_mm2=12,
                           height_mm=-2.3)
    assert volumetric_row(SimpleNamespace(volumetric=[]), truth, Targets()).passed
    assert volumetric_row(SimpleNamespace(volumetric=[at]), truth, Targets()).passed
    row = volumetric_row(SimpleNamespace(volumetric=[at, off]), truth, Targets())
    assert not row.passed and row.measured == "1" and row.error == "v_off"


def test_a_laser_hit_on_a_not_flat_region_is_judged_against_the_truly_not_flat_surface(tmp_path):
    """Zero on the scene's biggest bulge's crest, the distance to it from a point beside it, and
    none where the face is flat for 6 cm around."""
    from components.evaluate.registration import NotFlatTruth
    from components.scene.generator import generate
    from schemas.scene import SceneSpec

    scene = generate(SceneSpec(), 5)
    scene.export(tmp_path / "scene", observable_poses=0)
    truth = scene.ground_truth
    regions = NotFlatTruth(tmp_path, truth)
    face, centroid, normal, threshold = regions.faces[0]
    s, t = np.meshgrid(np.arange(0.0, face.length_m, 0.005), np.arange(0.0, face.height_m, 0.005))
    points = face.point(s, t).reshape(-1, 3)
    dev = np.abs((points - centroid) @ normal)
    crest = points[np.argmax(dev)]
    assert dev.max() > threshold and regions.distance_mm(crest) == 0.0
    flat = dev < 0.3 * threshold
    far = np.array([p for p in points[flat][::97] if regions.distance_mm(p) is None])
    assert len(far)  # a flat stretch with nothing beyond the threshold within 6 cm
    beyond = points[dev > threshold]
    near = next(p for p in points[dev < threshold][::13] if 0.01 < np.linalg.norm(beyond - p, axis=1).min() < 0.03)
    expected = 1e3 * np.linalg.norm(beyond - near, axis=1).min()
    assert abs(regions.distance_mm(near) - expected) < 3.0, (regions.distance_mm(near), expected)


def test_the_evaluator_counts_a_screw_in_view_only_inside_the_lens_field_and_at_its_size():
    """``evaluate.visibility``: a head 67 deg off the axis is out of view though the D415's
    distortion polynomial folds it to a pixel inside the image; one on the axis is in view. Its
    size in the image is r f / z square on, and shrinks with the square root of the cosine seen
    obliquely (an ellipse of the same area)."""
    import cv2

    from schemas.sensors import CameraCalibration
    from components.evaluate.visibility import _image_radius, in_image

    K = np.array([[462.0, 0, 320], [0, 462.0, 180], [0, 0, 1]])
    D = np.array([-0.028, 0.034, 0.0, 0.0, -0.011])  # the sim's D415 (seed 3's published calibration)
    off = np.array([np.tan(np.radians(67.0)), 0.0, 1.0]) * 0.5
    px, _ = cv2.projectPoints(off.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    assert 0 < px.ravel()[0] < 640  # the fold-over the test is about
    assert list(in_image(np.array([off, [0.0, 0.0, 0.5]]), K, D, 640, 360, 0.08)) == [False, True]
    cal = CameraCalibration.pinhole(640, 360, 462.0, 462.0, 320.0, 180.0)
    T = np.eye(4)
    square = _image_radius(np.array([[0.0, 0.0, 0.5]]), np.array([[0.0, 0.0, -1.0]]), 0.00425, T, cal)[0]
    assert square == pytest.approx(0.00425 * 462 / 0.5, rel=0.02)
    tilted_normal = np.array([[np.sin(np.radians(60)), 0.0, -np.cos(np.radians(60))]])
    tilted = _image_radius(np.array([[0.0, 0.0, 0.5]]), tilted_normal, 0.00425, T, cal)[0]
    assert tilted == pytest.approx(square * np.sqrt(0.5), rel=0.05)


def test_a_screw_the_detector_found_is_judged_even_if_no_frame_had_it_clear_of_the_border(truth_file):
    """``table.screws_expected``: a head some frame had in sight is judged; so is one on an
    inspected face only ever at the frames' borders that the detector found anyway (seed 5's loose
    screw_21: found, flagged, and left out of the loose row), not one on a face the run did not
    inspect; one in an image but never in sight, and not found, is hidden;
    one in no image and not found is not judged by the found row (the evaluator lists it apart,
    "on the inspected faces, in no detector frame")."""
    from components.evaluate.table import screws_expected
    from schemas.inspection import InspectionReport

    truth = InspectionReport.model_validate_json(truth_file.read_text())
    ids = [s.id for s in truth.screws]
    sight, view = np.zeros(len(ids), int), np.zeros(len(ids), int)
    sight[0] = view[0] = 2  # in sight
    view[1] = 1  # in an image, never in sight
    border_found = truth.screws[2]  # in no frame clear of its border, but found
    report = truth.model_copy(update={"screws": [truth.screws[0], border_found.model_copy(
        update={"position_m": tuple(np.add(border_found.position_m, [0.0, 0.0, 0.004]))})]})
    inspected = {border_found.surface}
    seen, hidden = screws_expected(truth, report, sight, view, 0.02, inspected)
    assert seen == {ids[0], ids[2]} and hidden == [ids[1]]
    far = report.model_copy(update={"screws": [truth.screws[0], border_found.model_copy(
        update={"position_m": tuple(np.add(border_found.position_m, [0.0, 0.0, 0.05]))})]})
    assert screws_expected(truth, far, sight, view, 0.02, inspected)[0] == {ids[0]}
    # on a face the run did not inspect (a one-wall sweep's neighbour): judged only when in sight
    assert screws_expected(truth, report, sight, view, 0.02, {"elsewhere"})[0] == {ids[0]}


def test_the_surface_offset_removed_from_a_crack_mask_is_the_one_shift_that_lays_it_on_the_truth():
    from components.evaluate.anomalies import shifted, surface_offset

    truth = np.zeros((60, 80), bool)
    truth[10:50, 20:22] = True  # a crack two cells wide
    truth[5:15, 50:70] = True  # a stain on the same surface
    detected = shifted(truth, 2, -1)  # the believed pose 2 mm low, 1 mm left
    strict = (truth & detected).sum() / (truth | detected).sum()
    assert surface_offset(truth, detected, 5) == (-2, 1)
    moved = shifted(detected, *surface_offset(truth, detected, 5))
    assert (moved == truth).all() and strict < 0.7
    # beyond the search the offset is not found, and an empty side is no offset
    assert surface_offset(truth, shifted(truth, 8, 0), 5) != (-8, 0)
    assert surface_offset(truth, np.zeros_like(truth), 5) == (0, 0)


def test_what_a_strict_mask_iou_asks_is_measured_on_the_truth_moved_one_millimetre():
    from components.evaluate.anomalies import perfect_iou

    crack = np.zeros((60, 80), bool)
    crack[10:50, 20:24] = True  # 4 mm wide, 40 long, 1 mm cells
    # across: 3 of 5 columns shared (0.6); along: 39 of 41 rows (0.95)
    assert perfect_iou(crack, 1.0) == pytest.approx((0.6 * 2 + 39 / 41 * 2) / 4)
    stain = np.zeros((200, 200), bool)
    stain[20:180, 20:180] = True  # 160 mm square: a millimetre costs it little
    assert perfect_iou(stain, 1.0) > 0.98 > perfect_iou(crack, 1.0)
    # half-millimetre cells: the move is two cells, the same millimetre
    fine = np.kron(crack, np.ones((2, 2), bool))
    assert perfect_iou(fine, 0.5) == pytest.approx(perfect_iou(crack, 1.0))


def test_an_anomaly_the_d415_can_see_from_no_sampled_pose_is_named_not_counted_as_unseen(tmp_path):
    """The unseen-anomalies row counts what the inspection could have looked at: one hidden from the
    D415 at every pose the scene's observable surface sampled (behind a box) is named, not counted;
    one the D415 could see is counted; without the observable surface nothing is excused."""
    from components.evaluate.table import unseen_anomalies_row
    from components.scene.surfaces import Face

    face = Face("wall_a", np.array([2.0, 1.6, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                np.array([0, -1.0, 0]), 1.0, 1.0)
    labels = np.zeros((1000, 1000), np.uint8)  # 1 mm pixels, row 0 at the top
    labels[880:900, 100:300] = 1  # crack_a: low, left (behind the box)
    labels[100:120, 600:800] = 2  # crack_b: high, right
    faces = [(face, labels, {"crack_a": 1, "crack_b": 2}, 1.0)]
    s, t = np.meshgrid(np.arange(0.01, 1.0, 0.02), np.arange(0.01, 1.0, 0.02))
    surfels = face.point(s, t).reshape(-1, 3)
    behind_box = (surfels[:, 0] < 2.4) & (surfels[:, 2] < 0.3)
    (tmp_path / "scene").mkdir()
    unseen = [{"truth": "crack_a", "seen": 0.0}, {"truth": "crack_b", "seen": 0.2}]
    assert not unseen_anomalies_row(tmp_path, faces, unseen).passed  # no observable surface: both count
    np.savez(tmp_path / "scene" / "observable.npz", points=surfels, normals=np.tile([0, -1.0, 0], (len(surfels), 1)),
             area_m2=np.full(len(surfels), 4e-4), object_index=np.zeros(len(surfels), int), names=np.array(["wall_a"]),
             observable_kinect=np.ones(len(surfels), bool), observable_d415=~behind_box)
    row = unseen_anomalies_row(tmp_path, faces, unseen)
    assert row.measured == "1" and not row.passed
    assert row.error.startswith("crack_b (20% seen)") and "hidden from the D415" in row.error and "crack_a (0%" in row.error
    row = unseen_anomalies_row(tmp_path, faces, unseen[:1])
    assert row.measured == "0" and row.passed
