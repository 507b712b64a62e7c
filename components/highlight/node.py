"""The laser highlight (paper Fig. 2c): the arm points its laser cross-line at each registered defect.

Once the registrar's defect map has come (``defects``) and the sequencer starts the stage, the
defects of the chosen ``kinds`` are visited in a short order (``planning.tour``): the
``laser_cross`` frame ``standoff_m`` off the surface, its beam square onto the defect's registered
position (the surface's normal from the defect map, turned to the robot's side); where that view
is blocked (a corner, the floor) the ``alternatives`` are tried, as the screw check does, each only
when its line of sight passes through no known surface (the segmenter's ``patches``, or the drawn
surfaces of a mission without segmentation). At each
reached view a capture of the finders marks the moment the cross is on the defect: the evaluator
compares the true laser hit then (``sim/_truth/laser_hit``, never an input here) with the defect's
true position. Publishes its plan (``plan``: one view per defect, with the defect id and the
capture taken there).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from components.arm.kinematics import quat_xyzw
from components.planning.stage import UP, StageConfig, StagePlanner, ViewChoice, look_at
from components.planning.tour import order
from schemas.planning import Patch, SurfacePatches, View, ViewPlan
from schemas.registration import Defect, DefectKind, DefectMap
from schemas.robot import CaptureInfo, MoveResult


class Highlighter(StagePlanner):
    stage = "highlight"
    waits_for_map = False

    class Config(StageConfig):
        frame: str = Field("laser_cross", description="the frame whose beam goes on the defect")
        standoff_m: float = Field(0.35, gt=0.06, lt=1.9, description="laser module to the wall")
        kinds: list[DefectKind] = Field(["screw", "crack", "discoloration", "not_flat", "volumetric"])
        alternatives: list[tuple[float, float, float]] = Field(
            [(0.35, 25.0, 0.0), (0.35, -25.0, 0.0), (0.35, 0.0, 25.0), (0.5, 40.0, 0.0), (0.5, -40.0, 0.0),
             (0.5, 0.0, 35.0)], description="(standoff m, yaw deg, pitch deg) tried in turn when the square view fails")
        sensors: list[str] = Field(["lrf"], description="captured at each defect: the moment the cross is on it")

    inputs = {**StagePlanner.inputs, "defects": DefectMap, "patches": SurfacePatches}
    optional_inputs = StagePlanner.optional_inputs | {"patches", "map_info", "map_updates", "map_stats"}
    outputs = {**StagePlanner.outputs, "plan": ViewPlan}

    def stage_setup(self) -> None:
        self.defects: list[Defect] = []
        self.plan: list[ViewChoice] = []
        self.record: list[View] = []
        self.lengths = (0.0, 0.0)
        self.surfaces: list[Patch] = []

    def on_patches(self, msg: SurfacePatches) -> None:
        self.surfaces = list(msg.patches)

    def sight_surfaces(self) -> list[Patch]:
        if not self.surfaces:
            self.surfaces = Patch.of_site(self.mission.site)
        return self.surfaces

    def on_defects(self, msg: DefectMap) -> None:
        self.defects = [d for d in msg.defects if d.kind in self.config.kinds]

    def begin(self) -> ViewChoice | None:
        c = self.config
        if not self.defects:
            self.stop_reason = "no defects to highlight"
            return None
        known = self.sensor_pose.get(c.frame, self.sensor_pose.get("d415"))
        start = known[:3, 3] if known is not None else np.zeros(3)  # the sensors are on the open side
        seq, length, greedy = order(np.array([d.position_m for d in self.defects]), start)
        self.lengths = (length, greedy)
        for k in seq:
            d = self.defects[k]
            p = np.array(d.position_m)
            n = np.array(d.normal) if d.normal is not None else start - p
            n = n / np.linalg.norm(n)
            if n @ (start - p) < 0:  # the normal towards the robot's side of the wall
                n = -n
            u = np.cross(UP, n) if abs(n @ UP) < 0.9 else np.array([1.0, 0.0, 0.0])
            u /= np.linalg.norm(u)
            eye = p + c.standoff_m * n
            view = ViewChoice(eye, look_at(eye, p), list(c.sensors), c.frame, f"{d.id} {d.kind}",
                              {"defect": d.id, "index": len(self.record), "option": 0, "target": p, "normal": n, "u": u},
                              free_roll=True)
            self.plan.append(view)
            self.record.append(View(id=f"highlight_{len(self.record):03d}", frame=c.frame, position_m=tuple(eye.tolist()),
                                    orientation_xyzw=quat_xyzw(view.rotation), status="planned", detail=view.label,
                                    target=d.id))
        self.log(f"{len(self.plan)} defects to highlight")
        self._publish_plan()
        return None

    def next_view(self) -> ViewChoice | None:
        if self.plan:
            return self.plan.pop(0)
        reached = sum(v.status == "reached" for v in self.record)
        self.stop_reason = getattr(self, "stop_reason", "") or f"{reached} of {len(self.record)} defects highlighted"
        return None

    def view_captured(self, view: ViewChoice, cap: CaptureInfo) -> None:
        r = self.record[view.extra["index"]]
        r.status, r.capture_id = "reached", cap.capture_id
        self._publish_plan()

    def view_failed(self, view: ViewChoice, result: MoveResult) -> None:
        alternative = self.oblique_alternative(view)
        if alternative is not None:
            self.plan.insert(0, alternative)
            return
        r = self.record[view.extra["index"]]
        r.status, r.detail = "skipped", f"{result.status}: {result.detail[:80]}"
        self._publish_plan()

    def _publish_plan(self) -> None:
        self.publish("plan", ViewPlan(stage="highlight", views=self.record, path_length_m=self.lengths[0],
                                      greedy_length_m=self.lengths[1]))

    def status_extra(self) -> dict:
        done = sum(v.status == "reached" for v in self.record)
        return {"coverage": done / len(self.record) if self.record else None}
