"""How messages travel: zenoh sessions, key expressions, and a message's two parts.

Topology: the launcher (``qam run``) opens a zenoh *router* on the mission's listen endpoint
(loopback only by default). Each node is a *peer* that connects to it and listens on an ephemeral
loopback port, so peers gossip their locators and link directly (no extra hop, shared memory
between processes). Multicast scouting is off: nothing is announced beyond the configured links.

A message's encoding is ``head + body``: the sample's attachment carries the head, its payload
the body. Plain messages have no head (and no attachment: reading and writing one costs ~20 µs
a hop from Python, as much as validating the message; the header inside says who sent what).
A message with a bulk field (an image's pixels) puts everything but the bulk's bytes in the head,
so the bulk travels on its own: written once into shared memory by its producer, never copied by
a node that forwards it, copied out only by code that reads it (see ``schemas.bulk``).
zenoh-python gives no buffer access to a received payload, so every read is a copy; what this
layout saves is the copies nobody needs.
"""
from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from typing import Callable, Iterable

import zenoh

from schemas.bulk import join_parts

KEY_ROOT = "qam"
FAULT_ENV = "QAM_FAULT_DROP"  # fault injection for tests: "node:topic:k,..." drops node's k-th sample of topic
SHM_MIN_BYTES = 64 * 1024  # fresh bulk from this size is written straight into shared memory


def key_for(namespace: str, topic: str) -> str:
    return f"{KEY_ROOT}/{namespace}/{topic}"


def topic_of(namespace: str, key: str) -> str:
    prefix = f"{KEY_ROOT}/{namespace}/"
    return key[len(prefix):] if key.startswith(prefix) else key


@dataclass(slots=True)
class RawMessage:
    """A message as it came off the bus (or out of a recording).

    Its encoding is ``head + body``; ``body`` is bytes, or (a bulk message fresh off the bus) the
    transport's buffer, copied out only when somebody reads it.
    """

    topic: str
    body: "bytes | zenoh.ZBytes"
    head: bytes = b""

    @property
    def payload(self) -> bytes:
        """The whole encoding, as bytes (what a recording stores)."""
        return join_parts(self.head, self.body)

    @property
    def size(self) -> int:
        return len(self.head) + len(self.body)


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


WAIT_BEFORE_CLOSE_US = 60_000_000


_LOGGING = []


def _zenoh_errors_to_stderr() -> None:
    """zenoh's own errors (a transport it closes, a link it loses) on the process's stderr, which
    the supervisor shows under the node's name: silent, they looked like a node gone quiet."""
    if not _LOGGING:
        _LOGGING.append(True)
        zenoh.init_log_from_env_or("error")


def make_config(*, mode: str, listen: list[str], connect: list[str], shared_memory: bool = True) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "true")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("transport/shared_memory/enabled", json.dumps(shared_memory))
    # a blocking (reliable) message that cannot be queued for this long closes the transport to that
    # peer, and nothing after it arrives (zenoh's default: 5 s). On 2 cores with two whole missions a
    # receiver can be that late: seed 7's highlight heard nothing more from the registrar, its defect map
    # nor its heartbeats (all recorded), for 300 s, most likely this (zenoh's own logs were off then).
    # A late message is better than a lost link.
    c.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close", str(WAIT_BEFORE_CLOSE_US))
    return c


def router_config(listen: list[str], connect: list[str] = (), shared_memory: bool = True) -> zenoh.Config:
    return make_config(mode="router", listen=list(listen), connect=list(connect), shared_memory=shared_memory)


def peer_config(connect: list[str], shared_memory: bool = True) -> zenoh.Config:
    """A node's session: joins ``connect``, listens only on an ephemeral loopback port."""
    return make_config(mode="peer", listen=["tcp/127.0.0.1:0"], connect=list(connect), shared_memory=shared_memory)


