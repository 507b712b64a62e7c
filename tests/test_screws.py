"""The screw detector (components/screws): Hough proposals, the Xception-style CNN and its
training, merging across views; on crops and frames the simulator renders of scenes whose seeds
were never used in training (components/sim/screw_dataset.TRAIN_SEEDS / VALIDATION_SEEDS)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from components.screws.hough import HoughConfig, propose, radius_range
from components.screws.model import WEIGHTS_DIR, DownBlock, MiddleBlock, SeparableConv, XceptionMini, load
from components.sim import screw_dataset
from components.sim.screw_dataset import TRAIN_SEEDS, VALIDATION_SEEDS

UNSEEN = (20_001, 20_002, 20_003)  # scene seeds of this test only
assert not set(UNSEEN) & set(TRAIN_SEEDS + VALIDATION_SEEDS)


def test_hough_proposes_circles_in_the_papers_radius_range():
    assert radius_range(720, HoughConfig()) == (5, 75) and radius_range(360, HoughConfig()) == (2, 30)
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(200, 3, (360, 640, 3)), 0, 255).astype(np.uint8)
    centres = [(100, 100), (300, 200), (500, 80)]
    for c in centres:
        cv2.circle(img, c, 4, (90, 90, 95), -1, lineType=cv2.LINE_AA)
    found = propose(img)
    for c in centres:
        assert np.min(np.hypot(found[:, 0] - c[0], found[:, 1] - c[1])) < 1.5


def test_the_network_has_xceptions_entry_middle_and_exit_flows():
    m = XceptionMini()
    assert any(isinstance(b, DownBlock) for b in m.entry) and any(isinstance(b, DownBlock) for b in m.exit)
    assert len(m.middle) >= 2 and all(isinstance(b, MiddleBlock) for b in m.middle)
    depthwise = [c for c in m.modules() if isinstance(c, torch.nn.Conv2d) and c.groups == c.in_channels > 1]
    assert len(depthwise) == sum(isinstance(c, SeparableConv) for c in m.modules()) >= 10
    x = torch.randn(3, 3, 32, 32)
    block = m.middle[0]
    z = torch.randn(1, 96, 4, 4)
    assert torch.allclose(block(z), block.body(z) + z)  # identity skip
    assert m(x).shape == (3, 2)


def test_training_runs_a_few_steps_its_loss_falls_and_it_is_deterministic(tmp_path):
    from components.screws.train import TrainConfig, train

    data = screw_dataset.build([TRAIN_SEEDS[0]], 6, 5)
    assert data["y"].sum() >= 10 and (data["y"] == 0).sum() >= 30
    config = TrainConfig(epochs=40, max_steps=40, batch=32, lr=3e-3, threads=1, out=tmp_path / "a")  # the other core: the other test worker
    first = train(config, data, data, log=lambda m: None)
    losses = first["losses"]
    assert len(losses) == 40 and np.mean(losses[-8:]) < 0.6 * np.mean(losses[:8])
    card = json.loads((tmp_path / "a" / "card.json").read_text())
    assert card["training"]["steps"] == 40 and card["held_out"]["confusion"]["matrix"]
    again = train(config.model_copy(update={"out": tmp_path / "b"}), data, data, log=lambda m: None)
    assert again["losses"] == losses
    a, b = (torch.load(tmp_path / d / "screw_cnn.pt", weights_only=True) for d in ("a", "b"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_qam_train_screws_writes_weights_and_a_card(tmp_path):
    from conftest import qam

    proc = qam("train", "screws", "--scenes", "1", "--views", "3", "--steps", "4", "--epochs", "10", "--threads", "1",
               "--out", str(tmp_path), "--cache", "", timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    card = json.loads((tmp_path / "card.json").read_text())
    assert card["training"]["steps"] == 4 and card["data"]["train_scene_seeds"] == [TRAIN_SEEDS[0]]
    assert card["data"]["hard_negatives"] == 4.0 and screw_dataset.scene_spec(4.0).distractors.specks == 40
    assert load(tmp_path / "screw_cnn.pt") is not None and "held-out accuracy" in proc.stderr


def test_the_shipped_cnn_is_accurate_on_crops_of_scenes_it_never_saw():
    from components.screws.train import evaluate

    card = json.loads((WEIGHTS_DIR / "card.json").read_text())
    assert set(card["data"]["train_scene_seeds"]).isdisjoint(UNSEEN)
    assert card["held_out"]["accuracy"] >= 0.98
    data = screw_dataset.build([UNSEEN[0]], 30, 123)
    assert data["y"].sum() >= 60 and (data["kind"] == screw_dataset.KINDS.index("nail")).sum() >= 10
    result = evaluate(load(), data)
    assert result["accuracy"] >= 0.98, result
    assert result["recall_screw"] >= 0.97, result  # the misses are jittered, off-centre crops: the scene test below finds every screw


def _scan(seed: int, spec_update: dict | None = None, standoff: float = 0.5, faces=("wall_b",)):
    """Square views tiling the faces at the standoff (footprint overlap ~20 %), detector and
    merger on each, from the true pose (the believed-pose case is the mission's)."""
    from components.planning.stage import look_at
    from components.scene.generator import generate
    from components.screws.detect import FrameDetector
    from components.screws.merge import ScrewMerger
    from components.sim.cameras import D415, CameraUnit
    from components.sim.render import Raycaster
    from schemas.scene import SceneSpec

    scene = generate(SceneSpec(**(spec_update or {})), seed)
    caster = Raycaster(scene.meshes)
    rng = np.random.default_rng(seed)
    unit = CameraUnit.build(D415.scaled(0.5), rng, D415.width)
    detector, merger = FrameDetector(), ScrewMerger()
    for face in (f for f in scene.faces if f.id in faces):
        columns = np.unique(np.minimum(np.arange(0.25, face.length_m + 0.25, 0.5), face.length_m - 0.25))
        for s in columns:
            for t in np.arange(0.15, face.height_m, 0.3):
                target = face.point(s, t)
                eye = target + standoff * face.normal
                R = look_at(eye, target)
                rgb, depth, _ = screw_dataset.render_d415(scene, caster, unit, eye, R, rng)
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R, eye
                _, sightings = detector.detect(f"{face.id}_{s:.2f}_{t:.2f}", rgb, depth, unit.published_K,
                                               unit.published_D, T)
                merger.add(sightings)
    return [s for s in scene.ground_truth.screws if s.surface in faces], scene, [d for d in merger.detections() if d.accepted]


def test_every_screw_of_an_unseen_scene_is_found_and_nothing_else():
    screws, scene, found = _scan(UNSEEN[1])
    truth = np.array([s.position_m for s in screws])
    assert len(truth) >= 10
    got = np.array([d.position_m for d in found]).reshape(-1, 3)
    d = np.linalg.norm(truth[:, None] - got[None], axis=2)
    matched = d.min(axis=1) < 0.01
    assert matched.mean() >= 0.99, f"missed {[s.id for s, m in zip(screws, matched) if not m]}"
    false = d.min(axis=0) >= 0.01
    assert not false.any(), f"false screws at {got[false].round(3).tolist()}"


def test_a_wall_without_screws_yields_none_though_its_nails_specks_and_holes_remain():
    screws, scene, found = _scan(UNSEEN[2], {"screws": {"count": 0, "loose": 0}})
    assert not scene.ground_truth.screws and sum(d.face == "wall_b" for d in scene.distractors) >= 4
    assert found == []


def test_the_laser_tells_loose_recessed_and_ok_on_a_sloping_wall():
    from components.screws.laser import beam_point, protrusion_mm, standing_out, state
    from schemas.robot import LaserRanges

    n = np.array([0.0, -1.0, 0.0])
    slope = np.array([0.0, -0.08, 0.0])  # the wall leans 8 cm per metre along x here (a bulge's flank)
    board = lambda x: np.array([x, 1.6, 1.0]) + x * slope  # noqa: E731
    for true_mm, expected in ((3.2, "loose"), (-1.4, "recessed"), (0.3, "ok"), (0.0, "ok")):
        head = board(0.0) + true_mm * 1e-3 * n
        beside = [board(-0.015), board(0.015)]
        p = protrusion_mm(head, beside, n)
        assert p == pytest.approx(true_mm, abs=1e-6)
        assert state(p, 1.5, -0.6) == expected
    # several readings around a head: the one standing out from the board is the head's. A loose
    # head the centre's beam missed (it read the board) is still loose; a recessed one read in its
    # dimple's flank still recessed; an ok one keeps its centre's reading whatever the noise around
    beside = [board(-0.015), board(0.015)]
    on = lambda mm, x=0.0: board(x) + mm * 1e-3 * n  # noqa: E731
    k, p = standing_out([on(0.0), on(3.2, 0.0025), on(0.0, -0.0025)], beside, n)
    assert (k, state(p, 1.5, -0.6)) == (1, "loose") and p == pytest.approx(3.2, abs=0.21)  # the slope over 2.5 mm
    k, p = standing_out([on(-0.3), on(-1.4, 0.0025), on(-0.5, -0.0025)], beside, n)
    assert (k, state(p, 1.5, -0.6)) == (1, "recessed")
    k, p = standing_out([on(-1.4), on(-0.5, 0.0025), on(-1.3, -0.0025)], beside, n)
    assert (k, state(p, 1.5, -0.6)) == (0, "recessed")  # the centre on it, another on the flank
    k, p = standing_out([on(0.3), on(-0.15, 0.0025), on(0.0, -0.0025), on(0.6, 0.001)], beside, n)
    assert (k, p) == (0, pytest.approx(0.3))  # within the finder's noise of the centre: the centre's
    assert standing_out([on(0.3)], beside, n)[1] == pytest.approx(0.3)  # one reading: the paper's
    ranges = LaserRanges(names=["lrf_0", "lrf_1"], distances_m=[0.25, 0.0], origins_m=[(1, 1, 1), (0, 0, 0)],
                         directions=[(0, 1, 0), (0, 1, 0)])
    assert np.allclose(beam_point(ranges, "lrf_0"), [1, 1.25, 1]) and beam_point(ranges, "lrf_1") is None


def test_sightings_of_one_screw_merge_and_a_mark_seen_mostly_as_not_a_screw_is_dropped():
    from components.screws.merge import ScrewMerger
    from schemas.inspection import ScrewSighting

    def seen(cap, p, prob):
        return ScrewSighting(capture_id=cap, pixel=(0, 0), radius_px=3, probability=prob, position_m=p)

    m = ScrewMerger(merge_m=0.015, threshold=0.5)
    m.add([seen("a", (2.0, 1.6, 1.0), 0.97), seen("a", (2.4, 1.6, 1.0), 0.9), seen("a", (2.8, 1.6, 1.0), 0.8)])
    m.add([seen("b", (2.003, 1.601, 1.002), 0.95), seen("b", (2.8, 1.6, 1.001), 0.1), seen("b", (3.0, 1.6, 1.0), 0.4)])
    m.add([seen("c", (2.8, 1.599, 1.0), 0.15), seen("c", (2.4, 1.6, 1.0), 0.92)])
    d = m.detections()
    assert [x.sightings for x in d] == [2, 2, 3, 1]
    assert np.allclose(d[0].position_m, (2.0015, 1.6005, 1.001)) and d[0].position_std_mm < 3
    assert [x.accepted for x in d] == [True, True, False, False]  # (0.8 + 0.1 + 0.15) / 3 < 0.5
    assert [x.id for x in d] == ["screw_det_000", "screw_det_001", "screw_det_002", "screw_det_003"]


def corner_checker(wall_a_y: float, wall_b_x: float):
    """A screw checker without a bus (its planner's geometry only) that knows the mockup's two walls
    as patches, wall_a's plane at y = ``wall_a_y``, wall_b's at x = ``wall_b_x``."""
    from components.screws.checker import ScrewChecker
    from schemas.planning import Patch

    wall_a = Patch(id=0, normal=(0.0, -1.0, 0.0), d=wall_a_y, centroid_m=(2.8, wall_a_y, 1.3), axis_u=(1.0, 0.0, 0.0),
                   axis_v=(0.0, 0.0, 1.0), extent_u_m=(-0.8, 0.8), extent_v_m=(-1.3, 1.3), area_m2=4.2, points=0,
                   vertical=True)
    wall_b = Patch(id=1, normal=(-1.0, 0.0, 0.0), d=wall_b_x, centroid_m=(wall_b_x, 1.1, 1.3), axis_u=(0.0, 1.0, 0.0),
                   axis_v=(0.0, 0.0, 1.0), extent_u_m=(-0.49, 0.49), extent_v_m=(-1.3, 1.3), area_m2=2.5, points=0,
                   vertical=True)
    checker = ScrewChecker.__new__(ScrewChecker)
    checker.config = ScrewChecker.Config()
    checker.all_patches, checker.patches = [wall_a, wall_b], [wall_a, wall_b]
    return checker, wall_a, wall_b


def test_a_screw_by_an_inside_corner_is_measured_against_the_wall_its_cameras_faced():
    """The fine map's planes stand up to 15 mm off the real walls, so a screw 15 mm from an inside
    corner is about as near both (seeds 7 and 11: ok screws on wall_b read along wall_a's normal,
    grazing their own wall, came out loose). When two planes are about as near, the wall is the one
    facing the cameras that saw the screw; when one is clearly nearer, or no camera is known, the
    nearest plane."""
    from components.screws.merge import ScrewMerger
    from schemas.inspection import ScrewSighting

    # both planes as the fine map put them on seed 7: wall_a 15 mm, wall_b 13 mm behind the real walls
    checker, wall_a, wall_b = corner_checker(1.6107, 3.6125)
    on_b = (3.5996, 1.5987, 1.83)  # 12 mm from wall_a's plane, 13 mm from wall_b's: nearer wall_a's

    def seen(camera):
        return ScrewSighting(capture_id="c", pixel=(0, 0), radius_px=3, probability=0.9, position_m=on_b,
                             camera_m=camera)

    def detection(*cameras):
        merger = ScrewMerger()
        merger.add([seen(c) for c in cameras])
        return merger.detections()[0]

    from_b = detection((3.2, 1.45, 1.8), (3.2, 1.3, 1.9))  # wall_b's close-scan tiles, ~40 cm off it
    rays = [np.subtract(c, on_b) / np.linalg.norm(np.subtract(c, on_b)) for c in ((3.2, 1.45, 1.8), (3.2, 1.3, 1.9))]
    assert np.allclose(from_b.seen_from, np.mean(rays, 0) / np.linalg.norm(np.mean(rays, 0)))
    assert checker._wall_at(from_b).id == wall_b.id
    assert checker._wall_at(detection((3.55, 1.2, 1.8))).id == wall_a.id  # seen from wall_a's side
    assert checker._wall_at(detection(None)).id == wall_a.id  # no camera known: the nearest plane
    # seed 13's screw_18 on wall_a, 2 cm from the corner: 5 mm from wall_a's plane, 27 mm from wall_b's,
    # seen at 45 deg from both sides (facing wall_b's normal a little more): the nearest plane, clearly
    merger = ScrewMerger()
    on_a = (3.58, 1.6059, 0.71)
    merger.add([ScrewSighting(capture_id="c", pixel=(0, 0), radius_px=3, probability=0.9, position_m=on_a,
                              camera_m=tuple(np.add(on_a, (-0.3, -0.27, -0.02))))])
    diagonal = merger.detections()[0]
    assert abs(np.dot(diagonal.seen_from, wall_b.normal)) > abs(np.dot(diagonal.seen_from, wall_a.normal))
    assert checker._wall_at(diagonal).id == wall_a.id
    checker.patches = [wall_a]  # wall_b not known: the one there is
    assert checker._wall_at(from_b).id == wall_a.id


def test_a_screw_by_an_inside_corner_is_read_up_and_down_the_wall_not_across_the_corner():
    """Board readings go along the wall, but for a screw 14 mm from an inside corner one of them
    would land on the corner (seed 3's screw_22 and _23 read recessed so), and so for one whose
    reading comes within 3 cm of the other wall's patch: they go up and down the wall instead; the
    same screw mid-wall, or with no other surface known, reads along it."""
    from schemas.planning import Patch

    checker, wall_a, wall_b = corner_checker(1.594, 3.6)
    by_the_corner, mid_wall = np.array([3.6, 1.58, 0.71]), np.array([3.6, 1.1, 0.71])
    assert np.allclose(checker._beside_axis(by_the_corner, wall_b), wall_b.axis_v)
    assert np.allclose(checker._beside_axis(mid_wall, wall_b), wall_b.axis_u)
    # a reading 14 mm from the other wall's patch is too near: the patch can stand a fine voxel off
    # the real wall (seed 7's screw_18 read one board point on wall_b so)
    assert np.allclose(checker._beside_axis(np.array([3.6, 1.565, 0.71]), wall_b), wall_b.axis_v)
    # a face turned away from the wall's side (the back of wall_a, askew) does not count, however near
    back = Patch(id=2, normal=(0.24, 0.97, 0.0), d=0.0, centroid_m=(3.6, 1.58, 0.71), axis_u=(0.97, -0.24, 0.0),
                 axis_v=(0.0, 0.0, 1.0), extent_u_m=(-0.3, 0.3), extent_v_m=(-0.5, 0.5), area_m2=0.3, points=0,
                 vertical=True)
    checker.all_patches = [wall_a, wall_b, back]
    assert np.allclose(checker._beside_axis(by_the_corner, wall_b), wall_b.axis_v)
    checker.all_patches = [wall_a, wall_b]
    # read up and down, its views still turn along the wall when the square one is blocked (seed 7's
    # loose screw_20 by the corner: with the turn taken about the reading axis it was never checked)
    from components.planning.stage import oblique_eye
    from schemas.inspection import ScrewDetection

    checker.checked = [ScrewDetection(id="s", position_m=tuple(by_the_corner), position_std_mm=0, probability=1,
                                      sightings=1, accepted=True)]
    checker.record = []
    head, *around, left, right = checker._views(0, wall_b)
    assert np.allclose(left.extra["target"] - by_the_corner, -0.015 * np.array(wall_b.axis_v))
    assert all(np.allclose(v.extra["u"], wall_b.axis_u) for v in (head, *around, left, right))
    # the head is read around its centre too, along the reading axis and across it, on the wall
    spots = np.array([v.extra["target"] - by_the_corner for v in around])
    assert np.allclose(np.abs(spots @ np.array(wall_b.axis_v)), [0.0025, 0.0025, 0, 0])
    assert np.allclose(np.abs(spots @ np.array(wall_b.axis_u)), [0, 0, 0.0025, 0.0025])
    assert np.allclose(spots @ np.array(wall_b.normal), 0)
    turned = oblique_eye(head.extra["target"], head.extra["normal"], head.extra["u"], 0.3, 40, 0) - by_the_corner
    assert abs(turned @ np.array(wall_b.axis_u)) == pytest.approx(0.3 * np.sin(np.radians(40)))
    assert abs(turned[2]) < 1e-9  # along the wall, not up it
    checker.all_patches = checker.patches = [wall_b]
    assert np.allclose(checker._beside_axis(by_the_corner, wall_b), wall_b.axis_u)
    # the distance to a patch is to its rectangle, not its infinite plane
    assert wall_a.distance_m([[3.6, 1.58, 0.71]])[0] == pytest.approx(0.014, abs=1e-9)
    assert wall_a.distance_m([[4.0, 1.594, 0.71]])[0] == pytest.approx(0.4, abs=1e-9)
