"""What the robot may know of the site before it starts: the mission's ``site:`` section.

The paper's robot explores an unknown site, so this is deliberately little: the bounded space to
explore (a box), the floor, the robot's own track, and optionally the inspected walls as a drawing
or a BIM model gives them: *nominal* (as designed) geometry, flat and square, without the bulges,
the corner error or the defects that the inspection is there to find. Keep-out boxes are what a
site manager declares ("cabinet here"). Control points are what a surveyor leaves on a site:
printed targets fixed to the floor whose centres were measured in the site frame (a total station
or a laser tracker), each to its stated accuracy; the robot sights them to tie its own frame to the
site's (the one thing its own sensors cannot tell: where along its track it really stands).
Everything else the robot must measure.
"""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
UP = np.array([0.0, 0.0, 1.0])


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Box(_Strict):
    """An axis-aligned box in the world frame."""

    min_m: Vec3
    max_m: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> "Box":
        if not all(a < b for a, b in zip(self.min_m, self.max_m)):
            raise ValueError(f"min_m {list(self.min_m)} must be below max_m {list(self.max_m)} on every axis")
        return self

    def contains(self, point, margin_m: float = 0.0) -> bool:
        p = np.asarray(point, float)
        return bool(np.all(p >= np.array(self.min_m) - margin_m) and np.all(p <= np.array(self.max_m) + margin_m))

    @property
    def center(self) -> np.ndarray:
        return (np.array(self.min_m) + np.array(self.max_m)) / 2

    @property
    def size(self) -> np.ndarray:
        return np.array(self.max_m) - np.array(self.min_m)


class TrackSpec(_Strict):
    """The robot's linear track, as installed: along world x from the origin (the robot's URDF)."""

    length_m: float = Field(5.8, gt=0, description="travel of the carriage; must match the robot model")
    height_m: float = Field(0.15, ge=0, description="top of the rail above the floor")


class NominalSurface(_Strict):
    """A wall face as drawn: a vertical rectangle from ``start_m`` to ``end_m`` (floor plan, x y).

    The face looks to the right of the walk from start to end (normal = along x up): drawn from
    (2.1, 1.6) to (3.6, 1.6), it faces -y. ``s`` runs along the face from its start, ``t`` up.
    """

    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    start_m: Vec2
    end_m: Vec2
    bottom_z_m: float = 0.0
    height_m: float = Field(gt=0)
    thickness_m: float = Field(0.09, ge=0, description="construction behind the face (board + stud), for collisions")

    @model_validator(mode="after")
    def _length(self) -> "NominalSurface":
        if np.hypot(self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1]) < 0.05:
            raise ValueError(f"surface {self.id!r}: start_m and end_m are less than 5 cm apart")
        return self

    @property
    def length_m(self) -> float:
        return float(np.hypot(self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1]))

    @property
    def origin(self) -> np.ndarray:
        return np.array([self.start_m[0], self.start_m[1], self.bottom_z_m])

    @property
    def e_s(self) -> np.ndarray:
        d = np.array([self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1], 0.0])
        return d / np.linalg.norm(d)

    @property
    def e_t(self) -> np.ndarray:
        return UP.copy()

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e_s, UP)

    def point(self, s, t, extra_m: float = 0.0) -> np.ndarray:
        s, t = np.asarray(s, float), np.asarray(t, float)
        return self.origin + s[..., None] * self.e_s + t[..., None] * self.e_t + extra_m * self.normal

    def corners(self) -> np.ndarray:
        return np.array([self.point(s, t) for s, t in ((0, 0), (self.length_m, 0),
                                                       (self.length_m, self.height_m), (0, self.height_m))])


class ControlPoint(_Strict):
    """A surveyed target on the floor: a disc of four black and white quadrants (a survey target),
    its centre measured at ``position_m`` to ``sigma_mm``. The quadrants' edges run along world x
    and y."""

    id: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    position_m: Vec3 = Field(description="the target's printed centre as surveyed (on the floor: the tile's face "
                             "is 0.5 mm up)")
    sigma_mm: float = Field(0.1, ge=0, le=10, description="the survey's accuracy, 1 sigma per axis")
    radius_mm: float = Field(40.0, gt=5, le=300, description="of the quadrant disc (a white border around it)")


class SiteSpec(_Strict):
    bounds: Box = Field(description="the bounded space the robot may explore and map")
    floor_z_m: float = Field(0.0, description="floor height in the world frame")
    track: TrackSpec = Field(default_factory=TrackSpec)
    nominal_surfaces: list[NominalSurface] = Field(default_factory=list, description="as-designed wall faces "
                                                   "(a drawing / BIM), if the site has them")
    keep_out: list[Box] = Field(default_factory=list, description="volumes declared occupied (the arm avoids them)")
    clear: list[Box] = Field(default_factory=list, description="volumes declared empty at the start (e.g. the "
                             "robot's corridor along its track): the map starts with them free")
    control_points: list[ControlPoint] = Field(default_factory=list, description="surveyed targets on the floor "
                                               "(their centres in the site frame), if the site has them")

    @model_validator(mode="after")
    def _inside(self) -> "SiteSpec":
        lo, hi = self.bounds.min_m, self.bounds.max_m
        if not lo[2] <= self.floor_z_m < hi[2]:
            raise ValueError(f"floor_z_m {self.floor_z_m} is not inside bounds z [{lo[2]}, {hi[2]})")
        for i, s in enumerate(self.nominal_surfaces):
            for c in s.corners():
                if not self.bounds.contains(c, 1e-6):
                    raise ValueError(f"nominal_surfaces[{i}] ({s.id}): corner {np.round(c, 3).tolist()} is outside bounds")
        ids = [s.id for s in self.nominal_surfaces]
        if len(set(ids)) != len(ids):
            raise ValueError(f"nominal_surfaces: duplicate ids in {ids}")
        for i, c in enumerate(self.control_points):
            if not self.bounds.contains(c.position_m, 1e-6):
                raise ValueError(f"control_points[{i}] ({c.id}): {list(c.position_m)} is outside bounds")
            if abs(c.position_m[2] - self.floor_z_m) > 0.01:
                raise ValueError(f"control_points[{i}] ({c.id}): z {c.position_m[2]} is not on the floor "
                                 f"(floor_z_m {self.floor_z_m})")
        ids = [c.id for c in self.control_points]
        if len(set(ids)) != len(ids):
            raise ValueError(f"control_points: duplicate ids in {ids}")
        return self

    def nominal(self, surface_id: str) -> NominalSurface:
        for s in self.nominal_surfaces:
            if s.id == surface_id:
                return s
        raise KeyError(f"no nominal surface {surface_id!r} in site (have {[s.id for s in self.nominal_surfaces]})")
