"""The mission file: which nodes run, how they are wired, and how the run is clocked and recorded.

``qam schema mission`` prints the JSON Schema of :class:`Mission`.
"""
from __future__ import annotations

import ipaddress
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from schemas.robot import RobotSpec
from schemas.scene import SceneSpec
from schemas.site import SiteSpec

NAME_PATTERN = r"^[a-z][a-z0-9_]*$"
COMPONENT_PATTERN = r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$"
RESERVED_NODE_NAMES = {"runtime", "recorder", "clock_builtin"}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RestartPolicy(_Strict):
    policy: Literal["never", "on-failure"] = Field("never", description="restart a node that exits with an error?")
    max_restarts: int = Field(3, ge=0, description="restarts allowed before the mission aborts")
    backoff_s: float = Field(0.5, ge=0, description="wait before the first restart; doubles each time")


class NodeSpec(_Strict):
    name: str = Field(pattern=NAME_PATTERN, description="unique node name; its outputs are <name>/<output>")
    component: str = Field(pattern=COMPONENT_PATTERN, description="python path 'package.module:Class'")
    config: dict[str, Any] = Field(default_factory=dict, description="validated by the component's Config")
    inputs: dict[str, str | list[str]] = Field(default_factory=dict, description="input name -> '<node>/<output>', "
                                               "or a list of them (several publishers, one handler)")
    calls: dict[str, str] = Field(default_factory=dict, description="client name -> '<node>/<service>'")
    restart: RestartPolicy = Field(default_factory=RestartPolicy)
    queues: dict[str, Literal["all", "latest"]] = Field(default_factory=dict, description="input name -> queue "
                                                        "policy (overrides the component's): 'all' handles every "
                                                        "message (lossless, back-pressure), 'latest' only the newest")
    host: str = Field("local", description="which launcher starts it (qam run --host NAME)")
    connect: list[str] = Field(default_factory=list, description="zenoh endpoints this node connects to instead of the launcher's")

    @field_validator("inputs", "calls")
    @classmethod
    def _refs(cls, v: dict) -> dict:
        for key, refs in v.items():
            if isinstance(refs, list) and not refs:
                raise ValueError(f"{key}: an empty list wires nothing")
            for ref in refs if isinstance(refs, list) else [refs]:
                parts = ref.split("/", 1)
                if len(parts) != 2 or not all(parts):
                    raise ValueError(f"{key}: {ref!r} is not '<node>/<output>'")
        return v

    def sources(self, name: str) -> list[str]:
        """The topics wired to input ``name`` (none when it is not wired)."""
        refs = self.inputs.get(name)
        return [] if refs is None else (list(refs) if isinstance(refs, list) else [refs])

    def all_sources(self) -> list[str]:
        return [ref for name in self.inputs for ref in self.sources(name)]


def _is_loopback(endpoint: str) -> bool:
    # endpoints look like tcp/127.0.0.1:7447, udp/[::1]:7447, tcp/localhost:7447
    try:
        _, addr = endpoint.split("/", 1)
        host = addr.rsplit(":", 1)[0].strip("[]")
    except ValueError:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class BusConfig(_Strict):
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"],
                              description="where the launcher's router listens; port 0 = a free port")
    connect: list[str] = Field(default_factory=list, description="other launchers/routers to join (multi-host)")
    allow_remote: bool = Field(False, description="permit listening on non-loopback addresses")
    shared_memory: bool = Field(True, description="zenoh shared memory for large payloads on one host")
    shm_pool_mb: int = Field(64, ge=0, le=4096, description="each node's shared-memory pool for the bulk of large "
                             "messages (images, clouds); memory is used only as written; 0 = let zenoh copy")

    @property
    def shm_pool_bytes(self) -> int:
        return self.shm_pool_mb * 1024 * 1024 if self.shared_memory else 0

    @model_validator(mode="after")
    def _loopback_only(self) -> "BusConfig":
        for ep in self.listen:
            if not self.allow_remote and not _is_loopback(ep):
                raise ValueError(f"listen endpoint {ep!r} is not on loopback; set bus.allow_remote: true to expose the bus")
        return self


