"""``qam run``: start every node as a process, supervise it, stop everything cleanly.

Order of a run: router → recorder (ready) → nodes (all ready) → ``start`` → supervise → stop the
clock, then the rest in data-flow order (each node handles what is still arriving and waits until
its consumers and the recorder have its last messages) → recorder finishes the file. How children are started
(environment, no orphans) is ``runtime.processes``.
"""
from __future__ import annotations

import collections
import json
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

from runtime.bus import Bus, RawMessage, resolve_endpoints, router_config
from runtime.console import Console
from runtime.processes import Child, spawn, stop_layers
from runtime.executor import clock_topic
from schemas.header import Header
from schemas.mission import Mission, NodeSpec
from schemas.std import Clock, Control, Heartbeat, Lifecycle, Log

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
        self.children: dict[str, Child] = {}
        self.only = set(only) if only else None
        self.remote = [n.name for n in mission.nodes if n.host != host and self._launched_anywhere(n.name)]
        self.heard: dict[str, float] = {}
        self.remote_ready: set[str] = set()
        self.done: dict[str, str] = {}
        self.sim_time_ns = 0
        self.recorded = 0
        self.stop_reason: str | None = None
        self.failure: str | None = None
        self.signal_count = 0
        self.events: collections.deque = collections.deque()
        self.lock = threading.Lock()
        # a joining launcher runs its own loopback router, linked to the primary: its nodes talk to it
        # (so supervision stays local) and it routes everything else to and from the primary
        self.listen = resolve_endpoints(mission.bus.listen if self.primary else ["tcp/127.0.0.1:0"])
        self.node_connect = self.listen[:1] + list(mission.bus.connect)

    def _launched_anywhere(self, name: str) -> bool:
        return self.only is None or name in self.only

    def _launch_here(self, spec: NodeSpec) -> bool:
        return spec.host == self.host and self._launched_anywhere(spec.name)

    # --- bus -------------------------------------------------------------------------------
    def _check_primary_reachable(self, patience_s: float | None = None) -> None:
        """A joining launcher without its primary would wait forever: fail instead."""
        deadline = time.monotonic() + (self.mission.ready_timeout_s if patience_s is None else patience_s)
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
                        raise _Abort(f"cannot reach the primary launcher at {ep} ({exc.strerror or exc}); "
                                     f"start it first: qam run MISSION --namespace NS") from None
                    time.sleep(0.2)

    def _open_bus(self) -> None:
        connect = list(self.mission.bus.connect) + self.join
        self.bus = Bus.open(router_config(self.listen, connect, self.mission.bus.shared_memory), self.namespace)
        self.bus.subscribe("_lifecycle/*", self._on_lifecycle)
        self.bus.subscribe("_heartbeat/*", self._on_heartbeat)
        self.bus.subscribe("_log/*", self._on_log)
        self.clock_codec = Clock.codec()
        self.bus.subscribe(clock_topic(self.mission), self._on_clock)
        self.control = self.bus.publisher("_control")
        self.life_pub = self.bus.publisher("_lifecycle/runtime")
        self._seq = {"_control": 0, "_lifecycle/runtime": 0}

    def _send(self, pub, msg) -> None:
        topic = pub.topic
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        msg.header = Header(stamp_ns=self.sim_time_ns, seq=seq, source="runtime")
        pub.put(type(msg).codec().encode(msg))

    def _announce(self, node: str, state: str, detail: str = "", exit_code: int | None = None, incarnation: int = 0) -> None:
        self._send(self.life_pub, Lifecycle(node=node, state=state, detail=detail, exit_code=exit_code,
                                            incarnation=incarnation))

    def _on_lifecycle(self, raw: RawMessage) -> None:
        try:
            ev = Lifecycle.codec().decode(raw.payload)
        except Exception:
            return
        if raw.topic != "_lifecycle/runtime":
            with self.lock:
                self.events.append(ev)

    def _on_heartbeat(self, raw: RawMessage) -> None:
        name = raw.topic.split("/", 1)[1]
        self.heard[name] = time.monotonic()
        if name == "recorder":
            try:
                hb = Heartbeat.codec().decode(raw.payload)
                self.recorded = sum(hb.received.values())
            except Exception:
                pass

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

    # --- processes -------------------------------------------------------------------------
    def _pump(self, child: Child, stream, is_stdout: bool) -> None:
        for line in iter(stream.readline, b""):
            text = line.decode(errors="replace").rstrip()
            child.output.append(text)
            if is_stdout:
                child.stdout_lines.append(text)
            if not (is_stdout and child.name == "recorder"):
                self.console.child_output(child.name, text)
        stream.close()

    def _start(self, child: Child) -> None:
        if child.spec is None:
            args = ["-m", "runtime.recorder", "--run-dir", str(self.run_dir), "--namespace", self.namespace,
                    "--output", str(self.run_dir / "recording.mcap")]
            connect = self.node_connect
        else:
            args = ["-m", "runtime.live", "--run-dir", str(self.run_dir), "--node", child.name,
                    "--namespace", self.namespace, "--incarnation", str(child.incarnation)]
            connect = child.spec.connect or self.node_connect
        for ep in connect:
            args += ["--connect", ep]
        child.proc = spawn(args)
        child.ready, child.state = False, "starting"
        child.last_heartbeat = time.monotonic()
        for stream, is_out in ((child.proc.stdout, True), (child.proc.stderr, False)):
            threading.Thread(target=self._pump, args=(child, stream, is_out), daemon=True).start()

    def _wait_ready(self, names: list[str], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            self._process_events()
            pending = [n for n in names if not self._is_ready(n)]
            if not pending:
                return
            for n in pending:
                c = self.children.get(n)
                if c and c.proc and c.proc.poll() is not None:
                    raise _Abort(f"node {n!r} exited during start-up (code {c.proc.returncode}): {self._error_of(c)}")
            if self.stop_reason:
                raise _Abort(None)
            if time.monotonic() > deadline:
                raise _Abort(f"not ready after {timeout:.0f} s: {', '.join(pending)}"
                             + ("" if not any(p in self.remote for p in pending) else
                                " (remote nodes are started by `qam run --host NAME --join ENDPOINT`)"))
            time.sleep(0.02)

    def _is_ready(self, name: str) -> bool:
        c = self.children.get(name)
        return c.ready if c else name in self.remote_ready

    def _error_of(self, c: Child) -> str:
        if c.last_error:
            return c.last_error
        lines = [line for line in c.output if line.strip()]
        return lines[-1] if lines else "no error message"

    def _process_events(self) -> None:
        with self.lock:
            events, self.events = list(self.events), collections.deque()
        for ev in events:
            c = self.children.get(ev.node)
            if c is None:
                if ev.node in self.remote:
                    if ev.state == "ready":
                        self.remote_ready.add(ev.node)
                    if ev.state == "done":
                        self.done[ev.node] = ev.detail
                    if ev.state == "failed" and self.primary:
                        self.failure = f"remote node {ev.node!r} failed: {ev.detail}"
                continue
            if ev.incarnation != c.incarnation:
                continue
            c.state = ev.state
            if ev.state == "ready":
                c.ready = True
                if c.incarnation > 0 and self.primary:
                    self._send(self.control, Control(command="start", target=c.name))
            elif ev.state == "failed":
                c.last_error = ev.detail
            elif ev.state == "done":
                self.done[c.name] = ev.detail
                self.console.info(f"{c.name}: done{': ' + ev.detail if ev.detail else ''}")

    # --- supervision -----------------------------------------------------------------------
    def _check_children(self) -> None:
        now = time.monotonic()
        for c in list(self.children.values()):
            if c.restart_at is not None:
                if now >= c.restart_at:
                    c.restart_at = None
                    c.incarnation += 1
                    self.console.warn(f"restarting {c.name} (restart {c.restarts}/{c.spec.restart.max_restarts})")
                    self._announce(c.name, "restarting", incarnation=c.incarnation)
                    self._start(c)
                continue
            if c.proc is None:
                continue
            code = c.proc.poll()
            hb = self.heard.get(c.name, c.last_heartbeat)
            if code is None and c.ready and now - max(hb, c.last_heartbeat) > self.mission.heartbeat_timeout_s:
                c.proc.kill()
                c.proc.wait()
                c.last_error = f"no heartbeat for {self.mission.heartbeat_timeout_s:g} s (hung?); killed"
                code = -9
            if code is None:
                continue
            if c.spec is None:
                self.failure = f"recorder exited unexpectedly (code {code}): {self._error_of(c)}"
                continue
            if code == 0:
                c.state, c.proc = "stopped", None
                continue
            self._on_failure(c, code)

    def _on_failure(self, c: Child, code: int) -> None:
        time.sleep(0.05)
        self._process_events()
        err = self._error_of(c)
        c.proc = None
        policy = c.spec.restart
        if policy.policy == "on-failure" and c.restarts < policy.max_restarts:
            c.restarts += 1
            delay = policy.backoff_s * (2 ** (c.restarts - 1))
            c.restart_at = time.monotonic() + delay
            c.state = "restarting"
            self.console.warn(f"node {c.name!r} failed (code {code}): {err}; restarting in {delay:g} s")
            return
        extra = f" after {c.restarts} restart(s)" if c.restarts else ""
        self.failure = f"node {c.name!r} failed{extra} (exit code {code}): {err}"
        self._announce(c.name, "aborted", detail=err, exit_code=code, incarnation=c.incarnation)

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
                self.failure = (f"lost the primary launcher at {', '.join(self.join)} "
                                f"(no link for {self.mission.heartbeat_timeout_s:g} s)")
                return "failure"
        ends = set(self.mission.stop_when) | ({self.mission.clock_node} if self.mission.duration_s else set())
        finished = ends & set(self.done)
        if finished:
            return f"{sorted(finished)[0]} done: {self.done[sorted(finished)[0]]}"
        if self.mission.duration_s and self.sim_time_ns >= self.mission.duration_s * 1e9:
            return f"sim time reached {self.mission.duration_s:g} s"
        return None

    def _stop_order(self) -> list[list[str]]:
        return stop_layers(self.mission, [n.name for n in self.mission.nodes if n.name in self.children])

    def _stop_children(self, names: list[str], grace: float) -> None:
        for n in names:
            c = self.children[n]
            c.restart_at = None
            if c.proc and c.proc.poll() is None:
                if c.spec is not None and self.primary:
                    self._send(self.control, Control(command="stop", target=n))
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for n in names:
            c = self.children[n]
            if c.proc is None:
                continue
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.console.warn(f"{n} did not stop within {grace:g} s; killing it")
                c.proc.kill()
                c.proc.wait()

    def _on_signal(self, signum, _frame) -> None:
        self.signal_count += 1
        self.stop_reason = f"stopped by {signal.Signals(signum).name}"
        self.exit_signal = signum
        if self.signal_count >= 3:
            for c in self.children.values():
                if c.proc and c.proc.poll() is None and c.spec is not None:
                    c.proc.kill()

    # --- the run ---------------------------------------------------------------------------
    def run(self) -> int:
        self.exit_signal = None
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        started = time.monotonic()
        try:
            if not self.primary:
                self._check_primary_reachable()
            self._open_bus()
            if self.primary and self.mission.recorder.enabled:
                self.children["recorder"] = Child("recorder", None)
                self._start(self.children["recorder"])
                self._wait_ready(["recorder"], self.mission.ready_timeout_s)
            if self.primary and self.rerun:
                self._start_viewer()
            for spec in self.mission.nodes:
                if self._launch_here(spec):
                    self.children[spec.name] = Child(spec.name, spec)
                    self._start(self.children[spec.name])
            self.console.info(f"run {self.namespace}: {len(self.children) - ('recorder' in self.children)} node(s)"
                              f" on host {self.host!r}; bus {', '.join(self.listen or self.join)}")
            waiting = [n.name for n in self.mission.nodes if self._launched_anywhere(n.name)] if self.primary else [
                n for n in self.children if n != "recorder"]
            self._wait_ready(waiting, self.mission.ready_timeout_s)
            if self.primary:
                time.sleep(0.2)  # let subscriptions propagate to every peer before sources start
                self._send(self.control, Control(command="start"))
                self._announce("runtime", "running")
            reason = self._supervise()
        except _Abort as abort:
            self.failure = self.failure or abort.message
            reason = "failure" if abort.message else (self.stop_reason or "stopped")
        finally:
            self._shutdown()
            for s, h in old.items():
                signal.signal(s, h)
        wall = time.monotonic() - started
        return self._report(reason, wall)

    def _supervise(self) -> str:
        while True:
            self._process_events()
            self._check_children()
            reason = self._should_stop()
            if reason:
                return reason
            self.console.status(self.sim_time_ns, self.recorded, {n: c.state for n, c in self.children.items()})
            time.sleep(0.05)

    def _start_viewer(self) -> None:
        c = Child("viewer", None)
        args = ["-m", "runtime.viewer", "--live", "--namespace", self.namespace, "--run-dir", str(self.run_dir),
                "--mode", self.rerun]
        for ep in self.node_connect:
            args += ["--connect", ep]
        c.proc = spawn(args)
        for stream, is_out in ((c.proc.stdout, True), (c.proc.stderr, False)):
            threading.Thread(target=self._pump, args=(c, stream, is_out), daemon=True).start()
        self.viewer = c

    def _shutdown(self) -> None:
        self.console.stop_status()
        try:
            if self.primary and hasattr(self, "life_pub"):
                self._announce("runtime", "stopping", detail=self.failure or self.stop_reason or "")
            # nodes stay until their consumers and the recorder have their last messages (live._await_consumers)
            grace = STOP_GRACE_S + (self.mission.recorder.drain_timeout_s if self.mission.recorder.enabled else 0)
            for layer in self._stop_order():
                self._stop_children(layer, grace)
            self._process_events()
            if self.primary and hasattr(self, "life_pub"):
                self._announce("runtime", "failed" if self.failure else "stopped",
                               detail=self.failure or self.stop_reason or "")
            viewer = getattr(self, "viewer", None)
            if viewer and viewer.proc and viewer.proc.poll() is None:
                viewer.proc.send_signal(signal.SIGTERM)
                try:
                    viewer.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    viewer.proc.kill()
            if "recorder" in self.children:
                self._stop_children(["recorder"], RECORDER_GRACE_S)
        finally:
            for c in self.children.values():
                if c.proc and c.proc.poll() is None:
                    c.proc.kill()
            if hasattr(self, "bus"):
                self.bus.close()

    def _report(self, reason: str, wall: float) -> int:
        rec = self.children.get("recorder")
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


class _Abort(Exception):
    def __init__(self, message: str | None):
        super().__init__(message or "")
        self.message = message
