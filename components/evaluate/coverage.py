"""Coverage, measured the evaluator's way: from the recorded depth frames at their *true* poses,
against the observable surface the scene exported (``scene/observable.npz``), never from what the
planners believe.

Each recorded depth frame of a sensor is back-projected (its published calibration) from the pose
the sim's truth topic gives for that capture; the observable surfels within ``match_m`` of a point
are covered. Only the surfels inside the site's bounded space count (the stage explores that
space); surfels the sensors did see but the sampled poses had missed count as observable too (the
observable set is a sample, so it errs on the small side).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from runtime.mission import parse_mission
from runtime.recording import Recording
from schemas.capture import pose_matrix
from schemas.robot import CaptureTruth
from schemas.sensors import CameraCalibration, RawImage


@dataclass
class CoverageResult:
    sensor: str
    captures: int
    observable_m2: float
    covered_m2: float
    by_object: dict[str, dict[str, float]]
    missed: np.ndarray | None = None  # (n, 3) observable surfels no frame saw

    @property
    def fraction(self) -> float:
        return self.covered_m2 / self.observable_m2 if self.observable_m2 else 0.0


def _frames(rec: Recording, sensor: str, captures: set[str] | None):
    """(capture_id, depth, calibration, true pose) for every recorded frame of ``sensor``."""
    truth = {}
    for m in rec.messages(topics=["sim/_truth/captures"]):
        t = CaptureTruth.codec().decode(m.data)
        if t.sensor == sensor:
            truth[(t.header.stamp_ns, t.frame_id)] = t
    depth_topic, cal_topic = f"sim/{sensor}_depth", f"sim/{sensor}_calibration"
    depths = {}
    for m in rec.messages(topics=[depth_topic]):
        img = RawImage.codec().decode(m.data)
        depths[(img.header.stamp_ns, img.header.frame_id)] = img
    for m in rec.messages(topics=[cal_topic]):
        cal = CameraCalibration.codec().decode(m.data)
        key = (cal.header.stamp_ns, cal.header.frame_id)
        t = truth.get(key)
        if key in depths and t is not None and (captures is None or t.capture_id in captures):
            yield t.capture_id, depths[key].to_numpy(), cal, pose_matrix(t.position_m, t.orientation_xyzw)


def coverage(run_dir: Path, sensor: str = "kinect", objects: list[str] | None = None, captures: set[str] | None = None,
             match_m: float = 0.05, step_px: int = 2) -> CoverageResult:
    import cv2

    run_dir = Path(run_dir)
    data = np.load(run_dir / "scene" / "observable.npz")
    names = [str(n) for n in data["names"]]
    points, area, obj = data["points"].astype(np.float64), data["area_m2"].astype(np.float64), data["object_index"]
    mission = parse_mission((run_dir / "mission.yaml").read_text(), str(run_dir / "mission.yaml"))
    keep = np.ones(len(points), bool)
    if mission.site is not None:
        b = mission.site.bounds
        keep &= np.all((points >= np.array(b.min_m) - 1e-6) & (points <= np.array(b.max_m) + 1e-6), axis=1)
    if objects is not None:
        keep &= np.isin(obj, [names.index(o) for o in objects if o in names])
    observable = keep & data[f"observable_{sensor}"]
    tree = cKDTree(points)
    seen = np.zeros(len(points), bool)
    n = 0
    with Recording(run_dir) as rec:
        for _, depth, cal, T in _frames(rec, sensor, captures):
            n += 1
            K, D = cal.matrix(), np.array(cal.D or [0, 0, 0, 0, 0], float)
            v, u = np.nonzero(depth[::step_px, ::step_px] > 0)
            z = depth[::step_px, ::step_px][v, u].astype(np.float64)
            px = np.stack([u * step_px, v * step_px], -1).reshape(-1, 1, 2).astype(np.float64)
            xy = cv2.undistortPoints(px, K, D).reshape(-1, 2)
            world = np.column_stack([xy * z[:, None], z]) @ T[:3, :3].T + T[:3, 3]
            for near in tree.query_ball_point(world, match_m, return_sorted=False):
                seen[near] = True
    counted = keep & (observable | seen)  # seen surfels are observable by definition
    by_object = {}
    for i, name in enumerate(names):
        sel = counted & (obj == i)
        if sel.any():
            by_object[name] = {"observable_m2": float(area[sel].sum()), "covered_m2": float(area[sel & seen].sum())}
    return CoverageResult(sensor, n, float(area[counted].sum()), float(area[counted & seen].sum()), by_object,
                          points[counted & ~seen])


def main() -> None:  # python -m components.evaluate.coverage RUN_DIR [SENSOR [OBJECT,…]]
    import sys

    run = Path(sys.argv[1])
    sensor = sys.argv[2] if len(sys.argv) > 2 else "kinect"
    objects = sys.argv[3].split(",") if len(sys.argv) > 3 else None
    r = coverage(run, sensor, objects)
    print(json.dumps({"sensor": r.sensor, "captures": r.captures, "fraction": round(r.fraction, 4),
                      "observable_m2": round(r.observable_m2, 3), "covered_m2": round(r.covered_m2, 3),
                      "by_object": {k: {kk: round(vv, 3) for kk, vv in v.items()} for k, v in r.by_object.items()}},
                     indent=1))


if __name__ == "__main__":
    main()
