"""The geometry detector: flatness of each inspected surface and the corner angle (paper Sec. II-B).

A stage after local scanning (the sequencer starts it, once the scan is done): the dense
inspection cloud (``mapper/dense``, every point the D415 frames added, from the believed poses)
measured as ``measure`` says, on the surfaces the mission chose (``segmenter/patches``). It reads
nothing but its inputs.
"""
from __future__ import annotations

import numpy as np

from components.geometry.measure import GeometryConfig, flatness_cloud, measure
from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.inspection import GeometryReport
from schemas.planning import StageCommand, StageStatus, SurfacePatches
from schemas.sensors import PointCloud


class GeometryDetector(Node):
    stage = "geometry"

    class Config(GeometryConfig, NodeConfig):
        pass

    inputs = {"stage": StageCommand, "patches": SurfacePatches, "dense": PointCloud}
    outputs = {"report": GeometryReport, "flatness": PointCloud, "status": StageStatus}

    def setup(self) -> None:
        self.patches: SurfacePatches | None = None
        self.chunks: list[np.ndarray] = []
        self.finished = False

    def on_patches(self, msg: SurfacePatches) -> None:
        self.patches = msg

    def on_dense(self, cloud: PointCloud) -> None:
        self.chunks.append(cloud.xyz().astype(np.float64))

    def on_stage(self, cmd: StageCommand) -> None:
        if cmd.stage == self.stage and cmd.command == "start" and not self.finished:
            self.run()

    def run(self) -> None:
        self.finished = True
        chosen = [p for p in (self.patches.patches if self.patches else []) if p.id in self.patches.chosen]
        points = np.concatenate(self.chunks) if self.chunks else np.zeros((0, 3))
        if not chosen or len(points) < 100:
            return self._status("failed", f"nothing to measure: {len(chosen)} chosen surfaces, {len(points)} dense points")
        report, maps = measure(points, chosen, self.config)
        header = Header(stamp_ns=self.now(), frame_id="world")
        report.header = header
        self.publish("report", report)
        self.publish("flatness", flatness_cloud(maps, header))
        corner = (f", corner {report.corner_angle_deg:.2f} deg ({report.corner_angle_deviation_deg:+.2f})"
                  if report.corner_angle_deg is not None else "")
        self._status("done", f"{len(report.surfaces)} surfaces: not flat {report.not_flat_fraction:.2%}, "
                             f"max {report.max_deviation_mm:.1f} mm{corner}")

    def _status(self, state: str, detail: str) -> None:
        self.log(f"geometry {state}: {detail}")
        self.publish("status", StageStatus(stage=self.stage, state=state, detail=detail))
