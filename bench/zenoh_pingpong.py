"""Raw zenoh-python ping/pong, written like zenoh's own z_ping / z_pong examples.

pong (a child process) echoes in its subscriber callback; ping publishes and blocks on a FIFO
subscriber for the echo. Same loopback peer config, BLOCK congestion control, same payload bytes
as the qam run, so the two differ only by what qam adds (typing, validation, one handler thread).

``threaded=True`` is the same pair written the way a node must be once handlers may take long
(a camera callback must not stall zenoh's threads): callbacks hand each sample to one handler
thread through a queue, on both sides. It separates the cost of that hand-off from qam's own.
"""
from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from runtime.bus import free_port, make_config


def _session(listen: list[str], connect: list[str]) -> zenoh.Session:
    return zenoh.open(make_config(mode="peer", listen=listen, connect=connect))


def pong(port: int, threaded: bool) -> None:
    s = _session([f"tcp/127.0.0.1:{port}"], [])
    pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK)
    if threaded:
        inbox: queue.SimpleQueue = queue.SimpleQueue()
        s.declare_subscriber("bench/ping", lambda sample: inbox.put(sample.payload.to_bytes()))
        threading.Thread(target=lambda: [pub.put(inbox.get()) for _ in iter(int, 1)], daemon=True).start()
    else:
        s.declare_subscriber("bench/ping", lambda sample: pub.put(sample.payload))
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    sys.stdin.read()  # until the parent closes our stdin
    s.close()


def measure_raw(payload: bytes, rounds: int, warmup: int, threaded: bool = False) -> dict:
    port = free_port()
    child = subprocess.Popen([sys.executable, __file__, "pong", str(port), "threaded" if threaded else "direct"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        s = _session([], [f"tcp/127.0.0.1:{port}"])
        if threaded:
            inbox: queue.SimpleQueue = queue.SimpleQueue()
            s.declare_subscriber("bench/pong", lambda sample: inbox.put(sample.payload.to_bytes()))
            sub = type("Sub", (), {"recv": staticmethod(inbox.get)})
        else:
            sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        rtts = []
        t0 = time.perf_counter_ns()
        for i in range(warmup + rounds):
            if i == warmup:
                t0 = time.perf_counter_ns()
            start = time.perf_counter_ns()
            pub.put(payload)
            sub.recv()
            rtts.append(time.perf_counter_ns() - start)
        total = (time.perf_counter_ns() - t0) / 1e9
        s.close()
    finally:
        child.stdin.close()
        child.wait(timeout=10)
    r = np.array(rtts[warmup:]) / 1e6
    return {"p50_ms": float(np.percentile(r, 50)), "p99_ms": float(np.percentile(r, 99)), "mean_ms": float(r.mean()),
            "rounds": len(r), "round_trips_per_s": len(r) / total, "encoded_bytes": len(payload)}


if __name__ == "__main__":
    if sys.argv[1:2] == ["pong"]:
        pong(int(sys.argv[2]), sys.argv[3] == "threaded")
