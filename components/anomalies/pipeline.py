"""Surface anomalies from D415 captures, as a list of named steps (the node, the tests and the
benchmark all run this).

Per frame: ``fused_depth`` (stereo corrected by the laser finders) -> ``creases`` (the other wall
of an inside corner and the floor set aside) -> ``detect`` (the paper's blur, CLAHE, Canny,
morphology, 50 cm cut, area rule) -> ``depth_residual`` (the 3-D evidence) -> ``SurfaceVotes.add`` (lifted onto the surfaces' (s, t)
grids). At the end: ``SurfaceVotes.result`` (candidates by the frames' vote, their cells and
areas mosaicked from the best-placed frames, the 3-D relief map, Dempster-Shafer fusion).
"""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from components.anomalies.edges import EdgeConfig, Regions, detect
from components.anomalies.fusion import FusionConfig
from components.anomalies.relief import ReliefConfig, depth_residual
from components.sensing.depth import Correction, fused_depth
from components.anomalies.creases import creases, steps
from components.anomalies.grid import Surface
from components.anomalies.merge import SurfaceVotes
from schemas.inspection import AnomalyDetections
from schemas.planning import Patch
from schemas.robot import LaserRanges


class PipelineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    edges: EdgeConfig = Field(default_factory=EdgeConfig)
    relief: ReliefConfig = Field(default_factory=ReliefConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    mm_per_px: float = Field(1.0, gt=0.2, le=20, description="the surfaces' (s, t) grid")
    margin_m: float = Field(0.05, ge=0, description="the grid reaches this far past a patch's extent")
    assign_m: float = Field(0.06, gt=0, description="a lifted pixel farther from the surface plane is not "
                            "on it (bulges reach 3 cm)")
    vote: float = Field(0.5, gt=0, le=1, description="a cell is a candidate where this share of its frames flagged it")
    crack_width_mm: float = Field(12.0, gt=0, description="an anomaly thinner on average is a crack")
    finder_correction: Correction = Field("none", description="how the laser finders' readings correct the "
                                          "stereo depth the frames' pixels are lifted by (plane, offset, none); "
                                          "measured in the README: none places them best at the close scan's standoff")
    align_m: float = Field(0.003, ge=0, description="each frame's flagged cells of a candidate may move this far "
                           "(whole cells) to lie best on the other frames' vote (0: not moved)")
    link_m: float = Field(0.01, ge=0, description="a crack's pieces are linked across gaps up to this long, "
                          "along the crack (``continuity``: its hairline stretches are below the detector's blur; 0: not)")
    area_reach_m: float | None = Field(0.003, ge=0, description="a candidate's area is the frames' flagged area "
                                       "within this of its blended cells (as far as the frames' misregistration; "
                                       "None: all of its neighbourhood's)")


class AnomalyPipeline:
    def __init__(self, config: PipelineConfig, surfaces: list[tuple[str, Patch]]):
        c = self.config = config
        self.surfaces = [Surface.of_patch(name, p, c.mm_per_px, c.margin_m) for name, p in surfaces]
        self.votes = SurfaceVotes(self.surfaces, c.assign_m, c.vote, min_area_mm2=c.edges.min_area_mm2,
                                  crack_width_mm=c.crack_width_mm, fusion=c.fusion, relief_config=c.relief,
                                  align_m=c.align_m, area_reach_m=c.area_reach_m, link_m=c.link_m)

    def add(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, D: np.ndarray, world_from_camera: np.ndarray,
            ranges: LaserRanges | None = None, capture_id: str = "") -> tuple[Regions, np.ndarray, int]:
        """One frame: (its regions, its fused depth, the finder readings used)."""
        fused, readings = fused_depth(depth, K, D, world_from_camera, ranges, self.config.edges.max_depth_m,
                                      self.config.finder_correction)
        off_wall = creases(fused, K)
        regions = detect(rgb, fused, K, self.config.edges, exclude=off_wall)
        residual = self.residual(depth, fused, K)
        self.votes.add(regions.mask, regions.valid, fused, K, D, world_from_camera, regions.reliability,
                       regions.coverage, residual, measured=np.isfinite(depth) & (depth > 0), capture_id=capture_id,
                       cut=regions.cut)
        return regions, fused, readings

    def residual(self, stereo: np.ndarray, fused: np.ndarray, K: np.ndarray) -> np.ndarray:
        """The frame's 3-D evidence (``depth_residual``, mm, NaN where not judged), from the fused
        depth where the stereo measured it. Stereo rounds an inside corner over its matching window,
        and a wall's free edge or an occluder's outline is a step of its own: it keeps farther off
        both. The stereo's holes (and the D415's left band, a quarter of the image) are filled from
        a plane in ``fused_depth``: no evidence, and the fill's seam with the wall reads as a step
        (~2 mm along seed 11's views turned towards the inside corner)."""
        margin = self.config.relief.corner_margin_mm
        off = creases(fused, K, margin_mm=margin) | steps(fused, K, self.config.relief.step_mm, margin_mm=margin)
        measured = np.isfinite(stereo) & (stereo > 0)
        return depth_residual(np.where(off | ~measured, 0.0, fused), K, self.config.relief)

    def result(self) -> AnomalyDetections:
        return self.votes.result(self.config.edges.rule)
