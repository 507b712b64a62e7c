"""``qam run``: start every node as a process, supervise it, stop everything cleanly.

Order of a run: router → recorder (ready) → nodes (all ready) → ``start`` → supervise → stop the
clock, then the rest in data-flow order (each node handles what is still arriving and waits until
its consumers and the recorder have its last messages) → recorder finishes the file. The child
processes themselves (spawning, restarts, heartbeats) are ``runtime.children``; in lockstep the
schedule of every step is ``runtime.lockstep``.
"""
from __future__ import annotations

import json
import signal
import socket
import threading
import time
from pathlib import Path

from runtime.bus import Bus, RawMessage, resolve_endpoints, router_config
from runtime.children import Abort, Children
from runtime.console import Console
from runtime.executor import clock_topic
from runtime.lockstep import Sequencer
from runtime.processes import Child, stop_layers
from schemas.header import Header
from schemas.mission import Mission, NodeSpec
from schemas.std import Clock, Control, Lifecycle, Log

STOP_GRACE_S = 8.0
RECORDER_GRACE_S = 30.0


class Supervisor:
    def __init__(self, mission: Mission, run_dir: Path, namespace: str, *, host: str = "local",
                 join: list[str] | None = None, console: Console | None = None, rerun: str | None = None,
                 only: list[str] | None = None):
        self.mission, self.run_dir, self.namespace = mission, run_dir, namespace
        self.host = host
        self.primary = not join
        self._primary_seen = time.monotonic()
        self.join = join or []
        self.console = console or Console()
        self.rerun = rerun
        self.only = set(only) if only else None
        self.sim_time_ns = 0
        self.stop_reason: str | None = None
        self.signal_count = 0
        self.exit_signal = None
        self.sequencer: Sequencer | None = None
        self.viewer: Child | None = None
        self.kids: Children | None = None
        # a joining launcher runs its own loopback router, linked to the primary: its nodes talk to it
        # (so supervision stays local) and it routes everything else to and from the primary
        self.listen = resolve_endpoints(mission.bus.listen if self.primary else ["tcp/127.0.0.1:0"])
        self.node_connect = self.listen[:1] + list(mission.bus.connect)

    def _launched_anywhere(self, name: str) -> bool:
        return self.only is None or name in self.only

    def _launch_here(self, spec: NodeSpec) -> bool:
        return spec.host == self.host and self._launched_anywhere(spec.name)

    @property
    def failure(self) -> str | None:
        return self.kids.failure if self.kids else None

    # --- bus -------------------------------------------------------------------------------
    def _check_primary_reachable(self) -> None:
        """A joining launcher without its primary would wait forever: fail instead."""
        deadline = time.monotonic() + self.mission.ready_timeout_s
        for ep in self.join:
            proto, addr = ep.split("/", 1)
            if proto not in ("tcp", "tls", "quic", "udp"):
                continue
            host, port = addr.rsplit(":", 1)
            while True:
                try:
                    socket.create_connection((host.strip("[]"), int(port)), timeout=1.0).close()
                    break
                except OSError as exc:
                    if time.monotonic() > deadline:
                        raise Abort(f"cannot reach the primary launcher at {ep} ({exc.strerror or exc}); "
                                    f"start it first: qam run MISSION --namespace NS") from None
                    time.sleep(0.2)

    def _open_bus(self) -> None:
        connect = list(self.mission.bus.connect) + self.join
        self.last_lifecycle: dict[str, RawMessage] = {}  # node -> its last lifecycle event (zenoh threads)
        self.last_lifecycle_lock = threading.Lock()
        self.bus = Bus.open(router_config(self.listen, connect, self.mission.bus.shared_memory), self.namespace)
        self.bus.subscribe("_lifecycle/*", self._on_lifecycle)
        self.bus.queryable("_lifecycle/*", self._last_lifecycle)
        self.bus.subscribe("_heartbeat/*", self.kids.on_heartbeat)
        self.bus.subscribe("_log/*", self._on_log)
        self.clock_codec = Clock.codec()
        self.bus.subscribe(clock_topic(self.mission), self._on_clock)
        self.control = self.bus.publisher("_control")
        self.life_pub = self.bus.publisher("_lifecycle/runtime")
        self._seq = {"_control": 0, "_lifecycle/runtime": 0}

    def _on_lifecycle(self, raw: RawMessage) -> None:
        try:
            ev = Lifecycle.codec().decode(raw.payload)
        except Exception:
            return
        with self.last_lifecycle_lock:
            self.last_lifecycle[ev.node] = RawMessage(f"_lifecycle/{ev.node}", raw.payload)
        self.kids.on_lifecycle(raw.topic, ev)

    def _last_lifecycle(self, topic: str) -> RawMessage | list[RawMessage] | None:
        """A get on ``_lifecycle/<node>`` answers the last lifecycle event about that node, so a
        peer that joins late (``qam status``, a viewer, a test) learns where the run is, as a ROS 2
        lifecycle node's get_state would tell it; a published event is not repeated. A get on
        ``_lifecycle/*`` answers every node's, each under its own topic."""
        node = topic.split("/", 1)[1]
        with self.last_lifecycle_lock:
            if "*" in node:
                return [self.last_lifecycle[n] for n in sorted(self.last_lifecycle)]
            return self.last_lifecycle.get(node)

    def _send(self, pub, msg) -> None:
        topic = pub.topic
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        msg.header = Header(stamp_ns=self.sim_time_ns, seq=seq, source="runtime")
        pub.put(type(msg).codec().encode(msg))

    def _announce(self, node: str, state: str, detail: str = "", exit_code: int | None = None, incarnation: int = 0) -> None:
        if hasattr(self, "life_pub"):
            self._send(self.life_pub, Lifecycle(node=node, state=state, detail=detail, exit_code=exit_code,
                                                incarnation=incarnation))

    def _on_log(self, raw: RawMessage) -> None:
        try:
            log = Log.codec().decode(raw.payload)
        except Exception:
            return
        self.console.node_log(log.node, log.level, log.message)

    def _on_clock(self, raw: RawMessage) -> None:
        try:
            stamp = self.clock_codec.decode_header(raw.payload).stamp_ns
        except Exception:
            return
        self.sim_time_ns = max(self.sim_time_ns, stamp)

    def _restarted(self, node: str) -> None:
        """A restarted node is ready: free-running it starts now; in lockstep the sequencer starts it."""
        if self.sequencer is None:
            self._send(self.control, Control(command="start", target=node))

    # --- supervision -----------------------------------------------------------------------
    def _should_stop(self) -> str | None:
        if self.failure:
            return "failure"
        if self.stop_reason:
            return self.stop_reason
        if not self.primary:
            # zenoh's own view: is our router still linked to another router (the primary's)?
            now = time.monotonic()
            if list(self.bus.session.info.routers_zid()):
                self._primary_seen = now
            elif now - self._primary_seen > self.mission.heartbeat_timeout_s:
                self.kids.failure = (f"lost the primary launcher at {', '.join(self.join)} "
                                     f"(no link for {self.mission.heartbeat_timeout_s:g} s)")
                return "failure"
        if self.sequencer is not None:  # lockstep: the sequencer ends the run between two steps
            return self.sequencer.reason if self.sequencer.finished.is_set() else None
        ends = set(self.mission.stop_when) | ({self.mission.clock_node} if self.mission.duration_s else set())
        finished = ends & set(self.kids.done)
        if finished:
            return f"{sorted(finished)[0]} done: {self.kids.done[sorted(finished)[0]]}"
        if self.mission.duration_s and self.sim_time_ns >= self.mission.duration_s * 1e9:
            return f"sim time reached {self.mission.duration_s:g} s"
        return None

    def _on_signal(self, signum, _frame) -> None:
        self.signal_count += 1
        self.stop_reason = f"stopped by {signal.Signals(signum).name}"
        self.exit_signal = signum
        if self.signal_count >= 3 and self.kids:
            for c in self.kids.children.values():
                if c.proc and c.proc.poll() is None and c.spec is not None:
                    c.proc.kill()

    # --- the run ---------------------------------------------------------------------------
    def run(self) -> int:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        started = time.monotonic()
        remote = [n.name for n in self.mission.nodes if n.host != self.host and self._launched_anywhere(n.name)]
        self.kids = Children(self.mission, self.run_dir, self.namespace, self.node_connect, self.console, remote,
                             self.primary, self._announce, self._restarted)
        try:
            if not self.primary:
                self._check_primary_reachable()
            self._open_bus()
            kids = self.kids
            if self.primary and self.mission.recorder.enabled:
                kids.start(Child("recorder", None))
                kids.wait_ready(["recorder"], self.mission.ready_timeout_s, lambda: bool(self.stop_reason))
            if self.primary and self.rerun:
                self.viewer = kids.start_viewer(self.rerun)
            for spec in self.mission.nodes:
                if self._launch_here(spec):
                    kids.start(Child(spec.name, spec))
            nodes = [c for c in kids.children if c != "recorder"]
            self.console.info(f"run {self.namespace}: {len(nodes)} node(s) on host {self.host!r}; bus "
                              f"{', '.join(self.listen or self.join)}" + ("; lockstep" if self.mission.clock.lockstep else ""))
            everyone = [n.name for n in self.mission.nodes if self._launched_anywhere(n.name)]
            kids.wait_ready(everyone if self.primary else nodes, self.mission.ready_timeout_s,
                            lambda: bool(self.stop_reason))
            if self.primary:
                time.sleep(0.2)  # let subscriptions propagate to every peer before sources start
                if self.mission.clock.lockstep:
                    self.sequencer = Sequencer(self.mission, self.bus, everyone, kids.alive, self.console.warn,
                                               kids.coming_back)
                    self.sequencer.start()
                self._send(self.control, Control(command="start"))
                self._announce("runtime", "running")
            reason = self._supervise()
        except Abort as abort:
            self.kids.failure = self.kids.failure or abort.message
            reason = "failure" if abort.message else (self.stop_reason or "stopped")
        finally:
            self._shutdown()
            for s, h in old.items():
                signal.signal(s, h)
        return self._report(reason, time.monotonic() - started)

    def _supervise(self) -> str:
        while True:
            self.kids.process_events()
            self.kids.check()
            reason = self._should_stop()
            if reason:
                return reason
            if self.sequencer is not None:
                self.sim_time_ns = max(self.sim_time_ns, self.sequencer.sim_time_ns)
            self.console.status(self.sim_time_ns, self.kids.recorded,
                                {n: c.state for n, c in self.kids.children.items()})
            time.sleep(0.05)

    def _shutdown(self) -> None:
        self.console.stop_status()
        kids = self.kids
        try:
            if self.sequencer is not None:
                self.sequencer.stop_request.set()
                self.sequencer.join(timeout=10)
            if self.primary:
                self._announce("runtime", "stopping", detail=self.failure or self.stop_reason or "")
            # nodes stay until their consumers and the recorder have their last messages (runtime.peers)
            grace = STOP_GRACE_S + (self.mission.recorder.drain_timeout_s if self.mission.recorder.enabled else 0)
            send_stop = (lambda n: self._send(self.control, Control(command="stop", target=n))) \
                if self.primary and hasattr(self, "control") else None
            names = [n.name for n in self.mission.nodes if n.name in kids.children]
            for layer in stop_layers(self.mission, names):
                kids.stop(layer, grace, send_stop)
            kids.process_events()
            if self.primary:
                self._announce("runtime", "failed" if self.failure else "stopped",
                               detail=self.failure or self.stop_reason or "")
            if self.viewer and self.viewer.proc and self.viewer.proc.poll() is None:
                self.viewer.proc.send_signal(signal.SIGTERM)
                try:
                    self.viewer.proc.wait(timeout=10)
                except Exception:
                    self.viewer.proc.kill()
            if "recorder" in kids.children:
                kids.stop(["recorder"], RECORDER_GRACE_S, None)
        finally:
            kids.kill_all()
            if hasattr(self, "bus"):
                self.bus.close()

    def _report(self, reason: str, wall: float) -> int:
        rec = self.kids.children.get("recorder")
        summary = {}
        if rec:
            time.sleep(0.05)
            for line in reversed(rec.stdout_lines):
                try:
                    summary = json.loads(line)
                    break
                except ValueError:
                    continue
        if summary:
            self.console.info(f"recording: {summary['path']} ({summary['messages']} messages, "
                              f"{summary['bytes'] / 1e6:.1f} MB)")
        if self.failure:
            self.console.error(f"mission {self.mission.name!r} aborted: {self.failure}")
            return 1
        self.console.info(f"mission {self.mission.name!r} ended: {reason} "
                          f"(sim {self.sim_time_ns / 1e9:.2f} s, wall {wall:.1f} s)")
        if self.exit_signal is not None:
            return 128 + int(self.exit_signal)
        return 0
