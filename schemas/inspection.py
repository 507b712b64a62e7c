"""The inspection report: what a (perfect or robotic) inspector writes about a wall.

The scene generator writes one from the generated geometry and texture (``ground_truth.json``);
the detectors and the registrar fill the same schema from measurements, so evaluating a mission
is comparing two files (see :func:`compare` in later issues). Units are in the field names:
``_m`` metres (world frame), ``_mm`` millimetres, ``_mm2`` square millimetres, ``_deg`` degrees.
"""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SurfaceReport(_Strict):
    id: str = Field(description="surface id, also the name of its mesh object in scene.obj")
    normal: Vec3 = Field(description="unit normal of the PCA-fitted plane, pointing to the inspector")
    centroid_m: Vec3 = Field(description="centroid of the fitted plane (area-weighted)")
    area_mm2: float = Field(ge=0)
    not_flat_fraction: float = Field(ge=0, le=1, description="area fraction deviating > threshold from the plane")
    max_deviation_mm: float = Field(ge=0, description="largest |distance| to the fitted plane")
    flatness_threshold_mm: float = Field(10.0, gt=0)


class AnomalyReport(_Strict):
    id: str
    kind: Literal["discoloration", "crack"]
    surface: str
    centroid_m: Vec3
    area_mm2: float = Field(ge=0)
    bbox_m: tuple[Vec3, Vec3] | None = Field(None, description="axis-aligned world box (min, max)")


class ScrewReport(_Strict):
    id: str
    surface: str
    position_m: Vec3 = Field(description="centre of the screw head (on the board surface for ok screws)")
    state: Literal["ok", "loose", "recessed"]
    protrusion_mm: float = Field(description="head height above (+) or below (-) the surrounding board")


class Coverage(_Strict):
    exploration: float = Field(ge=0, le=1, description="fraction of the room's surfaces observed")
    target_area: float = Field(ge=0, le=1, description="fraction of the target surfaces scanned")


class InspectionReport(_Strict):
    source: Literal["ground_truth", "measured"] = "measured"
    scene_seed: int | None = None
    surfaces: list[SurfaceReport]
    not_flat_fraction: float = Field(0.0, ge=0, le=1, description="area-weighted over the surfaces")
    max_deviation_mm: float = Field(0.0, ge=0, description="largest over the surfaces")
    corner_angle_deg: float | None = Field(None, description="interior angle between the two legs")
    corner_angle_deviation_deg: float | None = Field(None, description="corner_angle_deg - 90")
    anomalies: list[AnomalyReport] = Field(default_factory=list)
    anomaly_area_mm2: float = Field(0.0, ge=0)
    anomaly_fraction: float = Field(0.0, ge=0, le=1, description="anomaly area / inspected surface area")
    screws: list[ScrewReport] = Field(default_factory=list)
    coverage: Coverage = Field(default_factory=lambda: Coverage(exploration=0.0, target_area=0.0))

    def surface(self, surface_id: str) -> SurfaceReport:
        for s in self.surfaces:
            if s.id == surface_id:
                return s
        raise KeyError(f"no surface {surface_id!r} in the report (have {[s.id for s in self.surfaces]})")

    def to_json(self) -> str:
        return self.model_dump_json(indent=2)
