"""``qam status``: a live run's nodes and the state each is in, asked of its runtime.

The runtime answers a get on ``_lifecycle/*`` with the last lifecycle event about every node
(``Supervisor._last_lifecycle``), as ``ros2 lifecycle get`` asks a ROS 2 node: a tool that joins
a running run learns where it is without having heard the events. The run folder says where the
run listens (its ``mission.yaml``: the endpoints the launcher resolved) and its namespace.
"""
from __future__ import annotations

from pathlib import Path

import yaml

from runtime.errors import QamError
from schemas.std import Lifecycle


def run_endpoints(run_dir: Path) -> list[str]:
    """Where a run folder's launcher listens (its effective mission), loopback first."""
    path = Path(run_dir) / "mission.yaml"
    try:
        bus = (yaml.safe_load(path.read_text()) or {}).get("bus") or {}
    except (OSError, yaml.YAMLError) as exc:
        raise QamError(f"{path}: cannot read the run's mission ({exc})") from None
    listen = [ep for ep in bus.get("listen") or [] if isinstance(ep, str)]
    if not listen:
        raise QamError(f"{path}: the run listens nowhere (bus.listen is empty); give --connect")
    return sorted(listen, key=lambda ep: "127.0.0.1" not in ep)


def live_states(endpoints: list[str], namespace: str, timeout_s: float = 3.0) -> list[Lifecycle]:
    """Every node's last lifecycle event, as the run's runtime answers it (empty: nobody answered)."""
    from runtime.bus import Bus, peer_config

    bus = Bus.open(peer_config(endpoints), namespace)
    try:
        out: dict[str, Lifecycle] = {}
        for raw in bus.get_all("_lifecycle/*", timeout_s):
            try:
                ev = Lifecycle.codec().decode(raw.payload)
            except Exception:
                continue  # not a lifecycle event: another peer's queryable on the same keys
            # a run over several hosts: every launcher answers; the newest incarnation is the news
            if ev.node not in out or ev.incarnation > out[ev.node].incarnation:
                out[ev.node] = ev
        return sorted(out.values(), key=lambda ev: (ev.node != "runtime", ev.node))
    finally:
        bus.close()
