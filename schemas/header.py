"""The header every message carries: who sent it, when (sim time), which one it is."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Header(BaseModel):
    """Common header.

    ``stamp_ns`` is sim-clock time in nanoseconds, never wall time. ``seq`` counts the messages a
    node published on one topic within one ``incarnation`` (a restarted node is a new incarnation,
    starting again at 0), so ``(topic, source, incarnation, seq)`` names a message uniquely.
    """

    model_config = ConfigDict(extra="forbid")

    stamp_ns: int = Field(0, ge=0, description="sim time of the data, ns")
    seq: int = Field(0, ge=0, description="per (topic, source, incarnation) counter")
    frame_id: str = Field("", description="coordinate frame of the data")
    source: str = Field("", description="name of the publishing node")
    incarnation: int = Field(0, ge=0, description="restart count of the publishing node")
    reply_to: str = Field("", description="for service replies: 'source:incarnation:seq' of the request")

    @classmethod
    def trusted(cls, stamp_ns: int, seq: int, frame_id: str, source: str, incarnation: int, reply_to: str) -> "Header":
        """A header from values the runtime itself produced, unvalidated: this is on every
        message's path, and ``model_construct`` costs several times more."""
        h = object.__new__(cls)
        _set = object.__setattr__
        _set(h, "__dict__", {"stamp_ns": stamp_ns, "seq": seq, "frame_id": frame_id, "source": source,
                             "incarnation": incarnation, "reply_to": reply_to})
        _set(h, "__pydantic_fields_set__", set(_ALL_FIELDS))
        _set(h, "__pydantic_extra__", None)
        _set(h, "__pydantic_private__", None)
        return h

    def key(self) -> tuple[str, int, int]:
        return (self.source, self.incarnation, self.seq)


_ALL_FIELDS = frozenset(Header.model_fields)
