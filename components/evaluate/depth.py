"""The D415 depth a detector lifts its pixels by, against the truth: the stereo as measured and
each way the laser finders may correct it (``sensing.depth.fused_depth``: plane, offset, none).

A truth-holder's measurement (it casts rays in the run's scene from the captures' true poses,
``sim/_truth/captures``): at a grid of pixels of every capture of a stage, the depth the wall
really is at minus each candidate's, in mm. The finders' readings reach the D415's image through
the believed poses of both sensors, so what they correct is the stereo's error plus their own
chain's; which one places pixels best is measured here, not assumed.

    python -m components.evaluate.depth RUN_DIR [--stage close_scan] [--max-depth 0.5] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from components.evaluate.run_scene import run_scene
from components.sensing.depth import fused_depth
from components.sim.render import Raycaster
from runtime.bundles import recorded_captures
from runtime.recording import Recording
from schemas.capture import pose_matrix
from schemas.robot import CaptureTruth

MODES = ("plane", "offset", "none")


def _true_poses(rec: Recording, sensor: str) -> dict[str, np.ndarray]:
    poses = {}
    for m in rec.messages(topics=["sim/_truth/captures"]):
        t = CaptureTruth.codec().decode(m.data)
        if t.sensor == sensor:
            poses[t.capture_id] = pose_matrix(t.position_m, t.orientation_xyzw)
    return poses


def depth_errors(run_dir: Path, stage: str = "close_scan", sensor: str = "d415", finders: str = "lrf",
                 max_depth_m: float = 0.5, grid: tuple[int, int] = (7, 10)) -> dict:
    """Per correction mode: median / p90 / p99 / mean of |depth - true depth| (mm) over the stage's
    captures (the mean carries the stereo's few flying pixels at a wall's edge, the same in every mode)."""
    caster = Raycaster(run_scene(run_dir).meshes)
    errors: dict[str, list[np.ndarray]] = {m: [] for m in MODES}
    frames = 0
    with Recording(run_dir) as rec:
        truth = _true_poses(rec, sensor)
        for cap in recorded_captures(rec):
            f = cap.get(sensor)
            if not cap.capture_id.startswith(stage) or cap.capture_id not in truth or f is None or f.depth is None:
                continue
            stereo, K, T = f.depth_array(), f.K(), truth[cap.capture_id]
            h, w = stereo.shape
            v, u = (a.ravel() for a in np.meshgrid(np.linspace(0.05 * h, 0.95 * h, grid[0]),
                                                    np.linspace(0.05 * w, 0.95 * w, grid[1]), indexing="ij"))
            rays = (T[:3, :3] @ (np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]))).T  # z = 1 in the camera
            lengths = np.linalg.norm(rays, axis=1)
            t = caster.cast(np.repeat(T[None, :3, 3], len(rays), 0).astype(np.float32),
                            (rays / lengths[:, None]).astype(np.float32))["t"]
            z_true = t / lengths
            ui, vi = u.astype(int), v.astype(int)
            on_wall = np.isfinite(z_true) & (z_true <= max_depth_m) & np.isfinite(stereo[vi, ui]) & (stereo[vi, ui] > 0)
            lrf = cap.get(finders)
            ranges = lrf.ranges if lrf is not None else None
            frames += 1
            for mode in MODES:
                depth, _ = fused_depth(stereo, K, f.distortion(), f.pose, ranges, max_depth_m, mode)
                errors[mode].append(np.abs(depth[vi, ui] - z_true)[on_wall] * 1000)
    out = {"run": str(run_dir), "stage": stage, "frames": frames}
    for mode, parts in errors.items():
        e = np.concatenate(parts) if parts else np.zeros(0)
        if not len(e):
            out[mode] = {"pixels": 0}
            continue
        q50, q90, q99 = (float(x) for x in np.percentile(e, [50, 90, 99]))
        out[mode] = {"median_mm": q50, "p90_mm": q90, "p99_mm": q99, "mean_mm": float(e.mean()), "pixels": int(len(e))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--stage", default="close_scan")
    ap.add_argument("--max-depth", type=float, default=0.5, help="m: farther is not the wall (the anomaly detector's cut)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    result = depth_errors(args.run_dir, args.stage, max_depth_m=args.max_depth)
    text = json.dumps(result, indent=1)
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
