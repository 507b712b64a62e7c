"""The registrar and the laser highlight against the truth.

- *Defect world-position error*: each defect of the last ``registrar/defects`` matched to a true
  defect of its kind (screws to screw heads, cracks and discolorations to anomaly centroids,
  nearest within ``match_m``); the distance, registered and as the detector believed it.
- *Laser-hit error*: for each highlight view reached, the true laser hit at its capture (the sim's
  ``_truth/captures`` of the finders' capture there) against the true position of the defect
  it targeted (and against the registered position it aimed at: the arm's own pointing error).
  A not-flat region has no point of truth: its hit is judged by how far it lands from the truly
  not-flat surface (0 inside it; the face's exact displacement against the truth's plane). A hit on
  a defect with no truth (a false detection) is not judged here: the detector's rows count those.

    python -m components.evaluate.registration RUN_DIR
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from runtime.recording import Recording
from schemas.inspection import InspectionReport
from schemas.planning import ViewPlan
from schemas.registration import DefectMap
from schemas.robot import CaptureTruth


def last(run_dir: Path, topic: str, model):
    with Recording(run_dir) as rec:
        return rec.last(topic, model)


def _truth_points(truth: InspectionReport) -> dict[str, dict[str, np.ndarray]]:
    return {"screw": {s.id: np.array(s.position_m) for s in truth.screws},
            "crack": {a.id: np.array(a.centroid_m) for a in truth.anomalies if a.kind == "crack"},
            "discoloration": {a.id: np.array(a.centroid_m) for a in truth.anomalies if a.kind == "discoloration"}}


def match(defects: DefectMap, truth: InspectionReport, match_m: float = 0.05) -> dict[str, tuple[str, np.ndarray]]:
    """Defect id -> (true id, true position), nearest of its kind within ``match_m`` (greedy by distance)."""
    points = _truth_points(truth)
    pairs = []
    for d in defects.defects:
        for tid, p in points.get(d.kind, {}).items():
            dist = float(np.linalg.norm(p - np.array(d.position_m)))
            if dist < match_m:
                pairs.append((dist, d.id, tid, p))
    out, used = {}, set()
    for dist, did, tid, p in sorted(pairs, key=lambda x: x[0]):
        if did not in out and tid not in used:
            out[did] = (tid, p)
            used.add(tid)
    return out


def laser_hits(run_dir: Path) -> list[dict]:
    """(defect id, capture, true hit point) of every reached highlight view: the sim's truth of that
    capture says where the cross-line's beam really met the wall at that moment."""
    plan = last(run_dir, "highlight/plan", ViewPlan)
    if plan is None:
        return []
    wanted = {v.capture_id: v.target for v in plan.views if v.status == "reached" and v.capture_id}
    hits = []
    with Recording(run_dir) as rec:
        for m in rec.messages(topics=["sim/_truth/captures"]):
            t = CaptureTruth.codec().decode(m.data)
            if t.capture_id in wanted and t.sensor == "lrf":
                hits.append({"defect": wanted[t.capture_id], "capture_id": t.capture_id,
                             "point_m": t.laser_hit_m, "surface": t.laser_hit_surface})
    return hits


def evaluate(run_dir: Path, match_m: float = 0.05) -> dict:
    run_dir = Path(run_dir)
    defects = last(run_dir, "registrar/defects", DefectMap)
    if defects is None:
        raise ValueError(f"{run_dir}: no registrar/defects in the recording (was a registrar wired?)")
    truth = InspectionReport.model_validate_json((run_dir / "scene" / "ground_truth.json").read_text())
    matched = match(defects, truth, match_m)
    by_id = {d.id: d for d in defects.defects}
    rows = []
    for did, (tid, p) in matched.items():
        d = by_id[did]
        rows.append({"defect": did, "kind": d.kind, "truth": tid, "error_mm": float(1e3 * np.linalg.norm(np.array(d.position_m) - p)),
                     "believed_error_mm": float(1e3 * np.linalg.norm(np.array(d.believed_m) - p)),
                     "std_mm": d.position_std_mm})
    lasers = []
    regions = NotFlatTruth(run_dir, truth) if any(d.kind == "not_flat" for d in defects.defects) else None
    for h in laser_hits(run_dir):
        d = by_id.get(h["defect"])
        if d is None or h["point_m"] is None:
            lasers.append({**h, "error_mm": None, "aim_error_mm": None, "judged": d is not None})
            continue
        hit = np.array(h["point_m"])
        if d.kind == "not_flat":
            error, judged = regions.distance_mm(hit), True
        else:
            true = matched.get(d.id, (None, None))[1]
            error, judged = (None, False) if true is None else (float(1e3 * np.linalg.norm(hit - true)), True)
        lasers.append({**h, "kind": d.kind, "error_mm": error, "judged": judged,
                       "aim_error_mm": float(1e3 * np.linalg.norm(hit - np.array(d.position_m)))})
    return {"defects": len(defects.defects), "matched": len(rows), "positions": rows, "laser": lasers}


class NotFlatTruth:
    """Where the inspected faces are truly not flat: beyond their threshold from the truth's own
    plane fit (``scene.truth``), from the faces' exact displacement."""

    def __init__(self, run_dir: Path, truth: InspectionReport):
        from components.evaluate.run_scene import run_scene
        from components.scene.truth import fit_plane

        scene = run_scene(run_dir)
        self.faces = []
        for rep in truth.surfaces:
            centroid, normal = fit_plane(scene.meshes.object(rep.id))
            self.faces.append((scene.face(rep.id), centroid, normal, rep.flatness_threshold_mm / 1000))

    def distance_mm(self, hit: np.ndarray, reach_m: float = 0.06, step_m: float = 0.002) -> float | None:
        """From ``hit`` to the nearest truly not-flat point of the face it is on (0: on one);
        None: none within ``reach_m``."""
        face, centroid, normal, threshold = min(self.faces, key=lambda f: abs((hit - f[0].origin) @ f[0].normal))
        rel = hit - face.origin
        s0, t0 = rel @ face.e_s, rel @ face.e_t
        s = np.arange(max(s0 - reach_m, 0.0), min(s0 + reach_m, face.length_m), step_m)
        t = np.arange(max(t0 - reach_m, 0.0), min(t0 + reach_m, face.height_m), step_m)
        if not len(s) or not len(t):
            return None
        points = face.point(*np.meshgrid(s, t)).reshape(-1, 3)
        beyond = np.abs((points - centroid) @ normal) > threshold
        if not beyond.any():
            return None
        here = face.point(np.array(s0), np.array(t0))
        if abs((here - centroid) @ normal) > threshold:
            return 0.0
        return float(1e3 * np.linalg.norm(points[beyond] - hit, axis=1).min())


def main() -> None:
    print(json.dumps(evaluate(Path(sys.argv[1])), indent=1, default=float))


if __name__ == "__main__":
    main()
