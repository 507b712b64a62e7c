"""The message base class and the message-type registry.

Every message is a pydantic model with a :class:`Header`. Each class names its wire codec; the
bytes a codec produces are exactly what travels on zenoh and what the recorder stores in MCAP, so
recording never re-encodes. Plain messages use JSON + JSON Schema; large sensor data uses the
Foxglove protobuf schemas (see ``schemas.foxglove``), chosen by measurement (``bench/codecs.py``).
"""
from __future__ import annotations

import json
from typing import Any, ClassVar, Protocol

from pydantic import BaseModel, ConfigDict, Field

from schemas.header import Header

MESSAGE_TYPES: dict[str, type["Message"]] = {}


class Codec(Protocol):
    """How one message class becomes bytes and back (and what MCAP says about it)."""

    message_encoding: str  # MCAP channel message_encoding
    schema_encoding: str  # MCAP schema encoding

    def schema_name(self) -> str: ...
    def schema_data(self) -> bytes: ...
    def encode(self, msg: "Message") -> bytes: ...
    def decode(self, data: bytes) -> "Message": ...
    def decode_header(self, data: bytes) -> Header: ...
    def encode_parts(self, msg: "Message") -> tuple[bytes, Any]: ...  # (head, body), see runtime.bus
    def decode_parts(self, head: bytes, body: Any) -> "Message": ...
    def decode_header_parts(self, head: bytes, body: Any) -> Header: ...


class _HeaderOnly(BaseModel):
    model_config = ConfigDict(extra="ignore")
    header: Header


class JsonCodec:
    """Compact JSON (pydantic's serializer, deterministic) described by the model's JSON Schema."""

    message_encoding = "json"
    schema_encoding = "jsonschema"

    def __init__(self, cls: type["Message"]):
        self.cls = cls
        self._schema: bytes | None = None

    def schema_name(self) -> str:
        return self.cls.schema_name

    def schema_data(self) -> bytes:
        if self._schema is None:
            schema = self.cls.model_json_schema()
            schema.setdefault("title", self.cls.schema_name)
            self._schema = json.dumps(schema, sort_keys=True).encode()
        return self._schema

    def encode(self, msg: "Message") -> bytes:
        return msg.__pydantic_serializer__.to_json(msg)

    def decode(self, data: bytes) -> "Message":
        return self.cls.model_validate_json(data)

    def encode_parts(self, msg: "Message") -> tuple[bytes, bytes]:
        return b"", self.encode(msg)

    def decode_parts(self, head: bytes, body: bytes) -> "Message":
        if head:
            raise ValueError("a JSON message has no head")
        return self.decode(body)

    def decode_header_parts(self, head: bytes, body: bytes) -> Header:
        if head:
            raise ValueError("a JSON message has no head")
        return self.decode_header(body)

    def decode_header(self, data: bytes) -> Header:
        return _HeaderOnly.model_validate_json(data).header


class Message(BaseModel):
    """Base of everything that flows. Subclasses set ``schema_name`` (e.g. ``qam.Scalar``)."""

    model_config = ConfigDict(extra="forbid", ser_json_bytes="base64", val_json_bytes="base64")

    schema_name: ClassVar[str] = ""
    header: Header = Field(default_factory=Header)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs):
        super().__pydantic_init_subclass__(**kwargs)
        if cls.schema_name:
            MESSAGE_TYPES[cls.schema_name] = cls

    @classmethod
    def codec(cls) -> Codec:
        existing = cls.__dict__.get("_codec_instance")
        if existing is None:
            existing = cls.make_codec()
            setattr(cls, "_codec_instance", existing)
        return existing

    @classmethod
    def make_codec(cls) -> Codec:
        return JsonCodec(cls)


def message_type(schema_name: str) -> type[Message]:
    """The class registered under an MCAP/zenoh schema name, importing the standard sets first."""
    import schemas.std  # noqa: F401  (registers)
    import schemas.sensors  # noqa: F401
    import schemas.robot  # noqa: F401
    import schemas.map  # noqa: F401
    import schemas.planning  # noqa: F401
    import schemas.inspection  # noqa: F401
    import schemas.registration  # noqa: F401

    try:
        return MESSAGE_TYPES[schema_name]
    except KeyError:
        raise KeyError(f"unknown message schema {schema_name!r}") from None
