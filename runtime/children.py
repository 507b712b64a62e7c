"""The launcher's child processes: starting them, hearing them, restarting or giving up on them.

A :class:`Children` owns the node (and recorder) processes of one launcher: it spawns them
(``runtime.processes``), pumps their output to the console, turns their lifecycle messages into
states (ready, done, failed), kills a node whose heartbeats stop, applies each node's restart
policy, and stops them in order. The supervisor decides *when*; this decides *how*.
"""
from __future__ import annotations

import collections
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

from runtime.bus import RawMessage
from runtime.console import Console
from runtime.processes import Child, spawn
from schemas.mission import Mission
from schemas.std import Heartbeat, Lifecycle


class Abort(Exception):
    """Ends the run at once: ``message`` is the failure (None: stopped by the user)."""

    def __init__(self, message: str | None):
        super().__init__(message or "")
        self.message = message


BUSY_SHARE = 0.1  # of a core: a node waiting forever uses none; one computing on a saturated machine
# (15 nodes and a test run on 2 cores) may get little more than this, and a quarter killed such a one


def busy_share() -> float:
    """``BUSY_SHARE``, less on a machine with more runnable processes than cores (its load average):
    three missions started at once on 2 cores gave the sim and the mapper 0.04 of a core each while
    they set up, and the start was aborted as stuck. Never below a tenth of it: a process waiting
    forever wakes for a few timers (~0.001 of a core)."""
    cores, load = os.cpu_count() or 1, os.getloadavg()[0]
    return BUSY_SHARE * max(0.1, min(1.0, cores / load)) if load > 0 else BUSY_SHARE


def _computed(before: float | None, now: float | None, window_s: float) -> bool:
    """The process used at least ``busy_share()`` of a core over the window: busy, not hung."""
    return before is not None and now is not None and now - before >= busy_share() * window_s


def _cpu_seconds(c: Child) -> float | None:
    import psutil

    try:
        t = psutil.Process(c.proc.pid).cpu_times()
    except (psutil.Error, AttributeError):
        return None
    return t.user + t.system


