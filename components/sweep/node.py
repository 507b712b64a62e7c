"""A fixed inspection sweep, planned from the walls as drawn: the walking skeleton that the
planners of later issues replace.

It knows only the mission's ``site:`` (the nominal, as-designed wall faces: flat, square, no
defects), never the simulated truth. One overview capture with the exploration camera, then a grid
of views of each nominal face with the inspection camera and the laser range finders, each at
``standoff_m`` in front of it, looking square at it. Each view is a :class:`MoveGoal` for the
D415's optical frame; a capture is asked for once the arm has reached it. Done after the last view.
With a sequencer it is the ``scan`` stage: it starts on the command and reports its end.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from components.arm.kinematics import quat_xyzw
from components.survey.views import survey_poses
from runtime.node import Node, NodeConfig
from schemas.planning import Stage, StageCommand, StageStatus
from schemas.robot import CaptureInfo, CaptureRequest, MoveGoal, MoveResult


def look_at_face(face, s: float, t: float, standoff_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose (optical: z into the face, x along it, y down) ``standoff_m`` off face point (s, t)."""
    target = face.origin + s * face.e_s + t * face.e_t
    rotation = np.column_stack([face.e_s, -face.e_t, -face.normal])
    return target + standoff_m * face.normal, rotation


class Sweep(Node):
    class Config(NodeConfig):
        standoff_m: float = Field(0.5, gt=0.2, lt=2.0, description="D415 distance from the wall")
        overview_standoff_m: float = Field(1.6, gt=0.5)
        rows: int = Field(3, ge=1, le=10)
        columns_per_metre: float = Field(2.0, gt=0)
        speed_scale: float = Field(0.6, gt=0, le=1)
        faces: list[str] | None = Field(None, description="sweep only these nominal surfaces (default: all)")
        overview: bool = Field(True, description="start with one exploration-camera view of the first face")
        rows_span_m: tuple[float, float] | None = Field(None, description="the rows' centres from this height on "
                                                          "the face to that (default: rows evenly over the face)")
        stage: Stage = Field("scan", description="the sequencer's stage it is (close_scan: the anomalies' pass)")
        survey_views: list[tuple[float, float, float, float]] = Field(
            [], description="after the overview, every control point of the site looked at from each of these "
            "(along x, towards the track, up: m; roll: deg; components.survey.views)")

    inputs = {"result": MoveResult, "captures": CaptureInfo, "stage": StageCommand}
    optional_inputs = frozenset({"stage"})  # wired: a sequencer's stage (config.stage), with its status at the end
    outputs = {"goal": MoveGoal, "capture": CaptureRequest, "status": StageStatus}

    def setup(self) -> None:
        site = self.mission.site
        if site is None or not site.nominal_surfaces:
            raise ValueError("the sweep plans from the site's nominal_surfaces: the mission has none (site:)")
        faces = [f for f in site.nominal_surfaces if self.config.faces is None or f.id in self.config.faces]
        if not faces:
            raise ValueError(f"the sweep's faces {self.config.faces} are not among the site's nominal surfaces "
                             f"{[f.id for f in site.nominal_surfaces]}")
        self.views = self._plan(faces)
        self.started = False
        self.index = -1
        self.failed: list[str] = []

    def _plan(self, faces) -> list[dict]:
        views = []
        a = faces[0]
        if self.config.overview:
            pos, rot = look_at_face(a, a.length_m / 2, a.height_m / 2, self.config.overview_standoff_m)
            views.append({"id": "overview", "frame": "kinect_optical", "pos": pos, "rot": rot, "sensors": ["kinect"]})
        for k, (label, pos, rot) in enumerate(survey_poses(self.mission.site.control_points, self.config.survey_views)):
            views.append({"id": f"survey_{k:02d}", "frame": "d415_optical", "pos": pos, "rot": rot,
                          "sensors": ["d415"], "survey": True})
        for face in faces:
            cols = max(1, int(round(face.length_m * self.config.columns_per_metre)))
            for j in range(self.config.rows):
                t = self._row_height(face, j)
                order = range(cols) if j % 2 == 0 else reversed(range(cols))  # serpentine
                for i in order:
                    s = face.length_m * (i + 0.5) / cols
                    pos, rot = look_at_face(face, s, t, self.config.standoff_m)
                    views.append({"id": f"{face.id}_r{j}c{i}", "frame": "d415_optical", "pos": pos, "rot": rot,
                                  "sensors": ["d415", "lrf"]})
        return views

    def _row_height(self, face, j: int) -> float:
        rows, span = self.config.rows, self.config.rows_span_m
        if span is None:
            return face.height_m * (j + 0.5) / rows
        return span[0] + (span[1] - span[0]) * (j / (rows - 1) if rows > 1 else 0.5)

    def on_start(self) -> None:
        if not self.mission.node(self.name).sources("stage"):
            self.started = True
            self._next()

    def on_stage(self, cmd: StageCommand) -> None:
        if cmd.stage == self.config.stage and cmd.command == "start" and not self.started:
            self.started = True
            self._next()

    def _next(self) -> None:
        self.index += 1
        if self.index >= len(self.views):
            detail = f"{len(self.views) - len(self.failed)}/{len(self.views)} views captured"
            if self.failed:
                detail += f"; failed: {', '.join(self.failed)}"
            self.log(f"sweep finished: {detail}")
            self.publish("status", StageStatus(stage=self.config.stage, state="done", views=len(self.views) - len(self.failed),
                                               attempts=len(self.views), detail=detail))
            if not self.mission.node(self.name).sources("stage"):
                self.done(detail)
            return
        v = self.views[self.index]
        self.publish("goal", MoveGoal(goal_id=v["id"], frame=v["frame"], position_m=tuple(v["pos"].tolist()),
                                      orientation_xyzw=quat_xyzw(v["rot"]), speed_scale=self.config.speed_scale))

    def on_result(self, msg: MoveResult) -> None:
        if self.index < 0 or self.index >= len(self.views) or msg.goal_id != self.views[self.index]["id"]:
            return
        if not msg.ok:
            self.failed.append(f"{msg.goal_id} ({msg.status})")
            return self._next()
        v = self.views[self.index]
        self.publish("capture", CaptureRequest(capture_id=v["id"], sensors=v["sensors"], survey=v.get("survey", False)))

    def on_captures(self, msg: CaptureInfo) -> None:
        if self.index < len(self.views) and msg.capture_id == self.views[self.index]["id"]:
            self._next()
