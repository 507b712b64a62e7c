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

    def key(self) -> tuple[str, int, int]:
        return (self.source, self.incarnation, self.seq)
