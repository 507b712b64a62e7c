"""Stage 1, exploration: frontier-based, to the paper's rule (Sec. II-A).

The robot does not know the site. It looks from where it stands, then repeatedly: takes the
frontier cells (free voxels next to unknown ones, kept incrementally: ``mapping.frontiers``),
clusters them, scores candidate cells of every cluster with the paper's information gain
    I_f = (N0 / N) / |P_f - P0|
(unknown share of a sphere of radius R around the cell, over its distance from the sensor), moves
the sensor ``step_m`` (paper: 30 mm) towards the best and looks at it (the arm controller finds an
IK solution that is collision-free against the map, the unknown treated as occupied). A frontier
it cannot look at from here is set aside until the sensor has moved on (``retry_after_m``); when the
arm says the failure is ``lasting`` (no IK, its own body, the site's floor or bounds), it stays set
aside whenever the sensor is back there. A travel posture that fails for good at a track position
is not taken there again; the sensor steps towards the frontier instead (seed 3 had spent 33 goals
on the travel to the track's end, whose posture reaches past the site). The stage ends when no
frontier is left that it can look at, or on its budget.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from components.mapping.frontiers import FrontierMap, clusters, information_gain
from components.planning.stage import StageConfig, StagePlanner, ViewChoice, look_at
from schemas.header import Header
from schemas.map import voxel_cloud
from schemas.robot import MoveResult
from schemas.sensors import PointCloud

SENSOR_FRAME = "kinect_optical"


class Explorer(StagePlanner):
    stage = "explore"

    class Config(StageConfig):
        step_m: float = Field(0.03, gt=0, description="how far the sensor moves towards the chosen frontier")
        view_range_m: float = Field(3.5, gt=0, description="a frontier farther than this cannot be resolved by "
                                    "looking: the sensor approaches it instead")
        travel_posture: list[float] | None = Field(None, min_length=6, max_length=6, description="arm joints "
                                                   "(1-6) to carry the sensor along the track to a frontier beyond "
                                                   "view_range_m; None: step towards it like the others")
        gain_radius_m: float = Field(0.5, gt=0, description="R: the sphere whose unknown share is N0/N")
        min_cluster_voxels: int = Field(20, ge=1, description="smaller frontier clusters are noise")
        patience_views: int = Field(30, ge=1, description="stop when the last this many views together made "
                                    "less than min_gain of the space known")
        min_gain: float = Field(0.002, ge=0)
        candidates_per_cluster: int = Field(8, ge=1)
        retry_after_m: float = Field(0.4, gt=0, description="a frontier set aside is tried again once the "
                                     "sensor has moved this far")
        set_aside_radius_m: float = Field(0.25, gt=0, description="with a frontier it cannot look at, its "
                                          "neighbours within this are set aside too")
        max_views: int = Field(150, ge=1)

    outputs = {**StagePlanner.outputs, "frontiers": PointCloud, "target": PointCloud}

    def stage_setup(self) -> None:
        self.frontiers: FrontierMap | None = None
        self.aside: list[tuple[np.ndarray, np.ndarray]] = []  # (cells' centres, sensor position then)
        self.futile: list[tuple[np.ndarray, np.ndarray]] = []  # the same, for lasting failures: kept
        self.no_travel: list[float] = []  # track positions the travel posture cannot be taken at
        self.seen_in_vain: list[np.ndarray] = []  # targets looked at that stayed frontiers: unobservable
        self.known_history: list[float] = []

    def map_ready(self) -> None:
        self.frontiers = FrontierMap(self.replica.spec)

    def map_changed(self, changed: np.ndarray, state_changed: np.ndarray) -> None:
        if self.frontiers is not None:
            self.frontiers.update(self.replica.grid.state(), state_changed)

    def avoid_unknown(self) -> bool:
        return True

    def begin(self) -> ViewChoice:
        return ViewChoice(None, None, ["kinect"], None, "look around first")

    def _sensor_position(self) -> np.ndarray | None:
        T = self.sensor_pose.get("kinect")
        return None if T is None else T[:3, 3]

    def next_view(self) -> ViewChoice | None:
        p0 = self._sensor_position()
        if self.frontiers is None or p0 is None:
            return None
        known = self.status_extra()["known_fraction"]
        self.known_history.append(known)
        k = self.config.patience_views
        if len(self.known_history) > k and known - self.known_history[-1 - k] < self.config.min_gain:
            self.stop_reason = f"the last {k} views made {known - self.known_history[-1 - k]:.2%} more known"
            return None
        spec, state = self.replica.spec, self.replica.grid.state()
        cells = self.frontiers.cells
        header = Header(stamp_ns=self.now(), frame_id="world")
        self.publish("frontiers", voxel_cloud(spec.centers(cells), header=header))
        found = clusters(spec, cells, self.config.min_cluster_voxels)
        self.n_clusters = len(found)
        candidates = []
        for cl in found:
            k = min(self.config.candidates_per_cluster, len(cl.cells))
            picks = cl.cells[np.linspace(0, len(cl.cells) - 1, k).round().astype(int)]
            candidates.append(np.unique(np.concatenate([[cl.representative], picks])))
        if not candidates:
            return None
        cand = np.concatenate(candidates)
        centres = spec.centers(cand)
        aside = self.set_aside(p0)
        if len(aside):
            near = np.min(np.linalg.norm(centres[:, None] - aside[None], axis=2), axis=1)
            keep = near > self.config.set_aside_radius_m
            cand, centres = cand[keep], centres[keep]
        if not len(cand):
            return None
        gain = information_gain(spec, state, cand, p0, self.config.gain_radius_m)
        c = self.config
        best = int(np.lexsort((cand, -gain))[0])  # highest gain, ties by cell index
        target = centres[best]
        self.publish("target", voxel_cloud(target[None], header=header))
        direction = target - p0
        dist = float(np.linalg.norm(direction))
        travel = self.travel(target, dist)
        if travel is not None:  # too far to resolve by looking: ride the track there, arm in its travel posture
            return travel
        step = min(c.step_m, max(dist - 0.5, 0.0))  # not closer than the Kinect's 0.5 m minimum
        eye = p0 + (direction / dist) * step if dist > 1e-9 else p0
        return ViewChoice(eye, look_at(eye, target), ["kinect"], SENSOR_FRAME, f"frontier {int(cand[best])}",
                          {"target": target, "gain": float(gain[best]), "far": dist > c.view_range_m}, free_roll=True)

    def travel(self, target: np.ndarray, dist: float) -> ViewChoice | None:
        """The ride along the track towards a frontier farther than ``view_range_m``; None: step
        towards it instead (no travel posture; already as near as the track goes, so a travel would
        not move; or the travel posture failed for good at that track position)."""
        c = self.config
        if dist <= c.view_range_m or c.travel_posture is None:
            return None
        x = float(np.clip(target[0], 0.0, self.mission.site.track.length_m))
        arrived = bool(self.last_joints) and abs(x - self.last_joints[0]) < c.step_m
        if arrived or any(abs(x - bad) < c.step_m for bad in self.no_travel):
            return None
        return ViewChoice(None, None, ["kinect"], None, f"travel to x={x:.2f}", {"target": target},
                          joints=np.array([x, *c.travel_posture]))

    def view_captured(self, view: ViewChoice, info) -> None:
        """Looked straight at it, and it is still a frontier: whatever is unknown there cannot be seen."""
        if view.frame is None or view.position is None:
            return
        cell = self.replica.spec.flat_of_points(view.extra["target"][None])
        in_range = np.linalg.norm(view.extra["target"] - view.position) <= self.config.view_range_m
        # out of range, looked at from as near as the track goes: no nearer look will come either
        if len(cell) and self.frontiers.mask[cell[0]] and (in_range or view.extra.get("far")):
            self.seen_in_vain.append(view.extra["target"])

    def set_aside(self, p0: np.ndarray) -> np.ndarray:
        """Targets not to look at from ``p0``, (k, 3): those seen in vain; those that failed from
        near here (a failure that depends on the map is forgotten once the sensor has moved on,
        since it will come back with more of the map known; a lasting one is kept)."""
        near = self.config.retry_after_m
        self.aside = [(c, at) for c, at in self.aside if np.linalg.norm(p0 - at) < near]
        rows = [c[None] for c in self.seen_in_vain] + [c for c, _ in self.aside]
        rows += [c for c, at in self.futile if np.linalg.norm(p0 - at) < near]
        return np.vstack(rows) if rows else np.zeros((0, 3))

    def view_failed(self, view: ViewChoice, result: MoveResult) -> None:
        if view.joints is not None and result.lasting:  # the travel posture itself, wherever the sensor is
            self.no_travel.append(float(view.joints[0]))
            return
        if "target" in view.extra:
            (self.futile if result.lasting else self.aside).append((view.extra["target"][None],
                                                                    self._sensor_position()))

    def status_extra(self) -> dict:
        if self.frontiers is None:
            return {}
        counts = self.replica.grid.counts()
        total = sum(counts.values())
        return {"frontiers": int(self.frontiers.mask.sum()), "clusters": getattr(self, "n_clusters", None),
                "known_fraction": (counts["free"] + counts["occupied"]) / total}
