"""The physical world in pybullet (DIRECT): the robot from its URDF, the scene as static bodies.

The arm is position-controlled (pybullet's joint motors, gains and forces from the URDF's limits)
and follows the samples of the trajectory it was given, so what the sim reports is what the motors
achieved, not a copy of the plan. Contacts between the robot and the scene are reported.
"""
from __future__ import annotations

import numpy as np
from components.sim.pybullet_import import pb

from components.robot import JOINTS, URDF
from components.scene.mesh import SceneMesh

PHYSICS_HZ = 500


class SimWorld:
    def __init__(self, scene: SceneMesh | None, q0: np.ndarray):
        self.client = pb.connect(pb.DIRECT)
        pb.resetSimulation(physicsClientId=self.client)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=self.client)
        self.robot = pb.loadURDF(str(URDF), useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS,
                                 physicsClientId=self.client)
        names = {pb.getJointInfo(self.robot, j, physicsClientId=self.client)[1].decode(): j
                 for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client))}
        self.joint_ids = [names[n] for n in JOINTS]
        info = [pb.getJointInfo(self.robot, j, physicsClientId=self.client) for j in self.joint_ids]
        self.max_force = np.array([i[10] for i in info])
        self.max_velocity = np.array([i[11] for i in info])
        self.link_names = {j: pb.getJointInfo(self.robot, j, physicsClientId=self.client)[12].decode()
                           for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client))}
        self.scene_bodies: dict[int, str] = {}
        if scene is not None:
            for obj in scene.objects:
                if obj.kind == "screw":
                    continue  # millimetre heads do not matter to the arm's collisions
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

    def scene_contacts(self) -> list[tuple[str, str]]:
        out = []
        for body, name in self.scene_bodies.items():
            for c in pb.getContactPoints(self.robot, body, physicsClientId=self.client):
                if c[8] < -1e-4:  # penetrating, not just touching
                    out.append((self.link_names.get(c[3], "base"), name))
        return sorted(set(out))

    def close(self) -> None:
        try:
            pb.disconnect(physicsClientId=self.client)
        except pb.error:
            pass
