"""The surface-anomaly pipeline measured on close sweeps of both walls, scene by scene, rule by rule.

A truth-holder's measurement (it renders the scene itself, from exact poses: the pipeline's own
accuracy, without the robot's pose errors): for each seed, the D415 at 0.38 m square to each
drawn wall on a grid of views (rows from 0.25 m to 1.8 m, 2.7 columns a metre) under the sim's
random work lights; every frame through ``AnomalyPipeline`` once per area rule; each result compared
with the truth masks under the 2-D decision alone and the fused one (``evaluate.anomalies.compare``).

    python -m components.evaluate.anomaly_sweep [--seeds 7,3,11] [--rules min,paper,paper+min] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from components.anomalies.pipeline import AnomalyPipeline, PipelineConfig
from components.evaluate.anomalies import compare
from components.scene.generator import generate
from components.scene.truth import label_image, mask_labels
from components.sim.cameras import D415, CameraUnit
from components.sim.render import Raycaster
from components.sim.screw_dataset import render_d415
from components.sweep.node import look_at_face
from schemas.planning import Patch
from schemas.scene import SceneSpec
from schemas.site import NominalSurface

WALLS = [NominalSurface(id="wall_a", start_m=(2.1, 1.6), end_m=(3.6, 1.6), height_m=1.98),
         NominalSurface(id="wall_b", start_m=(3.6, 1.6), end_m=(3.6, 0.855), height_m=1.98)]


def sweep(seed: int, rules: list[str], rows: int = 9, standoff_m: float = 0.38) -> dict:
    scene = generate(SceneSpec(room={"obstacles": 0}), seed)
    caster = Raycaster(scene.meshes)
    rng = np.random.default_rng(seed + 100)
    unit = CameraUnit.build(D415.scaled(0.5), rng, D415.width)
    named = [(f.id, Patch.of_nominal(i, f)) for i, f in enumerate(WALLS)]
    pipes = {r: AnomalyPipeline(PipelineConfig(edges={"rule": r}), named) for r in rules}
    for face in WALLS:
        cols = max(1, int(round(face.length_m * 2.7)))
        for j in range(rows):
            t = 0.25 + (1.8 - 0.25) * j / (rows - 1)
            for i in range(cols):
                pos, R = look_at_face(face, face.length_m * (i + 0.5) / cols, t, standoff_m)
                rgb, depth, _ = render_d415(scene, caster, unit, pos, R, rng)
                pose = np.eye(4)
                pose[:3, :3], pose[:3, 3] = R, pos
                for p in pipes.values():
                    p.add(rgb, depth, unit.published_K, unit.published_D, pose)
    faces = [(scene.face(fid), label_image(tex), mask_labels(tex), tex.mm_per_px)
             for fid, tex in scene.textures.items() if tex.masks]
    out = {}
    for rule, p in pipes.items():
        result = p.result()
        for decision in ("2d", "fused"):
            c = compare(result, scene.ground_truth, faces, decision=None if decision == "fused" else "2d")
            out[f"{rule}/{decision}"] = {
                **{k: c[k] for k in ("truth", "found", "missed", "false", "kinds_right", "iou_min", "iou_2mm_min",
                                     "area_error_max")},
                "anomalies": [{k: a[k] for k in ("truth", "kind_truth", "iou", "iou_2mm", "area_error")}
                              for a in c["anomalies"]]}
        out[f"{rule}/volumetric"] = [v.model_dump() for v in result.volumetric]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="7,3,11")
    ap.add_argument("--rules", default="min,paper,paper+min")
    ap.add_argument("--out", type=Path, default=Path("bench/results/anomaly_sweep.json"))
    a = ap.parse_args()
    rules = a.rules.split(",")
    results = {}
    for seed in (int(s) for s in a.seeds.split(",")):
        results[seed] = sweep(seed, rules)
        for key, v in results[seed].items():
            if not key.endswith("/volumetric"):
                print(f"seed {seed} {key}: found {v['found']}/{v['truth']}, false {len(v['false'])}, "
                      f"worst IoU {v['iou_min']:.3f} (2 mm: {v['iou_2mm_min']:.3f}), "
                      f"worst area {100 * v['area_error_max']:.1f} %")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
