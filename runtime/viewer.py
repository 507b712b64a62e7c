"""Rerun: ``qam view REC [--save out.rrd]`` and live logging (``qam run --rerun spawn|save``).

One log call per thing shown, entity paths that mirror the world: transforms build the frame tree
under ``/world``; point clouds sit in their frame; images under ``/images/<topic>``; numbers under
``/plots``; node logs and lifecycle under ``/logs``. The timeline is ``sim_time``.

The planning stages show in the world: each voxel map (``qam.MapInfo`` on ``…info``, its changes
on ``…updates``) is kept as a replica and drawn as its occupied voxels under
``/world/maps/<map_id>``; a cloud published as increments (topics named ``…/dense``) accumulates;
view plans are their views (coloured by status), arrows along each optical axis and the path in
visiting order under ``/world/plans/<stage>``; surface patches are outlined under
``/world/patches`` (the chosen ones in orange); stage statuses go to ``/logs/stages``.
"""
from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from runtime.console import Console
from runtime.mission import topic_types
from runtime.recording import Recording, resolve_recording
from schemas.map import cloud_values

_SKIP = ("_trace/", "_control")
_LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "error": "ERROR"}
_VIEW_COLOURS = {"planned": [150, 150, 150], "reached": [40, 200, 80], "skipped": [230, 50, 50]}


def point_radius(xyz: np.ndarray) -> float:
    """Half the lattice spacing of a voxel cloud (its x values' smallest step), a few mm otherwise."""
    if not 1 < len(xyz) <= 200_000:
        return 0.003
    steps = np.diff(np.unique(np.round(xyz[:, 0], 4)))
    return float(np.clip(0.5 * np.median(steps), 0.002, 0.05)) if len(steps) else 0.003


class _MapView:
    """The viewer's replica of a voxel map: log-odds per voxel, NaN while unknown."""

    def __init__(self, info):
        self.origin, self.res, self.shape = np.array(info.origin_m), info.resolution_m, tuple(info.shape)
        self.map_id = info.map_id
        self.log_odds = np.full(int(np.prod(self.shape)), np.nan, np.float32)

    def apply(self, xyz: np.ndarray, values: np.ndarray) -> np.ndarray:
        ijk = np.floor((xyz - self.origin) / self.res).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < self.shape), axis=1)
        self.log_odds[np.ravel_multi_index(tuple(ijk[ok].T), self.shape)] = values[ok]
        occupied = np.flatnonzero(self.log_odds > 0)
        return self.origin + (np.stack(np.unravel_index(occupied, self.shape), -1) + 0.5) * self.res


