"""Bus latency and throughput: qam's node API vs raw zenoh-python vs dora-rs, in the same run.

Closed-loop ping/pong between two processes for 100 B, 1 MB and 640x480x3 payloads. qam runs under
``qam run`` (two node processes; once bare, once with the recorder also subscribed to everything).
Raw zenoh runs three ways (see ``bench/zenoh_pingpong.py``), one of them validating every message
with qam's codecs: the floor for any runtime that checks what it delivers. Every peer runs
``--repeats`` times, interleaved, and the median run is reported (this machine is noisy).
Writes ``bench/results/bus.json``; the README quotes it.

    .venv/bin/python bench/bus.py [--rounds N] [--repeats R]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.common import write_result  # noqa: E402
from bench.nodes import make_payload  # noqa: E402
from bench.zenoh_pingpong import measure_raw  # noqa: E402

PAYLOADS = {"100B": ("text", 100), "1MB": ("image", 1_000_000), "640x480x3": ("rgb", 921_600)}

MISSION = """
name: benchbus
clock: {{rate_hz: 1}}
stop_when: [ping]
recorder: {{enabled: {record}, compression: none}}
nodes:
  - name: ping
    component: bench.nodes:{cls}Pinger
    config: {{kind: {kind}, size: {size}, rounds: {rounds}, warmup: {warmup}, result_path: "{result}"}}
    inputs: {{pong: pong/pong}}
  - name: pong
    component: bench.nodes:{cls}Ponger
    inputs: {{ping: ping/ping}}
"""


def measure_qam(kind: str, size: int, rounds: int, warmup: int, record: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "result.json"
        mission = Path(tmp) / "m.yaml"
        mission.write_text(MISSION.format(cls="Text" if kind == "text" else "Image", kind=kind, size=size,
                                          rounds=rounds, warmup=warmup, result=result,
                                          record="true" if record else "false"))
        proc = subprocess.run([sys.executable, "-m", "runtime.cli", "-q", "run", str(mission), "--out", f"{tmp}/run"],
                              capture_output=True, text=True, cwd=REPO, timeout=600)
        if proc.returncode != 0 or not result.exists():
            raise RuntimeError(f"qam run failed ({proc.returncode}): {proc.stderr[-2000:]}")
        return json.loads(result.read_text())


def _same_allocator_for_everyone() -> None:
    """qam's nodes run with ALLOCATOR_ENV; give the raw and dora peers (and this process, which is
    raw zenoh's ping side) the same, so the comparison is of the buses and not of glibc settings."""
    import os

    from runtime.processes import ALLOCATOR_ENV

    if any(os.environ.get(k) != v for k, v in ALLOCATOR_ENV.items()):
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, **ALLOCATOR_ENV})


PEERS = ("raw_zenoh", "raw_zenoh_threaded", "raw_zenoh_validated", "qam", "qam_recording")


def _measure(peer: str, kind: str, size: int, rounds: int, warmup: int) -> dict:
    if peer.startswith("raw_zenoh"):
        payload = make_payload(kind, size)
        codec = type(payload).codec()
        head, body = codec.encode_parts(payload)
        mode = {"raw_zenoh": "direct", "raw_zenoh_threaded": "threaded", "raw_zenoh_validated": "validated"}[peer]
        return measure_raw(head, body, type(payload).schema_name, rounds, warmup, mode)
    return measure_qam(kind, size, rounds, warmup, record=peer == "qam_recording")


def _median_of(runs: list[dict]) -> dict:
    """The run with the median p50 (its other figures with it), plus every run's p50."""
    ordered = sorted(runs, key=lambda r: r["p50_ms"])
    return {**ordered[len(ordered) // 2], "p50_ms_runs": [r["p50_ms"] for r in runs]}


def main() -> None:
    _same_allocator_for_everyone()
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3, help="runs per peer, interleaved; the median is reported")
    ap.add_argument("--no-dora", action="store_true")
    a = ap.parse_args()
    rows = {}
    for name, (kind, size) in PAYLOADS.items():
        rounds = a.rounds if size < 10_000 else max(200, a.rounds // 4)
        runs: dict[str, list[dict]] = {p: [] for p in PEERS}
        for _ in range(a.repeats):  # interleaved, so a noisy spell of the machine hits every peer
            for peer in PEERS:
                runs[peer].append(_measure(peer, kind, size, rounds, a.warmup))
        rows[name] = {peer: _median_of(r) for peer, r in runs.items()}
        print(name, {k: round(v["p50_ms"], 3) for k, v in rows[name].items()}, flush=True)
    if not a.no_dora:
        try:
            from bench.dora_pingpong import measure_dora

            dora_runs = [measure_dora({n: s for n, (_, s) in PAYLOADS.items()}, rounds=a.rounds // 2, warmup=a.warmup // 2)
                         for _ in range(a.repeats)]
            for name in rows:
                rows[name]["dora"] = _median_of([d[name] for d in dora_runs])
        except Exception as exc:  # report, do not hide
            for name in rows:
                rows[name]["dora"] = {"error": f"{type(exc).__name__}: {exc}"}
    for name, row in rows.items():
        raw = row["raw_zenoh"]["p50_ms"]
        row["ratios"] = {"qam_p50_over_raw": row["qam"]["p50_ms"] / raw,
                         "qam_p50_over_raw_threaded": row["qam"]["p50_ms"] / row["raw_zenoh_threaded"]["p50_ms"],
                         "qam_p50_over_raw_validated": row["qam"]["p50_ms"] / row["raw_zenoh_validated"]["p50_ms"],
                         "raw_validated_p50_over_raw": row["raw_zenoh_validated"]["p50_ms"] / raw,
                         "qam_recording_p50_over_raw": row["qam_recording"]["p50_ms"] / raw}
        if "p50_ms" in row.get("dora", {}):
            row["ratios"]["qam_p50_over_dora"] = row["qam"]["p50_ms"] / row["dora"]["p50_ms"]
    write_result("bus", {"unit": "round trip, ms", "repeats": a.repeats,
                         "targets": {"qam_p50_over_raw": "<= 1.2", "qam_p50_over_dora": "< 1"},
                         "payloads": rows})
    for name, row in rows.items():
        print(name, {k: round(v, 2) for k, v in row["ratios"].items()})


if __name__ == "__main__":
    main()
