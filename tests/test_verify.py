"""``qam replay --verify``: passes on deterministic pipelines, catches a nondeterministic node."""
import pytest

from conftest import qam, run_mission

PIPELINE = """
name: verify
seed: 5
duration_s: 2
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 25, noise: 0.5}
  - name: scaler
    component: components.demo.nodes:Scaler
    inputs: {value: counter/value}
  - name: acc
    component: components.demo.nodes:Accumulator
    inputs: {value: scaler/scaled}
  - name: adder
    component: components.demo.nodes:Adder
    inputs: {a: counter/value, b: acc/total}
"""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    proc, out = run_mission(tmp_path_factory.mktemp("v"), PIPELINE + """
  - name: noisy
    component: components.demo.nodes:WallClockNoise
    inputs: {value: counter/value}
""")
    assert proc.returncode == 0, proc.stderr
    return out


def test_verify_passes_on_deterministic_nodes(recorded):
    proc = qam("replay", str(recorded), "--verify", "clock,counter,scaler,acc,adder")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # clock 201 ticks, counter 50, scaler 50, acc 50, adder 100
    assert proc.stdout.strip().splitlines()[-1] == "451/451 messages identical"


def test_verify_catches_a_nondeterministic_node(recorded):
    proc = qam("replay", str(recorded), "--verify")
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 1, text
    assert "451/501 messages identical" in text
    assert "not reproducible: noisy: noisy/noisy seq 0 (incarnation 0): .value: recorded" in text
    assert "Traceback" not in text


def test_verify_only_the_nondeterministic_node(recorded):
    proc = qam("replay", str(recorded), "--verify", "noisy")
    assert proc.returncode == 1
    assert "0/50 messages identical" in proc.stdout


def test_verify_rejects_unknown_nodes(recorded):
    proc = qam("replay", str(recorded), "--verify", "ghost")
    assert proc.returncode == 2 and "no node 'ghost'" in proc.stderr and "Traceback" not in proc.stderr


def test_verify_services_and_restarts(tmp_path):
    """Request/reply and a node restarted after a crash both re-run identically (per incarnation)."""
    proc, out = run_mission(tmp_path, """
name: services
duration_s: 2
clock: {lockstep: true}  # the restart is part of the run, however long the machine takes to start a process
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 10}
  - name: doubler
    component: components.demo.nodes:Doubler
  - name: caller
    component: components.demo.nodes:Caller
    inputs: {value: counter/value}
    calls: {doubler: doubler/double}
  - name: crasher
    component: components.demo.nodes:Crasher
    config: {fail_after: 4, only_first_incarnation: true}
    inputs: {value: caller/result}
    restart: {policy: on-failure, max_restarts: 2, backoff_s: 0.1}
""")
    assert proc.returncode == 0, proc.stderr
    v = qam("replay", str(out), "--verify", "caller,doubler,crasher")
    text = v.stdout + v.stderr
    assert v.returncode == 0, text
    assert "crasher: " in text and "2 incarnation(s)" in text
    from conftest import messages

    results = messages(out, "caller/result")
    assert [m["value"] for m in results] == [2 * i + 1 for i in range(len(results))]
    assert len(results) == 20
    passed = messages(out, "crasher/passed")
    assert {m["header"]["incarnation"] for m in passed} == {0, 1}
    assert [m["header"]["seq"] for m in passed if m["header"]["incarnation"] == 0] == [0, 1, 2, 3]


def test_verify_on_a_non_recording(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap at all")
    proc = qam("replay", str(bad), "--verify")
    assert proc.returncode == 2 and "not an MCAP file" in proc.stderr and "Traceback" not in proc.stderr
