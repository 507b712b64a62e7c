"""Sensor models: geometry through intrinsics and extrinsics, and noise that matches the model."""
import numpy as np
import pytest

from components.arm.kinematics import Kinematics
from components.scene.generator import generate
from components.sim import sensors
from components.sim.render import Light, Raycaster
from components.sweep.node import look_at_face
from schemas.scene import SceneSpec
from schemas.sensors import CameraCalibration

FLAT = SceneSpec(seed=2, flatness={"bulges": 0, "warped_boards": 0}, anomalies={"discolorations": 0, "cracks": 0},
                 screws={"count": 6, "loose": 1}, mockup={"resolution_mm": 20})


@pytest.fixture(scope="module")
def flat():
    scene = generate(FLAT)
    return scene, Raycaster(scene.meshes)


def test_a_known_point_projects_to_the_right_pixel(flat):
    """A screw head (from the ground truth) seen by the D415 on the robot lands where the
    published intrinsics and the URDF extrinsics (through FK) say it must."""
    scene, caster = flat
    kin = Kinematics()
    face = scene.face("wall_a")
    screw = next(s for s in scene.ground_truth.screws if s.surface == "wall_a" and s.state == "ok")
    cam = sensors.D415.scaled(0.5)
    # put the camera somewhere off-axis in front of the wall, through IK, as the robot would
    pos, rot = look_at_face(face, 0.5, 1.0, 0.55)
    import pinocchio as pin

    res = kin.ik(pin.SE3(rot, pos), "d415_optical", rng=np.random.default_rng(0))
    assert res.ok
    pose = kin.fk(res.q, "d415_optical")
    calib = CameraCalibration.pinhole(cam.width, cam.height, *cam.K()[[0, 1, 0, 1], [0, 1, 2, 2]])
    K = calib.matrix()
    p_cam = pose.rotation.T @ (np.array(screw.position_m) - pose.translation)
    u, v = (K @ p_cam)[:2] / p_cam[2]
    assert 0 <= u < cam.width and 0 <= v < cam.height, "the screw should be in view"
    hits, _ = caster.render(K, cam.width, cam.height, pose.rotation, pose.translation, None, with_color=False)
    obj = hits.object_index[int(v), int(u)]
    assert caster.object_names[obj] == screw.id
    assert abs(hits.depth[int(v), int(u)] - p_cam[2]) < 2e-3
    # and the other way round: the pixel's ray meets the head's centre within a pixel's footprint
    ray = pose.rotation @ np.linalg.solve(K, [u, v, 1.0])
    point = pose.translation + ray * p_cam[2]
    assert np.linalg.norm(point - np.array(screw.position_m)) < 1e-6


def _wall_view(scene, distance, scale=0.5):
    face = scene.face("wall_a")
    pos, rot = look_at_face(face, 0.75, 1.0, distance)
    cam = sensors.D415.scaled(scale)
    return cam, pos, rot


def test_d415_depth_noise_matches_the_stereo_model(flat):
    """Residuals over a flat wall, normalised by the model's sigma, are standard normal; and the
    noise grows with the square of the distance."""
    scene, caster = flat
    spread = {}
    for distance in (0.4, 0.8):
        cam, pos, rot = _wall_view(scene, distance)
        light = Light((2.85, 0.6, 2.6), 0.9, 0.2)
        hits, color = caster.render(cam.K(), cam.width, cam.height, rot, pos, light)
        depth = sensors.d415_depth(hits, color, cam, light, np.random.default_rng(5))
        valid = depth > 0
        assert valid.mean() > 0.3
        err = (depth - hits.depth)[valid]
        gray = np.clip(color * 255, 0, 255).astype(np.uint8)
        import cv2

        contrast = sensors.local_contrast(cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)) + \
            sensors.D415_PROJECTOR_CONTRAST_AT_HALF_M * (0.5 / hits.depth) ** 2 / (1 + 2 * light.ambient)
        sigma = sensors.d415_sigma_m(hits.depth, cam.K()[0, 0]) * np.sqrt(
            1 + sensors.D415_CONTRAST_NEEDED / np.maximum(contrast, 0.5))
        z = err / sigma[valid]
        assert abs(z.mean()) < 0.05 and abs(z.std() - 1) < 0.05
        spread[distance] = err.std()
    assert 3.0 < spread[0.8] / spread[0.4] < 5.5  # ~ (0.8/0.4)^2, times the fading projector


def test_d415_fails_on_textureless_far_washed_out_wall(flat):
    scene, caster = flat
    rng = np.random.default_rng(6)
    fractions = {}
    for name, distance, ambient in (("near_dim", 0.4, 0.15), ("far_bright", 2.0, 0.6)):
        cam, pos, rot = _wall_view(scene, distance)
        light = Light((2.85, 0.6, 2.6), 0.9, ambient)
        hits, color = caster.render(cam.K(), cam.width, cam.height, rot, pos, light)
        fractions[name] = (sensors.d415_depth(hits, color, cam, light, rng) > 0).mean()
    assert fractions["near_dim"] > 0.9
    assert fractions["far_bright"] < 0.5 * fractions["near_dim"]


def test_kinect_noise_and_range(flat):
    scene, caster = flat
    face = scene.face("wall_a")
    pos, rot = look_at_face(face, 0.75, 1.0, 1.5)
    cam = sensors.KINECT
    hits, _ = caster.render(cam.K(), cam.width, cam.height, rot, pos, None, with_color=False)
    depth = sensors.kinect_depth(hits, cam, np.random.default_rng(7))
    on_wall = (np.array(caster.object_names)[hits.object_index] == "wall_a") & (depth > 0)
    err = (depth - hits.depth)[on_wall]
    expected = sensors.kinect_sigma_m(hits.depth[on_wall])
    assert abs((err / expected).std() - 1) < 0.05
    assert np.all((depth == 0) | ((depth > cam.min_m - 0.05) & (depth < cam.max_m + 0.05)))


def test_laser_range_finders_are_within_half_a_millimetre(flat):
    scene, caster = flat
    face = scene.face("wall_a")
    origins = np.repeat((face.origin + 0.7 * face.e_s + 1.0 * face.e_t + 0.45 * face.normal)[None], 2000, axis=0)
    dirs = np.repeat(-face.normal[None], 2000, axis=0)
    d = sensors.laser_ranges(caster, origins, dirs, np.random.default_rng(8))
    assert np.all(np.abs(d - 0.45) <= 0.5e-3 + 1e-6)
    assert 0.12e-3 < d.std() < 0.2e-3
    low = origins[:5] - np.array([0, 0, 0.5])  # 0.5 m above the floor, 2.5 m below the ceiling
    none = sensors.laser_ranges(caster, low, np.repeat([[0, 0, 1.0]], 5, axis=0), np.random.default_rng(9))
    assert np.all(none == 0)  # beyond the finders' 2 m


def test_lighting_varies_per_capture_and_is_seeded(flat):
    scene, caster = flat
    cam, pos, rot = _wall_view(scene, 0.5, scale=0.25)
    rng = np.random.default_rng(10)
    means = []
    for _ in range(4):
        light = sensors.random_light(rng, scene.spec.room.origin_m, scene.spec.room.size_m)
        _, color = caster.render(cam.K(), cam.width, cam.height, rot, pos, light)
        means.append(color.mean())
    assert np.ptp(means) > 0.05
    rng2 = np.random.default_rng(10)
    assert sensors.random_light(rng2, scene.spec.room.origin_m, scene.spec.room.size_m) == \
        sensors.random_light(np.random.default_rng(10), scene.spec.room.origin_m, scene.spec.room.size_m)
