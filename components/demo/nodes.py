"""Small nodes that show the node API and exercise the runtime (used by the demo missions and tests).

- :class:`Counter`      a source: a timer publishes 0, 1, 2, … (optionally noisy, from the seeded rng);
- :class:`Scaler`       a transform: multiplies its input;
- :class:`Adder`        a two-input node: sums the latest value of each input;
- :class:`Accumulator`  a stateful sink-and-transform: running sum, so order of inputs matters;
- :class:`WallClockNoise` deliberately nondeterministic (reads the wall clock and the global RNG);
- :class:`Crasher`      raises after N inputs (restart-policy tests);
- :class:`Doubler`      a service; :class:`Caller` calls it on every input;
- :class:`SlowWorker`   takes a fixed wall time per input (a CPU-heavy detector, for drain tests).
"""
from __future__ import annotations

import random  # allow-wallclock: WallClockNoise is deliberately nondeterministic (verify must catch it)
import time  # allow-wallclock: see WallClockNoise and SlowWorker

from pydantic import Field

from runtime.node import Node, NodeConfig
from schemas.std import Scalar


class Counter(Node):
    class Config(NodeConfig):
        rate_hz: float = Field(10.0, gt=0, description="publish rate in sim time")
        noise: float = Field(0.0, ge=0, description="std-dev of seeded gaussian noise added to each value")
        count: int | None = Field(None, ge=1, description="say done after this many values")

    outputs = {"value": Scalar}
    timers = {"tick": 0.1}

    def setup(self) -> None:
        self.timers = {"tick": 1.0 / self.config.rate_hz}
        self.n = 0

    def on_tick(self) -> None:
        if self.config.count is not None and self.n >= self.config.count:
            return
        noise = self.rng.normal(0.0, self.config.noise) if self.config.noise else 0.0
        self.publish("value", Scalar(value=self.n + noise))
        self.n += 1
        if self.config.count is not None and self.n == self.config.count:
            self.done(f"published {self.n} values")


class Scaler(Node):
    class Config(NodeConfig):
        gain: float = 2.0

    inputs = {"value": Scalar}
    outputs = {"scaled": Scalar}

    def on_value(self, msg: Scalar) -> None:
        self.publish("scaled", Scalar(header=msg.header, value=msg.value * self.config.gain))


class Adder(Node):
    inputs = {"a": Scalar, "b": Scalar}
    outputs = {"sum": Scalar}

    def setup(self) -> None:
        self.latest = {"a": 0.0, "b": 0.0}

    def _update(self, port: str, msg: Scalar) -> None:
        self.latest[port] = msg.value
        self.publish("sum", Scalar(value=self.latest["a"] + self.latest["b"]))

    def on_a(self, msg: Scalar) -> None:
        self._update("a", msg)

    def on_b(self, msg: Scalar) -> None:
        self._update("b", msg)


class Accumulator(Node):
    inputs = {"value": Scalar}
    outputs = {"total": Scalar}

    def setup(self) -> None:
        self.total = 0.0

    def on_value(self, msg: Scalar) -> None:
        self.total = self.total * 0.5 + msg.value + float(self.rng.random())
        self.publish("total", Scalar(value=self.total))


class WallClockNoise(Node):
    """Breaks the rules on purpose: ``replay --verify`` must catch it."""

    inputs = {"value": Scalar}
    outputs = {"noisy": Scalar}

    def on_value(self, msg: Scalar) -> None:
        self.publish("noisy", Scalar(value=msg.value + random.random() + time.time() % 1.0))  # allow-wallclock


class Crasher(Node):
    class Config(NodeConfig):
        fail_after: int = Field(3, ge=0, description="raise on this input number (0-based)")
        only_first_incarnation: bool = Field(False, description="after a restart, stop failing")

    inputs = {"value": Scalar}
    outputs = {"passed": Scalar}

    def setup(self) -> None:
        self.n = 0

    def on_value(self, msg: Scalar) -> None:
        if self.n == self.config.fail_after and not (self.config.only_first_incarnation and self.incarnation > 0):
            raise ValueError(f"deliberate failure on input {self.n}")
        self.n += 1
        self.publish("passed", msg)


class SlowWorker(Node):
    """Stands in for a heavy handler: each input occupies it for ``work_s`` of wall time. Its output
    depends only on its input, so it stays deterministic (sleeping reads no clock)."""

    class Config(NodeConfig):
        work_s: float = Field(0.3, ge=0, le=10)
        setup_s: float = Field(0.0, ge=0, le=60, description="wall time setup takes (a node loading a model)")
        hold_gil: bool = Field(False, description="compute instead of sleeping, never letting go of Python's "
                               "lock (as a long native call does): its heartbeat thread cannot beat meanwhile")

    inputs = {"value": Scalar}
    outputs = {"done": Scalar}

    def setup(self) -> None:
        self._occupy(self.config.setup_s)

    def on_value(self, msg: Scalar) -> None:
        self._occupy(self.config.work_s)
        self.publish("done", Scalar(header=msg.header, value=msg.value))

    def _occupy(self, seconds: float) -> None:
        if not self.config.hold_gil:
            time.sleep(seconds)  # allow-wallclock: occupies the node, reads no clock
            return
        import sys

        before = sys.getswitchinterval()
        sys.setswitchinterval(1000.0)  # no other thread runs until this is done
        end = time.perf_counter() + seconds  # allow-wallclock: busy for the time, reads no clock
        while time.perf_counter() < end:  # allow-wallclock: as above
            pass
        sys.setswitchinterval(before)


class Doubler(Node):
    services = {"double": (Scalar, Scalar)}

    def on_double(self, request: Scalar) -> Scalar:
        return Scalar(value=request.value * 2)


class Caller(Node):
    inputs = {"value": Scalar}
    outputs = {"result": Scalar}
    clients = {"doubler": (Scalar, Scalar)}

    def on_value(self, msg: Scalar) -> None:
        reply = self.call("doubler", Scalar(value=msg.value), timeout_s=5.0)
        self.publish("result", Scalar(value=reply.value + 1))