class Bus:
    """A zenoh session bound to one run namespace."""

    def __init__(self, session: zenoh.Session, namespace: str, shm_pool_bytes: int = 0):
        self.session = session
        self.namespace = namespace
        self.shm_pool_bytes = shm_pool_bytes
        self._shm = None
        self.shm_bytes = 0  # written into the pool
        self.shm_fallbacks = 0  # pool full: sent by copy
        self._subscribers: list = []
        self._drops: dict[str, set[int]] = {}  # topic -> indices of received samples to drop (fault injection)
        self._received: dict[str, int] = {}

    def inject_drops(self, node: str) -> None:
        """Fault injection (``QAM_FAULT_DROP``, tests only): entries ``node:topic:k`` make this
        session lose the k-th sample (from 0) it receives on ``topic`` when it is ``node``'s,
        as a transport that loses a message would."""
        for entry in filter(None, os.environ.get(FAULT_ENV, "").split(",")):
            who, topic, k = entry.rsplit(":", 2) if entry.count(":") >= 2 else ("", "", "")
            if who == node and k.isdigit():
                self._drops.setdefault(topic, set()).add(int(k))

    def _dropped(self, topic: str) -> bool:
        drops = self._drops.get(topic)
        if not drops:
            return False
        k = self._received.get(topic, 0)
        self._received[topic] = k + 1
        return k in drops

    @classmethod
    def open(cls, config: zenoh.Config, namespace: str, shm_pool_bytes: int = 0) -> "Bus":
        _zenoh_errors_to_stderr()
        return cls(zenoh.open(config), namespace, shm_pool_bytes)

    def publisher(self, topic: str, *, block: bool = True) -> "Publisher":
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key_for(self.namespace, topic), congestion_control=cc,
                                             reliability=zenoh.Reliability.RELIABLE)
        return Publisher(topic, pub, self)

    def shm_write(self, data: bytes) -> "zenoh.shm.ZShmMut | bytes":
        """``data`` copied into this process's shared-memory pool, or ``data`` itself when the
        pool is off or full (zenoh then sends it its own way: its implicit pool or a copy)."""
        if self.shm_pool_bytes <= 0:
            return data
        if self._shm is None:
            import zenoh.shm as zshm

            self._shm = zshm.ShmProvider.default_backend(self.shm_pool_bytes)
            self._shm_policy = zshm.GarbageCollect(zshm.Defragment())
        try:
            buf = self._shm.alloc(len(data), self._shm_policy)
        except zenoh.ZError:  # consumers still hold the pool's buffers (or the bulk outgrows it)
            self.shm_fallbacks += 1
            return data
        buf[0:len(data)] = data
        self.shm_bytes += len(data)
        return buf

    def subscribe(self, topic_expr: str, callback: Callable[[RawMessage], None]) -> None:
        """``topic_expr`` may use zenoh wildcards (``**``). Callbacks run on zenoh threads."""
        ns = self.namespace
        fixed = None if ("*" in topic_expr or "$" in topic_expr) else topic_expr  # no wildcard: topic known

        def on_sample(sample: zenoh.Sample) -> None:
            att = sample.attachment
            topic = fixed if fixed is not None else topic_of(ns, str(sample.key_expr))
            if self._drops and self._dropped(topic):
                return
            if att is None:
                callback(RawMessage(topic, sample.payload.to_bytes()))
            else:  # a head: the payload is a bulk field, left in zenoh's buffer until read
                callback(RawMessage(topic, sample.payload, att.to_bytes()))

        self._subscribers.append(self.session.declare_subscriber(key_for(ns, topic_expr), on_sample))

    def queryable(self, topic_expr: str, answer: Callable[[str], "RawMessage | list[RawMessage] | str | None"]) -> None:
        """Answer gets on ``topic_expr``: ``answer(topic)`` gives a message (replied with its
        head as attachment), several (a get on a wildcard: each replied under its own topic), an
        error text, or None (no reply). Runs on zenoh threads."""
        ns = self.namespace

        def on_query(query) -> None:
            got = answer(topic_of(ns, str(query.key_expr)))
            if isinstance(got, RawMessage):
                query.reply(query.key_expr, got.body, attachment=got.head or None)
            elif isinstance(got, list):
                for raw in got:
                    query.reply(key_for(ns, raw.topic), raw.body, attachment=raw.head or None)
            elif isinstance(got, str):
                query.reply_err(got.encode())

        self._subscribers.append(self.session.declare_queryable(key_for(ns, topic_expr), on_query))

    def _answer(self, sample) -> RawMessage:
        att = sample.attachment
        return RawMessage(topic_of(self.namespace, str(sample.key_expr)), sample.payload.to_bytes(),
                          att.to_bytes() if att is not None else b"")

    def get_all(self, topic_expr: str, timeout_s: float) -> "list[RawMessage]":
        """Every answer to a get on ``topic_expr`` (a wildcard: one per topic), errors left out."""
        return [self._answer(reply.ok) for reply in self.session.get(key_for(self.namespace, topic_expr), timeout=timeout_s)
                if reply.ok is not None]

    def get(self, topic: str, timeout_s: float) -> "RawMessage | str | None":
        """The first answer of a queryable on ``topic``: a message, an error text, or None when
        nobody answers (no queryable, or none in ``timeout_s``)."""
        for reply in self.session.get(key_for(self.namespace, topic), timeout=timeout_s):
            if reply.ok is None:
                return reply.err.payload.to_bytes().decode(errors="replace")
            return self._answer(reply.ok)
        return None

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
    __slots__ = ("topic", "_pub", "_bus")

    def __init__(self, topic: str, pub: zenoh.Publisher, bus: Bus):
        self.topic = topic
        self._pub = pub
        self._bus = bus

    def put(self, payload: bytes) -> None:
        """A whole encoding (no head)."""
        self._pub.put(payload)

    def put_parts(self, head: bytes, body: "bytes | zenoh.ZBytes") -> None:
        """A bulk message's two parts (a headless encoding goes through :meth:`put`). A ``body``
        still in zenoh's buffer (forwarded unread) goes out as it is; fresh bytes that are large
        go through shared memory."""
        if isinstance(body, bytes) and len(body) >= SHM_MIN_BYTES:
            body = self._bus.shm_write(body)
        self._pub.put(body, attachment=head)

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
