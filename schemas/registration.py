"""What the registrar says: how the frames and the local model were registered, and the
world-locked defect map (every defect once, with a world position and its uncertainty).

Transforms are world-frame corrections: a point the robot believed at p is at ``T @ p``.
"""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.inspection import Vec3
from schemas.message import Message

Matrix4 = tuple[tuple[float, float, float, float], ...]
DefectKind = Literal["screw", "crack", "discoloration", "not_flat", "volumetric"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FrameCorrection(_Strict):
    """Common-source registration of one dense frame onto the local model built so far."""

    capture_id: str
    translation_mm: float = Field(ge=0, description="size of the applied correction at the frame's centre")
    rotation_deg: float = Field(ge=0)
    constrained: int = Field(ge=0, le=6, description="degrees of freedom the frame's geometry pinned "
                                                     "(a flat wall alone: 3); only those were corrected")
    fitness: float = Field(ge=0, le=1, description="share of the frame's points with a model point near")
    rmse_mm: float = Field(ge=0)
    centre_m: Vec3 = Field(description="the frame's points' centre (where the correction applies)")
    transform: Matrix4


class SiteRegistration(_Strict):
    """Cross-source registration (CICP) of the local model onto the stage-1 site model, weighed
    against what the robot's calibration already guarantees."""

    method: str = "cicp"
    local_surfels: int = Field(ge=0)
    site_surfels: int = Field(ge=0)
    fitness: float = Field(ge=0, le=1)
    rmse_mm: float = Field(ge=0)
    measured_translation_mm: float = Field(ge=0, description="the local model -> site model transform CICP found")
    measured_rotation_deg: float = Field(ge=0)
    applied_translation_mm: float = Field(ge=0, description="the part of it applied (Gaussian fusion with the prior)")
    applied_rotation_deg: float = Field(ge=0)
    prior_sigma_mm: float = Field(ge=0, description="the robot's pose accuracy (its calibration magnitudes)")
    site_sigma_mm: float = Field(ge=0, description="the site model's own accuracy (its sensor)")
    measured: Matrix4
    applied: Matrix4


class ControlPointSighting(_Strict):
    """A survey target's centre found in one frame (``components.survey``)."""

    control_point: str = Field(description="its id in the mission's site.control_points")
    pixel_uv: tuple[float, float] = Field(description="the quadrants' saddle point, sub-pixel")
    position_m: Vec3 = Field(description="believed world position: the pixel's ray met with the floor's depth")
    contrast: float = Field(ge=0, description="dark vs bright quadrants, grey levels (0-255)")


class ControlPointFrame(Message):
    """The survey-target finder's view of one D415 capture."""

    schema_name = "qam.ControlPointFrame"
    capture_id: str
    image_topic: str = Field("", description="the colour image the pixels refer to")
    sightings: list[ControlPointSighting] = Field(default_factory=list)


class OriginEstimate(_Strict):
    """One URDF joint origin's error as the self-calibration estimated it (see ``components.robot.origins``)."""

    joint: str
    translation_mm: Vec3 = Field(description="added to the origin's xyz, in the parent's frame")
    rotation_deg: Vec3 = Field(description="a rotation vector, after the origin's rpy, in the joint's frame")


class RobotCalibration(_Strict):
    """The robot's self-calibration from the screw heads it saw from several postures
    (``components.registration.calibration``): the joint-origin errors of one sensor's chain."""

    frame: str = Field(description="the sensor frame whose chain was estimated")
    screws: int = Field(0, ge=0, description="screws seen from two captures or more")
    control_points: int = Field(0, ge=0, description="surveyed targets sighted (they tie the estimate to the site frame)")
    control_point_error_mm: float | None = Field(None, ge=0, description="rms across-ray distance of their sightings "
                                                 "from their surveyed centres, believed poses")
    control_point_error_after_mm: float | None = Field(None, ge=0, description="... with the estimated errors")
    sightings: int = Field(0, ge=0, description="their sightings used")
    rejected: int = Field(0, ge=0, description="sightings dropped as outliers")
    residual_before_mm: float = Field(0.0, ge=0, description="rms across-ray disagreement of a screw's sightings, believed poses")
    residual_after_mm: float = Field(0.0, ge=0, description="... with the estimated errors")
    held_out_before_mm: float | None = Field(None, ge=0, description="the same of screws left out of the "
                                             "estimate, believed poses (None: too few screws to leave some out)")
    held_out_after_mm: float | None = Field(None, ge=0, description="... with the errors estimated from the others")
    applied: bool = Field(True, description="false: the held-out screws did not agree better, the believed poses kept")
    correction_median_mm: float = Field(0.0, ge=0, description="how far the calibration moves the frames' wall points")
    correction_max_mm: float = Field(0.0, ge=0)
    origins: list[OriginEstimate] = Field(default_factory=list, description="the errors applied (none when not applied)")


class RegistrationReport(Message):
    schema_name = "qam.RegistrationReport"
    frames: list[FrameCorrection] = Field(default_factory=list)
    site: SiteRegistration | None = None
    local_points: int = Field(0, ge=0, description="points in the fused local model")
    site_points: int = Field(0, ge=0, description="points in the stage-1 site model")
    lock: Literal["robot", "site"] = Field("robot", description="which frame the defects are locked to")
    calibration: RobotCalibration | None = None


class Defect(_Strict):
    id: str
    kind: DefectKind
    source: str = Field(description="the detection it came from (topic:id)")
    surface: str = ""
    position_m: Vec3 = Field(description="world position after registration")
    believed_m: Vec3 = Field(description="the detector's world position (believed poses, before registration)")
    position_std_mm: float = Field(ge=0, description="1-sigma uncertainty of the position")
    normal: Vec3 | None = Field(None, description="the surface's normal there, towards the inspector")
    frames: int = Field(0, ge=0, description="frames that saw it")
    state: str = Field("", description="screws: ok / loose / recessed / unknown")
    area_mm2: float | None = None
    size_mm: float | None = Field(None, description="protrusion, depth or deviation, signed")


class DefectMap(Message):
    """The world-locked defect map: one entry per physical defect."""

    schema_name = "qam.DefectMap"
    defects: list[Defect] = Field(default_factory=list)
    lock: Literal["robot", "site"] = "robot"
    calibration: RobotCalibration | None = Field(None, description="the poses the positions are in: the robot "
                                                 "model with these errors (a node aiming at a defect uses it too)")

    def of_kind(self, *kinds: str) -> list[Defect]:
        return [d for d in self.defects if d.kind in kinds]
