"""Lockstep (``clock: {lockstep: true}``): two runs of a mission with the same seed record the same
messages, in the same order, byte for byte.

Free-running, a node handles inputs as they arrive, so what it does depends on how fast its peers
were: the arm controller may plan from the joint state before or after the goal arrived, and the
capture lands a few milliseconds of sim time later. In lockstep the launcher's :class:`Sequencer`
decides what each node handles and when, in rounds (bulk-synchronous, like copper-rs' fixed
order, across processes):

- ``start``: every node runs ``on_start`` (and sends what ``setup`` published);
- a step: the clock provider steps once (sim time advances), or several while none of what it
  publishes has a consumer (nobody could react in between, so it is the same run, faster);
- round r: every message published in round r-1 is granted to each node that consumes it, all of
  a node's deliveries in one grant, in a fixed order (by source, then in the order the source
  published them); nodes work in parallel
  and each acknowledges with what it published; the step ends when a round publishes nothing.

A node's behaviour depends only on its inputs and their order, so fixing the order per node fixes
the run. Written here: no zenoh or MCAP library schedules processes. Service calls are answered
outside the rounds (a caller waits inside its handler); ``latest`` queues hand on every message. A
node that fails gives up its grant; while it is restarted the world waits, then it is started
again (``on_start``) and takes part from the next step.

Nothing granted is lost to the transport: a node keeps what it published in its last grants
(:class:`Outbox`) for a consumer whose copy did not come, and a grant not acked is sent again
(answered once). A run stays the run its inputs make, however loaded the machine.
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Callable

from runtime.bus import Bus, RawMessage
from runtime.executor import input_wiring
from schemas.header import Header
from schemas.mission import Mission
from schemas.std import MessageId, StepAck, StepGrant

DELIVERY_WAIT_S = 600.0  # a granted message that has not come from a producer that lives is waited for this
# long (seed 5's registrar, encoding its million-point models three missions to 2 cores, did not answer the
# outbox query for over 30 s); one whose producer is gone is given up at once
PATIENCE_NOTE_S = 30.0  # a wait this long for a granted message is logged (once)
RECOVER_AFTER_S = 3.0  # a granted message not here by then is fetched from its producer's outbox
REGRANT_S = 20.0  # a grant not acked by then is sent again (lost on the way, or its ack was)
MAX_BATCH = 50  # steps the clock provider may take in one grant while nobody consumes what it publishes
KEPT_ACKS = 8  # acks a node keeps to answer a grant sent again


def grant_topic(node: str) -> str:
    return f"_lockstep/grant/{node}"


def ack_topic(node: str) -> str:
    return f"_lockstep/ack/{node}"


def outbox_topic(node: str, incarnation: int, seq: int, topic: str) -> str:
    return f"_lockstep/outbox/{node}/{incarnation}/{seq}/{topic}"


class Outbox:
    """What a node published during its last grants, for a consumer whose copy was lost.

    A message published in round r is handed on in round r+1, and a node is granted at most once a
    round, so what went out before the node's last two acks has been taken by everyone: keeping
    the outputs since then is enough (written here: zenoh's reliable channels lose nothing a link
    keeps, but a link that closes and reopens under load takes its queue with it).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._generations: list[dict[tuple[str, int], RawMessage]] = [{}, {}, {}]  # since the last ack, then two acked

    def keep(self, topic: str, seq: int, head: bytes, body) -> None:
        with self._lock:
            self._generations[0][(topic, seq)] = RawMessage(topic, body, head)

    def acked(self) -> None:
        with self._lock:
            self._generations = [{}] + self._generations[:2]

    def find(self, topic: str, seq: int) -> RawMessage | None:
        with self._lock:
            return next((g[(topic, seq)] for g in self._generations if (topic, seq) in g), None)


