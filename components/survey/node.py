"""The survey-target finder: the site's control points in every D415 capture that has one in view.

Per capture (a ``Capture`` bundle: colour, depth, calibration, believed pose) each of the mission's
``site.control_points`` (surveyed targets on the floor: the one thing that tells the robot where
its own frame stands in the site's) is projected through the believed pose; the ones that land in
the image large enough, and not behind something nearer (the frame's depth there), are looked for
(``targets.find``) and lifted to the world through the floor's depth around them. A frame that had a target in view gets its sightings published
(``sightings``), also when none was found there. It reads nothing but its inputs and the mission's site
section (what the surveyor stated): a pure function of the captures, as ``qam replay --verify``
checks.
"""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field

from components.survey.targets import FinderConfig, camera_point, find, project
from runtime.node import Node, NodeConfig
from schemas.capture import Capture
from schemas.header import Header
from schemas.registration import ControlPointFrame, ControlPointSighting


class SurveyFinder(Node):
    class Config(NodeConfig):
        sensor: str = "d415"
        max_range_m: float = Field(1.2, gt=0, description="targets farther from the camera are not looked for")
        occlusion_m: float = Field(0.05, gt=0, description="a depth this much nearer than the target where it "
                                   "should be: hidden, not looked for")
        finder: FinderConfig = Field(default_factory=FinderConfig)

    inputs = {"capture": Capture}
    bundle_sensors = {"capture": frozenset({"d415"})}
    outputs = {"sightings": ControlPointFrame}

    def setup(self) -> None:
        site = self.mission.site
        self.points = list(site.control_points) if site is not None else []
        if not self.points:
            self.log("the mission's site states no control points: nothing to look for", "warning")

    def on_capture(self, cap: Capture) -> None:
        f = cap.get(self.config.sensor)
        if f is None or f.color is None or f.depth is None or f.calibration is None or cap.laser_cross or cap.steering:
            return
        K, D, pose = f.K(), f.distortion(), f.pose
        gray = None
        found, looked = [], 0
        cam = np.linalg.inv(pose)
        depth = f.depth_array()
        for cp in self.points:
            centre = np.array(cp.position_m, float)
            p_cam = cam[:3, :3] @ centre + cam[:3, 3]
            if not 0.1 < p_cam[2] < self.config.max_range_m:
                continue
            pixel = project(centre, pose, K, D)
            if pixel is None:
                continue
            radius_px = float(K[0, 0]) * cp.radius_mm / 1000 / float(np.linalg.norm(p_cam))
            if self._hidden(depth, pixel, p_cam[2]):
                continue
            looked += 1
            if gray is None:
                gray = cv2.cvtColor(f.color_array(), cv2.COLOR_RGB2GRAY)
            hit = find(gray, pixel, radius_px, self.config.finder)
            if hit is None:
                continue
            q = camera_point(hit[0], depth, K, D, radius_px, self.config.finder.plane_ring)
            if q is None:
                continue
            world = pose[:3, :3] @ q + pose[:3, 3]
            found.append(ControlPointSighting(control_point=cp.id, pixel_uv=(float(hit[0][0]), float(hit[0][1])),
                                              position_m=tuple(float(v) for v in world), contrast=hit[1]))
        if not looked:
            return
        header = Header(stamp_ns=cap.header.stamp_ns, frame_id=f.frame_id)
        self.publish("sightings", ControlPointFrame(header=header, capture_id=cap.capture_id,
                                                    image_topic=f.topics.get("color", ""), sightings=found))
        for s in found:
            self.log(f"{cap.capture_id}: control point {s.control_point} at pixel "
                     f"({s.pixel_uv[0]:.1f}, {s.pixel_uv[1]:.1f}), contrast {s.contrast:.0f}")

    def _hidden(self, depth: np.ndarray, pixel: np.ndarray, z_m: float) -> bool:
        """Something nearer than the target where it should be (a wall, the mockup): not in sight."""
        h, w = depth.shape
        u, v = int(round(pixel[0])), int(round(pixel[1]))
        if not (0 <= u < w and 0 <= v < h):
            return True
        patch = depth[max(0, v - 2):v + 3, max(0, u - 2):u + 3]
        patch = patch[np.isfinite(patch) & (patch > 0)]
        return bool(len(patch)) and float(np.median(patch)) < z_m - self.config.occlusion_m
