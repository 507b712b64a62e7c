"""A node's OS process when live: ``python -m runtime.live --run-dir D --node NAME ...``.

Handlers run one at a time: an input is handled right on the zenoh callback thread that
delivered it, under the node's lock (no hand-off to another thread: that wake-up was most of the
bus latency, see bench/bus.py); steps and timers take the same lock on the main thread. So a
component never needs locks of its own, and a slow handler holds up its own input's delivery,
which is the back-pressure BLOCK wants. Sources step at their rate scaled by the mission's
real-time factor, once the supervisor says ``start``. The consumption trace records the order in
which the lock was won and is published in batches (and always before exiting), so ``qam replay
--verify`` can feed a fresh process the same events in the same order.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path

from runtime.bus import Bus, RawMessage, peer_config
from runtime.executor import Executor, describe_exception
from runtime.mission import load_component, parse_mission
from schemas.header import Header
from schemas.message import Message
from schemas.std import Control, Heartbeat, Lifecycle, Log, Trace

HEARTBEAT_PERIOD_S = 0.5
TRACE_FLUSH_S = 0.1
TRACE_FLUSH_EVENTS = 512
DRAIN_QUIET_S = 0.2
DRAIN_MAX_S = 60.0  # a node behind its inputs (back-pressure) catches up before it stops
STALL_S = 10.0  # stop waiting for consumers that make no progress for this long
PEER_ALIVE_S = 10.0  # a peer heard from this recently is waited for (a back-pressured peer's
# heartbeats queue behind its data and can be seconds late), unless it said it stopped or failed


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


class LiveRunner:
    def __init__(self, run_dir: Path, node: str, namespace: str, connect: list[str], incarnation: int):
        mission = parse_mission((run_dir / "mission.yaml").read_text(), str(run_dir / "mission.yaml"))
        self.run_dir = run_dir
        self.mission, self.spec = mission, mission.node(node)
        self.bus = Bus.open(peer_config(self.spec.connect or connect, mission.bus.shared_memory), namespace,
                            mission.bus.shm_pool_bytes)
        self.sink = LiveSink(self.bus, node, incarnation)
        self.incarnation = incarnation
        self.started = threading.Event()
        self.stopping = threading.Event()
        self.lock = threading.Lock()  # one handler at a time
        self.waiting = 0  # inputs queued on the lock (the heartbeat's queue depth)
        self.handling = False  # an input's handler is running (perhaps blocked by back-pressure)
        self._count_lock = threading.Lock()
        self.accepting = True  # cleared once drained: later inputs are not ours to handle
        self.last_input = time.monotonic()
        self.failure: BaseException | None = None
        self.peers: dict[str, tuple[dict[str, int], float]] = {}  # heartbeats: node -> (seen seqs, when)
        self.gone: set[str] = set()  # peers whose lifecycle says stopped or failed
        self.executor: Executor | None = None

    # zenoh threads ------------------------------------------------------------------------
    def _on_input(self, raw: RawMessage) -> None:
        self.last_input = time.monotonic()
        if not self.lock.acquire(blocking=False):  # busy: count who waits (the heartbeat's queue depth)
            with self._count_lock:
                self.waiting += 1
            self.lock.acquire()
            with self._count_lock:
                self.waiting -= 1
        try:
            if not self.accepting or self.failure is not None:
                return
            self.handling = True
            self.executor.handle(raw)
            self.sink.flush_trace()
        except BaseException as exc:  # the node failed: the main thread reports it
            self.failure = exc
            self.stopping.set()
        finally:
            # a handler held up by back-pressure is activity too: draining must not stop behind it
            self.handling = False
            self.last_input = time.monotonic()
            self.lock.release()

    def _on_control(self, raw: RawMessage) -> None:
        try:
            ctl = Control.codec().decode(raw.payload)
        except Exception:
            return
        if ctl.target not in ("*", self.spec.name):
            return
        if ctl.command == "start":
            self.started.set()
        elif ctl.command == "stop":
            self.stopping.set()

    def _on_peer_beat(self, raw: RawMessage) -> None:
        try:
            beat = Heartbeat.codec().decode(raw.payload)
        except Exception:
            return
        self.peers[beat.node] = (beat.seen_seq, time.monotonic())

    def _on_peer_life(self, raw: RawMessage) -> None:
        try:
            ev = Lifecycle.codec().decode(raw.payload)
        except Exception:
            return
        if ev.state in ("stopped", "failed"):
            self.gone.add(ev.node)
        elif ev.state in ("starting", "ready"):  # restarted
            self.gone.discard(ev.node)

    def _consumers(self) -> dict[str, set[str]]:
        """Who must have seen our last messages before we go: topic -> waiting peers (by wiring)."""
        me = self.spec.name
        wanted: dict[str, set[str]] = {}
        for n in self.mission.nodes:
            for ref in list(n.inputs.values()) + [f"{r}/reply" for r in n.calls.values()]:
                if ref.split("/", 1)[0] == me and n.name != me:
                    wanted.setdefault(ref, set()).add(n.name)
        return wanted

    def _await_consumers(self, ex: Executor) -> None:
        """Keep the session open until our consumers and the recorder have our last messages.

        A zenoh session that closes drops what still waits in its send queues; when a consumer is
        behind (back-pressure), those would be the last messages it needed. Peers' heartbeats say
        the highest seq each has handled (or the recorder written) per topic and incarnation.
        Peers that said they stopped or failed, or were not heard from for PEER_ALIVE_S (crashed,
        elsewhere), are not waited for.
        """
        excluded = tuple(self.mission.recorder.exclude)
        sent = {**ex._seq, **{t: n for t, n in self.sink._internal_seq.items() if not t.startswith("_heartbeat/")}}
        consumers = self._consumers()
        required: dict[tuple[str, str], int] = {}
        for topic, n in sent.items():
            if n == 0:
                continue
            key = f"{topic}#{self.incarnation}"
            if self.mission.recorder.enabled and not (excluded and topic.startswith(excluded)):
                required[("recorder", key)] = n - 1
            for peer in consumers.get(topic, ()):
                required[(peer, key)] = n - 1
        last = {f"{t}#{self.incarnation}": n - 1 for t, n in sent.items() if n > 0}
        timeout = min(self.mission.recorder.drain_timeout_s, STALL_S)
        progress, since, missing = None, time.monotonic(), {}
        while time.monotonic() - since < timeout:
            now = time.monotonic()
            alive = {p: seen for p, (seen, at) in self.peers.items()
                     if now - at < PEER_ALIVE_S and p != self.spec.name and p not in self.gone}
            # consumers not in the wiring (timer-driven nodes reading the clock) show up by consuming
            for p, seen in alive.items():
                for key, seq in last.items():
                    if key in seen:
                        required.setdefault((p, key), seq)
            missing = {(p, k): seq for (p, k), seq in required.items() if p in alive and alive[p].get(k, -1) < seq}
            if not missing:
                return
            now_progress = tuple(sorted((p, k, alive[p].get(k, -1)) for p, k in missing))
            if now_progress != progress:  # they are getting through our messages
                progress, since = now_progress, now
            time.sleep(0.05)
        print(f"node {self.spec.name!r}: {sorted({p for p, _ in missing})} still behind on "
              f"{sorted({k for _, k in missing})} (no progress for {timeout:g} s); exiting anyway",
              file=sys.stderr, flush=True)

    def _heartbeat_loop(self) -> None:
        reported = False
        while not self.stopping.wait(HEARTBEAT_PERIOD_S):
            ex = self.executor
            if ex is None:
                continue
            try:
                self.sink.internal(f"_heartbeat/{self.spec.name}", Heartbeat(
                    node=self.spec.name, incarnation=self.incarnation, pid=os.getpid(),
                    received=dict(ex.received), dropped=dict(ex.dropped), published=dict(ex.published),
                    queue_depth=self.waiting, sim_time_ns=ex.now_ns, seen_seq=dict(ex.seen_seq),
                    shm_bytes=self.bus.shm_bytes, shm_fallbacks=self.bus.shm_fallbacks))
            except Exception as exc:  # one bad beat must not silence the node for good
                if self.stopping.is_set():
                    return
                if not reported:
                    reported = True
                    print(f"node {self.spec.name!r}: heartbeat failed: {describe_exception(exc)}", file=sys.stderr, flush=True)

    # main thread ---------------------------------------------------------------------------
    def run(self) -> int:
        signal.signal(signal.SIGTERM, lambda *_: self.stopping.set())
        signal.signal(signal.SIGINT, lambda *_: self.stopping.set())
        # The supervisor and the recorder subscribe before any node starts: wait until this
        # session has learnt of them, so not even the first lifecycle message is lost.
        self.sink._pub(f"_lifecycle/{self.spec.name}").wait_matched(5.0)
        self.sink.lifecycle("starting")
        try:
            cls = load_component(self.spec.component)
            ex = Executor(cls, self.spec, self.mission, self.incarnation, self.sink, run_dir=self.run_dir)
            self.sink.now_ns = lambda: ex.now_ns
            ex.setup()
        except Exception as exc:
            return self._fail(f"setup failed: {describe_exception(exc)}")
        self.executor = ex
        self.sink.declare(ex.output_topics.values())
        for topic in ex.input_topics:
            self.bus.subscribe(topic, self._on_input)
        for client, target in self.spec.calls.items():
            _, reply_model = cls.clients[client]
            codec = reply_model.codec()
            self.bus.subscribe(f"{target}/reply", lambda raw, c=codec: self.sink.on_reply(raw, c))
        self.bus.subscribe("_control", self._on_control)
        self.bus.subscribe("_heartbeat/*", self._on_peer_beat)
        self.bus.subscribe("_lifecycle/*", self._on_peer_life)
        threading.Thread(target=self._heartbeat_loop, daemon=True).start()
        self.sink.lifecycle("ready")
        try:
            self._loop(ex)
            self._drain()
            if self.failure is not None:
                raise self.failure
            with self.lock:
                ex.teardown()
        except Exception as exc:
            with self.lock:
                self.accepting = False
                self.sink.trace(("fail", type(exc).__name__, "", self.incarnation, 0))
                return self._fail(describe_exception(exc))
        self.sink.flush_trace(final=True)
        self.sink.lifecycle("stopped", exit_code=0)
        self._await_consumers(ex)
        return 0

    def _loop(self, ex: Executor) -> None:
        rate = ex.node.step_rate()
        rtf = self.mission.clock.real_time_factor
        period = (1.0 / (rate * rtf)) if (rate and rtf) else 0.0
        step_index, next_step = 0, None
        while not self.stopping.is_set():
            if not (rate and self.started.is_set()):
                self.stopping.wait(0.05)
                with self.lock:
                    self.sink.flush_trace()
                continue
            now = time.monotonic()
            if next_step is None:
                next_step = now
            if now < next_step:
                self.stopping.wait(next_step - now)
                continue
            with self.lock:
                if self.failure is not None:
                    return
                ex.step(step_index)
                self.sink.flush_trace()
            step_index += 1
            next_step += period
            if period and time.monotonic() - next_step > 1.0:
                next_step = time.monotonic()  # fell far behind: don't burst to catch up

    def _drain(self) -> None:
        """Stopping: keep handling inputs until they stop coming (upstream nodes were stopped first)."""
        deadline = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() < deadline and self.failure is None:
            if time.monotonic() - self.last_input >= DRAIN_QUIET_S and self.waiting == 0 and not self.handling:
                break
            time.sleep(0.02)
        with self.lock:
            self.accepting = False

    def _fail(self, detail: str) -> int:
        print(f"node {self.spec.name!r} failed: {detail}", file=sys.stderr, flush=True)
        try:
            self.sink.flush_trace(final=False, force=True)
            self.sink.log("error", detail)
            self.sink.lifecycle("failed", detail, exit_code=1)
        except Exception:
            pass
        return 1

    def close(self) -> None:
        self.stopping.set()
        try:
            time.sleep(0.05)  # let the last runtime messages leave before the session closes
            self.bus.close()
        except Exception:
            pass


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.live")
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--node", required=True)
    p.add_argument("--namespace", required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--incarnation", type=int, default=0)
    a = p.parse_args(argv)
    runner = LiveRunner(a.run_dir, a.node, a.namespace, a.connect, a.incarnation)
    try:
        return runner.run()
    finally:
        runner.close()


if __name__ == "__main__":
    sys.exit(main())
