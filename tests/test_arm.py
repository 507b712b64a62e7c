"""Robot model, IK, trajectories and collision checking, in process (no bus needed)."""
import time

import numpy as np
import pinocchio as pin
from components.sim.pybullet_import import pb
import pytest

from components.arm.collision import CollisionChecker
from components.arm.kinematics import Kinematics
from components.arm.trajectory import Limits, Planner, TrajectoryError
from components.robot import JOINTS, URDF
from components.scene.generator import generate
from schemas.scene import SceneSpec


@pytest.fixture(scope="module")
def kin():
    return Kinematics()


@pytest.fixture(scope="module")
def scene():
    return generate(SceneSpec(mockup={"resolution_mm": 20}), 3)


def test_pybullet_and_pinocchio_load_the_same_robot(kin):
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=client)
        ids = {pb.getJointInfo(robot, j, physicsClientId=client)[1].decode(): j
               for j in range(pb.getNumJoints(robot, physicsClientId=client))}
        links = {pb.getJointInfo(robot, j, physicsClientId=client)[12].decode(): j
                 for j in range(pb.getNumJoints(robot, physicsClientId=client))}
        rng = np.random.default_rng(4)
        for _ in range(5):
            q = kin.random_configuration(rng)
            for name, v in zip(JOINTS, q):
                pb.resetJointState(robot, ids[name], float(v), physicsClientId=client)
            for frame in ("tool0", "d415_optical", "kinect_optical", "lrf_2"):
                pos, orn = pb.getLinkState(robot, links[frame], computeForwardKinematics=True, physicsClientId=client)[4:6]
                ref = kin.fk(q, frame)
                assert np.allclose(pos, ref.translation, atol=1e-6)
                assert np.allclose(np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3), ref.rotation, atol=1e-6)
    finally:
        pb.disconnect(client)


def test_ik_reaches_random_reachable_poses(kin):
    rng = np.random.default_rng(1)
    for _ in range(60):
        target = kin.fk(kin.random_configuration(rng, margin=0.1), "d415_optical")
        res = kin.ik(target, "d415_optical", rng=rng)
        assert res.ok, res
        assert kin.within_limits(res.q)
        err = kin.fk(res.q, "d415_optical").actInv(target)
        assert np.linalg.norm(err.translation) < 1e-4  # 0.1 mm
        assert np.degrees(np.linalg.norm(pin.log3(err.rotation))) < 0.01


def test_ik_reports_unreachable_poses_without_hanging(kin):
    rng = np.random.default_rng(2)
    for target in (pin.SE3(np.eye(3), np.array([3.0, 4.5, 1.0])),  # 4.5 m beside the track
                   pin.SE3(np.eye(3), np.array([8.5, 0.0, 1.0]))):  # beyond the track's end
        t0 = time.monotonic()
        res = kin.ik(target, rng=rng)
        assert not res.ok and res.reason == "unreachable"
        assert res.position_error_m > 0.5
        assert time.monotonic() - t0 < 10


def test_trajectories_respect_velocity_acceleration_and_jerk_limits(kin):
    limits = Limits.for_robot(kin.velocity_limit, kin.lower, kin.upper, speed_scale=0.7)
    planner = Planner(limits)
    rng = np.random.default_rng(3)
    for _ in range(10):
        qs = np.array([kin.random_configuration(rng, 0.1) for _ in range(3)])
        traj = planner.through(qs, dt=0.002)
        assert np.allclose(traj.positions[0], qs[0]) and np.allclose(traj.positions[-1], qs[-1], atol=1e-9)
        assert np.all(np.abs(traj.velocities) <= limits.velocity * (1 + 1e-6))
        assert np.all(np.abs(traj.accelerations) <= limits.acceleration * (1 + 1e-6))
        jerk = np.diff(traj.accelerations, axis=0) / np.diff(traj.times)[:, None]
        assert np.all(np.abs(jerk) <= limits.jerk * 1.01)
        # the samples are consistent: velocity integrates to position
        assert np.allclose(np.cumsum(traj.velocities[:-1] * np.diff(traj.times)[:, None], axis=0)[-1],
                           traj.positions[-1] - traj.positions[0], atol=2e-3)
        assert np.all(traj.positions >= kin.lower - 1e-9) and np.all(traj.positions <= kin.upper + 1e-9)
    with pytest.raises(TrajectoryError, match="outside joint limits"):
        planner.segment(kin.q_rest, kin.upper + 0.1)


