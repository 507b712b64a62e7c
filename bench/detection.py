"""Detection speed, per frame at the D415 resolution the missions use, peers side by side.

- the screw detector's steps on real sim frames (square views of the mockup at 0.5 m, 640 x 360):
  Hough proposals, crops, CNN, lifting; ms per frame;
- CNN inference per crop: batched (all of a frame's candidates at once, as the node does) vs one
  crop at a time;
- the surface-anomaly pipeline's steps on close frames (0.38 m), beside the paper's 2-D steps alone;
- the geometry detector on a dense cloud of the size a stage-3 scan produces (it runs once, after
  the scan);
- against the capture rate of stage 3 (``--mission RUN``: wall and sim seconds per scan view of a
  recorded run): the detectors keep up if a frame's processing is shorter than a view's.

Writes ``bench/results/detection.json``.

    .venv/bin/python bench/detection.py [--frames N] [--mission RUN_DIR]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402


def frames(n: int, standoff_m: float = 0.5):
    from components.planning.stage import look_at
    from components.scene.generator import generate
    from components.sim.cameras import D415, CameraUnit
    from components.sim.render import Raycaster
    from components.sim.screw_dataset import render_d415
    from schemas.scene import SceneSpec

    scene = generate(SceneSpec(), 7)
    caster = Raycaster(scene.meshes)
    rng = np.random.default_rng(0)
    unit = CameraUnit.build(D415.scaled(0.5), rng, D415.width)
    out = []
    face = scene.faces[0]
    for k in range(n):
        target = face.point(0.3 + (k % 4) * 0.3, 0.3 + (k // 4 % 5) * 0.35)
        eye = target + standoff_m * face.normal
        R = look_at(eye, target)
        rgb, depth, _ = render_d415(scene, caster, unit, eye, R, rng)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, eye
        out.append((rgb, depth, T))
    return unit, out


def bench_screws(unit, shots) -> dict:
    import torch

    from components.screws.crops import crops, half_size_px
    from components.screws.detect import FrameDetector, lift
    from components.screws.hough import propose

    det = FrameDetector(threads=1)
    K, D = unit.published_K, unit.published_D
    steps = {"hough": [], "crops": [], "cnn": [], "lift": [], "total": []}
    candidates, single = [], []
    for rgb, depth, T in shots:
        t0 = time.perf_counter()
        circles = propose(rgb, det.hough)
        t1 = time.perf_counter()
        x = crops(rgb, circles, half_size_px(depth, circles, K[0, 0]))
        t2 = time.perf_counter()
        p = det.probabilities(x)
        t3 = time.perf_counter()
        lift(circles[p >= det.keep, :2], depth, K, D, T)
        t4 = time.perf_counter()
        for k, dt in zip(("hough", "crops", "cnn", "lift", "total"), (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
            steps[k].append(1e3 * dt)
        candidates.append(len(circles))
        t = time.perf_counter()
        with torch.no_grad():
            for c in x[:20]:
                det.model(torch.from_numpy(c[None]))
        single.append(1e3 * (time.perf_counter() - t) / max(min(len(x), 20), 1))
    med = {k: float(np.median(v)) for k, v in steps.items()}
    per_crop_batched = float(np.median(np.array(steps["cnn"]) / np.maximum(candidates, 1)))
    return {"frames": len(shots), "width": int(shots[0][0].shape[1]), "height": int(shots[0][0].shape[0]),
            "candidates_median": float(np.median(candidates)), "ms_median": med,
            "cnn_ms_per_crop_batched": per_crop_batched, "cnn_ms_per_crop_one_by_one": float(np.median(single)),
            "batching_speedup": float(np.median(single)) / per_crop_batched}


def bench_geometry(points: int = 2_000_000) -> dict:
    """The geometry stage's measure() on a synthetic L of ``points`` dense points (1 mm noise)."""
    from components.geometry.measure import GeometryConfig, measure
    from schemas.planning import Patch

    rng = np.random.default_rng(0)
    n = points // 2
    a = np.column_stack([rng.uniform(2.1, 3.6, n), 1.6 + rng.normal(0, 1e-3, n), rng.uniform(0, 1.98, n)])
    b = np.column_stack([3.6 + rng.normal(0, 1e-3, n), rng.uniform(0.855, 1.6, n), rng.uniform(0, 1.98, n)])
    pa = Patch(id=0, normal=(0, -1, 0), d=1.6, centroid_m=(2.85, 1.6, 0.99), axis_u=(1, 0, 0), axis_v=(0, 0, 1),
               extent_u_m=(-0.75, 0.75), extent_v_m=(-0.99, 0.99), area_m2=2.97, points=n, vertical=True)
    pb = Patch(id=1, normal=(-1, 0, 0), d=3.6, centroid_m=(3.6, 1.2275, 0.99), axis_u=(0, -1, 0), axis_v=(0, 0, 1),
               extent_u_m=(-0.3725, 0.3725), extent_v_m=(-0.99, 0.99), area_m2=1.47, points=n, vertical=True)
    t = time.perf_counter()
    report, _ = measure(np.vstack([a, b]), [pa, pb], GeometryConfig())
    return {"points": points, "s": time.perf_counter() - t, "surfaces": len(report.surfaces)}


