"""The site's control points: surveyed targets on the floor, laid by the scene where the survey
says (give or take its error), rendered by the sim's own ray caster and D415 (noise, exposure,
lens), found by the survey finder at sub-pixel accuracy; a stated point with no target, or one out
of view, is not sighted."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from components.planning.stage import look_at
from components.scene.generator import generate
from components.sim import color, sensors
from components.sim.cameras import D415, CameraUnit
from components.sim.render import Raycaster
from components.survey.targets import FinderConfig, camera_point, find, project
from schemas.scene import SceneSpec
from schemas.site import ControlPoint, SiteSpec

POINTS = [ControlPoint(id="cp_a", position_m=(3.05, 1.15, 0.0005)), ControlPoint(id="cp_b", position_m=(3.4, 1.05, 0.0005))]


@pytest.fixture(scope="module")
def scenes():
    with_targets = generate(SceneSpec(room={"obstacles": 0}, control_points=POINTS), 7)
    without = generate(SceneSpec(room={"obstacles": 0}), 7)
    return with_targets, without


_CASTERS: dict[int, Raycaster] = {}


def _frame(scene, centre, offset, rng, unit):
    eye = np.asarray(centre, float) + np.asarray(offset, float)
    R = look_at(eye, np.asarray(centre, float))
    light = color.random_light(rng, scene.spec.room.origin_m, scene.spec.room.size_m)
    if id(scene) not in _CASTERS:
        _CASTERS[id(scene)] = Raycaster(scene.meshes)
    caster = _CASTERS[id(scene)]
    hits, radiance = caster.render(unit.rays, R, eye, light)
    depth = sensors.d415_depth(hits, radiance, unit, light, rng)
    rgb = color.develop(radiance, color.auto_exposure(radiance, np.isfinite(hits.depth)), rng)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, eye
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), depth, T


def test_the_targets_lie_off_their_stated_centres_by_the_surveys_error_and_nothing_else_moves(scenes):
    scene, plain = scenes
    assert [t.id for t in scene.targets] == ["cp_a", "cp_b"] and plain.targets == []
    off = [np.array(t.center) - np.array(c.position_m) for t, c in zip(scene.targets, POINTS)]
    assert all(0 < np.linalg.norm(d) < 5 * c.sigma_mm / 1000 and d[2] == 0 for d, c in zip(off, POINTS))
    again = generate(SceneSpec(room={"obstacles": 0}, control_points=POINTS), 7)
    assert [t.center for t in again.targets] == [t.center for t in scene.targets]  # the seed's draw
    # the truth of the inspection is the same scene's, targets or not
    assert scene.ground_truth.model_dump() == plain.ground_truth.model_dump()
    assert {o.name for o in scene.meshes.objects} - {o.name for o in plain.meshes.objects} == {"target_cp_a", "target_cp_b"}


@pytest.mark.parametrize("offset", [(0.0, -0.15, 0.45), (0.12, -0.2, 0.5), (0.0, 0.0, 0.7)])
def test_a_target_is_found_to_a_fraction_of_a_millimetre(scenes, offset):
    """Through the unit's true lens (the published calibration is off by a good chessboard
    calibration's error), from 0.45-0.7 m, tilted: the saddle point's ray met with the floor lands
    within 0.5 mm of the target's true centre across the floor (the calibration's error is most
    of it), and the prediction may be pixels off."""
    scene, _ = scenes
    rng = np.random.default_rng(3)
    unit = CameraUnit.build(D415.scaled(0.5), rng, D415.width)
    target = scene.targets[0]
    gray, depth, T = _frame(scene, target.center, offset, rng, unit)
    K, D = unit.published_K, unit.published_D
    predicted = project(np.array(POINTS[0].position_m), T, K, D) + [2.5, -3.0]  # a believed pose mm off
    radius_px = K[0, 0] * target.radius_m / np.linalg.norm(offset)
    hit = find(gray, predicted, radius_px)
    assert hit is not None and hit[1] > 100  # black on white
    q = camera_point(hit[0], depth, K, D, radius_px, FinderConfig().plane_ring)
    world = T[:3, :3] @ q + T[:3, 3]
    error = world - np.array(target.center)
    assert np.hypot(error[0], error[1]) < 0.5e-3, error
    assert abs(error[2]) < 1.5e-3, error  # along the ray: the plane fitted to the stereo depth


def test_with_an_exact_calibration_the_finder_is_exact(scenes):
    scene, _ = scenes
    rng = np.random.default_rng(4)
    unit = CameraUnit.build(D415.scaled(0.5), None, D415.width)
    target = scene.targets[1]
    for offset in [(0.1, -0.1, 0.5), (-0.1, -0.2, 0.45)]:
        gray, depth, T = _frame(scene, target.center, offset, rng, unit)
        K = unit.published_K
        pixel = project(np.array(target.center), T, K, unit.published_D)
        hit = find(gray, pixel + [1.0, 1.5], K[0, 0] * target.radius_m / np.linalg.norm(offset))
        assert hit is not None and np.linalg.norm(hit[0] - pixel) < 0.1, (hit, pixel)


def test_no_target_no_sighting(scenes):
    """The same view of the floor where a control point is stated but no target was laid; and one
    whose predicted pixel is off the image."""
    _, plain = scenes
    rng = np.random.default_rng(5)
    unit = CameraUnit.build(D415.scaled(0.5), rng, D415.width)
    centre = np.array(POINTS[0].position_m)
    gray, depth, T = _frame(plain, centre, (0.0, -0.15, 0.45), rng, unit)
    K = unit.published_K
    radius_px = K[0, 0] * 0.04 / 0.474
    assert find(gray, project(centre, T, K, unit.published_D), radius_px) is None
    assert find(gray, np.array([3.0, 4.0]), radius_px) is None  # at the image's edge: not looked for


def test_control_points_must_lie_on_the_floor_inside_the_site():
    bounds = {"min_m": [-1.0, -1.5, 0.0], "max_m": [6.8, 3.3, 2.9]}
    SiteSpec(bounds=bounds, control_points=POINTS)
    with pytest.raises(ValidationError, match=r"control_points\[0\] \(cp_x\): z 0.4 is not on the floor"):
        SiteSpec(bounds=bounds, control_points=[{"id": "cp_x", "position_m": [3.0, 1.0, 0.4]}])
    with pytest.raises(ValidationError, match=r"control_points\[0\] \(cp_x\): \[9.0, 1.0, 0.0\] is outside bounds"):
        SiteSpec(bounds=bounds, control_points=[{"id": "cp_x", "position_m": [9.0, 1.0, 0.0]}])
    with pytest.raises(ValidationError, match="duplicate ids"):
        SiteSpec(bounds=bounds, control_points=[POINTS[0], POINTS[0]])
