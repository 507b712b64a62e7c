"""The screw check stage: the laser range finder on each screw the detector accepted.

After the scan (the sequencer starts it), for each accepted screw in a short order (``tour``) the
arm puts ``lrf_0``'s beam square onto the head from ``standoff_m``, then ``beside_m`` to either
side of it along the wall, or up and down it where a side reading would come near another surface
(``laser``: the protrusion and the state); the head is read at its centre and, from the same
posture, ``head_spread_mm`` to each side of it in both directions along the wall, and the reading
standing out is the head's (one beam can miss it); where the square view cannot be
taken (an inside corner, the floor below), the beam comes from the side or from above. The wall's normal and its
along-axis come from the chosen patch nearest the screw (the segmenter's), or from the drawn
surface (``site.nominal_surfaces``) in a mission without segmentation. A screw whose readings are missing (no
return, a view not reached) keeps the state ``unknown`` with the reason logged. Publishes the
checked detections (``screws``, states and protrusions filled) and its plan of views.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydantic import Field

from components.arm.kinematics import quat_xyzw
from components.planning.stage import StageConfig, StagePlanner, ViewChoice, look_at
from components.planning.tour import order
from components.screws.laser import beam_point, standing_out, state
from schemas.capture import Capture
from schemas.header import Header
from schemas.inspection import ScrewDetection, ScrewDetections
from schemas.planning import Patch, SurfacePatches, View, ViewPlan
from schemas.robot import MoveResult

BOARD = ("left", "right")  # the board readings, beside_m along the beside axis either way
AROUND = ("head+a", "head-a", "head+c", "head-c")  # head_spread_mm along (a) and across (c) that axis


class ScrewChecker(StagePlanner):
    stage = "screws"
    waits_for_map = False

    class Config(StageConfig):
        frame: str = Field("lrf_0", description="the finder whose beam goes on the screw")
        standoff_m: float = Field(0.25, gt=0.06, lt=1.9, description="finder to wall")
        alternatives: list[tuple[float, float, float]] = Field(
            [(0.25, 0.0, 25.0), (0.25, 25.0, 0.0), (0.25, -25.0, 0.0), (0.4, 30.0, 0.0), (0.4, -30.0, 0.0),
             (0.4, 0.0, 30.0), (0.25, 25.0, 25.0), (0.25, -25.0, 25.0), (0.4, 40.0, 0.0), (0.4, -40.0, 0.0),
             (0.4, 50.0, 0.0), (0.4, -50.0, 0.0)],
            description="when the square view cannot be taken (an inside corner, the floor): (standoff m, "
                        "yaw deg about the vertical, pitch deg from above), tried in turn; the wide yaws "
                        "are for a screw a few cm from an inside corner, where the kit would touch the "
                        "other wall (the map's 5 cm voxels and the arm's clearance put it ~8 cm nearer)")
        beside_m: float = Field(0.015, gt=0.006, description="the board readings, this far to each side")
        head_spread_mm: float = Field(2.5, ge=0, lt=5, description="the head read also this far from its "
                                      "detected centre, along the wall both ways (0: the centre alone, "
                                      "the paper's one reading); the reading standing out is the head's")
        head_apart_mm: float = Field(0.5, gt=0, description="a reading around the head counts as standing out "
                                     "when it differs from the centre's by more (2 σ of two readings' noise)")
        corner_clearance_m: float = Field(0.03, ge=0, description="a board reading nearer another surface than "
                                          "this (an inside corner) is taken up and down the wall instead; the "
                                          "segmenter's planes come from the fine map's 2 cm voxels and can stand "
                                          "that far off the real wall (seed 7's wall_b: 15 mm)")
        wall_ambiguity_m: float = Field(0.015, ge=0, description="planes this much farther from a screw than the "
                                        "nearest may be its wall too (then the one facing its cameras is): "
                                        "the fine map's planes stand up to 15 mm off the real walls")
        loose_mm: float = Field(1.5, gt=0, description="protruding more: loose")
        recessed_mm: float = Field(-0.6, lt=0, description="sunk deeper (negative): recessed")
        max_views: int = Field(600, ge=1)

    inputs = {**StagePlanner.inputs, "captures": Capture, "detections": ScrewDetections, "patches": SurfacePatches}
    optional_inputs = StagePlanner.optional_inputs | {"patches", "map_info", "map_updates", "map_stats"}
    bundle_sensors = {"captures": frozenset({"lrf"})}  # the ranges; the cameras' frames only for their poses
    outputs = {**StagePlanner.outputs, "plan": ViewPlan, "screws": ScrewDetections}

    def stage_setup(self) -> None:
        self.detections: ScrewDetections | None = None
        self.patches: list[Patch] = []
        self.all_patches: list[Patch] = []
        self.plan: list[ViewChoice] = []
        self.record: list[View] = []
        self.readings: dict[tuple[str, str], np.ndarray] = {}
        self.at_head: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # the finder's pose and the joints there
        self.checked: list[ScrewDetection] = []
        self.lengths = (0.0, 0.0)

    def on_detections(self, msg: ScrewDetections) -> None:
        if self.finished:
            return
        self.detections = msg
        if self.active:  # the detector's last frames may come after the stage began: check them too
            self._add(msg.accepted)
            if self.awaiting is None and self.plan:
                self._plan()

    def on_patches(self, msg: SurfacePatches) -> None:
        chosen = set(msg.chosen)
        self.patches = [p for p in msg.patches if p.id in chosen] or list(msg.patches)
        self.all_patches = list(msg.patches)

    def _known_patches(self) -> list[Patch]:
        """The chosen patches, or without a segmenter the drawn surfaces."""
        if not self.patches:
            self.patches = Patch.of_site(self.mission.site)
        return self.patches

    def _wall_at(self, screw: ScrewDetection) -> Patch | None:
        """The known patch the screw is on: the nearest plane, unless another is within
        ``wall_ambiguity_m`` as near — then, of those, the one facing the cameras that saw it
        (``seen_from``). Near an inside corner the nearest plane is a coin flip: the fine map's
        planes stand up to 15 mm off the real walls, and a screw 15 mm from the corner is that near
        both (seeds 7 and 11's screw_24 / _23 on wall_b, 12.8 / 13.8 mm and 13.3 / 14.2 mm from the
        two planes, were read along wall_a's normal, grazing their own wall: loose). Facing alone
        is no better: seen at 45° from both sides, seed 13's screw_18, 5 mm from wall_a's plane and
        27 mm from wall_b's, faced wall_b's normal a little more (recessed, -9 mm)."""
        walls = self._known_patches()
        if not walls:
            return None
        p = np.array(screw.position_m)
        off = np.array([abs(float(np.dot(pa.normal, p) + pa.d)) for pa in walls])
        near = [pa for pa, o in zip(walls, off) if o <= off.min() + self.config.wall_ambiguity_m]
        if screw.seen_from is None or len(near) == 1:
            return walls[int(np.argmin(off))]
        return max(near, key=lambda pa: abs(float(np.dot(pa.normal, screw.seen_from))))

    def begin(self) -> ViewChoice | None:
        self._add(self.detections.accepted if self.detections else [])
        return None

    def _add(self, screws: list[ScrewDetection]) -> None:
        """Three laser views for each screw not planned yet, the screws in a short order."""
        known = {s.id for s in self.checked}
        new = [s.model_copy() for s in screws if s.id not in known]
        if not new:
            return
        first = len(self.checked)
        self.checked += new
        c = self.config
        start = self.sensor_pose.get(c.frame, np.eye(4))[:3, 3]
        seq, length, greedy = order(np.array([s.position_m for s in new]), start)
        self.lengths = (self.lengths[0] + length, self.lengths[1] + greedy)
        for k in seq:
            i = first + k
            wall = self._wall_at(self.checked[i])
            if wall is None:
                self.log(f"{self.checked[i].id}: no wall to measure against", "warning")
                continue
            self.plan += self._views(i, wall)
        self.log(f"{len(new)} screws to check ({len(self.checked)} in all), {len(self.plan)} laser views to go")
        self._publish_plan()

    def spots(self, n: np.ndarray, beside: np.ndarray) -> dict[str, np.ndarray]:
        """Where the beam goes, relative to the head: its centre, around it, then the board."""
        c = self.config
        across = np.cross(n, beside)
        spread = 1e-3 * c.head_spread_mm
        around = dict(zip(AROUND, (spread * beside, -spread * beside, spread * across, -spread * across)))
        return {"head": np.zeros(3), **(around if spread > 0 else {}),
                "left": -c.beside_m * beside, "right": c.beside_m * beside}

    def _views(self, i: int, wall: Patch) -> list[ViewChoice]:
        """The beam square onto screw ``i``'s head, around it, and beside it (``spots``)."""
        c = self.config
        head = np.array(self.checked[i].position_m)
        n, beside = np.array(wall.normal), self._beside_axis(head, wall)
        views = []
        for side, offset in self.spots(n, beside).items():
            target = head + offset
            eye = target + c.standoff_m * n
            # "u": the wall's own horizontal axis, which the oblique alternatives turn towards (yaw along
            # the wall, pitch up it) whichever way the board readings go (seed 7's loose screw_20, by the
            # inside corner, read up and down: with "u" vertical its side views were never tried)
            view = ViewChoice(eye, look_at(eye, target), ["lrf"], c.frame, f"{self.checked[i].id} {side}",
                              {"screw": i, "side": side, "index": len(self.record), "option": 0,
                               "target": target, "normal": n, "u": np.array(wall.axis_u), "beside": beside,
                               "offset": offset},
                              free_roll=True)
            views.append(view)
            self.record.append(View(id=f"screws_{len(self.record):03d}", frame=c.frame,
                                    position_m=tuple(eye.tolist()), orientation_xyzw=quat_xyzw(view.rotation),
                                    status="planned", detail=view.label))
        return views

    def _beside_axis(self, head: np.ndarray, wall: Patch) -> np.ndarray:
        """Along the wall (its u) unless a board reading there comes within ``corner_clearance_m`` of
        another surface: seed 3's screw_22 and _23, 14 mm from the inside corner, read recessed with
        one reading on the corner; seed 7's screw_18, 14 mm from it too, read -1.06 mm (truth +0.3)
        with one reading on the other wall, which its patch put 15 mm farther than it is. Then
        whichever of u and v (up the wall) keeps its readings farther from the other surfaces
        (coplanar pieces of the same wall, and faces turned away from its side, do not count)."""
        c = self.config
        n = np.array(wall.normal)
        # other surfaces the beam could meet from the wall's side: not coplanar pieces of it, nor
        # faces turned away from that side (seed 7's patch of wall_b's back, 14 deg askew, passed
        # within 1 mm of the up-and-down readings and kept them across the corner)
        others = [p for p in self.sight_surfaces()
                  if p.id != wall.id and -0.1 < float(np.dot(p.normal, n)) < 0.94]
        axes = [np.array(wall.axis_u), np.array(wall.axis_v)]
        if not others:
            return axes[0]

        def clearance(axis: np.ndarray) -> float:
            readings = head + np.outer([-1.0, 1.0], c.beside_m * axis)
            return min(float(p.distance_m(readings).min()) for p in others)

        along = clearance(axes[0])
        if along >= c.corner_clearance_m:
            return axes[0]
        return axes[1] if clearance(axes[1]) > along else axes[0]

    def next_view(self) -> ViewChoice | None:
        while self.plan:
            view = self.plan.pop(0)
            if view.extra["side"] in AROUND and (view.extra["screw"], "head") not in self.readings:
                r = self.record[view.extra["index"]]  # around a head whose centre was never read
                r.status, r.detail = "skipped", f"{view.label}: the head's centre was not read"
                continue
            return self._beside_the_head(view)
        self.stop_reason = f"{sum(s.state != 'unknown' for s in self.checked)} of {len(self.checked)} screws checked"
        return None

    def view_captured(self, view: ViewChoice, cap: Capture) -> None:
        frame = cap.get("lrf")
        point = beam_point(frame.ranges, self.config.frame) if frame is not None and frame.ranges else None
        self.record[view.extra["index"]].status = "reached" if point is not None else "skipped"
        if point is None:
            self.record[view.extra["index"]].detail = "no laser return"
        else:
            self.readings[(view.extra["screw"], view.extra["side"])] = point
            if view.extra["side"] == "head" and frame.frame_id == self.config.frame and cap.joints:
                self.at_head[view.extra["screw"]] = (np.array(frame.pose), np.array(cap.joints))
            self._judge(view.extra["screw"])
        self._publish_plan()

    def _beside_the_head(self, view: ViewChoice) -> ViewChoice:
        """A reading around or beside a head that was read: the beam moved along the wall from where
        it was on the head, the arm's joints solved from the head's (the same posture, all but a
        centimetre or two: a reading from another posture differs by its calibration errors, up to
        0.8 mm on seed 7, more than the noise). Otherwise, or if that fails, the view as planned."""
        at = self.at_head.get(view.extra["screw"])
        if view.extra["side"] == "head" or view.extra["option"] or at is None:
            return view
        pose, joints = at
        position = pose[:3, 3] + view.extra["offset"]
        q = self.joints_near(self.config.frame, pose[:3, :3], position, joints)
        return replace(view, joints=q) if q is not None else view

    def view_failed(self, view: ViewChoice, result: MoveResult) -> None:
        """Try the beam from the next of the ``alternatives`` (the same spot); skip when none is left.
        A reading around the head is not worth the detours: the centre's stands without it."""
        alternative = None if view.extra["side"] in AROUND else self.oblique_alternative(view)
        if alternative is not None:
            self.plan.insert(0, alternative)
            return
        r = self.record[view.extra["index"]]
        r.status, r.detail = "skipped", f"{result.status}: {result.detail[:80]}"
        self._publish_plan()

    def sight_surfaces(self) -> list[Patch]:
        return self.all_patches or self._known_patches()

    def _judge(self, i: int) -> None:
        """Once the board is read both sides (its views come last of a screw's), from the head
        readings there are (the centre's, and those around it not skipped)."""
        board = [self.readings.get((i, side)) for side in BOARD]
        centre = self.readings.get((i, "head"))
        if centre is None or any(b is None for b in board):
            return
        names = ["centre"] + [a for a in AROUND if (i, a) in self.readings]
        heads = [centre] + [self.readings[(i, a)] for a in names[1:]]
        s = self.checked[i]
        wall = self._wall_at(s)
        k, p = standing_out(heads, board, np.array(wall.normal), self.config.head_apart_mm)
        self.checked[i] = s.model_copy(update={"protrusion_mm": p, "state": state(p, self.config.loose_mm,
                                                                                  self.config.recessed_mm),
                                               "laser_head_m": tuple(float(v) for v in heads[k])})
        self.log(f"{s.id}: {p:+.2f} mm -> {self.checked[i].state}"
                 + (f" (of {len(heads)} head readings, the {names[k]})"
                    if len(heads) > 1 else ""))
        self.publish("screws", ScrewDetections(header=Header(stamp_ns=self.now(), frame_id="world"),
                                               screws=self.checked, frames=self.detections.frames,
                                               threshold=self.detections.threshold))

    def _publish_plan(self) -> None:
        self.publish("plan", ViewPlan(stage="screws", views=self.record, path_length_m=self.lengths[0],
                                      greedy_length_m=self.lengths[1]))

    def status_extra(self) -> dict:
        done = sum(s.state != "unknown" for s in self.checked)
        return {"coverage": done / len(self.checked) if self.checked else None}
