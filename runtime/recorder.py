"""The recorder process: every topic of the run namespace → ``recording.mcap``.

zenoh callbacks put raw samples on a bounded queue (a full queue blocks publishers, so nothing is
dropped); one writer thread stores the payload bytes as they came off the wire: no decoding, no
re-encoding. MCAP ``log_time`` is the sim stamp from the message's header (read by the writer
thread, off the publishers' path), ``publish_time`` the wall time the recorder received it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
import threading
import time
from importlib import metadata as importlib_metadata
from pathlib import Path

from runtime.bus import Bus, RawMessage, peer_config
from runtime.inbox import Empty, Inbox
from runtime.mission import parse_mission, topic_types
from runtime.recording import RecordingWriter
from schemas.header import Header
from schemas.std import Heartbeat, Lifecycle

QUEUE_ITEMS = 2048
QUEUE_BYTES = 512 * 1024 * 1024  # beyond this the recorder pushes back on the publishers
VERSIONED_PACKAGES = ["qam", "eclipse-zenoh", "mcap", "pydantic", "numpy", "rerun-sdk", "pybullet", "pin",
                      "ruckig", "open3d-cpu", "opencv-python-headless", "torch", "protobuf", "foxglove-schemas-protobuf"]


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            pass
    return out


class Recorder:
    def __init__(self, run_dir: Path, namespace: str, connect: list[str], output: Path):
        self.run_dir, self.namespace = run_dir, namespace
        mission_text = (run_dir / "mission.yaml").read_text()
        self.mission = parse_mission(mission_text, str(run_dir / "mission.yaml"))
        self.types = topic_types(self.mission)
        self.excluded = tuple(self.mission.recorder.exclude)
        self.writer = RecordingWriter(output, self.mission.recorder.compression, self.mission.recorder.chunk_seconds)
        source = run_dir / "mission.source.yaml"
        self.writer.add_run_info(
            {"qam.run": {"mission": self.mission.name, "namespace": namespace, "seed": str(self.mission.seed),
                         "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                         "host": platform.node()},
             "qam.versions": package_versions()},
            [("mission.yaml", "application/yaml", mission_text.encode())]
            + ([("mission.source.yaml", "application/yaml", source.read_bytes())] if source.exists() else []))
        self.bus = Bus.open(peer_config(connect, self.mission.bus.shared_memory), namespace)
        self.stopping = threading.Event()
        self.finish = threading.Event()  # set once the bus is closed: the writer may then end
        self.queue: Inbox = Inbox(QUEUE_ITEMS, self.finish, max_bytes=QUEUE_BYTES, size_of=lambda item: item[0].size)
        self.received = 0
        self.last_stamp = 0
        self.counts: dict[str, int] = {}
        self.written_seq: dict[str, int] = {}  # stopping nodes wait until their last seq is here
        self.unknown: set[str] = set()
        self._hb_seq = 0

    def _on_sample(self, raw: RawMessage) -> None:
        if self.excluded and raw.topic.startswith(self.excluded):
            return
        self.queue.put((raw, time.time_ns()))  # full: blocks the publishers (BLOCK), never drops

    def _write_loop(self) -> None:
        w = self.writer
        while True:
            try:
                raw, wall = self.queue.get(timeout=0.05)
            except Empty:
                w.tick()
                if self.finish.is_set():
                    return
                continue
            model = self.types.get(raw.topic)
            if model is None and raw.topic not in self.unknown:
                self.unknown.add(raw.topic)
                print(f"recorder: topic {raw.topic!r} is not in the mission; recording it without a schema",
                      file=sys.stderr, flush=True)
            header = self._header(model, raw)
            stamp = header.stamp_ns if header else self.last_stamp
            self.last_stamp = max(self.last_stamp, stamp)
            w.add(raw.topic, model, raw.payload, stamp, wall, header.seq if header else 0)
            self.counts[raw.topic] = self.counts.get(raw.topic, 0) + 1
            if header is not None:
                key = f"{raw.topic}#{header.incarnation}"
                if header.seq > self.written_seq.get(key, -1):
                    self.written_seq[key] = header.seq
            self.received += 1
            w.tick()

    @staticmethod
    def _header(model, raw: RawMessage) -> Header | None:
        """The header of a sample, or None when it has none we can read (it is recorded all the same)."""
        if model is None:
            return None
        try:
            return model.codec().decode_header_parts(raw.head, raw.body)
        except Exception:
            return None

    def _publish(self, pub, msg) -> None:
        msg.header = Header(stamp_ns=self.last_stamp, seq=self._hb_seq, source="recorder")
        pub.put(type(msg).codec().encode(msg))
        self._hb_seq += 1

    def run(self) -> int:
        signal.signal(signal.SIGTERM, lambda *_: self.stopping.set())
        signal.signal(signal.SIGINT, lambda *_: self.stopping.set())
        writer = threading.Thread(target=self._write_loop, name="mcap-writer")
        writer.start()
        self.bus.subscribe("**", self._on_sample)
        life = self.bus.publisher("_lifecycle/recorder")
        beat = self.bus.publisher("_heartbeat/recorder")
        self._publish(life, Lifecycle(node="recorder", state="ready", pid=os.getpid(),
                                      detail=str(self.writer.path)))
        while not self.stopping.wait(0.25):  # stopping nodes wait on these counts
            self._publish(beat, Heartbeat(node="recorder", pid=os.getpid(), received=dict(self.counts), seen_seq=dict(self.written_seq),
                                          queue_depth=self.queue.qsize(), sim_time_ns=self.last_stamp))
        # Drain: keep subscribing until the bus has been quiet for a moment, then finish the file.
        quiet_since, last = time.monotonic(), self.received
        while time.monotonic() - quiet_since < 0.3:
            time.sleep(0.05)
            if self.received != last or not self.queue.empty():
                quiet_since, last = time.monotonic(), self.received
        self.bus.close()
        self.finish.set()
        writer.join()
        self.writer.close()
        summary = {"messages": self.writer.messages, "bytes": self.writer.bytes, "path": str(self.writer.path)}
        print(json.dumps(summary), flush=True)
        return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.recorder")
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--namespace", required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--output", type=Path, required=True)
    a = p.parse_args(argv)
    return Recorder(a.run_dir, a.namespace, a.connect, a.output).run()


if __name__ == "__main__":
    sys.exit(main())
