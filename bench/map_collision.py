"""The arm controller's collision checks against the map: this tree against an earlier commit.

The arm controller spends most of stage 1 in ``MapCollision.blocked`` (py-spy on a whole
inspection: 68 % of the arm's CPU, the arm the busiest process of the stage): every sample of a
trajectory and of an RRT-Connect edge puts the robot's body (~6000 surface points, in the coarse
5 cm grid and the fine 2 cm one) into voxels. Measured: ``_Layer.states`` on one body and
``blocked`` per trajectory sample, on the same map (the L-shaped mockup as the mapper holds it:
walls and floor occupied, the rest free, the fine box around the mockup, the space above 2 m not
yet seen) and the same 20 trajectories of 100 samples. With ``--baseline REV`` the same
measurement runs on commit ``REV``'s code (a git worktree; this file's measuring code), rounds
interleaved, medians kept; the answers (blocked where, why) must agree or the benchmark fails.

Writes ``bench/results/map_collision.json``.

    .venv/bin/python bench/map_collision.py [--repeat N] [--baseline REV [--rounds 3]]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from bench.common import worktree, write_result  # noqa: E402  (this tree's, whatever code is measured)

CODE = Path(sys.argv[sys.argv.index("--code") + 1]) if "--code" in sys.argv else REPO  # whose components/
sys.path.insert(0, str(CODE))

import numpy as np  # noqa: E402

from components.arm.kinematics import Kinematics  # noqa: E402
from components.arm.map_collision import MapCollision  # noqa: E402
from components.mapping.grid import GridSpec, OccupancyGrid  # noqa: E402
from components.mapping.replica import info_of  # noqa: E402

SOLIDS = [((2.1, 1.6, 0.0), (3.6, 1.7, 1.98)), ((3.6, 0.855, 0.0), (3.7, 1.7, 1.98)),  # wall_a, wall_b
          ((-1.0, -1.5, -0.05), (6.8, 3.3, 0.0))]  # the floor


def mapped(lo, hi, resolution: float) -> OccupancyGrid:
    grid = OccupancyGrid(GridSpec.from_bounds(lo, hi, resolution))
    centres = grid.spec.centers(np.arange(grid.spec.size))
    occupied = np.zeros(grid.spec.size, bool)
    for low, high in SOLIDS:
        occupied |= np.all((centres - resolution / 2 < np.array(high)) & (centres + resolution / 2 > np.array(low)), axis=1)
    grid.set_values(np.arange(grid.spec.size), np.where(occupied, grid.model.clamp_max, grid.model.clamp_min).astype(np.float32))
    return grid


def collision_map(kin: Kinematics) -> MapCollision:
    mc = MapCollision(kin)
    for name, grid, on_info in (("coarse", mapped((-1.0, -1.5, 0.0), (6.8, 3.3, 2.9), 0.05), mc.on_info),
                                ("fine", mapped((1.9, 0.7, 0.0), (3.8, 1.8, 2.1), 0.02), mc.on_fine_info)):
        on_info(info_of(name, grid))
        layer = mc.coarse if name == "coarse" else mc.fine
        layer.replica.grid.set_values(np.arange(grid.spec.size), grid.log_odds)
    spec = mc.coarse.replica.spec
    mc.coarse.replica.grid.known[spec.centers(np.arange(spec.size))[:, 2] > 2.0] = False
    return mc


def best_of(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def measure(repeat: int) -> dict:
    kin = Kinematics()
    mc = collision_map(kin)
    rng = np.random.default_rng(0)
    start = np.array([2.4, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0])  # the kit towards wall_a
    here = mc.touched(start, grow=1)
    # trajectories as the controller checks them: 100 samples between two postures
    paths = [np.linspace(start, start + rng.normal(0, 0.3, 7) * [1.0, 1, 0.5, 0.5, 1, 1, 1], 100) for _ in range(20)]
    pts = mc.coarse.body.points(start)

    def check():
        return [None if (b := mc.blocked(p, False, here=here)) is None else [b.index, b.reason] for p in paths]

    t_states, _ = best_of(lambda: [mc.coarse.states(pts) for _ in range(100)], repeat)
    t_check, answers = best_of(check, repeat)
    samples = sum(len(p) if r is None else r[0] + 1 for p, r in zip(paths, answers))
    return {"body_points": len(pts), "paths": len(paths), "blocked": sum(r is not None for r in answers),
            "samples_judged": samples, "states_ms": 10 * t_states, "blocked_ms_per_sample": 1e3 * t_check / samples,
            "answers": answers}


def baseline(rev: str, repeat: int) -> dict:
    """This measurement on commit ``rev``'s code, in a temporary git worktree."""
    with worktree(rev) as work:
        out = subprocess.run([sys.executable, __file__, "--measure", "--code", str(work), "--repeat", str(repeat)],
                             check=True, capture_output=True, text=True)
        return json.loads(out.stdout.strip().splitlines()[-1])


def median(runs: list[dict], key: str) -> float:
    return float(np.median([r[key] for r in runs]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline", help="also measure this earlier commit, for a before/after table")
    ap.add_argument("--rounds", type=int, default=3, help="with --baseline: interleaved runs of each")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)  # one measurement, as JSON on stdout
    ap.add_argument("--code", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(args.repeat)))
        return
    here, before = [], []
    for _ in range(args.rounds if args.baseline else 1):  # interleaved, so both see the same machine
        if args.baseline:
            before.append(baseline(args.baseline, args.repeat))
        here.append(measure(args.repeat))
    out = {k: v for k, v in here[0].items() if k != "answers"}
    out.update(states_ms=median(here, "states_ms"), blocked_ms_per_sample=median(here, "blocked_ms_per_sample"))
    line = f"states of {out['body_points']} body points {out['states_ms']:.3f} ms; blocked() " \
           f"{out['blocked_ms_per_sample']:.3f} ms per sample"
    if before:
        assert all(b["answers"] == here[0]["answers"] for b in before), "the baseline's answers differ"
        out["baseline"] = {"commit": args.baseline, "rounds": args.rounds, "states_ms": median(before, "states_ms"),
                           "blocked_ms_per_sample": median(before, "blocked_ms_per_sample")}
        out["speedup"] = {k: out["baseline"][k] / out[k] for k in ("states_ms", "blocked_ms_per_sample")}
        line += f" (at {args.baseline}: {out['baseline']['states_ms']:.3f}, " \
                f"{out['baseline']['blocked_ms_per_sample']:.3f}; {out['speedup']['blocked_ms_per_sample']:.2f}x)"
    print(line)
    write_result("map_collision", {"repeat": args.repeat, **out})


if __name__ == "__main__":
    main()
