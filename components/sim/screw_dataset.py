"""The screw classifier's training data, made by the simulator (no pretrained weights can be had).

For each scene seed (disjoint from every evaluation seed: ``TRAIN_SEEDS``, ``VALIDATION_SEEDS``)
the D415 colour camera is put at random poses in front of the mockup's faces (0.3-0.9 m, up to
40 deg off square, any roll) under a random work light, and the image is developed as the sim
does. The detector's own Hough proposer runs on it; each candidate is labelled from the truth
(the screws' and the distractors' projections through the true pose and lens, visible where the
ray cast hits them): a screw when its centre is within ``0.6 r`` of a visible screw's. Beside
the Hough candidates, every visible screw and distractor is also cropped directly (jittered), and
plain board at random, so that the classes and the hard negatives (nail heads, specks, holes)
are all well represented; ``hard_negatives`` multiplies the training scenes' nail heads, specks
and holes (the held-out scene keeps the default counts). This module holds truth, so it lives
with the simulator; the trainer (``components.screws.train``) only sees the crops and labels.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from components.planning.stage import look_at
from components.scene.generator import generate
from components.screws.crops import crops, half_size_px
from components.screws.hough import HoughConfig, propose
from components.sim import color, sensors
from components.sim.cameras import D415, CameraUnit
from components.sim.render import Raycaster
from schemas.scene import DistractorSpec, SceneSpec

TRAIN_SEEDS = tuple(range(10_001, 10_009))
VALIDATION_SEEDS = (10_101,)
KINDS = ("board", "screw", "nail", "speck", "hole", "near_screw")


@dataclass
class Crops:
    x: list = field(default_factory=list)  # (n, 3, 32, 32) float32 blocks
    y: list = field(default_factory=list)  # 1 screw, 0 not
    kind: list = field(default_factory=list)  # index into KINDS
    source: list = field(default_factory=list)  # 0 Hough candidate, 1 direct crop

    def add(self, x: np.ndarray, y, kind, source: int) -> None:
        if len(x):
            self.x.append(x)
            self.y.append(np.broadcast_to(np.asarray(y, np.int64), len(x)))
            self.kind.append(np.broadcast_to(np.asarray(kind, np.int64), len(x)))
            self.source.append(np.full(len(x), source, np.int64))

    def arrays(self) -> dict[str, np.ndarray]:
        cat = lambda v, dt, shape: np.concatenate(v).astype(dt) if v else np.zeros(shape, dt)  # noqa: E731
        return {"x": cat(self.x, np.float32, (0, 3, 32, 32)), "y": cat(self.y, np.int64, (0,)),
                "kind": cat(self.kind, np.int64, (0,)), "source": cat(self.source, np.int64, (0,))}


def _project(unit: CameraUnit, R: np.ndarray, t: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (n, 2) through the true lens, and camera z (n,)."""
    pc = (np.asarray(points, float) - t) @ R
    z = pc[:, 2]
    px, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), unit.true_K, unit.true_D)
    # + 0.5: the shipped weights were trained on crops centred this way (from before the sim's pixel
    # convention was made OpenCV's, ``cameras.pixel_rays``); the data stays as they saw it until the
    # CNN is trained again
    return px.reshape(-1, 2) + 0.5, z


def _visible(px: np.ndarray, z: np.ndarray, names: np.ndarray, wanted: list[str], shape) -> np.ndarray:
    h, w = shape
    out = np.zeros(len(px), bool)
    for i, ((u, v), zi, name) in enumerate(zip(px, z, wanted)):
        if zi <= 0.1 or not (2 <= u < w - 2 and 2 <= v < h - 2):
            continue
        patch = names[int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2]
        out[i] = bool(np.any(patch == name))
    return out


