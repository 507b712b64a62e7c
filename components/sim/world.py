"""The physical world in pybullet (DIRECT): the real robot, the scene as static bodies.

The robot is the *real* one (its model with this run's calibration errors, ``robot_errors``). It
is position-controlled (pybullet's joint motors, gains and forces from the URDF's limits) and
follows the samples of the trajectory it was given, so what the sim reports is what the motors
achieved, not a copy of the plan.
"""
from __future__ import annotations

import os
import tempfile

import numpy as np

from components.sim.pybullet_import import pb

from components.robot import JOINTS, URDF
from components.scene.mesh import SceneMesh

PHYSICS_HZ = 500


def _load_robot(client: int, urdf_text: str | None) -> int:
    flags = pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
    if urdf_text is None:
        return pb.loadURDF(str(URDF), useFixedBase=True, flags=flags, physicsClientId=client)
    fd, path = tempfile.mkstemp(suffix=".urdf", prefix="qam-real-robot-")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(urdf_text)
        return pb.loadURDF(path, useFixedBase=True, flags=flags, physicsClientId=client)
    finally:
        os.unlink(path)


class SimWorld:
    def __init__(self, scene: SceneMesh | None, q0: np.ndarray, urdf_text: str | None = None):
        self.client = pb.connect(pb.DIRECT)
        pb.resetSimulation(physicsClientId=self.client)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=self.client)
        self.robot = _load_robot(self.client, urdf_text)
        names = {pb.getJointInfo(self.robot, j, physicsClientId=self.client)[1].decode(): j
                 for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client))}
        self.joint_ids = [names[n] for n in JOINTS]
        info = [pb.getJointInfo(self.robot, j, physicsClientId=self.client) for j in self.joint_ids]
        self.max_force = np.array([i[10] for i in info])
        self.max_velocity = np.array([i[11] for i in info])
        self.scene_bodies: dict[int, str] = {}
        if scene is not None:
            for obj in scene.objects:
                if obj.kind in ("screw", "target"):
                    continue  # millimetre heads and paper targets do not matter to the arm's collisions
                self._add_static(obj.name, obj.vertices, obj.triangles)
        self.reset(q0)

    def _add_static(self, name: str, vertices: np.ndarray, triangles: np.ndarray) -> None:
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices.tolist(), indices=triangles.reshape(-1).tolist(),
                                        flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=self.client)
        body = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, physicsClientId=self.client)
        self.scene_bodies[body] = name

    def reset(self, q: np.ndarray) -> None:
        for j, v in zip(self.joint_ids, q):
            pb.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=self.client)
        self.command(np.asarray(q, float), np.zeros(len(q)))

    def command(self, q: np.ndarray, dq: np.ndarray) -> None:
        pb.setJointMotorControlArray(self.robot, self.joint_ids, pb.POSITION_CONTROL, targetPositions=q.tolist(),
                                     targetVelocities=dq.tolist(), forces=self.max_force.tolist(),
                                     positionGains=[0.6] * len(q), velocityGains=[1.0] * len(q),
                                     physicsClientId=self.client)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        states = pb.getJointStates(self.robot, self.joint_ids, physicsClientId=self.client)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]), np.array([s[3] for s in states]))

    def close(self) -> None:
        try:
            pb.disconnect(physicsClientId=self.client)
        except pb.error:
            pass
