"""The three stages under the runtime, whole: missions/explore_small.yaml (a 10 cm site map, a few
views per stage) run once; its recording read back."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, messages, qam

MISSION = REPO / "missions" / "explore_small.yaml"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("explore") / "run"
    proc = qam("run", str(MISSION), "--out", str(out), timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def test_the_stages_run_in_order_each_ending_with_its_numbers(small_run):
    commands = [m["stage"] for m in messages(small_run, "sequencer/stage") if m["command"] == "start"]
    assert commands == ["explore", "nbv", "segment", "scan", "geometry", "register"]
    summary = messages(small_run, "sequencer/summary")
    done = {s["stage"]: s for s in summary if s["state"] == "done"}
    assert set(done) == {"explore", "nbv", "segment", "scan", "geometry", "register"}, summary
    assert done["explore"]["views"] >= 5 and done["explore"]["known_fraction"] > 0.3
    assert done["nbv"]["views"] == 3 and done["nbv"]["mean_entropy"] is not None
    assert done["scan"]["views"] >= 2 and 0 < done["scan"]["coverage"] <= 1
    # the stages' times follow each other (sim clock)
    starts = [m["header"]["stamp_ns"] for m in messages(small_run, "sequencer/stage") if m["command"] == "start"]
    assert starts == sorted(starts)


def test_exploration_publishes_frontiers_and_goals_that_it_knows_from_the_map(small_run):
    frontiers = messages(small_run, "explorer/frontiers")
    targets = messages(small_run, "explorer/target")
    assert frontiers and targets and all(len(f["data"]) > 0 for f in frontiers)
    goals = messages(small_run, "explorer/goal")
    assert len(goals) >= 4 and all(g["avoid_unknown"] for g in goals)  # exploring: the unknown is an obstacle
    stats = messages(small_run, "mapper/stats")
    known = [s["free"] + s["occupied"] for s in stats]
    assert known[-1] > known[0]  # every view made more of the space known


def test_segmentation_picks_the_mockup_faces_and_the_scan_looks_at_them_square(small_run):
    patches = messages(small_run, "segmenter/patches")[-1]
    chosen = [p for p in patches["patches"] if p["id"] in patches["chosen"]]
    assert chosen and all(p["vertical"] and p["area_m2"] >= 0.5 for p in chosen)
    normals = {tuple(np.round(p["normal"], 0)) for p in chosen}
    assert normals <= {(0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)}, normals  # the faces seen from the track's side
    plan = messages(small_run, "scanner/plan")[-1]
    reached = [v for v in plan["views"] if v["status"] == "reached"]
    assert reached and not [v for v in plan["views"] if v["status"] == "planned"], plan  # the last plan says it all
    nbv = messages(small_run, "nbv/plan")[-1]
    assert [v["status"] for v in nbv["views"]].count("reached") == 3, nbv
    assert plan["path_length_m"] <= plan["greedy_length_m"] + 1e-6  # the tour is no longer than greedy
    captures = {c["capture_id"]: c for c in messages(small_run, "sim/captures")}
    scans = [c for cid, c in captures.items() if cid.startswith("scan")]
    assert scans and all({s["sensor"] for s in c["sensors"]} >= {"d415"} for c in scans)
    dense = messages(small_run, "mapper/dense")
    assert dense  # the inspection cloud grew ...
    scan_start = next(m["header"]["stamp_ns"] for m in messages(small_run, "sequencer/stage")
                      if m["stage"] == "scan" and m["command"] == "start")
    assert all(d["header"].stamp_ns >= scan_start for d in dense)  # ... from stage 3's frames only (dense_from_stage)


def test_the_geometry_stage_measures_the_scanned_faces(small_run):
    report = messages(small_run, "geometry/report")
    assert len(report) == 1, report
    r = report[0]
    chosen = messages(small_run, "segmenter/patches")[-1]["chosen"]
    assert {s["id"] for s in r["surfaces"]} <= {f"patch_{i}" for i in chosen} and r["surfaces"]
    for s in r["surfaces"]:
        assert 0 <= s["not_flat_fraction"] <= 1 and 0 < s["max_deviation_mm"] < 100 and s["area_mm2"] > 0.2e6
        assert abs(s["normal"][2]) < 0.2  # the faces are vertical
    assert r["points_used"] > 10_000
    flat = messages(small_run, "geometry/flatness")
    assert flat and len(flat[0]["data"]) > 0


def test_the_registrar_measures_the_geometry_again_on_the_scans_frames_and_the_report_takes_it(small_run):
    """No screws, no self-calibration: the scan's frames through their believed poses, measured by
    the geometry detector's config; the same surfaces as the detector's (whose cloud is the
    mapper's, one point per 2 mm cell), their numbers near; the report is built from it."""
    from components.report.build import collect

    (again,) = messages(small_run, "registrar/geometry")
    (first,) = messages(small_run, "geometry/report")
    assert again["registered"] and not first["registered"]
    ids = [s["id"] for s in first["surfaces"]]
    assert [s["id"] for s in again["surfaces"]] == ids
    for a, b in zip(again["surfaces"], first["surfaces"]):
        assert np.degrees(np.arccos(min(1.0, abs(np.dot(a["normal"], b["normal"]))))) < 0.2
        assert abs(a["not_flat_fraction"] - b["not_flat_fraction"]) < 0.02
        assert abs(a["max_deviation_mm"] - b["max_deviation_mm"]) < 3.0
        assert abs(a["area_mm2"] - b["area_mm2"]) < 0.1 * b["area_mm2"]
    assert messages(small_run, "registrar/flatness")
    data = collect(small_run)
    assert data.geometry.registered and data.flatness is not None
    assert len(data.flatness.data) == len(messages(small_run, "registrar/flatness")[-1]["data"])


def test_stage_coverage_is_measured_from_the_recorded_depth_at_the_true_poses(small_run):
    from components.evaluate.coverage import coverage

    explore = coverage(small_run, "kinect", step_px=4)
    # what 15 frames see depends on the path the explorer takes from its map: explore_small's seeds
    # 1-4 and 7 measured 0.26-0.50 (the map is a coarse one); a run that saw nothing, or a coverage
    # that counted points off the truth, would fall outside
    assert 0.2 < explore.fraction <= 1.0 and explore.captures >= 5
    scan = coverage(small_run, "d415", ["wall_a", "wall_b"], {c["capture_id"] for c in messages(small_run, "sim/captures")
                                                                if c["capture_id"].startswith("scan")})
    assert scan.captures >= 2 and scan.fraction > 0.1
    nothing = coverage(small_run, "d415", ["wall_a", "wall_b"], set())
    assert nothing.captures == 0 and nothing.fraction == 0.0  # no frames: nothing covered


def test_replay_verify_reproduces_the_mapper_and_every_planner(small_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(small_run, copy)
    proc = qam("replay", str(copy), "--verify", "mapper,explorer,nbv,segmenter,scanner,sequencer,geometry,registrar,arm",
               timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout + proc.stderr
    for node in ("mapper", "explorer", "nbv", "segmenter", "scanner", "sequencer", "geometry", "registrar", "arm"):
        assert f"\u2713 {node}: " in text and "identical" in text, text[-3000:]


def test_the_rerun_view_shows_each_stage(small_run, tmp_path):
    rrd = tmp_path / "run.rrd"
    proc = qam("view", str(small_run), "--save", str(rrd), timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rerun = REPO / ".venv" / "bin" / "rerun"
    printed = subprocess.run([str(rerun), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=300)
    assert printed.returncode == 0, printed.stderr[-2000:]
    paths = set(re.findall(r"(/(?:world|logs)/[\w/.-]+)", printed.stdout))
    for expected in ("/world/maps/coarse", "/world/maps/fine", "/world/plans/nbv/views", "/world/plans/scan/path",
                     "/world/patches", "/world/explorer_frontiers", "/logs/stages"):
        assert expected in paths, sorted(paths)[:80]
    assert any(p.startswith("/world/mapper_dense/") for p in paths)
