"""The simulator node: the real robot in its world, and what its sensors and encoders report.

It is the mission's clock provider (``clock: {provider: sim}``): every step advances pybullet by
``1/step_hz`` sim seconds and publishes the clock and the joint states (the encoders' reading,
noise included); transforms follow at ``tf_hz``. The world holds the *real* robot (its model plus
this run's calibration errors, ``robot_errors``); the nodes get what the robot believes: joint
readings, and poses the robot model computes from them. A :class:`CaptureRequest` renders the
requested sensors from their real poses, through their real lenses (time stands still while it
renders), publishes the frames, the factory calibrations and a manifest with the believed sensor
poses. What really happened goes to truth topics (``_truth/...``) that no node may consume: the
exact poses, the work light, which object the laser cross-line hits.
"""
from __future__ import annotations

import zlib

import numpy as np
from pydantic import Field

from components.arm.kinematics import Kinematics, quat_xyzw
from components.robot import JOINTS, SENSOR_FRAMES
from components.scene.generator import scene_for_mission
from components.sim import color, laser_light, sensors
from components.sim.cameras import D415, KINECT, CameraUnit
from components.sim.render import Raycaster
from components.sim.robot_errors import Encoders, draw_errors, real_urdf
from components.sim.world import PHYSICS_HZ, SimWorld
from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.robot import (CaptureInfo, CaptureRequest, CaptureTruth, JointTrajectory, LaserHitTruth, LaserRanges,
                           PartRef, SensorCapture)
from schemas.sensors import CameraCalibration, FrameTransform, FrameTransforms, JointState, Quaternion, RawImage, Vector3
from schemas.std import Clock

# the frame tree published on tf (child: parent), so viewers nest the robot the way it is built
TF_PARENTS = {"carriage": "world", "base_link": "carriage", "link_1": "base_link", "link_2": "link_1",
              "link_3": "link_2", "link_4": "link_3", "link_5": "link_4", "link_6": "link_5", "tool0": "link_6",
              "kinect_optical": "tool0", "d415_optical": "tool0", "lrf_0": "tool0", "lrf_1": "tool0",
              "lrf_2": "tool0", "laser_cross": "tool0"}
TRUTH_FRAMES = ("tool0", "kinect_optical", "d415_optical", "lrf_0", "laser_cross")
LRF_NAMES = ("lrf_0", "lrf_1", "lrf_2")


def _transform(parent: str, child: str, pose) -> FrameTransform:
    return FrameTransform(parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(**dict(zip("xyz", pose.translation.tolist()))),
                          rotation=Quaternion(**dict(zip("xyzw", quat_xyzw(pose.rotation)))))


