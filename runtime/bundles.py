"""Joining a capture's messages into one handler call (the runtime side of ``schemas.capture``).

A producer publishes the parts (images, calibrations, ranges) and then a manifest naming each part
by topic and seq. The joiner keeps recent parts until a manifest claims them, and calls the node's
handler once per manifest whose parts have all arrived, whichever came last (topics are not
ordered with respect to each other). It runs inside the executor, on the messages in the order they
were consumed, so ``qam replay --verify`` re-joins exactly as the live run did. Written here:
message_filters joins by stamp; a capture's parts are known by identity. A node that needs only some
sensors' data (``Node.bundle_sensors``) is wired to their parts alone and gets the others' frames
with their poses but without data.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Callable

MAX_PENDING = 16  # manifests waiting for parts; beyond this the oldest is given up
MAX_PARTS_PER_TOPIC = 32


class BundleJoiner:
    def __init__(self, model, handler: Callable, sensors: frozenset[str] | None = None):
        self.model, self.handler, self.sensors = model, handler, sensors  # sensors: whose parts it waits for
        self.parts: dict[str, OrderedDict] = {}  # topic -> (incarnation, seq) -> message
        self.pending: list = []  # manifests still missing parts, oldest first
        self.given_up = 0

    def needs(self, manifest) -> list[tuple[str, int]]:
        return [(ref.topic, ref.seq) for s in manifest.sensors if self.sensors is None or s.sensor in self.sensors
                for ref in s.parts.values()]

    def add_part(self, topic: str, msg) -> None:
        box = self.parts.setdefault(topic, OrderedDict())
        box[(msg.header.incarnation, msg.header.seq)] = msg
        while len(box) > MAX_PARTS_PER_TOPIC:
            box.popitem(last=False)
        for manifest in list(self.pending):
            if self._complete(manifest):
                self.pending.remove(manifest)
                self._deliver(manifest)

    def add_manifest(self, manifest) -> None:
        if self._complete(manifest):
            self._deliver(manifest)
            return
        self.pending.append(manifest)
        if len(self.pending) > MAX_PENDING:
            self.pending.pop(0)
            self.given_up += 1

    def _complete(self, manifest) -> bool:
        inc = manifest.header.incarnation
        return all((inc, seq) in self.parts.get(topic, {}) for topic, seq in self.needs(manifest))

    def _deliver(self, manifest) -> None:
        inc = manifest.header.incarnation
        parts = {}
        for topic, seq in self.needs(manifest):
            box = self.parts[topic]
            parts[topic] = box.pop((inc, seq))
            for key in [k for k in box if k[0] == inc and k[1] < seq]:  # older parts nobody will claim
                del box[key]
        self.handler(self.model.assemble(manifest, parts))


def recorded_captures(recording, sensors: frozenset[str] | None = None, publisher: str = "sim"):
    """The capture bundles of a recording (``runtime.recording.Recording``), joined as a node would
    get them: for reports and evaluators that read a run afterwards."""
    from schemas.capture import Capture
    from schemas.message import message_type

    ready: list = []
    joiner = BundleJoiner(Capture, ready.append, sensors)
    manifest_topic = f"{publisher}/captures"
    wanted = {manifest_topic} | {t for t in recording.topics if t.startswith(publisher + "/")
                                 and not t.startswith(publisher + "/_truth")
                                 and recording.schema_of(t) in ("foxglove.RawImage", "foxglove.CameraCalibration",
                                                                "qam.LaserRanges")}
    for m in recording.messages(topics=sorted(wanted)):
        msg = message_type(m.schema_name).codec().decode(m.data)
        if m.topic == manifest_topic:
            joiner.add_manifest(msg)
        else:
            joiner.add_part(m.topic, msg)
        while ready:
            yield ready.pop(0)
