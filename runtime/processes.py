"""The launcher's child processes: how they are started, with what environment, and their state.

Children get SIGKILL if the launcher dies (PR_SET_PDEATHSIG), so no run leaves orphans; they run
with a fixed hash seed (set order must not differ between runs) and allocator settings for frames.
"""
from __future__ import annotations

import collections
import ctypes
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from schemas.mission import Mission, NodeSpec

REPO_ROOT = Path(__file__).resolve().parent.parent
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass


# glibc serves blocks above 128 KiB with a fresh mmap and unmaps them on free, so every camera
# frame page-faults its way in again (~0.6 ms per MB, 10x a memcpy; bench/codecs.py). Frames up
# to 32 MiB (glibc's ceiling for this knob) come from the reused heap instead.
ALLOCATOR_ENV = {"MALLOC_MMAP_THRESHOLD_": "33554432", "MALLOC_TRIM_THRESHOLD_": "268435456",
                 "MALLOC_ARENA_MAX": "1"}  # one arena: zenoh threads allocate, the handler thread frees


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONHASHSEED"] = "0"  # str hashes (set order) must not differ between runs
    env["PYTHONUNBUFFERED"] = "1"
    env.update(ALLOCATOR_ENV)
    env["PYTHONPATH"] = os.pathsep.join([os.getcwd(), str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def spawn(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, env=child_env(), start_new_session=True,
                            preexec_fn=_die_with_parent, cwd=os.getcwd())


@dataclass
class Child:
    name: str
    spec: NodeSpec | None
    proc: subprocess.Popen | None = None
    incarnation: int = 0
    restarts: int = 0
    state: str = "starting"
    ready: bool = False
    last_error: str = ""
    last_heartbeat: float = 0.0
    cpu_s: float | None = None  # the process's CPU time when its heartbeats were last overdue
    restart_at: float | None = None
    output: collections.deque = field(default_factory=lambda: collections.deque(maxlen=40))
    stdout_lines: list = field(default_factory=list)


def stop_layers(mission: Mission, names: list[str]) -> list[list[str]]:
    """Layers in data-flow order (producers first; service callers before servers).

    The clock is everyone's producer (timers run on it, though no mission wiring says so): it stops
    first, and waits until its consumers have caught up with its last tick (``live``)."""
    clock = mission.clock_node
    deps: dict[str, set[str]] = {n: {clock} if clock in names else set() for n in names}
    for n in mission.nodes:
        if n.name not in deps:
            continue
        for ref in n.all_sources():
            src = ref.split("/")[0]
            if src in deps and src != n.name:
                deps[n.name].add(src)
        for ref in n.calls.values():
            srv = ref.split("/")[0]
            if srv in deps and srv != n.name:
                deps[srv].add(n.name)
    if clock in deps:
        deps[clock] = set()  # the root, whatever it consumes (a simulator takes commands)
    layers, left = [], dict(deps)
    while left:
        layer = [n for n, d in left.items() if not (d & set(left))] or [next(iter(left))]
        layers.append(layer)
        for n in layer:
            left.pop(n)
    return layers
