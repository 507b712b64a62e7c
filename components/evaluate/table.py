"""The accuracy table of a run, or of a report against a ground truth: ``qam evaluate``.

Per quantity: truth, measured, error, target, pass. From two reports alone (``REPORT.json
GROUND_TRUTH.json``): flatness, max displacement and corner angle per surface, every anomaly's
area and position, every screw's finding, state and position. From a run folder, also what only
the recording can say: anomaly mask IoU (on the detector's own grids), the registered defects'
world positions, the laser hits, which screws the D415 could have seen at all (only those are
expected: a run that inspects one wall is not faulted for the other's screws), and the
stages' coverage computed from the recorded depth frames at their true poses. Targets are the
issues' (``Targets``); the table is written as ``evaluation.json``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy.optimize import linear_sum_assignment

from schemas.inspection import InspectionReport


class Targets(BaseModel):
    model_config = ConfigDict(extra="forbid")
    not_flat_pp: float = 0.5
    max_displacement_mm: float = 1.0
    corner_deg: float = 0.05
    anomaly_area: float = 0.10
    anomaly_iou: float = 0.7
    position_mm: float = 5.0
    laser_mm: float = 5.0
    exploration: float = 0.95
    target_area: float = 0.99
    screw_match_m: float = 0.01
    relief_match_m: float = 0.02  # a 3-D defect this near a head is that screw's: a loose head's relief,
    # seen obliquely, spreads past its rim (seed 3's loose one: 12.7 mm from the head's centre)
    anomaly_match_m: float = 0.05


@dataclass
class Row:
    section: str
    quantity: str
    truth: str
    measured: str
    error: str
    target: str
    passed: bool | None  # None: informative only

    def __post_init__(self):
        self.passed = None if self.passed is None else bool(self.passed)


def _f(v, unit: str = "", digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}{unit}"


def geometry_rows(report: InspectionReport, truth: InspectionReport, t: Targets) -> list[Row]:
    from components.evaluate.geometry import compare

    if not report.surfaces or all(s.max_deviation_mm == 0 and s.not_flat_fraction == 0 for s in report.surfaces):
        return []
    g = compare(report, truth)
    rows = []
    for sid, r in g["surfaces"].items():
        if r.get("truth") is None:
            continue
        name = f"{sid} ({r['truth']})"
        e = r["not_flat_error_pp"]
        rows.append(Row("geometry", f"{name}: not flat", f"{100 * r['not_flat_truth']:.2f} %",
                        f"{100 * r['not_flat_measured']:.2f} %", f"{e:+.2f} pp", f"±{t.not_flat_pp} pp", abs(e) <= t.not_flat_pp))
        e = r["max_dev_error_mm"]
        rows.append(Row("geometry", f"{name}: max displacement", _f(r["max_dev_truth_mm"], " mm"),
                        _f(r["max_dev_measured_mm"], " mm"), f"{e:+.2f} mm", f"±{t.max_displacement_mm} mm",
                        abs(e) <= t.max_displacement_mm))
    if "corner_error_deg" in g:
        e = g["corner_error_deg"]
        rows.append(Row("geometry", "corner angle", _f(g["corner_truth_deg"], "°", 3), _f(g["corner_measured_deg"], "°", 3),
                        f"{e:+.3f}°", f"±{t.corner_deg}°", abs(e) <= t.corner_deg))
    return rows


def screws_expected(truth: InspectionReport, report: InspectionReport, sight: np.ndarray, view: np.ndarray,
                    match_m: float, faces: set[str]) -> tuple[set[str], list[str]]:
    """(the true screws a run is judged on, those in some image but never in sight): every head some
    frame had in sight (``sight``: frames per screw, from ``visibility.screw_sightlines``), and every
    head on an inspected face (``faces``) the detector found, whatever the frames' border rule says
    (seed 5's loose screw_21, 2 cm from the inside corner, found and flagged at the frames' borders,
    went unjudged). A neighbour wall's head found at a one-wall sweep's borders is not its task."""
    found = np.array([s.position_m for s in report.screws]).reshape(-1, 3)
    caught = {s.id for s in truth.screws if s.surface in faces
              and len(found) and np.linalg.norm(found - np.asarray(s.position_m), axis=1).min() < match_m}
    seen = {s.id for s, n in zip(truth.screws, sight) if n} | caught
    return seen, [s.id for s, n, v in zip(truth.screws, sight, view) if v and not n and s.id not in caught]


def _inspected_faces(report: InspectionReport, truth: InspectionReport) -> set[str]:
    """The truth faces the report's surfaces are (each matched by normal and centroid)."""
    from components.evaluate.geometry import compare

    if not report.surfaces:
        return set()
    return {r["truth"] for r in compare(report, truth)["surfaces"].values() if r.get("truth")}


