"""``qam evaluate REPORT GROUND_TRUTH`` on reports made from a scene's own truth: a perfect one
passes, one wrong screw state or one anomaly moved by 3 cm fails it, a malformed one is refused
with a clear message (no traceback)."""
from __future__ import annotations

import json

import pytest

from conftest import qam


@pytest.fixture(scope="module")
def truth_file(tmp_path_factory):
    from components.scene.generator import generate
    from schemas.scene import SceneSpec

    folder = tmp_path_factory.mktemp("truth")
    path = folder / "ground_truth.json"
    path.write_text(generate(SceneSpec(), 5).ground_truth.to_json())
    return path


def _report(tmp_path, truth_file, edit=None):
    data = json.loads(truth_file.read_text())
    data["source"], data["observable"] = "measured", None
    if edit:
        edit(data)
    path = tmp_path / "report.json"
    path.write_text(json.dumps(data))
    return path


def test_a_report_equal_to_the_truth_meets_every_target(tmp_path, truth_file):
    proc = qam("evaluate", str(_report(tmp_path, truth_file)), str(truth_file), timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((tmp_path / "evaluation.json").read_text())
    assert result["passed"] and len(result["rows"]) > 20
    sections = {r["section"] for r in result["rows"]}
    assert sections == {"geometry", "anomalies", "screws"}
    assert "accuracy against the truth" in proc.stdout


def test_a_wrong_screw_state_fails_the_evaluation(tmp_path, truth_file):
    def flip(data):
        loose = next(s for s in data["screws"] if s["state"] == "loose")
        loose["state"] = "ok"
    proc = qam("evaluate", str(_report(tmp_path, truth_file, flip)), str(truth_file), timeout=120)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    failed = json.loads((tmp_path / "evaluation.json").read_text())["failed"]
    assert failed == ["screws: states right (laser-checked)", "screws: loose flagged"]
    assert "Traceback" not in proc.stderr


def test_a_shifted_anomaly_fails_the_evaluation(tmp_path, truth_file):
    def shift(data):
        a = data["anomalies"][0]
        a["centroid_m"] = [a["centroid_m"][0], a["centroid_m"][1], a["centroid_m"][2] + 0.03]
    proc = qam("evaluate", str(_report(tmp_path, truth_file, shift)), str(truth_file), timeout=120)
    assert proc.returncode == 1
    failed = json.loads((tmp_path / "evaluation.json").read_text())["failed"]
    first = json.loads(truth_file.read_text())["anomalies"][0]["id"]
    assert failed == [f"anomalies: {first}: position"], failed


def test_a_malformed_report_is_refused_with_its_name_and_the_field(tmp_path, truth_file):
    bad = _report(tmp_path, truth_file, lambda d: d.pop("surfaces"))
    proc = qam("evaluate", str(bad), str(truth_file), timeout=120)
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "surfaces" in proc.stderr and "Traceback" not in proc.stderr
    proc = qam("evaluate", str(tmp_path / "none.json"), str(truth_file), timeout=120)
    assert proc.returncode == 2 and "no such report" in proc.stderr
