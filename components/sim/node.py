"""The simulator node: physics in sim time, the clock, joint states, and sensor frames on request.

It is the mission's clock provider (``clock: {provider: sim}``): every step advances pybullet by
``1/step_hz`` sim seconds and publishes the clock and the joint states; transforms and the laser
cross-line hit follow at ``tf_hz``. A :class:`CaptureRequest` renders the requested sensors at the
current pose (time stands still while it renders: nothing else can happen in between).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from components.arm.kinematics import Kinematics, quat_xyzw
from components.robot import JOINTS, SENSOR_FRAMES
from components.scene.generator import scene_for_mission
from components.sim import sensors
from components.sim.render import Raycaster
from components.sim.world import PHYSICS_HZ, SimWorld
from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.robot import CaptureInfo, CaptureRequest, JointTrajectory, LaserHit, LaserRanges
from schemas.sensors import CameraCalibration, FrameTransform, FrameTransforms, JointState, Quaternion, RawImage, Vector3
from schemas.std import Clock

# the frame tree published on tf (child: parent), so viewers nest the robot the way it is built
TF_PARENTS = {"carriage": "world", "base_link": "carriage", "link_1": "base_link", "link_2": "link_1",
              "link_3": "link_2", "link_4": "link_3", "link_5": "link_4", "link_6": "link_5", "tool0": "link_6",
              "kinect_optical": "tool0", "d415_optical": "tool0", "lrf_0": "tool0", "lrf_1": "tool0",
              "lrf_2": "tool0", "laser_cross": "tool0"}


class Sim(Node):
    class Config(NodeConfig):
        step_hz: float = Field(100.0, gt=0, description="sim steps (and joint states) per sim second")
        tf_hz: float = Field(10.0, gt=0)
        initial_joints: list[float] = Field([0.5, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0], min_length=7, max_length=7)
        d415_scale: float = Field(0.5, gt=0.05, le=1.0, description="render the D415 at this fraction of 1280x720")
        kinect_scale: float = Field(1.0, gt=0.05, le=1.0)
        export_scene: bool = Field(True, description="write scene/ (OBJ+MTL+PNG, ground_truth.json) into the run folder")

    inputs = {"trajectory": JointTrajectory, "capture": CaptureRequest}
    optional_inputs = frozenset({"trajectory", "capture"})
    outputs = {"clock": Clock, "joint_states": JointState, "tf": FrameTransforms, "laser_hit": LaserHit,
               "kinect_depth": RawImage, "kinect_calibration": CameraCalibration,
               "d415_color": RawImage, "d415_depth": RawImage, "d415_calibration": CameraCalibration,
               "lrf": LaserRanges, "captures": CaptureInfo}

    def setup(self) -> None:
        self.scene = scene_for_mission(self.mission)
        if self.config.export_scene and self.run_dir is not None:
            self.scene.export(self.run_dir / "scene")
        self.kin = Kinematics()
        self.world = SimWorld(self.scene.meshes, np.array(self.config.initial_joints))
        self.caster = Raycaster(self.scene.meshes)
        self.cameras = {"kinect": sensors.KINECT.scaled(self.config.kinect_scale),
                        "d415": sensors.D415.scaled(self.config.d415_scale)}
        self.substeps = max(1, int(round(PHYSICS_HZ / self.config.step_hz)))
        self.step_ns = int(round(1e9 / self.config.step_hz))
        self.tf_every = max(1, int(round(self.config.step_hz / self.config.tf_hz)))
        self.steps = 0
        self.trajectory: JointTrajectory | None = None
        self._publish_state(0)

    def teardown(self) -> None:
        self.world.close()

    def step_rate(self) -> float:
        return self.config.step_hz

    # --- stepping ---------------------------------------------------------------------------
    def on_step(self) -> None:
        self.steps += 1
        t = self.steps * self.step_ns
        self._follow_trajectory(t)
        self.world.step(self.substeps)
        self.set_time(t)
        self._publish_state(t)

    def _follow_trajectory(self, t_ns: int) -> None:
        traj = self.trajectory
        if traj is None:
            return
        pos, vel = traj.positions.to_numpy(), traj.velocities.to_numpy()
        x = (t_ns - traj.start_ns) / 1e9 / traj.dt_s
        if x < 0:
            return
        i = int(np.floor(x))
        if i >= len(pos) - 1:
            self.world.command(pos[-1], np.zeros(pos.shape[1]))
            self.trajectory = None
            return
        f = x - i
        self.world.command(pos[i] * (1 - f) + pos[i + 1] * f, vel[i] * (1 - f) + vel[i + 1] * f)

    def _publish_state(self, t: int) -> None:
        self.publish("clock", Clock(header=Header(stamp_ns=t), real_time_factor=self.mission.clock.real_time_factor))
        q, dq, effort = self.world.joint_state()
        self.publish("joint_states", JointState(header=Header(stamp_ns=t), names=list(JOINTS),
                                                position=q.tolist(), velocity=dq.tolist(), effort=effort.tolist()))
        if self.steps % self.tf_every == 0:
            poses = self.kin.fk_all(q)
            transforms = []
            for child, parent in TF_PARENTS.items():
                rel = poses[child] if parent == "world" else poses[parent].actInv(poses[child])
                transforms.append(FrameTransform(parent_frame_id=parent, child_frame_id=child,
                                                 translation=Vector3(**dict(zip("xyz", rel.translation.tolist()))),
                                                 rotation=Quaternion(**dict(zip("xyzw", quat_xyzw(rel.rotation))))))
            self.publish("tf", FrameTransforms(header=Header(stamp_ns=t), transforms=transforms))
            beam = poses[SENSOR_FRAMES["laser_cross"]]
            hit = sensors.laser_hit(self.caster, beam.translation, beam.rotation[:, 2])
            self.publish("laser_hit", LaserHit(header=Header(stamp_ns=t, frame_id="world"), hit=hit is not None,
                                               point_m=None if hit is None else tuple(hit[0].tolist()),
                                               distance_m=None if hit is None else hit[1],
                                               surface="" if hit is None else hit[2]))

    # --- inputs -----------------------------------------------------------------------------
    def on_trajectory(self, msg: JointTrajectory) -> None:
        if msg.names != list(JOINTS) or msg.positions.shape[1:] != [len(JOINTS)]:
            self.log(f"trajectory {msg.goal_id!r} ignored: joints {msg.names} shape {msg.positions.shape}", "warning")
            return
        if msg.start_ns < self.now() + self.step_ns:
            # planned for a moment already past: start it now, from the pose the arm still holds
            msg = msg.model_copy(update={"start_ns": self.now() + self.step_ns})
        self.trajectory = msg

    def on_capture(self, msg: CaptureRequest) -> None:
        q, _, _ = self.world.joint_state()
        poses = self.kin.fk_all(q)
        stamp = self.now()
        for sensor in dict.fromkeys(msg.sensors):
            if sensor == "lrf":
                self._capture_lrf(msg.capture_id, poses, stamp)
            else:
                self._capture_camera(msg.capture_id, sensor, poses[self.cameras[sensor].frame], stamp)

    def _capture_camera(self, capture_id: str, sensor: str, pose, stamp: int) -> None:
        cam = self.cameras[sensor]
        K = cam.K()
        room = self.scene.spec.room
        light = sensors.random_light(self.rng, room.origin_m, room.size_m)
        header = Header(stamp_ns=stamp, frame_id=cam.frame)
        hits, color = self.caster.render(K, cam.width, cam.height, pose.rotation, pose.translation, light,
                                         with_color=cam.color)
        if cam.color:
            depth = sensors.d415_depth(hits, color, cam, light, self.rng)
            self.publish("d415_color", RawImage.from_numpy(sensors.camera_image(color, self.rng), "rgb8", header))
            self.publish("d415_depth", RawImage.from_numpy(depth, "32FC1", header))
            topics = ["d415_color", "d415_depth", "d415_calibration"]
        else:
            depth = sensors.kinect_depth(hits, cam, self.rng)
            self.publish("kinect_depth", RawImage.from_numpy(depth, "32FC1", header))
            topics = ["kinect_depth", "kinect_calibration"]
        self.publish(f"{sensor}_calibration", CameraCalibration.pinhole(cam.width, cam.height, K[0, 0], K[1, 1],
                                                                        K[0, 2], K[1, 2], header))
        self.publish("captures", CaptureInfo(
            header=header, capture_id=capture_id, sensor=sensor, frame_id=cam.frame,
            camera_position_m=tuple(pose.translation.tolist()), camera_orientation_xyzw=quat_xyzw(pose.rotation),
            light_position_m=light.position_m if cam.color else None, light_intensity=light.intensity if cam.color else None,
            ambient=light.ambient if cam.color else None, topics=[f"{self.name}/{t}" for t in topics],
            valid_fraction=float((depth > 0).mean())))

    def _capture_lrf(self, capture_id: str, poses, stamp: int) -> None:
        names = ["lrf_0", "lrf_1", "lrf_2"]
        origins = np.array([poses[n].translation for n in names])
        dirs = np.array([poses[n].rotation[:, 2] for n in names])
        d = sensors.laser_ranges(self.caster, origins, dirs, self.rng)
        header = Header(stamp_ns=stamp, frame_id="world")
        self.publish("lrf", LaserRanges(header=header, capture_id=capture_id, names=names, distances_m=d.tolist(),
                                        origins_m=[tuple(o) for o in origins.tolist()],
                                        directions=[tuple(v) for v in dirs.tolist()]))
        self.publish("captures", CaptureInfo(header=header, capture_id=capture_id, sensor="lrf", frame_id="world",
                                             camera_position_m=tuple(origins[0].tolist()),
                                             camera_orientation_xyzw=quat_xyzw(poses["lrf_0"].rotation),
                                             topics=[f"{self.name}/lrf"], valid_fraction=float((d > 0).mean())))
