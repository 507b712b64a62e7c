"""The inspection report: what a (perfect or robotic) inspector writes about a wall.

The scene generator writes one from the generated geometry and texture (``ground_truth.json``);
the detectors and the registrar fill the same schema from measurements, so evaluating a mission
is comparing two files (see :func:`compare` in later issues). Units are in the field names:
``_m`` metres (world frame), ``_mm`` millimetres, ``_mm2`` square millimetres, ``_deg`` degrees.
"""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.message import Message

Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class AnomalyMask(_Strict):
    """Where a surface's anomalies are, as a label image in the surface's own (s, t) coordinates.

    Pixel (row, col) covers s = (col + 0.5) * mm_per_px / 1000 and t = height - (row + 0.5) *
    mm_per_px / 1000 metres (row 0 at the top edge), the face texture's layout; its value is the
    label of the anomaly there (0 = none). 16-bit PNG, beside the report file.
    """

    path: str = Field(description="PNG file, relative to the report")
    mm_per_px: float = Field(gt=0)
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)
    labels: dict[str, int] = Field(default_factory=dict, description="anomaly id -> pixel value")


class SurfaceReport(_Strict):
    id: str = Field(description="surface id, also the name of its mesh object in scene.obj")
    normal: Vec3 = Field(description="unit normal of the PCA-fitted plane, pointing to the inspector")
    centroid_m: Vec3 = Field(description="centroid of the fitted plane (area-weighted)")
    area_mm2: float = Field(ge=0)
    not_flat_fraction: float = Field(ge=0, le=1, description="area fraction deviating > threshold from the plane")
    max_deviation_mm: float = Field(ge=0, description="largest |distance| to the fitted plane")
    flatness_threshold_mm: float = Field(10.0, gt=0)
    anomaly_mask: AnomalyMask | None = None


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
    state: Literal["ok", "loose", "recessed", "unknown"] = Field(description="unknown: found, never laser-checked "
                                                                   "(measured reports only)")
    protrusion_mm: float | None = Field(description="head height above (+) or below (-) the surrounding board")


class Coverage(_Strict):
    """What a mission achieved, as fractions of the *observable* surface (see ObservableReport)."""

    exploration: float = Field(ge=0, le=1, description="fraction of the observable site surface observed (stage 1)")
    target_area: float = Field(ge=0, le=1, description="fraction of the observable target surfaces scanned (stage 3)")


class ObservedArea(_Strict):
    area_m2: float = Field(ge=0)
    kinect_fraction: float = Field(ge=0, le=1, description="share a Kinect on the robot can see")
    d415_fraction: float = Field(ge=0, le=1, description="share the D415 can see at inspection range")


class ObservableReport(_Strict):
    """The surface the robot's sensors can see at all, from poses it can reach: what coverage is
    measured against (``observable.npz`` beside the report holds the surfels)."""

    path: str = "observable.npz"
    poses: int = Field(ge=0, description="collision-free robot poses sampled along the track")
    surfels: int = Field(ge=0)
    total: ObservedArea
    objects: dict[str, ObservedArea] = Field(default_factory=dict, description="per scene object")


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
    coverage: Coverage | None = Field(None, description="measured reports: what the mission covered")
    observable: ObservableReport | None = Field(None, description="ground truth: what can be covered at all")

    def surface(self, surface_id: str) -> SurfaceReport:
        for s in self.surfaces:
            if s.id == surface_id:
                return s
        raise KeyError(f"no surface {surface_id!r} in the report (have {[s.id for s in self.surfaces]})")

    def to_json(self) -> str:
        return self.model_dump_json(indent=2)


class BoardPlane(_Strict):
    """A surface's robust plane (bulges down-weighted: the board as installed) beside the PCA one."""

    surface: str
    normal: Vec3
    centroid_m: Vec3
    max_offset_mm: float = Field(ge=0, description="largest |deviation| of the flatness map from this plane")
    tilt_from_pca_deg: float = Field(ge=0, description="angle between this plane and the PCA plane")



