"""Supervision: restart policies, clean aborts, signals, SIGKILL + recover, no orphan processes."""
import os
import signal
import threading
import time

import psutil
import pytest

from conftest import BusWatch, messages, qam, qam_bg, qam_processes_for, run_mission, stop, wait_for, write_mission
from runtime.bus import Bus, peer_config
from runtime.recording import Recording

CRASHING = """
name: crashing
duration_s: 3
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 10}
  - name: crasher
    component: components.demo.nodes:Crasher
    config: {fail_after: 3, only_first_incarnation: ONLY}
    inputs: {value: counter/value}
    restart: {policy: POLICY, max_restarts: 2, backoff_s: 0.1}
"""

ENDLESS = """
name: endless
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 50}
  - name: scaler
    component: components.demo.nodes:Scaler
    inputs: {value: counter/value}
"""


def _mission(policy: str, only: bool) -> str:
    return CRASHING.replace("POLICY", policy).replace("ONLY", "true" if only else "false")


def test_on_failure_restarts_and_the_mission_completes(tmp_path):
    # long enough in sim time for the new incarnation to come up and publish on a loaded machine
    proc, out = run_mission(tmp_path, _mission("on-failure", True).replace("duration_s: 3", "duration_s: 10"))
    assert proc.returncode == 0, proc.stderr
    assert "node 'crasher' failed (code 1): ValueError: deliberate failure on input 3" in " ".join(proc.stderr.split())
    states = [(m["node"], m["state"]) for m in messages(out, "_lifecycle/runtime")]
    assert ("crasher", "restarting") in states
    passed = messages(out, "crasher/passed")
    assert {m["header"]["incarnation"] for m in passed} == {0, 1}


def test_restarts_exhausted_abort_with_the_nodes_last_error(tmp_path):
    # long enough in sim time for three incarnations to start and fail, even on a loaded machine
    proc, out = run_mission(tmp_path, _mission("on-failure", False).replace("duration_s: 3", "duration_s: 30"))
    text = " ".join(proc.stderr.split())
    assert proc.returncode == 1, text
    assert "mission 'crashing' aborted: node 'crasher' failed after 2 restart(s) (exit code 1): " \
           "ValueError: deliberate failure on input 3" in text
    assert "Traceback" not in text
    info = qam("info", str(out))  # the recording is complete and indexed
    assert info.returncode == 0, info.stderr
    life = [m["state"] for m in messages(out, "_lifecycle/crasher")]
    assert life.count("failed") == 3


def test_never_policy_aborts_at_once_with_a_valid_recording(tmp_path):
    proc, out = run_mission(tmp_path, _mission("never", False))
    assert proc.returncode == 1
    assert "node 'crasher' failed (exit code 1)" in " ".join(proc.stderr.split())
    with Recording(out) as rec:
        assert rec.summary.statistics.message_count > 0
    assert [m["state"] for m in messages(out, "_lifecycle/runtime")][-1] == "failed"
    assert not qam_processes_for(out)


def test_setup_failure_names_the_node(tmp_path):
    proc, _ = run_mission(tmp_path, """
name: badsetup
nodes:
  - name: camera
    component: components.demo.sensors:FakeRgbd
    config: {width: 100000000, height: 100000}
""")
    text = " ".join(proc.stderr.split())
    assert proc.returncode == 1 and "node 'camera'" in text and "setup failed" in text and "Traceback" not in text


def test_a_node_behind_its_inputs_handles_all_of_them_before_stopping(tmp_path):
    """Each input takes the worker longer than the drain's quiet period: it still gets them all."""
    proc, out = run_mission(tmp_path, """
name: behind
duration_s: 1
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 8}
  - name: worker
    component: components.demo.nodes:SlowWorker
    config: {work_s: 0.4}
    inputs: {value: counter/value}
""")
    assert proc.returncode == 0, proc.stderr
    sent = messages(out, "counter/value")
    assert len(sent) >= 8
    assert [m["value"] for m in messages(out, "worker/done")] == [m["value"] for m in sent]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_everything_and_keeps_a_valid_recording(tmp_path, sig, free_port):
    mission = write_mission(tmp_path / "m.yaml", ENDLESS + f"bus: {{listen: ['tcp/127.0.0.1:{free_port}']}}\n")
    out = tmp_path / "run"
    proc = qam_bg("run", str(mission), "--out", str(out), "--namespace", "sig")
    with BusWatch(f"tcp/127.0.0.1:{free_port}", "sig") as watch:
        assert watch.wait_count("scaler/scaled", 60, 60), "the pipeline never ran"
    children = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
    code, _, err = stop(proc, sig)
    assert code == 128 + int(sig), err
    assert wait_for(lambda: not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
                                    for p in children), 10), "orphan processes left"
    scaled = messages(out, "scaler/scaled")
    counter = messages(out, "counter/value")
    assert len(counter) >= 50 and len(scaled) == len(counter)  # the pipeline drained before stopping
    assert [m["state"] for m in messages(out, "_lifecycle/scaler")][-1] == "stopped"


