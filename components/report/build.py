"""report.json: what the robot found, in the schema of the scene's truth file, from a run's recording.

Read from the recording alone (the last message of each kind, whatever node published it), never
from the scene: the surfaces, flatness and corner (the registrar's measure on the calibrated frames
where there is one, with its flatness map; else the geometry detector's); the anomaly detector's
per-surface label masks (written beside the report as 16-bit PNGs, the truth masks' convention)
and anomalies, as the registrar moved them where there is its version; the screws with their laser-checked states; positions from the registrar's
world-locked defect map where there is one; the stages' coverage as the planners measured it.
Also ``defects.json`` (the defect map itself) beside it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from runtime.recording import Recording
from schemas.inspection import (AnomalyDetections, AnomalyMask, AnomalyReport, Coverage, GeometryReport,
                                InspectionReport, ScrewDetections, ScrewReport, SurfaceReport)
from schemas.planning import StageStatus, ViewPlan
from schemas.registration import DefectMap, RegistrationReport
from schemas.sensors import PointCloud

KINDS = {"qam.GeometryReport": GeometryReport, "qam.AnomalyDetections": AnomalyDetections,
         "qam.ScrewDetections": ScrewDetections, "qam.DefectMap": DefectMap,
         "qam.RegistrationReport": RegistrationReport}


@dataclass
class RunData:
    """The last message of each kind a run recorded (and every stage's last status)."""

    geometry: GeometryReport | None = None
    flatness: PointCloud | None = None
    anomalies: AnomalyDetections | None = None
    screws: ScrewDetections | None = None
    defects: DefectMap | None = None
    registration: RegistrationReport | None = None
    stages: dict[str, StageStatus] = field(default_factory=dict)
    highlight: ViewPlan | None = None


def _checked(d: ScrewDetections) -> int:
    return sum(s.state != "unknown" for s in d.screws)


def collect(run_dir: Path) -> RunData:
    data = RunData()
    screws: dict[str, ScrewDetections] = {}
    flatness: dict[str, PointCloud] = {}  # by the node that published it
    geometry_from = ""
    with Recording(run_dir) as rec:
        for topic in rec.topics:
            schema = rec.schema_of(topic)
            if schema not in KINDS and not (schema == "foxglove.PointCloud" and topic.endswith("/flatness")) \
                    and schema not in ("qam.StageStatus", "qam.ViewPlan"):
                continue
            last = None
            for m in rec.messages(topics=[topic]):
                if schema == "qam.StageStatus":
                    s = StageStatus.codec().decode(m.data)
                    if topic.endswith("/summary") or s.stage not in data.stages or s.state != "running":
                        data.stages[s.stage] = s
                    continue
                last = m
            if last is None:
                continue
            node = topic.rsplit("/", 1)[0]
            if schema == "foxglove.PointCloud":
                flatness[node] = PointCloud.codec().decode(last.data)
            elif schema == "qam.GeometryReport":  # the registrar's (on the calibrated frames) first
                g = GeometryReport.codec().decode(last.data)
                if data.geometry is None or g.registered >= data.geometry.registered:
                    data.geometry, geometry_from = g, node
            elif schema == "qam.ViewPlan":
                plan = ViewPlan.codec().decode(last.data)
                if plan.stage == "highlight":
                    data.highlight = plan
            elif schema == "qam.ScrewDetections":
                screws[topic] = ScrewDetections.codec().decode(last.data)
            elif schema == "qam.AnomalyDetections":  # the registrar's (masks where registration put them) first
                a = AnomalyDetections.codec().decode(last.data)
                if data.anomalies is None or a.registered >= data.anomalies.registered:
                    data.anomalies = a
            else:
                msg = KINDS[schema].codec().decode(last.data)
                setattr(data, {"qam.GeometryReport": "geometry", "qam.AnomalyDetections": "anomalies",
                               "qam.DefectMap": "defects", "qam.RegistrationReport": "registration"}[schema], msg)
    data.flatness = flatness.get(geometry_from) or next(iter(flatness.values()), None)
    if screws:  # the laser check's list (states) over the detector's
        data.screws = max(screws.values(), key=lambda d: (_checked(d), len(d.accepted)))
    return data


def _registered(data: RunData) -> dict[str, tuple[float, float, float]]:
    return {d.id: d.position_m for d in data.defects.defects} if data.defects is not None else {}


def inspection_report(data: RunData, out_dir: Path) -> InspectionReport:
    """The measured report; the anomaly masks are written to ``out_dir/masks``."""
    where = _registered(data)
    surfaces: list[SurfaceReport] = []
    report = InspectionReport(source="measured", surfaces=[])
    if data.geometry is not None:
        g = data.geometry
        surfaces = [s.model_copy() for s in g.surfaces]
        report.not_flat_fraction, report.max_deviation_mm = g.not_flat_fraction, g.max_deviation_mm
        report.corner_angle_deg = g.corner_angle_deg
        report.corner_angle_deviation_deg = g.corner_angle_deviation_deg
    if data.anomalies is not None:
        a = data.anomalies
        masks = out_dir / "masks"
        masks.mkdir(parents=True, exist_ok=True)
        accepted = {x.id for x in a.accepted}
        for k, grid in enumerate(a.grids):
            label_img = a.mask(k)
            labels = {x.id: x.label for x in a.anomalies if x.surface == grid.surface and x.id in accepted}
            label_img = np.where(np.isin(label_img, list(labels.values())), label_img, 0).astype(np.uint16)
            path = masks / f"{grid.surface}.png"
            cv2.imwrite(str(path), label_img)
            mask = AnomalyMask(path=f"masks/{grid.surface}.png", mm_per_px=grid.mm_per_px, width_px=grid.width_px,
                               height_px=grid.height_px, labels=labels)
            s = next((s for s in surfaces if s.id == grid.surface), None)
            if s is None:
                s = SurfaceReport(id=grid.surface, normal=grid.normal, centroid_m=grid.origin_m,
                                  area_mm2=grid.width_px * grid.height_px * grid.mm_per_px ** 2, not_flat_fraction=0.0,
                                  max_deviation_mm=0.0)
                surfaces.append(s)
            s.anomaly_mask = mask
        report.anomalies = [AnomalyReport(id=x.id, kind=x.kind, surface=x.surface, area_mm2=x.area_mm2,
                                          centroid_m=where.get(x.id, x.centroid_m)) for x in a.accepted]
    report.surfaces = surfaces
    report.anomaly_area_mm2 = float(sum(x.area_mm2 for x in report.anomalies))
    area = sum(s.area_mm2 for s in surfaces)
    report.anomaly_fraction = min(1.0, report.anomaly_area_mm2 / area) if area else 0.0
    if data.screws is not None:
        report.screws = [ScrewReport(id=s.id, surface="", position_m=where.get(s.id, s.position_m), state=s.state,
                                     protrusion_mm=s.protrusion_mm) for s in data.screws.accepted]
    explore, scan = data.stages.get("explore"), data.stages.get("scan")
    seen = explore.coverage if explore is not None and explore.coverage is not None else \
        (explore.known_fraction if explore is not None else None)  # the explorer measures the known share
    scanned = scan.coverage if scan is not None else None
    if seen is not None or scanned is not None:
        report.coverage = Coverage(exploration=seen or 0.0, target_area=scanned or 0.0)
    return report


def write(run_dir: Path) -> tuple[Path, RunData, InspectionReport]:
    """report.json (and masks/, defects.json) in the run folder."""
    run_dir = Path(run_dir)
    data = collect(run_dir)
    report = inspection_report(data, run_dir)
    path = run_dir / "report.json"
    path.write_text(report.to_json())
    if data.defects is not None:
        (run_dir / "defects.json").write_text(data.defects.model_dump_json(indent=2))
    return path, data, report
