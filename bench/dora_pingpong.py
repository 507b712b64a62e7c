"""Round-trip latency of a two-node Python ping-pong dataflow under ``dora run``.

For every payload size, :func:`measure_dora` writes a dataflow descriptor and
two Python nodes into a fresh temporary directory and runs them with
``dora run`` (dora >= 1.1, local mode without a coordinator or daemon):

* ``ping`` sends a ``pyarrow.UInt8Array`` of exactly ``size`` bytes and waits
  for the echo before sending the next one (closed loop), timing every round
  trip with :func:`time.perf_counter_ns`. After ``warmup`` discarded rounds it
  records ``rounds`` round trips, writes them as JSON to the path given in its
  ``PINGPONG_RESULT`` environment variable and exits.
* ``pong`` sends every input it receives straight back. It stops when ping
  exits, because dora then closes its only input (``INPUT_CLOSED``, then
  ``STOP``) and the event iterator ends. Once both nodes have exited,
  ``dora run`` exits too.

No timer is needed to start the loop: ``Node()`` only returns once every node
of the dataflow is ready, so ping can send its first message right away.

dora starts each node in its own process group, but inside the session of
``dora run``. Cleanup therefore kills everything in that session, not only the
process group of ``dora run``. This is Linux-only, as it reads ``/proc``.

Run ``python bench/dora_pingpong.py`` to print results for a few sizes as JSON.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

DORA = Path(sys.executable).with_name("dora")

PING_NODE = textwrap.dedent('''\
    import json, os, sys, time
    import pyarrow as pa
    from dora import Node

    size = int(os.environ["PINGPONG_SIZE"])
    warmup = int(os.environ["PINGPONG_WARMUP"])
    rounds = int(os.environ["PINGPONG_ROUNDS"])
    payload = pa.Array.from_buffers(pa.uint8(), size, [None, pa.py_buffer(bytes(size))])

    node = Node()  # returns once all nodes are ready
    samples, done = [], 0
    sent = begin = time.perf_counter_ns()  # begin is reset after the warmup
    node.send_output("ping", payload)
    for event in node:
        if event["type"] != "INPUT" or event["id"] != "pong":
            if event["type"] == "STOP":
                break
            continue
        now = time.perf_counter_ns()
        if len(event["value"]) != size:
            sys.exit(f"echo has {len(event['value'])} bytes, expected {size}")
        done += 1
        if done > warmup:
            samples.append(now - sent)
        if done == warmup + rounds:
            break
        sent = time.perf_counter_ns()
        if done == warmup:
            begin = sent
        node.send_output("ping", payload)
    else:
        sys.exit(f"event stream ended after {done} of {warmup + rounds} rounds")
    if done < warmup + rounds:
        sys.exit(f"stopped after {done} of {warmup + rounds} rounds")
    with open(os.environ["PINGPONG_RESULT"], "w") as f:
        json.dump({"rtt_ns": samples, "wall_ns": now - begin}, f)
''')

PONG_NODE = textwrap.dedent('''\
    from dora import Node

    node = Node()
    for event in node:  # ends once ping has exited and closed our input
        if event["type"] == "INPUT":
            node.send_output("pong", event["value"])
''')


def _dataflow_yaml(size: int, rounds: int, warmup: int, result: Path) -> str:
    """Dataflow descriptor; strings are JSON-quoted, which is valid YAML."""
    env = {"PINGPONG_SIZE": size, "PINGPONG_WARMUP": warmup,
           "PINGPONG_ROUNDS": rounds, "PINGPONG_RESULT": result}
    env_lines = "".join(f"      {k}: {json.dumps(str(v))}\n" for k, v in env.items())
    python = json.dumps(sys.executable)
    return (
        "nodes:\n"
        f"  - id: ping\n    path: {python}\n    args: ping.py\n"
        "    inputs:\n      pong: pong/pong\n    outputs:\n      - ping\n"
        f"    env:\n{env_lines}"
        f"  - id: pong\n    path: {python}\n    args: pong.py\n"
        "    inputs:\n      ping: ping/ping\n    outputs:\n      - pong\n"
    )


def _kill_session(sid: int) -> None:
    """SIGKILL every process in session ``sid`` (dora run and all its nodes)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[3]) == sid:  # fields: state ppid pgrp session ...
                os.kill(int(stat.parent.name), signal.SIGKILL)
        except (OSError, IndexError, ValueError):
            continue  # process exited meanwhile, or is not ours to kill