def test_sigkill_of_the_whole_runtime_then_recover(tmp_path, free_port):
    """Kill -9 everything mid-run; `qam recover` keeps >= 99 % of what was on the bus."""
    text = ENDLESS + f"bus: {{listen: ['tcp/127.0.0.1:{free_port}']}}\nrecorder: {{chunk_seconds: 1.0}}\n"
    mission = write_mission(tmp_path / "m.yaml", text)
    out = tmp_path / "run"
    proc = qam_bg("run", str(mission), "--out", str(out), "--namespace", "kill")
    seen: dict[str, int] = {}
    lock = threading.Lock()

    def count(raw):
        with lock:
            seen[raw.topic] = seen.get(raw.topic, 0) + 1

    with Bus.open(peer_config([f"tcp/127.0.0.1:{free_port}"]), "kill") as bus:
        bus.subscribe("**", count)
        assert wait_for(lambda: seen.get("counter/value", 0) > 100, 60)
        time.sleep(1.7)  # mid-chunk
        everyone = [proc.pid] + [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
        for pid in everyone:
            os.kill(pid, signal.SIGKILL)
        assert wait_for(lambda: not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
                                        for p in everyone[1:]), 10)
    proc.wait(timeout=10)
    assert not qam_processes_for(out)
    broken = out / "recording.mcap"
    unreadable = qam("info", str(broken))
    assert unreadable.returncode == 2 and "qam recover" in unreadable.stderr and "Traceback" not in unreadable.stderr
    rec = qam("recover", str(broken))
    assert rec.returncode == 0, rec.stderr
    import re
    from_journal = int(re.search(r"(\d+) from its journal", " ".join(rec.stderr.split())).group(1))
    assert from_journal > 0  # the open chunk died with the writer; its journal kept it
    fixed = out / "recording.recovered.mcap"
    with Recording(fixed) as r:
        counts = {t: r.summary.statistics.channel_message_counts[c.id] for t, c in r.topics.items()}
    for topic in ["counter/value", "scaler/scaled", "clock/clock"]:
        assert counts[topic] >= 0.99 * seen[topic], (topic, counts[topic], seen[topic])
    total_seen = sum(seen.values())
    assert sum(counts.values()) >= 0.99 * total_seen
    assert broken.read_bytes()[:8] == fixed.read_bytes()[:8]  # the original file is left as it was


def test_frozen_node_is_detected_by_heartbeat(tmp_path, free_port):
    mission = write_mission(tmp_path / "m.yaml", ENDLESS + "heartbeat_timeout_s: 2\n"
                            + f"bus: {{listen: ['tcp/127.0.0.1:{free_port}']}}\n")
    out = tmp_path / "run"
    proc = qam_bg("run", str(mission), "--out", str(out), "--namespace", "frozen")
    with BusWatch(f"tcp/127.0.0.1:{free_port}", "frozen") as watch:
        assert watch.wait_state("runtime", "running", 60) and watch.wait_count("_heartbeat/scaler", 2, 30)
    scaler = next(p for p in qam_processes_for(out) if "--node scaler" in " ".join(p.cmdline()))
    scaler.suspend()  # SIGSTOP: alive but silent
    _, err = proc.communicate(timeout=60)
    text = " ".join(err.split())
    assert proc.returncode == 1, text
    assert "node 'scaler' failed" in text and "no heartbeat for 2 s" in text
    assert not qam_processes_for(out)


