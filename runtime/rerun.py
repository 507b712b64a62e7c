"""``qam replay REC --rerun NODE[,NODE…] --out DIR``: re-run nodes, with today's code and the
recorded mission, on a recording's inputs, and write a new run folder with their new outputs.

What ``--verify`` proves identical, ``--rerun`` lets differ: a detector changed since the run is
fed exactly the inputs it had (by identity, in its recorded order, its sim clock included) and
whatever it publishes now replaces what it published then. The new run folder holds the whole
recording with those topics swapped, the run's scene and mission files, and the report rebuilt
from it, so ``qam evaluate DIR`` measures the change on the same frames, and ``qam view DIR`` or
``qam replay DIR --verify`` work on it as on any run. Nodes are re-run in the order given; a
later one takes an earlier one's new outputs (re-run ``anomalies,registrar`` and the registrar
places the new anomalies). An input the upstream re-run no longer produced is skipped and counted;
new outputs it produced beyond the recorded ones reach no downstream re-run (their order among
the inputs was never recorded). The nodes downstream that are not re-run keep their recorded outputs.

Each re-run output is logged at the time of the recorded output with its identity, or, if it is
new, just after the input that the re-run node had last taken.

Meant for the nodes the world does not answer (detectors, the registrar, the mapper): a node in a
loop with the sim (a planner, the arm, the highlight) is re-run on the world's recorded answers to
its old commands, which is what ``--verify`` needs and not what a changed planner would have met.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from runtime.console import Console
from runtime.errors import QamError
from runtime.mission import topic_types
from runtime.recording import Recording, RecordingWriter, resolve_recording
from runtime.verify import LazyStore, NodeResult, VerifySink, load_mission_of, load_traces, replay_node
from schemas.bulk import join_parts
from schemas.header import Header
from schemas.std import Trace

RUN_FILES = ("scene", "mission.yaml", "mission.source.yaml")  # copied beside the new recording


@dataclass
class Rerun:
    """One node's re-run: what it published, against the recording."""

    node: str
    recorded: int = 0  # outputs in the recording
    published: int = 0  # outputs of the re-run
    identical: int = 0
    skipped_inputs: int = 0
    error: str | None = None
    events: int = 0
    first_difference: str | None = None
    outputs: list[tuple[str, tuple, bytes, int]] = field(default_factory=list, repr=False)  # topic, key, payload, log time
    traces: dict[int, list] = field(default_factory=dict, repr=False)  # incarnation: the re-run's trace events
    trace_times: dict[int, int] = field(default_factory=dict, repr=False)  # incarnation: its recorded trace's last log time

    def summary(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("outputs", "traces", "trace_times")}

    def trace_messages(self) -> list[tuple[int, bytes]]:
        """(log time, payload): the re-run's trace, one batch per incarnation, so that the new
        folder's ``replay --verify`` checks today's outputs against today's order."""
        out = []
        for inc, events in sorted(self.traces.items()):
            msg = Trace(node=self.node, incarnation=inc, first_index=0, events=events, final=True)
            msg.header = Header(stamp_ns=self.trace_times.get(inc, 0), seq=0, source=self.node, incarnation=inc)
            out.append((msg.header.stamp_ns, Trace.codec().encode(msg)))
        return out


class RerunSink(VerifySink):
    """Collects what the re-run publishes; lets its outputs differ in number and content."""

    def __init__(self, node, incarnation, events, store: LazyStore, result, rerun: Rerun, recorded: dict):
        super().__init__(node, incarnation, events, store, result)
        self.rerun, self.recorded = rerun, recorded  # recorded: {(topic, key): (payload, log time)}
        rerun.traces.setdefault(incarnation, [])

    def trace(self, event) -> None:
        self.rerun.traces[self.incarnation].append(list(event))
        self._expect(tuple(event))

    def _expect(self, ev: tuple) -> None:
        if ev[0] == "out":  # an output: the recorded one in its place, if there was one, is replaced
            if self.pos < len(self.events) and self.events[self.pos][0] == "out":
                self.pos += 1
            return
        while self.pos < len(self.events) and self.events[self.pos][0] == "out":
            self.pos += 1  # a recorded output the re-run did not make
        super()._expect(ev)

    def publish(self, topic: str, head: bytes, body, seq: int) -> None:
        payload = join_parts(head, body)
        key = (self.node, self.incarnation, seq)
        old = self.recorded.get((topic, key))
        r = self.rerun
        r.published += 1
        if old is not None and old[0] == payload:
            r.identical += 1
        elif r.first_difference is None:
            r.first_difference = f"{topic} seq {seq}: " + ("new" if old is None else "differs from the recorded one")
        r.outputs.append((topic, key, payload, old[1] if old is not None else self.store.last_ns))

    def input_missing(self, what: str) -> None:
        self.rerun.skipped_inputs += 1
        self.pos += 1

    def output_missing(self, what: str) -> None:
        self.pos += 1


def output_topics(mission, node: str) -> list[str]:
    from runtime.mission import load_component

    return [f"{node}/{port}" for port in load_component(mission.node(node).component).outputs]