class GeometryReport(Message):
    """What the geometry detector measured on the dense cloud of the inspected surfaces: flatness
    per surface (the paper's PCA plane), the corner angle between adjacent surfaces."""

    schema_name = "qam.GeometryReport"
    surfaces: list[SurfaceReport]
    board_planes: list[BoardPlane] = Field(default_factory=list)
    not_flat_fraction: float = Field(0.0, ge=0, le=1, description="area-weighted over the surfaces")
    max_deviation_mm: float = Field(0.0, ge=0)
    corner_surfaces: tuple[str, str] | None = None
    corner_angle_deg: float | None = None
    corner_angle_deviation_deg: float | None = Field(None, description="corner_angle_deg - expected")
    points_used: int = Field(0, ge=0)
    points_rejected: int = Field(0, ge=0, description="dense points off every surface's plane (outliers)")
    registered: bool = Field(False, description="the registrar's: measured again on the dense frames of every "
                             "scan through the self-calibrated poses (the detector's: on the mapper's cloud)")


class ScrewSighting(_Strict):
    """One Hough candidate of one frame, as the CNN scored it and lifted to the world."""

    capture_id: str
    pixel: tuple[float, float]
    radius_px: float = Field(ge=0)
    probability: float = Field(ge=0, le=1, description="the CNN's screw probability")
    position_m: Vec3 | None = Field(None, description="through the depth and the believed pose; None: no depth")
    camera_m: Vec3 | None = Field(None, description="the camera's believed centre when it saw the candidate")


class _FrameView(Message):
    """A detector's view of one capture: which image its pixels refer to."""

    capture_id: str
    image_topic: str = Field("", description="the colour image the pixels refer to")
    width_px: int
    height_px: int


class ScrewFrame(_FrameView):
    """The screw detector's view of one D415 capture (for viewers and for checking one frame)."""

    schema_name = "qam.ScrewFrame"
    candidates: int = Field(ge=0, description="Hough circles proposed")
    sightings: list[ScrewSighting] = Field(default_factory=list, description="those the CNN did not reject outright")


class ScrewDetection(_Strict):
    """One physical screw: its sightings across overlapping frames merged by world position."""

    id: str
    position_m: Vec3
    position_std_mm: float = Field(ge=0, description="spread of the sightings' positions")
    probability: float = Field(ge=0, le=1, description="mean CNN probability over its sightings")
    sightings: int = Field(ge=1)
    accepted: bool = Field(description="probability at or above the detector's threshold")
    seen_from: Vec3 | None = Field(None, description="unit mean direction from the screw to the cameras that saw it: "
                                   "which way the board it is on faces, near an inside corner too")
    state: Literal["unknown", "ok", "loose", "recessed"] = "unknown"
    protrusion_mm: float | None = Field(None, description="head above (+) or below (-) the board, from the lasers")
    laser_head_m: Vec3 | None = Field(None, description="where the finder's beam met the head (the check's reading)")


class ScrewDetections(Message):
    """Every screw the detector has found so far (accepted or not yet), merged across views."""

    schema_name = "qam.ScrewDetections"
    screws: list[ScrewDetection] = Field(default_factory=list)
    frames: int = Field(0, ge=0)
    threshold: float = Field(0.5, ge=0, le=1)

    @property
    def accepted(self) -> list[ScrewDetection]:
        return [s for s in self.screws if s.accepted]


class AnomalyRegion(_Strict):
    """One region of a frame's anomaly mask, as an outline in the frame's pixels (for viewers)."""

    outline_px: list[tuple[float, float]] = Field(description="polygon (u, v), simplified")
    area_mm2: float = Field(ge=0, description="on the wall, from depth and intrinsics")


class AnomalyFrame(_FrameView):
    """The anomaly detector's view of one D415 capture: the regions it took for anomalies."""

    schema_name = "qam.AnomalyFrame"
    regions: list[AnomalyRegion] = Field(default_factory=list)
    candidates: int = Field(0, ge=0, description="dense-edge regions before the area rule")
    light_ratio: float = Field(1.0, ge=0, description="how unevenly the wall is lit (p99/p1 of broad brightness)")
    reliability: float = Field(1.0, ge=0, le=1, description="of this frame's 2-D evidence, from its light")
    finder_readings: int = Field(0, ge=0, description="laser readings that corrected the stereo depth")


