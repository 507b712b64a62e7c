"""Broken mission files: a clear message naming file, line and key; exit code != 0; no traceback."""
from pathlib import Path

import pytest

from conftest import qam

BROKEN = Path(__file__).parent / "missions" / "broken"

EXPECTED = {
    "bad_yaml.yaml": ["not valid YAML", ":5:"],
    "wrong_type.yaml": ["seed", "valid integer", "nodes[0].config.rate_hz", "'fast'"],
    "unknown_key.yaml": ["durration_s: unknown key", "nodes[0].confg: unknown key"],
    "missing_field.yaml": ["nodes[0].name: required key is missing"],
    "no_nodes.yaml": ["nodes: required key is missing"],
    "bad_wiring.yaml": ["node 'counter' has no output 'nothing'", "input 'b' (qam.Scalar) is not wired"],
    "bad_component.yaml": ["has no class 'DoesNotExist'", "cannot import module 'no_such_package.mod'"],
    "not_a_mapping.yaml": ["expected a mapping"],
    "public_listen.yaml": ["not on loopback", "allow_remote"],
    "duplicate_names.yaml": ["duplicate node name 'counter'"],
    "bad_scene.yaml": ["scene.screws", "loose (5) + recessed (0) exceed count (3)", "scene.flatness.bulges",
                       "scene.mockup.height_mm"],
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
@pytest.mark.parametrize("command", ["validate", "run"])
def test_broken_mission_is_reported_clearly(name, command, tmp_path):
    path = BROKEN / name
    args = [command, str(path)] + (["--out", str(tmp_path / "run")] if command == "run" else [])
    proc = qam(*args, timeout=60)
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0, text
    assert "Traceback" not in text
    assert str(path) in " ".join(text.split()), text
    for fragment in EXPECTED[name]:
        assert fragment in " ".join(text.split()), f"{fragment!r} missing from:\n{text}"


def test_missing_mission_file(tmp_path):
    proc = qam("run", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "r"))
    assert proc.returncode == 2 and "no such file" in proc.stderr and "Traceback" not in proc.stderr


def test_line_numbers_point_at_the_offending_key():
    proc = qam("validate", str(BROKEN / "unknown_key.yaml"))
    text = " ".join(proc.stderr.split())
    assert "unknown_key.yaml:2: durration_s" in text
    assert "unknown_key.yaml:6: nodes[0].confg" in text


def test_valid_missions_validate():
    missions = sorted((Path(__file__).parent.parent / "missions").glob("*.yaml"))
    proc = qam("validate", *map(str, missions))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("valid mission") + proc.stdout.count("valid mission") == len(missions)


def test_validate_checks_every_file_and_fails_if_any_is_bad(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nnodes: [{name: x}]\n")
    good = Path(__file__).parent.parent / "missions" / "sweep.yaml"
    proc = qam("validate", str(bad), str(good))
    assert proc.returncode == 2
    assert "bad.yaml" in proc.stderr and "sweep.yaml: valid mission" in proc.stderr + proc.stdout
    assert "Traceback" not in proc.stderr


def test_schema_mission_prints_json_schema():
    import json

    proc = qam("schema", "mission")
    assert proc.returncode == 0
    schema = json.loads(proc.stdout)
    assert "nodes" in schema["required"] and "NodeSpec" in schema["$defs"]
