"""Messages of the three-stage planning: stage hand-over, progress, surface patches, view plans."""
from __future__ import annotations

from typing import Literal

import numpy as np

from pydantic import BaseModel, ConfigDict, Field

from schemas.message import Message

Vec3 = tuple[float, float, float]
Stage = Literal["explore", "nbv", "segment", "scan", "geometry", "screws", "close_scan", "anomalies", "register",
                "highlight"]


class StageCommand(Message):
    """The sequencer starts a stage (the planners wait for theirs)."""

    schema_name = "qam.StageCommand"
    stage: Stage
    command: Literal["start", "stop"] = "start"


class StageStatus(Message):
    """A planner's progress, and its end (``done``) with what it achieved."""

    schema_name = "qam.StageStatus"
    stage: Stage
    state: Literal["running", "done", "failed"]
    views: int = Field(0, ge=0, description="captures taken in this stage")
    attempts: int = Field(0, ge=0, description="goals sent (reached or not)")
    frontiers: int | None = None
    clusters: int | None = None
    known_fraction: float | None = Field(None, description="share of the stage's volume no longer unknown")
    coverage: float | None = Field(None, description="the planner's own estimate (evaluation measures it independently)")
    mean_entropy: float | None = Field(None, description="the stage's volume's mean voxel entropy (nats)")
    detail: str = ""


class Patch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: int
    normal: Vec3 = Field(description="unit, pointing to the side the sensor saw it from")
    d: float = Field(description="plane: normal . x + d = 0")
    centroid_m: Vec3
    axis_u: Vec3 = Field(description="in-plane unit axis (horizontal when the patch is vertical)")
    axis_v: Vec3
    extent_u_m: tuple[float, float] = Field(description="min/max along axis_u from the centroid")
    extent_v_m: tuple[float, float]
    area_m2: float = Field(ge=0)
    points: int = Field(ge=0)
    vertical: bool

    @classmethod
    def of_nominal(cls, i: int, face) -> "Patch":
        """A drawn surface (``site.nominal_surfaces``) as a patch: its plane and axes."""
        n, c = face.normal, face.point(face.length_m / 2, face.height_m / 2)
        half_u, half_v = face.length_m / 2, face.height_m / 2
        return cls(id=i, normal=tuple(n.tolist()), d=float(-n @ c), centroid_m=tuple(c.tolist()),
                   axis_u=tuple(face.e_s.tolist()), axis_v=(0.0, 0.0, 1.0), extent_u_m=(-half_u, half_u),
                   extent_v_m=(-half_v, half_v), area_m2=face.length_m * face.height_m, points=0, vertical=True)

    def distance_m(self, points) -> np.ndarray:
        """Distance of each point (n, 3) to the patch's rectangle (its plane within its extents)."""
        rel = np.atleast_2d(np.asarray(points, float)) - np.array(self.centroid_m)
        a, b = rel @ np.array(self.axis_u), rel @ np.array(self.axis_v)
        da = a - np.clip(a, *self.extent_u_m)
        db = b - np.clip(b, *self.extent_v_m)
        return np.sqrt(da ** 2 + db ** 2 + (rel @ np.array(self.normal)) ** 2)

    @classmethod
    def of_site(cls, site) -> list["Patch"]:
        """The mission's drawn surfaces (``site.nominal_surfaces``; none without a site) as patches."""
        return [cls.of_nominal(i, f) for i, f in enumerate(site.nominal_surfaces)] if site is not None else []


class SurfacePatches(Message):
    """The segmentation of the reconstructed target: patches with ids stable for the same input."""

    schema_name = "qam.SurfacePatches"
    source: str = Field(description="which model was segmented ('fine', 'coarse')")
    patches: list[Patch]
    chosen: list[int] = Field(default_factory=list, description="patches the mission's rule picked for inspection")


class View(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: str
    frame: str
    position_m: Vec3
    orientation_xyzw: tuple[float, float, float, float]
    patch: int | None = None
    status: Literal["planned", "reached", "skipped"] = "planned"
    detail: str = ""
    target: str = Field("", description="what the view is for (a screw, a defect id)")
    capture_id: str = Field("", description="the capture taken there, once reached")


class ViewPlan(Message):
    """A stage's viewpoints in visiting order (re-published as they are reached or skipped)."""

    schema_name = "qam.ViewPlan"
    stage: Stage
    views: list[View]
    path_length_m: float = Field(0.0, ge=0, description="sensor path length of the order (TSP)")
    greedy_length_m: float | None = Field(None, description="nearest-neighbour order's, for comparison")
