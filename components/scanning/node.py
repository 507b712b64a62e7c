"""Stage 3, the local scanning path: every chosen patch seen square at the inspection standoff.

The viewpoints tile each chosen patch (``viewpoints``) with the set overlap; the ones the robot can
take (IK, collisions against itself, the site and the map) are ordered to a short path
(``planning.tour``: fast-tsp exact up to 20 views, else a deterministic 2-opt / Or-opt; the greedy
order's length is reported beside it). Online re-planning: before each move the next view is
checked against the latest map; a view that would collide is moved back (``backoff_m``, up to
``backoff_tries`` times), tilted or turned about the spot it looks at, and otherwise skipped, with
its reason in the plan. Each reached view triggers the D415 and the laser range finders.

Then the scan checks itself against what it measured (``gaps``): the mapper's dense cloud is
binned onto each patch, and the cells still without points (behind an obstacle, beside a skipped
view, in a corner) get views aimed at them past what the map says is in the way, up to
``gap_rounds`` rounds of at most ``max_gap_views``.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydantic import Field

from components.arm.kinematics import quat_xyzw
from components.arm.map_collision import MapCollision
from components.mapping.replica import MapReplica
from components.planning.reach import Reachability
from components.planning.stage import StageConfig, StagePlanner, ViewChoice
from components.planning.tour import order
from components.scanning.gaps import PatchCoverage, plan_gap_views, tile_gaps
from components.scanning.viewpoints import covered_fraction, footprint, viewpoints
from components.survey.views import survey_poses
from schemas.map import MapInfo
from schemas.planning import SurfacePatches, View, ViewPlan
from schemas.robot import MoveResult
from schemas.sensors import PointCloud

D415_FOV = (69.4, 42.5)


class Scanner(StagePlanner):
    stage = "scan"

    class Config(StageConfig):
        standoff_m: float = Field(0.5, gt=0.2, lt=1.5, description="D415 distance from the surface")
        overlap: float = Field(0.2, ge=0, lt=0.9, description="of a footprint, between neighbouring views")
        margin_m: float = Field(0.05, ge=0, lt=0.3, description="the outer views' footprints end this far beyond "
                                "the patch's ends along the wall (what sits at an end is inside a frame, not at its border)")
        frame: str = "d415_optical"
        sensors: list[str] = Field(["d415", "lrf"])
        backoff_m: float = Field(0.1, gt=0)
        backoff_tries: int = Field(2, ge=0)
        max_distance_m: float | None = Field(None, gt=0, description="a view is not backed off farther from the "
                                             "surface than this (None: as far as backoff_tries takes it)")
        roll_over: bool = Field(True, description="a blocked square view is tried rolled 180 deg (the same footprint)")
        tilts_deg: list[float] = Field([25.0, 45.0, -25.0], description="when no square view is free: look at "
                                       "the same spot from above (+) or below (-) by these angles")
        yaws_deg: list[float] = Field([30.0, -30.0], description="... or from the side")
        max_views: int = Field(200, ge=1)
        gap_rounds: int = Field(2, ge=0, description="rounds of views aimed at what the dense cloud still lacks")
        max_gap_views: int = Field(12, ge=1, description="per round")
        gap_cell_m: float = Field(0.03, gt=0.005, description="the coverage grid's cell on each patch")
        gap_min_cells: int = Field(3, ge=1, description="smaller gaps are left")
        gap_distances_m: list[float] = Field([0.5, 0.7, 0.9])
        gap_tilts_deg: list[float] = Field([0.0, 20.0, 35.0, 50.0, 65.0], description="off the patch's normal")
        gap_azimuths: int = Field(8, ge=1)
        aim_parts: int = Field(3, ge=1, le=5, description="a tile no view takes: split into parts x parts, each "
                               "aimed at (a part's centre stays near whatever sits at the tile's edge)")
        aim_tilts_deg: list[float] = Field([20.0, 35.0, 50.0], description="... looked at from these angles off "
                                           "the normal, on a ring ([]: skip the tile; the screw CNN learnt <= 40 "
                                           "deg and still finds heads at 50, not at 65)")
        aim_distances_m: list[float] = Field([0.5, 0.6], description="... from these distances (a box in front "
                                             "of a tile leaves room only farther off)")
        aim_max_views: int = Field(4, ge=1, description="... at most this many views for one tile")
        aim_ik_tries: int = Field(32, ge=1, description="... reachability checks for one tile")
        calibration_rolls_deg: list[float] = Field([], description="some tiles seen again, the camera rolled about "
                                                   "its axis by these angles: the same screws from other postures, "
                                                   "for the registrar's self-calibration ([]: none)")
        calibration_tiles: int = Field(2, ge=1, description="... that many tiles per patch, spread along it")
        survey_views: list[tuple[float, float, float, float]] = Field(
            [], description="before the tiles, every control point of the site looked at from each of these "
            "(along x, towards the track, up: m; roll: deg): the self-calibration's tie to the site frame")

    inputs = {**StagePlanner.inputs, "patches": SurfacePatches, "dense": PointCloud, "fine_info": MapInfo,
              "fine_updates": PointCloud}
    outputs = {**StagePlanner.outputs, "plan": ViewPlan}
    # unwired dense: no gap rounds; unwired fine grid: reachability on the coarse one alone (the arm
    # controller judges its kit by the fine one where wired: so should the views it is asked for)
    optional_inputs = StagePlanner.optional_inputs | {"dense", "fine_info", "fine_updates"}

    def stage_setup(self) -> None:
        self.patches: SurfacePatches | None = None
        self.reach = Reachability(self.mission.site, self.rng)  # with the map once it arrives
        self.fine: MapReplica | None = None
        self.plan: list[ViewChoice] = []
        self.record: list[View] = []
        self.lengths = (0.0, 0.0)
        self.measured: PatchCoverage | None = None
        self.early_points: list[np.ndarray] = []  # dense points before the patches are known
        self.gap_round = 0

    def on_patches(self, msg: SurfacePatches) -> None:
        self.patches = msg

    def on_dense(self, cloud: PointCloud) -> None:
        if self.measured is not None:
            self.measured.add(cloud.xyz())
        else:
            self.early_points.append(cloud.xyz())

    def on_map_info(self, info: MapInfo) -> None:
        super().on_map_info(info)
        if info.map_id == self.map_id:
            collide = MapCollision(self.reach.kin)
            collide.on_info(info)
            collide.replica = self.replica  # the planner's own replica, kept current by the base class
            self.reach = Reachability(self.mission.site, self.rng, collide)
            self._attach_fine()

    def on_fine_info(self, info: MapInfo) -> None:
        self.fine = MapReplica(info)
        self._attach_fine()

    def on_fine_updates(self, cloud: PointCloud) -> None:
        if self.fine is not None:
            self.fine.apply(cloud)

    def _attach_fine(self) -> None:
        collide = self.reach.map
        if collide is not None and self.fine is not None:
            collide.on_fine_info(self.fine.info)
            collide.fine.replica = self.fine  # shared: kept current here

    def begin(self) -> ViewChoice | None:
        if self.patches is None or not self.patches.chosen:
            return None
        hfov, vfov = D415_FOV
        c = self.config
        chosen = [p for p in self.patches.patches if p.id in self.patches.chosen]
        if self.spec_wired("dense"):
            self.measured = PatchCoverage(chosen, c.gap_cell_m)
            for pts in self.early_points:
                self.measured.add(pts)
            self.early_points = []
        views = [vp for p in chosen for vp in viewpoints(p, c.standoff_m, c.overlap, hfov, vfov, c.margin_m)]
        self.coverage_planned = float(np.mean([covered_fraction(p, [v for v in views if v.patch == p.id])
                                               for p in chosen]))
        start = self.sensor_pose.get("d415", np.eye(4))[:3, 3]
        seq, length, greedy = order(np.array([v.position for v in views]).reshape(-1, 3), start)
        self.lengths = (length, greedy)
        again = self._calibration_tiles(views)
        self.plan = self._survey_views()
        for k in seq:
            v = views[k]
            label = f"patch {v.patch} r{v.row}c{v.col}"
            self.plan.append(ViewChoice(v.position, v.rotation, list(c.sensors), c.frame, label,
                                        {"patch": v.patch, "backoff": 0, "index": len(self.plan)}))
            for roll in (c.calibration_rolls_deg if k in again else []):  # right after it: no travel
                a = np.radians(roll)
                about_z = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
                self.plan.append(ViewChoice(v.position, v.rotation @ about_z, list(c.sensors), c.frame,
                                            f"{label} rolled {roll:+.0f} deg (calibration)",
                                            {"patch": v.patch, "backoff": 0, "index": len(self.plan),
                                             "calibration": True}, calibration=True))
        self.record = [self._view(i, v, "planned") for i, v in enumerate(self.plan)]
        self._publish_plan()
        return None

    def _survey_views(self) -> list[ViewChoice]:
        """Each control point (the mission's site) from ``survey_views``: the camera above it, offset
        along x and towards the track, looking at its centre, rolled about its axis."""
        c = self.config
        if not c.survey_views:
            return []
        site = self.mission.site
        points = site.control_points if site is not None else []
        return [ViewChoice(eye, R, list(c.sensors), c.frame, label,
                           {"patch": None, "backoff": 0, "index": i, "survey": True}, survey=True)
                for i, (label, eye, R) in enumerate(survey_poses(points, c.survey_views))]

    def _calibration_tiles(self, views) -> set[int]:
        """The tiles seen again rolled: per patch ``calibration_tiles`` of its middle row, spread
        along it (the same screws from postures whose errors differ most: a roll turns the
        hand-eye error about the camera's axis)."""
        c = self.config
        if not c.calibration_rolls_deg:
            return set()
        out: set[int] = set()
        for patch in dict.fromkeys(v.patch for v in views):
            mine = [i for i, v in enumerate(views) if v.patch == patch]
            rows = sorted({views[i].row for i in mine})
            middle = [i for i in mine if views[i].row == rows[len(rows) // 2]]
            middle.sort(key=lambda i: views[i].col)
            n = min(c.calibration_tiles, len(middle))
            out.update(middle[j] for j in np.unique(np.round(np.linspace(0, len(middle) - 1, n + 2)[1:-1]).astype(int)))
        return out

    def _view(self, i: int, v: ViewChoice, status: str, detail: str = "") -> View:
        return View(id=f"scan_{i:03d}", frame=v.frame, position_m=tuple(v.position.tolist()),
                    orientation_xyzw=quat_xyzw(v.rotation), patch=v.extra["patch"], status=status, detail=v.label)

    def _publish_plan(self) -> None:
        self.publish("plan", ViewPlan(stage=self.stage, views=self.record, path_length_m=self.lengths[0],
                                      greedy_length_m=self.lengths[1]))

    def next_view(self) -> ViewChoice | None:
        while True:
            while self.plan:
                view = self.plan.pop(0)
                ok = self._replan(view)
                if ok is not None:
                    return ok
            if not self._plan_gaps():
                break
        self._publish_plan()
        self.stop_reason = f"measured coverage {self.measured.fraction():.1%}" if self.measured else ""
        return None

    def _plan_gaps(self) -> bool:
        """Views at the cells the dense cloud still lacks; False when there is nothing more to try."""
        c = self.config
        if self.measured is None or self.replica is None or self.gap_round >= c.gap_rounds:
            return False
        self.gap_round += 1
        gaps = self.measured.gaps(c.gap_min_cells)
        seed = np.array(self.last_joints) if self.last_joints else None
        found = plan_gap_views(
            gaps, self.replica.spec, self.replica.grid.state(),
            lambda pos, R: self.reach.solve(c.frame, pos, R, seed=seed, free_roll=True),
            max_views=c.max_gap_views, distances_m=c.gap_distances_m, tilts_deg=c.gap_tilts_deg,
            azimuths=c.gap_azimuths, half_angle_deg=0.9 * D415_FOV[1] / 2, range_m=(0.3, 1.1))
        self.log(f"gap round {self.gap_round}: {len(gaps)} gaps ({sum(len(g.points) for g in gaps)} cells), "
                 f"measured {self.measured.fraction():.1%}, {len(found)} views aimed at them")
        if not found:
            return False
        self._queue(found, f"round {self.gap_round}")
        return True

    def _queue(self, found: list, why: str, first: bool = False) -> None:
        """Views aimed at gaps, in a short order from where the camera is, at the plan's end (or
        ``first``: next)."""
        c = self.config
        start = self.sensor_pose.get("d415", np.eye(4))[:3, 3]
        seq, _, _ = order(np.array([g.position for g in found]), start)
        queued = []
        for k in seq:
            g = found[k]
            i = len(self.record)
            view = ViewChoice(g.position, g.rotation, list(c.sensors), c.frame,
                              f"gap on patch {g.gap.patch}: {int(g.sees.sum())} cells ({why})",
                              {"patch": g.gap.patch, "index": i, "gap": True}, free_roll=True)
            queued.append(view)
            self.record.append(self._view(i, view, "planned"))
        self.plan = queued + self.plan if first else self.plan + queued
        self._publish_plan()

    def _aim_at_tile(self, view: ViewChoice) -> int:
        """A tile no square, backed-off, tilted or turned view can take: its parts aimed at from
        wherever the map shows them past what is in front (the gap rounds' search, each view scored
        on the whole tile's cells; on seed 7 a box in front of wall_a's lowest tiles hid two screws,
        never detected: the dense cloud had them from afar, so no gap round went back; on seed 11 a
        screw 1 cm from the wall's free end, behind the box, is in sight of a view the arm can take
        only 0.6-0.75 m off, beside the box: no view at the standoff had IK, and a quarter's centre
        12 cm from the screw left it at the image's edge). The number queued."""
        c = self.config
        patch = next((p for p in (self.patches.patches if self.patches else []) if p.id == view.extra["patch"]), None)
        if self.replica is None or patch is None or view.extra.get("gap") or view.extra.get("calibration") \
                or not c.aim_tilts_deg:
            return 0
        spot = view.position + c.standoff_m * view.rotation[:, 2]
        gaps = tile_gaps(patch, spot, footprint(c.standoff_m, *D415_FOV), c.gap_cell_m, c.gap_min_cells, c.aim_parts)
        seed = np.array(self.last_joints) if self.last_joints else None
        found = plan_gap_views(
            gaps, self.replica.spec, self.replica.grid.state(),
            lambda pos, R: self.reach.solve(c.frame, pos, R, seed=seed, free_roll=True),
            max_views=c.aim_max_views, distances_m=c.aim_distances_m, tilts_deg=c.aim_tilts_deg,
            azimuths=c.gap_azimuths, half_angle_deg=0.9 * D415_FOV[1] / 2,
            range_m=(0.3, max(c.aim_distances_m) + 0.1),  # a cell seen from farther is no use to the detectors
            max_ik_tries=c.aim_ik_tries, pooled=True)
        if found:
            self._queue(found, f"aimed at {view.label}", first=True)
        return len(found)

    def _alternatives(self, view: ViewChoice):
        """(position, rotation, note): the view as planned, backed off, then tilted or turned about
        the spot it looks at (same distance), for when the square view is blocked; each square one
        also rolled 180 deg about the camera's axis (``roll_over``: the same footprint from another
        posture of the arm; seed 11's square views high on wall_b had the forearm within 3 cm of
        the box at roll 0 on the fine map, and were tilted 25 deg, which put half of each frame past
        the anomaly detector's 50 cm cut: a crack there was seen by one frame, 9 mm off)."""
        c = self.config
        normal = -view.rotation[:, 2]
        upside_down = view.rotation @ np.diag([-1.0, -1.0, 1.0])  # the same footprint, another posture
        for k in range(c.backoff_tries + 1):
            if k and c.max_distance_m is not None and c.standoff_m + k * c.backoff_m > c.max_distance_m + 1e-9:
                break
            yield view.position + k * c.backoff_m * normal, view.rotation, f"backed off {k * c.backoff_m:.2f} m" if k else ""
            if c.roll_over:
                yield (view.position + k * c.backoff_m * normal, upside_down,
                       "rolled 180 deg" + (f", backed off {k * c.backoff_m:.2f} m" if k else ""))
        spot = view.position - c.standoff_m * normal
        x_axis = view.rotation[:, 0]
        for axis, angles, what in ((x_axis, c.tilts_deg, "tilted"), (np.array([0.0, 0.0, 1.0]), c.yaws_deg, "turned")):
            for a in angles:
                # rotate the viewing direction about the axis through the spot
                ang = np.radians(a if what == "turned" else -a)
                K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
                R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
                yield spot + R @ (normal * c.standoff_m), R @ view.rotation, f"{what} {a:+.0f} deg"

    def _replan(self, view: ViewChoice) -> ViewChoice | None:
        """The view, adjusted if the latest map says it collides (backed off, tilted, turned);
        None: skipped, with its reason in the plan."""
        c = self.config
        seed = np.array(self.last_joints) if self.last_joints else None
        fixed = view.extra.get("gap") or view.extra.get("calibration") or view.extra.get("survey")  # as planned or not at all
        options = [(view.position, view.rotation, "")] if fixed else self._alternatives(view)
        for position, rotation, note in options:
            q = self.reach.solve(c.frame, position, rotation, seed=seed, free_roll=view.free_roll)
            if q is not None:
                if note:
                    self._mark(view, "planned", note)
                return ViewChoice(position, rotation, view.sensors, view.frame, view.label,
                                  {**view.extra, "backoff": c.backoff_tries}, joints=q, calibration=view.calibration,
                                  survey=view.survey)
        if view.survey:
            self._mark(view, "skipped", "no collision-free IK solution")
            return None
        aimed = self._aim_at_tile(view)
        self._mark(view, "skipped", "no collision-free IK solution: square, backed off, tilted or turned"
                   + (f"; its parts aimed at by {aimed} views" if aimed else ""))
        return None

    def _mark(self, view: ViewChoice, status: str, detail: str) -> None:
        r = self.record[view.extra["index"]]
        r.status, r.detail = status, detail or r.detail

    def view_captured(self, view: ViewChoice, info) -> None:
        self._mark(view, "reached", "")
        self._publish_plan()

    def view_failed(self, view: ViewChoice, result: MoveResult) -> None:
        """A view whose goal the arm accepted but whose way there collides is tried once more after
        the others: from another posture the way differs (seed 7's close scan lost three views low
        on wall_b, each coming round the corner from wall_a's, and a crack with them)."""
        why = f"{result.status}: {result.detail[:80]}"
        if result.failed_at == "path" and not view.extra.get("retried"):
            self._mark(view, "planned", f"retried after the others ({why})")
            # as it was planned (a rolled calibration view or a survey view stays one), its joints left to IK again
            self.plan.append(replace(view, extra={**view.extra, "retried": True}, joints=None))
        else:
            self._mark(view, "skipped", why)
        self._publish_plan()

    def status_extra(self) -> dict:
        measured = self.measured.fraction() if self.measured is not None else None
        return {"coverage": measured if measured is not None else getattr(self, "coverage_planned", None)}


class CloseScanner(Scanner):
    """The same local scanning path, nearer the board, for the surface-anomaly detector (paper: the
    anomalies show best at a smaller distance than the screws; its 50 cm depth cut): more overlap,
    so that an anomaly cut by one view's edge is whole in the next, no gap rounds (their views
    are far for this standoff) and no margin past the patch's ends (its views already overlap; the
    margin moved the close tiles and cut two discolorations by 15 % on seed 7), and no view backed off
    past the detector's 50 cm depth cut (seed 3's tiles in the inside corner, backed off to 0.58 m,
    gave it nothing of a crack there: tilted and turned views at the standoff are tried instead).
    Some of its tiles are seen again with the camera rolled (``calibration_rolls_deg``): the
    registrar's self-calibration needs the same screws from postures whose errors differ."""

    stage = "close_scan"

    class Config(Scanner.Config):
        standoff_m: float = Field(0.38, gt=0.2, lt=0.5, description="D415 distance from the surface")
        overlap: float = Field(0.35, ge=0, lt=0.9)
        gap_rounds: int = Field(0, ge=0)
        margin_m: float = Field(0.0, ge=0, lt=0.3)
        max_distance_m: float | None = Field(0.5, gt=0)
        aim_distances_m: list[float] = Field([0.38, 0.5, 0.6])
        calibration_rolls_deg: list[float] = Field([90.0, 180.0, 270.0])
