"""Determinism you can rely on: in lockstep, two runs of a mission with the same seed record the
same messages on every topic, byte for byte and in order; and ``qam replay --verify`` with no
node list verifies every node of a run (the simulator and the planners included)."""
import re

import pytest

from conftest import REPO, qam, run_mission
from runtime.recording import Recording


def data_topics(run_dir) -> dict[str, list[bytes]]:
    """Every payload of every data topic (runtime topics, '_…', carry pids and wall-time counters)."""
    out: dict[str, list[bytes]] = {}
    with Recording(run_dir) as rec:
        for m in rec.messages():
            if not m.topic.startswith("_"):
                out.setdefault(m.topic, []).append(m.data)
    return out


def assert_identical(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for topic in a:
        assert len(a[topic]) == len(b[topic]), topic
        first = next((i for i, (x, y) in enumerate(zip(a[topic], b[topic])) if x != y), None)
        assert first is None, f"{topic}: message {first} differs"


def _twin(tmp_path_factory, mission: str, timeout: float):
    # unpaced: lockstep makes the run the same at any pace (sweep.yaml is paced at 2x to be watched)
    text = re.sub(r"real_time_factor: [0-9.]+", "real_time_factor: null", (REPO / "missions" / mission).read_text())
    runs = []
    for i in range(2):
        proc, out = run_mission(tmp_path_factory.mktemp(f"twin{i}"), text, timeout=timeout)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs.append(out)
    return runs


@pytest.fixture(scope="module")
def small_twins(tmp_path_factory):
    return _twin(tmp_path_factory, "sweep_small.yaml", 300)


@pytest.fixture(scope="module")
def sweep_twins(tmp_path_factory):
    return _twin(tmp_path_factory, "sweep.yaml", 600)


def test_lockstep_twin_runs_are_byte_identical(small_twins):
    a, b = (data_topics(r) for r in small_twins)
    assert {"sim/d415_color", "sim/d415_depth", "sim/kinect_depth", "sim/captures", "arm/trajectory",
            "probe/seen", "sim/_truth/captures"} <= set(a)
    assert_identical(a, b)


def test_the_sweep_mission_in_lockstep_is_byte_identical_twice(sweep_twins):
    assert_identical(*(data_topics(r) for r in sweep_twins))


def test_verify_without_a_node_list_covers_every_node(sweep_twins):
    proc = qam("replay", str(sweep_twins[0]), "--verify", timeout=600)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    for node in ("sim", "arm", "sweep"):
        assert f"✓ {node}:" in text
    done, total = proc.stdout.strip().splitlines()[-1].split()[0].split("/")
    assert done == total and int(total) > 4000


def test_verify_names_nodes_it_could_not_verify(small_twins, tmp_path):
    """A run started with --nodes has nodes that never ran: verify says which, and why, and fails."""
    mission = (REPO / "missions" / "sweep_small.yaml").read_text().replace("lockstep: true", "lockstep: false")
    mission = mission.replace("duration_s: 300", "duration_s: 1")
    proc, out = run_mission(tmp_path, mission, "--nodes", "sim", timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    v = qam("replay", str(out), "--verify", timeout=300)
    text = " ".join((v.stdout + v.stderr).split())
    assert v.returncode == 1, text
    assert "✓ sim:" in text
    for node in ("arm", "sweep", "probe"):
        assert f"✗ {node}: not verified: it never ran in this recording" in text


def test_lockstep_survives_a_restart_and_replays(tmp_path):
    """A node that crashes is restarted; the sequencer gives up its pending grant, starts the new
    incarnation at the next step, and the run completes and verifies."""
    proc, out = run_mission(tmp_path, """
name: lockcrash
duration_s: 2
clock: {rate_hz: 50, real_time_factor: null, lockstep: true}
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 10}
  - name: crasher
    component: components.demo.nodes:Crasher
    config: {fail_after: 4, only_first_incarnation: true}
    inputs: {value: counter/value}
    restart: {policy: on-failure, max_restarts: 2, backoff_s: 0.1}
""", timeout=120)
    assert proc.returncode == 0, proc.stderr
    from conftest import messages

    passed = messages(out, "crasher/passed")
    assert {m["header"]["incarnation"] for m in passed} == {0, 1}
    assert len(messages(out, "counter/value")) == 20  # the clock went on to the end, every tick (0.1 .. 2.0 s)
    v = qam("replay", str(out), "--verify", timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr


FAN_IN = """
name: fanin
seed: 4
duration_s: 2
clock: {rate_hz: 50, real_time_factor: null, lockstep: true}
nodes:
  - name: fast
    component: components.demo.nodes:Counter
    config: {rate_hz: 25, noise: 0.1}
  - name: slow
    component: components.demo.nodes:Counter
    config: {rate_hz: 10}
  - name: acc
    component: components.demo.nodes:Accumulator
    inputs: {value: [fast/value, slow/value]}
"""


def test_an_input_wired_to_several_publishers_gets_all_of_them_in_a_fixed_order(tmp_path):
    """One input, two sources: every message of both is handled, each source's in its order, and the
    interleaving (which the order-sensitive accumulator shows) is the same in a second run."""
    from conftest import messages

    runs = []
    for i in range(2):
        (tmp_path / f"r{i}").mkdir()
        runs.append(run_mission(tmp_path / f"r{i}", FAN_IN, timeout=120))
    for proc, _ in runs:
        assert proc.returncode == 0, proc.stderr
    out = runs[0][1]
    fast, slow, total = (messages(out, t) for t in ("fast/value", "slow/value", "acc/total"))
    assert len(fast) == 50 and len(slow) == 20 and len(total) == len(fast) + len(slow)
    trace = [e for m in messages(out, "_trace/acc") for e in m["events"] if e[0] == "in"]
    for source, sent in (("fast", fast), ("slow", slow)):
        seqs = [e[4] for e in trace if e[2] == source]
        assert seqs == [m["header"]["seq"] for m in sent]  # all, in publication order
    assert_identical(data_topics(out), data_topics(runs[1][1]))


def test_a_message_or_grant_the_transport_loses_is_recovered_and_the_run_is_the_same(tmp_path, monkeypatch):
    """Fault injection (QAM_FAULT_DROP): the accumulator's session loses one of its inputs and one
    of its grants. It fetches the input from its producer's outbox, the sequencer sends the grant
    again, and the run records exactly what a run without losses records."""
    from conftest import messages

    (tmp_path / "clean").mkdir()
    (tmp_path / "lossy").mkdir()
    clean, clean_out = run_mission(tmp_path / "clean", FAN_IN, timeout=120)
    assert clean.returncode == 0, clean.stderr
    monkeypatch.setenv("QAM_FAULT_DROP", "acc:fast/value:7,acc:_lockstep/grant/acc:12")
    lossy, out = run_mission(tmp_path / "lossy", FAN_IN, timeout=180)
    assert lossy.returncode == 0, lossy.stderr
    logs = [m["message"] for m in messages(out, "_log/acc")]
    assert any("fast/value" in t and "lost on the way; fetched from fast" in t for t in logs), logs
    assert not any("skipped" in t for t in logs), logs
    assert len(messages(out, "acc/total")) == 70
    assert_identical(data_topics(clean_out), data_topics(out))
    v = qam("replay", str(out), "--verify", timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr


class OutboxBus:
    """Just enough bus for a StepGate: the producer's outbox answers a query with ``answer()``."""

    def __init__(self, answer):
        self.answer = answer

    def publisher(self, topic):
        return None

    def queryable(self, expr, answer):
        pass

    def subscribe(self, expr, cb):
        pass

    def get(self, topic, timeout_s):
        return self.answer()


def test_a_granted_message_whose_producer_is_gone_is_given_up_with_an_error(tmp_path, monkeypatch):
    """The twin: nobody can hand the lost message on (its producer no longer keeps it), so the
    consumer says which message it skipped, as an error, instead of waiting for ever."""
    from runtime.bus import RawMessage
    from runtime.lockstep import StepGate

    import threading

    import runtime.lockstep as lockstep

    monkeypatch.setattr(lockstep, "RECOVER_AFTER_S", 0.05)
    logged = []
    gate = StepGate(OutboxBus(lambda: "fast no longer keeps fast/value #7"), "acc", 0, {},
                    log=lambda level, text: logged.append((level, text)))
    assert gate.take(("fast/value", "fast", 0, 7), threading.Event()) is None
    assert logged and logged[0][0] == "error" and "fast/value" in logged[0][1] and "skipped" in logged[0][1]
    gate.inbox[("fast/value", "fast", 0, 8)] = RawMessage("fast/value", b"{}")
    assert gate.take(("fast/value", "fast", 0, 8), threading.Event()).body == b"{}"


def test_a_granted_message_is_waited_for_while_its_producer_lives_and_given_up_when_it_is_gone(monkeypatch):
    """A producer too busy to answer the outbox query (seed 5's registrar, encoding its models with
    three missions on 2 cores, took over 30 s) still beats: the consumer waits for its message, and
    says so once. It gives up at once when a newer incarnation of the producer is heard (it was
    restarted: the old one's messages are gone) or the supervisor says it aborted, and when the
    producer falls silent for long."""
    import threading
    import time

    import runtime.lockstep as lockstep
    import runtime.peers as peers
    from runtime.bus import RawMessage
    from runtime.lockstep import StepGate
    from runtime.peers import PeerWatch
    from schemas.mission import Mission
    from schemas.std import Heartbeat, Lifecycle

    monkeypatch.setattr(lockstep, "RECOVER_AFTER_S", 0.05)
    monkeypatch.setattr(lockstep, "PATIENCE_NOTE_S", 0.2)
    monkeypatch.setattr(peers, "PRODUCER_SILENT_S", 0.5)
    mission = Mission.model_validate({"name": "m", "nodes": [{"name": "fast", "component": "components.demo.nodes:Counter"}]})
    watch = PeerWatch(mission, "acc", 0)
    beat = lambda incarnation: watch.on_beat(RawMessage("_heartbeat/fast", Heartbeat.codec().encode(  # noqa: E731
        Heartbeat(node="fast", incarnation=incarnation, pid=1))))
    logged = []
    busy = OutboxBus(lambda: time.sleep(0.02))  # the producer's outbox never answers in time
    gate = StepGate(busy, "acc", 0, {}, log=lambda level, text: logged.append((level, text)),
                    producer_alive=watch.producer_alive)
    late = ("fast/value", "fast", 0, 3)

    def beats_then_sends(until: float):
        while time.monotonic() < until:
            beat(0)
            time.sleep(0.05)
        with gate.cv:
            gate.inbox[late] = RawMessage("fast/value", b"late")
            gate.cv.notify_all()

    start = time.monotonic()
    threading.Thread(target=beats_then_sends, args=(start + 1.5,), daemon=True).start()
    assert gate.take(late, threading.Event()).body == b"late"  # 1.5 s: three times the silence that ends a wait
    assert time.monotonic() - start >= 1.4
    assert [level for level, _ in logged] == ["warning"] and "fast lives, waiting" in logged[0][1]
    logged.clear()
    beat(1)  # restarted: incarnation 0's message can come from nobody
    start = time.monotonic()
    assert gate.take(("fast/value", "fast", 0, 4), threading.Event()) is None
    assert time.monotonic() - start < 0.5
    assert logged[-1][0] == "error" and "fast was restarted (incarnation 1)" in logged[-1][1]
    # silent but vouched for: the supervisor says it is running (computing, no heartbeat): waited on
    def vouched_then_sends(until: float):
        while time.monotonic() < until:
            watch.on_life(RawMessage("_lifecycle/runtime", Lifecycle.codec().encode(
                Lifecycle(node="fast", state="running", detail="computing, no heartbeat for 2 s", incarnation=1))))
            time.sleep(0.1)
        with gate.cv:
            gate.inbox[("fast/value", "fast", 1, 9)] = RawMessage("fast/value", b"vouched")
            gate.cv.notify_all()

    start = time.monotonic()
    threading.Thread(target=vouched_then_sends, args=(start + 1.5,), daemon=True).start()
    assert gate.take(("fast/value", "fast", 1, 9), threading.Event()).body == b"vouched"
    assert time.monotonic() - start >= 1.4
    start = time.monotonic()  # incarnation 1 falls silent
    assert gate.take(("fast/value", "fast", 1, 0), threading.Event()) is None
    assert 0.3 <= time.monotonic() - start < 1.5
    assert "fast has not been heard from" in logged[-1][1]
    beat(1)
    watch.on_life(RawMessage("_lifecycle/runtime", Lifecycle.codec().encode(  # the supervisor's word
        Lifecycle(node="fast", state="aborted", incarnation=1))))
    start = time.monotonic()
    assert gate.take(("fast/value", "fast", 1, 1), threading.Event()) is None
    assert time.monotonic() - start < 0.3 and "fast has stopped" in logged[-1][1]
