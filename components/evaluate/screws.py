"""The screw detector and its laser check against the truth.

The last ``qam.ScrewDetections`` a run recorded (the checker's, with states, else the detector's)
is matched to ``scene/ground_truth.json``'s screws on the inspected surfaces: a true screw is found
when an accepted detection lies within ``match_m`` of it (each detection matches at most one);
accepted detections matching none are false. For the found ones: position error, state right or
wrong, protrusion error.

    python -m components.evaluate.screws RUN_DIR [TOPIC] [SURFACE,...]
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from runtime.recording import Recording
from schemas.inspection import InspectionReport, ScrewDetections


def detections(run_dir: Path, topics=("screw_check/screws", "screws/screws")) -> tuple[str, ScrewDetections] | None:
    with Recording(run_dir) as rec:
        for topic in topics:
            if (found := rec.last(topic, ScrewDetections)) is not None:
                return topic, found
    return None


def evaluate(run_dir: Path, surfaces: list[str] | None = None, match_m: float = 0.01, topic: str | None = None) -> dict:
    run_dir = Path(run_dir)
    truth = InspectionReport.model_validate_json((run_dir / "scene" / "ground_truth.json").read_text())
    got = detections(run_dir, (topic,) if topic else ("screw_check/screws", "screws/screws"))
    if got is None:
        raise ValueError(f"{run_dir}: no screw detections in the recording (was a screw detector wired?)")
    topic, dets = got
    true = [s for s in truth.screws if surfaces is None or s.surface in surfaces]
    found = dets.accepted
    T = np.array([s.position_m for s in true]).reshape(-1, 3)
    F = np.array([d.position_m for d in found]).reshape(-1, 3)
    d = np.linalg.norm(T[:, None] - F[None], axis=2) if len(T) and len(F) else np.zeros((len(T), len(F)))
    rows, cols = linear_sum_assignment(np.where(d < match_m, d, 1e3)) if d.size else ([], [])
    pairs = [(r, c) for r, c in zip(rows, cols) if d[r, c] < match_m]
    matched_true, matched_found = {r for r, _ in pairs}, {c for _, c in pairs}
    per = []
    for r, c in pairs:
        t, f = true[r], found[c]
        per.append({"truth": t.id, "detection": f.id, "error_mm": float(1e3 * d[r, c]), "state_truth": t.state,
                    "state": f.state, "protrusion_truth_mm": t.protrusion_mm, "protrusion_mm": f.protrusion_mm})
    checked = [p for p in per if p["state"] != "unknown"]
    return {"topic": topic, "surfaces": surfaces, "truth": len(true), "found": len(pairs),
            "missed": [true[i].id for i in range(len(true)) if i not in matched_true],
            "false": [found[j].id for j in range(len(found)) if j not in matched_found],
            "position_error_mm_median": float(np.median([p["error_mm"] for p in per])) if per else None,
            "checked": len(checked), "states_right": sum(p["state"] == p["state_truth"] for p in checked),
            "loose_truth": sum(s.state == "loose" for s in true),
            "loose_flagged_right": sum(p["state"] == p["state_truth"] == "loose" for p in checked),
            "protrusion_error_mm_max": max((abs(p["protrusion_mm"] - p["protrusion_truth_mm"]) for p in checked),
                                           default=None),
            "screws": per}


def main() -> None:
    import sys

    run = Path(sys.argv[1])
    topic = sys.argv[2] if len(sys.argv) > 2 and sys.argv[2] else None
    surfaces = sys.argv[3].split(",") if len(sys.argv) > 3 else None
    r = evaluate(run, surfaces, topic=topic)
    print(json.dumps({k: v for k, v in r.items() if k != "screws"}, indent=1))


if __name__ == "__main__":
    main()