def screw_rows(report: InspectionReport, truth: InspectionReport, t: Targets, expected: set[str] | None = None) -> list[Row]:
    if not report.screws and expected is not None and not expected:
        return []
    true = [s for s in truth.screws if expected is None or s.id in expected]
    T = np.array([s.position_m for s in true]).reshape(-1, 3)
    F = np.array([s.position_m for s in report.screws]).reshape(-1, 3)
    every = np.array([s.position_m for s in truth.screws]).reshape(-1, 3)
    d = np.linalg.norm(T[:, None] - F[None], axis=2) if len(T) and len(F) else np.zeros((len(T), len(F)))
    rows_, cols = linear_sum_assignment(np.where(d < t.screw_match_m, d, 1e3)) if d.size else ([], [])
    pairs = [(r, c) for r, c in zip(rows_, cols) if d[r, c] < t.screw_match_m]
    near_any = (np.linalg.norm(every[:, None] - F[None], axis=2).min(axis=0) < t.screw_match_m) if len(every) and len(F) \
        else np.zeros(len(F), bool)
    false = int((~near_any).sum())
    out = [Row("screws", "found", str(len(true)), str(len(pairs)), str(len(pairs) - len(true)), "all", len(pairs) == len(true)),
           Row("screws", "false", "0", str(false), str(false), "0", false == 0)]
    checked = [(true[r], report.screws[c]) for r, c in pairs if report.screws[c].state != "unknown"]
    wrong = [f"{a.id}: {b.state} (truth {a.state})" for a, b in checked if a.state != b.state]
    out.append(Row("screws", "states right (laser-checked)", str(len(checked)), str(len(checked) - len(wrong)),
                   "; ".join(wrong) or "0", "all checked", not wrong))
    loose_true = {true[r].id for r, _ in pairs if true[r].state == "loose"} | {s.id for s in true if s.state == "loose"}
    loose_flag = {true[r].id for r, c in pairs if report.screws[c].state == "loose"}
    out.append(Row("screws", "loose flagged", ", ".join(sorted(loose_true)) or "none", ", ".join(sorted(loose_flag)) or "none",
                   "exact" if loose_true == loose_flag else "differs", "exactly", loose_true == loose_flag))
    if pairs:
        err = [1e3 * d[r, c] for r, c in pairs]
        out.append(Row("screws", "position error (max / median)", "0", f"{max(err):.2f} / {np.median(err):.2f} mm",
                       f"{max(err):.2f} mm", f"≤ {t.position_mm} mm", max(err) <= t.position_mm))
    return out


def anomaly_rows(report: InspectionReport, truth: InspectionReport, t: Targets,
                 ious: dict[str, tuple[float, float, float]] | None = None, seen: set[str] | None = None) -> list[Row]:
    if not report.anomalies and seen is not None and not seen:
        return []
    true = [a for a in truth.anomalies if seen is None or a.id in seen]
    used, out = set(), []
    for a in true:
        cands = [(np.linalg.norm(np.subtract(m.centroid_m, a.centroid_m)), m) for m in report.anomalies
                 if m.kind == a.kind and m.id not in used]
        cands = [c for c in cands if c[0] < t.anomaly_match_m]
        if not cands:
            out.append(Row("anomalies", f"{a.id} ({a.kind})", f"{a.area_mm2:,.0f} mm²", "missed", "–", "found", False))
            continue
        dist, m = min(cands, key=lambda c: c[0])
        used.add(m.id)
        e = m.area_mm2 / a.area_mm2 - 1
        out.append(Row("anomalies", f"{a.id} ({a.kind}): area", f"{a.area_mm2:,.0f} mm²", f"{m.area_mm2:,.0f} mm²",
                       f"{100 * e:+.1f} %", f"±{100 * t.anomaly_area:.0f} %", abs(e) <= t.anomaly_area))
        out.append(Row("anomalies", f"{a.id}: position", "0", f"{1e3 * dist:.1f} mm", f"{1e3 * dist:.1f} mm",
                       f"≤ {t.position_mm} mm", 1e3 * dist <= t.position_mm))
        if ious is not None and a.id in ious:
            iou, aligned, perfect = ious[a.id]
            shown = f"{iou:.3f} ({aligned:.3f} with the surface's offset removed)"
            # what the target asks: the truth itself, 1 mm off, keeps this much
            out.append(Row("anomalies", f"{a.id}: mask IoU", "1", shown, f"{iou - 1:+.3f}",
                           f"≥ {t.anomaly_iou} (the truth 1 mm off: {perfect:.2f})", iou >= t.anomaly_iou))
    false = [m.id for m in report.anomalies if m.id not in used]
    out.append(Row("anomalies", "false", "0", str(len(false)), ", ".join(false) or "0", "0", not false))
    return out


