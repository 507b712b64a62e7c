"""An imperfect robot: the real one differs from its model by the configured errors (statistically,
over many seeded draws), exactly not at all when they are zero, and what the nodes are told is
the belief (encoders + model), while the truth topics have the real poses."""
import json

import numpy as np
import pytest

from conftest import REPO, messages, run_mission
from components.arm.kinematics import Kinematics
from components.sim.robot_errors import ARM_JOINTS, SENSOR_MOUNTS, Encoders, draw_errors, real_urdf
from schemas.robot import HandEyeError, RobotSpec

SEEDS = range(120)


@pytest.fixture(scope="module")
def model():
    return Kinematics()


def _mount(kin, q, sensor_frame):
    """The sensor's pose on the flange (tool0 -> sensor): the hand-eye transform."""
    return kin.fk(q, "tool0").actInv(kin.fk(q, sensor_frame))


def test_hand_eye_errors_have_the_configured_size(model):
    import pinocchio as pin

    spec = RobotSpec(hand_eye_error=HandEyeError(translation_mm=0.8, rotation_deg=0.1), link_offset_mm=0.0,
                     joint_offset_deg=0.0, track_error_mm=0.0)
    q = model.q_rest
    nominal = _mount(model, q, "d415_optical")
    dt, dr = [], []
    for seed in SEEDS:
        real = Kinematics(xml=real_urdf(draw_errors(spec, seed)))
        err = nominal.actInv(_mount(real, q, "d415_optical"))
        dt.append(err.translation)
        dr.append(pin.log3(err.rotation))
    dt, dr = np.array(dt) * 1000, np.degrees(np.array(dr))
    # per axis, 1 sigma, as configured (the mount's frame is the d415_link's, the error's frame)
    assert np.all(np.abs(dt.std(axis=0) - 0.8) < 0.2), dt.std(axis=0)
    assert np.all(np.abs(dr.std(axis=0) - 0.1) < 0.025), dr.std(axis=0)
    assert np.all(np.abs(dt.mean(axis=0)) < 0.25) and np.all(np.abs(dr.mean(axis=0)) < 0.03)


def test_track_offset_has_the_configured_size(model):
    spec = RobotSpec(track_error_mm=0.5, link_offset_mm=0.0, joint_offset_deg=0.0,
                     hand_eye_error=HandEyeError(translation_mm=0, rotation_deg=0))
    q = model.q_rest
    offsets = []
    for seed in SEEDS:
        real = Kinematics(xml=real_urdf(draw_errors(spec, seed)))
        offsets.append((real.fk(q, "carriage").translation - model.fk(q, "carriage").translation) * 1000)
    offsets = np.array(offsets)
    assert np.all(np.abs(offsets.std(axis=0) - 0.5) < 0.12), offsets.std(axis=0)


def test_the_default_robot_is_a_calibrated_arm_about_a_millimetre_off(model):
    """Absolute accuracy of the flange of the order of 1 mm (calibrated industrial arms: 0.2-1 mm,
    see README), and the camera a little further off (hand-eye)."""
    rng = np.random.default_rng(0)
    flange, camera = [], []
    for seed in range(40):
        real = Kinematics(xml=real_urdf(draw_errors(RobotSpec(), seed)))
        for _ in range(10):
            q = model.random_configuration(rng, 0.1)
            flange.append(np.linalg.norm(real.fk(q, "tool0").translation - model.fk(q, "tool0").translation))
            camera.append(np.linalg.norm(real.fk(q, "d415_optical").translation - model.fk(q, "d415_optical").translation))
    flange, camera = np.array(flange) * 1000, np.array(camera) * 1000
    assert 0.5 < flange.mean() < 2.0 and np.percentile(flange, 99) < 5.0
    assert camera.mean() > flange.mean()


def test_zero_errors_give_the_model_exactly(model):
    rng = np.random.default_rng(1)
    errors = draw_errors(RobotSpec.perfect(), 5)
    assert errors.is_zero()
    real = Kinematics(xml=real_urdf(errors))
    for _ in range(20):
        q = model.random_configuration(rng)
        for frame in ("tool0", "d415_optical", "kinect_optical", "lrf_1", "laser_cross"):
            assert np.abs(real.fk(q, frame).homogeneous - model.fk(q, frame).homogeneous).max() < 1e-9
    enc = Encoders(RobotSpec.perfect(), 5)
    q = model.q_rest
    assert np.array_equal(enc.read(q), q)


def test_encoder_noise_has_the_configured_size():
    spec = RobotSpec(encoder_noise_rad=2e-5, track_encoder_noise_mm=0.02)
    enc = Encoders(spec, 3)
    q = np.zeros(7)
    readings = np.array([enc.read(q) for _ in range(4000)])
    assert abs(readings[:, 0].std() - 2e-5) < 0.1 * 2e-5  # the track, in metres (0.02 mm)
    assert np.all(np.abs(readings[:, 1:].std(axis=0) - 2e-5) < 0.1 * 2e-5)
    assert np.all(np.abs(readings.mean(axis=0)) < 3e-6)


def test_errors_are_drawn_from_the_seed_only():
    a, b, c = (draw_errors(RobotSpec(), s) for s in (4, 4, 5))
    assert all(np.array_equal(a.origins[k][0], b.origins[k][0]) for k in a.origins)
    assert not np.array_equal(a.origins["joint_2"][0], c.origins["joint_2"][0])
    assert set(a.origins) >= set(ARM_JOINTS) | set(SENSOR_MOUNTS)


def _poses(run_dir, topic):
    return {(m["capture_id"], s["sensor"]): np.array(s["position_m"])
            for m in messages(run_dir, topic) for s in (m["sensors"] if "sensors" in m else [m])}


@pytest.mark.parametrize("robot", ["default", "perfect"])
def test_nodes_are_told_the_belief_and_the_truth_topic_has_the_real_pose(tmp_path, robot):
    """In a run, every capture's manifest carries the believed sensor pose; the truth topic the
    real one. A calibrated robot's belief is a millimetre or two off; a perfect one's is exact."""
    mission = (REPO / "missions" / "sweep_small.yaml").read_text()  # lockstep: free-running, a loaded
    mission = mission.replace("config: {rows: 1, columns_per_metre: 1.0, speed_scale: 1.0}",
                              "config: {rows: 1, columns_per_metre: 0.5, speed_scale: 1.0}")
    if robot == "perfect":
        mission = mission.replace("nodes:\n", "robot: " + json.dumps(RobotSpec.perfect().model_dump()) + "\nnodes:\n", 1)
    proc, out = run_mission(tmp_path, mission, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    believed, real = _poses(out, "sim/captures"), _poses(out, "sim/_truth/captures")
    assert set(believed) == set(real) and len(believed) >= 4
    errors = np.array([np.linalg.norm(believed[k] - real[k]) for k in believed]) * 1000
    if robot == "perfect":
        assert errors.max() < 1e-3
    else:
        assert 0.2 < errors.mean() < 5.0 and errors.min() > 0.05, errors
