"""The geometry detector against the truth: flatness per surface and the corner angle.

Each measured surface (the run's last geometry report: the registrar's where there is one, else
``geometry/report``) is matched to the truth surface of
``scene/ground_truth.json`` whose plane it lies on (normals within 10 degrees, the nearest
centroid), then the errors the issue sets targets for: not-flat fraction (percentage points), max
displacement (mm), corner angle (degrees).

    python -m components.evaluate.geometry RUN_DIR
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from runtime.recording import Recording
from schemas.inspection import GeometryReport, InspectionReport


def measured_report(run_dir: Path) -> GeometryReport | None:
    with Recording(run_dir) as rec:
        reports = [r for r in (rec.last(t, GeometryReport) for t in rec.topics
                               if rec.schema_of(t) == GeometryReport.schema_name) if r is not None]
    return max(reports, key=lambda r: r.registered, default=None)


def compare(measured: GeometryReport, truth: InspectionReport) -> dict:
    rows, matched = {}, {}
    for s in measured.surfaces:
        n, c = np.array(s.normal), np.array(s.centroid_m)
        best = None
        for t in truth.surfaces:
            if abs(n @ np.array(t.normal)) < np.cos(np.radians(10)):
                continue
            d = float(np.linalg.norm(c - np.array(t.centroid_m)))
            if best is None or d < best[0]:
                best = (d, t)
        if best is None:
            rows[s.id] = {"truth": None}
            continue
        t = best[1]
        matched[s.id] = t.id
        rows[s.id] = {"truth": t.id, "not_flat_measured": s.not_flat_fraction, "not_flat_truth": t.not_flat_fraction,
                      "not_flat_error_pp": 100 * (s.not_flat_fraction - t.not_flat_fraction),
                      "max_dev_measured_mm": s.max_deviation_mm, "max_dev_truth_mm": t.max_deviation_mm,
                      "max_dev_error_mm": s.max_deviation_mm - t.max_deviation_mm,
                      "area_measured_m2": s.area_mm2 / 1e6, "area_truth_m2": t.area_mm2 / 1e6}
    out = {"surfaces": rows, "not_flat_measured": measured.not_flat_fraction, "not_flat_truth": truth.not_flat_fraction,
           "max_dev_measured_mm": measured.max_deviation_mm, "max_dev_truth_mm": truth.max_deviation_mm}
    if measured.corner_angle_deg is not None and truth.corner_angle_deg is not None:
        out.update(corner_measured_deg=measured.corner_angle_deg, corner_truth_deg=truth.corner_angle_deg,
                   corner_error_deg=measured.corner_angle_deg - truth.corner_angle_deg,
                   corner_surfaces=[matched.get(s) for s in getattr(measured, "corner_surfaces", None) or ()])
    return out


def evaluate(run_dir: Path) -> dict:
    run_dir = Path(run_dir)
    measured = measured_report(run_dir)
    if measured is None:
        raise ValueError(f"{run_dir}: no geometry report in the recording (was the geometry stage run?)")
    truth = InspectionReport.model_validate_json((run_dir / "scene" / "ground_truth.json").read_text())
    return compare(measured, truth)


def main() -> None:
    import sys

    print(json.dumps(evaluate(Path(sys.argv[1])), indent=1))


if __name__ == "__main__":
    main()
