"""One node's event dispatch, shared by the live runner and ``replay --verify``.

The executor owns what makes a node deterministic: decoding and validating inputs, the sim clock,
timers, seeded randomness, output numbering, and the consumption trace. Where events come from and
where outputs go is the :class:`Sink`'s business (zenoh when live, a recording when verifying).
"""
from __future__ import annotations

import traceback
import zlib
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from runtime.bundles import BundleJoiner
from runtime.bus import RawMessage
from runtime.node import CallTimeout, Node
from schemas.header import Header
from schemas.message import Message
from schemas.mission import Mission, NodeSpec

CLOCK_INPUT = "__clock__"
SERVICE_PREFIX = "__service__:"


class Sink(Protocol):
    def publish(self, topic: str, head: bytes, body, seq: int) -> None: ...  # encoding = head + body
    def trace(self, event: tuple[str, str, str, int, int]) -> None: ...
    def await_reply(self, client: str, reply_topic: str, reply_to: str, timeout_s: float) -> RawMessage | None: ...
    def log(self, level: str, message: str) -> None: ...
    def done(self, detail: str) -> None: ...


def clock_topic(mission: Mission) -> str:
    return f"{mission.clock_node}/clock"


def node_rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(name.encode())]))


def describe_exception(exc: BaseException) -> str:
    """One line: type, message and the innermost frame of project code."""
    tb = traceback.extract_tb(exc.__traceback__)
    where = ""
    for frame in reversed(tb):
        if "site-packages" not in frame.filename:
            where = f" (at {frame.filename}:{frame.lineno} in {frame.name})"
            break
    return f"{type(exc).__name__}: {exc}{where}"


class InputSpec(NamedTuple):
    """One topic a node consumes: under which input name, decoded as which model, and what for."""

    name: str  # in the trace: the input name ('<input>#<i>' when several topics feed it; a bundle's
    # parts: '<input>.<producer output>')
    model: type
    kind: str  # plain | clock | service | manifest | part
    bundle: str = ""  # for manifests and parts: the bundle input they make up
    base: str = ""  # the input (handler on_<base>, queue policy) it belongs to


def input_wiring(node_cls: type[Node], spec: NodeSpec, mission: Mission) -> dict[str, InputSpec]:
    """Every topic the node subscribes to, by the mission's wiring (and the clock, and services)."""
    from runtime.mission import is_bundle, load_component

    out: dict[str, InputSpec] = {}

    def add(topic: str, item: InputSpec) -> None:
        if topic in out:
            raise ValueError(f"node {spec.name!r}: {topic} feeds both {out[topic].name!r} and {item.name!r}")
        out[topic] = item

    for name, model in node_cls.inputs.items():
        refs = spec.sources(name)  # none: an optional input left unwired
        for i, ref in enumerate(refs):
            label = name if len(refs) == 1 else f"{name}#{i}"
            if not is_bundle(model):
                add(ref, InputSpec(label, model, "plain", "", name))
                continue
            src, manifest = ref.split("/", 1)
            producer = load_component(mission.node(src).component)
            add(ref, InputSpec(label, model.manifest, "manifest", name, name))
            types = producer.port_types()
            wanted = node_cls.bundle_sensors.get(name)
            for part in producer.bundle_parts.get(manifest, ()):
                if wanted is not None and part.split("_")[0] not in wanted:
                    continue  # another sensor's data: not even delivered (a part is named <sensor>_<role>)
                add(f"{src}/{part}", InputSpec(f"{label}.{part}", types[part], "part", name, name))
    is_provider = mission.clock.provider == spec.name
    if (node_cls.timers or node_cls.uses_clock) and not is_provider:
        from schemas.std import Clock
        add(clock_topic(mission), InputSpec(CLOCK_INPUT, Clock, "clock", "", CLOCK_INPUT))
    for svc, (req, _) in node_cls.services.items():
        add(f"{spec.name}/{svc}/request", InputSpec(SERVICE_PREFIX + svc, req, "service", "", SERVICE_PREFIX + svc))
    return out


def queue_policy(node_cls: type[Node], spec: NodeSpec, item: InputSpec) -> str:
    """'all' or 'latest' for one subscribed topic (a bundle's parts follow their bundle)."""
    return spec.queues.get(item.base) or node_cls.input_queues.get(item.base, "all")