def bench_anomalies(unit, shots) -> dict:
    """The anomaly pipeline's steps per frame (close views, 0.38 m), beside the paper's plain
    2-D steps alone (blur, CLAHE, Canny, morphology): what the refinement, the lasers' fusion, the
    3-D residual and the merge onto the wall cost on top."""
    from components.anomalies.edges import EdgeConfig, dense_edges, detect
    from components.anomalies.pipeline import AnomalyPipeline, PipelineConfig
    from components.sensing.depth import fused_depth
    from components.anomalies.creases import creases
    from schemas.planning import Patch
    from schemas.site import NominalSurface

    K, D = unit.published_K, unit.published_D
    face = NominalSurface(id="wall_a", start_m=(2.1, 1.6), end_m=(3.6, 1.6), height_m=1.98)
    cfg = PipelineConfig()
    pipe = AnomalyPipeline(cfg, [("wall_a", Patch.of_nominal(0, face))])
    votes = pipe.votes  # the product's merge (its config: alignment, area reach, fusion), timed step by step
    steps = {k: [] for k in ("paper_2d", "fused_depth", "creases", "detect", "residual", "merge", "total")}
    for rgb, depth, T in shots:
        t0 = time.perf_counter()
        dense_edges(rgb, EdgeConfig(), 0.8)
        t1 = time.perf_counter()
        fused, _ = fused_depth(depth, K, D, T, None)
        t2 = time.perf_counter()
        off = creases(fused, K)
        t3 = time.perf_counter()
        r = detect(rgb, fused, K, cfg.edges, exclude=off)
        t4 = time.perf_counter()
        res = pipe.residual(depth, fused, K)
        t5 = time.perf_counter()
        votes.add(r.mask, r.valid, fused, K, D, T, r.reliability, r.coverage, res, cut=r.cut)
        t6 = time.perf_counter()
        for k, v in zip(steps, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t6 - t1)):
            steps[k].append(1e3 * v)
    t0 = time.perf_counter()
    result = votes.result("min")
    end_ms = 1e3 * (time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in steps.items()}
    return {"width": int(shots[0][0].shape[1]), "height": int(shots[0][0].shape[0]), "frames": len(shots),
            "ms_median": med, "pipeline_vs_paper_2d": med["total"] / med["paper_2d"], "merge_at_end_ms": end_ms,
            "candidates": len(result.anomalies)}


def capture_rate(run: Path) -> dict:
    import json

    from runtime.recording import Recording

    with Recording(run) as rec:
        st = [(m.log_time, json.loads(m.data)) for m in rec.messages(topics=["scanner/status"])]
        wall = [(m.publish_time, json.loads(m.data)) for m in rec.messages(topics=["scanner/status"])]
    views = st[-1][1]["views"]
    sim_s = (st[-1][0] - st[0][0]) / 1e9
    wall_s = (wall[-1][0] - wall[0][0]) / 1e9
    return {"run": str(run), "scan_views": views, "sim_s_per_view": sim_s / max(views, 1),
            "wall_s_per_view": wall_s / max(views, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--mission", type=Path, help="a finished run of missions/explore.yaml: stage 3's capture rate")
    a = ap.parse_args()
    if a.mission is None:  # the stage-3 run the mapping benchmark made, if it is still there
        import json

        m = (REPO / "bench" / "results" / "mapping.json")
        run = json.loads(m.read_text()).get("mission", {}).get("run") if m.exists() else None
        a.mission = Path(run) if run and Path(run).exists() else None
    unit, shots = frames(a.frames)
    _, close = frames(a.frames, standoff_m=0.38)
    out = {"screws": bench_screws(unit, shots), "anomalies": bench_anomalies(unit, close), "geometry": bench_geometry()}
    if a.mission:
        out["stage3"] = capture_rate(a.mission)
        out["keeps_up"] = out["screws"]["ms_median"]["total"] / 1e3 < out["stage3"]["wall_s_per_view"]
        out["anomalies_keep_up"] = out["anomalies"]["ms_median"]["total"] / 1e3 < out["stage3"]["wall_s_per_view"]
    write_result("detection", out)
    s = out["screws"]
    print(f"screws at {s['width']}x{s['height']}: {s['ms_median']['total']:.0f} ms/frame "
          f"(hough {s['ms_median']['hough']:.0f}, crops {s['ms_median']['crops']:.0f}, cnn {s['ms_median']['cnn']:.0f}, "
          f"{s['candidates_median']:.0f} candidates); cnn per crop {s['cnn_ms_per_crop_batched']:.2f} ms batched vs "
          f"{s['cnn_ms_per_crop_one_by_one']:.2f} one by one ({s['batching_speedup']:.1f}x)")
    an = out["anomalies"]
    print(f"anomalies at {an['width']}x{an['height']}: {an['ms_median']['total']:.0f} ms/frame (paper's 2-D steps alone "
          f"{an['ms_median']['paper_2d']:.0f} ms: {an['pipeline_vs_paper_2d']:.1f}x; merge at the end "
          f"{an['merge_at_end_ms']:.0f} ms)")
    print(f"geometry on {out['geometry']['points'] / 1e6:.1f} M points: {out['geometry']['s']:.1f} s")
    if "stage3" in out:
        print(f"stage 3: {out['stage3']['wall_s_per_view']:.2f} s wall per view; keeps up: {out['keeps_up']}")


if __name__ == "__main__":
    main()
