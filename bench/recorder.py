"""Recorder at the product's sensor load: 30 Hz 1280x720 rgb8 + 30 Hz 1280x720 32FC1 + 100 Hz joints.

One ``qam run`` per row, one after the other: recorder off (baseline), then compression none, lz4, zstd.

* drops per topic = published - recorded. Published = the producers' trace (``_trace/<node>`` ``out``
  events; ``trace_complete`` when every node's batches are contiguous and end ``final``). Heartbeat
  ``published`` is sampled every 0.5 s wall and stops at shutdown: reported only as a lower bound.
  Recorded = count in the MCAP index; sequence gaps of recorded topics are a cross-check. If a trace
  is incomplete (lost tail) ``drops`` is not valid: ``shortfall_vs_nominal`` (rate x sim seconds, the
  clock also ticks at 0 - recorded) then catches both lost and never-produced messages.
* MB/s = recorded payload bytes (1e6 B) per sim second, and per wall second over which the recorder
  received the sensor messages; file size; compression ratio (chunk bytes uncompressed / compressed).
* CPU: whole run (supervisor + nodes + recorder; exact, getrusage of waited-for children), per process
  (psutil, sampled every 0.1 s), recorder as % of one core between the runtime's ``running`` and
  ``stopping`` lifecycle messages; ``run_cpu_s_over_recorder_off`` = marginal cost of recording.
* keeping up: achieved real-time factor (sim span / wall span of ``clock/clock`` as received); the
  recorder's receive lag (wall time its zenoh callback got a sensor message - sim stamp, minus the
  minimum); its write backlog: inbox depth (recorder heartbeats), peak RSS, how long after the runtime's
  ``stopping`` it exited (it drains its inbox first), and payload / (exit - first sensor receive).
  A growing inbox (``recorder_inbox_growth_items_per_s``, linear fit) means the writer is slower than
  the load; at its bound (2048 items or 512 MB) back-pressure slows the producers. Growth is not linear (it speeds
  up once the page cache starts writing back), so do not extrapolate it: run longer (``--seconds``).

    .venv/bin/python bench/recorder.py [--seconds N]     # recordings go to /tmp and are deleted
"""
from __future__ import annotations

import argparse
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.common import write_result  # noqa: E402
from runtime.inspect import recording_info  # noqa: E402
from runtime.recorder import QUEUE_BYTES, QUEUE_ITEMS  # noqa: E402  (its inbox bound: when full, publishers block)
from runtime.recording import Recording  # noqa: E402
from schemas.std import Heartbeat, Lifecycle, Trace  # noqa: E402

MISSION = """
name: benchrecorder
seed: 1
duration_s: {seconds}
clock: {{rate_hz: 100, real_time_factor: 1.0}}
recorder: {{enabled: {enabled}, compression: {compression}, chunk_seconds: 1.0}}
nodes:
  - name: camera
    component: components.demo.sensors:FakeRgbd
    config: {{rate_hz: 30, width: 1280, height: 720}}
  - name: joints
    component: components.demo.sensors:FakeJoints
    config: {{rate_hz: 100}}
"""
SENSOR_TOPICS = ("camera/color", "camera/depth", "joints/joint_states")
DATA_TOPICS = ("clock/clock", *SENSOR_TOPICS)
ROWS = {"recorder_off": None, "none": "none", "lz4": "lz4", "zstd": "zstd"}
RATES_HZ = {"clock/clock": 100, "camera/color": 30, "camera/depth": 30, "joints/joint_states": 100}


class CpuSampler(threading.Thread):
    """CPU seconds (user + system) of every process under ``root_pid``, by role, last value seen."""

    def __init__(self, root_pid: int, period_s: float = 0.1):
        super().__init__(daemon=True)
        self.root_pid, self.period_s = root_pid, period_s
        self.done = threading.Event()
        self.cpu_s: dict[str, float] = {}
        self.recorder_series: list[tuple[float, float]] = []  # (wall time s, recorder CPU s)
        self.recorder_peak_rss = 0
        self._procs: dict[int, tuple[psutil.Process, str]] = {}

    def _role(self, p: psutil.Process) -> str | None:
        """None until the child has exec'd (right after fork it still shows the supervisor's cmdline)."""
        cmd = p.cmdline()
        if p.pid == self.root_pid or "runtime.recorder" in cmd:
            return "supervisor" if p.pid == self.root_pid else "recorder"
        return cmd[cmd.index("--node") + 1] if "--node" in cmd else None

    def run(self) -> None:
        while not self.done.wait(self.period_s):
            try:
                root = psutil.Process(self.root_pid)
                for p in [root, *root.children(recursive=True)]:
                    if p.pid not in self._procs and (role := self._role(p)):
                        self._procs[p.pid] = (p, role)
            except psutil.Error:
                pass
            for p, role in list(self._procs.values()):
                try:
                    t = p.cpu_times()
                    if role == "recorder":
                        self.recorder_peak_rss = max(self.recorder_peak_rss, p.memory_info().rss)
                        self.recorder_series.append((time.time(), t.user + t.system))
                except psutil.Error:
                    continue
                self.cpu_s[role] = t.user + t.system


