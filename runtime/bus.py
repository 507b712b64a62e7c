"""How messages travel: zenoh sessions, key expressions and the envelope.

Topology: the launcher (``qam run``) opens a zenoh *router* on the mission's listen endpoint
(loopback only by default). Each node is a *peer* that connects to it and listens on an ephemeral
loopback port, so peers gossip their locators and link directly (no extra hop, shared memory
between processes). Multicast scouting is off: nothing is announced beyond the configured links.

Every sample carries a 24-byte-plus-name attachment (seq, sim stamp, incarnation, source) so the
recorder and replay can index a message without decoding its payload.
"""
from __future__ import annotations

import json
import socket
import struct
import time
from dataclasses import dataclass
from typing import Callable, Iterable

import zenoh

KEY_ROOT = "qam"
_ENVELOPE = struct.Struct("<QQI")


def key_for(namespace: str, topic: str) -> str:
    return f"{KEY_ROOT}/{namespace}/{topic}"


def topic_of(namespace: str, key: str) -> str:
    prefix = f"{KEY_ROOT}/{namespace}/"
    return key[len(prefix):] if key.startswith(prefix) else key


@dataclass(frozen=True, slots=True)
class Envelope:
    seq: int
    stamp_ns: int
    incarnation: int
    source: str

    def pack(self) -> bytes:
        return _ENVELOPE.pack(self.seq, self.stamp_ns, self.incarnation) + self.source.encode()

    @classmethod
    def unpack(cls, data: bytes) -> "Envelope":
        seq, stamp, inc = _ENVELOPE.unpack_from(data)
        return cls(seq, stamp, inc, data[_ENVELOPE.size:].decode())


@dataclass(slots=True)
class RawMessage:
    """A message as it came off the bus (or out of a recording): topic, envelope, payload bytes."""

    topic: str
    envelope: Envelope | None
    payload: bytes


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def resolve_endpoints(endpoints: Iterable[str]) -> list[str]:
    """Replace port 0 by a free port (zenoh would pick one, but we must tell the nodes which)."""
    out = []
    for ep in endpoints:
        proto, addr = ep.split("/", 1)
        host, port = addr.rsplit(":", 1)
        if port == "0":
            port = str(free_port(host.strip("[]") if host != "localhost" else "127.0.0.1"))
        out.append(f"{proto}/{host}:{port}")
    return out


def make_config(*, mode: str, listen: list[str], connect: list[str], shared_memory: bool = True) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "true")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("transport/shared_memory/enabled", json.dumps(shared_memory))
    return c


def router_config(listen: list[str], connect: list[str] = (), shared_memory: bool = True) -> zenoh.Config:
    return make_config(mode="router", listen=list(listen), connect=list(connect), shared_memory=shared_memory)


def peer_config(connect: list[str], shared_memory: bool = True) -> zenoh.Config:
    """A node's session: joins ``connect``, listens only on an ephemeral loopback port."""
    return make_config(mode="peer", listen=["tcp/127.0.0.1:0"], connect=list(connect), shared_memory=shared_memory)


class Bus:
    """A zenoh session bound to one run namespace."""

    def __init__(self, session: zenoh.Session, namespace: str):
        self.session = session
        self.namespace = namespace
        self._subscribers: list = []

    @classmethod
    def open(cls, config: zenoh.Config, namespace: str) -> "Bus":
        return cls(zenoh.open(config), namespace)

    def publisher(self, topic: str, *, block: bool = True) -> "Publisher":
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key_for(self.namespace, topic), congestion_control=cc,
                                             reliability=zenoh.Reliability.RELIABLE)
        return Publisher(topic, pub)

    def subscribe(self, topic_expr: str, callback: Callable[[RawMessage], None]) -> None:
        """``topic_expr`` may use zenoh wildcards (``**``). Callbacks run on zenoh threads."""
        ns = self.namespace
        fixed = None if ("*" in topic_expr or "$" in topic_expr) else topic_expr  # no wildcard: topic known

        def on_sample(sample: zenoh.Sample) -> None:
            att = sample.attachment
            env = Envelope.unpack(att.to_bytes()) if att is not None else None
            topic = fixed if fixed is not None else topic_of(ns, str(sample.key_expr))
            callback(RawMessage(topic, env, sample.payload.to_bytes()))

        self._subscribers.append(self.session.declare_subscriber(key_for(ns, topic_expr), on_sample))

    def close(self) -> None:
        for s in self._subscribers:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subscribers.clear()
        self.session.close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Publisher:
    __slots__ = ("topic", "_pub")

    def __init__(self, topic: str, pub: zenoh.Publisher):
        self.topic = topic
        self._pub = pub

    def put(self, payload: bytes, envelope: Envelope) -> None:
        self._pub.put(payload, attachment=envelope.pack())

    def wait_matched(self, timeout_s: float) -> bool:
        """Block until some subscriber matches this publisher (zenoh matching status)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._pub.matching_status.matching:
                return True
            time.sleep(0.005)
        return False

    def undeclare(self) -> None:
        self._pub.undeclare()
