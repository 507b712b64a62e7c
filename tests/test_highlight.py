"""The laser cross as the D415 sees it: the sim draws the module's two lines where they meet the
wall, ``highlight.cross`` finds their crossing to a pixel, and finds nothing without the laser."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from components.highlight.cross import dark_centroid, find_cross, on_wall
from components.scene.generator import generate
from components.sim import color, laser_light, sensors
from components.sim.cameras import D415, CameraUnit
from components.sim.render import Raycaster
from components.sweep.node import look_at_face
from schemas.scene import SceneSpec
from schemas.site import NominalSurface

WALL_B = NominalSurface(id="wall_b", start_m=(3.6, 1.6), end_m=(3.6, 0.855), height_m=1.98)
WALL_A = NominalSurface(id="wall_a", start_m=(2.1, 1.6), end_m=(3.6, 1.6), height_m=1.98)


@pytest.fixture(scope="module")
def wall():
    scene = generate(SceneSpec(room={"obstacles": 0}), 7)
    return scene, Raycaster(scene.meshes), CameraUnit.build(D415.scaled(0.5), np.random.default_rng(1), D415.width)


# the module beside the camera as on the kit (12 cm one way, 7.5 the other), turned a little off
# parallel and rolled; the spots: mid-wall, at the foot, over the stain (brown, not red), and 1.5 cm
# from wall_a's free end
@pytest.mark.parametrize("face, s, t", [(WALL_B, 0.40, 1.20), (WALL_B, 0.30, 0.20), (WALL_B, 0.19, 0.25),
                                        (WALL_A, 0.05, 0.7)])
def test_the_cross_the_sim_draws_is_found_where_the_beam_meets_the_wall(wall, face, s, t):
    scene, caster, unit = wall
    rng = np.random.default_rng(3)
    eye, R = look_at_face(face, s, t, 0.35)
    module_R = R @ cv2.Rodrigues(np.array([0.03, -0.05, 0.4]))[0]
    module_o = eye + R @ np.array([-0.02, -0.03, 0.01])
    light = color.random_light(rng, scene.spec.room.origin_m, scene.spec.room.size_m)
    hits, radiance = caster.render(unit.rays, R, eye, light)
    exposure = color.auto_exposure(radiance, np.isfinite(hits.depth))
    dark = color.develop(radiance, exposure, rng)
    lit = color.develop(laser_light.add_cross(radiance, hits, module_R, module_o, caster), exposure, rng)
    assert find_cross(dark) is None  # the wall, its stain and screws: no cross without the laser
    hit, _, _ = sensors.laser_hit(caster, module_o, module_R[:, 2])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = R, eye
    found = find_cross(lit)
    assert found is not None
    # the crossing's ray meets the wall where the beam does (pixel (0, 0)'s centre at (0, 0): OpenCV's convention)
    normal = np.array([-1.0, 0.0, 0.0]) if face is WALL_B else np.array([0.0, -1.0, 0.0])
    spot = on_wall(found, unit.true_K, np.zeros(5), pose, hit, normal)
    assert np.linalg.norm(spot - hit) < 0.4e-3, (spot, hit)


def _lines(segments) -> np.ndarray:
    img = np.full((360, 640, 3), (95, 95, 100), np.uint8)
    for a, b in segments:
        cv2.line(img, a, b, (250, 90, 80), 2)
    return img


def test_a_cross_whose_fan_passed_the_boards_end_is_found_where_its_lines_really_meet():
    """Seed 11's highlight of the screws 2 cm from wall_a's free end (the frame as recorded): the
    cross sits at the image's foot, where the horizontal line and the vertical line's short lower
    part meet on the board; the vertical fan's upper part passed the board's end and lit the room
    metres away, 133 px to the side. That far part is the strongest line; its crossing with the
    horizontal one is no cross (the servo aimed 67 mm off)."""
    far, horizontal, lower = ((344, 0), (344, 178)), ((200, 343), (639, 343)), ((477, 315), (477, 359))
    found = find_cross(_lines([far, horizontal, lower]))
    assert found is not None and np.linalg.norm(found - [477, 343]) < 1.5, found
    assert find_cross(_lines([far, horizontal])) is None  # two lines that do not meet: no cross


def test_a_cross_by_an_inside_corner_is_found_where_the_line_on_the_heads_wall_meets_the_other():
    """Seed 5's highlight of screw_23, 2 cm from the inside corner (the frame as recorded): seen at
    yaw 40 deg, the horizontal line bends at the corner 15 px left of the vertical one; its part on
    the other wall, produced, meets the vertical line 9 px above the cross, and through the
    vertical line's own pixels it seemed to reach it: the servo put that point on the head and
    the laser hit 10.6 mm below it."""
    vertical, other_wall, heads_wall = ((429, 200), (429, 359)), ((200, 377), (414, 290)), ((414, 290), (560, 316))
    found = find_cross(_lines([vertical, other_wall, heads_wall]))
    crossing_y = 290 + (429 - 414) * 26 / 146
    assert found is not None and np.linalg.norm(found - [429, crossing_y]) < 1.5, found
    # seed 5's screw_17 (on the other wall, same corner): the bend 11 px past the crossing, the line's
    # long part beyond it the strongest; produced back, it met the vertical line 5 px high
    upper, lower = ((428, 200), (428, 283)), ((428, 293), (428, 359))
    found = find_cross(_lines([upper, lower, ((300, 335), (439, 290)), ((439, 290), (639, 333))]))
    assert found is not None and np.linalg.norm(found - [428, 290 + 11 * 45 / 139]) < 1.5, found
    # the cross on the other wall, the bend 40 px past it: found where it is
    found = find_cross(_lines([vertical, ((330, 322), (469, 290)), ((469, 290), (639, 330))]))
    assert found is not None and np.linalg.norm(found - [429, 322 - 99 * 32 / 139]) < 1.5, found


def test_a_dark_heads_centre_is_found_to_a_fraction_of_a_pixel_from_a_rough_guess():
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:60, 0:60]
    centre = np.array([31.3, 27.6])
    img = 150 + rng.normal(0, 2, (60, 60))
    img[np.hypot(u - centre[0], v - centre[1]) <= 5.0] = 60
    img = cv2.GaussianBlur(img, (3, 3), 0).astype(np.uint8)
    got = dark_centroid(img, centre + [2.0, -2.0], 5.0)  # the Hough centre, 3 px off
    assert np.linalg.norm(got - centre) < 0.3
    assert np.allclose(dark_centroid(np.full((60, 60), 150, np.uint8), centre, 5.0), centre)  # no head: as given



def test_a_head_by_an_inside_corner_is_centred_on_itself_though_the_other_wall_is_bright():
    """Recorded on seed 7 (highlight_0021, screw_17 2 cm from the inside corner, seen from 40 deg):
    the board at 80 grey levels, the other wall at 150 from 10 px right of the head, the corner's
    edge a dark column between. The ring's plain std (32) left no pixel dark enough and the Hough
    centre, 2.5 px towards the corner, was kept: the beam landed 5.9 mm from the head."""
    rng = np.random.default_rng(1)
    gray = 80 + rng.normal(0, 1.5, (120, 160))
    ys, xs = np.mgrid[0:120, 0:160]
    head = np.array([79.0, 60.0])
    gray[np.hypot(xs - head[0], ys - head[1]) <= 2.6] = 25
    gray[:, 88] = 44  # the corner's edge
    gray[:, 89:] = 150 + rng.normal(0, 2.5, (120, 71))  # the other wall
    gray = gray.clip(0, 255).astype(np.uint8)
    found = dark_centroid(gray, head + [2.5, 0.5], 4.6)
    assert np.linalg.norm(found - head) < 0.4, found


def test_a_head_by_the_images_border_is_centred_on_itself_not_on_the_dark_rows_beside_it():
    """Recorded on seed 3 (s3n, highlight_0005): a stray red pixel on the head, painted out,
    left a Hough circle twice the head's size, whose centroid took in the image's dark bottom
    rows: the head 10 px (7 mm) low, and the servo put the cross 10.6 mm from it. Only the dark
    blob nearest the circle's centre counts."""
    rng = np.random.default_rng(0)
    gray = (107 + rng.normal(0, 1.5, (360, 640))).clip(0, 255).astype(np.uint8)
    ys, xs = np.mgrid[0:360, 0:640]
    gray[np.hypot(xs - 476.0, ys - 337.0) <= 4.5] = 40
    gray[357:] = 37  # the dark rows at the bottom of the D415's image
    found = dark_centroid(gray, np.array([478.5, 343.5]), 10.2)
    assert np.linalg.norm(found - [476.0, 337.0]) < 0.5, found
    alone = dark_centroid(gray[:350], np.array([478.5, 343.5]), 10.2)  # without the rows: the same
    assert np.linalg.norm(found - alone) < 1e-9


