"""The builtin sim clock: ticks at ``rate_hz`` of sim time, paced by the mission's real-time factor.

Used when ``clock.provider`` is ``builtin``; a simulator node that steps physics provides the clock
itself instead.
"""
from __future__ import annotations

from pydantic import Field

from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.std import Clock as ClockMsg


class Clock(Node):
    class Config(NodeConfig):
        rate_hz: float = Field(100.0, gt=0)
        real_time_factor: float | None = Field(1.0, gt=0)
        duration_s: float | None = Field(None, gt=0, description="stop ticking (and say done) at this sim time")

    outputs = {"clock": ClockMsg}

    def setup(self) -> None:
        self.period_ns = int(round(1e9 / self.config.rate_hz))
        self.ticks = 0
        self.end_ns = None if self.config.duration_s is None else int(round(self.config.duration_s * 1e9))
        self.finished = False

    def step_rate(self) -> float:
        return self.config.rate_hz

    def on_step(self) -> None:
        if self.finished:
            return
        t = self.ticks * self.period_ns
        self.set_time(t)
        self.publish("clock", ClockMsg(header=Header(stamp_ns=t), real_time_factor=self.config.real_time_factor))
        self.ticks += 1
        if self.end_ns is not None and t >= self.end_ns:
            self.finished = True
            self.done(f"sim time reached {self.config.duration_s} s")
