"""Raw zenoh-python ping/pong, written like zenoh's own z_ping / z_pong examples.

pong (a child process) echoes in its subscriber callback; ping publishes and blocks on a FIFO
subscriber for the echo. Same loopback peer config, BLOCK congestion control, same payload bytes
as the qam run, so the variants differ only by what each adds:

* ``direct``: the echo sends the received payload back untouched (zero copies, nothing checked);
* ``threaded``: callbacks hand each sample to one handler thread through a queue, on both sides,
  the way a node must be written once handlers may take long;
* ``validated``: each hop decodes and validates the message and encodes it again, with qam's own
  codecs and two-part encoding (``schemas``), but none of qam's runtime: the floor of any runtime
  that checks what it delivers, written straight on zenoh.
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
from schemas.message import message_type

MODES = ("direct", "threaded", "validated")


def _session(listen: list[str], connect: list[str]) -> zenoh.Session:
    return zenoh.open(make_config(mode="peer", listen=listen, connect=connect))


def _decode(codec, sample: zenoh.Sample):
    att = sample.attachment
    head = att.to_bytes() if att is not None else b""
    return codec.decode_parts(head, sample.payload if head else sample.payload.to_bytes())


def _revalidate(codec, sample: zenoh.Sample) -> tuple[bytes, object]:
    """Decode + validate + re-encode one sample; (head, body) ready to send."""
    return codec.encode_parts(_decode(codec, sample))


def _put(pub, head: bytes, body) -> None:
    if head:
        pub.put(body, attachment=head)
    else:
        pub.put(body)


def pong(port: int, mode: str, schema: str) -> None:
    s = _session([f"tcp/127.0.0.1:{port}"], [])
    pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK)
    if mode == "threaded":
        inbox: queue.SimpleQueue = queue.SimpleQueue()
        s.declare_subscriber("bench/ping", lambda sample: inbox.put(sample.payload.to_bytes()))
        threading.Thread(target=lambda: [pub.put(inbox.get()) for _ in iter(int, 1)], daemon=True).start()
    elif mode == "validated":
        codec = message_type(schema).codec()
        s.declare_subscriber("bench/ping", lambda sample: _put(pub, *_revalidate(codec, sample)))
    else:
        s.declare_subscriber("bench/ping", lambda sample: pub.put(sample.payload))
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    sys.stdin.read()  # until the parent closes our stdin
    s.close()


def measure_raw(head: bytes, body: bytes, schema: str, rounds: int, warmup: int, mode: str = "direct") -> dict:
    """Round trips of one message (``head + body`` is its encoding; plain messages have no head)."""
    port = free_port()
    child = subprocess.Popen([sys.executable, __file__, "pong", str(port), mode, schema],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        s = _session([], [f"tcp/127.0.0.1:{port}"])
        codec = message_type(schema).codec()
        msg = codec.decode_parts(head, body)
        if mode == "threaded":
            inbox: queue.SimpleQueue = queue.SimpleQueue()
            s.declare_subscriber("bench/pong", lambda sample: inbox.put(sample.payload.to_bytes()))
            recv = inbox.get
        else:
            sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
            recv = sub.recv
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
            if mode == "validated":  # the sender encodes, the receiver validates
                _put(pub, *codec.encode_parts(msg))
                _decode(codec, recv())
            else:
                _put(pub, head, body)
                recv()
            rtts.append(time.perf_counter_ns() - start)
        total = (time.perf_counter_ns() - t0) / 1e9
        s.close()
    finally:
        child.stdin.close()
        child.wait(timeout=10)
    r = np.array(rtts[warmup:]) / 1e6
    return {"p50_ms": float(np.percentile(r, 50)), "p99_ms": float(np.percentile(r, 99)), "mean_ms": float(r.mean()),
            "rounds": len(r), "round_trips_per_s": len(r) / total, "encoded_bytes": len(head) + len(body)}


if __name__ == "__main__":
    if sys.argv[1:2] == ["pong"]:
        pong(int(sys.argv[2]), sys.argv[3], sys.argv[4])