def test_a_peer_that_joins_a_running_run_learns_each_nodes_state(tmp_path, free_port):
    """Lifecycle events are published once; one who joins later asks the runtime (a get on
    ``_lifecycle/<node>``) and hears the last event about each node, not nothing; ``qam status``
    asks for all of them (``_lifecycle/*``), and says so clearly when the run is gone."""
    mission = write_mission(tmp_path / "m.yaml", ENDLESS + f"bus: {{listen: ['tcp/127.0.0.1:{free_port}']}}\n")
    proc = qam_bg("run", str(mission), "--out", str(tmp_path / "run"), "--namespace", "late")
    with BusWatch(f"tcp/127.0.0.1:{free_port}", "late") as early:
        assert wait_for(lambda: "running" in early.states.get("runtime", []), 60)
        assert early.wait_count("_heartbeat/scaler", 2, 30)
        with BusWatch(f"tcp/127.0.0.1:{free_port}", "late") as late:
            assert wait_for(lambda: late.current_state("runtime") is not None, 10)
            assert not late.states.get("runtime")  # it heard no event ...
            assert late.current_state("runtime") == "running"  # ... and knows anyway
            assert late.current_state("scaler") == early.states["scaler"][-1] == "ready"
            assert late.current_state("nobody") is None
        shown = qam("status", str(tmp_path / "run"), "--namespace", "late")  # where it listens: from the run folder
        assert shown.returncode == 0, shown.stderr
        rows = {line.split("│")[1].strip(): line.split("│")[2].strip() for line in shown.stdout.splitlines()
                if line.count("│") >= 5}
        assert rows.get("runtime") == "running" and rows.get("scaler") == "ready" and "counter" in rows, shown.stdout
    code, _, err = stop(proc)
    assert code == 143, err
    gone = qam("status", str(tmp_path / "run"), "--namespace", "late", "--timeout", "1")
    assert gone.returncode != 0 and "no run answers" in gone.stderr and "Traceback" not in gone.stderr, gone.stderr


def test_a_setup_longer_than_the_heartbeat_timeout_is_not_taken_for_a_hang(tmp_path):
    """Heartbeats start once setup is done; a node that set up for longer than the timeout is alive."""
    proc, out = run_mission(tmp_path, """
name: slowsetup
stop_when: [counter]
heartbeat_timeout_s: 2
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 50, count: 20}
  - name: worker
    component: components.demo.nodes:SlowWorker
    config: {work_s: 0.0, setup_s: 4.0}
    inputs: {value: counter/value}
""")
    assert proc.returncode == 0, proc.stderr
    assert len(messages(out, "worker/done")) == 20


def test_a_node_computing_without_heartbeats_is_not_taken_for_a_hang(tmp_path):
    """A handler in one long call that holds Python's lock (a normal estimate on millions of points)
    starves the heartbeat thread; the supervisor sees the CPU in use and waits (a stopped process,
    using none, is killed: test_frozen_node_is_detected_by_heartbeat)."""
    proc, out = run_mission(tmp_path, """
name: busy
stop_when: [counter]
heartbeat_timeout_s: 2
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 0.5, count: 3}
  - name: worker
    component: components.demo.nodes:SlowWorker
    config: {work_s: 4.5, hold_gil: true}
    inputs: {value: counter/value}
""")
    assert proc.returncode == 0, proc.stderr
    assert len(messages(out, "worker/done")) >= 1
    assert "not taken for hung" in proc.stderr
    # and said so on the bus, where its peers count it as hearing from it (lockstep consumers wait on)
    vouched = [e for e in messages(out, "_lifecycle/runtime") if e["node"] == "worker" and e["state"] == "running"]
    assert vouched and "computing, no heartbeat" in vouched[0]["detail"], messages(out, "_lifecycle/runtime")


@pytest.mark.parametrize("computing", [True, False])
def test_a_setup_past_the_ready_timeout_is_waited_for_only_while_it_computes(tmp_path, computing):
    """Generating a scene on a loaded machine can outlast ``ready_timeout_s``: a node using the CPU
    gets more time; one that sits idle is reported."""
    proc, out = run_mission(tmp_path, f"""
name: slowready
stop_when: [counter]
ready_timeout_s: 2
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {{rate_hz: 50, count: 5}}
  - name: worker
    component: components.demo.nodes:SlowWorker
    config: {{work_s: 0.0, setup_s: 3.5, hold_gil: {str(computing).lower()}}}
    inputs: {{value: counter/value}}
""")
    text = " ".join(proc.stderr.split())
    if computing:
        assert proc.returncode == 0, text
        assert "still setting up, computing: worker" in text and len(messages(out, "worker/done")) == 5
    else:
        assert proc.returncode != 0 and "not ready after 2 s: worker" in text, text
        assert "Traceback" not in text


