"""Cross-source cloud pairs for registration tests and benchmarks, made by the sim's own sensors.

The *local dense model*: D415 frames (the sim's stereo noise and holes) of the mockup's corner from
half a metre, back-projected through the published calibration and kept at ``dense_m`` spacing
(the mapper's dense cloud). The *site model*: Kinect frames (its noise, multipath near the
corners, flying pixels) from the track, kept at a spacing that makes it ``ratio`` times sparser
per unit area. Both are in the true world frame; a test moves one by a known transform. A truth
holder (it renders the scene): only tests, benchmarks and the evaluator use it.
"""
from __future__ import annotations

import numpy as np
import open3d as o3d

from components.mapping.integrate import Camera, world_points
from components.planning.stage import look_at
from components.scene.generator import generate
from components.sim import sensors
from components.sim.cameras import D415, KINECT, CameraUnit
from components.sim.color import Light
from components.sim.render import Raycaster
from schemas.scene import SceneSpec

LIGHT = Light((2.9, 0.2, 2.4), 0.8, 0.35, 4500.0)
# the corner's two walls from the floor (at the foot) to the top edge: two walls alone leave the
# vertical free, the floor and the top fix it
CORNER_VIEWS = tuple((face, s, t) for face, columns in (("wall_a", (0.95, 1.3)), ("wall_b", (0.2, 0.5)))
                     for s in columns for t in (0.12, 0.6, 1.1, 1.6, 1.92))
TRACK_EYES = ((1.4, 0.0, 1.3), (2.4, 0.0, 1.3), (3.4, 0.0, 1.3), (4.4, 0.0, 1.3))


def _points(depth: np.ndarray, unit: CameraUnit, R: np.ndarray, eye: np.ndarray, max_m: float) -> np.ndarray:
    """A depth frame as world points, the way the mapper lifts it (edges dropped, undistorted)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, eye
    return world_points(Camera(unit.published_K, unit.published_D, unit.width, unit.height), depth, T, max_m)


def spaced(points: np.ndarray, spacing_m: float) -> np.ndarray:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pc.voxel_down_sample(spacing_m).points)


def local_model(scene, caster: Raycaster, rng: np.random.Generator, views=CORNER_VIEWS, standoff_m: float = 0.5,
                scale: float = 0.5, dense_m: float = 0.002, calibrated: bool = False) -> np.ndarray:
    """``calibrated``: a camera whose factory calibration is exact (published = true intrinsics)."""
    unit = CameraUnit.build(D415.scaled(scale), None if calibrated else rng, D415.width)
    chunks = []
    for face_id, s, t in views:
        face = scene.face(face_id)
        target = face.point(s, t)
        eye = target + standoff_m * face.normal
        R = look_at(eye, target)
        hits, radiance = caster.render(unit.rays, R, eye, LIGHT)
        chunks.append(_points(sensors.d415_depth(hits, radiance, unit, LIGHT, rng), unit, R, eye, 1.5))
    return spaced(np.concatenate(chunks), dense_m)


def site_model(scene, caster: Raycaster, rng: np.random.Generator, spacing_m: float, eyes=TRACK_EYES,
               target=(2.9, 1.3, 0.9), multipath: bool = True, calibrated: bool = False) -> np.ndarray:
    unit = CameraUnit.build(KINECT, None if calibrated else rng)
    chunks = []
    for e in eyes:
        eye = np.array(e, float)
        R = look_at(eye, np.array(target, float))
        hits, _ = caster.render(unit.rays, R, eye, None, with_color=False)
        chunks.append(_points(sensors.kinect_depth(hits, unit, caster, eye, R, rng, multipath), unit, R, eye, 4.5))
    return spaced(np.concatenate(chunks), spacing_m)


def cross_source_pair(seed: int = 7, ratios=(10, 100), dense_m: float = 0.002, obstacles: int = 0,
                      multipath: bool = True, calibrated: bool = False):
    """(dense local model, {ratio: sparse site model}) of one scene, in the true world frame;
    ``calibrated``: both cameras' intrinsics exact (what is left is noise and density)."""
    scene = generate(SceneSpec(room={"obstacles": obstacles}), seed)
    caster = Raycaster(scene.meshes)
    rng = np.random.default_rng(seed)
    dense = local_model(scene, caster, rng, dense_m=dense_m, calibrated=calibrated)
    full = site_model(scene, caster, rng, spacing_m=dense_m, multipath=multipath, calibrated=calibrated)
    return dense, {r: spaced(full, dense_m * np.sqrt(r)) for r in ratios}


def perturbation(angle_deg: float, offset_m: float, about: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A rigid transform turning ``angle_deg`` about a random axis through ``about`` and moving by
    ``offset_m`` in a random direction."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    move = rng.normal(size=3)
    move /= np.linalg.norm(move)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()
    T[:3, 3] = about - T[:3, :3] @ about + offset_m * move
    return T
