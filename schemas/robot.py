"""Messages between the planners, the arm controller and the simulator.

A goal (:class:`MoveGoal`) goes to the arm controller, which answers with exactly one
:class:`MoveResult` per goal id (reached, or failed with a reason; never silence). The controller
sends the sim a sampled :class:`JointTrajectory`; the sim executes it and reports
:class:`~schemas.sensors.JointState`. Sensor captures are asked for with :class:`CaptureRequest`;
the sim publishes the frames on its sensor topics and one :class:`CaptureInfo` per capture.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from schemas.arrays import NDArray
from schemas.message import Message

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w


class MoveGoal(Message):
    """Put ``frame`` (a robot frame, e.g. the D415's optical frame) at a world pose, or go to joints."""

    schema_name = "qam.MoveGoal"
    goal_id: str = Field(min_length=1)
    frame: str = "tool0"
    position_m: Vec3 | None = None
    orientation_xyzw: Quat | None = None
    joints: list[float] | None = Field(None, description="joint target instead of a pose (7 values)")
    speed_scale: float = Field(0.5, gt=0, le=1, description="fraction of the joints' top speeds")
    timeout_s: float = Field(60.0, gt=0, description="sim seconds allowed for the whole move")

    @model_validator(mode="after")
    def _one_target(self) -> "MoveGoal":
        pose = self.position_m is not None and self.orientation_xyzw is not None
        if pose == (self.joints is not None):
            raise ValueError("give either position_m + orientation_xyzw or joints")
        if self.joints is not None and len(self.joints) != 7:
            raise ValueError(f"joints needs 7 values (track + 6 arm joints), got {len(self.joints)}")
        return self


class MoveResult(Message):
    schema_name = "qam.MoveResult"
    goal_id: str
    status: Literal["reached", "unreachable", "in_collision", "timeout", "rejected"]
    detail: str = ""
    joints: list[float] = Field(default_factory=list, description="joint positions at the end")
    position_error_m: float | None = None
    rotation_error_rad: float | None = None
    duration_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "reached"


class JointTrajectory(Message):
    """Joint positions and velocities sampled every ``dt_s`` from the trajectory's start time."""

    schema_name = "qam.JointTrajectory"
    goal_id: str
    names: list[str]
    start_ns: int = Field(ge=0, description="sim time of the first sample")
    dt_s: float = Field(gt=0)
    positions: NDArray
    velocities: NDArray

    @classmethod
    def from_arrays(cls, goal_id: str, names, start_ns: int, dt_s: float, positions, velocities) -> "JointTrajectory":
        return cls(goal_id=goal_id, names=list(names), start_ns=int(start_ns), dt_s=float(dt_s),
                   positions=NDArray.from_numpy(np.asarray(positions, np.float64)),
                   velocities=NDArray.from_numpy(np.asarray(velocities, np.float64)))

    @property
    def duration_s(self) -> float:
        return (self.positions.shape[0] - 1) * self.dt_s


class CaptureRequest(Message):
    schema_name = "qam.CaptureRequest"
    capture_id: str = Field(min_length=1)
    sensors: list[Literal["kinect", "d415", "lrf"]] = Field(min_length=1)


class CaptureInfo(Message):
    """What one sensor saw for one capture: where it was, how it was lit, where the data went."""

    schema_name = "qam.CaptureInfo"
    capture_id: str
    sensor: str
    frame_id: str
    camera_position_m: Vec3
    camera_orientation_xyzw: Quat
    light_position_m: Vec3 | None = None
    light_intensity: float | None = None
    ambient: float | None = None
    topics: list[str] = Field(default_factory=list)
    valid_fraction: float | None = Field(None, description="depth pixels with a value")


class LaserRanges(Message):
    """The laser range finders: one distance per beam along each finder's z axis (0 = no return)."""

    schema_name = "qam.LaserRanges"
    capture_id: str = ""
    names: list[str]
    distances_m: list[float]
    origins_m: list[Vec3]
    directions: list[Vec3]


class LaserHit(Message):
    """Where the laser cross-line module points: the first surface its beam meets."""

    schema_name = "qam.LaserHit"
    hit: bool
    point_m: Vec3 | None = None
    distance_m: float | None = None
    surface: str = Field("", description="scene object hit (a surface id for the inspected faces)")
