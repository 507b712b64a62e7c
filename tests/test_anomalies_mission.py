"""Surface anomalies under the runtime, whole: missions/anomalies_small.yaml (a close sweep of leg B
by the imperfect robot, the anomaly detector on every D415 frame, merged on the wall when the
'anomalies' stage starts, then registered and highlighted by the laser) run once; its recording
read back and compared with the truth masks and the true laser hits."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from components.evaluate.anomalies import evaluate
from conftest import REPO, messages, qam

MISSION = REPO / "missions" / "anomalies_small.yaml"


@pytest.fixture(scope="module")
def anomalies_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("anomalies") / "run"
    proc = qam("run", str(MISSION), "--out", str(out), timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def test_leg_bs_stain_and_crack_are_found_measured_and_nothing_else(anomalies_run):
    r = evaluate(anomalies_run)
    rows = {a["truth"]: a for a in r["anomalies"]}
    assert set(rows) == {"discoloration_00", "crack_00"}, rows.keys()
    assert r["missed"] == [] and r["false"] == [] and r["kinds_right"] == 2, r
    stain, crack = rows["discoloration_00"], rows["crack_00"]
    assert len(stain["detections"]) == 1 and len(crack["detections"]) == 1  # one detection each, across views
    assert stain["iou"] >= 0.9 and abs(stain["area_error"]) <= 0.1, stain
    assert abs(crack["area_error"]) <= 0.15 and crack["iou_2mm"] >= 0.8, crack


def test_every_close_frame_is_seen_and_the_stage_reports(anomalies_run):
    frames = messages(anomalies_run, "anomalies/frame")
    captures = [c for c in messages(anomalies_run, "sim/captures") if c["capture_id"].startswith("wall_b_")]
    assert len(frames) == len(captures) >= 12  # the sweep's: not the overview, nor the highlight's
    assert all(f["finder_readings"] >= 1 for f in frames)  # the finders met the wall in every frame's view
    result = messages(anomalies_run, "anomalies/anomalies")
    assert len(result) == 1 and result[0]["frames"] == len(frames)
    summary = {s["stage"]: s for s in messages(anomalies_run, "sequencer/summary")}
    assert summary["close_scan"]["state"] == summary["anomalies"]["state"] == "done"
    assert result[0]["volumetric"] == []  # leg B has no loose screw in this scene


def test_the_laser_is_servoed_onto_each_anomaly_as_a_frame_with_the_module_off_saw_it(anomalies_run):
    """The registrar places both anomalies; the highlight takes a frame with the laser module off
    at each, lays the anomaly's registered cells on that frame's own segmentation of it, and holds
    the cross against the place so found (``highlight.mark``): the true hit lands within the
    issue's 5 mm of the true anomaly, and nearer it than the registered place is."""
    from components.evaluate.registration import evaluate as registration

    plan = messages(anomalies_run, "highlight/plan")[-1]
    assert [v["status"] for v in plan["views"]] == ["reached", "reached"], plan
    assert all("off the anomaly as seen" in v["detail"] for v in plan["views"]), plan
    r = registration(anomalies_run)
    placed = {p["defect"]: p["error_mm"] for p in r["positions"]}
    hits = {h["defect"]: h["error_mm"] for h in r["laser"] if h["judged"]}
    assert set(hits) == set(placed) and len(hits) == 2, r
    assert all(hits[d] <= 5.0 and hits[d] < placed[d] for d in hits), (hits, placed)


