"""MCAP files: the recorder's writer (time-based chunks + a tail journal), the reader, recovery.

A chunk is closed at least every ``chunk_seconds`` (or at 64 MiB), so a killed writer leaves a valid
file prefix. What the open chunk held is also appended, unbuffered, to ``<file>.journal`` and the
journal is emptied each time a chunk is closed: ``qam recover`` rebuilds an indexed file from the
prefix plus the journal, losing at most what was in flight on the bus.
"""
from __future__ import annotations

import json
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterable, Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from runtime.errors import RecordingError

MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 64 * 1024 * 1024
_J_MSG = struct.Struct("<HQQII")
_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


def journal_path(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


class RecordingWriter:
    """Not thread-safe: one writer thread owns it."""

    def __init__(self, path: Path, compression: str = "lz4", chunk_seconds: float = 1.0,
                 max_chunk_bytes: int = MAX_CHUNK_BYTES):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=max_chunk_bytes, compression=_COMPRESSION[compression])
        self._writer.start(profile="", library="qam")
        self._journal = os.open(journal_path(self.path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.chunk_seconds = chunk_seconds
        self._last_flush = time.monotonic()
        self._pending = 0
        self.messages = 0
        self.bytes = 0

    def add_run_info(self, metadata: dict[str, dict[str, str]], attachments: Iterable[tuple[str, str, bytes]]) -> None:
        for name, data in metadata.items():
            self._writer.add_metadata(name, data)
        for name, media_type, data in attachments:
            self._writer.add_attachment(create_time=0, log_time=0, name=name, media_type=media_type, data=data)

    def _journal_record(self, kind: bytes, *parts: bytes) -> None:
        # gathered, not concatenated: a frame's bytes are not copied once more on their way out
        size = sum(len(p) for p in parts)
        os.writev(self._journal, [kind, struct.pack("<I", size), *parts])

    def channel(self, topic: str, model) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if model is None:
            sid, encoding = 0, "application/octet-stream"
        else:
            codec = model.codec()
            sid = self._schemas.get(codec.schema_name())
            if sid is None:
                sid = self._writer.register_schema(codec.schema_name(), codec.schema_encoding, codec.schema_data())
                self._schemas[codec.schema_name()] = sid
                self._journal_record(b"S", json.dumps({
                    "id": sid, "name": codec.schema_name(), "encoding": codec.schema_encoding,
                    "data": codec.schema_data().hex()}).encode())
            encoding = codec.message_encoding
        cid = self._writer.register_channel(topic, encoding, sid)
        self._channels[topic] = cid
        self._journal_record(b"C", json.dumps({"id": cid, "topic": topic, "encoding": encoding, "schema_id": sid}).encode())
        return cid

    def add(self, topic: str, model, payload: bytes, log_time: int, publish_time: int, sequence: int) -> None:
        cid = self.channel(topic, model)
        seq = sequence & 0xFFFFFFFF
        self._writer.add_message(cid, log_time=log_time, data=payload, publish_time=publish_time, sequence=seq)
        self._journal_record(b"M", _J_MSG.pack(cid, log_time, publish_time, seq, len(payload)), payload)
        self.messages += 1
        self.bytes += len(payload)
        self._pending += 1

    def tick(self) -> None:
        """Close the open chunk if it is older than ``chunk_seconds``."""
        if self._pending and time.monotonic() - self._last_flush >= self.chunk_seconds:
            self.flush()

    def flush(self) -> None:
        self._writer.flush()
        os.ftruncate(self._journal, 0)
        os.lseek(self._journal, 0, os.SEEK_SET)
        self._pending = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()
        os.close(self._journal)
        os.unlink(journal_path(self.path))


@dataclass(slots=True)
class RecordedMessage:
    topic: str
    schema_name: str
    message_encoding: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


def _check_magic(path: Path) -> None:
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such recording") from None
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a directory (expected an .mcap file)") from None
    if head != MCAP_MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (bad magic bytes)")


def resolve_recording(path: str | Path) -> Path:
    """Accept a run folder (or ``recordings/latest``) as well as the .mcap file itself."""
    p = Path(path)
    if p.is_dir() and (p / "recording.mcap").exists():
        return p / "recording.mcap"
    return p


class Recording:
    """An indexed, finished recording. Raises :class:`RecordingError` with a way out otherwise."""

    def __init__(self, path: str | Path):
        self.path = resolve_recording(path)
        _check_magic(self.path)
        self._file: BinaryIO = open(self.path, "rb")
        try:
            self._reader = make_reader(self._file)
            self.summary = self._reader.get_summary()
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise RecordingError(f"{self.path}: unreadable MCAP ({type(exc).__name__}: {exc}); try: qam recover {self.path}") from None
        if self.summary is None or self.summary.statistics is None:
            raise RecordingError(f"{self.path}: has no index (its writer did not finish: killed?); "
                                 f"rebuild it with: qam recover {self.path}")

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, Channel]:
        return {c.topic: c for c in self.summary.channels.values()}

    def schema_of(self, topic: str) -> str:
        ch = self.topics[topic]
        s = self.summary.schemas.get(ch.schema_id)
        return s.name if s else ""

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[RecordedMessage]:
        topics = list(topics) if topics is not None else None
        try:
            for schema, channel, msg in self._reader.iter_messages(topics=topics, start_time=start_ns,
                                                                   end_time=end_ns, log_time_order=True):
                yield RecordedMessage(channel.topic, schema.name if schema else "", channel.message_encoding,
                                      msg.log_time, msg.publish_time, msg.sequence, msg.data)
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise RecordingError(f"{self.path}: corrupt data while reading ({type(exc).__name__}: {exc}); "
                                 f"try: qam recover {self.path}") from None

    def last(self, topic: str, model):
        """The last message on ``topic`` decoded as ``model`` (a schemas message type), None when
        the topic is absent or empty: what a run ended with."""
        if topic not in self.topics:
            return None
        found = None
        for m in self.messages(topics=[topic]):
            found = m
        return model.codec().decode(found.data) if found is not None else None

    def metadata(self) -> dict[str, dict[str, str]]:
        return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}

    def attachment(self, name: str) -> bytes | None:
        for a in self._reader.iter_attachments():
            if a.name == name:
                return a.data
        return None