class StepGate:
    """The node side: inputs wait in an inbox until a grant names them.

    Delivery is made sure of at both ends: a granted message that does not come is fetched from its
    producer's :class:`Outbox` (``_lockstep/outbox/...``, a zenoh queryable), a grant sent again
    (its ack was lost, or it was) is answered with the ack it already had, never run twice.
    """

    def __init__(self, bus: Bus, node: str, incarnation: int, header_codecs: dict[str, object],
                 log: Callable[[str, str], None] = lambda level, text: None,
                 producer_alive: Callable[[str, int], str | None] = lambda node, incarnation: None):
        self.bus, self.node, self.incarnation = bus, node, incarnation
        self.codecs = header_codecs
        self.log = log  # (level, text)
        self.producer_alive = producer_alive  # None while it lives, else why not (PeerWatch)
        self.inbox: dict[MessageId, RawMessage] = {}
        self.recovered: set[MessageId] = set()  # fetched: the late original is not kept
        self.cv = threading.Condition()
        self.grants: queue.Queue = queue.Queue()
        self.ack_pub = bus.publisher(ack_topic(node))
        self._ack_seq = 0
        self._grant_lock = threading.Lock()
        self._granted = -1  # highest grant index queued
        self._acks: dict[int, bytes] = {}  # index -> the ack sent (kept for a grant sent again)
        self.outbox = Outbox()
        prefix = f"_lockstep/outbox/{node}/{incarnation}/"
        bus.queryable(prefix + "**", lambda topic: self._answer(topic[len(prefix):]))
        bus.subscribe(grant_topic(node), self._on_grant)

    def put(self, raw: RawMessage) -> None:
        try:
            h = self.codecs[raw.topic].decode_header_parts(raw.head, raw.body)
        except Exception:
            return  # malformed: no sequencer can have granted it (nobody acked it)
        mid = (raw.topic, h.source, h.incarnation, h.seq)
        with self.cv:
            if mid in self.recovered:
                self.recovered.discard(mid)
                return
            self.inbox[mid] = raw
            self.cv.notify_all()

    def _answer(self, rest: str) -> RawMessage | str:
        seq, _, topic = rest.partition("/")
        kept = self.outbox.find(topic, int(seq)) if seq.isdigit() else None
        return kept if kept is not None else f"{self.node} no longer keeps {topic} #{seq}"

    def _on_grant(self, raw: RawMessage) -> None:
        try:
            grant = StepGrant.codec().decode(raw.payload)
        except Exception:
            return
        if grant.target != self.node:
            return
        with self._grant_lock:
            if grant.index <= self._granted:  # sent again: answer with the ack it got, if done
                ack = self._acks.get(grant.index)
                if ack is not None:
                    self.ack_pub.put(ack)
                return
            self._granted = grant.index
        self.grants.put(grant)

    def next_grant(self, timeout: float) -> StepGrant | None:
        try:
            return self.grants.get(timeout=timeout)
        except queue.Empty:
            return None

    def take(self, mid: MessageId, stopping: threading.Event) -> RawMessage | None:
        """The granted message ``mid``: from the inbox, else (not here after RECOVER_AFTER_S) from
        its producer's outbox; None only when stopping or when nobody can hand it on any more (its
        producer no longer keeps it, is gone, or has not answered for ``DELIVERY_WAIT_S``)."""
        start = time.monotonic()
        ask_at = start + RECOVER_AFTER_S
        told = False  # that it is waited for, once
        with self.cv:
            while mid not in self.inbox:
                if stopping.is_set():
                    return None
                now = time.monotonic()
                if now >= ask_at:
                    self.cv.release()
                    try:
                        got = self._fetch(mid)
                    finally:
                        self.cv.acquire()
                    if mid in self.inbox:
                        break  # came meanwhile
                    if isinstance(got, RawMessage):
                        self.recovered.add(mid)
                        self.log("warning", f"lockstep: granted message {list(mid)} was lost on the way; fetched from {mid[1]}")
                        return got
                    why = got if isinstance(got, str) else self.producer_alive(mid[1], mid[2])
                    if why is None and now - start >= DELIVERY_WAIT_S:
                        why = f"{mid[1]} has not answered for {DELIVERY_WAIT_S:.0f} s"
                    if why is not None:
                        self.log("error", f"lockstep: granted message {list(mid)} never arrived and {why}; skipped")
                        return None
                    if now - start >= PATIENCE_NOTE_S and not told:
                        told = True
                        self.log("warning", f"lockstep: granted message {list(mid)} not here after "
                                 f"{now - start:.0f} s; {mid[1]} lives, waiting for it")
                    ask_at = time.monotonic() + RECOVER_AFTER_S
                    continue
                self.cv.wait(min(ask_at - now, 0.2))
            return self.inbox.pop(mid)

    def _fetch(self, mid: MessageId) -> RawMessage | str | None:
        topic, source, incarnation, seq = mid
        got = self.bus.get(outbox_topic(source, incarnation, seq, topic), timeout_s=RECOVER_AFTER_S)
        return RawMessage(topic, got.body, got.head) if isinstance(got, RawMessage) else got

    def ack(self, grant: StepGrant, emitted: list[tuple[str, int]], sim_time_ns: int, done: bool, steps: int = 0) -> None:
        """``emitted``: (topic, seq) of every output since the last ack, in the order they went out
        (runs of one topic folded), which is the order consumers get them in."""
        published: list[tuple[str, int, int]] = []
        for topic, seq in emitted:
            if published and published[-1][0] == topic and published[-1][2] == seq - 1:
                published[-1] = (topic, published[-1][1], seq)
            else:
                published.append((topic, seq, seq))
        emitted.clear()
        ack = StepAck(node=self.node, incarnation=self.incarnation, index=grant.index, published=published,
                      sim_time_ns=sim_time_ns, done=done, steps=steps)
        ack.header = Header(stamp_ns=sim_time_ns, seq=self._ack_seq, source=self.node, incarnation=self.incarnation)
        self._ack_seq += 1
        payload = StepAck.codec().encode(ack)
        self.outbox.acked()
        with self._grant_lock:
            self._acks[grant.index] = payload
            for old in sorted(self._acks)[:-KEPT_ACKS]:
                del self._acks[old]
        self.ack_pub.put(payload)