class SurfaceGrid(_Strict):
    """A surface's (s, t) raster in the world: cell (row, col) is centred on
    origin + (col + 0.5) * px * axis_s + (height_px - row - 0.5) * px * axis_t, px = mm_per_px / 1000
    (row 0 at the top, as the ground truth's masks)."""

    surface: str
    origin_m: Vec3 = Field(description="the (s, t) = (0, 0) corner")
    axis_s: Vec3 = Field(description="unit, along the surface")
    axis_t: Vec3 = Field(description="unit, up the surface")
    normal: Vec3 = Field(description="unit, towards the inspector")
    mm_per_px: float = Field(gt=0)
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)

    def world(self, rows, cols):
        """(n, 3) world centres of cells (``rows``, ``cols``) on the grid's plane."""
        import numpy as np

        px = self.mm_per_px / 1000
        s = (np.asarray(cols, float) + 0.5) * px
        t = (self.height_px - np.asarray(rows, float) - 0.5) * px
        return np.array(self.origin_m) + s[:, None] * np.array(self.axis_s) + t[:, None] * np.array(self.axis_t)


class AnomalyView(_Strict):
    """One frame an anomaly's mask was blended from, and its share of the blend's weight there."""

    capture_id: str
    weight: float = Field(ge=0, le=1)


class AnomalyDetection(_Strict):
    id: str
    kind: Literal["discoloration", "crack"]
    surface: str
    label: int = Field(ge=1, description="its value in the surface's label mask")
    centroid_m: Vec3
    area_mm2: float = Field(ge=0)
    length_mm: float = Field(ge=0, description="longest extent along the surface")
    mean_width_mm: float = Field(ge=0, description="area / length: a crack is a thin one")
    frames: int = Field(ge=1, description="frames that saw it as an anomaly")
    support: float = Field(ge=0, le=1, description="share of the frames seeing its cells that flagged them")
    relief_share: float = Field(0.0, ge=0, le=1, description="share of it where the fused depth changes sharply")
    belief: float = Field(1.0, ge=0, le=1, description="Dempster-Shafer Bel(defect) over its sources")
    plausibility: float = Field(1.0, ge=0, le=1, description="1 - Bel(clear)")
    conflict: float = Field(0.0, ge=0, le=1, description="the sources' conflict K")
    sources: int = Field(0, ge=0, description="frames (and the relief) that gave evidence")
    accepted: bool = Field(True, description="a defect by the detector's decision (fused, or the 2-D vote alone)")
    views: list[AnomalyView] = Field(default_factory=list, description="the frames its mask was blended from, "
                                     "weighted as the blend weighted them (for moving it with their poses' corrections)")


class VolumetricDefect(_Strict):
    """A sharp change in the fused (stereo + laser) depth of a surface: something standing out of
    it (+) or sunk into it (-), e.g. a loose screw head."""

    id: str
    surface: str
    centroid_m: Vec3
    area_mm2: float = Field(ge=0)
    height_mm: float = Field(description="the largest departure from the smooth surface, signed")


class AnomalyDetections(Message):
    """Surface anomalies merged over every frame: one label mask per surface in its (s, t) grid."""

    schema_name = "qam.AnomalyDetections"
    grids: list[SurfaceGrid] = Field(default_factory=list)
    masks_png: list[bytes] = Field(default_factory=list, description="per grid: 16-bit PNG (height_px, width_px), "
                                   "the anomaly's label, 0 none")
    seen_png: list[bytes] = Field(default_factory=list, description="per grid: 8-bit PNG, 1 where a frame saw the cell")
    anomalies: list[AnomalyDetection] = Field(default_factory=list)
    volumetric: list[VolumetricDefect] = Field(default_factory=list)
    frames: int = Field(0, ge=0)
    rule: str = Field("", description="the area rule used (see components.anomalies.edges)")
    decision: str = Field("fused", description="fused (Dempster-Shafer) or 2d (the vote alone)")
    registered: bool = Field(False, description="the registrar's: masks and centroids moved by the robot's "
                             "self-calibration (the detector's own are through the believed poses)")

    @property
    def accepted(self) -> list[AnomalyDetection]:
        return [a for a in self.anomalies if a.accepted]

    def mask(self, k: int):
        """Grid ``k``'s label mask as a (height_px, width_px) uint16 array."""
        return _png(self.masks_png[k])

    def seen(self, k: int):
        return _png(self.seen_png[k]) > 0


def mask_png(image) -> bytes:
    """A label (uint16) or seen (uint8) mask as the PNG bytes ``AnomalyDetections`` carries."""
    import cv2

    ok, data = cv2.imencode(".png", image)
    assert ok, "PNG encoding of a label mask cannot fail"
    return data.tobytes()


def _png(data: bytes):
    import cv2
    import numpy as np

    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