def test_collisions_with_the_scene_and_with_itself(kin, scene):
    checker = CollisionChecker(kin, [o for o in scene.meshes.objects if o.kind != "screw"])
    q = kin.q_rest.copy()
    q[0] = 1.0
    assert checker.contacts(q) == []
    into_wall = q.copy()
    into_wall[0], into_wall[1], into_wall[2] = 3.0, np.pi / 2, 1.0
    assert any(c.b == "scene:wall_a" for c in checker.contacts(into_wall))
    folded = q.copy()
    folded[5] = 2.09  # wrist bent back: the sensor kit meets the forearm
    assert any({c.a, c.b} == {"link_4_0", "kit_plate_0"} for c in checker.contacts(folded))


def test_a_move_between_two_close_views_of_a_wall_goes_out_across_and_back_in_when_it_must(kin):
    """Two views of the inside corner's short wall at the close scan's 0.38 m: where the straight
    joint move and every other simple route swing the kit into a wall, the last route (retreat,
    transfer, approach along the goal's optical axis) is free; its approach waypoint has the
    sensor backed out along the goal's axis. Routes are yielded: the first costs no IK."""
    from components.arm.collision import BoxObstacle
    from components.arm.controller import ArmController

    walls = [BoxObstacle("wall_a", pin.SE3(np.eye(3), np.array([2.875, 1.68, 1.0])), (1.65, 0.2, 2.0)),
             BoxObstacle("wall_b", pin.SE3(np.eye(3), np.array([3.68, 1.275, 1.0])), (0.2, 0.95, 2.0)),
             BoxObstacle("floor", pin.SE3(np.eye(3), np.array([2.9, 0, -0.05])), (40, 40, 0.1))]
    checker = CollisionChecker(kin, boxes=walls)
    ctl = ArmController.__new__(ArmController)
    ctl.kin, ctl.collisions, ctl.config, ctl.rng = kin, checker, ArmController.Config(), np.random.default_rng(0)
    rng = np.random.default_rng(1)
    axis_x = np.column_stack([[0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0]])  # optical z along +x, image y down

    def view(y, z):
        for _ in range(8):
            r = kin.ik(pin.SE3(axis_x, np.array([3.27, y, z])), "d415_optical", kin.random_configuration(rng),
                       rng=rng, restarts=2)
            if r.ok and not checker.in_collision(r.q):
                return r.q

    def free(waypoints):
        path = [a + t * (b - a) for a, b in zip(waypoints[:-1], waypoints[1:]) for t in np.linspace(0, 1, 40)]
        return checker.path_contacts(np.array(path)) is None

    rescued = None
    for _ in range(60):
        y0, z0 = rng.uniform(0.9, 1.6), rng.uniform(0.15, 0.8)
        y1, z1 = np.clip(y0 + rng.uniform(-0.3, 0.3), 0.9, 1.6), np.clip(z0 + rng.uniform(-0.3, 0.3), 0.12, 0.9)
        qa, qb = view(y0, z0), view(y1, z1)
        if qa is None or qb is None:
            continue
        routes = ctl._routes(qa, qb, "d415_optical")
        assert np.allclose(next(routes), [qa, qb])  # straight first, computed without IK
        rest = list(routes)
        if not free([qa, qb]) and not any(free(r) for r in rest[:-1]) and free(rest[-1]):
            rescued = (qb, rest[-1])
            break
    assert rescued is not None, "no move in 60 needed the retreat-transfer-approach route"
    qb, route = rescued
    approach, goal = kin.fk(route[-2], "d415_optical"), kin.fk(qb, "d415_optical")
    back = goal.translation - approach.translation
    assert np.dot(back, goal.rotation[:, 2]) == pytest.approx(ArmController.Config().backoff_m, abs=0.01)
