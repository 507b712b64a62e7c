"""The node API: a component is a small class with typed ports and handlers.

    class Scaler(Node):
        class Config(NodeConfig):
            gain: float = 2.0
        inputs = {"value": Scalar}
        outputs = {"scaled": Scalar}

        def on_value(self, msg: Scalar) -> None:
            self.publish("scaled", Scalar(value=msg.value * self.config.gain))

Handlers, all called one at a time on the node's single processing thread:
  ``on_start()``                 once, when the mission starts (every node is ready);
  ``on_<input>(msg)``            a message arrived on an input (a whole capture for an input of
                                 type ``schemas.capture.Capture``);
  ``on_<timer>()``               a timer in ``timers`` (period in sim seconds) came due;
  ``on_step()``                  free-running sources (``step_hz``), paced by the runtime;
  ``on_<service>(req) -> reply`` a request on a service in ``services``.
Time comes only from :meth:`now` (the sim clock), randomness only from :attr:`rng` (seeded by the
mission seed and the node name). That is what lets ``qam replay --verify`` re-run a node exactly.
Inputs queue with policy ``all`` (every message, in order; a slow handler slows its producers) or
``latest`` (``input_queues = {"capture": "latest"}``, or the mission's ``queues:``): a slow node
then handles the newest message and skips the ones it had no time for, without holding anyone up.
What a node publishes in ``setup()`` goes out when the mission starts, when everyone listens.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from schemas.message import Message

if TYPE_CHECKING:
    from pathlib import Path

    from runtime.executor import Executor
    from schemas.mission import Mission


class NodeConfig(BaseModel):
    """Base of every component's ``Config``: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


class CallTimeout(RuntimeError):
    """A service call got no reply in time."""


class Node:
    Config: ClassVar[type[NodeConfig]] = NodeConfig
    inputs: ClassVar[dict[str, type[Message]]] = {}
    optional_inputs: ClassVar[frozenset[str]] = frozenset()  # may be left unwired in a mission
    input_queues: ClassVar[dict[str, str]] = {}  # input -> "all" (default) | "latest"
    outputs: ClassVar[dict[str, type[Message]]] = {}
    bundle_parts: ClassVar[dict[str, tuple[str, ...]]] = {}  # manifest output -> the outputs it joins
    bundle_sensors: ClassVar[dict[str, frozenset[str]]] = {}  # bundle input -> the sensors whose data it needs (default all)
    timers: ClassVar[dict[str, float]] = {}
    services: ClassVar[dict[str, tuple[type[Message], type[Message]]]] = {}
    clients: ClassVar[dict[str, tuple[type[Message], type[Message]]]] = {}
    step_hz: ClassVar[float | None] = None
    uses_clock: ClassVar[bool] = False

    # Filled in by the executor before setup().
    name: str
    config: Any
    rng: np.random.Generator
    incarnation: int
    mission: "Mission"  # the validated mission, read-only; its ``scene`` only for truth holders (runtime.truth)
    run_dir: "Path | None"  # the run folder, for artefacts (a scratch folder under replay --verify)
    _executor: "Executor"

    def setup(self) -> None:
        """Called once before the first event."""

    def on_start(self) -> None:
        """Called once when the mission starts: every node is ready and listening."""

    def teardown(self) -> None:
        """Called once on a clean stop."""

    def now(self) -> int:
        """Sim time in ns: the latest clock tick (or input stamp) this node has consumed."""
        return self._executor.now_ns

    def now_s(self) -> float:
        return self._executor.now_ns * 1e-9

    def publish(self, output: str, msg: Message) -> int | None:
        """Send ``msg`` on an output; returns its seq (None in ``setup``: it goes out at start)."""
        return self._executor.publish(output, msg)

    def call(self, client: str, request: Message, timeout_s: float = 10.0) -> Message:
        """Send a request on a client port and block until its reply (raises CallTimeout)."""
        return self._executor.call(client, request, timeout_s)

    def log(self, message: str, level: str = "info") -> None:
        self._executor.log(level, message)

    def done(self, detail: str = "") -> None:
        """This node has finished its job (a mission may end on it: ``stop_when``)."""
        self._executor.done(detail)

    def set_time(self, stamp_ns: int) -> None:
        """Clock providers only: advance this node's notion of sim time."""
        self._executor.now_ns = max(self._executor.now_ns, int(stamp_ns))

    def step_rate(self) -> float | None:
        """Steps per sim second for free-running sources (default: the class's ``step_hz``)."""
        return self.step_hz

    @classmethod
    def port_types(cls) -> dict[str, type[Message]]:
        """Every output topic suffix this component publishes, with its type."""
        out = dict(cls.outputs)
        for svc, (_, reply) in cls.services.items():
            out[f"{svc}/reply"] = reply
        return out