def render_d415(scene, caster: Raycaster, unit: CameraUnit, eye: np.ndarray, R: np.ndarray,
                rng: np.random.Generator, light: color.Light | None = None):
    """Colour and depth as the sim's D415 capture makes them (a random work light unless one is
    given, auto exposure, stereo depth with its noise and holes), and the ray-cast hits (truth)."""
    room = scene.spec.room
    light = light or color.random_light(rng, room.origin_m, room.size_m)
    hits, radiance = caster.render(unit.rays, R, eye, light)
    rgb = color.develop(radiance, color.auto_exposure(radiance, np.isfinite(hits.depth)), rng)
    return rgb, sensors.d415_depth(hits, radiance, unit, light, rng), hits


def scene_spec(hard_negatives: float = 1.0) -> SceneSpec:
    """The default scene with ``hard_negatives`` times its screw-like distractors."""
    d = DistractorSpec()
    return SceneSpec(distractors=d.model_copy(update={k: int(round(getattr(d, k) * hard_negatives))
                                                      for k in ("nails", "specks", "holes")}))


def scene_crops(seed: int, views: int, rng: np.random.Generator, hough: HoughConfig = HoughConfig(),
                scale: float = 0.5, negatives_per_view: int = 30, hard_negatives: float = 1.0) -> Crops:
    scene = generate(scene_spec(hard_negatives), seed)
    caster = Raycaster(scene.meshes)
    names = np.array(caster.object_names + [""])
    unit = CameraUnit.build(D415.scaled(scale), rng, D415.width)
    fx = unit.true_K[0, 0]
    screw_pts = np.array([s.position_m for s in scene.ground_truth.screws])
    screw_ids = [s.id for s in scene.ground_truth.screws]
    head_r = scene.spec.screws.head_diameter_mm / 2000
    dis = scene.distractors
    dis_pts = np.array([scene.face(d.face).point(d.s, d.t) for d in dis]).reshape(-1, 3)
    out = Crops()
    for _ in range(views):
        face = scene.faces[rng.integers(len(scene.faces))]
        target = face.point(rng.uniform(0.1, face.length_m - 0.1), rng.uniform(0.1, face.height_m - 0.1))
        tilt, phi = np.radians(rng.uniform(0, 40)), rng.uniform(0, 2 * np.pi)
        side = np.cross(face.normal, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        up = np.cross(side, face.normal)
        direction = np.cos(tilt) * face.normal + np.sin(tilt) * (np.cos(phi) * side + np.sin(phi) * up)
        eye = target + rng.uniform(0.3, 0.9) * direction
        R = look_at(eye, target)
        roll = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(roll), np.sin(roll)
        R = R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        rgb, depth, hits = render_d415(scene, caster, unit, eye, R, rng)
        fx_pub = unit.published_K[0, 0]
        cut = lambda c: crops(rgb, c, half_size_px(depth, c, fx_pub))  # noqa: E731
        seen_names = names[hits.object_index]
        spx, sz = _project(unit, R, eye, screw_pts)
        s_vis = _visible(spx, sz, seen_names, screw_ids, rgb.shape[:2])
        s_r = head_r * fx / np.maximum(sz, 1e-3)
        dpx, dz = _project(unit, R, eye, dis_pts) if len(dis) else (np.zeros((0, 2)), np.zeros(0))
        d_vis = _visible(dpx, dz, seen_names, [d.face for d in dis], rgb.shape[:2])
        d_r = np.array([d.radius_m for d in dis]) * fx / np.maximum(dz, 1e-3)
        # Hough candidates, labelled
        cand = propose(rgb, hough)
        if len(cand):
            label = np.zeros(len(cand), np.int64)
            kind = np.zeros(len(cand), np.int64)
            keep = np.ones(len(cand), bool)
            for (u, v), r in zip(spx[s_vis], s_r[s_vis]):
                d = np.hypot(cand[:, 0] - u, cand[:, 1] - v)
                label[d < max(2.0, 0.6 * r)] = 1
                kind[d < max(2.0, 0.6 * r)] = KINDS.index("screw")
                keep &= ~((d >= max(2.0, 0.6 * r)) & (d < 1.5 * r + 2))  # off-centre on a screw: ambiguous
            for (u, v), r, dd in zip(dpx[d_vis], d_r[d_vis], [d for d, ok in zip(dis, d_vis) if ok]):
                near = np.hypot(cand[:, 0] - u, cand[:, 1] - v) < r + 2
                kind[near & (label == 0)] = KINDS.index(dd.kind)
            pos = np.flatnonzero(keep & (label == 1))
            neg = np.flatnonzero(keep & (label == 0))
            neg = np.concatenate([neg[kind[neg] > 0], rng.permutation(neg[kind[neg] == 0])[:negatives_per_view]])
            pick = np.concatenate([pos, neg])
            out.add(cut(cand[pick]), label[pick], kind[pick], 0)
        # direct crops: visible screws and distractors (jittered), and plain board
        for (u, v), r in zip(spx[s_vis], s_r[s_vis]):
            j = rng.normal(0, 0.25 * r, (2, 2))
            out.add(cut(np.column_stack([u + j[:, 0], v + j[:, 1]])), 1, KINDS.index("screw"), 1)
            off = rng.uniform(1.6, 3.0) * r * np.array([np.cos(phi), np.sin(phi)])  # beside it: not centred
            out.add(cut(np.array([[u + off[0], v + off[1]]])), 0, KINDS.index("near_screw"), 1)
        for (u, v), r, dd in zip(dpx[d_vis], d_r[d_vis], [d for d, ok in zip(dis, d_vis) if ok]):
            out.add(cut(np.column_stack([u + rng.normal(0, 0.5, 2), v + rng.normal(0, 0.5, 2)])), 0, KINDS.index(dd.kind), 1)
        h, w = rgb.shape[:2]
        lo = max(2.0, h / 150)
        board = np.column_stack([rng.uniform(20, w - 20, 6), rng.uniform(20, h - 20, 6), rng.uniform(lo, 3 * lo, 6)])
        far = np.all(np.hypot(board[:, None, 0] - spx[None, s_vis, 0], board[:, None, 1] - spx[None, s_vis, 1])
                     > 3 * max(float(s_r.max()) if len(s_r) else 0, lo), axis=1) if s_vis.any() else np.ones(6, bool)
        out.add(cut(board[far]), 0, KINDS.index("board"), 1)
    return out


def _one_scene(args) -> dict[str, np.ndarray]:
    scene_seed, views, seed, hard_negatives = args
    rng = np.random.default_rng([seed, scene_seed])
    return scene_crops(scene_seed, views, rng, hard_negatives=hard_negatives).arrays()


def build(seeds, views_per_scene: int, seed: int, workers: int = 1,
          hard_negatives: float = 1.0) -> dict[str, np.ndarray]:
    """Crops of all ``seeds``' scenes; ``seed`` drives the poses, lights and lens draws (one
    stream per scene, so ``workers`` processes give the same data as one)."""
    jobs = [(int(s), views_per_scene, seed, hard_negatives) for s in seeds]
    if workers > 1 and len(jobs) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(jobs))) as pool:
            parts = list(pool.map(_one_scene, jobs))
    else:
        parts = [_one_scene(j) for j in jobs]
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return {**out, "kind_names": np.array(KINDS), "seeds": np.array(list(seeds), np.int64)}


def load_or_build(seeds, views_per_scene: int, seed: int, cache: Path | None, workers: int = 2,
                  hard_negatives: float = 1.0) -> dict[str, np.ndarray]:
    """``build``, kept as ``.npz`` under ``cache`` (None: always build)."""
    extra = "" if hard_negatives == 1.0 else f"_hn{hard_negatives:g}"
    name = f"crops_{'-'.join(map(str, seeds))}_{views_per_scene}_{seed}{extra}.npz"
    path = None if cache is None else Path(cache) / name
    if path is not None and path.exists():
        with np.load(path) as z:
            return dict(z)
    data = build(seeds, views_per_scene, seed, workers, hard_negatives)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **data)
    return data
