"""A node's OS process when live: ``python -m runtime.live --run-dir D --node NAME ...``.

Handlers run one at a time. An ``all`` input (the default) is handled right on the zenoh callback
thread that delivered it, under the node's lock (no hand-off to another thread: that wake-up was
most of the bus latency, see bench/bus.py), so a slow handler holds up its own input's delivery,
which is the back-pressure BLOCK wants. A ``latest`` input is left in a mailbox and handled by the
main thread, newest first, skipping what it had no time for (``runtime.mailbox``). Steps and timers
take the same lock on the main thread, so a component never needs locks of its own. In lockstep
the launcher's sequencer says what to handle, in which order (``runtime.lockstep``). Sources step
at their rate scaled by the mission's real-time factor, once the supervisor says ``start``. The
consumption trace records the order in which the lock was won and is published in batches (and
always before exiting), so ``qam replay --verify`` can feed a fresh process the same events.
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
from runtime.executor import Executor, describe_exception, queue_policy
from runtime.lockstep import StepGate
from runtime.mailbox import Mailbox
from runtime.mission import load_component, parse_mission
from runtime.peers import PeerWatch
from runtime.sink import LiveSink
from schemas.std import Control, Heartbeat, StepGrant

HEARTBEAT_PERIOD_S = 0.5
DRAIN_QUIET_S = 0.2
DRAIN_MAX_S = 60.0  # a node behind its inputs (back-pressure) catches up before it stops


class LiveRunner:
    def __init__(self, run_dir: Path, node: str, namespace: str, connect: list[str], incarnation: int):
        mission = parse_mission((run_dir / "mission.yaml").read_text(), str(run_dir / "mission.yaml"))
        self.run_dir = run_dir
        self.mission, self.spec = mission, mission.node(node)
        self.bus = Bus.open(peer_config(self.spec.connect or connect, mission.bus.shared_memory), namespace,
                            mission.bus.shm_pool_bytes)
        self.bus.inject_drops(node)  # QAM_FAULT_DROP (tests): a transport that loses messages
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
        self.peers = PeerWatch(mission, node, incarnation)
        self.mailbox = Mailbox()
        self.gate: StepGate | None = None
        self._steps_taken = 0
        self.served: set[str] = set()  # service request topics (answered as they come, lockstep or not)
        self.executor: Executor | None = None

    # zenoh threads ------------------------------------------------------------------------
    def _on_input(self, raw: RawMessage) -> None:
        self.last_input = time.monotonic()
        if self.gate is not None and raw.topic not in self.served:
            self.gate.put(raw)  # lockstep: handled when the sequencer says so
            return
        if self.mailbox.handles(raw.topic):
            self.mailbox.put(raw)  # 'latest': the main thread takes the newest
            return
        if not self.lock.acquire(blocking=False):  # busy: count who waits (the heartbeat's queue depth)
            with self._count_lock:
                self.waiting += 1
            self.lock.acquire()
            with self._count_lock:
                self.waiting -= 1
        try:
            self._handle(raw)
        finally:
            self.lock.release()

    def _handle(self, raw: RawMessage) -> None:
        """Under the lock: one input through the executor (a failure ends the node)."""
        try:
            if not self.accepting or self.failure is not None:
                return
            self.handling = True
            if not self.executor.started and self.gate is None:
                self.executor.start()  # inputs may arrive just before our own 'start'
            self.executor.handle(raw)
            self.sink.flush_trace()
        except BaseException as exc:  # the node failed: the main thread reports it
            self.failure = exc
            self.stopping.set()
        finally:
            # a handler held up by back-pressure is activity too: draining must not stop behind it
            self.handling = False
            self.last_input = time.monotonic()

    def _on_control(self, raw: RawMessage) -> None:
        try:
            ctl = Control.codec().decode(raw.payload)
        except Exception:
            return
        if ctl.target not in ("*", self.spec.name):
            return
        if ctl.command == "start":
            self.started.set()
            self.mailbox.ready.set()  # wake the main thread
        elif ctl.command == "stop":
            self.stopping.set()

    def _heartbeat_loop(self) -> None:
        reported = False
        while not self.stopping.wait(HEARTBEAT_PERIOD_S):
            ex = self.executor
            if ex is None:
                continue
            try:
                self.sink.internal(f"_heartbeat/{self.spec.name}", Heartbeat(
                    node=self.spec.name, incarnation=self.incarnation, pid=os.getpid(),
                    received=dict(ex.received), dropped=dict(ex.dropped), skipped=dict(self.mailbox.skipped),
                    published=dict(ex.published), queue_depth=self.waiting, sim_time_ns=ex.now_ns,
                    seen_seq=dict(ex.seen_seq), shm_bytes=self.bus.shm_bytes, shm_fallbacks=self.bus.shm_fallbacks))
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
        self._subscribe(cls, ex)
        threading.Thread(target=self._heartbeat_loop, daemon=True).start()
        self.sink.lifecycle("ready")
        try:
            if self.gate is not None:
                self._lockstep_loop(ex)
            else:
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
        sent = {**ex._seq, **{t: n for t, n in self.sink._internal_seq.items() if not t.startswith("_heartbeat/")}}
        self.peers.await_consumers(sent)
        return 0

    def _subscribe(self, cls, ex: Executor) -> None:
        codecs = {topic: item.model.codec() for topic, item in ex.wiring.items()}
        self.served = {topic for topic, item in ex.wiring.items() if item.kind == "service"}
        self.sink.declare(ex.output_topics.values())
        if self.mission.clock.lockstep:
            self.gate = StepGate(self.bus, self.spec.name, self.incarnation, codecs,
                                 log=self.sink.log, producer_alive=self.peers.producer_alive)
            self.sink.kept = self.gate.outbox.keep  # for a consumer whose copy is lost on the way
            ex.emitted = []  # the acks report what went out, in order
        else:
            latest: dict[str, list[str]] = {}
            for topic, item in ex.wiring.items():
                if item.kind != "service" and queue_policy(cls, self.spec, item) == "latest":
                    latest.setdefault(item.base, []).append(topic)
            for name, topics in latest.items():
                manifest = next((t for t in topics if ex.wiring[t].kind == "manifest"), None)
                self.mailbox.add_input(name, topics, codecs, manifest)
        for topic in ex.input_topics:
            self.bus.subscribe(topic, self._on_input)
        for client, target in self.spec.calls.items():
            _, reply_model = cls.clients[client]
            codec = reply_model.codec()
            self.bus.subscribe(f"{target}/reply", lambda raw, c=codec: self.sink.on_reply(raw, c))
        self.bus.subscribe("_control", self._on_control)
        self.bus.subscribe("_heartbeat/*", self.peers.on_beat)
        self.bus.subscribe("_lifecycle/*", self.peers.on_life)

    def _take_mail(self, ex: Executor) -> None:
        for raw in self.mailbox.take():
            with self.lock:
                self._handle(raw)
                if self.failure is not None:
                    return

    def _loop(self, ex: Executor) -> None:
        rate = ex.node.step_rate()
        rtf = self.mission.clock.real_time_factor
        period = (1.0 / (rate * rtf)) if (rate and rtf) else 0.0
        step_index, next_step = 0, None
        while not self.stopping.is_set():
            if not self.started.is_set():
                self.mailbox.ready.wait(0.05)
                continue
            if not ex.started:
                with self.lock:
                    if not ex.started:
                        ex.start()
                    self.sink.flush_trace()
            self._take_mail(ex)
            if self.failure is not None:
                return
            if not rate:
                self.mailbox.ready.wait(0.05)
                with self.lock:
                    self.sink.flush_trace()
                continue
            now = time.monotonic()
            if next_step is None:
                next_step = now
            if now < next_step:
                self.mailbox.ready.wait(next_step - now)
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

    def _lockstep_loop(self, ex: Executor) -> None:
        while not self.stopping.is_set():
            grant = self.gate.next_grant(0.05)
            if grant is None:
                with self.lock:
                    self.sink.flush_trace()
                continue
            with self.lock:
                self._granted(ex, grant)
                self.sink.flush_trace()
            if self.failure is not None:
                return
            self.gate.ack(grant, ex.emitted, ex.now_ns, self.sink.done_detail is not None, self._steps_taken)

    def _granted(self, ex: Executor, grant: StepGrant) -> None:
        self._steps_taken = 0
        try:
            if grant.kind == "start":
                ex.start()
            elif grant.kind == "step":
                consumed = set(grant.consumed)
                for k in range(grant.max_steps):
                    first = len(ex.emitted)
                    ex.step(grant.step + k)
                    self._steps_taken += 1
                    if self.sink.done_detail is not None or any(t in consumed for t, _ in ex.emitted[first:]):
                        break
            else:
                for mid in grant.deliveries:
                    raw = self.gate.take(tuple(mid), self.stopping)
                    if raw is None:
                        continue  # stopping, or its producer died with it (the gate said which)
                    ex.handle(raw)
        except BaseException as exc:
            self.failure = exc
            self.stopping.set()

    def _drain(self) -> None:
        """Stopping: keep handling inputs until they stop coming (upstream nodes were stopped first)."""
        deadline = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() < deadline and self.failure is None:
            if self.gate is None and self.started.is_set():
                self._take_mail(self.executor)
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
