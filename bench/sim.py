"""Simulator speed: frames per second per sensor, IK solves, Ruckig plans and collision checks per second.

Peers side by side in the same run: the ray-cast renderer qam uses (Open3D/Embree, with texture
sampling and a shadow ray) against pybullet's TinyRenderer on the same textured scene at 640x480;
and with ``--baseline REV`` the same benchmark of an earlier commit (checked out in a git worktree,
run with the same interpreter, right after): the sensor models' cost before and after a change.
Writes ``bench/results/sim.json``.

    .venv/bin/python bench/sim.py [--repeat N] [--baseline 0ec05ce [--rounds 3]]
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

import numpy as np  # noqa: E402

from bench.common import worktree, write_result  # noqa: E402
from components.arm.collision import CollisionChecker  # noqa: E402
from components.arm.kinematics import Kinematics  # noqa: E402
from components.arm.trajectory import Limits, Planner  # noqa: E402
from components.scene.generator import generate  # noqa: E402
from components.sim import color, sensors  # noqa: E402
from components.sim.cameras import D415, KINECT, CameraUnit  # noqa: E402
from components.sim.color import Light  # noqa: E402
from components.sim.pictures import Snapshot  # noqa: E402
from components.sim.render import Raycaster, pinhole_rays  # noqa: E402
from components.sweep.node import look_at_face  # noqa: E402
from schemas.scene import SceneSpec  # noqa: E402


def rate(fn, repeat: int) -> dict:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    med = float(np.median(times))
    return {"median_ms": med * 1e3, "per_s": 1.0 / med, "repeat": repeat}


def baseline(rev: str, repeat: int) -> dict:
    """The same benchmark at commit ``rev``, in a temporary git worktree."""
    with worktree(rev) as work:
        subprocess.run([sys.executable, str(work / "bench" / "sim.py"), "--repeat", str(repeat)], check=True,
                       cwd=work, capture_output=True)
        return json.loads((work / "bench" / "results" / "sim.json").read_text())


def median_of(runs: list[dict]) -> dict:
    """Per measurement, the run with the median time (the machine's noise is several percent)."""
    out: dict = {}
    for group in ("sensors", "renderer_640x480", "planning"):
        out[group] = {}
        for name, row in runs[0][group].items():
            if isinstance(row, dict):
                out[group][name] = sorted((r[group][name] for r in runs), key=lambda x: x["median_ms"])[len(runs) // 2]
            else:
                out[group][name] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--baseline", help="also run this benchmark at an earlier commit, for a before/after table")
    ap.add_argument("--rounds", type=int, default=3, help="with --baseline: interleaved runs of each, medians kept")
    a = ap.parse_args()
    if a.baseline:
        here, before = [], []
        for _ in range(a.rounds):  # interleaved, so both see the same machine
            before.append(baseline(a.baseline, a.repeat))
            here.append(measure(a.repeat))
        out = median_of(here)
        out["baseline"] = {"commit": a.baseline, "rounds": a.rounds, **median_of(before)}
    else:
        out = measure(a.repeat)
    write_result("sim", out)
    for group, rows in out.items():
        if group == "baseline":
            continue
        for name, row in rows.items():
            if isinstance(row, dict):
                print(f"{group:18s} {name:36s} {row['median_ms']:9.3f} ms  {row['per_s']:10.1f}/s")
            else:
                print(f"{group:18s} {name:36s} {row}")


def measure(repeat: int) -> dict:
    a = argparse.Namespace(repeat=repeat)
    scene = generate(SceneSpec(), 3)
    caster = Raycaster(scene.meshes)
    face = scene.face("wall_a")
    pos, rot = look_at_face(face, 0.75, 1.0, 0.5)
    light = Light((2.8, 0.6, 2.6), 0.9, 0.25, 4500.0)
    rng = np.random.default_rng(0)
    out: dict = {"sensors": {}, "renderer_640x480": {}, "planning": {}}

    def d415(scale):
        unit = CameraUnit.build(D415.scaled(scale), rng, D415.width)

        def capture():  # what the sim does per D415 capture: render, stereo depth, exposure, colour
            hits, radiance = caster.render(unit.rays, rot, pos, light)
            sensors.d415_depth(hits, radiance, unit, light, rng)
            color.develop(radiance, color.auto_exposure(radiance, np.isfinite(hits.depth)), rng)
        return capture

    kinect = CameraUnit.build(KINECT, rng, KINECT.width)
    kpos, krot = look_at_face(face, 0.75, 1.0, 1.6)

    def kinect_capture():  # render, ToF noise, multipath, flying pixels
        hits, _ = caster.render(kinect.rays, krot, kpos, None, with_color=False)
        sensors.kinect_depth(hits, kinect, caster, kpos, krot, rng)

    lrf_o = np.repeat(pos[None], 3, axis=0)
    lrf_d = np.repeat(rot[:, 2][None], 3, axis=0)
    out["sensors"]["d415_1280x720_rgbd"] = rate(d415(1.0), max(3, a.repeat // 3))
    out["sensors"]["d415_640x360_rgbd"] = rate(d415(0.5), a.repeat)
    out["sensors"]["kinect_512x424_depth"] = rate(kinect_capture, a.repeat)
    out["sensors"]["lrf_3_beams"] = rate(lambda: sensors.laser_ranges(caster, lrf_o, lrf_d, rng), 200)

    K = np.array([[554.3, 0, 320], [0, 554.3, 240], [0, 0, 1.0]])
    rays = pinhole_rays(K, 640, 480)
    out["renderer_640x480"]["raycast_depth"] = rate(lambda: caster.render(rays, rot, pos, None, with_color=False), a.repeat)
    out["renderer_640x480"]["raycast_rgb_shadows"] = rate(lambda: caster.render(rays, rot, pos, light), a.repeat)
    snap = Snapshot(scene, Path("/tmp/qam-bench-sim"), with_robot=False)
    out["renderer_640x480"]["pybullet_tinyrenderer_rgb_depth"] = rate(lambda: snap.render_camera(K, 640, 480, rot, pos),
                                                                       a.repeat)
    snap.close()
    r = out["renderer_640x480"]
    r["ratio_tiny_over_raycast_rgb"] = r["pybullet_tinyrenderer_rgb_depth"]["median_ms"] / r["raycast_rgb_shadows"]["median_ms"]

    kin = Kinematics()
    targets = [kin.fk(kin.random_configuration(np.random.default_rng(i), 0.1), "d415_optical") for i in range(50)]
    it = iter(range(10 ** 9))
    out["planning"]["ik_solve_from_rest"] = rate(lambda: kin.ik(targets[next(it) % 50], "d415_optical",
                                                                rng=np.random.default_rng(1)), 50)
    limits = Limits.for_robot(kin.velocity_limit, kin.lower, kin.upper)
    planner = Planner(limits)
    q0, q1 = kin.q_rest, kin.q_rest + 0.5
    out["planning"]["ruckig_segment_7dof"] = rate(lambda: planner.segment(q0, q1), 500)
    out["planning"]["ruckig_plan_and_sample_100hz"] = rate(lambda: planner.through(np.array([q0, q1]), 0.01), 50)
    checker = CollisionChecker(kin, [o for o in scene.meshes.objects if o.kind != "screw"])
    qs = [kin.random_configuration(np.random.default_rng(i)) for i in range(100)]
    it2 = iter(range(10 ** 9))
    out["planning"]["collision_check_self_and_scene"] = rate(lambda: checker.contacts(qs[next(it2) % 100]), 300)
    out["planning"]["collision_pairs"] = len(checker.geom.collisionPairs)
    return out


if __name__ == "__main__":
    main()
