"""Benchmark-only nodes: a closed-loop ping/pong over the qam node API.

The pinger reads the wall clock to time round trips. That is exactly what processing nodes must
never do (it breaks ``replay --verify``), so these nodes live in ``bench/`` and nowhere else.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from pydantic import Field

from runtime.node import Node, NodeConfig
from schemas.sensors import RawImage
from schemas.std import Text


def make_payload(kind: str, size: int):
    """A message whose encoded size is ``size`` bytes (near enough): text JSON or a mono8 image."""
    if kind == "text":
        overhead = len(Text.codec().encode(Text(text="")))
        return Text(text="x" * max(0, size - overhead))
    if kind == "rgb":
        return RawImage.from_numpy(np.zeros((480, 640, 3), np.uint8), "rgb8")
    return RawImage.from_numpy(np.zeros((1, size), np.uint8), "mono8")


class _PingConfig(NodeConfig):
    kind: str = Field("text", pattern="^(text|image|rgb)$")
    size: int = Field(100, ge=1)
    rounds: int = Field(2000, ge=1)
    warmup: int = Field(200, ge=0)
    result_path: str


class _Pinger(Node):
    Config = _PingConfig
    step_hz = 1.0

    def setup(self) -> None:
        self.payload = make_payload(self.config.kind, self.config.size)
        self.rtts: list[int] = []
        self.sent_at = 0
        self.started = False
        self.finished = False

    def _send(self) -> None:
        self.sent_at = time.perf_counter_ns()
        self.publish("ping", self.payload)

    def on_step(self) -> None:
        if not self.started:
            self.started = True
            self.t0 = time.perf_counter_ns()
            self._send()

    def on_pong(self, msg) -> None:
        now = time.perf_counter_ns()
        self.rtts.append(now - self.sent_at)
        if len(self.rtts) == self.config.warmup:
            self.t0 = now
        if len(self.rtts) < self.config.warmup + self.config.rounds:
            self._send()
        elif not self.finished:
            self.finished = True
            rtts = np.array(self.rtts[self.config.warmup:]) / 1e6
            result = {"p50_ms": float(np.percentile(rtts, 50)), "p99_ms": float(np.percentile(rtts, 99)),
                      "mean_ms": float(rtts.mean()), "rounds": len(rtts),
                      "round_trips_per_s": len(rtts) / ((now - self.t0) / 1e9),
                      "encoded_bytes": len(type(self.payload).codec().encode(self.payload))}
            Path(self.config.result_path).write_text(json.dumps(result))
            self.done("measured")


class _Ponger(Node):
    def on_ping(self, msg) -> None:
        self.publish("pong", msg)


class TextPinger(_Pinger):
    inputs = {"pong": Text}
    outputs = {"ping": Text}


class TextPonger(_Ponger):
    inputs = {"ping": Text}
    outputs = {"pong": Text}


class ImagePinger(_Pinger):
    inputs = {"pong": RawImage}
    outputs = {"ping": RawImage}


class ImagePonger(_Ponger):
    inputs = {"ping": RawImage}
    outputs = {"pong": RawImage}