class Sim(Node):
    class Config(NodeConfig):
        step_hz: float = Field(100.0, gt=0, description="sim steps (and joint states) per sim second")
        tf_hz: float = Field(10.0, gt=0)
        joint_state_hz: float = Field(100.0, gt=0, description="joint readings per sim second (at most step_hz)")
        initial_joints: list[float] = Field([0.5, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0], min_length=7, max_length=7)
        d415_scale: float = Field(0.5, gt=0.05, le=1.0, description="render the D415 at this fraction of 1280x720")
        kinect_scale: float = Field(1.0, gt=0.05, le=1.0)
        export_scene: bool = Field(True, description="write scene/ (OBJ+MTL+PNG, masks, observable surface, "
                                   "ground_truth.json) into the run folder")
        observable_poses: int = Field(1500, ge=0, description="robot poses sampled to find the observable surface")

    inputs = {"trajectory": JointTrajectory, "capture": CaptureRequest}
    optional_inputs = frozenset({"trajectory", "capture"})
    outputs = {"clock": Clock, "joint_states": JointState, "tf": FrameTransforms,
               "kinect_depth": RawImage, "kinect_calibration": CameraCalibration,
               "d415_color": RawImage, "d415_depth": RawImage, "d415_calibration": CameraCalibration,
               "lrf": LaserRanges, "captures": CaptureInfo,
               "_truth/tf": FrameTransforms, "_truth/laser_hit": LaserHitTruth, "_truth/captures": CaptureTruth}
    bundle_parts = {"captures": ("kinect_depth", "kinect_calibration", "d415_color", "d415_depth",
                                 "d415_calibration", "lrf")}

    def setup(self) -> None:
        self.scene = scene_for_mission(self.mission)
        if self.config.export_scene and self.run_dir is not None:
            self.scene.export(self.run_dir / "scene", observable_poses=self.config.observable_poses)
        seed = self.mission.seed
        self.model = Kinematics()  # what the robot believes it is
        robot = real_urdf(draw_errors(self.mission.robot, seed))
        self.real = Kinematics(xml=robot)  # what it is
        self._check_track()
        self.world = SimWorld(self.scene.meshes, np.array(self.config.initial_joints), robot)
        self.encoders = Encoders(self.mission.robot, seed)
        self.caster = Raycaster(self.scene.meshes)
        units = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(b"camera units")]))
        self.cameras = {"kinect": CameraUnit.build(KINECT.scaled(self.config.kinect_scale), units, KINECT.width),
                        "d415": CameraUnit.build(D415.scaled(self.config.d415_scale), units, D415.width)}
        self.substeps = max(1, int(round(PHYSICS_HZ / self.config.step_hz)))
        self.step_ns = int(round(1e9 / self.config.step_hz))
        self.tf_every = max(1, int(round(self.config.step_hz / self.config.tf_hz)))
        self.js_every = max(1, int(round(self.config.step_hz / self.config.joint_state_hz)))
        self.steps = 0
        self.trajectory: JointTrajectory | None = None
        self.queued: JointTrajectory | None = None  # takes over at its start time, not before
        self._publish_state(0)

    def _check_track(self) -> None:
        site = self.mission.site
        travel = float(self.model.upper[0] - self.model.lower[0])
        if site is not None and abs(site.track.length_m - travel) > 1e-6:
            raise ValueError(f"site.track.length_m is {site.track.length_m} m but the robot model's track travels "
                             f"{travel} m (components/robot/qam_arm.urdf)")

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
        if self.queued is not None and t_ns >= self.queued.start_ns:
            self.trajectory, self.queued = self.queued, None  # a new plan replaces the running one on time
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
        if self.steps % self.js_every and self.steps % self.tf_every:
            return
        q_real, dq, effort = self.world.joint_state()
        self.q_read = self.encoders.read(q_real)
        if self.steps % self.js_every == 0:
            self.publish("joint_states", JointState(header=Header(stamp_ns=t), names=list(JOINTS),
                                                    position=self.q_read.tolist(), velocity=dq.tolist(),
                                                    effort=effort.tolist()))
        if self.steps % self.tf_every:
            return
        believed = self.model.fk_all(self.q_read)
        self.publish("tf", FrameTransforms(header=Header(stamp_ns=t), transforms=[
            _transform(parent, child, believed[child] if parent == "world" else believed[parent].actInv(believed[child]))
            for child, parent in TF_PARENTS.items()]))
        real = self.real.fk_all(q_real)
        self.publish("_truth/tf", FrameTransforms(header=Header(stamp_ns=t), transforms=[
            _transform("world", f"true/{f}", real[f]) for f in TRUTH_FRAMES]))
        beam = real[SENSOR_FRAMES["laser_cross"]]
        hit = sensors.laser_hit(self.caster, beam.translation, beam.rotation[:, 2])
        self.publish("_truth/laser_hit", LaserHitTruth(
            header=Header(stamp_ns=t, frame_id="world"), hit=hit is not None,
            point_m=None if hit is None else tuple(hit[0].tolist()), distance_m=None if hit is None else hit[1],
            surface="" if hit is None else hit[2]))

    # --- inputs -----------------------------------------------------------------------------
    def on_trajectory(self, msg: JointTrajectory) -> None:
        if msg.names != list(JOINTS) or msg.positions.shape[1:] != [len(JOINTS)]:
            self.log(f"trajectory {msg.goal_id!r} ignored: joints {msg.names} shape {msg.positions.shape}", "warning")
            return
        if msg.start_ns < self.now() + self.step_ns:
            # planned for a moment already past: start it now, from the pose the arm still holds
            msg = msg.model_copy(update={"start_ns": self.now() + self.step_ns})
        self.queued = msg  # until it starts, the arm keeps following what it was doing

    def on_capture(self, msg: CaptureRequest) -> None:
        q_real, _, _ = self.world.joint_state()
        real = self.real.fk_all(q_real)
        q_read = self.encoders.read(q_real)  # the encoders, read as the capture is triggered
        believed = self.model.fk_all(q_read)
        stamp = self.now()
        parts = []
        for sensor in dict.fromkeys(msg.sensors):
            if sensor == "lrf":
                parts.append(self._capture_lrf(msg.capture_id, real, believed, stamp))
            else:
                parts.append(self._capture_camera(msg.capture_id, sensor, real, believed, stamp, msg.laser_cross))
        self.publish("captures", CaptureInfo(header=Header(stamp_ns=stamp), capture_id=msg.capture_id, sensors=parts,
                                             joints=q_read.tolist(), laser_cross=msg.laser_cross,
                                             steering=msg.steering, calibration=msg.calibration,
                                             survey=msg.survey))

    def _ref(self, output: str, seq: int) -> PartRef:
        return PartRef(topic=f"{self.name}/{output}", seq=seq)

    def _capture_camera(self, capture_id: str, sensor: str, real, believed, stamp: int,
                        laser_cross: bool = False) -> SensorCapture:
        cam = self.cameras[sensor]
        pose = real[cam.frame]
        header = Header(stamp_ns=stamp, frame_id=cam.frame)
        light = color.random_light(self.rng, self.scene.spec.room.origin_m, self.scene.spec.room.size_m) \
            if cam.model.color else None
        hits, radiance = self.caster.render(cam.rays, pose.rotation, pose.translation, light, with_color=cam.model.color)
        refs, exposure = {}, None
        if cam.model.color:
            depth = sensors.d415_depth(hits, radiance, cam, light, self.rng)
            exposure = color.auto_exposure(radiance, np.isfinite(hits.depth))
            if laser_cross:  # the module's red lines, in the colour image only (the stereo pair works in infrared)
                beam = real[SENSOR_FRAMES["laser_cross"]]
                radiance = laser_light.add_cross(radiance, hits, beam.rotation, beam.translation, self.caster)
            rgb = color.develop(radiance, exposure, self.rng)
            refs["color"] = self._ref("d415_color", self.publish("d415_color", RawImage.from_numpy(rgb, "rgb8", header)))
        else:
            depth = sensors.kinect_depth(hits, cam, self.caster, pose.translation, pose.rotation, self.rng)
        refs["depth"] = self._ref(f"{sensor}_depth", self.publish(f"{sensor}_depth",
                                                                  RawImage.from_numpy(depth, "32FC1", header)))
        K = cam.published_K
        calib = CameraCalibration.pinhole(cam.width, cam.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], header)
        calib.D = [float(v) for v in cam.published_D]
        refs["calibration"] = self._ref(f"{sensor}_calibration", self.publish(f"{sensor}_calibration", calib))
        self.publish("_truth/captures", CaptureTruth(
            header=header, capture_id=capture_id, sensor=sensor, frame_id=cam.frame,
            position_m=tuple(pose.translation.tolist()), orientation_xyzw=quat_xyzw(pose.rotation),
            light_position_m=light.position_m if light else None, light_intensity=light.intensity if light else None,
            light_kelvin=light.kelvin if light else None, ambient=light.ambient if light else None,
            exposure_gain=exposure.gain if exposure else None))
        b = believed[cam.frame]
        return SensorCapture(sensor=sensor, frame_id=cam.frame, position_m=tuple(b.translation.tolist()),
                             orientation_xyzw=quat_xyzw(b.rotation), parts=refs,
                             valid_fraction=float((depth > 0).mean()))

    def _capture_lrf(self, capture_id: str, real, believed, stamp: int) -> SensorCapture:
        origins = np.array([real[n].translation for n in LRF_NAMES])
        dirs = np.array([real[n].rotation[:, 2] for n in LRF_NAMES])
        d = sensors.laser_ranges(self.caster, origins, dirs, self.rng)
        header = Header(stamp_ns=stamp, frame_id="world")
        seq = self.publish("lrf", LaserRanges(
            header=header, capture_id=capture_id, names=list(LRF_NAMES), distances_m=d.tolist(),
            origins_m=[tuple(believed[n].translation.tolist()) for n in LRF_NAMES],
            directions=[tuple(believed[n].rotation[:, 2].tolist()) for n in LRF_NAMES]))
        beam = real[SENSOR_FRAMES["laser_cross"]]
        cross = sensors.laser_hit(self.caster, beam.translation, beam.rotation[:, 2])
        self.publish("_truth/captures", CaptureTruth(
            header=header, capture_id=capture_id, sensor="lrf", frame_id="lrf_0",
            position_m=tuple(origins[0].tolist()), orientation_xyzw=quat_xyzw(real["lrf_0"].rotation),
            laser_hit_m=None if cross is None else tuple(cross[0].tolist()),
            laser_hit_surface="" if cross is None else cross[2]))
        b = believed["lrf_0"]
        return SensorCapture(sensor="lrf", frame_id="lrf_0", position_m=tuple(b.translation.tolist()),
                             orientation_xyzw=quat_xyzw(b.rotation), parts={"ranges": self._ref("lrf", seq)},
                             valid_fraction=float((d > 0).mean()))
