"""Messages with a bulk field (an image's pixels, a cloud's points) that stays in the transport until read.

zenoh-python hands a received payload over as a buffer that can only be copied, never viewed, and
copying a megabyte costs more here than the whole round trip of a small message. So a message
decoded off the bus keeps its bulk in that buffer: the first read of the field copies it out
(later reads get the same bytes), and publishing a message whose bulk was not replaced sends the
buffer on untouched (a relay, a throttle, a node that only looks at the header copies nothing).
Validation does not need the bytes, only their length, which the wire format gives.

Hand-written because no library does this for pydantic models; the laziness is confined to this
class: everything that reads a model's fields wholesale (dump, compare, copy, pickle, repr)
materialises the bulk first.
"""
from __future__ import annotations

from typing import Any, ClassVar

from pydantic import PrivateAttr, ValidationInfo

from schemas.message import Message

BULK_LENGTH = "bulk_length"  # validation context key: the length of a bulk not yet read


def join_parts(head: bytes, body: Any) -> bytes:
    """A two-part encoding as one ``bytes``: ``head + body``, a transport buffer copied out."""
    if not isinstance(body, bytes):
        body = body.to_bytes()
    return head + body if head else body


class Bulk:
    """A transport buffer (anything with ``to_bytes()`` and ``len()``) and, once read, its bytes."""

    __slots__ = ("buffer", "data")

    def __init__(self, buffer: Any):
        self.buffer = buffer
        self.data: bytes | None = None

    def __len__(self) -> int:
        return len(self.buffer)

    def read(self) -> bytes:
        if self.data is None:
            self.data = self.buffer.to_bytes()
        return self.data


class BulkMessage(Message):
    """Base of messages whose ``bulk_field`` (a ``bytes`` field) may stay in the transport."""

    bulk_field: ClassVar[str] = "data"
    _bulk: Bulk | None = PrivateAttr(None)

    @classmethod
    def with_bulk(cls, fields: dict[str, Any], bulk: Any) -> "BulkMessage":
        """Validate ``fields`` plus the bulk: bytes as usual, or a transport buffer left unread."""
        if isinstance(bulk, (bytes, bytearray, memoryview)):
            return cls.model_validate({**fields, cls.bulk_field: bulk})
        lazy = Bulk(bulk)
        msg = cls.model_validate({**fields, cls.bulk_field: b""}, context={BULK_LENGTH: len(lazy)})
        del msg.__dict__[cls.bulk_field]  # now read through __getattr__, on demand
        msg.__pydantic_private__["_bulk"] = lazy
        return msg

    def _lazy(self) -> Bulk | None:
        # straight from the slot: pydantic's private-attribute lookup costs microseconds a read
        private = self.__pydantic_private__
        return private.get("_bulk") if private else None

    def bulk_length(self, info: ValidationInfo | None = None) -> int:
        """Length of the bulk without reading it (validators pass their ``info``)."""
        if info is not None and info.context and BULK_LENGTH in info.context:
            return info.context[BULK_LENGTH]
        value = self.__dict__.get(self.bulk_field)
        if value is None:
            lazy = self._lazy()
            return len(lazy) if lazy is not None else 0
        return len(value)

    def bulk_payload(self) -> Any:
        """What to send as the bulk: the transport buffer when the field still holds what came in."""
        lazy = self._lazy()
        value = self.__dict__.get(self.bulk_field)
        if lazy is not None and (value is None or value is lazy.data):
            return lazy.buffer
        return value

    def __getattr__(self, name: str) -> Any:
        if name == type(self).bulk_field:
            lazy = self._lazy()
            if lazy is not None:
                data = lazy.read()
                self.__dict__[name] = data
                return data
        return super().__getattr__(name)

    def _materialize(self) -> None:
        if self.bulk_field not in self.__dict__ and self._lazy() is not None:
            getattr(self, self.bulk_field)

    def model_dump(self, *args, **kwargs):
        self._materialize()
        return super().model_dump(*args, **kwargs)

    def model_dump_json(self, *args, **kwargs):
        self._materialize()
        return super().model_dump_json(*args, **kwargs)

    def model_copy(self, *args, **kwargs):
        self._materialize()
        return super().model_copy(*args, **kwargs)

    def __eq__(self, other: Any) -> bool:
        # pydantic's own __eq__ also compares private attributes: where the bytes came from is not the value
        if not isinstance(other, BulkMessage):
            return NotImplemented
        self._materialize()
        other._materialize()
        return (type(self) is type(other) and self.__dict__ == other.__dict__
                and self.__pydantic_extra__ == other.__pydantic_extra__)

    def __repr_args__(self):
        self._materialize()
        return super().__repr_args__()

    def __getstate__(self):
        self._materialize()
        state = super().__getstate__()
        private = state.get("__pydantic_private__")
        if private:  # the transport buffer does not pickle; the bytes were just read
            state["__pydantic_private__"] = {**private, "_bulk": None}
        return state

    def __copy__(self):
        self._materialize()
        return super().__copy__()

    def __deepcopy__(self, memo=None):
        self._materialize()
        return super().__deepcopy__(memo)
