"""The mission file's ``scene:`` section: the lab room, the wall mockup and its defects.

Defaults reproduce the paper's case study (Sec. III, Fig. 2): an L-shaped interior wall of gypsum
boards on studs, 1500 mm (L) x 745 mm (W) x 1980 mm (H), in front of a robot on a 5800 mm track.
Where defects are placed is drawn from ``seed``; how many and how large is set here. What the
resulting wall actually measures is computed from the generated geometry (``ground_truth.json``).
"""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.site import ControlPoint


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RoomSpec(_Spec):
    size_m: tuple[float, float, float] = Field((8.0, 5.0, 3.0), description="x (along the track), y, z")
    origin_m: tuple[float, float] = Field((-1.1, -1.6), description="room corner (x, y) in the world frame")
    obstacles: int = Field(2, ge=0, le=8, description="clutter boxes the exploration must go around")
    obstacle_size_m: tuple[float, float] = Field((0.3, 0.7), description="min/max box edge")


class MockupSpec(_Spec):
    length_mm: float = Field(1500.0, gt=100, description="leg A, parallel to the track")
    width_mm: float = Field(745.0, gt=100, description="leg B, the return leg")
    height_mm: float = Field(1980.0, gt=100)
    corner_x_m: float = Field(3.6, description="world x of the inside corner")
    face_y_m: float = Field(1.6, gt=0.3, description="distance of leg A's face from the track axis")
    board_mm: float = Field(12.5, gt=0, description="gypsum board thickness")
    board_width_mm: float = Field(1200.0, gt=100, description="boards are this wide (the last is cut)")
    stud_spacing_mm: float = Field(400.0, gt=50)
    stud_mm: tuple[float, float] = Field((50.0, 75.0), description="stud width x depth")
    resolution_mm: float = Field(10.0, ge=2, le=50, description="surface mesh grid")
    texture_mm_per_px: float = Field(1.0, ge=0.25, le=5)


class FlatnessSpec(_Spec):
    bulges: int = Field(2, ge=0, le=20)
    bulge_amplitude_mm: tuple[float, float] = Field((24.0, 31.0), description="min/max peak displacement")
    bulge_radius_mm: tuple[float, float] = Field((170.0, 230.0), description="min/max gaussian sigma")
    warped_boards: int = Field(1, ge=0, le=10)
    warp_mm: tuple[float, float] = Field((6.0, 9.0), description="min/max bow of a warped board")


class ScrewSpec(_Spec):
    count: int = Field(33, ge=0, le=400)
    loose: int = Field(1, ge=0)
    recessed: int = Field(0, ge=0)
    loose_mm: tuple[float, float] = Field((2.5, 5.0), description="protrusion of a loose screw")
    recessed_mm: tuple[float, float] = Field((1.0, 2.5), description="depth of a recessed screw")
    head_diameter_mm: float = Field(8.5, gt=2)
    edge_margin_mm: float = Field(150.0, ge=0, description="no screw closer than this to the top/bottom")

    @model_validator(mode="after")
    def _fits(self) -> "ScrewSpec":
        if self.loose + self.recessed > self.count:
            raise ValueError(f"loose ({self.loose}) + recessed ({self.recessed}) exceed count ({self.count})")
        return self


class AnomalySpec(_Spec):
    discolorations: int = Field(4, ge=0, le=50)
    discoloration_radius_mm: tuple[float, float] = Field((95.0, 135.0), description="min/max mean radius")
    cracks: int = Field(3, ge=0, le=50)
    crack_length_mm: tuple[float, float] = Field((150.0, 350.0))
    crack_width_mm: tuple[float, float] = Field((1.5, 4.0))


class DistractorSpec(_Spec):
    """Screw-like marks a screw detector must not take for screws (paper Sec. II-B: the CNN sorts
    Hough circles into screws and the rest)."""
    nails: int = Field(8, ge=0, le=100, description="nail heads: plain grey discs, no cross")
    nail_diameter_mm: tuple[float, float] = Field((4.5, 6.5))
    specks: int = Field(10, ge=0, le=100, description="dark specks of dirt: small irregular blots")
    speck_diameter_mm: tuple[float, float] = Field((3.0, 9.0))
    holes: int = Field(4, ge=0, le=50, description="drilled holes: a dark bore inside a pale, torn rim")
    hole_diameter_mm: tuple[float, float] = Field((6.0, 10.0))


class SceneSpec(_Spec):
    seed: int | None = Field(None, description="defaults to the mission seed")
    room: RoomSpec = Field(default_factory=RoomSpec)
    mockup: MockupSpec = Field(default_factory=MockupSpec)
    corner_angle_deviation_deg: float = Field(-0.54, ge=-10, le=10, description="leg B rotated off 90 degrees")
    flatness: FlatnessSpec = Field(default_factory=FlatnessSpec)
    flatness_threshold_mm: float = Field(10.0, gt=0)
    screws: ScrewSpec = Field(default_factory=ScrewSpec)
    anomalies: AnomalySpec = Field(default_factory=AnomalySpec)
    distractors: DistractorSpec = Field(default_factory=DistractorSpec)
    track_length_m: float = Field(5.8, gt=0)
    control_points: list[ControlPoint] = Field(default_factory=list, description="survey targets on the floor, "
                                               "as the mission's site states them (each really lies off its stated "
                                               "centre by the survey's error, drawn from the seed)")