def test_an_anomaly_is_servoed_onto_where_its_own_frame_placed_it_else_through_the_calibrated_pose():
    """A crack the frame with the module off could not place: the cross the D415 sees is carried
    onto the wall through the D415 pose the registrar's self-calibration gives, and the module
    moved by what separates it from the registered place; without a calibration the aim stays the
    belief's. One it placed: the cross is held against that place, through the believed pose."""
    from types import SimpleNamespace

    import pinocchio as pin

    from components.highlight.node import Highlighter
    from schemas.planning import View

    img = _lines([((0, 180), (640, 180)), ((320, 0), (320, 360))])
    K = np.array([[462.0, 0, 320.0], [0, 462.0, 180.0], [0, 0, 1.0]])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # looking along +y
    pose[:3, 3] = [2.8, 1.25, 1.0]
    seen = find_cross(img)
    target = on_wall(seen, K, np.zeros(5), pose, np.array([2.8, 1.6, 1.0]), np.array([0.0, -1.0, 0.0]))
    frame = SimpleNamespace(color=True, calibration=True, K=lambda: K, distortion=lambda: np.zeros(5),
                            color_array=lambda: img, pose=pose)
    cap = SimpleNamespace(get=lambda sensor: frame, joints=[0.0] * 7)
    asked = []

    def planner(corrected):
        h = Highlighter.__new__(Highlighter)  # the servo's bookkeeping only: no bus, no arm
        h.config, h.plan, h.corrected = Highlighter.Config(), [], corrected
        h.kinematics = SimpleNamespace(fk=lambda q, frame: pin.SE3(np.eye(3), np.array([2.8, 1.25, 1.0])))
        h.joints_near = lambda frame, R, t, q0: asked.append(t) or np.zeros(7)
        return h

    from dataclasses import replace

    from components.planning.stage import ViewChoice

    view = ViewChoice(None, None, ["d415"], "laser_cross", "crack", {"kind": "crack", "target": target,
                                                                     "normal": np.array([0.0, -1.0, 0.0])})
    record = View(id="highlight_000", frame="laser_cross", position_m=(0, 0, 0), orientation_xyzw=(0, 0, 0, 1))
    believed = planner(None)
    believed._servo(view, cap, record)
    assert not believed.plan and not asked and "cross seen 0.0 mm from it" in record.detail
    shift = np.eye(4)
    shift[:3, 3] = [0.002, 0.0, -0.001]  # the calibrated D415 is 2 mm along the wall, 1 mm lower
    servoed = planner(SimpleNamespace(frame="d415_optical", correction=lambda q: shift))
    servoed._servo(view, cap, record)
    assert len(servoed.plan) == 1 and servoed.plan[0].extra["servo"] == 1
    assert np.allclose(asked[0], [2.8 - 0.002, 1.25, 1.0 + 0.001], atol=1e-9)  # moved by the miss
    assert "cross 2.2 mm off its registered place" in record.detail
    # where the frame taken with the module off placed the anomaly itself (``mark``), the cross is
    # held against that, both through the believed pose of the posture: the calibration drops out
    asked.clear()
    seen_there = replace(view, extra={**view.extra, "mark": target + np.array([0.0015, 0.0, 0.0])})
    marked = planner(SimpleNamespace(frame="d415_optical", correction=lambda q: shift))
    marked._servo(seen_there, cap, record)
    assert np.allclose(asked[0], [2.8 + 0.0015, 1.25, 1.0], atol=1e-9)
    assert "cross 1.5 mm off the anomaly as seen" in record.detail


