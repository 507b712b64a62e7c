"""Mapping and planning speed, peers side by side in the same run, and the three-stage mission.

- map integration of the same Kinect frames: qam's projective update vs OctoMap's
  ``insertPointCloud`` (pyoctomap) at the same resolution, points per second;
- frontier update after each frame on a >= 1 M voxel grid: incremental (``FrontierMap.update``)
  vs the full scan, ms per update (and that they agree);
- next-best-view scoring of all candidates of a target volume, ms;
- visiting order at 50, 200 and 1000 viewpoints: greedy, qam's deterministic 2-opt/Or-opt, and
  fast-tsp's timed search: tour length and solve time;
- the mission (``missions/explore.yaml``): sim and wall time per stage, and the coverage the
  evaluator measures (recorded depth at the true poses against the observable surface).

Writes ``bench/results/mapping.json``.

    .venv/bin/python bench/mapping.py [--frames N] [--mission RUN_DIR | --run-mission]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402


def kinect_frames(n: int):
    """Real Kinect frames of the sim (noise, multipath, flying pixels) from poses around the site."""
    from components.arm.kinematics import Kinematics
    from components.scene.generator import generate
    from components.sim import sensors
    from components.sim.cameras import KINECT, CameraUnit
    from components.sim.render import Raycaster
    from schemas.scene import SceneSpec

    scene = generate(SceneSpec(), 7)
    caster = Raycaster(scene.meshes)
    unit = CameraUnit.build(KINECT, np.random.default_rng(1), KINECT.width)
    kin = Kinematics()
    rng = np.random.default_rng(2)
    frames = []
    while len(frames) < n:
        q = kin.random_configuration(rng, 0.05)
        pose = kin.fk(q, "kinect_optical")
        hits, _ = caster.render(unit.rays, pose.rotation, pose.translation, None, with_color=False)
        depth = sensors.kinect_depth(hits, unit, caster, pose.translation, pose.rotation, rng)
        if (depth > 0).mean() > 0.5:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = pose.rotation, pose.translation
            frames.append((depth, T))
    return unit, frames


def bench_integration(unit, frames, resolution: float) -> dict:
    import pyoctomap

    from components.mapping.grid import GridSpec, OccupancyGrid
    from components.mapping.integrate import Camera, back_project, drop_edges, measure

    spec = GridSpec.from_bounds((-1.0, -1.5, 0.0), (6.8, 3.3, 2.9), resolution)
    cam = Camera(unit.published_K, unit.published_D, unit.width, unit.height)
    clouds = []
    for depth, T in frames:  # OctoMap gets the same points qam integrates (edge-filtered, undistorted)
        d = cam.undistort(drop_edges(np.where(depth <= 4.5, depth, 0).astype(np.float32)))
        clouds.append((back_project(d, cam.K) @ T[:3, :3].T + T[:3, 3], T[:3, 3]))
    points = sum(len(c) for c, _ in clouds)
    qam_t, octo_t = [], []
    for _ in range(2):  # interleaved repeats
        grid = OccupancyGrid(spec)
        t = time.perf_counter()
        for depth, T in frames:
            grid.update(*measure(spec, cam, depth, T))
        qam_t.append(time.perf_counter() - t)
        tree = pyoctomap.OcTree(resolution)
        t = time.perf_counter()
        for pts, origin in clouds:
            tree.insertPointCloud(pts.astype(np.float64), origin.astype(np.float64), max_range=4.5)
        octo_t.append(time.perf_counter() - t)
    q, o = min(qam_t), min(octo_t)
    return {"frames": len(frames), "points": points, "resolution_m": resolution, "grid_voxels": spec.size,
            "qam_points_per_s": points / q, "octomap_points_per_s": points / o, "qam_ms_per_frame": 1e3 * q / len(frames),
            "octomap_ms_per_frame": 1e3 * o / len(frames), "ratio_qam_over_octomap": o / q,
            "octomap_leafs": int(tree.getNumLeafNodes()), "qam_known": int(grid.known.sum())}


def bench_frontiers(unit, frames, bounds=((-2.0, -2.5, 0.0), (8.0, 4.3, 3.0))) -> dict:
    """Incremental vs full-scan frontier update after each frame. The default bounds are the lab
    room with a margin (200 x 136 x 60 = 1.6 M voxels at 5 cm); a larger bounded space with the
    same frames shows what the paper names as its weakness: the scan grows with the space."""
    from components.mapping.frontiers import FrontierMap, full_frontiers
    from components.mapping.grid import GridSpec, OccupancyGrid
    from components.mapping.integrate import Camera, measure

    spec = GridSpec.from_bounds(*bounds, 0.05)
    grid = OccupancyGrid(spec)
    fm = FrontierMap(spec)
    fm.update(grid.state(), np.array([0], np.int64))  # compile (numba caches it) outside the timing
    cam = Camera(unit.published_K, unit.published_D, unit.width, unit.height)
    inc, full, changed, agree = [], [], [], True
    for depth, T in frames:
        _, state_changed = grid.update(*measure(spec, cam, depth, T))
        state = grid.state()
        t = time.perf_counter()
        fm.update(state, state_changed)
        inc.append(time.perf_counter() - t)
        t = time.perf_counter()
        mask = full_frontiers(state, spec.shape)
        full.append(time.perf_counter() - t)
        agree &= bool(np.array_equal(mask, fm.mask))
        changed.append(len(state_changed))
    later = slice(len(frames) // 2, None)  # once the map exists, an update changes a part of it
    return {"voxels": spec.size, "bounds_m": [list(b) for b in bounds], "updates": len(frames), "agree": agree,
            "incremental_ms_median": 1e3 * float(np.median(inc[later])), "full_ms_median": 1e3 * float(np.median(full[later])),
            "changed_voxels_median": float(np.median(changed[later])),
            "ratio_full_over_incremental": float(np.median(full[later]) / np.median(inc[later])),
            "incremental_ms_first": 1e3 * inc[0], "full_ms_first": 1e3 * full[0]}


def bench_nbv(unit, frames) -> dict:
    from components.mapping.grid import GridSpec, OccupancyGrid
    from components.mapping.integrate import Camera, measure
    from components.nbv.node import FOV, fibonacci_sphere
    from components.planning.raycast import frustum_rays, mean_entropy, visible_voxels
    from components.planning.stage import look_at
    from schemas.site import Box

    target = Box(min_m=(1.9, 0.7, 0.0), max_m=(3.8, 1.8, 2.1))
    spec = GridSpec.from_bounds(target.min_m, target.max_m, 0.02)
    grid = OccupancyGrid(spec)
    cam = Camera(unit.published_K, unit.published_D, unit.width, unit.height)
    for depth, T in frames[:6]:
        grid.update(*measure(spec, cam, depth, T))
    state = grid.state()
    cands = [target.center + 1.6 * d for d in fibonacci_sphere(300)]
    hfov, vfov, near, far = FOV["kinect_optical"]
    rays0 = frustum_rays(hfov, vfov, 12, 9)
    t = time.perf_counter()
    scores = [mean_entropy(grid.probability(visible_voxels(spec, state, e, rays0 @ look_at(e, target.center).T, near, far,
                                                           step_m=spec.resolution))) for e in cands]
    dt = time.perf_counter() - t
    return {"candidates": len(cands), "voxels": spec.size, "ms_all": 1e3 * dt, "ms_per_candidate": 1e3 * dt / len(cands),
            "best_entropy": float(max(scores))}


def bench_tsp() -> dict:
    import fast_tsp

    from components.planning.tour import _improve, greedy_order, path_length

    rng = np.random.default_rng(0)
    out = {}
    for n in (50, 200, 1000):
        pts = np.column_stack([rng.uniform(0, 5.8, n), rng.uniform(0.2, 2.0, n), rng.uniform(0.2, 2.4, n)])
        start = np.array([0.5, 0.0, 1.5])
        row = {}
        t = time.perf_counter()
        g = greedy_order(pts, start)
        row["greedy"] = {"length_m": path_length(pts, g, start), "s": time.perf_counter() - t}
        if n <= 200:
            allp = np.vstack([start[None], pts])
            d = np.linalg.norm(allp[:, None] - allp[None], axis=2)
            t = time.perf_counter()
            route = _improve(d, [0] + [i + 1 for i in g])
            row["qam_2opt_oropt"] = {"length_m": path_length(pts, [r - 1 for r in route[1:]], start),
                                     "s": time.perf_counter() - t}
        allp = np.vstack([start[None], pts])
        dm = np.zeros((n + 2, n + 2))
        dm[:-1, :-1] = np.linalg.norm(allp[:, None] - allp[None], axis=2)
        t = time.perf_counter()
        tour = fast_tsp.find_tour(np.rint(dm * 1000).astype(int).tolist(), duration_seconds=2.0)
        dt = time.perf_counter() - t
        k = tour.index(0)
        tour = tour[k:] + tour[:k]
        tour = ([0] + tour[2:][::-1]) if tour[1] == n + 1 else [x for x in tour if x != n + 1]
        row["fast_tsp_2s"] = {"length_m": path_length(pts, [x - 1 for x in tour[1:]], start), "s": dt}
        for k2 in list(row):
            row[k2]["vs_greedy"] = row[k2]["length_m"] / row["greedy"]["length_m"]
        out[str(n)] = row
    return out


def stage_times(run_dir: Path) -> dict:
    from components.evaluate.coverage import coverage
    from runtime.recording import Recording
    from schemas.planning import StageCommand, StageStatus

    starts, ends = {}, {}
    with Recording(run_dir) as rec:
        for m in rec.messages(topics=["sequencer/stage", "sequencer/summary"]):
            if m.topic.endswith("stage"):
                starts[StageCommand.codec().decode(m.data).stage] = (m.log_time, m.publish_time)
            else:
                s = StageStatus.codec().decode(m.data)
                ends[s.stage] = (m.log_time, m.publish_time, s)
        captures = {}
        for m in rec.messages(topics=["sim/captures"]):
            from schemas.robot import CaptureInfo

            cid = CaptureInfo.codec().decode(m.data).capture_id
            captures.setdefault(cid.split("_")[0], set()).add(cid)
    out = {}
    for stage, (sim0, wall0) in starts.items():
        if stage not in ends:
            continue
        sim1, wall1, s = ends[stage]
        out[stage] = {"sim_s": (sim1 - sim0) / 1e9, "wall_s": (wall1 - wall0) / 1e9, "views": s.views,
                      "state": s.state, "detail": s.detail}
    if "explore" in out:
        out["explore"]["coverage"] = coverage(run_dir, "kinect", captures=captures.get("explore")).fraction
    if "scan" in out:
        out["scan"]["coverage"] = coverage(run_dir, "d415", ["wall_a", "wall_b"], captures.get("scan"),
                                           match_m=0.02).fraction
    out["total_wall_s"] = sum(v["wall_s"] for v in out.values() if isinstance(v, dict))
    out["stages_1_3_wall_s"] = sum(out[k]["wall_s"] for k in ("explore", "nbv", "segment", "scan") if k in out)
    if "geometry" in out:
        from components.evaluate.geometry import evaluate

        out["geometry"]["vs_truth"] = evaluate(run_dir)
    if "screws" in out:
        from components.evaluate.screws import evaluate as evaluate_screws

        r = evaluate_screws(run_dir, ["wall_a", "wall_b"])
        out["screws"]["vs_truth"] = {k: v for k, v in r.items() if k != "screws"}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--mission", type=Path, help="a finished run of missions/explore.yaml to time and evaluate")
    ap.add_argument("--run-mission", action="store_true", help="run missions/explore.yaml first")
    a = ap.parse_args()
    unit, frames = kinect_frames(a.frames)
    out = {"integration": bench_integration(unit, frames, 0.05), "frontiers": bench_frontiers(unit, frames),
           "frontiers_large_space": bench_frontiers(unit, frames, ((-6.0, -6.0, 0.0), (12.0, 8.0, 5.0))),
           "nbv_scoring": bench_nbv(unit, frames), "tsp": bench_tsp()}
    run = a.mission
    if a.run_mission:
        run = Path(tempfile.mkdtemp(prefix="qam-bench-explore-")) / "run"
        subprocess.run([sys.executable, "-m", "runtime.cli", "-q", "run", str(REPO / "missions" / "explore.yaml"),
                        "--out", str(run)], check=True, cwd=REPO)
    if run is not None:
        out["mission"] = {"run": str(run), **stage_times(run)}
    write_result("mapping", out)
    i = out["integration"]
    print(f"integration: qam {i['qam_points_per_s'] / 1e6:.2f} M pts/s, OctoMap {i['octomap_points_per_s'] / 1e6:.2f} M pts/s"
          f" ({i['ratio_qam_over_octomap']:.1f}x)")
    for f in (out["frontiers"], out["frontiers_large_space"]):
        print(f"frontiers at {f['voxels'] / 1e6:.2f} M voxels: incremental {f['incremental_ms_median']:.1f} ms, full "
              f"{f['full_ms_median']:.1f} ms ({f['ratio_full_over_incremental']:.1f}x), agree={f['agree']}")
    print(f"nbv scoring: {out['nbv_scoring']['ms_all']:.0f} ms for {out['nbv_scoring']['candidates']} candidates")
    for n, row in out["tsp"].items():
        print(f"tsp {n}: " + ", ".join(f"{k} {v['length_m']:.1f} m ({v['vs_greedy']:.3f}) {v['s']:.2f} s" for k, v in row.items()))
    if "mission" in out:
        for k, v in out["mission"].items():
            print(k, v)


if __name__ == "__main__":
    main()
