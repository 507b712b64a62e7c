"""Sensor models against the numbers their datasheets and the literature publish (not against the
code's own formulas): D415 depth RMS and the correlation of its noise, Kinect V2 noise and
multipath, flying pixels at steps and none on planes, lens distortion, exposure and white balance."""
import cv2
import numpy as np
import pytest

from components.arm.kinematics import Kinematics
from components.scene.generator import generate
from components.sim import color, sensors
from components.sim.cameras import D415, KINECT, CameraUnit
from components.sim.color import Light
from components.sim.render import Raycaster, pinhole_rays
from components.sweep.node import look_at_face
from schemas.scene import SceneSpec

FLAT = SceneSpec(seed=2, flatness={"bulges": 0, "warped_boards": 0}, anomalies={"discolorations": 0, "cracks": 0},
                 screws={"count": 6, "loose": 1}, mockup={"resolution_mm": 20}, corner_angle_deviation_deg=0.0)

# Intel, "Tuning depth cameras for best performance" (Grunnet-Jepsen, Sweetser, Woodfill 2018):
# RMS = z^2 * subpixel / (f_px * baseline); D415 baseline 55 mm (D400 datasheet); subpixel 0.08
# (librealsense #3904: "best to use about 0.08")
INTEL_SUBPIXEL, INTEL_BASELINE_M = 0.08, 0.055
# Fankhauser et al., ICAR 2015, Kinect V2 axial noise at normal incidence, mm
FANKHAUSER_MM = {1.0: 1.5 - 0.5 * 1.0 + 0.3 * 1.0, 2.0: 1.5 - 0.5 * 2.0 + 0.3 * 4.0}


@pytest.fixture(scope="module")
def flat():
    scene = generate(FLAT)
    return scene, Raycaster(scene.meshes)


def _view(scene, s, t, distance, face="wall_a"):
    return look_at_face(scene.face(face), s, t, distance)


def _plane_residuals(depth, unit, mask):
    """Residuals of the back-projected valid pixels to their least-squares plane (as Intel measures)."""
    v, u = np.nonzero(mask & (depth > 0))
    pts = cv2.undistortPoints(np.stack([u + 0.5, v + 0.5], -1).reshape(-1, 1, 2).astype(np.float64),
                              unit.published_K, unit.published_D).reshape(-1, 2)
    z = depth[v, u].astype(np.float64)
    xyz = np.column_stack([pts * z[:, None], z])
    c = xyz.mean(0)
    n = np.linalg.svd(xyz - c, full_matrices=False)[2][2]
    return (xyz - c) @ n, (v, u)


def _d415_frame(scene, caster, distance, seed, scale=0.5, light=None):
    unit = CameraUnit.build(D415.scaled(scale), None)
    pos, rot = _view(scene, 0.75, 1.0, distance)
    light = light or Light((2.85, 0.6, 2.6), 0.9, 0.2, 5000.0)
    hits, radiance = caster.render(unit.rays, rot, pos, light)
    return unit, hits, radiance, sensors.d415_depth(hits, radiance, unit, light, np.random.default_rng(seed))