def _surface(w: int = 300, h: int = 200):
    from components.anomalies.grid import Surface

    return Surface("wall", np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0]),
                   0.001, w, h)


def test_an_anomalys_registered_cells_laid_on_a_frames_own_find_it_to_a_fraction_of_a_millimetre():
    """The registrar's cells of a bent crack, and a frame that saw it 2.4 mm along the wall and
    1.6 mm lower in its believed pose (1 % of its cells lost): the mark is the registered cells'
    centroid moved by that, within 0.3 mm."""
    from components.highlight.mark import mark

    surface = _surface()
    rows, cols = np.mgrid[0:200, 0:300]
    path = 100 + 25 * np.sin((cols - 50) / 40.0)
    crack = (np.abs(rows - path) <= 1.5) & (cols >= 50) & (cols < 250)
    # the frame's crack: the registered one moved by 2.4 mm along s and 1.6 mm down, rastered
    # again on the 1 mm grid, 1 % of its cells lost
    path_seen = 101.6 + 25 * np.sin((cols - 2.4 - 50) / 40.0)
    seen = (np.abs(rows - path_seen) <= 1.5) & (cols >= 52) & (cols < 252)
    seen &= np.random.default_rng(3).random(seen.shape) >= 0.01
    m = mark(crack, np.ones_like(crack), seen, surface)
    assert m is not None and m.iou > 0.5
    assert np.allclose(m.shift_mm, (2.4, -1.6), atol=0.3)  # along s, along t (rows run down)
    r, c = np.nonzero(crack)
    centroid = surface.world(np.array([r.mean()]), np.array([c.mean()]))[0]
    assert np.allclose(m.point, centroid + np.array([0.0024, 0.0, -0.0016]), atol=3e-4)


def test_a_frame_inside_a_large_stain_or_without_the_anomaly_gives_no_mark():
    """A frame that saw only the inside of a stain (every shift agrees alike: no outline pins it),
    or saw the wall there without the anomaly, cannot place it: no mark (the aim falls back to
    the calibrated pose)."""
    from components.highlight.mark import mark

    surface = _surface()
    rows, cols = np.mgrid[0:200, 0:300]
    stain = (rows - 100) ** 2 + (cols - 150) ** 2 <= 90 ** 2
    inside = (np.abs(rows - 100) <= 40) & (np.abs(cols - 150) <= 40)
    assert mark(stain, inside, stain & inside, surface) is None
    assert mark(stain, np.ones_like(stain), np.zeros_like(stain), surface) is None
    whole = mark(stain, np.ones_like(stain), np.roll(stain, 3, axis=1), surface)  # its outline seen: placed
    assert whole is not None and np.allclose(whole.shift_mm, (3.0, 0.0), atol=0.3)