class RerunLogger:
    """Maps each qam message to Rerun archetypes."""

    def __init__(self, stream: rr.RecordingStream):
        self.rr = stream
        self.parents: dict[str, str] = {}
        self.image_topics: list[str] = []
        self.sent_blueprint = False
        self.maps: dict[str, _MapView] = {}  # updates topic -> replica
        self.increments: dict[str, int] = {}

    def frame_path(self, frame: str) -> str:
        parts, seen = [], set()
        while frame and frame != "world" and frame not in seen:
            seen.add(frame)
            parts.append(frame)
            frame = self.parents.get(frame, "world")
        return "/world" + "".join(f"/{p}" for p in reversed(parts))

    def blueprint(self) -> rrb.Blueprint:
        images = [rrb.Spatial2DView(name=t, origin=f"/images/{t}") for t in self.image_topics]
        right = [rrb.TimeSeriesView(name="plots", origin="/plots"), rrb.TextLogView(name="logs", origin="/logs")]
        cols = [rrb.Spatial3DView(name="scene", origin="/world")]
        if images:
            cols.append(rrb.Vertical(*images))
        cols.append(rrb.Vertical(*right))
        return rrb.Blueprint(rrb.Horizontal(*cols), collapse_panels=True)

    def log(self, topic: str, model, data: bytes) -> None:
        if topic.startswith(_SKIP) or model is None:
            return
        msg = model.codec().decode(data)
        self.rr.set_time("sim_time", duration=msg.header.stamp_ns * 1e-9)
        name = model.schema_name
        if name == "foxglove.RawImage":
            self._image(topic, msg)
        elif name == "foxglove.PointCloud":
            self._cloud(topic, msg)
        elif name == "qam.MapInfo":
            self.maps[topic[: -len("info")] + "updates"] = _MapView(msg)
        elif name == "qam.ViewPlan":
            self._plan(msg)
        elif name == "qam.SurfacePatches":
            self._patches(msg)
        elif name == "qam.GeometryReport":
            for sfc in msg.surfaces:
                self.rr.log(f"/plots/geometry/{sfc.id}/not_flat_pct", rr.Scalars(100 * sfc.not_flat_fraction))
            corner = f", corner {msg.corner_angle_deg:.2f} deg" if msg.corner_angle_deg is not None else ""
            self.rr.log("/logs/geometry", rr.TextLog(
                f"not flat {msg.not_flat_fraction:.2%}, max {msg.max_deviation_mm:.1f} mm{corner}; " + "; ".join(
                    f"{sfc.id}: {sfc.not_flat_fraction:.2%}, {sfc.max_deviation_mm:.1f} mm" for sfc in msg.surfaces)))
        elif name == "qam.ScrewFrame":
            self._screw_frame(msg)
        elif name == "qam.ScrewDetections":
            self._screws(topic, msg)
        elif name == "qam.AnomalyFrame" and msg.image_topic:
            self.rr.log(f"/images/{msg.image_topic}/anomalies", rr.LineStrips2D(
                [r.outline_px + r.outline_px[:1] for r in msg.regions], colors=[230, 40, 200],
                labels=[f"{r.area_mm2:,.0f} mm²" for r in msg.regions]))
        elif name == "qam.AnomalyDetections":
            self._anomalies(topic, msg)
        elif name == "qam.DefectMap":
            self._defects(msg)
        elif name == "qam.RegistrationReport" and msg.site is not None:
            self.rr.log("/logs/registration", rr.TextLog(
                f"{len(msg.frames)} frames registered; site CICP {msg.site.measured_translation_mm:.1f} mm / "
                f"{msg.site.measured_rotation_deg:.2f} deg, applied {msg.site.applied_translation_mm:.2f} mm ({msg.lock} lock)"))
        elif name == "qam.StageStatus":
            self.rr.log("/logs/stages", rr.TextLog(f"{msg.stage} {msg.state}: {msg.views} views"
                                                   + (f" ({msg.detail})" if msg.detail else ""),
                                                   level="ERROR" if msg.state == "failed" else "INFO"))
            self._numbers(f"{topic}/{msg.stage}", json.loads(data))
        elif name == "foxglove.FrameTransforms":
            for t in msg.transforms:
                self.parents[t.child_frame_id] = t.parent_frame_id
                tr, q = t.translation, t.rotation
                self.rr.log(self.frame_path(t.child_frame_id),
                            rr.Transform3D(translation=[tr.x, tr.y, tr.z], rotation=rr.Quaternion(xyzw=[q.x, q.y, q.z, q.w])))
                if t.parent_frame_id != "world":
                    # a bone from parent to child: a kinematic chain draws itself as a skeleton
                    self.rr.log(f"{self.frame_path(t.parent_frame_id)}/bones/{t.child_frame_id}",
                                rr.LineStrips3D([[[0, 0, 0], [tr.x, tr.y, tr.z]]], radii=0.02, colors=[[235, 120, 30]]))
        elif name == "foxglove.CameraCalibration":
            K = msg.matrix()
            self.rr.log(self.frame_path(msg.header.frame_id),
                        rr.Pinhole(image_from_camera=K, width=msg.width, height=msg.height, image_plane_distance=0.15))
        elif name == "qam.Log":
            self.rr.log(f"/logs/{msg.node}", rr.TextLog(msg.message, level=_LEVELS.get(msg.level, "INFO")))
        elif name == "qam.Lifecycle":
            text = f"{msg.node} {msg.state}" + (f": {msg.detail}" if msg.detail else "")
            self.rr.log("/logs/lifecycle", rr.TextLog(text, level="ERROR" if msg.state in ("failed", "aborted") else "INFO"))
        elif name == "qam.Heartbeat":
            self.rr.log(f"/plots/runtime/{msg.node}/queue_depth", rr.Scalars(float(msg.queue_depth)))
        elif name == "qam.LaserHitTruth":
            if msg.hit:  # where the laser cross-line really lands (truth topic)
                self.rr.log("/world/truth/laser_hit", rr.Points3D([msg.point_m], radii=0.01, colors=[[255, 40, 40]],
                                                                  labels=[msg.surface]))
        elif name == "qam.CaptureInfo":
            for s in msg.sensors:  # where the robot believes each sensor was
                self.rr.log(f"/world/captures/{s.sensor}", rr.Points3D([s.position_m], radii=0.015,
                                                                        labels=[msg.capture_id]))
        elif name == "qam.JointState":
            for j, p in zip(msg.names, msg.position):
                self.rr.log(f"/plots/{topic}/{j}", rr.Scalars(float(p)))
        elif name != "qam.Clock":
            self._numbers(topic, json.loads(data))

    def _defects(self, msg) -> None:
        """The world-locked defect map: one entity per defect, under its kind, sized by its uncertainty."""
        colours = {"screw": [40, 200, 60], "crack": [230, 40, 200], "discoloration": [255, 190, 0],
                   "not_flat": [60, 120, 255], "volumetric": [255, 80, 40]}
        for d in msg.defects:
            colour = [230, 40, 40] if d.state in ("loose", "recessed") else colours[d.kind]
            label = d.id + (f" {d.state}" if d.state else "") + (f" {d.area_mm2:,.0f} mm²" if d.area_mm2 else "")
            self.rr.log(f"/world/defects/{d.kind}/{d.id}", rr.Points3D(
                [d.position_m], radii=max(0.004, 3e-3 * d.position_std_mm), colors=[colour], labels=[label]))

    def _cloud(self, topic: str, msg) -> None:
        xyz = msg.xyz()
        if any(f.name == "log_odds" for f in msg.fields):  # a map's changes: shown as the map they make
            view = self.maps.get(topic)
            if view is not None:
                occupied = view.apply(xyz, cloud_values(msg))
                self.rr.log(f"/world/maps/{view.map_id}", rr.Points3D(occupied, radii=view.res / 2,
                                                                      colors=_height_colours(occupied)))
            return
        path = f"{self.frame_path(msg.header.frame_id)}/{topic.replace('/', '_')}"
        if topic.endswith("/dense"):  # increments: each batch its own entity, so they add up
            k = self.increments[topic] = self.increments.get(topic, -1) + 1
            path = f"{path}/{k:05d}"
        colours = _deviation_colours(cloud_values(msg, "deviation_mm")) \
            if any(f.name == "deviation_mm" for f in msg.fields) else msg.rgb()
        self.rr.log(path, rr.Points3D(xyz, colors=colours, radii=point_radius(xyz)))

    def _plan(self, msg) -> None:
        if not msg.views:
            return
        root = f"/world/plans/{msg.stage}"
        pos = np.array([v.position_m for v in msg.views])
        z = np.array([_rotate_z(v.orientation_xyzw) for v in msg.views])
        colours = [_VIEW_COLOURS.get(v.status, [150, 150, 150]) for v in msg.views]
        self.rr.log(f"{root}/views", rr.Points3D(pos, radii=0.02, colors=colours,
                                                  labels=[f"{v.id} {v.status}" for v in msg.views]))
        self.rr.log(f"{root}/axes", rr.Arrows3D(origins=pos, vectors=0.15 * z, colors=colours))
        self.rr.log(f"{root}/path", rr.LineStrips3D([pos], radii=0.004, colors=[[60, 140, 255]]))

    def _patches(self, msg) -> None:
        strips, colours, labels = [], [], []
        for p in msg.patches:
            c, u, v = (np.array(x) for x in (p.centroid_m, p.axis_u, p.axis_v))
            (u0, u1), (v0, v1) = p.extent_u_m, p.extent_v_m
            strips.append([c + a * u + b * v for a, b in ((u0, v0), (u1, v0), (u1, v1), (u0, v1), (u0, v0))])
            colours.append([255, 140, 0] if p.id in msg.chosen else [120, 120, 200])
            labels.append(f"patch {p.id}: {p.area_m2:.2f} m²")
        self.rr.log("/world/patches", rr.LineStrips3D(strips, radii=0.006, colors=colours, labels=labels))

    def _image(self, topic: str, msg) -> None:
        if topic not in self.image_topics:
            self.image_topics.append(topic)
            self.rr.send_blueprint(self.blueprint())
        a = msg.to_numpy()
        if msg.encoding in ("32FC1",):
            self.rr.log(f"/images/{topic}", rr.DepthImage(a, meter=1.0))
        elif msg.encoding in ("16UC1", "mono16"):
            self.rr.log(f"/images/{topic}", rr.DepthImage(a, meter=1000.0))
        else:
            self.rr.log(f"/images/{topic}", rr.Image(a[..., ::-1] if msg.encoding == "bgr8" else a))

    def _screw_frame(self, msg) -> None:
        """The Hough candidates the CNN kept, as circles on the colour image (green: a screw)."""
        if not msg.image_topic:
            return
        s = msg.sightings
        self.rr.log(f"/images/{msg.image_topic}/screws", rr.Points2D(
            [x.pixel for x in s], radii=[max(x.radius_px, 1.0) for x in s],
            colors=[[40, 220, 60] if x.probability >= 0.5 else [150, 150, 150] for x in s],
            labels=[f"{x.probability:.2f}" for x in s]))

    def _screws(self, topic: str, msg) -> None:
        """Accepted screws where the robot believes they are, coloured by state."""
        colours = {"unknown": [240, 200, 40], "ok": [40, 200, 60], "loose": [230, 40, 40], "recessed": [60, 110, 240]}
        shown = [d for d in msg.screws if d.accepted]
        self.rr.log(f"/world/{topic}", rr.Points3D(
            [d.position_m for d in shown], radii=0.008, colors=[colours[d.state] for d in shown],
            labels=[d.id + (f" {d.state} {d.protrusion_mm:+.1f} mm" if d.protrusion_mm is not None else "")
                    for d in shown]))

    def _anomalies(self, topic: str, msg) -> None:
        """Each anomaly's cells where the robot believes they are (accepted: magenta crack, orange
        discoloration; rejected by fusion: grey), and the volumetric defects."""
        colours = {"crack": [230, 40, 200], "discoloration": [240, 150, 30]}
        for k, grid in enumerate(msg.grids):
            labels = msg.mask(k)
            o, e_s, e_t = (np.array(v) for v in (grid.origin_m, grid.axis_s, grid.axis_t))
            px = grid.mm_per_px / 1000
            for a in (a for a in msg.anomalies if a.surface == grid.surface):
                rows, cols = np.nonzero(labels == a.label)
                pts = o + ((cols + 0.5) * px)[:, None] * e_s + ((grid.height_px - rows - 0.5) * px)[:, None] * e_t
                self.rr.log(f"/world/{topic}/{a.id}", rr.Points3D(
                    pts[:: max(1, len(pts) // 20000)], radii=px / 2,
                    colors=colours[a.kind] if a.accepted else [150, 150, 150]))
        if msg.volumetric:
            self.rr.log(f"/world/{topic}/volumetric", rr.Points3D(
                [v.centroid_m for v in msg.volumetric], radii=0.006, colors=[60, 200, 240],
                labels=[f"{v.id} {v.height_mm:+.1f} mm" for v in msg.volumetric]))

    def _numbers(self, topic: str, obj: dict) -> None:
        for k, v in obj.items():
            if k != "header" and isinstance(v, (int, float)) and not isinstance(v, bool):
                self.rr.log(f"/plots/{topic}/{k}", rr.Scalars(float(v)))


def _rotate_z(xyzw) -> np.ndarray:
    """The optical axis (the rotation's z column) of a unit quaternion."""
    x, y, z, w = xyzw
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _deviation_colours(mm: np.ndarray, span_mm: float = 20.0) -> np.ndarray:
    """A flatness map's colours: blue behind the plane, white on it, red in front (±span)."""
    t = np.clip(mm / span_mm, -1, 1)[:, None]
    white, red, blue = np.array([245, 245, 245]), np.array([215, 40, 30]), np.array([40, 80, 215])
    return np.where(t >= 0, white * (1 - t) + red * t, white * (1 + t) - blue * t).astype(np.uint8)


def _height_colours(xyz: np.ndarray) -> np.ndarray:
    """Voxels coloured by height (blue low, yellow high), as OctoMap viewers do."""
    if not len(xyz):
        return np.zeros((0, 3), np.uint8)
    t = np.clip(xyz[:, 2] / 3.0, 0, 1)[:, None]
    return (np.array([40, 60, 200]) * (1 - t) + np.array([250, 220, 40]) * t).astype(np.uint8)


def log_scene(stream: rr.RecordingStream, run_dir: Path) -> int:
    """The run's scene (``scene/scene.obj`` written by the sim), textured, as static meshes."""
    from runtime.obj import read_obj

    obj = run_dir / "scene" / "scene.obj"
    if not obj.exists():
        return 0
    import cv2

    meshes = read_obj(obj)
    for m in meshes:
        if m.name == "room_walls":
            continue  # a closed box around everything would hide it in the 3D view
        if m.texture is not None and m.uvs is not None and m.texture.exists():
            kw = {"vertex_texcoords": np.column_stack([m.uvs[:, 0], 1 - m.uvs[:, 1]]),
                  "albedo_texture": cv2.cvtColor(cv2.imread(str(m.texture)), cv2.COLOR_BGR2RGB)}
        else:
            kw = {"albedo_factor": [*m.color, 1.0]}
        stream.log(f"/world/scene/{m.name}", rr.Mesh3D(vertex_positions=m.vertices, triangle_indices=m.triangles, **kw),
                   static=True)
    return len(meshes)


def view_recording(path: str | Path, save: Path | None, console: Console) -> None:
    from runtime.verify import load_mission_of

    path = resolve_recording(path)
    stream = rr.RecordingStream("qam", recording_id=str(path.resolve()))
    logger = RerunLogger(stream)
    with Recording(path) as rec:
        types = topic_types(load_mission_of(rec))
        logger.image_topics = sorted(t for t in rec.topics if rec.schema_of(t) == "foxglove.RawImage")
        if save:
            stream.save(str(save), default_blueprint=logger.blueprint())
        else:
            stream.spawn(default_blueprint=logger.blueprint())
        log_scene(stream, path.parent)
        n = skipped = 0
        for m in rec.messages():
            try:
                logger.log(m.topic, types.get(m.topic), m.data)
                n += 1
            except Exception:
                skipped += 1  # malformed samples are kept in the recording but cannot be shown
        if skipped:
            console.warn(f"skipped {skipped} malformed message(s)")
    stream.flush()
    stream.disconnect()
    console.info(f"logged {n} messages to Rerun" + (f": {save}" if save else ""))


def live(namespace: str, connect: list[str], run_dir: Path, mode: str) -> int:
    """A bus subscriber that logs everything to Rerun while the mission runs."""
    from runtime.bus import Bus, peer_config
    from runtime.mission import parse_mission

    mission = parse_mission((run_dir / "mission.yaml").read_text(), str(run_dir / "mission.yaml"))
    types = topic_types(mission)
    stream = rr.RecordingStream("qam", recording_id=namespace)
    logger = RerunLogger(stream)
    if mode == "save":
        stream.save(str(run_dir / "recording.rrd"), default_blueprint=logger.blueprint())
    else:
        stream.spawn(default_blueprint=logger.blueprint())
    q: queue.Queue = queue.Queue(maxsize=256)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    bus = Bus.open(peer_config(connect, mission.bus.shared_memory), namespace)
    bus.subscribe("**", lambda raw: q.put(raw))
    while not stop.is_set() or not q.empty():
        try:
            raw = q.get(timeout=0.1)
        except queue.Empty:
            continue
        try:
            logger.log(raw.topic, types.get(raw.topic), raw.payload)
        except Exception as exc:  # a malformed message must not stop the viewer
            print(f"viewer: skipped {raw.topic}: {type(exc).__name__}", file=sys.stderr)
    bus.close()
    stream.flush()
    stream.disconnect()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.viewer")
    p.add_argument("--live", action="store_true", required=True)
    p.add_argument("--namespace", required=True)
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--mode", choices=["spawn", "save"], default="save")
    a = p.parse_args(argv)
    return live(a.namespace, a.connect, a.run_dir, a.mode)


if __name__ == "__main__":
    sys.exit(main())