def unseen_anomalies_row(run_dir: Path, faces: list[tuple], unseen: list[dict]) -> Row:
    """Truth anomalies on the inspected faces the detector's frames saw less than half of: the
    planner's to have looked at, unless the D415 can see no part of one from any pose the scene's
    observable surface sampled (``observable_shares``: under a tenth of it) -- what coverage leaves
    out too. Those are named, not counted."""
    from components.evaluate.anomalies import observable_shares

    shares = observable_shares(run_dir, faces, [u["truth"] for u in unseen])
    hidden = [u for u in unseen if shares.get(u["truth"], 1.0) < 0.1]
    counted = [u for u in unseen if u not in hidden]
    text = ", ".join(f"{u['truth']} ({u['seen']:.0%} seen)" for u in counted) or "0"
    if hidden:
        text += "; not counted, hidden from the D415 at every sampled reachable pose: " + \
            ", ".join(f"{u['truth']} ({shares[u['truth']]:.0%} of it observable)" for u in hidden)
    return Row("anomalies", "on the inspected faces, not seen by the detector's frames", "0", str(len(counted)),
               text, "0", not counted)


def volumetric_row(dets, truth: InspectionReport, t: Targets) -> Row:
    """The 3-D defects (sharp depth changes) away from every screw head: the scene has nothing else
    sharp on its faces (bulges and warps are smooth), so each is false."""
    heads = np.array([s.position_m for s in truth.screws]).reshape(-1, 3)
    false = [v.id for v in dets.volumetric
             if not len(heads) or np.linalg.norm(heads - np.array(v.centroid_m), axis=1).min() > t.relief_match_m]
    return Row("anomalies", "volumetric (3-D) away from a screw: false", "0", str(len(false)),
               ", ".join(false) or "0", "0", not false)


def compare_reports(report: InspectionReport, truth: InspectionReport, t: Targets = Targets()) -> list[Row]:
    return geometry_rows(report, truth, t) + anomaly_rows(report, truth, t) + \
        (screw_rows(report, truth, t) if report.screws or truth.screws else [])


