"""The sim and the arm controller under the runtime: goals become motions or reasoned failures,
everything is recorded, and the arm controller replays identically."""
import json

import numpy as np
import pytest

from conftest import messages, qam, run_mission
from components.arm.kinematics import Kinematics
from components.arm.kinematics import quat_xyzw as _xyzw
from components.sweep.node import look_at_face
from components.scene.generator import generate
from runtime.recording import Recording
from schemas.scene import SceneSpec

SCENE = {"seed": 4, "mockup": {"resolution_mm": 20, "texture_mm_per_px": 2.0}}


def _goals():
    scene = generate(SceneSpec.model_validate(SCENE))
    a = scene.face("wall_a")
    pos, rot = look_at_face(a, 1.1, 1.2, 0.5)
    inside_wall, rot_w = look_at_face(a, 0.9, 1.0, -0.05)  # the camera 5 cm inside the board
    return [
        {"goal_id": "view", "frame": "d415_optical", "position_m": pos.tolist(), "orientation_xyzw": _xyzw(rot)},
        {"goal_id": "far_away", "frame": "tool0", "position_m": [3.0, 4.6, 1.0], "orientation_xyzw": [0, 0, 0, 1]},
        {"goal_id": "into_wall", "frame": "d415_optical", "position_m": inside_wall.tolist(),
         "orientation_xyzw": _xyzw(rot_w)},
        {"goal_id": "too_slow", "joints": [1.5, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0], "timeout_s": 0.4},
        {"goal_id": "home", "joints": [0.5, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0]},
    ]


MISSION = """
name: armtest
seed: 3
stop_when: [goals]
duration_s: 120
heartbeat_timeout_s: 20
clock: {{provider: sim, real_time_factor: 3.0}}
scene: {scene}
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {{d415_scale: 0.25}}
    inputs: {{trajectory: arm/trajectory}}
  - name: arm
    component: components.arm.controller:ArmController
    inputs: {{goal: goals/goal, joint_states: sim/joint_states}}
  - name: goals
    component: components.demo.goals:GoalSequence
    config: {{goals: {goals}}}
    inputs: {{result: arm/result}}
"""


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm")
    text = MISSION.format(scene=json.dumps(SCENE), goals=json.dumps(_goals()))
    proc, out = run_mission(tmp, text, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_goals_are_reached_or_fail_with_their_reason(arm_run):
    results = {r["goal_id"]: r for r in messages(arm_run, "arm/result")}
    assert [r for r in results] == ["view", "far_away", "into_wall", "too_slow", "home"]
    assert results["view"]["status"] == "reached"
    assert results["view"]["position_error_m"] < 1e-3
    assert results["far_away"]["status"] == "unreachable"
    assert results["into_wall"]["status"] in ("in_collision", "unreachable")
    assert results["into_wall"]["status"] == "in_collision", results["into_wall"]["detail"]
    assert results["too_slow"]["status"] == "timeout" and "held" in results["too_slow"]["detail"]
    assert results["home"]["status"] == "reached"


def test_the_sim_executed_the_trajectory_in_sim_time(arm_run):
    states = messages(arm_run, "sim/joint_states")
    stamps = np.array([s["header"]["stamp_ns"] for s in states])
    assert np.all(np.diff(stamps) == 10_000_000)  # 100 Hz of sim time, no gaps
    trajs = messages(arm_run, "arm/trajectory")
    assert [t["goal_id"] for t in trajs] == ["view", "too_slow", "too_slow:hold", "home"]
    # when the 'view' result was sent, the D415 really was where the goal asked
    kin = Kinematics()
    result = next(r for r in messages(arm_run, "arm/result") if r["goal_id"] == "view")
    goal = _goals()[0]
    q_at = next(np.array(s["position"]) for s in states if s["header"]["stamp_ns"] >= result["header"]["stamp_ns"])
    reached = kin.fk(q_at, "d415_optical")
    assert np.linalg.norm(reached.translation - np.array(goal["position_m"])) < 1e-3
    with Recording(arm_run) as rec:
        assert "sim/tf" in rec.topics and "sim/laser_hit" in rec.topics
    assert (arm_run / "scene" / "ground_truth.json").exists() and (arm_run / "scene" / "scene.obj").exists()


def test_arm_controller_replays_identically(arm_run):
    proc = qam("replay", str(arm_run), "--verify", "arm", timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "messages identical" in proc.stdout
    n = proc.stdout.split("messages identical")[0].split()[-1]
    done, total = n.split("/")
    assert done == total and int(total) >= 4


def test_view_shows_the_robot_the_scene_and_the_frames(arm_run, tmp_path):
    import subprocess

    from conftest import REPO

    rrd = tmp_path / "arm.rrd"
    proc = qam("view", str(arm_run), "--save", str(rrd), timeout=300)
    assert proc.returncode == 0, proc.stderr
    rerun = str(REPO / ".venv" / "bin" / "rerun")
    assert subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, timeout=120).returncode == 0
    printed = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120)
    text = printed.stdout + printed.stderr
    for path in ("/world/scene/wall_a", "/world/carriage/base_link/link_1", "bones"):
        assert path in text, path