class Children:
    def __init__(self, mission: Mission, run_dir: Path, namespace: str, connect: list[str], console: Console,
                 remote: list[str], primary: bool, announce: Callable, restarted: Callable[[str], None]):
        self.mission, self.run_dir, self.namespace, self.connect = mission, run_dir, namespace, connect
        self.console, self.remote, self.primary = console, remote, primary
        self.announce, self.restarted = announce, restarted
        self.children: dict[str, Child] = {}
        self.heard: dict[str, float] = {}
        self.remote_ready: set[str] = set()
        self.done: dict[str, str] = {}
        self.failure: str | None = None
        self.recorded = 0
        self.events: collections.deque = collections.deque()
        self.lock = threading.Lock()

    # --- hearing them (zenoh threads) ------------------------------------------------------
    def on_lifecycle(self, topic: str, ev: Lifecycle) -> None:
        """A lifecycle event heard on ``topic`` (the supervisor decodes it); the runtime's own are not news."""
        if topic != "_lifecycle/runtime":
            with self.lock:
                self.events.append(ev)

    def on_heartbeat(self, raw: RawMessage) -> None:
        name = raw.topic.split("/", 1)[1]
        self.heard[name] = time.monotonic()
        if name == "recorder":
            try:
                self.recorded = sum(Heartbeat.codec().decode(raw.payload).received.values())
            except Exception:
                pass

    def process_events(self) -> None:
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
            c.last_heartbeat = time.monotonic()  # a lifecycle is a sign of life (a long setup beats only after it)
            if ev.state == "ready":
                c.ready = True
                if c.incarnation > 0 and self.primary:
                    self.restarted(c.name)
            elif ev.state == "failed":
                c.last_error = ev.detail
            elif ev.state == "done":
                self.done[c.name] = ev.detail
                self.console.info(f"{c.name}: done{': ' + ev.detail if ev.detail else ''}")

    # --- starting them ---------------------------------------------------------------------
    def _pump(self, child: Child, stream, is_stdout: bool) -> None:
        for line in iter(stream.readline, b""):
            text = line.decode(errors="replace").rstrip()
            child.output.append(text)
            if is_stdout:
                child.stdout_lines.append(text)
            if not (is_stdout and child.name == "recorder"):
                self.console.child_output(child.name, text)
        stream.close()

    def _watch_output(self, child: Child) -> None:
        for stream, is_out in ((child.proc.stdout, True), (child.proc.stderr, False)):
            threading.Thread(target=self._pump, args=(child, stream, is_out), daemon=True).start()

    def start(self, child: Child) -> None:
        if child.spec is None:
            args = ["-m", "runtime.recorder", "--run-dir", str(self.run_dir), "--namespace", self.namespace,
                    "--output", str(self.run_dir / "recording.mcap")]
            connect = self.connect
        else:
            args = ["-m", "runtime.live", "--run-dir", str(self.run_dir), "--node", child.name,
                    "--namespace", self.namespace, "--incarnation", str(child.incarnation)]
            connect = child.spec.connect or self.connect
        for ep in connect:
            args += ["--connect", ep]
        self.children[child.name] = child
        child.proc = spawn(args)
        child.ready, child.state = False, "starting"
        child.last_heartbeat = time.monotonic()
        self._watch_output(child)

    def start_viewer(self, mode: str) -> Child:
        c = Child("viewer", None)
        args = ["-m", "runtime.viewer", "--live", "--namespace", self.namespace, "--run-dir", str(self.run_dir),
                "--mode", mode]
        for ep in self.connect:
            args += ["--connect", ep]
        c.proc = spawn(args)
        self._watch_output(c)
        return c

    def is_ready(self, name: str) -> bool:
        c = self.children.get(name)
        return c.ready if c else name in self.remote_ready

    def wait_ready(self, names: list[str], timeout: float, stop_requested: Callable[[], bool]) -> None:
        """Until every node named is ready. At the deadline, while some node still setting up is
        using the CPU (a scene being generated on a loaded machine), the start gets another half of
        the timeout; when none is, the ones not ready are reported."""
        deadline = time.monotonic() + timeout
        sampled: dict[str, float | None] | None = None
        while True:
            self.process_events()
            pending = [n for n in names if not self.is_ready(n)]
            if not pending:
                return
            for n in pending:
                c = self.children.get(n)
                if c and c.proc and c.proc.poll() is not None:
                    raise Abort(f"node {n!r} exited during start-up (code {c.proc.returncode}): {self.error_of(c)}")
            if stop_requested():
                raise Abort(None)
            now = time.monotonic()
            if sampled is None and now > deadline - timeout / 2:
                sampled = {n: _cpu_seconds(self.children[n]) if n in self.children else None for n in pending}
            if now > deadline and sampled is not None and self._any_busy(pending, sampled, timeout / 2):
                self.console.info(f"still setting up, computing: {', '.join(pending)}; waiting {timeout / 2:g} s more")
                deadline, sampled = now + timeout / 2, None
            elif now > deadline:
                raise Abort(f"not ready after {timeout:.0f} s: {', '.join(pending)}"
                            + ("" if not any(p in self.remote for p in pending) else
                               " (remote nodes are started by `qam run --host NAME --join ENDPOINT`)"))
            time.sleep(0.02)

    def error_of(self, c: Child) -> str:
        if c.last_error:
            return c.last_error
        lines = [line for line in c.output if line.strip()]
        return lines[-1] if lines else "no error message"

    def alive(self, name: str) -> int | None:
        """The incarnation of a node that is up and ready, else None (starting, restarting, gone)."""
        c = self.children.get(name)
        if c is None:
            return 0 if name in self.remote_ready else None
        if c.proc is None or c.proc.poll() is not None or not c.ready or c.state in ("failed", "stopped"):
            return None
        return c.incarnation

    def coming_back(self, name: str) -> bool:
        """A node that failed and is being restarted (backing off, or starting up again), or that
        has just exited with restarts left and is not yet taken note of: in lockstep the world
        waits for it (the clock ran a short mission to its end in that gap on a loaded machine)."""
        c = self.children.get(name)
        if c is None or c.spec is None:
            return False
        if c.restart_at is not None:
            return True
        if c.proc is None:
            return False
        restarts_left = c.spec.restart.policy == "on-failure" and c.restarts < c.spec.restart.max_restarts
        if c.proc.poll() is not None or c.state == "failed":  # exited, or said it failed and is exiting
            return restarts_left  # (a loaded machine takes seconds to tear a failed node's session down)
        return c.incarnation > 0 and not c.ready

    # --- keeping them alive ----------------------------------------------------------------
    def check(self) -> None:
        now = time.monotonic()
        for c in list(self.children.values()):
            if c.restart_at is not None:
                if now >= c.restart_at:
                    c.restart_at = None
                    c.incarnation += 1
                    self.console.warn(f"restarting {c.name} (restart {c.restarts}/{c.spec.restart.max_restarts})")
                    self.announce(c.name, "restarting", incarnation=c.incarnation)
                    self.start(c)
                continue
            if c.proc is None:
                continue
            code = c.proc.poll()
            hb = self.heard.get(c.name, c.last_heartbeat)
            silent = now - max(hb, c.last_heartbeat) if code is None and c.ready else 0.0
            timeout = self.mission.heartbeat_timeout_s
            if silent <= timeout / 2:
                c.cpu_s = None
            elif c.cpu_s is None:
                c.cpu_s = _cpu_seconds(c)  # overdue: from here on, is it computing or stuck?
            if silent > timeout:
                if self._busy(c, _cpu_seconds(c), timeout):  # in a call that holds the GIL: slow, not hung
                    c.last_heartbeat, c.cpu_s = now, None
                    # said on the bus too: its peers count the supervisor's word as hearing from it, and
                    # a consumer in lockstep waits for what it owes instead of giving up on its silence
                    # (seed 11's registrar, four missions on 2 cores, silent for 300 s: the highlight
                    # skipped its defects and pointed at none)
                    self.announce(c.name, "running", detail=f"computing, no heartbeat for {silent:.0f} s",
                                  incarnation=c.incarnation)
                    continue
                c.proc.kill()
                c.proc.wait()
                c.last_error = f"no heartbeat for {self.mission.heartbeat_timeout_s:g} s (hung?); killed"
                code = -9
            if code is None:
                continue
            if c.spec is None:
                self.failure = f"recorder exited unexpectedly (code {code}): {self.error_of(c)}"
                continue
            if code == 0:
                c.state, c.proc = "stopped", None
                continue
            self._on_failure(c, code)

    def _any_busy(self, pending: list[str], sampled: dict[str, float | None], window_s: float) -> bool:
        """The pending nodes together used ``busy_share()`` of a core over the window: the start is slow,
        not stuck (a stuck one is named once the busy ones are done). Together, because fifteen
        nodes importing at once on two cores get an eighth of a core each."""
        used = 0.0
        for n in pending:
            before, now = sampled.get(n), _cpu_seconds(self.children[n]) if n in self.children else None
            if before is not None and now is not None:
                used += now - before
        return _computed(0.0, used, window_s)

    def _busy(self, c: Child, cpu: float | None, timeout: float) -> bool:
        """A node's heartbeat thread cannot beat while a long native call holds Python's lock (a
        normal estimate on millions of points, say); such a node is using the CPU, a hung one
        (deadlocked, waiting forever) is not. Busy: it used at least ``busy_share()`` of a core over the
        last half of the timeout."""
        if not _computed(c.cpu_s, cpu, timeout / 2):
            return False
        self.console.info(f"{c.name}: no heartbeat for {timeout:g} s, but computing "
                          f"({cpu - c.cpu_s:.1f} s of CPU in the last {timeout / 2:g} s); not taken for hung")
        return True

    def _on_failure(self, c: Child, code: int) -> None:
        time.sleep(0.05)
        self.process_events()
        err = self.error_of(c)
        policy = c.spec.restart
        if policy.policy == "on-failure" and c.restarts < policy.max_restarts:
            c.restarts += 1
            delay = policy.backoff_s * (2 ** (c.restarts - 1))
            c.restart_at = time.monotonic() + delay  # before the process goes: coming_back stays true
            c.state, c.proc = "restarting", None
            self.console.warn(f"node {c.name!r} failed (code {code}): {err}; restarting in {delay:g} s")
            return
        c.proc = None
        extra = f" after {c.restarts} restart(s)" if c.restarts else ""
        self.failure = f"node {c.name!r} failed{extra} (exit code {code}): {err}"
        self.announce(c.name, "aborted", detail=err, exit_code=code, incarnation=c.incarnation)

    # --- stopping them ---------------------------------------------------------------------
    def stop(self, names: list[str], grace: float, send_stop: Callable[[str], None] | None) -> None:
        for n in names:
            c = self.children[n]
            c.restart_at = None
            if c.proc and c.proc.poll() is None:
                if c.spec is not None and send_stop is not None:
                    send_stop(n)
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

    def kill_all(self) -> None:
        for c in self.children.values():
            if c.proc and c.proc.poll() is None:
                c.proc.kill()