def run_rows(run_dir: Path, t: Targets = Targets()) -> list[Row]:
    """Everything for a run folder: the report (built from the recording if absent) and the
    recording-only quantities."""
    from components.evaluate import registration as reg
    from components.evaluate.screws import detections as screw_detections
    from components.evaluate.visibility import detector_frames, screw_sightlines
    from components.report.build import write

    run_dir = Path(run_dir)
    truth = InspectionReport.model_validate_json((run_dir / "scene" / "ground_truth.json").read_text())
    path = run_dir / "report.json"
    report = InspectionReport.model_validate_json(path.read_text()) if path.exists() else write(run_dir)[2]
    rows = geometry_rows(report, truth, t)
    if report.anomalies or _recorded(run_dir, "qam.AnomalyDetections"):
        from components.evaluate.anomalies import compare, detections, truth_faces

        found = [d for d in (detections(run_dir, topic) for topic in _topics(run_dir, "qam.AnomalyDetections")) if d]
        dets = max(found, key=lambda d: d.registered, default=None)  # the report's masks: the registrar's
        if dets is not None:
            faces = truth_faces(run_dir)
            res = compare(dets, truth, faces)
            rows += anomaly_rows(report, truth, t, {r["truth"]: (r["iou"], r["iou_aligned"], r["perfect_iou_1mm"]) for r in res["anomalies"]},
                                 {r["truth"] for r in res["anomalies"]})
            rows.append(volumetric_row(dets, truth, t))
            rows.append(unseen_anomalies_row(run_dir, faces, res["unseen"]))
    seen, hidden = set(), []
    if report.screws or _recorded(run_dir, "qam.ScrewDetections"):
        judged = screw_detections(run_dir)
        frames = detector_frames(run_dir, judged[1].header.stamp_ns if judged else None) or None
        sight, view = screw_sightlines(run_dir, truth, frames)
        faces = _inspected_faces(report, truth)
        seen, hidden = screws_expected(truth, report, sight, view, t.screw_match_m, faces)
    if seen or report.screws:
        rows += screw_rows(report, truth, t, seen)
        # in some frame's image but in none both in sight and large enough: the planner's to look
        # around or come nearer, no detector could find them
        rows.append(Row("screws", "in view, never seen (hidden, or under the detector's smallest radius)", "0",
                        str(len(hidden)),
                        ", ".join(hidden) or "0", "0", not hidden))
        # on a face the run inspected, yet in no frame (clear of its border) and not found: the found /
        # states rows judge only what some frame saw, so a strip no view took passed unnoticed (seed 5,
        # the three screws 2 cm from the inside corner, only ever at the frames' borders)
        if faces:
            missed = [s.id for s in truth.screws if s.surface in faces and s.id not in seen and s.id not in hidden]
            rows.append(Row("screws", "on the inspected faces, in no detector frame, not found", "0", str(len(missed)),
                            ", ".join(missed) or "0", "0", not missed))
    if _recorded(run_dir, "qam.DefectMap"):
        r = reg.evaluate(run_dir, t.anomaly_match_m)  # a screw caught edge-on at a frame's border is not judged
        r["positions"] = [p for p in r["positions"] if p["kind"] != "screw" or p["truth"] in seen]
        for kind in sorted({p["kind"] for p in r["positions"]}):
            err = [p["error_mm"] for p in r["positions"] if p["kind"] == kind]
            bel = [p["believed_error_mm"] for p in r["positions"] if p["kind"] == kind]
            rows.append(Row("registration", f"{kind} world position (max / median)", "0",
                            f"{max(err):.2f} / {np.median(err):.2f} mm (believed {max(bel):.2f} / {np.median(bel):.2f})",
                            f"{max(err):.2f} mm", f"≤ {t.position_mm} mm", max(err) <= t.position_mm))
        judged = [h for h in r["laser"] if h["judged"]]
        errors = [h["error_mm"] for h in judged if h["error_mm"] is not None]
        if judged:
            unjudged = len(r["laser"]) - len(judged)
            rows.append(Row("registration", "laser hit on the true defect (max / median)", "0",
                            (f"{max(errors):.2f} / {np.median(errors):.2f} mm" if errors else "no hits")
                            + (f", {len(judged) - len(errors)} off" if len(errors) < len(judged) else "")
                            + (f" ({unjudged} false defects not judged)" if unjudged else ""),
                            f"{max(errors):.2f} mm" if errors else "–", f"≤ {t.laser_mm} mm",
                            bool(errors) and len(errors) == len(judged) and max(errors) <= t.laser_mm))
    rows += coverage_rows(run_dir, truth, t)
    return rows


def coverage_rows(run_dir: Path, truth: InspectionReport, t: Targets) -> list[Row]:
    from components.evaluate.coverage import coverage
    from components.evaluate.visibility import capture_ids

    out = []
    explore = {c for c in capture_ids(run_dir, "kinect") if c.startswith("explore")}
    if explore:
        c = coverage(run_dir, "kinect", captures=explore)
        out.append(Row("coverage", "exploration (stage 1, Kinect)", "1", f"{c.fraction:.2%}", f"{c.fraction - 1:+.2%}",
                       f"≥ {t.exploration:.0%}", c.fraction >= t.exploration))
    scan = {c for c in capture_ids(run_dir, "d415") if c.startswith("scan")}
    faces = [s.id for s in truth.surfaces]
    if scan and faces:
        c = coverage(run_dir, "d415", objects=faces, captures=scan, match_m=0.02)
        out.append(Row("coverage", f"target area (stage 3, D415: {', '.join(faces)})", "1", f"{c.fraction:.2%}",
                       f"{c.fraction - 1:+.2%}", f"≥ {t.target_area:.0%}", c.fraction >= t.target_area))
    return out


def _topics(run_dir: Path, schema: str) -> list[str]:
    from runtime.recording import Recording

    with Recording(run_dir) as rec:
        return [topic for topic in rec.topics if rec.schema_of(topic) == schema]


def _recorded(run_dir: Path, schema: str) -> bool:
    return bool(_topics(run_dir, schema))


def as_json(rows: list[Row]) -> dict:
    failed = [r for r in rows if r.passed is False]
    table = [{**asdict(r), "passed": None if r.passed is None else bool(r.passed)} for r in rows]
    return {"rows": table, "passed": not failed, "failed": [f"{r.section}: {r.quantity}" for r in failed]}