class Sequencer(threading.Thread):
    """The launcher side: grants steps and deliveries, waits for the acks, in rounds."""

    def __init__(self, mission: Mission, bus: Bus, participants: list[str], alive: Callable[[str], int | None],
                 warn: Callable[[str], None], coming_back: Callable[[str], bool] = lambda _: False):
        super().__init__(name="lockstep", daemon=True)
        from runtime.mission import load_component

        self.mission, self.bus, self.alive, self.warn = mission, bus, alive, warn
        self.coming_back = coming_back
        self.participants = list(participants)
        self.provider = mission.clock_node
        self.consumers: dict[str, list[str]] = {}
        for name in self.participants:
            spec = mission.node(name)
            for topic, item in input_wiring(load_component(spec.component), spec, mission).items():
                if item.kind != "service":  # requests are served as they come (the caller waits for them)
                    self.consumers.setdefault(topic, []).append(name)
        self.pubs = {n: bus.publisher(grant_topic(n)) for n in self.participants}
        self.provider_consumed = sorted(t for t in self.consumers if t.split("/", 1)[0] == self.provider)
        self._acks: dict[tuple[str, int], StepAck] = {}
        self._cv = threading.Condition()
        bus.subscribe("_lockstep/ack/*", self._on_ack)
        self.stop_request = threading.Event()
        self.finished = threading.Event()  # ended by itself: a stop_when node is done, or duration_s reached
        self.idle = threading.Event()  # between steps (safe to stop the nodes)
        self.idle.set()
        self.reason = ""
        self.sim_time_ns = 0
        self.started: dict[str, int] = {}  # node -> incarnation that got its start grant
        self._index = 0
        self._seq = 0
        self._sent: dict[int, tuple[bytes, float]] = {}  # grants not acked yet: payload, when last sent
        self.steps = 0

    # --- acks ------------------------------------------------------------------------------
    def _on_ack(self, raw: RawMessage) -> None:
        try:
            ack = StepAck.codec().decode(raw.payload)
        except Exception:
            return
        with self._cv:
            self._acks[(ack.node, ack.index)] = ack
            self._cv.notify_all()

    def _grant(self, node: str, kind: str, deliveries: list = (), step: int = 0, max_steps: int = 1,
               consumed: list[str] = ()) -> int:
        index = self._index
        self._index += 1
        g = StepGrant(target=node, index=index, kind=kind, step=step, deliveries=list(deliveries),
                      max_steps=max_steps, consumed=list(consumed))
        g.header = Header(stamp_ns=self.sim_time_ns, seq=self._seq, source="runtime")
        self._seq += 1
        self._sent[index] = (StepGrant.codec().encode(g), time.monotonic())
        self.pubs[node].put(self._sent[index][0])
        return index

    def _await(self, pending: dict[str, int]) -> list[StepAck]:
        """Acks of the grants ``pending`` (node -> index); a node that died is given up."""
        got = []
        while pending:
            with self._cv:
                self._cv.wait(0.25)
                for node, index in list(pending.items()):
                    ack = self._acks.pop((node, index), None)
                    if ack is not None:
                        got.append(ack)
                        del pending[node]
                        self._sent.pop(index, None)
            for node in list(pending):
                if self.alive(node) is None:
                    self.warn(f"lockstep: {node} is gone; its grant {pending[node]} is given up")
                    self._sent.pop(pending.pop(node), None)
            now = time.monotonic()
            for node, index in pending.items():  # lost, or its ack was: the node answers a repeat once
                payload, sent = self._sent[index]
                if now - sent >= REGRANT_S:
                    self._sent[index] = (payload, now)
                    self.pubs[node].put(payload)
            if self.stop_request.is_set() and pending:
                return got
        return got

    # --- the schedule ----------------------------------------------------------------------
    def _published(self, acks: list[StepAck]) -> list[MessageId]:
        """What the acks report, in each node's publication order (nodes in name order)."""
        return [(topic, a.node, a.incarnation, seq) for a in sorted(acks, key=lambda a: a.node)
                for topic, first, last in a.published for seq in range(first, last + 1) if topic in self.consumers]

    def _note(self, acks: list[StepAck]) -> None:
        ends = set(self.mission.stop_when) | ({self.provider} if self.mission.duration_s else set())
        for a in acks:
            if a.node == self.provider:
                self.sim_time_ns = max(self.sim_time_ns, a.sim_time_ns)
            if a.done and a.node in ends and not self.reason:
                self.reason = f"{a.node} done"
        d = self.mission.duration_s
        if d and self.sim_time_ns >= d * 1e9 and not self.reason:
            self.reason = f"sim time reached {d:g} s"

    def _rounds(self, messages: list[MessageId]) -> None:
        while messages and not self.stop_request.is_set():
            by_node: dict[str, list[MessageId]] = {}
            for mid in messages:  # in (source, publication) order: a node gets its inputs the way they were sent
                for node in self.consumers.get(mid[0], ()):
                    if self.alive(node) is not None:
                        by_node.setdefault(node, []).append(mid)
            pending = {n: self._grant(n, "deliver", ms) for n, ms in sorted(by_node.items())}
            acks = self._await(pending)
            self._note(acks)
            messages = self._published(acks)

    def _start_new(self) -> list[MessageId]:
        """Start grants for every participant not started in its current incarnation (restarts)."""
        pending = {}
        for node in self.participants:
            inc = self.alive(node)
            if inc is not None and self.started.get(node) != inc:
                self.started[node] = inc
                pending[node] = self._grant(node, "start")
        acks = self._await(pending) if pending else []
        self._note(acks)
        return self._published(acks)

    def run(self) -> None:
        rtf = self.mission.clock.real_time_factor
        t0 = time.monotonic()
        try:
            while not self.stop_request.is_set():
                if any(self.coming_back(n) for n in self.participants):
                    self.idle.set()  # the world waits for a node that is being restarted
                    self.stop_request.wait(0.05)
                    continue
                self.idle.clear()
                self._rounds(self._start_new())
                if self.reason or self.stop_request.is_set():
                    break
                if self.alive(self.provider) is None:
                    time.sleep(0.05)  # the clock provider is restarting
                    self.idle.set()
                    continue
                if rtf:
                    ahead = self.sim_time_ns / 1e9 / rtf - (time.monotonic() - t0)
                    if ahead > 0:
                        self.idle.set()
                        self.stop_request.wait(ahead)
                        self.idle.clear()
                batch = MAX_BATCH if rtf is None else 1  # paced runs step one at a time
                acks = self._await({self.provider: self._grant(self.provider, "step", step=self.steps,
                                                               max_steps=batch, consumed=self.provider_consumed)})
                self.steps += max((a.steps for a in acks), default=1)
                self._note(acks)
                self._rounds(self._published(acks))
                if self.reason:
                    break
        finally:
            self.idle.set()
            if self.reason:
                self.finished.set()
