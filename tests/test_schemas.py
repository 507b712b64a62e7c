"""Messages: typed arrays, codecs (JSON + JSON Schema, Foxglove protobuf), header round trips."""
import json

import numpy as np
import pytest
from pydantic import ValidationError

from schemas import MESSAGE_TYPES, message_type
from schemas.arrays import NDArray
from schemas.header import Header
from schemas.sensors import FrameTransform, FrameTransforms, JointState, PointCloud, RawImage, Vector3
from schemas.std import Scalar, Trace


def test_ndarray_roundtrip_and_validation():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    field = NDArray.from_numpy(a)
    back = NDArray.model_validate_json(field.model_dump_json())
    assert back.dtype == "float32" and back.shape == [3, 4]
    np.testing.assert_array_equal(back.to_numpy(), a)
    with pytest.raises(ValidationError, match="do not fit"):
        NDArray(dtype="float32", shape=[3, 4], data=b"\0" * 10)
    with pytest.raises(ValidationError, match="dtype"):
        NDArray(dtype="object", shape=[1], data=b"\0")


def test_json_codec_is_deterministic_and_carries_header():
    msg = Scalar(header=Header(stamp_ns=5, seq=2, source="n", incarnation=1), value=0.1)
    codec = Scalar.codec()
    assert codec.encode(msg) == codec.encode(Scalar.model_validate_json(codec.encode(msg)))
    assert codec.decode_header(codec.encode(msg)) == msg.header
    schema = json.loads(codec.schema_data())
    assert schema["properties"]["value"]["type"] == "number"
    assert codec.schema_encoding == "jsonschema" and codec.message_encoding == "json"


def test_json_decode_rejects_bad_payloads():
    with pytest.raises(ValidationError):
        Scalar.codec().decode(b'{"value": "not a number"}')
    with pytest.raises(ValidationError):
        Scalar.codec().decode(b"\xff\x00garbage")
    with pytest.raises(ValidationError):
        Scalar.codec().decode(b'{"value": 1.0, "unexpected": true}')


def test_raw_image_protobuf_roundtrip_readable_by_stock_foxglove():
    import foxglove_schemas_protobuf.RawImage_pb2 as stock

    img = np.random.default_rng(0).integers(0, 255, (72, 128, 3), dtype=np.uint8)
    msg = RawImage.from_numpy(img, "rgb8", Header(stamp_ns=1_500_000_000, frame_id="cam", seq=3, source="sim"))
    data = RawImage.codec().encode(msg)
    back = RawImage.codec().decode(data)
    np.testing.assert_array_equal(back.to_numpy(), img)
    assert back.header == msg.header
    pb = stock.RawImage()
    pb.ParseFromString(data)  # Foxglove's own schema skips the qam header field
    assert (pb.width, pb.height, pb.encoding, pb.frame_id) == (128, 72, "rgb8", "cam")
    assert (pb.timestamp.seconds, pb.timestamp.nanos) == (1, 500_000_000)


def test_depth_image_and_size_check():
    d = np.linspace(0.5, 4.5, 20, dtype=np.float32).reshape(4, 5)
    msg = RawImage.codec().decode(RawImage.codec().encode(RawImage.from_numpy(d, "32FC1")))
    np.testing.assert_array_equal(msg.to_numpy(), d)
    with pytest.raises(ValidationError, match="do not fit"):
        RawImage(width=5, height=4, encoding="32FC1", step=20, data=b"\0" * 10)


