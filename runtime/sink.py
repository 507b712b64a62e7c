"""A live node's outputs: its topics on zenoh, and the runtime topics beside them.

Data goes out as the executor encoded it (two parts for bulk messages, see ``runtime.bus``). Beside
the data each node publishes its consumption trace (in batches: ``qam replay --verify`` reads it),
its logs, its lifecycle and, for service clients, waits for replies matched by their header.
"""
from __future__ import annotations

import os
import threading
import time

from runtime.bus import Bus, RawMessage
from schemas.header import Header
from schemas.message import Message
from schemas.std import Lifecycle, Log, Trace

TRACE_FLUSH_S = 0.1
TRACE_FLUSH_EVENTS = 512


class LiveSink:
    """Outputs to zenoh; runtime topics (_trace, _log, _lifecycle, _heartbeat) beside them."""

    def __init__(self, bus: Bus, node: str, incarnation: int):
        self.bus, self.node, self.incarnation = bus, node, incarnation
        self._pubs: dict = {}
        self._internal_seq: dict[str, int] = {}
        self._lock = threading.Lock()  # runtime topics are also written from the heartbeat thread
        self.trace_events: list = []
        self.trace_index = 0
        self.trace_since = time.monotonic()
        self.now_ns = lambda: 0
        self._replies: dict[str, RawMessage] = {}
        self._reply_cv = threading.Condition()
        self.done_detail: str | None = None
        self.kept = None  # lockstep: (topic, seq, head, body) of every output, kept for a lost copy

    def _pub(self, topic: str):
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self._pubs[topic] = self.bus.publisher(topic)
        return pub

    def declare(self, topics) -> None:
        for t in topics:
            self._pub(t)

    def publish(self, topic: str, head: bytes, body, seq: int) -> None:
        pub = self._pubs.get(topic) or self._pub(topic)
        if self.kept is not None:
            self.kept(topic, seq, head, body)
        if head:
            pub.put_parts(head, body)
        else:
            pub.put(body)

    def internal(self, topic: str, msg: Message) -> None:
        with self._lock:
            seq = self._internal_seq.get(topic, 0)
            self._internal_seq[topic] = seq + 1
            stamp = self.now_ns()
            msg.header = Header(stamp_ns=stamp, seq=seq, source=self.node, incarnation=self.incarnation)
            self._pub(topic).put(type(msg).codec().encode(msg))

    # --- trace ------------------------------------------------------------------------------
    def trace(self, event) -> None:
        if not self.trace_events:
            self.trace_since = time.monotonic()
        self.trace_events.append(event)

    def flush_trace(self, final: bool = False, force: bool = False) -> None:
        due = (len(self.trace_events) >= TRACE_FLUSH_EVENTS
               or (self.trace_events and time.monotonic() - self.trace_since >= TRACE_FLUSH_S))
        if not (due or final or force):
            return
        if not self.trace_events and not final:
            return
        events, self.trace_events = self.trace_events, []
        self.internal(f"_trace/{self.node}", Trace(node=self.node, incarnation=self.incarnation,
                                                  first_index=self.trace_index, events=events, final=final))
        self.trace_index += len(events)

    # --- services ---------------------------------------------------------------------------
    def on_reply(self, raw: RawMessage, codec) -> None:
        try:
            reply_to = codec.decode_header_parts(raw.head, raw.body).reply_to
        except Exception:
            return  # a malformed reply is not ours to trace; the caller times out
        if reply_to.startswith(f"{self.node}:{self.incarnation}:"):
            with self._reply_cv:
                self._replies[reply_to] = raw
                self._reply_cv.notify_all()

    def await_reply(self, client: str, reply_topic: str, reply_to: str, timeout_s: float) -> RawMessage | None:
        self.flush_trace(force=True)  # the server's outputs depend on our request being visible
        deadline = time.monotonic() + timeout_s
        with self._reply_cv:
            while reply_to not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._reply_cv.wait(left)
            return self._replies.pop(reply_to)

    # --- logs and lifecycle -----------------------------------------------------------------
    def log(self, level: str, message: str) -> None:
        self.internal(f"_log/{self.node}", Log(level=level, node=self.node, message=message))

    def lifecycle(self, state: str, detail: str = "", exit_code: int | None = None) -> None:
        self.internal(f"_lifecycle/{self.node}", Lifecycle(node=self.node, state=state, incarnation=self.incarnation,
                                                           pid=os.getpid(), detail=detail, exit_code=exit_code))

    def done(self, detail: str) -> None:
        if self.done_detail is None:
            self.done_detail = detail
            self.flush_trace(force=True)
            self.lifecycle("done", detail)
