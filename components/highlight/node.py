"""The laser highlight (paper Fig. 2c): the arm points its laser cross-line at each registered defect.

Once the registrar's defect map has come (``defects``) and the sequencer starts the stage, the
defects of the chosen ``kinds`` are visited in a short order (``planning.tour``): the
``laser_cross`` frame ``standoff_m`` off the surface, its beam square onto the defect's registered
position (the surface's normal from the defect map, turned to the robot's side); where that view
is blocked (a corner, the floor) the ``alternatives`` are tried, as the screw check does, each only
when its line of sight passes through no known surface (the segmenter's ``patches``, or the drawn
surfaces of a mission without segmentation). At each
reached view the D415 looks at the cross (the module on for that capture): where it sees it,
against the defect, corrects the aim (``_servo``: visual servoing, the arm's calibration errors
put the beam 2-4 mm off on seed 3) until it is within ``servo_tolerance_mm``. What it is held
against is seen first, the module off: a screw's head (``cross.nearest_head``), an anomaly's
registered cells laid on the frame's own segmentation of it (``mark``: the registrar's masks,
``anomalies``). The last capture
marks the moment the cross is on the defect: the evaluator compares the true laser hit then
(``sim/_truth/captures``, never an input here) with the defect's true position. Publishes its
plan (``plan``: one view per defect, with the defect id, the capture taken there and how far off
the D415 saw the cross).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydantic import Field

from components.arm.kinematics import quat_xyzw
from components.anomalies.edges import EdgeConfig
from components.anomalies.grid import Surface
from components.highlight.cross import find_cross, nearest_head, on_wall, project
from components.highlight.mark import frame_cells, mark
from components.planning.stage import UP, StageConfig, StagePlanner, ViewChoice, look_at
from components.planning.tour import order
from components.robot.origins import Corrected
from schemas.capture import Capture
from schemas.inspection import AnomalyDetections
from schemas.planning import Patch, SurfacePatches, View, ViewPlan
from schemas.registration import Defect, DefectKind, DefectMap
from schemas.robot import MoveResult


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
        sensors: list[str] = Field(["lrf", "d415"], description="captured at each defect: the moment the cross "
                                   "is on it (the D415 sees where the cross really is)")
        servo_steps: int = Field(3, ge=0, description="corrections of the aim from where the D415 sees the cross "
                                 "against the screw head it sees, or (other defects) the registered place "
                                 "(0: aim once, from the arm's belief alone)")
        servo_tolerance_mm: float = Field(0.7, gt=0, description="the cross seen nearer the head than this is on it")
        search_mm: float = Field(8.0, gt=0, description="the head is looked for this far around its registered place")
        head_diameter_mm: float = Field(8.5, gt=0, description="the site's screw heads (the screw CNN's crops assume it)")
        edges: EdgeConfig = Field(default_factory=EdgeConfig, description="an anomaly's segmentation in the "
                                  "frame the cross is held against (the anomaly detector's)")
        mark_reach_mm: float = Field(8.0, gt=0, description="an anomaly's registered cells are moved at most this "
                                     "far to meet the frame's")

    inputs = {**StagePlanner.inputs, "captures": Capture, "defects": DefectMap, "patches": SurfacePatches,
              "anomalies": AnomalyDetections}
    optional_inputs = StagePlanner.optional_inputs | {"patches", "map_info", "map_updates", "map_stats", "anomalies"}
    bundle_sensors = {"captures": frozenset({"lrf", "d415"})}  # the D415's colour shows the cross
    outputs = {**StagePlanner.outputs, "plan": ViewPlan}

    def stage_setup(self) -> None:
        self.defects: list[Defect] = []
        self.corrected: Corrected | None = None  # the registrar's self-calibration of the D415
        self.plan: list[ViewChoice] = []
        self.record: list[View] = []
        self.lengths = (0.0, 0.0)
        self.surfaces: list[Patch] = []
        self.registered: dict[str, tuple[Surface, np.ndarray]] = {}  # anomaly id -> (its surface, its cells)

    def on_anomalies(self, msg: AnomalyDetections) -> None:
        """The registrar's anomaly masks (moved by the robot's self-calibration): what a frame's own
        segmentation is matched against."""
        self.registered = {}
        for k, grid in enumerate(msg.grids):
            surface, labels = Surface.of_grid(grid), msg.mask(k)
            for a in msg.accepted:
                if a.surface == grid.surface:
                    self.registered[a.id] = (surface, labels == a.label)

    def on_patches(self, msg: SurfacePatches) -> None:
        self.surfaces = list(msg.patches)

    def sight_surfaces(self) -> list[Patch]:
        if not self.surfaces:
            self.surfaces = Patch.of_site(self.mission.site)
        return self.surfaces

    def on_defects(self, msg: DefectMap) -> None:
        self.defects = [d for d in msg.defects if d.kind in self.config.kinds]
        self.corrected = Corrected.of(msg.calibration) if msg.calibration is not None and msg.calibration.applied else None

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
            servo = (d.kind == "screw" or d.id in self.registered) and c.servo_steps > 0 and "d415" in c.sensors
            view = ViewChoice(eye, look_at(eye, p), ["d415"] if servo else list(c.sensors), c.frame, f"{d.id} {d.kind}",
                              {"defect": d.id, "kind": d.kind, "index": len(self.record), "option": 0, "target": p,
                               "normal": n, "u": u, "phase": "mark" if servo else "cross"},
                              free_roll=True, laser_cross=not servo and "d415" in c.sensors, steering=True)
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

    def view_captured(self, view: ViewChoice, cap: Capture) -> None:
        r = self.record[view.extra["index"]]
        if view.extra["phase"] == "mark":  # the module off: where the D415 sees the defect; then the module on
            seen = self._head_on_wall(view, cap) if view.extra["kind"] == "screw" else self._anomaly_on_wall(view, cap)
            self.plan.insert(0, ViewChoice(None, None, list(self.config.sensors), None, view.label,
                                           {**view.extra, "phase": "cross", "mark": seen}, laser_cross=True,
                                           steering=True))
            return
        r.status, r.capture_id = "reached", cap.capture_id
        self._servo(view, cap, r)
        self._publish_plan()

    def _head_on_wall(self, view: ViewChoice, cap: Capture) -> np.ndarray | None:
        """Where the D415 sees the screw head nearest its registered place, on the wall's plane."""
        f = cap.get("d415")
        if f is None or f.color is None or f.calibration is None:
            return None
        K, D, target = f.K(), f.distortion(), view.extra["target"]
        expected = project(target, K, D, f.pose)
        if expected is None:
            return None
        mm = K[0, 0] / (1e3 * float((f.pose[:3, :3].T @ (target - f.pose[:3, 3]))[2]))  # pixels per mm there
        head_r = self.config.head_diameter_mm / 2 * mm
        head = nearest_head(f.color_array(), expected, self.config.search_mm * mm, (0.35 * head_r, 1.8 * head_r))
        return on_wall(head, K, D, f.pose, target, view.extra["normal"]) if head is not None else None

    def _anomaly_on_wall(self, view: ViewChoice, cap: Capture) -> np.ndarray | None:
        """Where the D415 sees the anomaly: its registered cells' centroid moved by the shift that
        lays them on this frame's own segmentation (``mark``), in the frame's believed pose."""
        f = cap.get("d415")
        if f is None or f.color is None or f.depth is None or f.calibration is None:
            return None
        surface, cells = self.registered[view.extra["defect"]]
        judged, flagged = frame_cells(f.color_array(), f.depth_array(), f.K(), f.distortion(), f.pose, surface,
                                      self.config.edges)
        found = mark(cells, judged, flagged, surface, self.config.mark_reach_mm)
        return None if found is None else found.point

    def _servo(self, view: ViewChoice, cap: Capture, r: View) -> None:
        """Visual servoing onto a screw: the head as the D415 saw it with the module off
        (``_head_on_wall``) and the cross as it sees it now (``find_cross``), both carried onto
        the wall's plane through the believed pose of the same posture, so that the camera's own
        calibration error moves both alike and drops out of their difference (aiming at where the
        D415 *believes* the head is was worse: its error at the highlight's posture is ~2 mm on
        screws_small). Beyond ``servo_tolerance_mm`` the module is moved by the difference along
        the wall (its pose translated: the spot moves by as much on the plane, whatever the beam's
        angle), the joints solved from the present ones (the same posture, the same calibration
        errors), and the cross looked at again, up to ``servo_steps`` times. An anomaly likewise,
        where the frame with the module off placed it (``_anomaly_on_wall``: its registered cells
        laid on that frame's own segmentation of it; aiming through the calibrated pose left
        the beam 0.7-2.5 mm off the registered place on seed 7). Where nothing placed the defect
        (no head seen, an anomaly the frame could not place, other kinds): the cross is carried
        onto the wall through the D415 pose the registrar's self-calibration gives (the frame the
        defect's registered place is in) and servoed onto that place; without a calibration the
        beam stays where the arm's belief aimed it."""
        c, step = self.config, view.extra.get("servo", 0)
        f = cap.get("d415")
        if f is None or f.color is None or f.calibration is None:
            return
        target, n = view.extra["target"], view.extra["normal"]
        after = f" after {step} corrections" if step else ""
        seen = find_cross(f.color_array())
        spot = on_wall(seen, f.K(), f.distortion(), f.pose, target, n) if seen is not None else None
        if spot is None:
            r.detail = f"{view.label}: the cross not seen{after}"
            return
        screw = view.extra["kind"] == "screw"
        mark, what = view.extra.get("mark"), "the head" if screw else "the anomaly as seen"
        calibrated = self.corrected is not None and self.corrected.frame == "d415_optical" and bool(cap.joints)
        if mark is None and not calibrated:
            what = ("the head not seen; " if screw else "the anomaly not placed; ") if "mark" in view.extra else ""
            r.detail = f"{view.label}: {what}cross seen {1e3 * np.linalg.norm(spot - target):.1f} mm from it"
            return
        if mark is None:  # no head to see: the cross through the calibrated pose, against the registered place
            mark, what = target, "its registered place (calibrated pose)"
            spot = on_wall(seen, f.K(), f.distortion(), self.corrected.correction(cap.joints) @ f.pose, target, n)
            if spot is None:
                r.detail = f"{view.label}: the cross off the wall{after}"
                return
        miss = mark - spot
        miss -= n * float(n @ miss)  # along the wall
        r.detail = f"{view.label}: cross {1e3 * np.linalg.norm(miss):.1f} mm off {what}{after}"
        if 1e3 * np.linalg.norm(miss) <= c.servo_tolerance_mm or step >= c.servo_steps or not cap.joints:
            return
        pose = self.kinematics.fk(np.array(cap.joints), c.frame)
        q = self.joints_near(c.frame, pose.rotation, pose.translation + miss, cap.joints)
        if q is None:
            r.detail += "; the correction not reachable"
            return
        self.plan.insert(0, replace(view, joints=q, extra={**view.extra, "servo": step + 1}))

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
