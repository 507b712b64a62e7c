"""The screw detector node: every D415 capture through Hough + CNN, merged across views.

Per capture (a ``Capture`` bundle: colour, depth, calibration, believed pose, and the laser
finders' readings, which correct the stereo depth by their median offset: ``sensing.depth``) it
publishes the frame's sightings (``frame``: pixels and probabilities, for viewers) and the merged detections so
far (``screws``). It reads nothing but its inputs and the shipped weights; a pure function of the
captures' order, so ``qam replay --verify`` re-runs it exactly.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field

from components.screws.detect import FrameDetector
from components.screws.hough import HoughConfig
from components.screws.merge import ScrewMerger
from components.screws.model import WEIGHTS_DIR
from components.sensing.depth import Correction, fused_depth
from runtime.node import Node, NodeConfig
from schemas.capture import Capture
from schemas.header import Header
from schemas.inspection import ScrewDetections, ScrewFrame


class ScrewDetector(Node):
    class Config(NodeConfig):
        sensor: str = "d415"
        weights: Path = Field(WEIGHTS_DIR / "screw_cnn.pt", description="the CNN's weights (qam train screws)")
        hough: HoughConfig = Field(default_factory=HoughConfig)
        keep: float = Field(0.0, ge=0, le=1, description="sightings below this probability are dropped (0: every "
                            "Hough candidate is a sighting, so the frames that saw a mark as no screw count "
                            "against it; at 0.1 seed 3 accepted a nail head and a speck from one frame each)")
        threshold: float = Field(0.5, ge=0, le=1, description="a merged detection at or above this is a screw")
        merge_m: float = Field(0.015, gt=0, description="sightings closer than this are one screw")
        max_range_m: float = Field(1.0, gt=0, description="frames whose median depth is farther are not used "
                                   "(a screw head is a few pixels there: the paper's screw standoff)")
        finder_correction: Correction = Field("offset", description="how the laser finders' readings correct the "
                                              "stereo depth the sightings are lifted by (plane, offset, none)")

    inputs = {"capture": Capture}
    bundle_sensors = {"capture": frozenset({"d415", "lrf"})}  # not the Kinect frames of exploration
    outputs = {"frame": ScrewFrame, "screws": ScrewDetections}

    def setup(self) -> None:
        c = self.config
        self.detector = FrameDetector(c.weights, c.hough, c.keep)
        self.merger = ScrewMerger(c.merge_m, c.threshold)
        self.frames = 0

    def on_capture(self, cap: Capture) -> None:
        f = cap.get(self.config.sensor)
        if f is None or f.color is None or f.depth is None or f.calibration is None or cap.steering or cap.laser_cross \
                or cap.survey:
            return  # (the highlight's frames, the laser's red cross over the wall or not, and the survey's floor
            # views are not views of it)
        rgb, depth = f.color_array(), f.depth_array()
        valid = depth[depth > 0]
        if not len(valid) or float(np.median(valid)) > self.config.max_range_m:
            return
        finders = cap.get("lrf")
        if finders is not None and finders.ranges is not None:
            depth, _ = fused_depth(depth, f.K(), f.distortion(), f.pose, finders.ranges, 1.5 * self.config.max_range_m,
                                   self.config.finder_correction)
        candidates, sightings = self.detector.detect(cap.capture_id, rgb, depth, f.K(), f.distortion(), f.pose)
        self.frames += 1
        header = Header(stamp_ns=cap.header.stamp_ns, frame_id=f.frame_id)
        self.publish("frame", ScrewFrame(header=header, capture_id=cap.capture_id, image_topic=f.topics.get("color", ""),
                                         width_px=rgb.shape[1],
                                         height_px=rgb.shape[0], candidates=candidates, sightings=sightings))
        self.merger.add(sightings)
        shown = [d for d, ms in zip(self.merger.detections(), self.merger.members)
                 if max(m.probability for m in ms) >= self.config.threshold]
        self.publish("screws", ScrewDetections(header=Header(stamp_ns=cap.header.stamp_ns, frame_id="world"),
                                               screws=shown, frames=self.frames, threshold=self.config.threshold))
        accepted = sum(d.accepted for d in shown)
        self.log(f"{cap.capture_id}: {candidates} candidates, {sum(s.probability >= 0.5 for s in sightings)} screw-like;"
                 f" {accepted} screws so far")
