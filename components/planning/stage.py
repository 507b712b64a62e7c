"""What the three planners share: a stage's loop of view, move, capture, integrate, plan again.

A stage planner is a node that, once its stage starts (the sequencer's command, or the mission's
start when it has no sequencer), repeats: choose the next view (``next_view``), send the arm
there, ask for a capture when it is reached, wait until the mapper has integrated that capture
(its ``stats`` name the capture), then choose again; a view the arm cannot reach or would collide
on is reported to the planner (``view_failed``) and the next is chosen at once. ``None`` ends the
stage. The planner keeps a replica of the mapper's map, and hears of every change (``map_changed``).
Everything is driven by messages, so it runs the same free or in lockstep, and replays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pinocchio as pin
from pydantic import Field

from components.arm.kinematics import Kinematics, quat_xyzw
from components.mapping.replica import MapReplica
from runtime.node import Node, NodeConfig
from schemas.capture import Capture, pose_matrix
from schemas.map import MapInfo, MapStats
from schemas.planning import StageCommand, StageStatus
from schemas.robot import CaptureInfo, CaptureRequest, MoveGoal, MoveResult
from schemas.sensors import PointCloud

UP = np.array([0.0, 0.0, 1.0])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Optical-frame rotation (z towards ``target``, x level, y pointing down the world's vertical)."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, UP) if abs(z @ UP) < 0.999 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def oblique_eye(target: np.ndarray, normal: np.ndarray, along: np.ndarray, standoff_m: float, yaw_deg: float,
                pitch_deg: float) -> np.ndarray:
    """An eye ``standoff_m`` from ``target``, turned ``yaw_deg`` from the surface's ``normal`` towards
    ``along`` (in the surface) and ``pitch_deg`` up: where to look from when the square view is blocked."""
    n, u = np.asarray(normal, float), np.asarray(along, float)
    up = np.cross(u, n)
    up = up if up[2] >= 0 else -up
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    return np.asarray(target, float) + standoff_m * (np.cos(p) * (np.cos(y) * n + np.sin(y) * u) + np.sin(p) * up)


def blocking_surface(eye: np.ndarray, target: np.ndarray, surfaces: list, margin_m: float = 0.05,
                     at_target_m: float = 0.015):
    """The first known surface (``Patch``: plane and extent) that the straight line from ``eye`` to
    ``target`` passes through before it reaches the target, or None when the line is clear.

    A crossing within ``at_target_m`` of the target is the target's own surface (or the other wall
    of the corner it sits in); extents grow by ``margin_m`` since a segmented patch stops short of
    its corner. Why: an oblique view beside an inside corner can put the sensor behind the other
    wall, where the arm still reaches (the wall is a board on a frame) but the beam meets the wall.
    """
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    ray = target - eye
    length = float(np.linalg.norm(ray))
    best, best_t = None, np.inf
    for patch in surfaces:
        n = np.asarray(patch.normal, float)
        a, b = float(n @ eye + patch.d), float(n @ target + patch.d)
        if a * b >= 0 or abs(a - b) < 1e-12:
            continue
        t = a / (a - b)
        if (1 - t) * length < at_target_m or t >= best_t:
            continue
        x = eye + t * ray - np.asarray(patch.centroid_m, float)
        su, sv = float(x @ np.asarray(patch.axis_u)), float(x @ np.asarray(patch.axis_v))
        (u0, u1), (v0, v1) = patch.extent_u_m, patch.extent_v_m
        if u0 - margin_m <= su <= u1 + margin_m and v0 - margin_m <= sv <= v1 + margin_m:
            best, best_t = patch, t
    return best


@dataclass
class ViewChoice:
    """Where to look from (``frame`` at ``position``/``rotation``); ``frame`` None: capture where
    the arm already is, without moving."""

    position: np.ndarray | None
    rotation: np.ndarray | None
    sensors: list[str]
    frame: str | None
    label: str = ""
    extra: dict = field(default_factory=dict)
    free_roll: bool = False
    joints: np.ndarray | None = None  # go to these joints instead (frame and pose ignored)
    laser_cross: bool = False  # the cross-line module on for the capture
    steering: bool = False  # a capture to steer by, not a view of the site (the detectors skip it)
    calibration: bool = False  # a view for the self-calibration (the anomaly detector skips it)
    survey: bool = False  # a view of the site's control points (the detectors skip it)


class StageConfig(NodeConfig):
    speed_scale: float = Field(0.6, gt=0, le=1)
    max_views: int = Field(200, ge=1, description="budget: captures in this stage")
    max_attempts: int = Field(2000, ge=1, description="budget: goals sent in this stage")
    max_sim_s: float = Field(3600.0, gt=0, description="budget: sim seconds in this stage")


class StagePlanner(Node):
    stage: str = ""
    inputs = {"stage": StageCommand, "result": MoveResult, "captures": CaptureInfo, "map_info": MapInfo,
              "map_updates": PointCloud, "map_stats": MapStats}
    optional_inputs = frozenset({"stage"})
    outputs = {"goal": MoveGoal, "capture": CaptureRequest, "status": StageStatus}
    map_id = "coarse"  # whose stats say a capture is integrated
    waits_for_map = True  # False: a capture the mapper does not integrate (laser ranges only)

    def setup(self) -> None:
        self.replica: MapReplica | None = None
        self.active = False
        self.finished = False
        self.views = 0
        self.attempts = 0
        self.current: ViewChoice | None = None
        self.goal_id = ""
        self.awaiting: str | None = None  # "result" | "capture" | "map"
        self.sensor_pose: dict[str, np.ndarray] = {}  # believed, from the captures' manifests
        self.started_ns = 0
        self.last_joints: list[float] = []
        self.stop_reason = ""  # why next_view said there is nothing more (for the status)
        self.stage_setup()

    # --- hooks for the planners ----------------------------------------------------------------
    def stage_setup(self) -> None:
        """Called at setup."""

    def begin(self) -> ViewChoice | None:
        """The stage starts: the first view (None: plan with ``next_view``)."""
        return None

    def next_view(self) -> ViewChoice | None:
        raise NotImplementedError

    def view_failed(self, view: ViewChoice, result: MoveResult) -> None:
        """The arm could not go there (unreachable, in collision...)."""

    def view_captured(self, view: ViewChoice, info: CaptureInfo) -> None:
        """The capture is taken and integrated in the map."""

    def map_changed(self, changed: np.ndarray, state_changed: np.ndarray) -> None:
        """An update arrived (the replica has it already)."""

    def stage_finished(self, why: str) -> None:
        """The stage is over (done, budget spent or stopped): a planner that publishes a plan
        (``record``, ``_publish_plan``) marks the views it did not visit, and publishes it last."""
        record = getattr(self, "record", None)
        if record:
            for r in record:
                if r.status == "planned":
                    r.status, r.detail = "skipped", f"not visited: {why}"
            self._publish_plan()

    def status_extra(self) -> dict:
        return {}

    def sight_surfaces(self) -> list:
        """The known surfaces (``Patch``) a view's line of sight must not pass through."""
        return []

    @cached_property
    def kinematics(self) -> Kinematics:
        return Kinematics()

    def joints_near(self, frame: str, rotation: np.ndarray, position: np.ndarray, joints) -> np.ndarray | None:
        """Joints putting ``frame`` at (``rotation``, ``position``), solved from ``joints`` without
        restarts: the same posture a few millimetres away, so its calibration errors stay the same
        (None: not reached)."""
        res = self.kinematics.ik(pin.SE3(rotation, position), frame, np.asarray(joints, float), rng=self.rng,
                                 restarts=0, max_iterations=80)
        return res.q if res.ok else None

    def oblique_alternative(self, view: ViewChoice) -> ViewChoice | None:
        """The next of the config's ``alternatives`` (standoff m, yaw deg, pitch deg: oblique views
        onto the same ``extra['target']``) whose line of sight is clear of ``sight_surfaces``; None
        when none is left. A view whose line is blocked is skipped without moving (and logged)."""
        options = self.config.alternatives
        k, surfaces = view.extra["option"], self.sight_surfaces()
        base = view.label.split(" (")[0]
        while k < len(options):
            standoff, yaw, pitch = options[k]
            k += 1
            target = view.extra["target"]
            eye = oblique_eye(target, view.extra["normal"], view.extra["u"], standoff, yaw, pitch)
            wall = blocking_surface(eye, target, surfaces)
            if wall is not None:
                self.log(f"{base}: the view at yaw {yaw:+.0f}, pitch {pitch:+.0f} would look through surface "
                         f"{wall.id}, not tried")
                continue
            return ViewChoice(eye, look_at(eye, target), view.sensors, view.frame,
                              f"{base} ({standoff:.2f} m, yaw {yaw:+.0f}, pitch {pitch:+.0f})",
                              {**view.extra, "option": k}, free_roll=True, laser_cross=view.laser_cross,
                              steering=view.steering, calibration=view.calibration, survey=view.survey)
        return None

    def avoid_unknown(self) -> bool:
        return False

    # --- inputs ---------------------------------------------------------------------------------
    def on_start(self) -> None:
        if not self.spec_wired("stage"):
            self._begin()

    def spec_wired(self, name: str) -> bool:
        return bool(self.mission.node(self.name).sources(name))

    def on_stage(self, cmd: StageCommand) -> None:
        if cmd.stage != self.stage:
            return
        if cmd.command == "start" and not self.active and not self.finished:
            self._begin()
        elif cmd.command == "stop" and self.active:
            self._finish("stopped by the sequencer")

    def on_map_info(self, info: MapInfo) -> None:
        if info.map_id == self.map_id:
            self.replica = MapReplica(info)
            self.map_ready()

    def map_ready(self) -> None:
        """The replica exists (its layout arrived)."""

    def on_map_updates(self, cloud: PointCloud) -> None:
        if self.replica is not None:
            changed, state_changed = self.replica.apply(cloud)
            self.map_changed(changed, state_changed)

    def on_result(self, msg: MoveResult) -> None:
        if not self.active or self.awaiting != "result" or msg.goal_id != self.goal_id:
            return
        if msg.ok:
            self.awaiting = "capture"
            self.publish("capture", CaptureRequest(capture_id=self.goal_id, sensors=self.current.sensors,
                                                   laser_cross=self.current.laser_cross, steering=self.current.steering,
                                                   calibration=self.current.calibration,
                                                   survey=self.current.survey))
            return
        self.view_failed(self.current, msg)
        self._plan()

    def on_captures(self, info: CaptureInfo | Capture) -> None:
        """The manifest, or the joined bundle for a planner that reads the data (``inputs``)."""
        if isinstance(info, Capture):  # every capture says where the sensors are (whoever asked for it)
            self.sensor_pose.update({name: f.pose for name, f in info.frames.items()})
        else:
            self.sensor_pose.update({s.sensor: pose_matrix(s.position_m, s.orientation_xyzw) for s in info.sensors})
        self.last_joints = list(info.joints)
        if not self.active or self.awaiting != "capture" or info.capture_id != self.goal_id:
            return
        self.views += 1
        self.last_info = info
        if not self.waits_for_map:
            self.view_captured(self.current, info)
            self._status("running")
            return self._plan()
        self.awaiting = "map"

    def on_map_stats(self, stats: MapStats) -> None:
        if not self.active or self.awaiting != "map" or stats.capture_id != self.goal_id or stats.map_id != self.map_id:
            return
        self.view_captured(self.current, self.last_info)
        self._status("running")
        self._plan()

    # --- the loop -------------------------------------------------------------------------------
    def _begin(self) -> None:
        self.active = True
        self.started_ns = self.now()
        self._status("running")
        first = self.begin()
        if first is not None:
            self._send(first)
        else:
            self._plan()

    def _plan(self) -> None:
        c = self.config
        if self.views >= c.max_views:
            return self._finish(f"budget: {self.views} views")
        if self.attempts >= c.max_attempts:
            return self._finish(f"budget: {self.attempts} goals")
        if (self.now() - self.started_ns) / 1e9 >= c.max_sim_s:
            return self._finish(f"budget: {c.max_sim_s:g} s of sim time")
        view = self.next_view()
        if view is None:
            return self._finish(self.stop_reason)
        self._send(view)

    def _send(self, view: ViewChoice) -> None:
        self.current = view
        self.attempts += 1
        self.goal_id = f"{self.stage}_{self.attempts:04d}"
        if view.frame is None and view.joints is None:  # look from where we are
            self.awaiting = "capture"
            self.publish("capture", CaptureRequest(capture_id=self.goal_id, sensors=view.sensors,
                                                   laser_cross=view.laser_cross, steering=view.steering,
                                                   calibration=view.calibration, survey=view.survey))
            return
        self.awaiting = "result"
        if view.joints is not None:
            self.publish("goal", MoveGoal(goal_id=self.goal_id, joints=[float(v) for v in view.joints],
                                          speed_scale=self.config.speed_scale, avoid_unknown=self.avoid_unknown()))
            return
        self.publish("goal", MoveGoal(goal_id=self.goal_id, frame=view.frame, position_m=tuple(view.position.tolist()),
                                      orientation_xyzw=quat_xyzw(view.rotation), speed_scale=self.config.speed_scale,
                                      avoid_unknown=self.avoid_unknown(), free_roll=view.free_roll))

    def _status(self, state: str, detail: str = "") -> None:
        self.publish("status", StageStatus(stage=self.stage, state=state, views=self.views, attempts=self.attempts,
                                           detail=detail, **self.status_extra()))

    def _finish(self, why: str) -> None:
        self.active, self.finished, self.awaiting = False, True, None
        detail = why or "nothing left to see"
        self.stage_finished(detail)
        self.log(f"stage {self.stage} done after {self.views} views ({self.attempts} goals): {detail}")
        self._status("done", detail)
        if not self.spec_wired("stage"):
            self.done(detail)
