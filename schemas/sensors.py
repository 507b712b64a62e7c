"""Sensor and geometry messages that must open in Foxglove: images, point clouds, transforms.

They travel as Foxglove protobuf (see ``schemas.foxglove``); the pydantic model is the typed view.
Joint states are small and travel as JSON.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, model_validator

from schemas.bulk import BulkMessage
from schemas.foxglove import ProtoCodec, set_timestamp
from schemas.header import Header
from schemas.message import Message

_BYTES_PER_PIXEL = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "mono8": 1, "mono16": 2, "16UC1": 2, "32FC1": 4}
_NUMPY = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "mono8": (np.uint8, 1),
          "mono16": (np.uint16, 1), "16UC1": (np.uint16, 1), "32FC1": (np.float32, 1)}


class _Proto(Message):
    proto_type: ClassVar[str] = ""

    @classmethod
    def make_codec(cls):
        return ProtoCodec(cls, cls.proto_type)


class RawImage(BulkMessage, _Proto):
    """An uncompressed image (``foxglove.RawImage``). Depth is ``32FC1`` metres or ``16UC1`` mm."""

    schema_name = "foxglove.RawImage"
    proto_type = "foxglove.RawImage"
    width: int = Field(ge=0)
    height: int = Field(ge=0)
    encoding: str
    step: int = Field(ge=0, description="bytes per row")
    data: bytes

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> "RawImage":
        if self.encoding not in _BYTES_PER_PIXEL:
            raise ValueError(f"encoding {self.encoding!r} is not one of {sorted(_BYTES_PER_PIXEL)}")
        n = self.bulk_length(info)
        if self.step < self.width * _BYTES_PER_PIXEL[self.encoding] or n != self.step * self.height:
            raise ValueError(f"{n} bytes do not fit {self.width}x{self.height} {self.encoding} step {self.step}")
        return self

    @classmethod
    def from_numpy(cls, array: np.ndarray, encoding: str, header: Header | None = None) -> "RawImage":
        dtype, channels = _NUMPY[encoding]
        a = np.ascontiguousarray(array, dtype=dtype)
        h, w = a.shape[:2]
        if (a.shape[2] if a.ndim == 3 else 1) != channels:
            raise ValueError(f"{encoding} wants {channels} channels, array has shape {a.shape}")
        return cls(header=header or Header(), width=w, height=h, encoding=encoding,
                   step=w * channels * a.itemsize, data=a.tobytes())

    def to_numpy(self) -> np.ndarray:
        dtype, channels = _NUMPY[self.encoding]
        a = np.frombuffer(self.data, dtype=dtype).reshape(self.height, self.step // np.dtype(dtype).itemsize)
        a = a[:, : self.width * channels]
        return a.reshape(self.height, self.width, channels) if channels > 1 else a

    def to_proto(self, pb) -> None:
        set_timestamp(pb.timestamp, self.header.stamp_ns)
        pb.frame_id = self.header.frame_id
        pb.width, pb.height, pb.encoding, pb.step = self.width, self.height, self.encoding, self.step
        # ``data`` is appended by ProtoCodec (bulk_field): copying it into protobuf costs ~1 ms/MB

    @classmethod
    def from_proto(cls, pb, header: Header, bulk=None) -> "RawImage":
        return cls.with_bulk(dict(header=header, width=pb.width, height=pb.height, encoding=pb.encoding, step=pb.step),
                             pb.data if bulk is None else bulk)


class Vector3(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class Pose(BaseModel):
    model_config = ConfigDict(extra="forbid")
    position: Vector3 = Field(default_factory=Vector3)
    orientation: Quaternion = Field(default_factory=Quaternion)


def _pose_to_proto(pose: Pose, pb) -> None:
    p, q = pose.position, pose.orientation
    pb.position.x, pb.position.y, pb.position.z = p.x, p.y, p.z
    pb.orientation.x, pb.orientation.y, pb.orientation.z, pb.orientation.w = q.x, q.y, q.z, q.w


def _pose_from_proto(pb) -> Pose:
    p, q = pb.position, pb.orientation
    return Pose(position=Vector3(x=p.x, y=p.y, z=p.z), orientation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w))


# foxglove.PackedElementField.NumericType
_FIELD_TYPES = {"uint8": 1, "int8": 2, "uint16": 3, "int16": 4, "uint32": 5, "int32": 6, "float32": 7, "float64": 8}
_FIELD_DTYPES = {v: k for k, v in _FIELD_TYPES.items()}


class PackedField(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str
    offset: int = Field(ge=0)
    type: str = Field(description="uint8 … float64")


class PointCloud(BulkMessage, _Proto):
    """Packed points (``foxglove.PointCloud``), e.g. x, y, z float32 and optional rgba uint8."""

    schema_name = "foxglove.PointCloud"
    proto_type = "foxglove.PointCloud"
    pose: Pose = Field(default_factory=Pose)
    point_stride: int = Field(ge=1)
    fields: list[PackedField]
    data: bytes

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> "PointCloud":
        n = self.bulk_length(info)
        if n % self.point_stride:
            raise ValueError(f"{n} bytes are not a whole number of {self.point_stride}-byte points")
        for f in self.fields:
            if f.type not in _FIELD_TYPES:
                raise ValueError(f"field {f.name!r}: type {f.type!r} is not one of {sorted(_FIELD_TYPES)}")
        return self

    @property
    def num_points(self) -> int:
        return self.bulk_length() // self.point_stride

    @classmethod
    def from_xyz(cls, xyz: np.ndarray, rgb: np.ndarray | None = None, header: Header | None = None) -> "PointCloud":
        xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
        fields = [PackedField(name=n, offset=4 * i, type="float32") for i, n in enumerate("xyz")]
        if rgb is None:
            data = np.ascontiguousarray(xyz).tobytes()
            stride = 12
        else:
            rec = np.zeros(len(xyz), dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
            rec["xyz"] = xyz
            rec["rgba"][:, :3] = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
            rec["rgba"][:, 3] = 255
            fields += [PackedField(name=c, offset=12 + i, type="uint8") for i, c in enumerate("rgba")]
            data, stride = rec.tobytes(), 16
        return cls(header=header or Header(), point_stride=stride, fields=fields, data=data)

    def xyz(self) -> np.ndarray:
        offsets = {f.name: f for f in self.fields}
        rec = np.frombuffer(self.data, dtype=np.uint8).reshape(-1, self.point_stride)
        cols = []
        for axis in "xyz":
            f = offsets[axis]
            dt = np.dtype(f.type)
            cols.append(rec[:, f.offset: f.offset + dt.itemsize].copy().view(dt).reshape(-1).astype(np.float64))
        return np.stack(cols, axis=1)

    def rgb(self) -> np.ndarray | None:
        names = {f.name: f for f in self.fields}
        if not all(c in names for c in "rgb"):
            return None
        rec = np.frombuffer(self.data, dtype=np.uint8).reshape(-1, self.point_stride)
        return np.stack([rec[:, names[c].offset] for c in "rgb"], axis=1)

    def to_proto(self, pb) -> None:
        set_timestamp(pb.timestamp, self.header.stamp_ns)
        pb.frame_id = self.header.frame_id
        _pose_to_proto(self.pose, pb.pose)
        pb.point_stride = self.point_stride
        for f in self.fields:
            pb.fields.add(name=f.name, offset=f.offset, type=_FIELD_TYPES[f.type])
        # ``data`` is appended by ProtoCodec (bulk_field)

    @classmethod
    def from_proto(cls, pb, header: Header, bulk=None) -> "PointCloud":
        fields = [PackedField(name=f.name, offset=f.offset, type=_FIELD_DTYPES.get(f.type, "unknown"))
                  for f in pb.fields]
        return cls.with_bulk(dict(header=header, pose=_pose_from_proto(pb.pose), point_stride=pb.point_stride,
                                  fields=fields), pb.data if bulk is None else bulk)


class FrameTransform(BaseModel):
    model_config = ConfigDict(extra="forbid")
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3 = Field(default_factory=Vector3)
    rotation: Quaternion = Field(default_factory=Quaternion)


class FrameTransforms(_Proto):
    """A batch of parent→child transforms at ``header.stamp_ns`` (``foxglove.FrameTransforms``)."""

    schema_name = "foxglove.FrameTransforms"
    proto_type = "foxglove.FrameTransforms"
    transforms: list[FrameTransform]

    def to_proto(self, pb) -> None:
        for t in self.transforms:
            ft = pb.transforms.add(parent_frame_id=t.parent_frame_id, child_frame_id=t.child_frame_id)
            set_timestamp(ft.timestamp, self.header.stamp_ns)
            tr, q = t.translation, t.rotation
            ft.translation.x, ft.translation.y, ft.translation.z = tr.x, tr.y, tr.z
            ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = q.x, q.y, q.z, q.w

    @classmethod
    def from_proto(cls, pb, header: Header) -> "FrameTransforms":
        out = []
        for ft in pb.transforms:
            tr, q = ft.translation, ft.rotation
            out.append(FrameTransform(parent_frame_id=ft.parent_frame_id, child_frame_id=ft.child_frame_id,
                                      translation=Vector3(x=tr.x, y=tr.y, z=tr.z),
                                      rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)))
        return cls(header=header, transforms=out)


class JointState(Message):
    """Joint positions (m or rad), velocities and efforts, in ``names`` order."""

    schema_name = "qam.JointState"
    names: list[str]
    position: list[float]
    velocity: list[float] = Field(default_factory=list)
    effort: list[float] = Field(default_factory=list)


class CameraCalibration(_Proto):
    """Pinhole intrinsics of one camera (``foxglove.CameraCalibration``), published with every frame.

    ``K`` is the 3x3 camera matrix row-major; frames are undistorted (``D`` empty, ``R`` identity).
    """

    schema_name = "foxglove.CameraCalibration"
    proto_type = "foxglove.CameraCalibration"
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    K: list[float] = Field(min_length=9, max_length=9)
    distortion_model: str = "plumb_bob"
    D: list[float] = Field(default_factory=list)

    @classmethod
    def pinhole(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                header: Header | None = None) -> "CameraCalibration":
        return cls(header=header or Header(), width=width, height=height, K=[fx, 0, cx, 0, fy, cy, 0, 0, 1])

    def matrix(self) -> np.ndarray:
        return np.array(self.K, float).reshape(3, 3)

    def to_proto(self, pb) -> None:
        set_timestamp(pb.timestamp, self.header.stamp_ns)
        pb.frame_id = self.header.frame_id
        pb.width, pb.height, pb.distortion_model = self.width, self.height, self.distortion_model
        pb.D.extend(self.D)
        pb.K.extend(self.K)
        pb.R.extend([1, 0, 0, 0, 1, 0, 0, 0, 1])
        fx, cx, fy, cy = self.K[0], self.K[2], self.K[4], self.K[5]
        pb.P.extend([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0])

    @classmethod
    def from_proto(cls, pb, header: Header) -> "CameraCalibration":
        return cls(header=header, width=pb.width, height=pb.height, K=list(pb.K),
                   distortion_model=pb.distortion_model, D=list(pb.D))
