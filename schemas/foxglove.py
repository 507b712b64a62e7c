"""Foxglove well-known protobuf schemas, extended with the qam header.

Foxglove recognises images, point clouds and transforms by schema name (``foxglove.RawImage`` …)
and reads their fields by name, so we ship each schema unchanged plus one extra field,
``qam_header`` (number 100, type ``qam.Header``): the payload stays self-describing (seq, source,
incarnation) and every Foxglove or protobuf reader still decodes it, skipping what it does not know.
The descriptors live in a private pool so the stock ``foxglove_schemas_protobuf`` classes are
untouched.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf import timestamp_pb2  # noqa: F401  (registers timestamp.proto)

from schemas.bulk import BulkMessage, join_parts
from schemas.header import Header

if TYPE_CHECKING:
    from schemas.message import Message

HEADER_FIELD = "qam_header"
HEADER_FIELD_NUMBER = 100
_HEADER_FILE = "qam/Header.proto"

_pool = descriptor_pool.DescriptorPool()
_files: dict[str, descriptor_pb2.FileDescriptorProto] = {}
_extended: set[str] = set()


def _header_file() -> descriptor_pb2.FileDescriptorProto:
    f = descriptor_pb2.FileDescriptorProto(name=_HEADER_FILE, package="qam", syntax="proto3")
    m = f.message_type.add(name="Header")
    T = descriptor_pb2.FieldDescriptorProto
    for number, (name, kind) in enumerate(
        [("stamp_ns", T.TYPE_UINT64), ("seq", T.TYPE_UINT64), ("frame_id", T.TYPE_STRING),
         ("source", T.TYPE_STRING), ("incarnation", T.TYPE_UINT32), ("reply_to", T.TYPE_STRING)], start=1):
        m.field.add(name=name, number=number, type=kind, label=T.LABEL_OPTIONAL)
    return f


def _add_file(proto: descriptor_pb2.FileDescriptorProto) -> None:
    if proto.name not in _files:
        _pool.Add(proto)
        _files[proto.name] = proto


def _load_stock(file_name: str) -> None:
    """Add a stock file (and its dependencies) from the foxglove/google generated modules."""
    if file_name in _files:
        return
    if file_name.startswith("google/protobuf/"):
        mod = importlib.import_module("google.protobuf." + file_name.rsplit("/", 1)[1][:-6] + "_pb2")
    else:
        mod = importlib.import_module("foxglove_schemas_protobuf." + file_name.rsplit("/", 1)[1][:-6] + "_pb2")
    proto = descriptor_pb2.FileDescriptorProto()
    mod.DESCRIPTOR.CopyToProto(proto)
    for dep in proto.dependency:
        _load_stock(dep)
    _add_file(proto)


def _load_extended(type_name: str) -> None:
    """Add ``foxglove/<Name>.proto`` with the qam header field on its top-level message."""
    short = type_name.split(".", 1)[1]
    if type_name in _extended:
        return
    mod = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    proto = descriptor_pb2.FileDescriptorProto()
    mod.DESCRIPTOR.CopyToProto(proto)
    for dep in proto.dependency:
        _load_stock(dep)
    _add_file(_header_file())
    proto.dependency.append(_HEADER_FILE)
    T = descriptor_pb2.FieldDescriptorProto
    for m in proto.message_type:
        if m.name == short:
            m.field.add(name=HEADER_FIELD, number=HEADER_FIELD_NUMBER, type=T.TYPE_MESSAGE,
                        type_name=".qam.Header", label=T.LABEL_OPTIONAL)
    _add_file(proto)
    _extended.add(type_name)


def _file_set(root: str) -> bytes:
    """Serialized FileDescriptorSet of ``root`` and its dependencies, dependencies first."""
    out = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def visit(name: str) -> None:
        if name in seen:
            return
        seen.add(name)
        for dep in _files[name].dependency:
            visit(dep)
        out.file.append(_files[name])

    visit(root)
    return out.SerializeToString()


class ProtoCodec:
    """Codec for a pydantic model mirrored onto a Foxglove protobuf message.

    The model class provides ``to_proto(self, pb)`` and ``from_proto(cls, pb, header)``. A
    :class:`~schemas.bulk.BulkMessage` has a large ``bytes`` field (``bulk_field``): ``to_proto``
    leaves it out and the codec appends it as a length-delimited field after the rest. Protobuf
    readers accept fields in any order, and this skips two copies through upb (assigning and
    serialising 1 MB costs ~1 ms, see ``bench/codecs.py``). It also splits the encoding in two
    parts, the *head* (all but the bulk's bytes) and the bulk, which the bus carries separately
    (``encode_parts`` / ``decode_parts``; ``encode`` is their concatenation).
    """

    message_encoding = "protobuf"
    schema_encoding = "protobuf"

    def __init__(self, cls: type["Message"], type_name: str):
        _load_extended(type_name)
        self.cls = cls
        self.type_name = type_name
        self.pb_class = message_factory.GetMessageClass(_pool.FindMessageTypeByName(type_name))
        self._file = f"foxglove/{type_name.split('.', 1)[1]}.proto"
        self._schema = _file_set(self._file)
        self.bulk_field: str | None = cls.bulk_field if issubclass(cls, BulkMessage) else None
        if self.bulk_field:
            self._bulk_number = self.pb_class.DESCRIPTOR.fields_by_name[self.bulk_field].number
            self._bulk_tag = _varint((self._bulk_number << 3) | 2)

    def schema_name(self) -> str:
        return self.type_name

    def schema_data(self) -> bytes:
        return self._schema

    def _encode_head(self, msg: "Message") -> bytes:
        pb = self.pb_class()
        h = msg.header
        qh = getattr(pb, HEADER_FIELD)
        qh.stamp_ns, qh.seq, qh.frame_id, qh.source, qh.incarnation, qh.reply_to = (
            h.stamp_ns, h.seq, h.frame_id, h.source, h.incarnation, h.reply_to)
        msg.to_proto(pb)
        return pb.SerializeToString(deterministic=True)

    def encode(self, msg: "Message") -> bytes:
        return join_parts(*self.encode_parts(msg))

    def encode_parts(self, msg: "Message") -> tuple[bytes, Any]:
        """(head, body) with ``head + body == encode(msg)``; the body of a bulk message is its
        bulk, possibly still the transport buffer it arrived in (not copied)."""
        head = self._encode_head(msg)
        if not self.bulk_field:
            return b"", head
        bulk = msg.bulk_payload()
        if not len(bulk):
            return b"", head
        return b"".join((head, self._bulk_tag, _varint(len(bulk)))), bulk

    def _parse_head(self, head: bytes, body: Any):
        suffix = self._bulk_tag + _varint(len(body)) if self.bulk_field else b""
        if not suffix or not head.endswith(suffix):
            raise ValueError("message head does not end in its bulk field's tag and length")
        return self._parse(head[:-len(suffix)])

    def decode_parts(self, head: bytes, body: Any) -> "Message":
        """Inverse of :meth:`encode_parts`; a body that is a transport buffer stays unread."""
        if not head:
            return self.decode(body)
        pb = self._parse_head(head, body)
        return self.cls.from_proto(pb, self._header(pb), bulk=body)

    def decode_header_parts(self, head: bytes, body: Any) -> Header:
        return self._header(self._parse_head(head, body)) if head else self.decode_header(body)

    def _parse(self, data: bytes):
        pb = self.pb_class()
        pb.ParseFromString(data)
        return pb

    @staticmethod
    def _header(pb) -> Header:
        # protobuf has typed these already (unsigned ints, UTF-8 strings): what Header checks holds
        qh = getattr(pb, HEADER_FIELD)
        return Header.trusted(qh.stamp_ns, qh.seq, qh.frame_id, qh.source, qh.incarnation, qh.reply_to)

    def _split(self, data: bytes) -> tuple[bytes, bytes | None]:
        """(the message without its bulk field, the bulk bytes): one copy of the bulk, none through upb."""
        if not self.bulk_field:
            return data, None
        span = _find_field(data, self._bulk_number)
        if span is None:
            return data, None
        tag_start, start, end = span
        head = data[:tag_start] if end == len(data) else data[:tag_start] + data[end:]
        return head, data[start:end]

    def decode(self, data: bytes) -> "Message":
        head, bulk = self._split(data)
        pb = self._parse(head)
        if bulk is None:
            return self.cls.from_proto(pb, self._header(pb))
        return self.cls.from_proto(pb, self._header(pb), bulk=bulk)

    def decode_header(self, data: bytes) -> Header:
        return self._header(self._parse(self._split(data)[0]))


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(data):
            raise ValueError("truncated protobuf varint")
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, pos
        shift += 7


def _find_field(data: bytes, number: int) -> tuple[int, int, int] | None:
    """Where top-level length-delimited field ``number`` is: (tag start, value start, value end).

    Walks the wire format field by field (a handful for the messages concerned), so a many-MB
    ``data`` field is located without being parsed. The last occurrence wins, as in protobuf.
    """
    pos, found = 0, None
    n = len(data)
    while pos < n:
        tag_start = pos
        tag, pos = _read_varint(data, pos)
        wire = tag & 7
        if wire == 0:
            _, pos = _read_varint(data, pos)
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        elif wire == 2:
            length, pos = _read_varint(data, pos)
            if (tag >> 3) == number:
                found = (tag_start, pos, pos + length)
            pos += length
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        if pos > n:
            raise ValueError("truncated protobuf message")
    return found


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def set_timestamp(ts, stamp_ns: int) -> None:
    ts.seconds, ts.nanos = divmod(int(stamp_ns), 1_000_000_000)