def rerun_node(path: Path, node: str, overlay: dict[str, dict[tuple, bytes]]) -> Rerun:
    with Recording(path) as rec:
        mission = load_mission_of(rec)
        types = topic_types(mission)
        recorded = {}
        for m in rec.messages(topics=[t for t in output_topics(mission, node) if t in rec.topics]):
            try:
                h = types[m.topic].codec().decode_header(m.data)
            except Exception:
                continue
            if h.source == node:
                recorded[(m.topic, (h.source, h.incarnation, h.seq))] = (m.data, m.log_time)
        rerun = Rerun(node, recorded=len(recorded))
        recorded_traces = load_traces(rec, node, rerun.trace_times)

    def make_sink(name, inc, events, store, result):
        return RerunSink(name, inc, events, store, result, rerun, recorded)

    result: NodeResult = replay_node(path, node, make_sink, overlay=overlay)
    rerun.error, rerun.events = result.error, result.events
    for inc, events in recorded_traces.items():  # an incarnation that failed where it failed before
        if events and events[-1][0] == "fail" and rerun.traces.get(inc, [None])[-1:] != [list(events[-1])]:
            rerun.traces.setdefault(inc, []).append(list(events[-1]))
    return rerun


def rerun_recording(path: str | Path, nodes: list[str], out: Path, console: Console) -> int:
    path = resolve_recording(path)
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise QamError(f"--out {out}: exists and is not an empty folder; give a new one")
    with Recording(path) as rec:
        mission = load_mission_of(rec)
        names = [n.name for n in mission.nodes]
        for n in nodes:
            if n not in names:
                raise QamError(f"no node {n!r} in {path} (nodes: {', '.join(names)})")
            if f"_trace/{n}" not in rec.topics:
                raise QamError(f"node {n!r} left no trace in {path}: nothing to re-run")
    overlay: dict[str, dict[tuple, bytes]] = {}
    reruns = []
    for n in nodes:
        r = rerun_node(path, n, overlay)
        reruns.append(r)
        line = (f"{n}: {r.published} outputs ({r.recorded} recorded, {r.identical} identical)"
                + (f", {r.skipped_inputs} inputs skipped (no longer published upstream)" if r.skipped_inputs else ""))
        (console.warn if r.error else console.info)(line)
        if r.error:
            raise QamError(f"re-run of {n!r} stopped: {r.error} (nothing written to {out})")
        for topic in output_topics(mission, n):
            overlay[topic] = {}
        for topic, key, payload, _ in r.outputs:
            overlay[topic][key] = payload
    _write(path, out, mission, reruns, console)
    from runtime.reporting import report_if_inspected

    report_if_inspected(out, console)
    return 0


def _write(path: Path, out: Path, mission, reruns: list[Rerun], console: Console) -> None:
    """The recording again, every output topic of a re-run node (even one now silent) swapped."""
    types = topic_types(mission)
    replaced = {t for r in reruns for t in output_topics(mission, r.node)} | {f"_trace/{r.node}" for r in reruns}
    new = [(ns, topic, payload) for r in reruns for topic, _, payload, ns in r.outputs]
    new += [(ns, f"_trace/{r.node}", payload) for r in reruns for ns, payload in r.trace_messages()]
    new.sort(key=lambda x: x[0])
    out.mkdir(parents=True, exist_ok=True)
    writer = RecordingWriter(out / "recording.mcap")
    with Recording(path) as rec:
        meta = rec.metadata()
        meta["qam.rerun"] = {"source": str(path), "nodes": ",".join(r.node for r in reruns)}
        writer.add_run_info(meta, [(n, "application/yaml", rec.attachment(n)) for n in ("mission.yaml", "mission.source.yaml")
                                   if rec.attachment(n) is not None])
        i = 0
        for m in rec.messages():
            while i < len(new) and new[i][0] <= m.log_time:
                ns, topic, payload = new[i]
                writer.add(topic, types.get(topic), payload, ns, ns, writer.messages)
                i += 1
            if m.topic not in replaced:
                writer.add(m.topic, types.get(m.topic), m.data, m.log_time, m.publish_time, m.sequence)
            writer.tick()  # closes chunks (and empties the crash journal) as the recorder does
        for ns, topic, payload in new[i:]:
            writer.add(topic, types.get(topic), payload, ns, ns, writer.messages)
    writer.close()
    for name in RUN_FILES:
        src = path.parent / name
        if src.is_dir():
            shutil.copytree(src, out / name)
        elif src.exists():
            shutil.copy2(src, out / name)
    (out / "rerun.json").write_text(json.dumps({"source": str(path), "nodes": [r.summary() for r in reruns]}, indent=2) + "\n")
    console.info(f"wrote {out / 'recording.mcap'} ({writer.messages} messages, {len(new)} of them re-run)")


def main(argv: list[str] | None = None) -> int:
    """The CLI's worker: run in a child process with the nodes' own environment (PYTHONHASHSEED=0),
    as live nodes and ``--verify`` run, so that an unchanged node re-publishes byte for byte."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m runtime.rerun")
    p.add_argument("recording")
    p.add_argument("nodes")
    p.add_argument("out")
    a = p.parse_args(argv)
    console = Console()
    try:
        return rerun_recording(a.recording, [n for n in a.nodes.split(",") if n], Path(a.out), console)
    except QamError as err:
        console.error(str(err))
        return err.exit_code
    finally:
        sys.stdout.flush()


if __name__ == "__main__":
    import sys

    sys.exit(main())
