"""Cross-source registration, one run: CICP vs plain (point-to-point) ICP vs Open3D's point-to-plane
ICP vs small_gicp vs KISS-ICP.

The pair is made by the sim's own sensors (``components.sim.clouds``): a dense local model (D415
frames of the mockup's corner from 0.5 m, floor to top edge, 2 mm spacing) and a sparse site model
(Kinect frames from the track) at 10:1 and 100:1 lower density per unit area. The dense one is
moved by a known transform (1.5 degrees about a random axis through its centre and 27 mm,
``--trials`` draws) and registered back; errors against the truth (rotation, and translation at the
local model's centre), time per registration on this machine (the site model's preparation, done
once per run, timed apart). Three cases: with the Kinect's multipath (as the sim produces it: the
mockup's concave corner comes out 1-4 cm too far); without it (noise and the cameras' calibration
errors); and ``calibrated`` (both cameras' intrinsics exact, no multipath: noise and density only),
which separates what registration can fix from what the clouds themselves get wrong: a method's
own bias (plain ICP's, from the density difference) shows only there.

Writes ``bench/results/registration.json`` (``--cases`` re-runs some, keeping the others' rows;
each case records the load average it ran under).

    .venv/bin/python bench/registration.py [--trials N] [--seed S] [--cases calibrated,...]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402
from components.registration.cicp import CICPConfig, cicp, surfels_of  # noqa: E402
from components.registration.icp import (estimate_normals, point_to_plane, point_to_point, pose_error,  # noqa: E402
                                         transform_points)
from components.sim.clouds import cross_source_pair, perturbation  # noqa: E402


def icp_open3d(source, target, prepared):
    return point_to_plane(source, target, prepared, schedule_m=(0.08, 0.03, 0.01)).transform


def icp_plain(source, target, prepared):
    return point_to_point(source, target, schedule_m=(0.08, 0.03, 0.01))


def cicp_run(source, target, prepared):
    return cicp(source, target, config=CICPConfig(), target_surfels=prepared).transform


def gicp_small(source, target, prepared):
    import small_gicp

    result = small_gicp.align(target, source, registration_type="GICP", downsampling_resolution=0.01,
                              max_correspondence_distance=0.08, num_threads=2)
    return np.asarray(result.T_target_source)


def kiss(source, target, prepared):
    from kiss_icp.registration import Registration

    from components.sim.clouds import spaced

    source = spaced(source, 0.005)  # KISS-ICP's own preprocessing: the frame voxelised at half its map's voxel
    T = np.eye(4)
    for dist in (0.08, 0.03, 0.01):  # KISS-ICP's own adaptive threshold needs a sequence; a schedule here
        T = Registration(50, 1e-4, 2).align_points_to_map(source, prepared, T, dist, dist / 3)
    return T


def prepare(method: str, target: np.ndarray, spacing_m: float):
    if method == "icp":
        return estimate_normals(target, radius_m=4 * spacing_m)
    if method == "cicp":
        return surfels_of(target, CICPConfig())
    if method == "kiss-icp":
        from kiss_icp.mapping import VoxelHashMap

        m = VoxelHashMap(voxel_size=max(0.01, spacing_m), max_distance=100.0, max_points_per_voxel=20)
        m.add_points(target)
        return m
    return None


METHODS = {"cicp": cicp_run, "plain_icp": icp_plain, "icp": icp_open3d, "small_gicp": gicp_small, "kiss-icp": kiss}


def available() -> list[str]:
    out = ["cicp", "plain_icp", "icp"]
    for name, module in (("small_gicp", "small_gicp"), ("kiss-icp", "kiss_icp")):
        try:
            __import__(module)
            out.append(name)
        except ImportError:
            print(f"{name}: not installed, skipped")
    return out


# (name, Kinect multipath, exact intrinsics): the sim's sensors; without the multipath; and with neither
# that nor the cameras' calibration errors, where what is left of an error is the method's own
CASES = {"with_multipath": (True, False), "without_multipath": (False, False), "calibrated": (False, True)}


def run(trials: int, seed: int, cases: list[str]) -> dict:
    methods = available()
    out = {}
    for name in cases:
        multipath, calibrated = CASES[name]
        dense, sites = cross_source_pair(seed, multipath=multipath, calibrated=calibrated)
        centre = dense.mean(axis=0)
        rng = np.random.default_rng(seed + 1)
        moves = [perturbation(1.5, 0.027, centre, rng) for _ in range(trials)]
        case = {}
        for ratio, site in sites.items():
            spacing = 0.002 * np.sqrt(ratio)
            rows = {}
            for m in methods:
                t0 = time.perf_counter()
                prepared = prepare(m, site, spacing)
                prep_s = time.perf_counter() - t0
                rot, trans, secs = [], [], []
                for P in moves:
                    source = transform_points(P, dense)
                    t0 = time.perf_counter()
                    T = METHODS[m](source, site, prepared)
                    secs.append(time.perf_counter() - t0)
                    r, t = pose_error(T, np.linalg.inv(P), centre)
                    rot.append(r)
                    trans.append(1e3 * t)
                rows[m] = {"rotation_deg_median": float(np.median(rot)), "translation_mm_median": float(np.median(trans)),
                           "rotation_deg_max": float(np.max(rot)), "translation_mm_max": float(np.max(trans)),
                           "seconds_median": float(np.median(secs)), "target_preparation_s": prep_s}
                print(f"{name} {ratio}:1 {m:10s} {rows[m]['rotation_deg_median']:.3f} deg "
                      f"{rows[m]['translation_mm_median']:6.1f} mm  {rows[m]['seconds_median']:.2f} s", flush=True)
            for m in methods:
                rows[m]["translation_vs_icp"] = rows[m]["translation_mm_median"] / rows["icp"]["translation_mm_median"]
                plain = rows["plain_icp"]
                rows[m]["rotation_vs_plain_icp"] = rows[m]["rotation_deg_median"] / plain["rotation_deg_median"]
                rows[m]["translation_vs_plain_icp"] = rows[m]["translation_mm_median"] / plain["translation_mm_median"]
                rows[m]["time_vs_icp"] = rows[m]["seconds_median"] / rows["icp"]["seconds_median"]
            case[f"{ratio}:1"] = {"site_points": len(site), "dense_points": len(dense), "methods": rows,
                                  "load_average": os.getloadavg()[0]}  # seconds from a busy machine say so
        out[name] = case
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    args = ap.parse_args()
    cases = args.cases.split(",")
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    results = run(args.trials, args.seed, cases)
    previous = REPO / "bench" / "results" / "registration.json"
    if set(cases) != set(CASES) and previous.exists():  # a subset re-run: the other cases as they were
        kept = json.loads(previous.read_text()).get("cases", {})
        results = {name: results[name] if name in results else kept[name] for name in CASES if name in results or name in kept}
    write_result("registration", {"trials": args.trials, "seed": args.seed, "perturbation": "1.5 deg, 27 mm",
                                  "cases": results})


if __name__ == "__main__":
    main()
