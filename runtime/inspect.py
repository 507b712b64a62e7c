"""``qam info``: what a recording holds, like ``mcap info`` / ``ros2 bag info``."""
from __future__ import annotations

from pathlib import Path

import yaml
from rich.console import Console as RichConsole
from rich.table import Table

from runtime.console import Console
from runtime.recording import Recording


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GiB"


def recording_info(path: str | Path) -> dict:
    """The facts ``qam info`` prints, as data (tests and tools use this)."""
    with Recording(path) as rec:
        s = rec.summary
        st = s.statistics
        duration = max(0, st.message_end_time - st.message_start_time) if st.message_count else 0
        topics = []
        for cid, ch in sorted(s.channels.items(), key=lambda kv: kv[1].topic):
            count = st.channel_message_counts.get(cid, 0)
            schema = s.schemas.get(ch.schema_id)
            topics.append({"topic": ch.topic, "schema": schema.name if schema else "", "encoding": ch.message_encoding,
                           "count": count, "rate_hz": count / (duration / 1e9) if duration else 0.0})
        compression = sorted({ci.compression or "none" for ci in s.chunk_indexes})
        meta = rec.metadata()
        mission_text = rec.attachment("mission.yaml")
        mission = yaml.safe_load(mission_text) if mission_text else {}
        return {
            "path": str(rec.path), "size_bytes": rec.path.stat().st_size, "messages": st.message_count,
            "start_ns": st.message_start_time, "end_ns": st.message_end_time, "duration_s": duration / 1e9,
            "chunks": st.chunk_count, "compression": compression, "topics": topics,
            "attachments": st.attachment_count, "metadata": meta,
            "mission": mission.get("name"), "seed": mission.get("seed"),
            "nodes": [n["name"] for n in mission.get("nodes", [])],
        }


def print_info(path: str | Path, console: Console) -> None:
    info = recording_info(path)
    out = RichConsole(highlight=False)
    run = info["metadata"].get("qam.run", {})
    versions = info["metadata"].get("qam.versions", {})
    rows = [
        ("file", info["path"]), ("size", _size(info["size_bytes"])),
        ("mission", f"{info['mission']} (seed {info['seed']}) — nodes: {', '.join(info['nodes'])}"),
        ("recorded", f"{run.get('started_utc', '?')} on {run.get('host', '?')}, namespace {run.get('namespace', '?')}"),
        ("sim time", f"{info['start_ns'] / 1e9:.3f} s → {info['end_ns'] / 1e9:.3f} s (duration {info['duration_s']:.3f} s)"),
        ("messages", str(info["messages"])),
        ("chunks", f"{info['chunks']} ({', '.join(info['compression'])})"),
        ("attachments", str(info["attachments"])),
        ("versions", ", ".join(f"{k} {v}" for k, v in versions.items())),
    ]
    for k, v in rows:
        out.print(f"[bold]{k:>12}[/bold]  {v}")
    table = Table(show_edge=False, pad_edge=False)
    for col, just in (("topic", "left"), ("type", "left"), ("encoding", "left"), ("count", "right"), ("rate", "right")):
        table.add_column(col, justify=just)
    for t in info["topics"]:
        table.add_row(t["topic"], t["schema"], t["encoding"], str(t["count"]), f"{t['rate_hz']:.1f} Hz")
    out.print(table)