@dataclass
class RecoverReport:
    source: Path
    output: Path
    from_file: int
    from_journal: int
    channels: int
    stopped_at: str


def _read_journal(path: Path) -> tuple[list[dict], list[dict], list[tuple]]:
    schemas, channels, messages = [], [], []
    if not path.exists():
        return schemas, channels, messages
    data = path.read_bytes()
    pos = 0
    while pos + 5 <= len(data):
        kind, (length,) = data[pos:pos + 1], struct.unpack_from("<I", data, pos + 1)
        body = data[pos + 5: pos + 5 + length]
        if len(body) < length:
            break  # torn last record
        pos += 5 + length
        if kind == b"S":
            schemas.append(json.loads(body))
        elif kind == b"C":
            channels.append(json.loads(body))
        elif kind == b"M":
            cid, log_time, publish_time, seq, n = _J_MSG.unpack_from(body)
            messages.append((cid, log_time, publish_time, seq, body[_J_MSG.size:_J_MSG.size + n]))
        else:
            break
    return schemas, channels, messages


def recover(path: str | Path, output: str | Path | None = None, compression: str = "lz4") -> RecoverReport:
    """Rebuild a readable, indexed MCAP from a file whose writer was killed (and its journal)."""
    src = Path(path)
    _check_magic(src)
    out = Path(output) if output else src.with_name(src.stem + ".recovered.mcap")
    if out.resolve() == src.resolve():
        raise RecordingError(f"{out}: the output must differ from the input (nothing is overwritten)")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    new_schema: dict[int, int] = {}
    new_channel: dict[int, int] = {}
    seen: set[tuple] = set()
    counts = {"file": 0, "journal": 0}
    stopped_at = "end of file"
    with open(src, "rb") as f, open(out, "wb") as fo:
        w = Writer(fo, chunk_size=MAX_CHUNK_BYTES, compression=_COMPRESSION[compression])
        w.start(profile="", library="qam recover")

        def schema_id(old: int) -> int:
            if old == 0:
                return 0
            if old not in new_schema:
                s = schemas[old]
                new_schema[old] = w.register_schema(s.name, s.encoding, s.data)
            return new_schema[old]

        def channel_id(old: int) -> int:
            if old not in new_channel:
                c = channels[old]
                new_channel[old] = w.register_channel(c.topic, c.message_encoding, schema_id(c.schema_id), c.metadata)
            return new_channel[old]

        try:
            for rec in StreamReader(f, emit_chunks=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    key = (rec.channel_id, rec.sequence, rec.log_time, len(rec.data))
                    seen.add(key)
                    w.add_message(channel_id(rec.channel_id), rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    counts["file"] += 1
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
        except (McapError, struct.error, ValueError, EOFError, KeyError) as exc:
            stopped_at = f"offset {f.tell()} ({type(exc).__name__})"
        j_schemas, j_channels, j_messages = _read_journal(journal_path(src))
        for s in j_schemas:
            schemas.setdefault(s["id"], Schema(id=s["id"], name=s["name"], encoding=s["encoding"],
                                               data=bytes.fromhex(s["data"])))
        for c in j_channels:
            channels.setdefault(c["id"], Channel(id=c["id"], topic=c["topic"], message_encoding=c["encoding"],
                                                 schema_id=c["schema_id"], metadata={}))
        for cid, log_time, publish_time, seq, data in j_messages:
            if (cid, seq, log_time, len(data)) in seen or cid not in channels:
                continue
            w.add_message(channel_id(cid), log_time, data, publish_time, seq)
            counts["journal"] += 1
        w.finish()
    return RecoverReport(src, out, counts["file"], counts["journal"], len(new_channel), stopped_at)
