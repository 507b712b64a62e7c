"""The registrar: detections onto one world-locked site model (paper Sec. II-C).

It listens to every capture bundle from the start:

- during stage 1 (``site_stage``) the Kinect frames, lifted through their believed poses, make the
  *site model* (``site_m`` spacing), the sparse cross-source target;
- from ``from_stage`` on (the scan) the D415 frames are registered one after the other onto the
  *local dense model* they build (``local_model``: ICP, common source), each frame's correction
  kept;
- the detectors' results (screws with their per-frame sightings, anomalies, the geometry report
  and its flatness map) are kept as they come.

When the sequencer starts its stage (``register``), the robot calibrates itself from the screw
heads it saw from several postures (``calibration``: where along a wall each frame really is),
the local model is registered onto the site model by Cluster ICP (``cicp``), the result fused with
what the robot's calibration guarantees (``world_lock``), the geometry measured again on the dense
frames of both scans through the calibrated poses (``geometry.measure``, by the geometry
detector's config: the mapper's cloud keeps the first frame's point of each cell, the scan's at
0.5 m, through believed poses; seed 3's corner -0.078 deg off there, -0.016 so, seed 5's wall_b max
+1.16 / +0.18 mm, every geometry target met on seeds 3, 5, 7, 11), and every detection becomes one
entry of the world-locked defect map (``defects``; the anomaly masks moved with them: ``masks``).
Publishes ``registration`` (per-frame corrections, the self-calibration, the site registration),
``defects``, ``anomalies`` (the registered masks), ``geometry`` and ``flatness`` (measured
again), ``model`` and ``site`` (the two clouds, for the viewer) and its stage status. A pure function of its inputs: ``qam replay --verify`` re-runs it
exactly.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from components.geometry.measure import GeometryConfig, flatness_cloud, measure
from components.mapping.integrate import Camera, world_points
from components.registration.calibration import AlongSurface, CalibrationConfig, Reference, self_calibrate
from components.registration.cicp import CICPConfig, cicp, surfels_of, thinned
from components.registration.defects import DefectConfig, DefectMapper
from components.registration.icp import pose_error, transform_points
from components.registration.local_model import LocalModel, LocalModelConfig
from components.registration.masks import moved_masks
from components.registration.world_lock import fuse, prior_sigma
from runtime.node import Node, NodeConfig
from schemas.capture import Capture, SensorFrame
from schemas.header import Header
from schemas.inspection import AnomalyDetections, GeometryReport, ScrewDetections, ScrewFrame
from schemas.map import voxel_cloud
from schemas.planning import Patch, StageCommand, StageStatus, SurfacePatches
from schemas.registration import ControlPointFrame, DefectMap, RegistrationReport, SiteRegistration
from schemas.sensors import PointCloud


def _matrix(T: np.ndarray) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in T)


class Registrar(Node):
    stage = "register"

    class Config(NodeConfig):
        site_stage: str = Field("explore", description="the stage whose Kinect frames make the site model")
        site_sensor: str = "kinect"
        site_m: float = Field(0.02, gt=0.002, description="the site model's spacing")
        from_stage: str = Field("scan", description="D415 frames from this stage on make the local model")
        dense_sensor: str = "d415"
        max_range_m: dict[str, float] = Field({"kinect": 4.5, "d415": 1.0}, description="returns beyond are not used")
        local: LocalModelConfig = Field(default_factory=LocalModelConfig)
        cicp: CICPConfig = Field(default_factory=CICPConfig)
        lock: str = Field("robot", pattern="^(robot|site)$", description="robot: CICP fused with the calibration's "
                          "prior (a calibrated track robot keeps its frame); site: CICP's transform applied whole")
        site_sigma_mm: float = Field(20.0, gt=0, description="the site model's own accuracy (the Kinect's multipath "
                                     "makes the mockup's inside corner 1-4 cm too far: bench/registration.py)")
        defects: DefectConfig = Field(default_factory=DefectConfig)
        calibration: CalibrationConfig = Field(default_factory=CalibrationConfig)
        display_m: float = Field(0.01, gt=0, description="the clouds published for the viewer are thinned to this")
        geometry_from: str | None = Field("geometry", description="the geometry detector node whose measure is "
                                          "repeated on the calibrated frames, by its config (None: not repeated)")
        geometry_every_px: int = Field(3, ge=1, description="... on every so many of a frame's pixels each way "
                                       "(3: about 2.5 mm apart at the scans' standoffs, under the 5 mm flatness cell)")

    inputs = {"capture": Capture, "stage": StageCommand, "screws": ScrewDetections, "checked_screws": ScrewDetections,
              "screw_frames": ScrewFrame, "anomalies": AnomalyDetections, "geometry": GeometryReport,
              "flatness": PointCloud, "patches": SurfacePatches, "control_points": ControlPointFrame}
    optional_inputs = frozenset({"screws", "checked_screws", "screw_frames", "anomalies", "geometry", "flatness",
                                 "patches", "control_points"})
    bundle_sensors = {"capture": frozenset({"kinect", "d415"})}
    outputs = {"registration": RegistrationReport, "defects": DefectMap, "anomalies": AnomalyDetections,
               "geometry": GeometryReport, "flatness": PointCloud, "model": PointCloud, "site": PointCloud,
               "status": StageStatus}

    def setup(self) -> None:
        self.stage_now = ""
        self.dense_on = False
        self.site_chunks: list[np.ndarray] = []
        self.model = LocalModel(self.config.local)
        self.joints: dict[str, list[float]] = {}  # the dense frames' joint readings, for the self-calibration
        self.rolled: set[str] = set()  # the calibration views (the detectors' mosaics do not have them)
        self.cameras: dict[str, Camera] = {}
        self.screws: dict[str, ScrewDetections] = {}
        self.screw_frames: list[ScrewFrame] = []
        self.control_frames: list[ControlPointFrame] = []
        self.anomalies: AnomalyDetections | None = None
        self.geometry: GeometryReport | None = None
        self.flatness: PointCloud | None = None
        self.patches: SurfacePatches | None = None
        self.views: dict[str, np.ndarray] = {}  # the site views' points (geometry_every_px), for the geometry
        self.finished = False

    # --- inputs --------------------------------------------------------------------------------
    def on_stage(self, cmd: StageCommand) -> None:
        if cmd.command != "start":
            return
        self.stage_now = cmd.stage
        if cmd.stage == self.config.from_stage:
            self.dense_on = True
        if cmd.stage == self.stage and not self.finished:
            self.finish()

    def on_capture(self, cap: Capture) -> None:
        c = self.config
        if self.stage_now == c.site_stage and (f := cap.get(c.site_sensor)) is not None and f.depth is not None:
            self.site_chunks.append(thinned(self._lift(f), c.site_m))
        if self.dense_on and not self.finished and (f := cap.get(c.dense_sensor)) is not None and f.depth is not None:
            self.joints[cap.capture_id] = list(cap.joints)
            if cap.survey:  # the floor's control points: for the self-calibration only, not the local model
                return
            if cap.calibration:
                self.rolled.add(cap.capture_id)
            pts = self._lift(f)
            if len(pts) > 1000:
                self.model.add(cap.capture_id, pts)
            if not (cap.calibration or cap.steering or cap.laser_cross):  # as the detectors: views of the site
                self.views[cap.capture_id] = self._lift(f, c.geometry_every_px)

    def on_screws(self, msg: ScrewDetections) -> None:
        self.screws["screws"] = msg

    def on_checked_screws(self, msg: ScrewDetections) -> None:  # the laser check's: with states
        self.screws["checked_screws"] = msg

    def on_screw_frames(self, msg: ScrewFrame) -> None:
        self.screw_frames.append(msg)

    def on_control_points(self, msg: ControlPointFrame) -> None:
        self.control_frames.append(msg)

    def on_anomalies(self, msg: AnomalyDetections) -> None:
        self.anomalies = msg

    def on_geometry(self, msg: GeometryReport) -> None:
        self.geometry = msg

    def on_flatness(self, msg: PointCloud) -> None:
        self.flatness = msg

    def on_patches(self, msg: SurfacePatches) -> None:
        self.patches = msg

    def _lift(self, f: SensorFrame, every_px: int = 1) -> np.ndarray:
        """The frame's depth in the world through its believed pose (on every ``every_px``-th pixel each way)."""
        cam = self.cameras.get(f.sensor)
        if cam is None:
            calib = f.calibration
            cam = self.cameras[f.sensor] = Camera(f.K(), f.distortion(), calib.width, calib.height)
        depth = f.depth_array()
        if every_px > 1:
            sparse = np.zeros_like(depth)  # 0: no value
            sparse[::every_px, ::every_px] = depth[::every_px, ::every_px]
            depth = sparse
        return world_points(cam, depth, f.pose, self.config.max_range_m.get(f.sensor, 4.5))

    # --- the stage -----------------------------------------------------------------------------
    def finish(self) -> None:
        self.finished = True
        c = self.config
        local = self.model.points
        site = thinned(np.concatenate(self.site_chunks), c.site_m) if self.site_chunks else np.zeros((0, 3))
        header = Header(stamp_ns=self.now(), frame_id="world")
        report = RegistrationReport(header=header, frames=self.model.frames, local_points=len(local),
                                    site_points=len(site), lock=c.lock)
        along = self._calibrate()
        report.calibration = along.calibration.report if along is not None else None
        if (again := self._measure_geometry(along, header)) is not None:
            self.geometry, self.flatness = again
        prior_mm, prior_deg = prior_sigma(self.mission.robot)
        lock = np.eye(4)
        if len(local) > 1000 and len(site) > 1000:
            report.site, lock = self._register_site(local, site, prior_mm, prior_deg)
        else:
            self.log(f"no site registration: {len(local)} local and {len(site)} site points", "warning")
        fused_sigma = float(1 / np.sqrt(1 / prior_mm ** 2 + 1 / c.site_sigma_mm ** 2)) if c.lock == "robot" \
            else c.site_sigma_mm
        mapper = self._mapper(lock, fused_sigma, along)
        defects = self._defects(mapper)
        self.publish("registration", report)
        self.publish("defects", DefectMap(header=header, defects=defects, lock=c.lock, calibration=report.calibration))
        if self.geometry is not None and self.geometry.registered:
            self.publish("geometry", self.geometry)
            self.publish("flatness", self.flatness)
        if self.anomalies is not None:
            self.publish("anomalies", moved_masks(self.anomalies, mapper.along_surface).model_copy(
                update={"header": header}))
        if len(local):
            self.publish("model", voxel_cloud(thinned(local, c.display_m), header=header))
        if len(site):
            self.publish("site", voxel_cloud(site, header=header))
        kinds = {}
        for d in defects:
            kinds[d.kind] = kinds.get(d.kind, 0) + 1
        moved = [f.translation_mm for f in self.model.frames]
        site_text = (f"site CICP {report.site.measured_translation_mm:.1f} mm / {report.site.measured_rotation_deg:.2f} deg"
                     f" (applied {report.site.applied_translation_mm:.2f} mm)") if report.site else "no site registration"
        self._status("done", f"{len(self.model.frames)} frames (median correction "
                             f"{np.median(moved) if moved else 0:.2f} mm), {site_text}; {len(defects)} defects "
                             + ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())))

    def _register_site(self, local: np.ndarray, site: np.ndarray, prior_mm: float, prior_deg: float):
        c = self.config
        site_surfels = surfels_of(site, c.cicp)
        a = cicp(local, site, config=c.cicp, target_surfels=site_surfels)
        centre = local.mean(axis=0)
        radius = float(np.sqrt(((local - centre) ** 2).sum(1).mean()))
        applied = fuse(a.transform, centre, prior_mm, prior_deg, c.site_sigma_mm, radius, c.lock)
        (mr, mt), (ar, at) = pose_error(a.transform, np.eye(4), centre), pose_error(applied, np.eye(4), centre)
        return SiteRegistration(local_surfels=a.source_points, site_surfels=a.target_points, fitness=a.fitness,
                                rmse_mm=1e3 * a.rmse_m, measured_translation_mm=1e3 * mt, measured_rotation_deg=mr,
                                applied_translation_mm=1e3 * at, applied_rotation_deg=ar, prior_sigma_mm=prior_mm,
                                site_sigma_mm=c.site_sigma_mm, measured=_matrix(a.transform),
                                applied=_matrix(applied)), applied

    def _calibrate(self) -> AlongSurface | None:
        """The self-calibration from the screws' sightings (the laser-checked list's screws when
        there is one), None when too few screws were seen from two captures."""
        if not self.screws:
            return None
        which = "checked_screws" if "checked_screws" in self.screws else "screws"
        sightings = [(f.capture_id, np.array(s.position_m)) for f in self.screw_frames for s in f.sightings
                     if s.position_m is not None]
        stated = {cp.id: cp for cp in (self.mission.site.control_points if self.mission.site is not None else [])}
        references = [Reference(f.capture_id, np.array(s.position_m), np.array(stated[s.control_point].position_m),
                                stated[s.control_point].sigma_mm / 1000)
                      for f in self.control_frames for s in f.sightings if s.control_point in stated]
        cal = self_calibrate(sightings, [np.array(s.position_m) for s in self.screws[which].accepted], self.joints,
                             self.mission.robot, self.config.calibration, self.config.defects.match_m, references)
        if cal is None:
            self.log("no self-calibration: too few screws seen from two captures", "warning")
            return None
        r = cal.report
        if r.control_points:
            self.log(f"self-calibration tied to {r.control_points} control points ({len(references)} sightings): "
                     f"their error {r.control_point_error_mm:.2f} -> {r.control_point_error_after_mm:.2f} mm")
        self.log(f"self-calibration from {r.screws} screws ({r.sightings} sightings, {r.rejected} dropped): their "
                 f"disagreement {r.residual_before_mm:.2f} -> {r.residual_after_mm:.2f} mm, the frames moved "
                 f"{r.correction_median_mm:.2f} mm (max {r.correction_max_mm:.2f})"
                 + ("" if r.held_out_before_mm is None else
                    f"; screws left out {r.held_out_before_mm:.2f} -> {r.held_out_after_mm:.2f} mm")
                 + ("" if r.applied else ": not applied, the believed poses kept"))
        mosaicked = {f.capture_id: np.array(f.centre_m) for f in self.model.frames if f.capture_id not in self.rolled}
        return AlongSurface(cal, self.joints, mosaicked, self.config.local.blend_frames)

    def _measure_geometry(self, along: AlongSurface | None, header: Header):
        """(geometry report, flatness cloud) measured again on the site views of every scan, each
        frame's points through its self-calibrated pose (believed where the calibration was not
        applied), by the geometry detector's config; None without the detector or the patches."""
        c = self.config
        names = {n.name for n in self.mission.nodes}
        if c.geometry_from is None or c.geometry_from not in names or self.patches is None or not self.views:
            return None
        config = GeometryConfig(**self.mission.node(c.geometry_from).config)
        chosen = [p for p in self.patches.patches if p.id in self.patches.chosen]
        cal = along.calibration if along is not None and along.calibration.applied else None
        points = np.concatenate([pts if cal is None else transform_points(cal.correction(self.joints[cid]), pts)
                                 for cid, pts in self.views.items()])
        if not chosen or len(points) < 100:
            return None
        report, maps = measure(points, chosen, config)
        report.header, report.registered = header, True
        self.log(f"geometry again on {len(self.views)} frames ({len(points)} points"
                 f"{', calibrated' if cal is not None else ', believed poses'}): not flat {report.not_flat_fraction:.2%}"
                 + (f", corner {report.corner_angle_deg:.3f} deg" if report.corner_angle_deg is not None else ""))
        return report, flatness_cloud(maps, header)

    def _mapper(self, lock: np.ndarray, sigma_mm: float, along: AlongSurface | None) -> DefectMapper:
        planes = [(s.normal, s.centroid_m) for s in self.geometry.surfaces] if self.geometry is not None else []
        planes += [(g.normal, g.origin_m) for g in self.anomalies.grids] if self.anomalies is not None else []
        if not planes:  # nothing measured: the site's drawing
            planes = [(p.normal, p.centroid_m) for p in Patch.of_site(self.mission.site)]
        return DefectMapper(self.model, lock, sigma_mm, self.config.defects, planes, along)

    def _defects(self, mapper: DefectMapper) -> list:
        out = []
        if self.screws:  # the laser-checked list when there is one (states), else the detector's
            which = "checked_screws" if "checked_screws" in self.screws else "screws"
            out += mapper.screws(self.screws[which], self.screw_frames, which)
        if self.anomalies is not None:
            out += mapper.anomalies(self.anomalies, "anomalies")
        if self.geometry is not None and self.flatness is not None:
            out += mapper.not_flat(self.geometry, self.flatness, "geometry")
        return mapper.one_per_defect(out)

    def _status(self, state: str, detail: str) -> None:
        self.log(f"registration {state}: {detail}")
        self.publish("status", StageStatus(stage=self.stage, state=state, detail=detail))
