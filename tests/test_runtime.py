"""The runtime end to end: real processes, real zenoh, real MCAP files read back."""
import json
import subprocess
import threading
import time

import numpy as np
import pytest

from conftest import REPO, messages, qam, qam_bg, run_mission, stop, wait_for, write_mission
from runtime.bus import Bus, peer_config, router_config
from runtime.recording import Recording
from schemas.sensors import RawImage
from schemas.std import Lifecycle, Scalar

DEMO = """
name: demo
seed: 7
duration_s: 2
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 30, noise: 0.1}
  - name: scaler
    component: components.demo.nodes:Scaler
    config: {gain: 3}
    inputs: {value: counter/value}
  - name: adder
    component: components.demo.nodes:Adder
    inputs: {a: counter/value, b: scaler/scaled}
"""


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    proc, out = run_mission(tmp, DEMO)
    assert proc.returncode == 0, proc.stderr
    return out


def test_typed_pubsub_between_processes(demo_run):
    counter = messages(demo_run, "counter/value")
    scaled = messages(demo_run, "scaler/scaled")
    sums = messages(demo_run, "adder/sum")
    assert len(counter) == 60  # 30 Hz for 2 s of sim time: nothing lost between processes
    assert [m["header"]["seq"] for m in counter] == list(range(60))
    by_seq = {m["header"]["seq"]: m for m in counter}
    assert len(scaled) == len(counter)
    for m in scaled:  # the scaler re-stamps nothing it should not: same stamp, its own source
        src = by_seq[m["header"]["seq"]]
        assert m["value"] == pytest.approx(3 * src["value"])
        assert m["header"]["source"] == "scaler" and m["header"]["stamp_ns"] == src["header"]["stamp_ns"]
    assert len(sums) == 2 * len(counter)
    assert sums[-1]["value"] == pytest.approx(counter[-1]["value"] * 4)
    # the noise comes from the seeded per-node rng: never zero, never repeated
    assert all(abs(m["value"] - m["header"]["seq"]) > 0 for m in counter)


IMAGES = """
name: images
duration_s: 1
nodes:
  - name: camera
    component: components.demo.sensors:FakeRgbd
    config: {rate_hz: 30, width: 640, height: 480, pool: 3}
  - name: throttle
    component: components.demo.sensors:ImageThrottle
    config: {every: 3}
    inputs: {image: camera/color}
"""


def test_large_images_between_processes_forwarded_and_recorded_exactly(tmp_path):
    """640x480 frames go through shared memory; the throttle forwards them without reading them.
    What the recorder stores is the same encoding either way, and replay --verify agrees."""
    proc, out = run_mission(tmp_path, IMAGES)
    assert proc.returncode == 0, proc.stderr
    codec = RawImage.codec()
    with Recording(out) as rec:
        sent = [codec.decode(m.data) for m in rec.messages(topics=["camera/color"])]
        forwarded = [codec.decode(m.data) for m in rec.messages(topics=["throttle/image"])]
    assert len(sent) >= 28 and len(forwarded) == (len(sent) + 2) // 3
    for i, f in enumerate(forwarded):
        original = sent[3 * i]
        assert (f.header.source, f.header.seq, f.header.stamp_ns) == ("throttle", i, original.header.stamp_ns)
        assert f.data == original.data and (f.width, f.height, f.encoding) == (640, 480, "rgb8")
    camera, throttle = messages(out, "_heartbeat/camera")[-1], messages(out, "_heartbeat/throttle")[-1]
    assert camera["shm_bytes"] >= 640 * 480 * 3 and camera["shm_fallbacks"] == 0  # heartbeats lag a little
    assert throttle["published"].get("image", 0) >= 1 and throttle["shm_bytes"] == 0  # forwarded, never rewritten
    verify = qam("replay", str(out), "--verify", "throttle")
    assert verify.returncode == 0 and f"{len(forwarded)}/{len(forwarded)} messages identical" in verify.stdout + verify.stderr


def test_a_full_shared_memory_pool_falls_back_to_a_copy_and_says_so():
    with Bus.open(peer_config([]), "shm", shm_pool_bytes=256 * 1024) as bus:
        small, big = bytes(100_000), bytes(400_000)
        assert not isinstance(bus.shm_write(small), bytes)  # in the pool
        assert bus.shm_write(big) is big  # larger than the pool: sent as it is
        assert (bus.shm_bytes, bus.shm_fallbacks) == (100_000, 1)


def test_stamps_come_from_the_sim_clock(demo_run):
    counter = messages(demo_run, "counter/value")
    stamps = [m["header"]["stamp_ns"] for m in counter]
    assert stamps == sorted(stamps)
    assert all(s % 10_000_000 == 0 for s in stamps)  # on the 100 Hz sim clock grid, never wall time
    assert stamps[-1] <= 2_000_000_000