@pytest.mark.parametrize("distance", [0.5, 1.0])
def test_d415_depth_rms_matches_intels_formula(flat, distance):
    scene, caster = flat
    unit, hits, radiance, depth = _d415_frame(scene, caster, distance, seed=5)
    h, w = depth.shape
    centre = np.zeros_like(depth, bool)
    centre[h // 4: 3 * h // 4, w // 4: 3 * w // 4] = True  # well inside the wall, away from screws' heads
    res, _ = _plane_residuals(depth, unit, centre)
    expected = distance ** 2 * INTEL_SUBPIXEL / (unit.published_K[0, 0] * INTEL_BASELINE_M)
    rms = float(np.sqrt(np.mean(res ** 2)))
    assert 0.85 * expected < rms < 1.3 * expected, (rms * 1000, expected * 1000)


def test_d415_noise_is_correlated_over_the_matching_window(flat):
    """Autocorrelation of the depth error along rows: high within a few pixels, gone by the 7-px
    aggregation window (Keselman et al. 2017), not the i.i.d. noise that averaging would erase."""
    scene, caster = flat
    unit, hits, radiance, depth = _d415_frame(scene, caster, 0.8, seed=6)
    err = np.where(depth > 0, depth - hits.depth, np.nan)[60:300, 100:540]
    err = (err - np.nanmean(err)) / np.nanstd(err)

    def rho(lag):
        a, b = err[:, :-lag], err[:, lag:]
        ok = np.isfinite(a) & np.isfinite(b)
        return float(np.mean(a[ok] * b[ok]))

    assert rho(1) > 0.6 and rho(3) > 0.3
    assert abs(rho(10)) < 0.08 and abs(rho(20)) < 0.08
    # 4x4 block means keep most of the noise (i.i.d. noise would drop to 1/4)
    blocks = np.nanmean(err[:236, :436].reshape(59, 4, 109, 4), axis=(1, 3))
    assert np.nanstd(blocks) > 0.55


def test_d415_fails_on_textureless_far_washed_out_wall(flat):
    scene, caster = flat
    fractions = {}
    for name, distance, ambient in (("near_dim", 0.4, 0.15), ("far_bright", 2.0, 0.6)):
        _, _, _, depth = _d415_frame(scene, caster, distance, seed=7, light=Light((2.85, 0.6, 2.6), 0.9, ambient, 5000.0))
        fractions[name] = (depth > 0).mean()
    assert fractions["near_dim"] > 0.9
    assert fractions["far_bright"] < 0.5 * fractions["near_dim"]


def _kinect_frame(scene, caster, pos, rot, seed=8):
    unit = CameraUnit.build(KINECT, None)
    hits, _ = caster.render(unit.rays, rot, pos, None, with_color=False)
    depth = sensors.kinect_depth(hits, unit, caster, pos, rot, np.random.default_rng(seed))
    return unit, hits, depth


@pytest.mark.parametrize("distance", [1.0, 2.0])
def test_kinect_noise_matches_fankhauser(flat, distance):
    scene, caster = flat
    pos, rot = _view(scene, 0.75, 1.0, distance)
    unit, hits, depth = _kinect_frame(scene, caster, pos, rot)
    h, w = depth.shape
    names = np.array(caster.object_names)[hits.object_index]
    centre = np.zeros_like(depth, bool)
    centre[h // 2 - 25: h // 2 + 25, w // 2 - 25: w // 2 + 25] = True
    sel = centre & (names == "wall_a") & (depth > 0)
    err = np.where(sel, depth - hits.depth, 0).astype(np.float32)
    # the per-pixel noise, without the smooth multipath bias (Fankhauser measured temporal noise)
    smooth = cv2.blur(err, (9, 9)) / np.maximum(cv2.blur(sel.astype(np.float32), (9, 9)), 1e-6)
    noise = (err - smooth)[sel & (cv2.erode(sel.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0)]
    assert abs(noise.std() * 81 / 80 * 1000 - FANKHAUSER_MM[distance]) < 0.15 * FANKHAUSER_MM[distance]


def test_kinect_multipath_biases_an_inside_corner_and_not_an_open_wall(flat):
    """Looking into the mockup's inside corner from 2.5 m: the walls near the corner light each
    other and read centimetres too far ("rounded corners"); a metre away from it the bias is gone."""
    scene, caster = flat
    a = scene.face("wall_a")
    corner = a.origin + a.length_m * a.e_s + 1.0 * a.e_t
    eye = corner + 2.5 * np.array([-np.sqrt(0.5), -np.sqrt(0.5), 0.0])
    z = (corner - eye) / np.linalg.norm(corner - eye)
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    unit, hits, depth = _kinect_frame(scene, caster, eye, rot, seed=9)
    bias = np.where(depth > 0, depth - hits.depth, np.nan)
    on_walls = np.isin(np.array(caster.object_names)[hits.object_index], ["wall_a", "wall_b"]) & np.isfinite(bias)
    from_corner = np.hypot(*(hits.points - corner)[..., :2].transpose(2, 0, 1))
    near = np.nanmedian(bias[on_walls & (from_corner > 0.15) & (from_corner < 0.6)])
    far = np.nanmedian(bias[on_walls & (from_corner > 1.0)])
    assert 0.01 < near < 0.08, near
    assert abs(far) < 0.005, far
    assert near > 5 * abs(far)


def _jumps(depth, truth):
    """Flying pixels: valid, and between the nearest and farthest true surface around them, more
    than 3 cm from both (on a plane, however noisy or biased, there is no such in-between)."""
    t = np.where(np.isfinite(truth), truth, 0).astype(np.float32)
    k = np.ones((5, 5), np.uint8)
    zmax, zmin = cv2.dilate(t, k), cv2.erode(np.where(t > 0, t, 1e6).astype(np.float32), k)
    return (depth > 0) & (depth > zmin + 0.03) & (depth < zmax - 0.03)


def test_flying_pixels_at_a_step_edge_and_none_on_a_plane(flat):
    scene, caster = flat
    a = scene.face("wall_a")
    # the wall's free end against the room 1.6 m behind it: a depth step in the middle of the image
    pos, rot = look_at_face(a, 0.0, 1.0, 1.2)
    unit, hits, depth = _kinect_frame(scene, caster, pos, rot, seed=10)
    assert _jumps(depth, hits.depth).sum() > 20
    pos, rot = _view(scene, 0.75, 1.0, 0.6)  # nothing but the wall in view
    unit, hits, depth = _kinect_frame(scene, caster, pos, rot, seed=11)
    assert np.all(np.array(caster.object_names)[hits.object_index] != "room_walls")
    assert _jumps(depth, hits.depth).sum() == 0
    # the D415 fattens the same edge, and leaves a plane alone
    d_unit = CameraUnit.build(D415.scaled(0.5), None)
    light = Light((2.85, 0.6, 2.6), 0.9, 0.2, 5000.0)
    for (s, t, d), expect_flying in (((0.0, 1.0, 0.9), True), ((0.75, 1.0, 0.6), False)):
        pos, rot = look_at_face(a, s, t, d)
        hits, radiance = caster.render(d_unit.rays, rot, pos, light)
        dd = sensors.d415_depth(hits, radiance, d_unit, light, np.random.default_rng(12))
        assert (_jumps(dd, hits.depth).sum() > 20) == expect_flying


def test_lens_distortion_published_calibration_predicts_pixels(flat):
    """The unit is rendered through its true lens; its published (factory) K and D put a point seen
    in a pixel back into that pixel within the factory calibration's error, and an undistorted
    pinhole would not (the distortion is there, and the published model knows it)."""
    scene, caster = flat
    for model in (D415.scaled(0.5), KINECT):
        unit = CameraUnit.build(model, np.random.default_rng(3), 1280 if model.name == "d415" else 512)
        assert not np.allclose(unit.true_K, unit.published_K) and not np.allclose(unit.true_D, unit.published_D)
        h, w = unit.height, unit.width
        px = np.array([(c, r) for r in (2, h // 2, h - 3) for c in (2, w // 2, w - 3)])
        rays = unit.rays[px[:, 1], px[:, 0]]  # points 1 m along each pixel's true ray
        published, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), unit.published_K, unit.published_D)
        pinhole = (unit.published_K @ rays.T).T[:, :2]
        centres = px + 0.5
        err = np.linalg.norm(published.reshape(-1, 2) - centres, axis=1)
        err_pinhole = np.linalg.norm(pinhole - centres, axis=1)
        assert err.max() < 2.5, (model.name, err)  # px: a good factory calibration, not a perfect one
        # ignoring the distortion would be wrong: by pixels at the corners (the Kinect's lens by many)
        assert err_pinhole.max() > (3 if model.name == "kinect" else 1.5) * err.max(), (model.name, err_pinhole)
    # and a real object: a screw head is rendered where the published calibration projects it
    kin = Kinematics()
    import pinocchio as pin

    unit = CameraUnit.build(D415.scaled(0.5), np.random.default_rng(4), 1280)
    face = scene.face("wall_a")
    pos, rot = look_at_face(face, 0.75, 1.0, 0.7)
    pose = kin.fk(kin.ik(pin.SE3(rot, pos), "d415_optical", rng=np.random.default_rng(0)).q, "d415_optical")
    hits, _ = caster.render(unit.rays, pose.rotation, pose.translation, None, with_color=False)
    obj = np.array(caster.object_names)[hits.object_index]
    checked = 0
    for screw in [s for s in scene.ground_truth.screws if s.surface == "wall_a"]:
        rows, cols = np.nonzero(obj == screw.id)
        if len(rows) < 10:
            continue
        p_cam = pose.rotation.T @ (np.array(screw.position_m) - pose.translation)
        uv, _ = cv2.projectPoints(p_cam[None], np.zeros(3), np.zeros(3), unit.published_K, unit.published_D)
        assert np.linalg.norm(np.array([cols.mean() + 0.5, rows.mean() + 0.5]) - uv.reshape(2)) < 2.0
        checked += 1
    assert checked >= 2


def test_exposure_and_white_balance_follow_the_work_light(flat):
    scene, caster = flat
    unit = CameraUnit.build(D415.scaled(0.25), None)
    pos, rot = _view(scene, 0.75, 1.0, 0.6)
    rng = np.random.default_rng(13)
    out = {}
    for kelvin in (2800.0, 6500.0):
        for intensity in (0.5, 1.1):
            light = Light((2.85, 0.6, 2.6), intensity, 0.15, kelvin)
            hits, radiance = caster.render(unit.rays, rot, pos, light)
            exp = color.auto_exposure(radiance, np.isfinite(hits.depth))
            img = color.develop(radiance, exp, rng).astype(float)
            out[(kelvin, intensity)] = (radiance.reshape(-1, 3).mean(0), img.reshape(-1, 3).mean(0), exp.gain)
    raw_warm, img_warm, _ = out[(2800.0, 1.1)]
    raw_cold, img_cold, _ = out[(6500.0, 1.1)]
    raw_ratio = (raw_warm[0] / raw_warm[2]) / (raw_cold[0] / raw_cold[2])
    img_ratio = (img_warm[0] / img_warm[2]) / (img_cold[0] / img_cold[2])
    assert raw_ratio > 2.0  # halogen vs daylight LED: very different light on the sensor
    assert img_ratio > 1.02  # white balance leaves some of the light's colour (grey world at 85 %)
    assert np.log(img_ratio) < 0.3 * np.log(raw_ratio)  # ... but takes most of it out
    dim, bright = out[(2800.0, 0.5)], out[(2800.0, 1.1)]
    assert dim[2] > bright[2]  # auto exposure raises the gain for the dim light
    assert abs(dim[1].mean() - bright[1].mean()) < 0.15 * bright[1].mean()  # ... and the image keeps its level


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
    unit = CameraUnit.build(D415.scaled(0.25), None)
    pos, rot = _view(scene, 0.75, 1.0, 0.5)
    rng = np.random.default_rng(10)
    means = []
    for _ in range(4):
        light = color.random_light(rng, scene.spec.room.origin_m, scene.spec.room.size_m)
        _, radiance = caster.render(unit.rays, rot, pos, light)
        means.append(radiance.mean())
    assert np.ptp(means) > 0.05
    assert color.random_light(np.random.default_rng(10), scene.spec.room.origin_m, scene.spec.room.size_m) == \
        color.random_light(np.random.default_rng(10), scene.spec.room.origin_m, scene.spec.room.size_m)


def test_pinhole_rays_have_unit_depth():
    K = KINECT.K()
    rays = pinhole_rays(K, 8, 6)
    assert np.allclose(rays[..., 2], 1.0)
    # pixel (col, row)'s centre at image coordinates (col, row): OpenCV's convention, the one K is stated in
    assert np.allclose(rays[0, 0, :2], [(0.0 - K[0, 2]) / K[0, 0], (0.0 - K[1, 2]) / K[1, 1]])
    assert np.allclose(rays[5, 7, :2], [(7.0 - K[0, 2]) / K[0, 0], (5.0 - K[1, 2]) / K[1, 1]])
    assert np.allclose(KINECT.K()[:2, 2], [(512 - 1) / 2, (424 - 1) / 2])  # the image's centre, in that convention


def test_a_rendered_point_lands_on_the_pixel_opencv_projects_it_to():
    """What the detectors find with OpenCV (Hough, cornerSubPix, Canny) is read back through the
    same K: the renderer must put a point where ``cv2.projectPoints`` says (a half-pixel mismatch
    of conventions moved every lifted feature 0.4 mm at the close scan's standoff)."""
    import cv2

    K = np.array([[100.0, 0, 31.3], [0, 100.0, 23.7], [0, 0, 1]])
    rays = pinhole_rays(K, 64, 48)
    point = np.array([0.013, -0.019, 0.5])  # at pixel (33.9, 19.9)
    px, _ = cv2.projectPoints(point.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, np.zeros(5))
    u, v = px.reshape(2)
    ray = point[:2] / point[2]
    col = np.argmin(np.abs(rays[0, :, 0] - ray[0]))
    row = np.argmin(np.abs(rays[:, 0, 1] - ray[1]))
    assert (col, row) == (round(u), round(v))
