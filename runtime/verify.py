"""``qam replay REC --verify [NODE,…]``: prove that re-running nodes on recorded inputs reproduces them.

Each node is re-run in a fresh process (``PYTHONHASHSEED=0``, seeded rng, sim clock only) by the
same :class:`~runtime.executor.Executor` as live. Its recorded trace says which input (by topic,
source, incarnation and seq), step, reply or timeout came next; the verifier feeds exactly that.
Every event the re-run traces must equal the recorded one, and every output it publishes must be
byte-identical to the recorded message with the same identity.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from runtime.bus import RawMessage
from runtime.console import Console
from runtime.errors import QamError, RecordingError
from runtime.executor import Executor, describe_exception
from runtime.mission import load_component, parse_mission, topic_types
from runtime.recording import Recording, resolve_recording
from schemas.bulk import join_parts
from schemas.std import Trace


class Diverged(Exception):
    pass


def load_mission_of(rec: Recording):
    text = rec.attachment("mission.yaml")
    if text is None:
        raise RecordingError(f"{rec.path}: holds no mission.yaml attachment (not recorded by qam run?)")
    return parse_mission(text.decode(), f"{rec.path}!mission.yaml")


def load_traces(rec: Recording, node: str, last_log_ns: dict[int, int] | None = None) -> dict[int, list[tuple]]:
    """Trace events per incarnation, in order; raises if a batch is missing in the middle.
    ``last_log_ns``: filled with each incarnation's latest trace log time (``--rerun`` stamps the
    new trace with it)."""
    batches: dict[int, list[Trace]] = {}
    for m in rec.messages(topics=[f"_trace/{node}"]):
        t = Trace.codec().decode(m.data)
        batches.setdefault(t.incarnation, []).append(t)
        if last_log_ns is not None:
            last_log_ns[t.incarnation] = max(last_log_ns.get(t.incarnation, 0), m.log_time)
    out = {}
    for inc, bs in sorted(batches.items()):
        bs.sort(key=lambda t: t.first_index)
        events, expect = [], 0
        for t in bs:
            if t.first_index != expect:
                raise RecordingError(f"trace of {node!r} (incarnation {inc}) has a gap at event {expect}")
            events.extend(tuple(e) for e in t.events)
            expect += len(t.events)
        out[inc] = events
    return out


class LazyStore:
    """Recorded messages by identity, read in log order only as far as needed."""

    def __init__(self, rec: Recording, codecs: dict[str, object]):
        self.codecs = codecs
        self.it = rec.messages(topics=list(codecs))
        self.buf: dict[tuple, tuple[bytes, int]] = {}
        self.last_ns = 0  # the latest log time among the messages taken (``--rerun``: a new output's time)

    def take(self, topic: str, key: tuple) -> bytes | None:
        k = (topic, key)
        while k not in self.buf:
            m = next(self.it, None)
            if m is None:
                return None
            try:
                h = self.codecs[m.topic].decode_header(m.data)
            except Exception:
                continue  # a malformed sample someone put on the bus: no node consumed it
            self.buf[(m.topic, (h.source, h.incarnation, h.seq))] = (m.data, m.log_time)
        data, log_ns = self.buf.pop(k)
        self.last_ns = max(self.last_ns, log_ns)
        return data


def _first_difference(a: bytes, b: bytes) -> str:
    try:
        ja, jb = json.loads(a), json.loads(b)
    except ValueError:
        n = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        return f"bytes differ from offset {n} (recorded {len(a)} B, re-run {len(b)} B)"

    def walk(x, y, path):
        if type(x) is not type(y):
            return f"{path or '.'}: recorded {x!r} vs re-run {y!r}"
        if isinstance(x, dict):
            for k in list(x) + [k for k in y if k not in x]:
                if x.get(k, "<absent>") != y.get(k, "<absent>"):
                    return walk(x.get(k), y.get(k), f"{path}.{k}")
        elif isinstance(x, list) and len(x) == len(y):
            for i, (p, q) in enumerate(zip(x, y)):
                if p != q:
                    return walk(p, q, f"{path}[{i}]")
        return f"{path or '.'}: recorded {str(x)[:80]} vs re-run {str(y)[:80]}"

    return walk(ja, jb, "")


@dataclass
class NodeResult:
    node: str
    total: int = 0
    identical: int = 0
    first_difference: str | None = None
    error: str | None = None
    incarnations: int = 0
    events: int = 0

    @property
    def ok(self) -> bool:
        return self.error is None and self.identical == self.total


class VerifySink:
    def __init__(self, node: str, incarnation: int, events: list[tuple], store: LazyStore, result: NodeResult):
        self.node, self.incarnation, self.events, self.store, self.result = node, incarnation, events, store, result
        self.pos = 0

    def _expect(self, ev: tuple) -> None:
        rec = self.events[self.pos] if self.pos < len(self.events) else None
        if rec is None or tuple(rec) != tuple(ev):
            raise Diverged(f"event {self.pos}: re-run did {list(ev)}, recording has {list(rec) if rec else 'nothing more'}")
        self.pos += 1

    def trace(self, event) -> None:
        self._expect(tuple(event))

    def publish(self, topic: str, head: bytes, body, seq: int) -> None:
        payload = join_parts(head, body)
        self.result.total += 1
        recorded = self.store.take(topic, (self.node, self.incarnation, seq))
        where = f"{topic} seq {seq} (incarnation {self.incarnation})"
        if recorded is None:
            self._differ(f"{where}: not in the recording")
        elif recorded != payload:
            self._differ(f"{where}: {_first_difference(recorded, payload)}")
        else:
            self.result.identical += 1

    def _differ(self, text: str) -> None:
        if self.result.first_difference is None:
            self.result.first_difference = text

    def await_reply(self, client: str, reply_topic: str, reply_to: str, timeout_s: float) -> RawMessage | None:
        ev = self.events[self.pos] if self.pos < len(self.events) else None
        if ev and ev[0] == "timeout" and ev[1] == client:
            return None
        if not ev or ev[0] != "reply" or ev[1] != client:
            raise Diverged(f"event {self.pos}: re-run awaits a reply on {client!r}, recording has {list(ev) if ev else 'nothing more'}")
        data = self.store.take(reply_topic, (ev[2], ev[3], ev[4]))
        if data is None:
            raise Diverged(f"reply {list(ev)} is not in the recording")
        return RawMessage(reply_topic, data)

    def log(self, level: str, message: str) -> None:
        pass

    def done(self, detail: str) -> None:
        pass

    def input_missing(self, what: str) -> None:
        raise Diverged(f"{what} is not in the recording")

    def output_missing(self, what: str) -> None:
        raise Diverged(what)


def verify_node(path: Path, node: str) -> NodeResult:
    return replay_node(path, node, VerifySink)


def replay_node(path: Path, node: str, make_sink, overlay: dict | None = None) -> NodeResult:
    """Re-run ``node`` on its recorded inputs, in its recorded order; ``make_sink(node, incarnation,
    events, store, result)`` decides what its outputs meet (a comparison, or a collector).
    ``overlay``: {topic: {(source, incarnation, seq): payload}} taken instead of the recording for
    those topics (the outputs of nodes re-run before this one)."""
    result = NodeResult(node)
    overlay = overlay or {}
    with Recording(path) as rec:
        mission = load_mission_of(rec)
        spec = mission.node(node)
        cls = load_component(spec.component)
        types = topic_types(mission)
        traces = load_traces(rec, node)
        result.incarnations = len(traces)
        for inc, events in traces.items():
            # an executor only to learn the node's topics; the real one is built per incarnation
            probe = Executor(cls, spec, mission, inc, None)
            name_to_topic = {name: topic for topic, (name, _) in probe.input_topics.items()}
            relevant = set(probe.input_topics) | set(probe.output_topics.values())
            relevant |= {f"{spec.name}/{svc}/reply" for svc in cls.services}
            for client, target in spec.calls.items():
                relevant |= {f"{target}/request", f"{target}/reply"}
            codecs = {t: types[t].codec() for t in relevant if t in types and t in rec.topics}
            sink = make_sink(node, inc, events, LazyStore(rec, codecs), result)
            scratch = Path(tempfile.mkdtemp(prefix=f"qam-replay-{node}-"))  # the node's artefacts go here
            ex = Executor(cls, spec, mission, inc, sink, run_dir=scratch)
            try:
                ex.setup()
                while sink.pos < len(events):
                    kind, name, src, src_inc, seq = events[sink.pos]
                    if kind == "in":
                        topic = name_to_topic[name]
                        data = (overlay[topic].get((src, src_inc, seq)) if topic in overlay
                                else sink.store.take(topic, (src, src_inc, seq)))
                        if data is None:
                            sink.input_missing(f"input {name} {src}#{src_inc}:{seq} on {topic}")
                        elif not ex.handle(RawMessage(topic, data)):
                            raise Diverged(f"recorded input {topic} {src}:{seq} no longer validates")
                    elif kind == "step":
                        ex.step(seq)
                    elif kind == "start":
                        ex.start()
                    elif kind == "out":
                        sink.output_missing(f"event {sink.pos}: recording has {list(events[sink.pos])}, re-run produced nothing")
                    else:
                        raise Diverged(f"event {sink.pos}: recording has {list(events[sink.pos])}, re-run produced nothing")
                result.events += len(events)
            except Diverged as d:
                result.error = f"diverged: {d}"
                return result
            except Exception as exc:
                nxt = events[sink.pos] if sink.pos < len(events) else None
                if nxt is not None and nxt[0] == "fail" and nxt[1] == type(exc).__name__:
                    result.events += len(events)  # the recorded run failed right here, the same way
                    continue
                result.error = f"re-run raised {describe_exception(exc)}"
                return result
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
    return result


def verify_recording(path: str | Path, nodes: list[str] | None, console: Console, jobs: int = 2) -> int:
    from runtime.processes import child_env

    path = resolve_recording(path)
    with Recording(path) as rec:
        mission = load_mission_of(rec)
        traced = [n.name for n in mission.nodes if f"_trace/{n.name}" in rec.topics]
    names = [n.name for n in mission.nodes]
    untraced: dict[str, str] = {}
    if nodes:
        for n in nodes:
            if n not in names:
                raise QamError(f"no node {n!r} in {path} (nodes: {', '.join(names)})")
            if n not in traced:
                raise QamError(f"node {n!r} left no trace in {path}: nothing to verify")
        targets = nodes
    else:
        targets = traced
        with Recording(path) as rec:
            for n in names:
                if n not in traced:
                    ran = f"_lifecycle/{n}" in rec.topics
                    untraced[n] = ("it ran but its trace was not recorded (killed before its first batch?)" if ran
                                   else "it never ran in this recording (not launched: qam run --nodes / another host)")
    if not targets:
        raise QamError(f"{path}: no node traces to verify")

    def run(node: str) -> NodeResult:
        proc = subprocess.run([sys.executable, "-m", "runtime.verify", "--worker", str(path), node],
                              capture_output=True, text=True, env=child_env())
        for line in reversed(proc.stdout.strip().splitlines()):
            try:
                return NodeResult(**json.loads(line))
            except (ValueError, TypeError):
                continue
        err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return NodeResult(node, error=f"verifier process failed (code {proc.returncode}): {err}")

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(run, targets))
    total = sum(r.total for r in results)
    identical = sum(r.identical for r in results)
    for r in results:
        mark = "✓" if r.ok else "✗"
        line = f"{mark} {r.node}: {r.identical}/{r.total} identical ({r.events} events, {r.incarnations} incarnation(s))"
        (console.info if r.ok else console.warn)(line)
        if r.first_difference:
            console.warn(f"    first difference: {r.first_difference}")
        if r.error:
            console.warn(f"    {r.error}")
    for n, why in untraced.items():
        console.warn(f"✗ {n}: not verified: {why}")
    print(f"{identical}/{total} messages identical" + (f"; {len(untraced)} node(s) not verified" if untraced else ""))
    bad = [r for r in results if not r.ok]
    if untraced and not bad:
        console.error(f"not verified: {', '.join(untraced)} (see above)")
        return 1
    if bad:
        first = next((r for r in bad if r.first_difference), bad[0])
        console.error(f"not reproducible: {first.node}: {first.first_difference or first.error}")
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.verify")
    p.add_argument("--worker", nargs=2, metavar=("RECORDING", "NODE"), required=True)
    a = p.parse_args(argv)
    try:
        result = verify_node(Path(a.worker[0]), a.worker[1])
    except QamError as err:
        result = NodeResult(a.worker[1], error=str(err))
    print(json.dumps(result.__dict__))
    return 0


if __name__ == "__main__":
    sys.exit(main())