def _tail(path: Path, lines: int = 30) -> str:
    text = path.read_text(errors="replace") if path.exists() else ""
    return "\n".join(text.splitlines()[-lines:])


def _summary(rtt_ns: list[int], wall_ns: int) -> dict:
    ms = [t / 1e6 for t in rtt_ns]
    p99 = statistics.quantiles(ms, n=100, method="inclusive")[98] if len(ms) > 1 else ms[0]
    return {
        "p50_ms": statistics.median(ms),
        "p99_ms": p99,
        "mean_ms": statistics.fmean(ms),
        "round_trips_per_s": len(ms) / (wall_ns / 1e9),
        "rounds": len(ms),
    }


def _run_dataflow(workdir: Path, stem: str, name: str, size: int, rounds: int,
                  warmup: int, timeout_s: float) -> dict:
    """Run one ping-pong dataflow under ``dora run`` and return its summary."""
    result = workdir / f"result_{stem}.json"
    dataflow = workdir / f"dataflow_{stem}.yml"
    dataflow.write_text(_dataflow_yaml(size, rounds, warmup, result))
    stdout, stderr = workdir / f"dora_{stem}.out", workdir / f"dora_{stem}.err"
    timed_out = False
    with open(stdout, "wb") as out, open(stderr, "wb") as err:
        # cwd: dora writes its node logs to ./out/ next to the dataflow.
        # RUST_LIB_BACKTRACE=0 keeps error reports short (panics still get one).
        proc = subprocess.Popen([str(DORA), "run", str(dataflow)], cwd=workdir,
                                stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                env={**os.environ, "RUST_LIB_BACKTRACE": "0"},
                                start_new_session=True)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
        finally:
            _kill_session(proc.pid)  # stray nodes on success, everything otherwise
            proc.wait()
    log = _tail(stderr) or _tail(stdout)
    if proc.returncode != 0 or not result.exists():
        reason = (f"timed out after {timeout_s} s" if timed_out
                  else f"exited with code {proc.returncode}")
        raise RuntimeError(f"dora run for {name!r} ({size} B) {reason} "
                           f"(files kept in {workdir}); output tail:\n{log}")
    data = json.loads(result.read_text())
    return _summary(data["rtt_ns"], data["wall_ns"])


def measure_dora(sizes: dict[str, int], rounds: int = 2000, warmup: int = 200,
                 timeout_s: float = 180) -> dict[str, dict]:
    """Measure closed-loop ping-pong round trips under ``dora run``.

    Runs one dataflow per entry of ``sizes`` (name -> payload bytes), one after
    another, and returns ``{name: {"p50_ms", "p99_ms", "mean_ms",
    "round_trips_per_s", "rounds"}}``. ``round_trips_per_s`` is ``rounds``
    divided by the wall time of the measured rounds. ``timeout_s`` limits each
    ``dora run``. On a timeout or failure every process of that run is killed
    and :class:`RuntimeError` is raised with the tail of dora's output. The
    temporary directory is then kept for inspection; otherwise it is removed.
    """
    if rounds < 1 or warmup < 0:
        raise ValueError("need rounds >= 1 and warmup >= 0")
    workdir = Path(tempfile.mkdtemp(prefix="dora_pingpong_"))
    (workdir / "ping.py").write_text(PING_NODE)
    (workdir / "pong.py").write_text(PONG_NODE)
    results = {}
    for i, (name, size) in enumerate(sizes.items()):
        results[name] = _run_dataflow(workdir, str(i), name, int(size), rounds, warmup, timeout_s)
    shutil.rmtree(workdir, ignore_errors=True)
    return results


if __name__ == "__main__":
    t0 = time.perf_counter()
    res = measure_dora({"100B": 100, "1MB": 1_000_000, "640x480x3": 921600},
                       rounds=500, warmup=50)
    print(json.dumps(res, indent=2))
    print(f"total {time.perf_counter() - t0:.1f} s", file=sys.stderr)