class ClockConfig(_Strict):
    provider: str = Field("builtin", description="'builtin' or the name of a node whose output 'clock' is the sim clock")
    rate_hz: float = Field(100.0, gt=0, le=10000, description="builtin clock tick rate (sim time)")
    real_time_factor: float | None = Field(1.0, gt=0, description="sim seconds per wall second; null = as fast as possible")
    lockstep: bool = Field(False, description="release a tick only when every message of the previous one has been "
                           "handled, in a fixed order: two runs with the same seed record the same messages")


class RecorderConfig(_Strict):
    enabled: bool = True
    chunk_seconds: float = Field(1.0, gt=0, le=60, description="a chunk is closed at least this often")
    compression: Literal["none", "lz4", "zstd"] = Field("none", description="none keeps up with 2 RGB-D streams on 2 cores (bench/recorder.py); lz4/zstd save disk")
    exclude: list[str] = Field(default_factory=list, description="topic prefixes not to record")
    drain_timeout_s: float = Field(60.0, gt=0, description="stopping nodes wait up to this long (wall) for the recorder to write their last messages")


class Mission(_Strict):
    name: str = Field(pattern=NAME_PATTERN)
    description: str = ""
    seed: int = Field(0, ge=0, description="the only source of randomness in the run")
    duration_s: float | None = Field(None, gt=0, description="sim-time length; null = until stop_when or Ctrl-C")
    stop_when: list[str] = Field(default_factory=list, description="nodes whose 'done' ends the mission")
    heartbeat_timeout_s: float = Field(5.0, gt=0, description="a node silent this long (wall time), and not "
                                       "using the CPU meanwhile, is killed")
    ready_timeout_s: float = Field(60.0, gt=0, description="how long nodes may take to become ready (extended "
                                   "while one of them is still computing)")
    bus: BusConfig = Field(default_factory=BusConfig)
    clock: ClockConfig = Field(default_factory=ClockConfig)
    recorder: RecorderConfig = Field(default_factory=RecorderConfig)
    scene: SceneSpec | None = Field(None, description="simulated world (room, wall mockup, defects): the truth, "
                                    "read only by the simulator and the evaluator")
    site: SiteSpec | None = Field(None, description="what the robot knows of the site before it starts")
    robot: RobotSpec = Field(default_factory=RobotSpec, description="how the real robot differs from its model "
                             "(encoder noise, calibration and hand-eye errors); the simulator draws them")
    defs: dict[str, Any] = Field(default_factory=dict, description="values named once and reused below with YAML "
                                 "anchors (defs: {target: &target {...}} ... box: *target); not read otherwise")
    nodes: list[NodeSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _names(self) -> "Mission":
        seen: set[str] = set()
        for i, n in enumerate(self.nodes):
            if n.name in seen:
                raise ValueError(f"nodes[{i}].name: duplicate node name {n.name!r}")
            if n.name in RESERVED_NODE_NAMES:
                raise ValueError(f"nodes[{i}].name: {n.name!r} is reserved")
            seen.add(n.name)
        for s in self.stop_when:
            if s not in seen:
                raise ValueError(f"stop_when: no node named {s!r}")
        if self.clock.provider not in ("builtin", *seen):
            raise ValueError(f"clock.provider: no node named {self.clock.provider!r}")
        return self

    @model_validator(mode="after")
    def _site_in_room(self) -> "Mission":
        """A site larger than the simulated room would send the robot exploring through walls."""
        if self.site is None or self.scene is None:
            return self
        (ox, oy), (sx, sy, sz) = self.scene.room.origin_m, self.scene.room.size_m
        lo, hi = self.site.bounds.min_m, self.site.bounds.max_m
        if lo[0] < ox - 1e-6 or lo[1] < oy - 1e-6 or lo[2] < -1e-6 or hi[0] > ox + sx + 1e-6 \
                or hi[1] > oy + sy + 1e-6 or hi[2] > sz + 1e-6:
            raise ValueError(f"site.bounds {list(lo)}..{list(hi)} reaches outside the simulated room "
                             f"{[ox, oy, 0.0]}..{[ox + sx, oy + sy, sz]} (scene.room)")
        if abs(self.site.track.length_m - self.scene.track_length_m) > 1e-6:
            raise ValueError(f"site.track.length_m {self.site.track.length_m} differs from the simulated track "
                             f"(scene.track_length_m {self.scene.track_length_m})")
        return self

    @property
    def clock_node(self) -> str:
        """The node that keeps sim time: the builtin ``clock`` or the provider (a simulator)."""
        return "clock" if self.clock.provider == "builtin" else self.clock.provider

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)
