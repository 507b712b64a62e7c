"""The mapper node: every depth capture into a multi-resolution model of the site.

The paper's multi-resolution reconstruction (Sec. I, III):

- the *coarse* occupancy grid of the mission's bounded space (``resolution_m``, 5 cm: the site
  model stage 1 explores and everything plans collisions against), from every depth frame;
- the *fine* occupancy grid of a target volume (``fine``, 1-2 cm: what stage 2's next-best-view
  planner reconstructs), from the frames that see it;
- the *dense* inspection cloud (``dense_voxel_m``, a few mm: stage 3's and the detectors' model),
  from the D415 frames inside the target volume, published as the points each capture adds; with
  ``dense_from_stage`` only from that stage of the sequencer on: the first frame to reach a cell
  gives its point, and stage 2's frames from 0.8 m (stereo error ~ z², 2.8 times that of stage 3's
  0.48 m) would otherwise hold the cells that stage 3 then sees better (seed 7: the corner angle
  -0.108 -> -0.047 deg).

Frames are integrated from the sensor pose the robot believes (``runtime.bundles`` joins each
capture), through the published calibration. The robot's own body, at the joint readings the
capture carries, is carved free (it is there, so nothing else is) and its points are not taken as
obstacles (a self-filter). Every change goes out as an update (``schemas.map``) that replicas apply
in order; the occupied voxels and the statistics go out after every capture.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from components.arm.body import RobotBody
from components.arm.kinematics import Kinematics
from components.mapping.grid import OCCUPIED, GridSpec, OccupancyGrid
from components.mapping.integrate import Camera, back_project, measure
from components.mapping.replica import info_of
from runtime.node import Node, NodeConfig
from schemas.capture import Capture, SensorFrame
from schemas.header import Header
from schemas.map import MapInfo, MapStats, voxel_cloud
from schemas.planning import Stage, StageCommand
from schemas.sensors import PointCloud
from schemas.site import Box

MAX_DENSE_BYTES = 1 << 30  # the dense cloud's occupancy bits


class FineModel(NodeConfig):
    box: Box = Field(description="the target volume (world box)")
    resolution_m: float = Field(0.02, gt=0.002, le=0.1)
    sensors: list[str] = Field(["d415", "kinect"], description="which sensors' frames it integrates")


class Mapper(Node):
    class Config(NodeConfig):
        resolution_m: float = Field(0.05, gt=0.005, le=0.5, description="coarse grid over site.bounds")
        sensors: list[str] = Field(["kinect", "d415"], description="frames integrated into the coarse grid")
        max_range_m: dict[str, float] = Field({"kinect": 4.5, "d415": 1.5}, description="returns beyond are ignored")
        fine: FineModel | None = None
        dense_voxel_m: float = Field(0.002, gt=0, description="the dense inspection cloud's spacing (D415, in the fine box)")
        carve_robot: bool = Field(True, description="mark the robot's own volume free at each capture")
        carve_margin_m: float = Field(0.03, ge=0)
        edge_filter: bool = Field(True, description="drop depth pixels at depth steps (flying pixels) first")
        dense_from_stage: Stage | None = Field(None, description="the dense cloud takes frames from this stage's start "
                                             "on (input ``stage`` wired); none: from the first frame")

    inputs = {"capture": Capture, "stage": StageCommand}
    optional_inputs = frozenset({"stage"})  # wired: the sequencer's stages, for dense_from_stage
    outputs = {"info": MapInfo, "updates": PointCloud, "occupied": PointCloud, "stats": MapStats,
               "fine_info": MapInfo, "fine_updates": PointCloud, "fine_stats": MapStats, "dense": PointCloud}

    def setup(self) -> None:
        site = self.mission.site
        if site is None:
            raise ValueError("the mapper maps the site's bounded space: the mission has no site:")
        c = self.config
        self.coarse = OccupancyGrid(GridSpec.from_bounds(site.bounds.min_m, site.bounds.max_m, c.resolution_m))
        self.fine = None if c.fine is None else OccupancyGrid(
            GridSpec.from_bounds(c.fine.box.min_m, c.fine.box.max_m, c.fine.resolution_m))
        kin = Kinematics()
        self.body = RobotBody(kin, spacing_m=c.resolution_m / 2, inflate_m=c.carve_margin_m, solid=True) \
            if c.carve_robot else None
        corridor = [self._track_corridor(kin)] if c.carve_robot else []
        for box in site.clear:  # declared empty by the operator
            ijk_lo, _ = self.coarse.spec.ijk(np.array(box.min_m))
            ijk_hi, _ = self.coarse.spec.ijk(np.array(box.max_m))
            lo, hi = np.maximum(ijk_lo, 0), np.minimum(ijk_hi + 1, self.coarse.spec.shape)
            if np.all(hi > lo):
                g = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
                corridor.append(self.coarse.spec.flat(g))
        self.corridor = np.unique(np.concatenate(corridor)) if corridor else None
        self.cameras: dict[str, Camera] = {}
        self.dense_spec = self.dense_seen = None
        if self.fine is not None:
            self.dense_spec = GridSpec.from_bounds(c.fine.box.min_m, c.fine.box.max_m, c.dense_voxel_m)
            if self.dense_spec.size > 8 * MAX_DENSE_BYTES:
                raise ValueError(f"dense_voxel_m {c.dense_voxel_m} over the fine box makes {self.dense_spec.size:.3g} "
                                 f"cells: more than {8 * MAX_DENSE_BYTES:.3g}; take a coarser spacing or a smaller box")
            # one bit per cell: has the dense cloud a point there yet (a sorted set re-sorts millions per frame)
            self.dense_seen = np.zeros((self.dense_spec.size + 7) // 8, np.uint8)
        self.dense_on = c.dense_from_stage is None
        if not self.dense_on and not self.mission.node(self.name).sources("stage"):
            raise ValueError(f"mapper: dense_from_stage '{c.dense_from_stage}' needs its input 'stage' wired "
                             "(e.g. stage: sequencer/stage)")
        self.n_updates = {"coarse": 0, "fine": 0}
        self.publish("info", info_of("coarse", self.coarse))
        if self.fine is not None:
            self.publish("fine_info", info_of("fine", self.fine))

    def _track_corridor(self, kin: Kinematics) -> np.ndarray:
        """The voxels the carriage and the arm's base sweep along the whole track: the robot's own
        space, known free before anything is measured (the site's track is the robot's)."""
        base = RobotBody(kin, spacing_m=self.config.resolution_m / 2, inflate_m=self.config.carve_margin_m,
                         solid=True, only=("carriage_0", "base_link_0"))
        q = kin.q_rest.copy()
        cells = []
        for x in np.arange(kin.lower[0], kin.upper[0] + 1e-9, self.config.resolution_m):
            q[0] = x
            cells.append(self.coarse.spec.flat_of_points(base.points(q)))
        return np.unique(np.concatenate(cells))

    def on_stage(self, cmd: StageCommand) -> None:
        if cmd.command == "start" and cmd.stage == self.config.dense_from_stage and not self.dense_on:
            self.dense_on = True
            self.log(f"dense cloud from the '{cmd.stage}' stage on")

    def on_capture(self, cap: Capture) -> None:
        robot = self.body.points(np.array(cap.joints)) if (self.body is not None and cap.joints) else None
        for name in sorted(cap.frames):
            frame = cap.frames[name]
            if frame.depth is None or frame.calibration is None:
                continue
            camera = self._camera(frame)
            depth = frame.depth_array()
            if self.fine is not None and name == "d415" and self.dense_on:  # first: a planner acts on the stats that follow
                self._dense(camera, depth, frame)
            if name in self.config.sensors:
                self._integrate("coarse", self.coarse, camera, depth, frame, robot, cap.capture_id)
            if self.fine is not None and name in self.config.fine.sensors:
                self._integrate("fine", self.fine, camera, depth, frame, None, cap.capture_id)

    # --- steps --------------------------------------------------------------------------------
    def _camera(self, frame: SensorFrame) -> Camera:
        cal = frame.calibration
        key = f"{frame.sensor}:{cal.width}x{cal.height}:{cal.K}:{cal.D}"
        if key not in self.cameras:
            self.cameras[key] = Camera(frame.K(), frame.distortion(), cal.width, cal.height)
        return self.cameras[key]

    def _integrate(self, map_id: str, grid: OccupancyGrid, camera: Camera, depth: np.ndarray, frame: SensorFrame,
                   robot: np.ndarray | None, capture_id: str) -> None:
        hits, misses = measure(grid.spec, camera, depth, frame.pose, self.config.max_range_m.get(frame.sensor, 4.5),
                               self.config.edge_filter)
        if robot is not None:
            body = np.unique(grid.spec.flat_of_points(robot))
            if self.corridor is not None:
                body, self.corridor = np.union1d(body, self.corridor), None  # carved with the first capture
            hits = np.setdiff1d(hits, body)  # the robot seeing itself is no obstacle
            misses = np.union1d(misses, body)
        changed, _ = grid.update(hits, misses)
        self.n_updates[map_id] += 1
        header = Header(stamp_ns=frame.stamp_ns, frame_id="world")
        prefix = "" if map_id == "coarse" else "fine_"
        self.publish(f"{prefix}updates", voxel_cloud(grid.spec.centers(changed), grid.log_odds[changed], header))
        counts = grid.counts()
        self.publish(f"{prefix}stats", MapStats(header=header, map_id=map_id, capture_id=capture_id,
                                                updates=self.n_updates[map_id], changed=len(changed), **counts))
        if map_id == "coarse":
            occupied = np.flatnonzero(grid.state() == OCCUPIED)
            self.publish("occupied", voxel_cloud(grid.spec.centers(occupied), header=header))

    def _dense(self, camera: Camera, depth: np.ndarray, frame: SensorFrame) -> None:
        """The D415 points inside the target box, a few millimetres apart, that are new."""
        pts = back_project(camera.undistort(depth), camera.K) @ frame.pose[:3, :3].T + frame.pose[:3, 3]
        ijk, inside = self.dense_spec.ijk(pts)
        pts = pts[inside]
        if not len(pts):
            return
        keys, first = np.unique(self.dense_spec.flat(ijk[inside]), return_index=True)
        byte, bit = keys >> 3, (keys & 7).astype(np.uint8)
        new = ((self.dense_seen[byte] >> bit) & 1) == 0
        np.bitwise_or.at(self.dense_seen, byte[new], np.left_shift(np.uint8(1), bit[new]))
        self.publish("dense", voxel_cloud(pts[first[new]], header=Header(stamp_ns=frame.stamp_ns, frame_id="world")))
