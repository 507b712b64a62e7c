"""The registrar under the runtime, whole: missions/screws_small.yaml (its last stage registers the
D415 frames onto each other, the local model onto the overview's site model, and maps the
defects), read back from its recording and compared with the truth the scene exported."""
from __future__ import annotations

import json
import shutil

import numpy as np

from conftest import messages, qam


def test_every_checked_screw_is_one_world_locked_defect_within_5_mm_of_the_truth(screws_run):
    """Despite the configured robot errors (the mission's ``robot: {}``, the defaults), the
    registered positions of the swept face's screws land within 5 mm of the true heads, nearer than
    the detector's own. (The other wall's screw 2 cm from the corner, caught at grazing view at the
    frames' edge, is off by ~5 mm along its wall: stereo depth seen edge-on; not asserted.)"""
    checked = [d for d in messages(screws_run, "screw_check/screws")[-1]["screws"] if d["accepted"]]
    defects = messages(screws_run, "registrar/defects")[-1]
    screws = [d for d in defects["defects"] if d["kind"] == "screw"]
    assert len(screws) == len(checked) >= 10 and {d["id"] for d in screws} == {c["id"] for c in checked}
    truth = json.loads((screws_run / "scene" / "ground_truth.json").read_text())["screws"]
    T = np.array([t["position_m"] for t in truth])
    registered, believed = [], []
    for d in screws:
        k = int(np.argmin(np.linalg.norm(T - d["position_m"], axis=1)))
        assert d["state"] == truth[k]["state"] and 0 < d["position_std_mm"] < 5
        if truth[k]["surface"] != "wall_b":
            continue
        registered.append(1e3 * np.linalg.norm(T[k] - d["position_m"]))
        believed.append(1e3 * np.linalg.norm(T[k] - d["believed_m"]))
    assert len(registered) >= 10 and max(registered) < 5.0, registered
    assert np.median(registered) < np.median(believed), (registered, believed)


def test_the_frames_and_the_site_are_registered_and_reported(screws_run):
    report = messages(screws_run, "registrar/registration")[-1]
    captures = [m for m in messages(screws_run, "sim/captures") if m["capture_id"].startswith("wall_b")]
    assert [f["capture_id"] for f in report["frames"]] == [c["capture_id"] for c in captures]
    corrected = [f for f in report["frames"] if f["constrained"]]
    assert len(corrected) >= len(report["frames"]) // 2
    assert all(f["translation_mm"] < 8 and f["rotation_deg"] < 0.5 for f in report["frames"])
    site = report["site"]
    assert site["local_surfels"] > 500 and site["site_surfels"] > 100 and report["site_points"] > 1000
    # the Kinect's multipath puts the site model centimetres off the mockup: measured, not applied
    assert site["measured_translation_mm"] > site["applied_translation_mm"] and site["applied_translation_mm"] < 0.5
    clouds = messages(screws_run, "registrar/model"), messages(screws_run, "registrar/site")
    assert all(len(c) == 1 for c in clouds)
    summary = {s["stage"]: s for s in messages(screws_run, "sequencer/summary")}
    assert summary["register"]["state"] == "done"


