"""A capture as a perception node receives it: every sensor's data of one capture, joined.

On the bus a capture is several messages: the Foxglove-typed images and calibrations viewers
need (recorded once, as they are), the laser ranges, and last a :class:`~schemas.robot.CaptureInfo`
manifest naming them. A node that declares an input of type :class:`Capture` gets them joined
by the runtime (``runtime.bundles``, like ROS's message_filters but by exact identity, not by
stamp) in one handler call:

    inputs = {"capture": Capture}          # wired to  sim/captures
    def on_capture(self, cap: Capture):
        d415 = cap["d415"]                 # a SensorFrame
        rgb, depth = d415.color_array(), d415.depth_array()
        world_from_camera = d415.pose      # believed: joint encoders + nominal kinematics
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from schemas.header import Header
from schemas.robot import CaptureInfo, LaserRanges
from schemas.sensors import CameraCalibration, RawImage


def pose_matrix(position, orientation_xyzw) -> np.ndarray:
    """4x4 world-from-frame transform from a position and an (x, y, z, w) quaternion."""
    x, y, z, w = (float(v) for v in orientation_xyzw)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = position
    return T


@dataclass
class SensorFrame:
    """One sensor's share of a capture."""

    sensor: str
    frame_id: str
    stamp_ns: int
    pose: np.ndarray  # 4x4 world <- sensor frame, as the robot believes it
    calibration: CameraCalibration | None = None
    color: RawImage | None = None
    depth: RawImage | None = None
    ranges: LaserRanges | None = None
    valid_fraction: float | None = None
    topics: dict[str, str] = field(default_factory=dict)  # role (color, depth, ...) -> the topic it came on

    def color_array(self) -> np.ndarray:
        if self.color is None:
            raise KeyError(f"{self.sensor}: this capture has no colour image")
        return self.color.to_numpy()

    def depth_array(self) -> np.ndarray:
        """Depth in metres (0 = no value), float32."""
        if self.depth is None:
            raise KeyError(f"{self.sensor}: this capture has no depth image")
        a = self.depth.to_numpy()
        return a.astype(np.float32) * (1e-3 if self.depth.encoding in ("16UC1", "mono16") else 1.0)

    def K(self) -> np.ndarray:
        if self.calibration is None:
            raise KeyError(f"{self.sensor}: no calibration")
        return self.calibration.matrix()

    def distortion(self) -> np.ndarray:
        return np.array(self.calibration.D if self.calibration else [], float)


@dataclass
class Capture:
    """Everything one capture produced, keyed by sensor (``kinect``, ``d415``, ``lrf``)."""

    capture_id: str
    header: Header
    frames: dict[str, SensorFrame] = field(default_factory=dict)
    joints: list[float] = field(default_factory=list)  # the robot's joint readings at the capture
    laser_cross: bool = False  # the laser cross-line module was on (its lines are in the colour image)
    steering: bool = False  # taken to steer the arm, not as a view of the site (the detectors skip it)
    calibration: bool = False  # a view for the self-calibration: its pose error is not its neighbours'
    survey: bool = False  # a view of the site's control points on the floor (the detectors skip it)

    manifest: ClassVar[type] = CaptureInfo
    part_types: ClassVar[dict[str, type]] = {"color": RawImage, "depth": RawImage,
                                             "calibration": CameraCalibration, "ranges": LaserRanges}

    def __getitem__(self, sensor: str) -> SensorFrame:
        try:
            return self.frames[sensor]
        except KeyError:
            raise KeyError(f"capture {self.capture_id!r} has no {sensor!r} data (has {sorted(self.frames)})") from None

    def get(self, sensor: str) -> SensorFrame | None:
        return self.frames.get(sensor)

    @property
    def sensors(self) -> list[str]:
        return list(self.frames)

    @classmethod
    def assemble(cls, info: CaptureInfo, parts: dict[str, object]) -> "Capture":
        """``parts``: topic -> decoded message, for the topics the manifest names."""
        frames = {}
        for s in info.sensors:
            got = {role: parts.get(ref.topic) for role, ref in s.parts.items()}
            frames[s.sensor] = SensorFrame(s.sensor, s.frame_id, info.header.stamp_ns,
                                           pose_matrix(s.position_m, s.orientation_xyzw),
                                           calibration=got.get("calibration"), color=got.get("color"),
                                           depth=got.get("depth"), ranges=got.get("ranges"),
                                           valid_fraction=s.valid_fraction,
                                           topics={role: ref.topic for role, ref in s.parts.items()})
        return cls(info.capture_id, info.header, frames, list(info.joints), info.laser_cross, info.steering,
                   info.calibration, info.survey)
