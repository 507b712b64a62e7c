"""Screws under the runtime, whole: missions/screws_small.yaml (the sweep of leg B, the detector on
every D415 frame, the laser check of each screw found) run once; its recording read back and
compared with the truth the scene exported."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from conftest import REPO, messages, qam


def _truth(run: Path, face: str) -> list[dict]:
    gt = json.loads((run / "scene" / "ground_truth.json").read_text())
    return [s for s in gt["screws"] if s["surface"] == face]


def test_every_screw_of_the_swept_face_is_found_once_and_nothing_else(screws_run):
    frames = messages(screws_run, "screws/frame")
    captures = [m for m in messages(screws_run, "sim/captures") if m["capture_id"].startswith("wall_b")]
    assert len(frames) == len(captures) >= 10 and sum(f["candidates"] for f in frames) > 0
    found = [d for d in messages(screws_run, "screw_check/screws")[-1]["screws"] if d["accepted"]]
    truth = _truth(screws_run, "wall_b")
    assert len(truth) >= 10
    d = np.linalg.norm(np.array([t["position_m"] for t in truth])[:, None] - np.array([f["position_m"] for f in found])[None], axis=2)
    assert (d.min(axis=1) < 0.01).all(), f"missed {[t['id'] for t, m in zip(truth, d.min(axis=1)) if m >= 0.01]}"
    every = np.array([t["position_m"] for t in json.loads((screws_run / "scene" / "ground_truth.json").read_text())["screws"]])
    d_all = np.linalg.norm(every[:, None] - np.array([f["position_m"] for f in found])[None], axis=2)
    assert (d_all.min(axis=0) < 0.01).all()  # none false (a wall_a screw at the corner may be seen too)
    assert len(found) - len(truth) == sum(1 for j in range(len(found)) if d[:, j].min() >= 0.01)  # none twice
    assert max(f["sightings"] for f in found) >= 2  # overlapping frames merged


def test_the_laser_flags_the_loose_and_recessed_screws_exactly(screws_run):
    found = [d for d in messages(screws_run, "screw_check/screws")[-1]["screws"] if d["accepted"]]
    truth = _truth(screws_run, "wall_b")
    assert {t["state"] for t in truth} == {"ok", "loose", "recessed"}
    for t in truth:
        f = min(found, key=lambda f: np.linalg.norm(np.subtract(f["position_m"], t["position_m"])))
        assert f["state"] == t["state"], (t, f)
        assert abs(f["protrusion_mm"] - t["protrusion_mm"]) < 0.7, (t, f)
    plan = messages(screws_run, "screw_check/plan")[-1]
    assert len(plan["views"]) == 7 * len(found) and all(v["status"] == "reached" for v in plan["views"])
    summary = {s["stage"]: s for s in messages(screws_run, "sequencer/summary")}
    assert summary["scan"]["state"] == summary["screws"]["state"] == "done"


def test_a_screws_readings_are_taken_from_one_posture(screws_run):
    """The readings around a head and beside it are taken with the arm's joints solved from the
    head's posture: the calibration errors of a screw's seven readings are the same, and cancel in
    the protrusion (from other postures they differed by up to 0.8 mm on the whole mission)."""
    from scipy.spatial.transform import Rotation

    truth = {m["capture_id"]: m for m in messages(screws_run, "sim/_truth/captures") if m["sensor"] == "lrf"}
    error = []  # how far the believed beam point is off the real one along the beam (the wall's normal:
    # leg B's, or leg A's for a screw by the inside corner that the sweep saw obliquely)
    for r in messages(screws_run, "sim/lrf"):
        if r["capture_id"].startswith("screws_") and r["distances_m"][0] > 0:
            t = truth[r["capture_id"]]
            d = r["distances_m"][0]
            believed = np.array(r["origins_m"][0]) + d * np.array(r["directions"][0])
            real = np.array(t["position_m"]) + d * Rotation.from_quat(t["orientation_xyzw"]).as_matrix()[:, 2]
            error.append(1e3 * np.array(r["directions"][0]) @ (believed - real))
    views = messages(screws_run, "screw_check/plan")[-1]["views"]
    spots = ["head", "head+a", "head-a", "head+c", "head-c", "left", "right"]
    assert len(error) == len(views) and [v["detail"].split()[-1] for v in views[:7]] == spots
    each = np.array(error).reshape(-1, 7)  # every view reached, in plan order (asserted above)
    assert np.abs(each.std(axis=0)).max() > 0.05  # the errors differ from screw to screw ...
    assert np.abs(each - each[:, :1]).max() < 0.1  # ... not within one


def test_replay_verify_reproduces_the_detector_and_the_check(screws_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(screws_run, copy)
    proc = qam("replay", str(copy), "--verify", "screws,screw_check", timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout + proc.stderr
    for node in ("screws", "screw_check"):
        assert f"\u2713 {node}: " in text, text[-3000:]


def test_the_rerun_view_shows_the_screws_and_the_defect_map(screws_run, tmp_path):
    rrd = tmp_path / "run.rrd"
    proc = qam("view", str(screws_run), "--save", str(rrd), timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    printed = subprocess.run([str(REPO / ".venv" / "bin" / "rerun"), "rrd", "print", str(rrd)],
                             capture_output=True, text=True, timeout=300)
    assert printed.returncode == 0, printed.stderr[-2000:]
    paths = set(re.findall(r"(/(?:world|images)/[\w/.-]+)", printed.stdout))
    assert "/world/screw_check/screws" in paths and "/images/sim/d415_color/screws" in paths, sorted(paths)[:60]
    assert any(p.startswith("/world/defects/screw/screw_det_") for p in paths), sorted(paths)[:60]  # the registrar's


def test_the_detector_is_wired_to_the_d415_and_finder_data_alone():
    """A bundle input can ask for some sensors' data only: the Kinect frames of exploration are not
    even delivered to the screw detector (its frames still carry every sensor's pose); the finders'
    readings are (they correct the stereo depth)."""
    from components.screws.checker import ScrewChecker
    from components.screws.node import ScrewDetector
    from runtime.executor import input_wiring
    from runtime.mission import parse_mission

    mission = parse_mission((REPO / "missions" / "explore.yaml").read_text(), "explore.yaml")
    detector = input_wiring(ScrewDetector, mission.node("screws"), mission)
    assert {"sim/captures", "sim/d415_color", "sim/d415_depth", "sim/d415_calibration", "sim/lrf"} <= set(detector)
    assert not [t for t in detector if "kinect" in t]
    checker = input_wiring(ScrewChecker, mission.node("screw_check"), mission)
    assert "sim/lrf" in checker and not [t for t in checker if "kinect" in t or "d415" in t]