def test_info_reports_topics_counts_and_rates(demo_run):
    proc = qam("info", str(demo_run))
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for fragment in ["counter/value", "qam.Scalar", "json", "duration 2.000 s", "seed 7"]:
        assert fragment in text
    from runtime.inspect import recording_info

    info = recording_info(demo_run)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["counter/value"]["count"] == 60
    assert topics["counter/value"]["rate_hz"] == pytest.approx(30, rel=0.05)
    assert topics["clock/clock"]["count"] == 201
    assert info["nodes"] == ["clock", "counter", "scaler", "adder"]
    assert info["attachments"] == 2  # mission.yaml (effective) and mission.source.yaml
    assert info["metadata"]["qam.versions"]["eclipse-zenoh"] == "1.10.2"
    assert info["metadata"]["qam.run"]["seed"] == "7"


def test_run_folder_has_effective_config_and_latest_link(tmp_path):
    mission = write_mission(tmp_path / "m.yaml", DEMO.replace("duration_s: 2", "duration_s: 0.5"))
    proc = qam("-q", "run", str(mission), "--seed", "11", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    latest = tmp_path / "recordings" / "latest"
    assert latest.is_symlink()
    run_dir = latest.resolve()
    assert run_dir.name.startswith("demo-") and (run_dir / "recording.mcap").exists()
    effective = (run_dir / "mission.yaml").read_text()
    assert "seed: 11" in effective and "components.clock.node:Clock" in effective
    assert (run_dir / "mission.source.yaml").read_text() == mission.read_text()
    assert proc.stdout == ""  # -q: nothing but errors


def test_malformed_payload_is_dropped_counted_and_logged(tmp_path, free_port):
    text = DEMO.replace("duration_s: 2", "duration_s: 4") + f"bus: {{listen: ['tcp/127.0.0.1:{free_port}']}}\n"
    mission = write_mission(tmp_path / "m.yaml", text)
    out = tmp_path / "run"
    proc = qam_bg("run", str(mission), "--out", str(out), "--namespace", "mal")
    running = threading.Event()
    with Bus.open(peer_config([f"tcp/127.0.0.1:{free_port}"]), "mal") as bus:
        def on_life(raw):
            if Lifecycle.codec().decode(raw.payload).state == "running":
                running.set()
        bus.subscribe("_lifecycle/runtime", on_life)
        assert running.wait(60), "mission never started"
        bad = bus.publisher("counter/value")
        assert bad.wait_matched(10)  # the scaler (and the recorder) subscribe: they will hear it
        payloads = [b"\xff\xfenot json", b'{"value": "NaNaNa"}', b'{"header": {}, "value": 1, "extra": 2}',
                    Scalar(value=1).model_dump_json().replace("value", "valeur").encode()]
        dropped = threading.Event()

        def on_beat(raw):
            from schemas.std import Heartbeat
            if Heartbeat.codec().decode(raw.payload).dropped.get("value", 0) == len(payloads):
                dropped.set()
        bus.subscribe("_heartbeat/scaler", on_beat)
        for p in payloads:
            bad.put(p)
        assert dropped.wait(30), "the scaler never counted the malformed messages"
    _, err = proc.communicate(timeout=60)  # the mission ends by itself at 4 s of sim time
    assert proc.returncode == 0, err
    logs = [m["message"] for m in messages(out, "_log/scaler")]
    dropped_logs = [m for m in logs if "dropped malformed message on topic 'counter/value'" in m]
    assert len(dropped_logs) == len(payloads), logs
    assert messages(out, "_heartbeat/scaler")[-1]["dropped"] == {"value": len(payloads)}
    assert "dropped malformed message" in err  # shown to the user, with the topic
    # the node stayed alive: every valid input before and after the garbage was processed
    with Recording(out) as rec:
        valid = [m for m in rec.messages(topics=["counter/value"]) if b'"source":"counter"' in m.data]
    assert len(valid) == 120
    assert len(messages(out, "scaler/scaled")) == 120


def test_replay_publishes_recording_onto_the_bus(demo_run, free_port):
    ep = f"tcp/127.0.0.1:{free_port}"
    got: dict[str, list] = {}
    with Bus.open(router_config([ep]), "rp") as bus:
        def on_msg(raw):
            got.setdefault(raw.topic, []).append(raw.payload)
        bus.subscribe("**", on_msg)
        proc = qam("replay", str(demo_run), "--connect", ep, "--namespace", "rp", "--max-speed", timeout=60)
        assert proc.returncode == 0, proc.stderr
        wait_for(lambda: len(got.get("adder/sum", [])) >= 120, 5)
    with Recording(demo_run) as rec:
        for topic in ["counter/value", "scaler/scaled", "adder/sum", "clock/clock"]:
            recorded = [m.data for m in rec.messages(topics=[topic])]
            assert got[topic] == recorded, topic
    assert not any(t.startswith("_") for t in got)  # runtime topics are not replayed by default
    h = Scalar.codec().decode_header(got["scaler/scaled"][5])
    assert (h.source, h.seq) == ("scaler", 5)


def test_replay_paces_by_sim_time(demo_run, free_port):
    """Arrival times at a subscriber follow the recorded sim stamps divided by the speed (and at
    --max-speed they do not): measured on the messages, not on the process's run time."""
    ep = f"tcp/127.0.0.1:{free_port}"
    spans = {}
    for mode in (["--speed", "2"], ["--speed", "4"], ["--max-speed"]):
        arrivals: list[tuple[float, int]] = []
        with Bus.open(router_config([ep]), "pace") as bus:
            bus.subscribe("counter/value", lambda raw: arrivals.append(
                (time.monotonic(), Scalar.codec().decode_header(raw.payload).stamp_ns)))
            proc = qam("replay", str(demo_run), "--connect", ep, "--namespace", "pace", *mode,
                       "--topics", "counter/value", timeout=60)
            assert proc.returncode == 0, proc.stderr
            assert "replayed 60 messages" in proc.stderr
            assert wait_for(lambda: len(arrivals) == 60, 10)
        wall = np.array([a[0] for a in arrivals])
        sim = np.array([a[1] for a in arrivals]) / 1e9
        spans[mode[-1]] = (wall[-1] - wall[0], sim[-1] - sim[0])
        if mode[0] == "--speed":
            # every message arrives when its sim stamp says, at the given speed, within 50 ms
            expected = (sim - sim[0]) / float(mode[1])
            assert np.abs((wall - wall[0]) - expected).max() < 0.05, mode
    sim_span = spans["2"][1]
    assert abs(spans["2"][0] - sim_span / 2) < 0.1 and abs(spans["4"][0] - sim_span / 4) < 0.1
    assert spans["--max-speed"][0] < 0.25 * spans["4"][0]


def test_replay_feeds_live_nodes(demo_run, tmp_path, free_port):
    """A recording's counter drives a live scaler (with another gain) in a new recorded run."""
    text = DEMO.replace("gain: 3", "gain: 10").replace("duration_s: 2", "duration_s: 100") + \
        f"bus: {{listen: ['tcp/127.0.0.1:{free_port}']}}\n"
    mission = write_mission(tmp_path / "live.yaml", text)
    out = tmp_path / "rerun"
    proc = qam_bg("run", str(mission), "--out", str(out), "--nodes", "scaler", "--namespace", "live")
    from conftest import BusWatch

    with BusWatch(f"tcp/127.0.0.1:{free_port}", "live") as watch:
        assert watch.wait_state("runtime", "running", 60), "the live run never started"
        rp = qam("replay", str(demo_run), "--connect", f"tcp/127.0.0.1:{free_port}", "--namespace", "live",
                 "--topics", "counter/value", "--topics", "clock/clock", "--max-speed", timeout=60)
        assert rp.returncode == 0, rp.stderr
        assert watch.wait_count("scaler/scaled", 60, 30)  # the live node has handled every replayed value
    code, _, err = stop(proc)
    assert code == 143, err
    replayed = {m["header"]["seq"]: m["value"] for m in messages(out, "counter/value")}
    scaled = messages(out, "scaler/scaled")
    assert len(replayed) == 60 and len(scaled) == 60
    assert all(m["value"] == pytest.approx(10 * replayed[m["header"]["seq"]]) for m in scaled)


def test_independent_readers(demo_run):
    """@mcap/core (JavaScript) and Rerun's MCAP reader both read qam recordings."""
    js = REPO / "tests" / "js" / "read_mcap.mjs"
    proc = subprocess.run(["node", str(js), str(demo_run / "recording.mcap")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    with Recording(demo_run) as rec:
        assert summary["total"] == rec.summary.statistics.message_count
    assert summary["topics"]["counter/value"] == {"id": summary["topics"]["counter/value"]["id"], "schema": "qam.Scalar",
                                                  "encoding": "json", "count": 60}
    rerun = REPO / ".venv" / "bin" / "rerun"
    info = subprocess.run([str(rerun), "mcap", "info", str(demo_run / "recording.mcap")], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "counter/value" in info.stdout and "qam.Scalar" in info.stdout
    check = subprocess.run([str(rerun), "mcap", "check", str(demo_run / "recording.mcap")], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr


def test_view_saves_a_verified_rrd(demo_run, tmp_path):
    rrd = tmp_path / "out.rrd"
    proc = qam("view", str(demo_run), "--save", str(rrd))
    assert proc.returncode == 0, proc.stderr
    rerun = REPO / ".venv" / "bin" / "rerun"
    v = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr
    stats = subprocess.run([str(rerun), "rrd", "stats", str(rrd)], capture_output=True, text=True, timeout=60)
    assert "num_entity_paths" in stats.stdout + stats.stderr


def test_live_rerun_save(tmp_path):
    proc, out = run_mission(tmp_path, DEMO.replace("duration_s: 2", "duration_s: 1"), "--rerun", "save")
    assert proc.returncode == 0, proc.stderr
    rerun = REPO / ".venv" / "bin" / "rerun"
    v = subprocess.run([str(rerun), "rrd", "verify", str(out / "recording.rrd")], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr


def test_a_late_receiver_gets_a_minute_before_zenoh_closes_its_link():
    """zenoh closes the transport to a peer whose queue stays full for ``wait_before_close`` (5 s by
    default), and the link stays lost: every session here waits a minute."""
    from runtime.bus import peer_config, router_config

    for config in (peer_config(["tcp/127.0.0.1:7447"]), router_config(["tcp/127.0.0.1:0"])):
        assert int(config.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")) == 60_000_000
