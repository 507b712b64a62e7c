"""Helpers: run the real ``qam`` CLI in subprocesses, write missions, read recordings back."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def qam_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "runtime.cli", *args]


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO)
    e.pop("FORCE_COLOR", None)
    e["NO_COLOR"] = "1"
    e["COLUMNS"] = "200"
    return e


def qam(*args: str, timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(qam_cmd(*args), capture_output=True, text=True, timeout=timeout, env=env(),
                          cwd=cwd or REPO)


def qam_bg(*args: str, cwd: Path | None = None) -> subprocess.Popen:
    return subprocess.Popen(qam_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(), cwd=cwd or REPO, start_new_session=True)


def write_mission(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def run_mission(tmp_path: Path, text: str, *extra: str, name: str = "m.yaml", timeout: float = 120):
    mission = write_mission(tmp_path / name, text)
    out = tmp_path / "run"
    proc = qam("run", str(mission), "--out", str(out), *extra, timeout=timeout)
    return proc, out


def messages(run_dir: Path, topic: str) -> list[dict]:
    """Messages of one topic as dicts, in log order: JSON ones as written, binary ones (point
    clouds, images) through their schema's codec (arrays stay numpy arrays)."""
    from runtime.recording import Recording
    from schemas.message import message_type

    with Recording(run_dir) as rec:
        if topic not in rec.topics:
            return []
        model = message_type(rec.schema_of(topic))
        if model.codec().message_encoding == "json":
            return [json.loads(m.data) for m in rec.messages(topics=[topic])]
        return [dict(model.codec().decode(m.data)) for m in rec.messages(topics=[topic])]


def descendants_alive(pid: int) -> list[int]:
    try:
        return [p.pid for p in psutil.Process(pid).children(recursive=True) if p.is_running()]
    except psutil.NoSuchProcess:
        return []


def qam_processes_for(run_dir: Path) -> list[psutil.Process]:
    """Any process still running whose command line names this run folder."""
    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if str(run_dir) in " ".join(p.info["cmdline"] or []):
                out.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return out


def wait_for(predicate, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return False


def wait_running(run_dir: Path, timeout: float = 60) -> bool:
    """True once the runtime has sent 'start' (seen as data on the bus: the recording grows)."""
    return wait_for(lambda: (run_dir / "recording.mcap").exists()
                    and (run_dir / "recording.mcap").stat().st_size > 4096, timeout)


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 60) -> tuple[int, str, str]:
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.fixture
def free_port() -> int:
    from runtime.bus import free_port as fp

    return fp()


class BusWatch:
    """A test's own zenoh peer on a run's bus: counts messages per topic and remembers each node's
    lifecycle states, so tests wait for what happened instead of sleeping."""

    def __init__(self, endpoint: str, namespace: str):
        import threading

        from runtime.bus import Bus, peer_config

        self.bus = Bus.open(peer_config([endpoint]), namespace)
        self.counts: dict[str, int] = {}
        self.states: dict[str, list[str]] = {}
        self._lock = threading.Lock()
        self.bus.subscribe("**", self._on)

    def _on(self, raw) -> None:
        with self._lock:
            self.counts[raw.topic] = self.counts.get(raw.topic, 0) + 1
        if raw.topic.startswith("_lifecycle/"):
            from schemas.std import Lifecycle

            try:
                ev = Lifecycle.codec().decode(raw.payload)
            except Exception:
                return
            with self._lock:
                self.states.setdefault(ev.node, []).append(ev.state)

    def count(self, topic: str) -> int:
        with self._lock:
            return self.counts.get(topic, 0)

    def reached(self, node: str, state: str) -> bool:
        """Heard ``node`` in ``state``, or (joined after it said so) the runtime says it is in it now."""
        with self._lock:
            if state in self.states.get(node, []):
                return True
        return self.current_state(node) == state

    def current_state(self, node: str) -> str | None:
        """The runtime's answer to a get of ``node``'s last lifecycle event (None: no answer)."""
        from runtime.bus import RawMessage
        from schemas.std import Lifecycle

        got = self.bus.get(f"_lifecycle/{node}", 1.0)
        return Lifecycle.codec().decode(got.payload).state if isinstance(got, RawMessage) else None

    def wait_state(self, node: str, state: str, timeout: float = 60) -> bool:
        return wait_for(lambda: self.reached(node, state), timeout)

    def wait_count(self, topic: str, n: int, timeout: float = 60) -> bool:
        return wait_for(lambda: self.count(topic) >= n, timeout)

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> "BusWatch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@pytest.fixture(scope="session")
def screws_run(tmp_path_factory) -> Path:
    """missions/screws_small.yaml run once for every test module that reads it (screws, registration)."""
    out = tmp_path_factory.mktemp("screws") / "run"
    proc = qam("run", str(REPO / "missions" / "screws_small.yaml"), "--out", str(out), timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def pytest_collection_modifyitems(config, items) -> None:
    """Under pytest-xdist (`scripts/test.sh` runs `-n auto --dist loadgroup`), a module's tests run
    on one worker, so its module-scoped mission fixture runs once; modules that share the
    session-scoped ``screws_run`` share a worker too. The missions are lockstep (one node computes
    at a time), so two workers on two cores nearly halve the wall time."""
    for item in items:
        group = "screws_run" if "screws_run" in item.fixturenames else item.module.__name__
        item.add_marker(pytest.mark.xdist_group(group))
