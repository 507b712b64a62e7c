"""The truth rule: only the simulator, the scene generator and the evaluator touch the simulated
truth; every other node gets the mission without its scene, and no truth topic can feed a node."""
import ast
import json

import pytest

from conftest import REPO, qam, run_mission, write_mission
from runtime.truth import TRUTH_PACKAGES, SealedMission, TruthSealed, is_truth_holder, mission_for

COMPONENTS = REPO / "components"
TRUTH_DIRS = {p.split(".")[1] for p in TRUTH_PACKAGES}


def _sources_outside_the_truth():
    for path in sorted(COMPONENTS.rglob("*.py")):
        package = path.relative_to(COMPONENTS).parts[0]
        if package not in TRUTH_DIRS:
            yield path


def test_no_component_outside_the_truth_holders_reaches_for_the_truth():
    """An import of the scene package (or the simulator's), a read of a run's scene/ folder or of
    ground_truth.json, or of ``mission.scene``: any of them outside sim/, scene/, evaluate/ fails."""
    offences = []
    for path in _sources_outside_the_truth():
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                if any(name == p or name.startswith(p + ".") for p in TRUTH_PACKAGES):
                    offences.append(f"{path.relative_to(REPO)}:{node.lineno}: imports {name}")
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                text = node.value
                if "ground_truth" in text or text in ("scene", "scene/") or text.startswith("scene/"):
                    offences.append(f"{path.relative_to(REPO)}:{node.lineno}: names {text!r}")
            if isinstance(node, ast.Attribute) and node.attr == "scene" and "mission" in ast.unparse(node.value):
                offences.append(f"{path.relative_to(REPO)}:{node.lineno}: reads {ast.unparse(node)}")
    assert offences == [], "\n".join(offences)


def test_the_lint_catches_what_it_should(tmp_path):
    """The rule above is not vacuous: the deliberate offender is found."""
    text = (REPO / "tests" / "offenders.py").read_text()
    assert "self.mission.scene" in text
    tree = ast.parse(text)
    hits = [n for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr == "scene"
            and "mission" in ast.unparse(n.value)]
    assert hits


def test_truth_holders_are_the_simulator_the_scene_and_the_evaluator():
    assert is_truth_holder("components.sim.node:Sim") and is_truth_holder("components.scene.generator:X")
    assert is_truth_holder("components.evaluate.node:Evaluator")
    for c in ("components.arm.controller:ArmController", "components.sweep.node:Sweep",
              "components.simulator_fake:X", "tests.offenders:SceneReader"):
        assert not is_truth_holder(c), c


def test_a_sealed_mission_has_everything_but_the_scene():
    from runtime.mission import load_mission

    mission = load_mission(REPO / "missions" / "sweep.yaml")
    sealed = mission_for(mission, "components.sweep.node:Sweep", "sweep")
    assert isinstance(sealed, SealedMission)
    assert sealed.seed == mission.seed and sealed.site == mission.site and sealed.robot == mission.robot
    with pytest.raises(TruthSealed, match="may not read the mission's scene"):
        _ = sealed.scene
    assert "scene" not in json.dumps(sealed.model_dump(mode="json")["nodes"])  # no backdoor through a dump
    assert sealed.model_dump()["scene"] is None
    with pytest.raises(AttributeError):
        sealed.seed = 3
    assert mission_for(mission, "components.sim.node:Sim", "sim") is mission


def test_a_node_reading_the_scene_fails_with_a_clear_error(tmp_path):
    proc, out = run_mission(tmp_path, """
name: leak
duration_s: 1
scene: {}
nodes:
  - name: reader
    component: tests.offenders:SceneReader
""")
    text = " ".join((proc.stdout + proc.stderr).split())
    assert proc.returncode == 1, text
    assert "node 'reader' may not read the mission's scene" in text
    assert "Traceback" not in text


def test_the_validator_refuses_to_wire_a_truth_topic(tmp_path):
    path = write_mission(tmp_path / "m.yaml", """
name: cheat
clock: {provider: sim}
scene: {}
nodes:
  - name: sim
    component: components.sim.node:Sim
  - name: watcher
    component: components.demo.probes:LaserWatcher
    inputs: {hit: sim/_truth/laser_hit}
""")
    proc = qam("validate", str(path))
    text = " ".join(proc.stderr.split())
    assert proc.returncode == 2, text
    assert "sim/_truth/laser_hit is a truth topic" in text and "no node may take it as an input" in text
    assert "m.yaml:10: nodes[1].inputs.hit" in text


def test_the_site_is_checked(tmp_path):
    cases = {
        "outside the room": ("bounds: {min_m: [-5, -1.5, 0], max_m: [6.8, 3.3, 2.9]}", "reaches outside the simulated room"),
        "wall outside bounds": ("bounds: {min_m: [-1, -1.5, 0], max_m: [3.0, 3.3, 2.9]}\n  nominal_surfaces: "
                                "[{id: wall_a, start_m: [2.1, 1.6], end_m: [3.6, 1.6], height_m: 1.98}]",
                                "nominal_surfaces[0] (wall_a): corner"),
        "inverted box": ("bounds: {min_m: [1, 1, 1], max_m: [0, 2, 2]}", "must be below max_m"),
    }
    for name, (site, expected) in cases.items():
        path = write_mission(tmp_path / "m.yaml", f"""
name: site_check
scene: {{}}
site:
  {site}
nodes:
  - name: counter
    component: components.demo.nodes:Counter
""")
        proc = qam("validate", str(path))
        text = " ".join(proc.stderr.split())
        assert proc.returncode == 2 and expected in text and "Traceback" not in text, (name, text)


def test_the_sweep_needs_the_drawing_not_the_truth(tmp_path):
    """Without nominal surfaces in the site, the sweep has nothing to plan from (and says so)."""
    proc, out = run_mission(tmp_path, """
name: nodrawing
duration_s: 5
clock: {provider: sim}
scene: {mockup: {resolution_mm: 20}}
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {observable_poses: 0, export_scene: false}
    inputs: {capture: sweep/capture}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {goal: sweep/goal, joint_states: sim/joint_states}
  - name: sweep
    component: components.sweep.node:Sweep
    inputs: {result: arm/result, captures: sim/captures}
""", timeout=180)
    text = " ".join(proc.stderr.split())
    assert proc.returncode == 1 and "plans from the site's nominal_surfaces" in text, text