def cpu_at(series: list[tuple[float, float]], when: float) -> float:
    """Recorder CPU seconds at wall time ``when``, linearly interpolated between samples."""
    before = [s for s in series if s[0] <= when] or series[:1]
    after = [s for s in series if s[0] >= when] or series[-1:]
    (t0, c0), (t1, c1) = before[-1], after[0]
    return c0 if t1 == t0 else c0 + (c1 - c0) * (when - t0) / (t1 - t0)


def analyse(mcap: Path, sampler: CpuSampler, seconds: float) -> dict:
    info = recording_info(mcap)
    recorded = {t["topic"]: t["count"] for t in info["topics"]}
    published, heartbeat_published, trace_next, trace_final, trace_gaps = {}, {}, {}, set(), 0
    times: dict[str, list[tuple[int, int, int]]] = {t: [] for t in DATA_TOPICS}  # (sim stamp, received, seq)
    payload_bytes, runtime_wall, queue_depths = 0, {}, []  # queue depth: (wall s, items) from recorder heartbeats
    with Recording(mcap) as rec:
        chunks = rec.summary.chunk_indexes
        for m in rec.messages():
            payload_bytes += len(m.data)
            if m.topic in times:
                times[m.topic].append((m.log_time, m.publish_time, m.sequence))
            elif m.topic.startswith("_trace/"):
                tr = Trace.codec().decode(m.data)
                trace_gaps += tr.first_index != trace_next.get(tr.node, 0)
                trace_next[tr.node] = tr.first_index + len(tr.events)
                trace_final.update([tr.node] if tr.final else [])
                for kind, port, *_ in tr.events:
                    if kind == "out":
                        published[f"{tr.node}/{port}"] = published.get(f"{tr.node}/{port}", 0) + 1
            elif m.topic.startswith("_heartbeat/"):
                hb = Heartbeat.codec().decode(m.data)
                heartbeat_published.update({f"{hb.node}/{k}": v for k, v in hb.published.items()})
                queue_depths += [(m.publish_time / 1e9, hb.queue_depth)] if hb.node == "recorder" else []
            elif m.topic == "_lifecycle/runtime":
                runtime_wall.setdefault(Lifecycle.codec().decode(m.data).state, m.publish_time / 1e9)
    drops = {t: published.get(t, 0) - recorded.get(t, 0) for t in DATA_TOPICS}
    clock, sensor = times["clock/clock"], [x for t in SENSOR_TOPICS for x in times[t]]
    sim_s = (clock[-1][0] - clock[0][0]) / 1e9
    sensor_wall_s = (max(x[1] for x in sensor) - min(x[1] for x in sensor)) / 1e9
    lags = sorted(x[1] - x[0] for x in sensor)
    lags = [(x - lags[0]) / 1e6 for x in lags]
    window = (runtime_wall.get("running"), runtime_wall.get("stopping"))
    window_s = window[1] - window[0] if all(window) else None
    rec_cpu = (cpu_at(sampler.recorder_series, window[1]) - cpu_at(sampler.recorder_series, window[0])
               if window_s and sampler.recorder_series else None)
    first_received = min(x[1] for x in sensor) / 1e9
    in_window = [(t, d) for t, d in queue_depths if window_s and window[0] <= t <= window[1]]
    growth = float(np.polyfit(*zip(*in_window), 1)[0]) if len(in_window) >= 3 else None  # items / s
    recorder_end = sampler.recorder_series[-1][0] if sampler.recorder_series else None  # last seen alive
    compressed, uncompressed = sum(c.compressed_size for c in chunks), sum(c.uncompressed_size for c in chunks)
    return {
        "published": published, "published_source": "producer traces (_trace/<node> 'out' events)",
        "trace_complete": trace_gaps == 0 and {"camera", "joints", "clock"} <= trace_final,  # else drops invalid
        "heartbeat_published_last": heartbeat_published, "recorded": {t: recorded.get(t, 0) for t in DATA_TOPICS},
        "drops": drops, "drops_total": sum(drops.values()),
        "shortfall_vs_nominal": {t: round(seconds * hz) + (t == "clock/clock") - recorded.get(t, 0)
                                 for t, hz in RATES_HZ.items()},
        "recorded_seq_gaps": {t: (max(x[2] for x in v) + 1 - len({x[2] for x in v}) if v else 0)
                              for t, v in times.items()},
        "messages_total": info["messages"], "payload_bytes": payload_bytes, "file_bytes": info["size_bytes"],
        "chunks": info["chunks"], "compression_ratio": uncompressed / compressed if compressed else None,
        "sim_s": sim_s, "sensor_receive_wall_s": sensor_wall_s,
        "mb_per_s_sim": payload_bytes / 1e6 / sim_s, "mb_per_s_wall": payload_bytes / 1e6 / sensor_wall_s,
        "file_mb_per_s_sim": info["size_bytes"] / 1e6 / sim_s,
        "achieved_real_time_factor": sim_s / ((clock[-1][1] - clock[0][1]) / 1e9),
        "recorder_receive_lag_ms": {"p50": lags[len(lags) // 2], "p99": lags[int(len(lags) * 0.99)], "max": lags[-1]},
        "running_window_wall_s": window_s, "recorder_cpu_s_running_window": rec_cpu,
        "recorder_cpu_pct_of_core": 100 * rec_cpu / window_s if rec_cpu else None,
        "recorder_queue_depth_max": max((d for _, d in queue_depths), default=None),
        "recorder_queue_depth_at_stopping": ([d for t, d in queue_depths if t <= (window[1] or 0)] or [None])[-1],
        "recorder_inbox_growth_items_per_s": growth,
        "recorder_inbox_bound": {"items": QUEUE_ITEMS, "bytes": QUEUE_BYTES},
        "recorder_peak_rss_mb": sampler.recorder_peak_rss / 1e6,
        "recorder_exit_after_stopping_s": recorder_end - window[1] if recorder_end and window[1] else None,
        "write_mb_per_s_wall": payload_bytes / 1e6 / (recorder_end - first_received) if recorder_end else None,
    }


def run_row(tmp: Path, name: str, compression: str | None, seconds: float) -> dict:
    mission = tmp / f"{name}.yaml"
    mission.write_text(MISSION.format(seconds=seconds, enabled="false" if compression is None else "true",
                                      compression=compression or "none"))
    out = tmp / f"run-{name}"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "run", str(mission), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    sampler = CpuSampler(proc.pid)
    sampler.start()
    try:
        _, err = proc.communicate(timeout=seconds * 10 + 180)
    except subprocess.TimeoutExpired:
        proc.kill()  # its children die with it (PR_SET_PDEATHSIG)
        _, err = proc.communicate()
    wall = time.monotonic() - started
    sampler.done.set()
    sampler.join()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    err = " ".join(err.split())  # rich wraps lines at 80 columns when stderr is not a terminal
    ended = re.search(r"sim ([\d.]+) s, wall ([\d.]+) s\)", err)
    row = {"compression": compression, "recorder_enabled": compression is not None, "exit_code": proc.returncode,
           "run_cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
           "process_wall_s": wall, "cpu_s_by_process": dict(sorted(sampler.cpu_s.items())),
           "supervisor_sim_s": float(ended[1]) if ended else None,
           "supervisor_wall_s_incl_startup": float(ended[2]) if ended else None,
           "stderr_tail": err[-600:]}
    row["run_cpu_pct_of_machine"] = 100 * row["run_cpu_s"] / wall / psutil.cpu_count()
    if compression is not None:
        try:
            row.update(analyse(out / "recording.mcap", sampler, seconds))
        except Exception as exc:  # report, do not hide
            row["analysis_error"] = f"{type(exc).__name__}: {exc}"
    shutil.rmtree(out, ignore_errors=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="sim seconds per run (real-time factor 1)")
    a = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory(prefix="qam-bench-recorder-", dir="/tmp") as tmp:
        for name, compression in ROWS.items():
            rows[name] = run_row(Path(tmp), name, compression, a.seconds)
            r = rows[name]
            print(f"{name:>12}: exit {r['exit_code']}, run CPU {r['run_cpu_s']:.1f} s" + ("" if "drops" not in r else
                  f", {r['mb_per_s_sim']:.1f} MB/s (sim), drops {r['drops_total']}, recorder "
                  f"{r['recorder_cpu_pct_of_core'] or float('nan'):.0f} % of a core, file {r['file_bytes'] / 1e6:.0f} MB,"
                  f" ratio {r['compression_ratio']:.3f}, RTF {r['achieved_real_time_factor']:.3f}, inbox max "
                  f"{r['recorder_queue_depth_max']}, exit {r['recorder_exit_after_stopping_s']:.1f} s after stopping"), flush=True)
    off = rows["recorder_off"]["run_cpu_s"]
    for name in ("none", "lz4", "zstd"):
        rows[name]["run_cpu_s_over_recorder_off"] = rows[name]["run_cpu_s"] - off
    write_result("recorder", {
        "load": "30 Hz 1280x720 rgb8 + 30 Hz 1280x720 32FC1 + 100 Hz joint states (components.demo.sensors)",
        "sim_seconds": a.seconds, "real_time_factor": 1.0, "load_average_1m_at_end": psutil.getloadavg()[0],
        "units": {"mb": "1e6 bytes", "cpu_pct_of_core": "100 = one core busy"},
        "target": "drops_total == 0 for every compression", "rows": rows})


if __name__ == "__main__":
    main()
