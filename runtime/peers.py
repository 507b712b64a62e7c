"""What a stopping node waits for: its consumers, and the recorder, to have its last messages.

A zenoh session that closes drops what still waits in its send queues; when a consumer is behind
(back-pressure), those would be the last messages it needed. Every node's heartbeat says the
highest seq it has handled (or the recorder written) per topic and incarnation; a stopping node
keeps its session open until everyone who consumes its topics is there. Peers that said they
stopped or failed, or were not heard from for ``PEER_ALIVE_S`` (crashed, elsewhere), are not
waited for. The same watch tells a lockstep consumer whether the producer of a granted message that
has not come can still hand it on (``producer_alive``).
"""
from __future__ import annotations

import sys
import time

from runtime.bus import RawMessage
from schemas.mission import Mission
from schemas.std import Heartbeat, Lifecycle

STALL_S = 10.0  # stop waiting for consumers that make no progress for this long
PEER_ALIVE_S = 10.0  # a peer heard from this recently is waited for (a back-pressured peer's
# heartbeats queue behind its data and can be seconds late), unless it said it stopped or failed
PRODUCER_SILENT_S = 300.0  # a producer not heard from for this long cannot hand on what it owes. Long: a
# node in a native call that holds Python's lock does not beat (seed 5's registrar, four heavy processes on
# 2 cores, was silent for 31 s), and the supervisor says when a node it runs is gone ("aborted", or
# "restarting" with a new incarnation) and, while one computes without beating, that it is "running"
# (heard from, through it); this is for a producer nobody supervises here


def consumers_by_wiring(mission: Mission, me: str) -> dict[str, set[str]]:
    """topic -> the peers that consume it, by the mission's wiring (inputs and service replies)."""
    wanted: dict[str, set[str]] = {}
    for n in mission.nodes:
        for ref in n.all_sources() + [f"{r}/reply" for r in n.calls.values()]:
            if ref.split("/", 1)[0] == me and n.name != me:
                wanted.setdefault(ref, set()).add(n.name)
    return wanted


class PeerWatch:
    """Peers' heartbeats (what they have seen) and lifecycles (who is gone), from zenoh threads."""

    def __init__(self, mission: Mission, me: str, incarnation: int):
        self.mission, self.me, self.incarnation = mission, me, incarnation
        self.peers: dict[str, tuple[dict[str, int], float]] = {}  # node -> (seen seqs, when heard)
        self.gone: set[str] = set()
        self.heard: dict[str, tuple[int, float]] = {}  # node -> (newest incarnation, when last heard)
        self.started = time.monotonic()

    def _heard(self, node: str, incarnation: int) -> None:
        newest = max(incarnation, self.heard.get(node, (incarnation, 0.0))[0])
        self.heard[node] = (newest, time.monotonic())

    def on_beat(self, raw: RawMessage) -> None:
        try:
            beat = Heartbeat.codec().decode(raw.payload)
        except Exception:
            return
        self.peers[beat.node] = (beat.seen_seq, time.monotonic())
        self._heard(beat.node, beat.incarnation)

    def on_life(self, raw: RawMessage) -> None:
        try:
            ev = Lifecycle.codec().decode(raw.payload)
        except Exception:
            return
        self._heard(ev.node, ev.incarnation)
        if ev.state in ("stopped", "failed", "aborted"):  # "aborted": the supervisor's word for it
            self.gone.add(ev.node)
        elif ev.state in ("starting", "ready"):  # restarted
            self.gone.discard(ev.node)

    def producer_alive(self, node: str, incarnation: int) -> str | None:
        """None while ``node``'s ``incarnation`` may still hand on what it published; else why not:
        it (or its supervisor) said it stopped, failed or was aborted, a newer incarnation took its
        place, or it has been silent for ``PRODUCER_SILENT_S``."""
        newest, at = self.heard.get(node, (incarnation, self.started))
        if newest > incarnation:
            return f"{node} was restarted (incarnation {newest})"
        if node in self.gone:
            return f"{node} has stopped"
        silent = time.monotonic() - at
        return f"{node} has not been heard from for {silent:.0f} s" if silent >= PRODUCER_SILENT_S else None

    def await_consumers(self, sent: dict[str, int]) -> None:
        """Block until every consumer of ``sent`` (topic -> messages published) has seen them all."""
        excluded = tuple(self.mission.recorder.exclude)
        consumers = consumers_by_wiring(self.mission, self.me)
        required: dict[tuple[str, str], int] = {}
        for topic, n in sent.items():
            if n == 0:
                continue
            key = f"{topic}#{self.incarnation}"
            if self.mission.recorder.enabled and not (excluded and topic.startswith(excluded)):
                required[("recorder", key)] = n - 1
            for peer in consumers.get(topic, ()):
                required[(peer, key)] = n - 1
        last = {f"{t}#{self.incarnation}": n - 1 for t, n in sent.items() if n > 0}
        timeout = min(self.mission.recorder.drain_timeout_s, STALL_S)
        progress, since, missing = None, time.monotonic(), {}
        while time.monotonic() - since < timeout:
            now = time.monotonic()
            alive = {p: seen for p, (seen, at) in self.peers.items()
                     if now - at < PEER_ALIVE_S and p != self.me and p not in self.gone}
            # consumers not in the wiring (timer-driven nodes reading the clock) show up by consuming
            for p, seen in alive.items():
                for key, seq in last.items():
                    if key in seen:
                        required.setdefault((p, key), seq)
            missing = {(p, k): seq for (p, k), seq in required.items() if p in alive and alive[p].get(k, -1) < seq}
            if not missing:
                return
            now_progress = tuple(sorted((p, k, alive[p].get(k, -1)) for p, k in missing))
            if now_progress != progress:  # they are getting through our messages
                progress, since = now_progress, now
            time.sleep(0.05)
        print(f"node {self.me!r}: {sorted({p for p, _ in missing})} still behind on "
              f"{sorted({k for _, k in missing})} (no progress for {timeout:g} s); exiting anyway",
              file=sys.stderr, flush=True)