def test_replay_verify_reproduces_the_anomaly_detector_and_the_highlight(anomalies_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(anomalies_run, copy)
    proc = qam("replay", str(copy), "--verify", "anomalies,highlight", timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "\u2713 anomalies: " in proc.stdout + proc.stderr
    assert "\u2713 highlight: " in proc.stdout + proc.stderr  # its marks, segmented again, the same


def test_a_rerun_of_the_unchanged_detector_writes_a_run_folder_with_the_same_outputs(anomalies_run, tmp_path):
    out = tmp_path / "again"
    proc = qam("replay", str(anomalies_run), "--rerun", "anomalies", "--out", str(out), timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    node = json.loads((out / "rerun.json").read_text())["nodes"][0]
    assert node["recorded"] == node["published"] == node["identical"] >= 10 and node["error"] is None, node
    for topic in ("anomalies/anomalies", "anomalies/frame", "sim/captures", "sequencer/summary"):
        assert messages(out, topic) == messages(anomalies_run, topic), topic
    assert (out / "report.json").exists() and (out / "scene" / "ground_truth.json").exists()


def test_a_rerun_takes_todays_code_and_the_new_run_folder_is_evaluated_on_it(anomalies_run, tmp_path, monkeypatch):
    """The detector changed since the run (here: it now finds nothing and publishes no per-frame
    regions): its new outputs replace the recorded ones in the new folder, the evaluator sees the
    change there, ``--verify`` of the new folder holds with today's code, the run is untouched."""
    from components.anomalies.node import AnomalyDetector
    from components.anomalies.pipeline import AnomalyPipeline
    from runtime.console import Console
    from runtime.rerun import rerun_recording
    from runtime.verify import verify_node

    before = (anomalies_run / "recording.mcap").read_bytes()
    recorded_result, recorded_publish = AnomalyPipeline.result, AnomalyDetector.publish

    def blind(self):
        result = recorded_result(self)
        result.anomalies = []
        return result

    def no_frames(self, output, msg):
        return None if output == "frame" else recorded_publish(self, output, msg)

    monkeypatch.setattr(AnomalyPipeline, "result", blind)
    monkeypatch.setattr(AnomalyDetector, "publish", no_frames)
    out = tmp_path / "blind"
    # the sequencer after it: it takes the detector's new status, not the recorded one
    assert rerun_recording(anomalies_run, ["anomalies", "sequencer"], out, Console()) == 0
    node, sequencer = json.loads((out / "rerun.json").read_text())["nodes"]
    assert 0 < node["published"] < node["recorded"] and node["identical"] == 0, node
    assert messages(out, "anomalies/frame") == [] and messages(anomalies_run, "anomalies/frame")
    said = {s["stage"]: s["detail"] for s in messages(out, "sequencer/summary")}
    assert said["anomalies"].startswith("0 anomalies"), said
    assert not {s["stage"]: s["detail"] for s in messages(anomalies_run, "sequencer/summary")}["anomalies"].startswith("0 ")
    assert sequencer["skipped_inputs"] == 0 and sequencer["identical"] < sequencer["recorded"], sequencer
    (result,) = messages(out, "anomalies/anomalies")
    assert result["anomalies"] == [] and messages(anomalies_run, "anomalies/anomalies")[0]["anomalies"]
    assert sorted(evaluate(out)["missed"]) == ["crack_00", "discoloration_00"]
    check = verify_node(out / "recording.mcap", "anomalies")  # its trace is the re-run's: fewer outputs
    assert check.ok and check.total == node["published"], check
    assert (anomalies_run / "recording.mcap").read_bytes() == before


def test_a_rerun_of_a_node_the_run_lacks_or_into_a_used_folder_is_refused(anomalies_run, tmp_path):
    proc = qam("replay", str(anomalies_run), "--rerun", "nosuch", "--out", str(tmp_path / "x"))
    assert proc.returncode != 0 and "no node 'nosuch'" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    used = tmp_path / "used"
    used.mkdir()
    (used / "keep.txt").write_text("mine")
    proc = qam("replay", str(anomalies_run), "--rerun", "anomalies", "--out", str(used))
    assert proc.returncode != 0 and "not an empty folder" in proc.stderr and "Traceback" not in proc.stderr
    assert [p.name for p in used.iterdir()] == ["keep.txt"]
    proc = qam("replay", str(anomalies_run), "--rerun", "anomalies")
    assert proc.returncode != 0 and "needs --out" in proc.stderr and "Traceback" not in proc.stderr


def test_the_rerun_view_shows_the_anomalies(anomalies_run, tmp_path):
    rrd = tmp_path / "run.rrd"
    proc = qam("view", str(anomalies_run), "--save", str(rrd), timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    printed = subprocess.run([str(REPO / ".venv" / "bin" / "rerun"), "rrd", "print", str(rrd)],
                             capture_output=True, text=True, timeout=300)
    paths = set(re.findall(r"(/(?:world|images)/[\w/.-]+)", printed.stdout))
    assert "/images/sim/d415_color/anomalies" in paths, sorted(paths)[:60]
    assert {p for p in paths if p.startswith("/world/anomalies/anomalies/anomaly_")}, sorted(paths)[:60]