class Executor:
    def __init__(self, node_cls: type[Node], spec: NodeSpec, mission: Mission, incarnation: int, sink: Sink,
                 run_dir: Path | None = None):
        from runtime.truth import mission_for

        self.spec, self.mission, self.sink = spec, mission, sink
        self.incarnation = incarnation
        self.now_ns = 0
        self.received: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.seen_seq: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.is_clock_provider = mission.clock.provider == spec.name
        self.started = False
        self.emitted: list[tuple[str, int]] | None = None  # lockstep: what went out, in order, since the last ack
        self._deferred: list[tuple[str, str, Message]] | None = None  # collecting outputs of setup()
        self._deferred_setup: list[tuple[str, str, Message]] = []  # ... sent at start

        # input topic -> (input name, model, kind); the hot path's lookups are prepared in setup()
        self.wiring = input_wiring(node_cls, spec, mission)
        self.input_topics: dict[str, tuple[str, type[Message]]] = {t: (i.name, i.model) for t, i in self.wiring.items()}
        self._inputs: dict[str, tuple] = {}
        self.has_clock = any(i.kind == "clock" for i in self.wiring.values())
        self.output_topics = {out: f"{spec.name}/{out}" for out in node_cls.outputs}
        self._outputs = {out: (self.output_topics[out], model) for out, model in node_cls.outputs.items()}
        self._timer_due: dict[str, int | None] = {}
        self._timer_period: dict[str, int] = {}
        self._joiners: dict[str, BundleJoiner] = {}

        node = node_cls.__new__(node_cls)
        node.name = spec.name
        node.config = node_cls.Config.model_validate(spec.config)
        node.rng = node_rng(mission.seed, spec.name)
        node.incarnation = incarnation
        node.mission = mission_for(mission, spec.component, spec.name)
        node.run_dir = run_dir
        node._executor = self
        node.__init__()
        self.node = node

    # --- events -------------------------------------------------------------------------------
    def setup(self) -> None:
        self._deferred = []
        try:
            self.node.setup()
        finally:
            deferred, self._deferred = self._deferred, None
        self._deferred_setup = deferred
        # timers may be set from config in setup(): read them afterwards
        for t, period_s in self.node.timers.items():
            if t not in type(self.node).timers:
                raise KeyError(f"timer {t!r} is not declared in {type(self.node).__name__}.timers")
            self._timer_period[t] = int(round(period_s * 1e9))
            self._timer_due[t] = None
        for topic, item in self.wiring.items():
            handler = None
            if item.kind == "plain":
                handler = getattr(self.node, f"on_{item.base}")
            elif item.kind in ("manifest", "part"):
                joiner = self._joiners.get(item.bundle)
                if joiner is None:
                    joiner = self._joiners[item.bundle] = BundleJoiner(type(self.node).inputs[item.bundle],
                                                                       getattr(self.node, f"on_{item.bundle}"),
                                                                       type(self.node).bundle_sensors.get(item.bundle))
                handler = joiner.add_manifest if item.kind == "manifest" else (
                    lambda msg, t=topic, j=joiner: j.add_part(t, msg))
            self._inputs[topic] = (item.name, item.model.codec(), handler)

    def start(self) -> None:
        """The mission started: send what setup() published, then ``on_start``."""
        if self.started:
            return
        self.started = True
        self.sink.trace(("start", "", "", self.incarnation, 0))
        for topic, port, msg in self._deferred_setup:
            self._emit(topic, port, msg)
        self._deferred_setup = []
        self.node.on_start()

    def teardown(self) -> None:
        self.node.teardown()

    def handle(self, raw: RawMessage) -> bool:
        """Consume one input message. Returns False when it was malformed (dropped, counted, logged)."""
        name, codec, handler = self._inputs[raw.topic]
        try:
            msg = codec.decode_parts(raw.head, raw.body)
        except Exception as exc:  # pydantic ValidationError, protobuf DecodeError, bad JSON …
            self.dropped[name] = self.dropped.get(name, 0) + 1
            first = str(exc).strip().splitlines()
            detail = " | ".join(first[:3])[:300]
            self.sink.log("warning", f"dropped malformed message on topic {raw.topic!r} (input {name!r}): {detail}")
            return False
        h = msg.header
        self.received[name] = self.received.get(name, 0) + 1
        key = f"{raw.topic}#{h.incarnation}"
        if h.seq > self.seen_seq.get(key, -1):
            self.seen_seq[key] = h.seq  # heartbeats tell producers how far we got (see live._await_consumers)
        self.sink.trace(("in", name, h.source, h.incarnation, h.seq))
        if h.stamp_ns > self.now_ns:
            self.now_ns = h.stamp_ns
        if handler is not None:
            handler(msg)
        elif name == CLOCK_INPUT:
            self._fire_timers()
        else:
            self._serve(name[len(SERVICE_PREFIX):], msg)
        return True

    def step(self, index: int) -> None:
        self.sink.trace(("step", "", "", self.incarnation, index))
        self.node.on_step()

    def _fire_timers(self) -> None:
        due_now = []
        for t, due in self._timer_due.items():
            if due is None:
                self._timer_due[t] = due = self.now_ns + self._timer_period[t]
            while due <= self.now_ns:
                due_now.append((due, t))
                due += self._timer_period[t]
            self._timer_due[t] = due
        for _, t in sorted(due_now, key=lambda d: d[0]):
            getattr(self.node, f"on_{t}")()

    def _serve(self, svc: str, request: Message) -> None:
        reply = getattr(self.node, f"on_{svc}")(request)
        h = request.header
        reply.header = Header(stamp_ns=reply.header.stamp_ns, frame_id=reply.header.frame_id,
                              reply_to=f"{h.source}:{h.incarnation}:{h.seq}")
        self._emit(f"{self.spec.name}/{svc}/reply", f"{svc}/reply", reply)

    # --- outputs ------------------------------------------------------------------------------
    def publish(self, output: str, msg: Message) -> int | None:
        try:
            topic, model = self._outputs[output]
        except KeyError:
            raise KeyError(f"node {self.spec.name!r} has no output {output!r} (declared: {sorted(self.output_topics)})") from None
        if not isinstance(msg, model):
            raise TypeError(f"output {output!r} takes {model.__name__}, got {type(msg).__name__}")
        if self._deferred is not None:  # in setup(): nobody is guaranteed to listen yet
            self._deferred.append((topic, output, msg))
            return None
        return self._emit(topic, output, msg)

    def _emit(self, topic: str, port: str, msg: Message) -> int:
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        h = msg.header
        stamp = int(h.stamp_ns or self.now_ns)
        # values the executor itself produces: no need to validate them again (hot path)
        msg.header = Header.trusted(stamp, seq, h.frame_id, self.spec.name, self.incarnation, h.reply_to)
        head, body = type(msg).codec().encode_parts(msg)
        self.sink.trace(("out", port, "", self.incarnation, seq))
        self.sink.publish(topic, head, body, seq)
        self.published[port] = self.published.get(port, 0) + 1
        if self.emitted is not None:
            self.emitted.append((topic, seq))
        return seq

    def call(self, client: str, request: Message, timeout_s: float) -> Message:
        target = self.spec.calls.get(client)
        if target is None:
            raise KeyError(f"node {self.spec.name!r} has no client {client!r} wired in the mission ('calls:')")
        req_model, reply_model = type(self.node).clients[client]
        if not isinstance(request, req_model):
            raise TypeError(f"client {client!r} sends {req_model.__name__}, got {type(request).__name__}")
        seq = self._emit(f"{target}/request", f"call:{client}", request)
        reply_to = f"{self.spec.name}:{self.incarnation}:{seq}"
        raw = self.sink.await_reply(client, f"{target}/reply", reply_to, timeout_s)
        if raw is None:
            self.sink.trace(("timeout", client, "", self.incarnation, seq))
            raise CallTimeout(f"{client} ({target}) did not reply within {timeout_s} s")
        reply = reply_model.codec().decode_parts(raw.head, raw.body)
        h = reply.header
        self.sink.trace(("reply", client, h.source, h.incarnation, h.seq))
        self.now_ns = max(self.now_ns, h.stamp_ns)
        return reply

    def log(self, level: str, message: str) -> None:
        self.sink.log(level, message)

    def done(self, detail: str) -> None:
        self.sink.done(detail)
