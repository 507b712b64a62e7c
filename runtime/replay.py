"""``qam replay REC``: publish a recording back onto the bus for live nodes and tools.

Messages go out in log-time (sim-time) order, byte for byte as recorded (each carries its own
header: seq, stamp, incarnation, source), paced by sim time divided by ``speed`` (``None`` = as fast as possible).
Live nodes join with ``qam run MISSION --join ENDPOINT --namespace NS``, or any zenoh client
subscribes to ``qam/<NS>/**``.
"""
from __future__ import annotations

import signal
import time
from pathlib import Path

from runtime.bus import Bus, router_config
from runtime.console import Console
from runtime.errors import QamError
from runtime.recording import Recording, resolve_recording
from runtime.verify import load_mission_of


def replay_recording(path: str | Path, *, console: Console, speed: float | None = 1.0,
                     topics: list[str] | None = None, start_s: float | None = None, end_s: float | None = None,
                     listen: list[str] = ("tcp/127.0.0.1:7447",), connect: list[str] = (),
                     namespace: str | None = None, include_runtime: bool = False, wait_s: float = 0.5) -> int:
    if speed is not None and speed <= 0:
        raise QamError(f"--speed must be > 0 (got {speed})")
    path = resolve_recording(path)
    with Recording(path) as rec:
        mission = load_mission_of(rec)
        known = set(rec.topics)
        if topics:
            missing = [t for t in topics if t not in known]
            if missing:
                raise QamError(f"not in {path}: {', '.join(missing)} (topics: {', '.join(sorted(known))})")
            chosen = list(topics)
        else:
            chosen = sorted(t for t in known if include_runtime or not t.startswith("_"))
        ns = namespace or rec.metadata().get("qam.run", {}).get("namespace", "replay")
        bus = Bus.open(router_config(list(listen), list(connect), mission.bus.shared_memory), ns)
        stop = {"now": False}
        old = signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
        try:
            pubs = {t: bus.publisher(t) for t in chosen}
            console.info(f"replaying {path} on {', '.join(listen or connect)} namespace {ns!r}"
                         f" ({'max speed' if speed is None else f'{speed:g}x'})")
            time.sleep(wait_s)  # let subscribers that are already connected learn our publishers
            start_ns = int(start_s * 1e9) if start_s is not None else None
            end_ns = int(end_s * 1e9) if end_s is not None else None
            t0_sim = t0_wall = None
            sent = 0
            for m in rec.messages(topics=chosen, start_ns=start_ns, end_ns=end_ns):
                if stop["now"]:
                    break
                if speed is not None:
                    if t0_sim is None:
                        t0_sim, t0_wall = m.log_time, time.monotonic()
                    delay = (m.log_time - t0_sim) / 1e9 / speed - (time.monotonic() - t0_wall)
                    if delay > 0:
                        time.sleep(delay)
                pubs[m.topic].put(m.data)  # as recorded, malformed samples included
                sent += 1
            console.info(f"replayed {sent} messages")
            time.sleep(0.2)
            return sent
        finally:
            signal.signal(signal.SIGINT, old)
            bus.close()