def test_replay_verify_reproduces_the_registrar(screws_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(screws_run, copy)
    proc = qam("replay", str(copy), "--verify", "registrar", timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "\u2713 registrar: " in proc.stdout + proc.stderr


def test_the_laser_cross_lands_within_5_mm_of_every_defect_it_points_at(screws_run):
    from components.evaluate.registration import evaluate

    result = evaluate(screws_run)
    plan = messages(screws_run, "highlight/plan")[-1]["views"]
    assert len(plan) == result["defects"] and all(v["status"] == "reached" and v["capture_id"] for v in plan)
    errors = [h["error_mm"] for h in result["laser"]]
    assert len(errors) == result["defects"] and all(e is not None and e < 5.0 for e in errors), errors
    on_heads = [h["surface"].startswith("screw_") for h in result["laser"]]
    assert sum(on_heads) >= 0.8 * len(on_heads)  # on the heads (8.5 mm wide), not beside them


def test_the_run_writes_a_report_that_renders_and_meets_its_targets(screws_run, tmp_path):
    """``qam run`` left report.json (the truth's schema) and report.html; Chromium (headless,
    Debian's, driven by playwright-core) loads the page and every figure in it; ``qam evaluate``
    passes the run and writes evaluation.json."""
    import subprocess

    from conftest import REPO
    from schemas.inspection import InspectionReport

    report = InspectionReport.model_validate_json((screws_run / "report.json").read_text())
    assert report.source == "measured" and len(report.screws) >= 10
    # the swept wall's loose screw at least (the other wall's, 2 cm from the corner and caught
    # edge-on at the frames' border, is found on some machines only); `qam evaluate` below judges
    # "loose flagged exactly" over the screws the D415 really saw
    assert sum(s.state == "loose" for s in report.screws) >= 1
    shot = tmp_path / "report.png"
    proc = subprocess.run(["node", str(REPO / "tests" / "js" / "render_report.mjs"), str(screws_run / "report.html"),
                           str(shot)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    page = json.loads(proc.stdout)
    assert not page["errors"] and page["tables"] >= 4 and "Screws" in page["headings"]
    assert page["images"] and all(i["complete"] and i["width"] > 200 and i["height"] > 200 for i in page["images"])
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("L"), float)
    assert pixels.shape[0] > 1500 and pixels.std() > 20  # a long page with figures, not a blank one
    proc = qam("evaluate", str(screws_run), timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((screws_run / "evaluation.json").read_text())
    names = {r["quantity"] for r in result["rows"]}
    assert result["passed"] and {"found", "loose flagged", "laser hit on the true defect (max / median)"} <= names



def test_the_d415_servos_the_cross_onto_each_screw_head(screws_run):
    """Aimed from the arm's belief alone, the cross lands 1-4 mm off the heads (the module's
    mount and the joints' offsets); the D415 sees the head (module off) and the cross (module on)
    from the same posture and the arm moves by their difference: the final hits are within a
    millimetre of the true heads for most screws, and nearer than the first, belief-only aim."""
    truth = np.array([s["position_m"] for s in json.loads((screws_run / "scene" / "ground_truth.json").read_text())["screws"]])
    hits = {m["capture_id"]: m["laser_hit_m"] for m in messages(screws_run, "sim/_truth/captures") if m["sensor"] == "lrf"}
    lit = [m["capture_id"] for m in messages(screws_run, "sim/captures") if m["capture_id"].startswith("highlight")]
    info = {m["capture_id"]: m for m in messages(screws_run, "sim/captures")}
    plan = messages(screws_run, "highlight/plan")[-1]["views"]
    first, final = [], []
    for v in plan:
        if not v["detail"].split(": ")[-1].startswith("cross"):
            continue
        k = lit.index(v["capture_id"])
        while k > 0 and info[lit[k - 1]]["laser_cross"]:  # back to the first lit capture at this screw
            k -= 1
        error = lambda cid: float(1e3 * np.linalg.norm(truth - np.array(hits[cid]), axis=1).min())  # noqa: E731
        first.append(error(lit[k]))
        final.append(error(v["capture_id"]))
    assert len(final) >= 0.8 * len(plan), [v["detail"] for v in plan]  # the cross and the head seen, mostly
    assert all(info[v["capture_id"]]["laser_cross"] for v in plan)
    assert np.median(final) < 1.0 and np.median(final) < 0.6 * np.median(first), (first, final)
    assert sum(e < 1.5 for e in final) >= 0.7 * len(final), final


def test_the_control_points_tie_the_self_calibration_to_the_site_frame(screws_run):
    """The sweep looks at the site's two surveyed targets from three postures each; the survey
    finder sights every target in every one of those frames and in no other; the screw detector
    does not take the floor views; the self-calibration, tied to them, brings their sightings from
    millimetres off their surveyed centres to a fraction of one, and the screws with them."""
    survey = [m for m in messages(screws_run, "sim/captures") if m["survey"]]
    assert len(survey) == 6 and all(m["capture_id"].startswith("survey_") for m in survey)
    frames = messages(screws_run, "survey/sightings")  # the frames a target was in view of, unhidden
    seen = [f for f in frames if f["sightings"]]
    assert sorted(f["capture_id"] for f in seen) == sorted(m["capture_id"] for m in survey)
    assert {s["control_point"] for f in seen for s in f["sightings"]} == {"cp_a", "cp_b"}
    assert sum(len(f["sightings"]) for f in seen) >= 6
    assert not {f["capture_id"] for f in messages(screws_run, "screws/frame")} & {f["capture_id"] for f in frames}
    defects = messages(screws_run, "registrar/defects")[-1]
    cal = defects["calibration"]
    assert cal["applied"] and cal["control_points"] == 2
    assert cal["control_point_error_after_mm"] < 0.5 < cal["control_point_error_mm"], cal
    # and the screws land where they are: the robot's common offset, which no screw shows, is gone
    # (without the control points: 2.88 mm at the median, 4.59 at most; with them 1.40 / 1.94)
    truth = json.loads((screws_run / "scene" / "ground_truth.json").read_text())["screws"]
    T = np.array([t["position_m"] for t in truth if t["surface"] == "wall_b"])
    errors = [1e3 * np.linalg.norm(T - d["position_m"], axis=1).min() for d in defects["defects"] if d["kind"] == "screw"]
    errors = [e for e in errors if e < 10]  # wall_b's (the other wall's corner screw is not)
    assert len(errors) >= 10 and np.median(errors) < 2.0, errors