def test_point_cloud_and_transforms_roundtrip():
    xyz = np.random.default_rng(1).normal(size=(100, 3))
    rgb = np.random.default_rng(2).integers(0, 255, (100, 3))
    pc = PointCloud.codec().decode(PointCloud.codec().encode(PointCloud.from_xyz(xyz, rgb, Header(frame_id="world"))))
    np.testing.assert_allclose(pc.xyz(), xyz.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_array_equal(pc.rgb(), rgb)
    tf = FrameTransforms(transforms=[FrameTransform(parent_frame_id="world", child_frame_id="base",
                                                    translation=Vector3(x=1, y=2, z=3))])
    back = FrameTransforms.codec().decode(FrameTransforms.codec().encode(tf))
    assert back.transforms[0].translation.y == 2 and back.transforms[0].child_frame_id == "base"


def test_protobuf_schema_is_a_self_contained_descriptor_set():
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet.FromString(PointCloud.codec().schema_data())
    names = [f.name for f in fds.file]
    assert names[-1] == "foxglove/PointCloud.proto"
    assert {"qam/Header.proto", "google/protobuf/timestamp.proto", "foxglove/Pose.proto"} <= set(names)


def test_registry_resolves_every_standard_type():
    for name in ["qam.Scalar", "qam.Trace", "qam.Lifecycle", "qam.JointState", "foxglove.RawImage",
                 "foxglove.PointCloud", "foxglove.FrameTransforms"]:
        assert message_type(name).schema_name == name
    assert set(MESSAGE_TYPES) >= {"qam.Clock", "qam.Heartbeat", "qam.Log", "qam.Control"}
    with pytest.raises(KeyError):
        message_type("nope.Nothing")


def test_trace_and_joint_state_validate():
    Trace(node="a", events=[("in", "x", "b", 0, 1), ("out", "y", "", 0, 0)])
    with pytest.raises(ValidationError):
        Trace(node="a", events=[("sideways", "x", "b", 0, 1)])
    JointState(names=["a"], position=[0.0])


class _TransportBuffer:
    """Stands in for a zenoh payload: can be measured and copied out, counts the copies."""

    def __init__(self, data: bytes):
        self._data, self.reads = data, 0

    def __len__(self) -> int:
        return len(self._data)

    def to_bytes(self) -> bytes:
        self.reads += 1
        return bytes(self._data)


def test_two_part_encoding_concatenates_to_the_recorded_bytes():
    img = RawImage.from_numpy(np.arange(48, dtype=np.uint8).reshape(4, 4, 3), "rgb8", Header(seq=7, source="cam"))
    codec = RawImage.codec()
    head, body = codec.encode_parts(img)
    assert head and body == img.data and head + body == codec.encode(img)
    assert codec.decode_parts(head, body) == img
    assert codec.decode_header_parts(head, body) == img.header
    json_head, json_body = Scalar.codec().encode_parts(Scalar(value=2.0))
    assert json_head == b"" and Scalar.codec().decode_parts(json_head, json_body).value == 2.0
    with pytest.raises(ValueError, match="bulk field"):  # a head that does not announce this bulk
        codec.decode_parts(head, body + b"\0")


def test_bulk_stays_in_the_transport_until_read_and_is_forwarded_uncopied():
    img = RawImage.from_numpy(np.arange(48, dtype=np.uint8).reshape(4, 4, 3), "rgb8")
    codec = RawImage.codec()
    head, body = codec.encode_parts(img)
    buf = _TransportBuffer(body)
    msg = codec.decode_parts(head, buf)
    assert buf.reads == 0 and msg.width == 4 and msg.bulk_length() == 48
    assert codec.encode_parts(msg)[1] is buf  # forwarded unread: the same buffer goes out
    np.testing.assert_array_equal(msg.to_numpy(), img.to_numpy())
    assert buf.reads == 1 and msg.data is msg.data and buf.reads == 1  # copied out once
    assert codec.encode_parts(msg)[1] is buf  # read but not replaced: still no copy
    msg.data = bytes(48)
    assert codec.encode_parts(msg)[1] == bytes(48)  # replaced: the new bytes go out


def test_lazy_bulk_is_validated_by_length_and_materialised_by_whole_model_operations():
    import copy
    import pickle

    codec = RawImage.codec()
    img = RawImage.from_numpy(np.ones((2, 3), np.float32), "32FC1")
    head, body = codec.encode_parts(img)
    with pytest.raises(ValidationError, match="do not fit"):  # the length alone is checked
        codec.decode_parts(head[:-1] + bytes([len(body) - 4]), _TransportBuffer(body[:-4]))
    for use in (lambda m: m == img, lambda m: m.model_dump()["data"] == img.data,
                lambda m: pickle.loads(pickle.dumps(m)) == img, lambda m: copy.deepcopy(m) == img,
                lambda m: m.model_copy() == img, lambda m: "data=" in repr(m)):
        assert use(codec.decode_parts(head, _TransportBuffer(body)))
    cloud = PointCloud.from_xyz(np.zeros((5, 3)))
    head, body = PointCloud.codec().encode_parts(cloud)
    lazy_cloud = PointCloud.codec().decode_parts(head, _TransportBuffer(body))
    assert lazy_cloud.num_points == 5 and "data" not in lazy_cloud.__dict__
