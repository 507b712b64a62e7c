"""The surface-anomaly detector: discoloration and cracks (paper Sec. II-B), merged on the surfaces.

Every D415 capture (a ``Capture`` bundle: colour, depth, calibration, believed pose) taken during
the close scan (``from_stage``; the paper: anomalies show best nearer the board than screws do,
and its 50 cm depth cut needs a view nearer than that) goes through the 2-D pipeline
(``edges.detect``); the frame's regions are published (``frame``) and its pixels voted onto the
surfaces' (s, t) grids (``merge.SurfaceVotes``). When the sequencer starts the ``anomalies``
stage, the merged anomalies are published (``anomalies``: per surface a label mask in its (s, t)
grid, per anomaly its area in mm², its kind, where it is) and the stage is done.

The surfaces are the segmenter's chosen patches (``patches``) or, without them, the site's
nominal surfaces (the mission's drawing). It reads nothing but its inputs: ``qam replay --verify``
re-runs it exactly.
"""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field

from components.anomalies.edges import pixel_area_mm2
from components.anomalies.pipeline import AnomalyPipeline, PipelineConfig
from runtime.node import Node, NodeConfig
from schemas.capture import Capture
from schemas.header import Header
from schemas.inspection import AnomalyFrame, AnomalyRegion, AnomalyDetections
from schemas.planning import Patch, StageCommand, StageStatus, SurfacePatches


class AnomalyDetector(Node):
    stage = "anomalies"

    class Config(NodeConfig):
        sensor: str = "d415"
        finders: str = Field("lrf", description="the laser range finders whose readings correct the stereo depth")
        from_stage: str = Field("close_scan", description="frames are taken from this stage's start on")
        pipeline: PipelineConfig = Field(default_factory=PipelineConfig)

    inputs = {"capture": Capture, "stage": StageCommand, "patches": SurfacePatches}
    optional_inputs = frozenset({"patches"})  # without: the site's nominal surfaces
    bundle_sensors = {"capture": frozenset({"d415", "lrf"})}
    outputs = {"frame": AnomalyFrame, "anomalies": AnomalyDetections, "status": StageStatus}

    def setup(self) -> None:
        self.patches: SurfacePatches | None = None
        self.pipeline: AnomalyPipeline | None = None
        self.collecting = False
        self.finished = False

    def on_patches(self, msg: SurfacePatches) -> None:
        self.patches = msg

    def on_stage(self, cmd: StageCommand) -> None:
        if cmd.command != "start":
            return
        if cmd.stage == self.config.from_stage and self.pipeline is None:
            self.pipeline = self._pipeline()
            self.collecting = self.pipeline is not None
        elif cmd.stage == self.stage and not self.finished:
            self.finish()

    def _pipeline(self) -> AnomalyPipeline | None:
        if self.patches is not None and self.patches.chosen:
            named = [(f"patch_{p.id}", p) for p in self.patches.patches if p.id in self.patches.chosen]
        elif self.mission.site is not None and self.mission.site.nominal_surfaces:
            named = list(zip((f.id for f in self.mission.site.nominal_surfaces), Patch.of_site(self.mission.site)))
        else:
            self._status("failed", "no surfaces to map anomalies on: no chosen patches and no nominal surfaces")
            self.finished = True
            return None
        self.log(f"anomalies on {', '.join(n for n, _ in named)} ({self.config.pipeline.mm_per_px:g} mm cells)")
        return AnomalyPipeline(self.config.pipeline, named)

    def on_capture(self, cap: Capture) -> None:
        if not self.collecting:
            return
        f = cap.get(self.config.sensor)
        if f is None or f.color is None or f.depth is None or f.calibration is None or cap.steering or cap.laser_cross \
                or cap.calibration or cap.survey:  # a rolled view's pose error is not its neighbours': it would blur
            # their mosaic (and a survey view looks at the floor)
            return
        rgb, depth, K = f.color_array(), f.depth_array(), f.K()
        finders = cap.get(self.config.finders)
        regions, fused, readings = self.pipeline.add(rgb, depth, K, f.distortion(), f.pose,
                                                     finders.ranges if finders is not None else None, cap.capture_id)
        self.publish("frame", AnomalyFrame(
            header=Header(stamp_ns=cap.header.stamp_ns, frame_id=f.frame_id), capture_id=cap.capture_id,
            image_topic=f.topics.get("color", ""), width_px=rgb.shape[1], height_px=rgb.shape[0],
            regions=_outlines(regions.mask, fused, K), candidates=len(regions.areas_mm2),
            light_ratio=regions.light_ratio, reliability=regions.reliability, finder_readings=readings))

    def finish(self) -> None:
        self.finished, self.collecting = True, False
        if self.pipeline is None:
            return self._status("failed", f"no frames: the '{self.config.from_stage}' stage never started")
        result = self.pipeline.result()
        result.header = Header(stamp_ns=self.now(), frame_id="world")
        self.publish("anomalies", result)
        found = result.accepted
        kinds = {k: sum(a.kind == k for a in found) for k in ("discoloration", "crack")}
        total = sum(a.area_mm2 for a in found)
        self._status("done", f"{len(found)} anomalies ({kinds['discoloration']} discoloration, {kinds['crack']} cracks;"
                             f" {len(result.anomalies) - len(found)} candidates rejected by fusion), {total:,.0f} mm², "
                             f"{len(result.volumetric)} volumetric, from {result.frames} frames")

    def _status(self, state: str, detail: str) -> None:
        self.log(f"anomalies {state}: {detail}")
        self.publish("status", StageStatus(stage=self.stage, state=state, detail=detail))


def _outlines(mask: np.ndarray, depth: np.ndarray, K: np.ndarray) -> list[AnomalyRegion]:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    area_px = pixel_area_mm2(np.where(mask, depth, 0.0), K[0, 0], K[1, 1])
    for c in contours:
        filled = np.zeros(mask.shape, np.uint8)
        cv2.drawContours(filled, [c], -1, 1, cv2.FILLED)
        poly = cv2.approxPolyDP(c, 1.5, True).reshape(-1, 2)
        out.append(AnomalyRegion(outline_px=[(float(u), float(v)) for u, v in poly],
                                 area_mm2=float(area_px[filled > 0].sum())))
    return out