def test_many_nodes_starting_together_on_few_cores_count_as_computing(monkeypatch):
    """Fifteen nodes importing at once on two cores get an eighth of a core each: together they
    are busy (the start is extended); the same nodes idle are not."""
    from types import SimpleNamespace

    from runtime import children as ch

    kids = ch.Children.__new__(ch.Children)
    names = [f"n{i}" for i in range(15)]
    kids.children = {n: SimpleNamespace(name=n) for n in names}
    sampled = {n: 10.0 for n in names}
    monkeypatch.setattr(ch.os, "getloadavg", lambda: (2.0, 2.0, 2.0))  # the bar on a machine with no other load
    monkeypatch.setattr(ch.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(ch, "_cpu_seconds", lambda c: 10.0 + 2 / 15 * 30.0)  # 2 cores shared over 30 s
    assert kids._any_busy(names, sampled, 30.0)
    monkeypatch.setattr(ch, "_cpu_seconds", lambda c: 10.01)
    assert not kids._any_busy(names, sampled, 30.0)


def test_a_node_starved_of_cpu_on_a_saturated_machine_is_computing_and_a_waiting_one_is_not(monkeypatch):
    """The registrar, in a long native call on 2 cores shared with 15 nodes and a test run, got a
    sixth of a core and was killed as hung (the bar was a quarter); one waiting forever uses none."""
    from runtime import children as ch

    monkeypatch.setattr(ch.os, "getloadavg", lambda: (1.5, 1.5, 1.5))
    monkeypatch.setattr(ch.os, "cpu_count", lambda: 2)
    assert ch._computed(100.0, 100.0 + 15.0 / 6, 15.0)  # a sixth of a core over 15 s
    assert not ch._computed(100.0, 100.02, 15.0)  # waiting: a few timer wake-ups
    assert not ch._computed(None, 100.0, 15.0)  # not sampled
    assert not ch._computed(100.0, 100.0 + 0.04 * 15.0, 15.0)  # 0.04 of a core, on a machine with room


def test_on_an_oversubscribed_machine_a_smaller_share_is_computing_but_waiting_is_not(monkeypatch):
    """Three missions started at once on 2 cores (load ~20): the sim and the mapper setting up got
    0.04 of a core each and the start was aborted as stuck. The bar follows the load, down to a
    tenth of ``BUSY_SHARE``; a process waiting forever stays below it."""
    from runtime import children as ch

    monkeypatch.setattr(ch.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(ch.os, "getloadavg", lambda: (20.0, 12.0, 6.0))
    assert ch.busy_share() == pytest.approx(ch.BUSY_SHARE / 10)
    assert ch._computed(100.0, 100.0 + 0.04 * 30.0, 30.0)
    assert not ch._computed(100.0, 100.02, 30.0)
    monkeypatch.setattr(ch.os, "getloadavg", lambda: (200.0, 12.0, 6.0))
    assert ch.busy_share() == pytest.approx(ch.BUSY_SHARE / 10)  # never below a tenth
    assert not ch._computed(100.0, 100.02, 30.0)


def test_a_node_that_just_died_with_restarts_left_is_coming_back_until_the_supervisor_decides():
    """In lockstep the world waits for a node coming back; a node whose process has exited but
    which the supervisor has not yet taken note of may come back too (the clock must not run on
    without it); one without restarts left, or stopped cleanly and noted, is not coming back."""
    import subprocess
    import sys
    from types import SimpleNamespace

    from runtime import children as ch
    from schemas.mission import RestartPolicy

    dead = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    dead.wait()
    kids = ch.Children.__new__(ch.Children)
    spec = SimpleNamespace(restart=RestartPolicy(policy="on-failure", max_restarts=2, backoff_s=0.1))
    c = SimpleNamespace(name="n", spec=spec, proc=dead, restart_at=None, restarts=0, incarnation=0, ready=True,
                        state="running")
    kids.children = {"n": c}
    assert kids.alive("n") is None and kids.coming_back("n")  # exited, not yet noted: it may come back
    c.restarts = 2
    assert not kids.coming_back("n")  # no restarts left: it will not
    c.restarts, c.proc, c.restart_at = 1, None, 1e18
    assert kids.coming_back("n")  # noted, backing off
    c.restart_at = None
    assert not kids.coming_back("n")  # gone for good
    # said it failed, its process still tearing its session down (seconds on a loaded machine: the
    # clock ran a 2 s mission to its end in that gap, and the restarted node never took part)
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        c.proc, c.state, c.restarts = alive, "failed", 0
        assert kids.alive("n") is None and kids.coming_back("n")
        c.state = "running"
        assert not kids.coming_back("n")  # running, ready: not coming back, it is here
    finally:
        alive.kill()
        alive.wait()


def test_corrupt_and_missing_recordings_are_reported(tmp_path):
    garbage = tmp_path / "g.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + os.urandom(500))
    for cmd in (["info"], ["view", "--save", str(tmp_path / "x.rrd")], ["replay"], ["recover"]):
        proc = qam(cmd[0], str(garbage), *cmd[1:], timeout=60) if cmd[0] != "view" else qam("view", str(garbage), *cmd[1:])
        text = proc.stdout + proc.stderr
        assert "Traceback" not in text, (cmd, text)
        if cmd[0] != "recover":
            assert proc.returncode == 2, (cmd, text)
            assert str(garbage) in " ".join(text.split())
    missing = qam("info", str(tmp_path / "none.mcap"))
    assert missing.returncode == 2 and "no such recording" in missing.stderr
