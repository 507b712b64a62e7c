"""Pictures of the sim world with pybullet's renderer: the textured scene and the robot, seen from
any camera. Used for the README's picture and as the renderer peer in ``bench/sim.py``."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from components.robot import JOINTS, URDF
from components.scene.generator import Scene
from components.sim.pybullet_import import pb


class Snapshot:
    def __init__(self, scene: Scene, texture_dir: Path, with_robot: bool = True):
        self.client = pb.connect(pb.DIRECT)
        texture_dir.mkdir(parents=True, exist_ok=True)
        for obj in scene.meshes.objects:
            if obj.name == "room_walls":
                continue
            mat = scene.meshes.materials[obj.material]
            kw = {"uvs": obj.uvs.tolist()} if obj.uvs is not None else {}
            vis = pb.createVisualShape(pb.GEOM_MESH, vertices=obj.vertices.tolist(), indices=obj.triangles.reshape(-1).tolist(),
                                       rgbaColor=[*mat.color, 1], physicsClientId=self.client, **kw)
            body = pb.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=self.client)
            if mat.texture is not None:
                png = texture_dir / f"{mat.name}.png"
                cv2.imwrite(str(png), cv2.cvtColor(mat.texture, cv2.COLOR_RGB2BGR))
                tex = pb.loadTexture(str(png), physicsClientId=self.client)
                pb.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=self.client)
        self.robot = pb.loadURDF(str(URDF), useFixedBase=True, physicsClientId=self.client) if with_robot else None
        if self.robot is not None:
            names = {pb.getJointInfo(self.robot, j, physicsClientId=self.client)[1].decode(): j
                     for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client))}
            self.joint_ids = [names[n] for n in JOINTS]

    def pose_robot(self, q) -> None:
        for j, v in zip(self.joint_ids, q):
            pb.resetJointState(self.robot, j, float(v), physicsClientId=self.client)

    def render(self, eye, target, width: int = 1280, height: int = 720, fov_deg: float = 50.0) -> np.ndarray:
        view = pb.computeViewMatrix(list(eye), list(target), [0, 0, 1])
        proj = pb.computeProjectionMatrixFOV(fov_deg, width / height, 0.05, 30.0)
        _, _, rgba, _, _ = pb.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER,
                                             lightDirection=[-0.4, -0.8, 1.0], shadow=1, physicsClientId=self.client)
        return np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3]

    def render_camera(self, K: np.ndarray, width: int, height: int, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """Through a pinhole camera (optical frame: z forward, y down), like the sensors."""
        forward, down = rotation[:, 2], rotation[:, 1]
        view = pb.computeViewMatrix(origin.tolist(), (origin + forward).tolist(), (-down).tolist())
        fovy = 2 * np.degrees(np.arctan(height / 2 / K[1, 1]))
        proj = pb.computeProjectionMatrixFOV(fovy, width / height, 0.1, 10.0)
        _, _, rgba, _, _ = pb.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER,
                                             physicsClientId=self.client)
        return np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3]

    def close(self) -> None:
        pb.disconnect(physicsClientId=self.client)
