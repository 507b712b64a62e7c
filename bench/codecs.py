"""Which wire encoding for which message: measured, not guessed.

For the payloads qam moves (a 1280x720 RGB frame, a 1280x720 float depth frame, a 100k-point cloud,
a 7-joint state) it times encode and decode and reports the encoded size for:

- ``json_base64``: the same pydantic model through pydantic's JSON (bytes as base64), i.e. what
  the plain-message codec would do with an image;
- ``protobuf_stock``: the Foxglove protobuf message filled and serialised the ordinary way;
- ``protobuf_qam``: qam's ``ProtoCodec`` (bulk field appended, see ``schemas/foxglove.py``).

Each row runs twice, in child processes: with glibc's default allocator settings and with the
settings the supervisor gives every node (``runtime.supervisor.ALLOCATOR_ENV``), because for
MB-sized buffers page faults cost more than the copies. Writes ``bench/results/codecs.json``.

    .venv/bin/python bench/codecs.py [--repeat N]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402


def _payloads() -> dict:
    from schemas.sensors import JointState, PointCloud, RawImage

    rng = np.random.default_rng(0)
    return {
        "rgb_1280x720": RawImage.from_numpy(rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8), "rgb8"),
        "depth_1280x720_32FC1": RawImage.from_numpy(rng.uniform(0.3, 4, (720, 1280)).astype(np.float32), "32FC1"),
        "cloud_100k_xyzrgb": PointCloud.from_xyz(rng.normal(size=(100_000, 3)), rng.integers(0, 256, (100_000, 3))),
        "joint_state_7": JointState(names=[f"j{i}" for i in range(7)], position=list(rng.normal(size=7))),
    }


def _json_twin(cls):
    """The same fields as ``cls``, encoded by the plain JSON codec (bytes as base64)."""
    from pydantic import create_model

    from schemas.message import JsonCodec, Message

    fields = {n: (f.annotation, f) for n, f in cls.model_fields.items() if n != "header"}
    twin = create_model(f"Json{cls.__name__}", __base__=Message, **fields)
    twin.make_codec = classmethod(lambda c: JsonCodec(c))
    return twin


def _time(fn, repeat: int) -> float:
    fn()
    samples = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    return statistics.median(samples) * 1e3


def _stock_protobuf(msg):
    """Fill and serialise the plain Foxglove protobuf class, bulk field included."""
    codec = type(msg).codec()
    bulk = codec.bulk_field

    def encode() -> bytes:
        pb = codec.pb_class()
        msg.to_proto(pb)
        if bulk:
            setattr(pb, bulk, getattr(msg, bulk))
        return pb.SerializeToString(deterministic=True)

    def decode():
        pb = codec.pb_class()
        pb.ParseFromString(data)
        return type(msg).from_proto(pb, codec._header(pb)) if not bulk else getattr(pb, bulk)

    data = encode()
    return encode, decode, data


def measure(repeat: int) -> dict:
    """Runs in a child process (allocator settings are fixed at process start)."""
    rows = {}
    for name, msg in _payloads().items():
        cls = type(msg)
        codec = cls.codec()
        row = {}
        if codec.message_encoding == "protobuf":
            data = codec.encode(msg)
            assert codec.decode(data) == msg
            row["protobuf_qam"] = {"encode_ms": _time(lambda: codec.encode(msg), repeat),
                                   "decode_ms": _time(lambda: codec.decode(data), repeat), "bytes": len(data)}
            enc, dec, sdata = _stock_protobuf(msg)
            row["protobuf_stock"] = {"encode_ms": _time(enc, repeat), "decode_ms": _time(dec, repeat), "bytes": len(sdata)}
            twin = _json_twin(cls)
            jmsg = twin.model_validate(msg.model_dump(exclude={"header"}))
            jc = twin.codec()
            jdata = jc.encode(jmsg)
            row["json_base64"] = {"encode_ms": _time(lambda: jc.encode(jmsg), max(3, repeat // 4)),
                                  "decode_ms": _time(lambda: jc.decode(jdata), max(3, repeat // 4)), "bytes": len(jdata)}
        else:
            data = codec.encode(msg)
            row["json"] = {"encode_ms": _time(lambda: codec.encode(msg), repeat),
                           "decode_ms": _time(lambda: codec.decode(data), repeat), "bytes": len(data)}
        rows[name] = row
    return rows


def _child(repeat: int, allocator: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env.update(allocator)
    out = subprocess.run([sys.executable, __file__, "--child", "--repeat", str(repeat)], env=env,
                         capture_output=True, text=True, check=True, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=60)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(measure(a.repeat)))
        return
    from runtime.processes import ALLOCATOR_ENV

    results = {"glibc_default": _child(a.repeat, {}), "qam_allocator": _child(a.repeat, ALLOCATOR_ENV)}
    summary = {}
    for name, row in results["qam_allocator"].items():
        if "protobuf_qam" in row:
            q, s, j = row["protobuf_qam"], row["protobuf_stock"], row["json_base64"]
            summary[name] = {"json_over_protobuf_qam_encode": j["encode_ms"] / q["encode_ms"],
                             "json_over_protobuf_qam_decode": j["decode_ms"] / q["decode_ms"],
                             "stock_over_qam_encode": s["encode_ms"] / q["encode_ms"],
                             "json_over_protobuf_bytes": j["bytes"] / q["bytes"],
                             "default_allocator_over_qam_decode":
                                 results["glibc_default"][name]["protobuf_qam"]["decode_ms"] / q["decode_ms"]}
    write_result("codecs", {"unit": "median ms per call; bytes encoded", "allocator_env": ALLOCATOR_ENV,
                            "results": results, "ratios": summary})
    for name, r in summary.items():
        print(name, {k: round(v, 2) for k, v in r.items()})


if __name__ == "__main__":
    main()
