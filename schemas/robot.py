"""Messages between the planners, the arm controller and the simulator.

A goal (:class:`MoveGoal`) goes to the arm controller, which answers with exactly one
:class:`MoveResult` per goal id (reached, or failed with a reason; never silence). The controller
sends the sim a sampled :class:`JointTrajectory`; the sim executes it and reports
:class:`~schemas.sensors.JointState`. Sensor captures are asked for with :class:`CaptureRequest`;
the sim publishes the frames on its sensor topics and one :class:`CaptureInfo` (the manifest) per
capture; nodes receive captures whole (:class:`schemas.capture.Capture`).
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.arrays import NDArray
from schemas.message import Message

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w


class MoveGoal(Message):
    """Put ``frame`` (a robot frame, e.g. the D415's optical frame) at a world pose, go to joints,
    or ``hold`` where the arm is. A goal that arrives while another is active is rejected unless
    it says ``preempt``: then the active goal is answered ``preempted`` and this one starts from
    the arm's state of motion (a ``hold`` with ``preempt`` is a cancel)."""

    schema_name = "qam.MoveGoal"
    goal_id: str = Field(min_length=1)
    frame: str = "tool0"
    position_m: Vec3 | None = None
    orientation_xyzw: Quat | None = None
    joints: list[float] | None = Field(None, description="joint target instead of a pose (7 values)")
    hold: bool = Field(False, description="stop and stay where the arm is (no target)")
    preempt: bool = Field(False, description="replace the active goal instead of being rejected")
    avoid_unknown: bool = Field(False, description="treat unmapped space as occupied (exploring)")
    free_roll: bool = Field(False, description="any rotation about the frame's z axis will do (a camera's "
                            "optical axis is what matters)")
    speed_scale: float = Field(0.5, gt=0, le=1, description="fraction of the joints' top speeds")
    timeout_s: float = Field(60.0, gt=0, description="sim seconds allowed for the whole move")

    @model_validator(mode="after")
    def _one_target(self) -> "MoveGoal":
        pose = self.position_m is not None and self.orientation_xyzw is not None
        if (self.position_m is None) != (self.orientation_xyzw is None):
            raise ValueError("a pose needs both position_m and orientation_xyzw")
        if pose + (self.joints is not None) + self.hold != 1:
            raise ValueError("give exactly one of: position_m + orientation_xyzw, joints, hold")
        if self.joints is not None and len(self.joints) != 7:
            raise ValueError(f"joints needs 7 values (track + 6 arm joints), got {len(self.joints)}")
        return self


class MoveResult(Message):
    schema_name = "qam.MoveResult"
    goal_id: str
    status: Literal["reached", "unreachable", "in_collision", "timeout", "rejected", "preempted"]
    detail: str = ""
    failed_at: Literal["", "goal", "path"] = Field("", description="in_collision: the goal posture itself "
                                                   "collides, or only the way there from where the arm was")
    lasting: bool = Field(False, description="the failure does not depend on what is mapped (no IK solution, the "
                          "robot's own body, the site's known floor or bounds): the same view fails again however "
                          "much more becomes known")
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
    laser_cross: bool = Field(False, description="the laser cross-line module is on: the D415's colour image "
                                                 "shows its lines")
    steering: bool = Field(False, description="taken to steer the arm (the highlight's servoing), not as a view "
                                              "of the site: the detectors skip it")
    calibration: bool = Field(False, description="a view for the robot's self-calibration (screws seen again from "
                              "another posture): the screw detector takes it, the anomaly detector not")
    survey: bool = Field(False, description="a view of the site's control points (surveyed targets on the floor): "
                         "only the survey finder and the self-calibration take it")


class PartRef(BaseModel):
    """One message of a capture: its topic and its seq (the producer and incarnation are the manifest's)."""

    model_config = ConfigDict(extra="forbid")
    topic: str
    seq: int = Field(ge=0)


class SensorCapture(BaseModel):
    """What one sensor contributed to a capture, where the robot believes the sensor was."""

    model_config = ConfigDict(extra="forbid")
    sensor: Literal["kinect", "d415", "lrf"]
    frame_id: str
    position_m: Vec3 = Field(description="believed sensor position in the world (joint encoders + nominal kinematics)")
    orientation_xyzw: Quat
    parts: dict[str, PartRef] = Field(description="role (color, depth, calibration, ranges) -> message")
    valid_fraction: float | None = Field(None, description="depth pixels (or beams) with a value")


class CaptureInfo(Message):
    """The manifest of one capture, published after all its parts: which sensors, which messages.

    A perception node does not read it directly: it declares an input of type
    :class:`schemas.capture.Capture` and gets the whole capture, parts joined, in one call.
    """

    schema_name = "qam.CaptureInfo"
    capture_id: str
    sensors: list[SensorCapture]
    joints: list[float] = Field(default_factory=list, description="the joint readings the poses were computed from")
    laser_cross: bool = Field(False, description="the laser cross-line module was on: its red lines are in the "
                                                 "colour image (not a frame for the detectors)")
    steering: bool = Field(False, description="taken to steer the arm, not as a view of the site (the detectors skip it)")
    calibration: bool = Field(False, description="a view for the self-calibration (the anomaly detector skips it)")
    survey: bool = Field(False, description="a view of the site's control points (the detectors skip it)")


class CaptureTruth(Message):
    """What really happened at a capture (truth topic, for evaluation and debugging only):
    the true sensor poses and the work light."""

    schema_name = "qam.CaptureTruth"
    capture_id: str
    sensor: str
    frame_id: str
    position_m: Vec3
    orientation_xyzw: Quat
    light_position_m: Vec3 | None = None
    light_intensity: float | None = None
    light_kelvin: float | None = None
    ambient: float | None = None
    exposure_gain: float | None = None
    laser_hit_m: Vec3 | None = Field(None, description="where the laser cross-line's beam really met a surface then")
    laser_hit_surface: str = Field("", description="the scene object it met")


class LaserRanges(Message):
    """The laser range finders: one distance per beam along each finder's z axis (0 = no return)."""

    schema_name = "qam.LaserRanges"
    capture_id: str = ""
    names: list[str]
    distances_m: list[float]
    origins_m: list[Vec3]
    directions: list[Vec3]


class LaserHit(Message):
    """Where the laser cross-line module's beam meets the first surface (the robot's own view: no
    object names; the sim's truth topic also says which object was hit)."""

    schema_name = "qam.LaserHit"
    hit: bool
    point_m: Vec3 | None = None
    distance_m: float | None = None


class LaserHitTruth(LaserHit):
    schema_name = "qam.LaserHitTruth"
    surface: str = Field("", description="scene object hit (a surface id for the inspected faces)")


class HandEyeError(BaseModel):
    model_config = ConfigDict(extra="forbid")
    translation_mm: float = Field(0.6, ge=0, description="per axis, 1 sigma")
    rotation_deg: float = Field(0.06, ge=0, description="per axis, 1 sigma")


class RobotSpec(BaseModel):
    """How the real robot differs from its model (mission ``robot:``), drawn once per run from the
    mission seed by the simulator. Nodes may read these magnitudes (a calibration report states
    them); the drawn errors themselves stay in the simulator. Sources of the defaults: README."""

    model_config = ConfigDict(extra="forbid")
    encoder_noise_rad: float = Field(1e-5, ge=0, description="revolute joint readings, 1 sigma per sample")
    track_encoder_noise_mm: float = Field(0.01, ge=0, description="track position reading, 1 sigma per sample")
    track_error_mm: float = Field(0.5, ge=0, description="offset of the real track from its model, 1 sigma per axis")
    link_offset_mm: float = Field(0.2, ge=0, description="joint origin errors of the arm, 1 sigma per axis per joint")
    joint_offset_deg: float = Field(0.005, ge=0, description="joint zero (and axis) errors, 1 sigma")
    hand_eye_error: HandEyeError = Field(default_factory=HandEyeError, description="per sensor mount")

    @classmethod
    def perfect(cls) -> "RobotSpec":
        return cls(encoder_noise_rad=0, track_encoder_noise_mm=0, track_error_mm=0, link_offset_mm=0,
                   joint_offset_deg=0, hand_eye_error=HandEyeError(translation_mm=0, rotation_deg=0))
