"""The world-locked defect map: every detection once, moved by the registration, with its uncertainty.

The detectors already merged their sightings across views (by world position from the believed
poses); here each becomes one ``Defect`` whose position is re-derived through the registration:

- a screw from its sightings: each sighting's point corrected by the common-source correction of
  the frame it was seen in, averaged (sightings are matched to the screw within ``match_m``); a
  laser-checked screw takes its height off the wall from the point the finder's beam met its
  head (exact to half a millimetre; stereo reads a millimetre or two short), its place along the
  wall from the sightings;
- an anomaly (crack, discoloration) or a volumetric defect from its centroid (moved off its
  surface's fitted plane onto the local model, where the wall really is: for an anomaly by the
  mean offset of up to ``anomaly_samples`` of its cells, the centroid of its points on the wall as
  the truth's is, not the wall's point at the centroid — seed 7's stain on a bulge: 2.1 mm apart),
  by the correction blended from the frames nearest it (``LocalModel.correction_at``);
- a not-flat region: the flatness map's cells beyond the threshold, joined into regions (cells
  touching, scipy's connected components), each at least ``min_region_mm2``; its position is the
  region's centroid on the surface.

Along its surface every position then takes the robot's self-calibration (``calibration``: the
local model cannot say where along a flat wall a frame is; the screws seen from several postures
can), for a sighting its own capture's correction, else the frames' nearest it.
A volumetric defect at a screw is folded into the screw's entry (one physical defect, one entry).
Then the world lock (``world_lock``). The uncertainty is the detection's own spread and the lock's
(the calibration the registration could not remove) added in quadrature.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from components.registration.calibration import AlongSurface
from components.registration.icp import transform_points
from components.registration.local_model import LocalModel
from schemas.inspection import AnomalyDetections, GeometryReport, ScrewDetections, ScrewFrame
from schemas.map import cloud_values
from schemas.registration import Defect
from schemas.sensors import PointCloud


class DefectConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    match_m: float = Field(0.01, gt=0, description="a sighting within this of a screw is of it")
    min_region_mm2: float = Field(2500.0, ge=0, description="smaller not-flat regions are not reported")
    anomaly_sigma_mm: float = Field(0.5, ge=0, description="an anomaly centroid's own spread (1 mm grid)")
    anomaly_samples: int = Field(64, ge=1, description="an anomaly's cells lifted onto the wall for its centroid")
    border_radii: float = Field(2.0, ge=0, description="a head this many of its radii from the image's edge "
                                "counts only when no frame saw it clear of that band")


class _Seen(NamedTuple):
    """A screw sighting as the defect map weighs it."""

    capture: str
    point: np.ndarray  # believed world position
    probability: float
    clear: bool  # of the image's border band


def _vec(p) -> tuple[float, float, float]:
    return tuple(float(v) for v in np.asarray(p, float).reshape(3))


class DefectMapper:
    def __init__(self, model: LocalModel, lock: np.ndarray, lock_sigma_mm: float, config: DefectConfig = DefectConfig(),
                 planes: list[tuple[np.ndarray, np.ndarray]] = (), along: AlongSurface | None = None):
        """``planes``: (normal, a point) of the inspected surfaces the detectors measured; ``along``:
        the self-calibration's correction along the surfaces (None: the believed poses')."""
        self.model, self.lock, self.lock_sigma_mm, self.config = model, lock, lock_sigma_mm, config
        self.planes = [(np.asarray(n, float), np.asarray(c, float)) for n, c in planes]
        self.along = along

    def normal_at(self, p: np.ndarray) -> np.ndarray | None:
        """The normal of the measured surface ``p`` is on (nearest plane within 3 cm), else of the
        local model right around it (1.5 cm: a screw 2 cm from an inside corner must not take in
        the other wall)."""
        best = min(self.planes, key=lambda pl: abs(float((p - pl[1]) @ pl[0])), default=None)
        if best is not None and abs(float((p - best[1]) @ best[0])) < 0.03:
            return best[0]
        return self.model.normal_at(p, 0.015)

    def _place(self, p: np.ndarray, T: np.ndarray | None = None, normal=None, capture: str | None = None,
               views=()) -> np.ndarray:
        T = self.model.correction_at(p) if T is None else T
        q = transform_points(T, np.asarray(p, float)[None])[0]
        if self.along is not None and normal is not None:
            q = q + self.along.shift(q, normal, capture, views)
        return transform_points(self.lock, q[None])[0]

    def along_surface(self, p: np.ndarray, normal, views=()) -> np.ndarray:
        """The calibration's shift along the surface at ``p`` (zero without one); ``views``: the
        (capture id, weight) of the frames a blended detection was made of."""
        return self.along.shift(p, normal, views=views) if self.along is not None else np.zeros(3)

    def _std(self, own_mm: float) -> float:
        return float(np.hypot(own_mm, self.lock_sigma_mm))

    def screws(self, dets: ScrewDetections, frames: list[ScrewFrame], topic: str) -> list[Defect]:
        sightings = [_Seen(f.capture_id, np.array(s.position_m), s.probability, self._clear(f, s)) for f in frames
                     for s in f.sightings if s.position_m is not None]
        where = np.array([o.point for o in sightings]).reshape(-1, 3)
        tree = cKDTree(where) if len(where) else None
        out = []
        for s in dets.accepted:
            believed = np.array(s.position_m)
            n = self.normal_at(believed)
            near = tree.query_ball_point(believed, self.config.match_m) if tree is not None else []
            near = self._sightings_of(sightings, near)
            placed = [self._place(sightings[i].point, self.model.correction(sightings[i].capture), n,
                                  sightings[i].capture) for i in near]
            pos = np.mean(placed, axis=0) if placed else self._place(believed, normal=n)
            spread = float(np.linalg.norm(np.std(placed, axis=0)) * 1e3 / np.sqrt(len(placed))) if len(placed) > 1 \
                else s.position_std_mm
            if s.laser_head_m is not None and n is not None:  # along the wall, the camera's sightings; off it,
                head = transform_points(self.lock, np.array(s.laser_head_m)[None])[0]  # the finder's reading
                pos = pos + n * float(n @ (head - pos))
            out.append(Defect(id=s.id, kind="screw", source=f"{topic}:{s.id}", position_m=_vec(pos),
                              believed_m=_vec(believed), position_std_mm=self._std(spread), frames=s.sightings,
                              normal=None if n is None else _vec(n),
                              state=s.state, size_mm=s.protrusion_mm))
        return out

    def _clear(self, frame: ScrewFrame, s) -> bool:
        """The head's circle is clear of the image's border band: a head cut by the edge, or in
        the lens's outermost band, is placed millimetres off across its ray (seed 11: sightings
        within two radii of the edge 2.8 mm median, 7.7 mm at the 90th percentile; 2.2 / 3.0 mm
        farther in)."""
        u, v = s.pixel
        edge = min(u, frame.width_px - 1 - u, v, frame.height_px - 1 - v)
        return edge >= self.config.border_radii * s.radius_px

    @staticmethod
    def _sightings_of(sightings: list[_Seen], near: list[int]) -> list[int]:
        """One sighting per capture (its likeliest: two Hough circles on one head are one
        measurement), those clear of the border when there are any."""
        best: dict[str, int] = {}
        for i in sorted(near):
            cid = sightings[i].capture
            if cid not in best or sightings[i].probability > sightings[best[cid]].probability:
                best[cid] = i
        chosen = sorted(best.values())
        clear = [i for i in chosen if sightings[i].clear]
        return clear or chosen

    def anomalies(self, dets: AnomalyDetections, topic: str) -> list[Defect]:
        normals = {g.surface: g.normal for g in dets.grids}
        grids = {g.surface: k for k, g in enumerate(dets.grids)}
        masks: dict[int, np.ndarray] = {}
        out = []
        for a in dets.accepted:
            on_wall = np.array(a.centroid_m)
            if a.surface in normals:  # the detector's centroid is on its surface's plane; the wall bulges
                k = grids[a.surface]
                labels = masks.setdefault(k, dets.mask(k))
                on_wall = self._centroid_on_wall(on_wall, dets.grids[k], labels == a.label)
            out.append(Defect(id=a.id, kind=a.kind, source=f"{topic}:{a.id}", surface=a.surface,
                              position_m=_vec(self._place(on_wall, normal=normals.get(a.surface),
                                                          views=[(v.capture_id, v.weight) for v in a.views])),
                              believed_m=_vec(a.centroid_m),
                              position_std_mm=self._std(self.config.anomaly_sigma_mm), normal=normals.get(a.surface),
                              frames=a.frames, area_mm2=a.area_mm2))
        for v in dets.volumetric:
            on_wall = np.array(v.centroid_m)
            if v.surface in normals:
                on_wall = self.model.onto_surface(on_wall, np.array(normals[v.surface]))
            out.append(Defect(id=v.id, kind="volumetric", source=f"{topic}:{v.id}", surface=v.surface,
                              position_m=_vec(self._place(on_wall, normal=normals.get(v.surface))),
                              believed_m=_vec(v.centroid_m),
                              position_std_mm=self._std(self.config.anomaly_sigma_mm), normal=normals.get(v.surface),
                              area_mm2=v.area_mm2, size_mm=v.height_mm))
        return out

    def _centroid_on_wall(self, centroid: np.ndarray, grid, cells: np.ndarray) -> np.ndarray:
        """The centroid of an anomaly's points on the wall: its cells (every so many of them) moved
        along the normal onto the local model, their mean offset applied to the plane centroid."""
        n = np.array(grid.normal)
        rows, cols = np.nonzero(cells)
        if not len(rows):
            return self.model.onto_surface(centroid, n)
        pick = np.unique(np.linspace(0, len(rows) - 1, min(len(rows), self.config.anomaly_samples)).astype(int))
        on_plane = grid.world(rows[pick], cols[pick])
        offsets = [float((self.model.onto_surface(p, n) - p) @ n) for p in on_plane]
        offsets = [o for o in offsets if o != 0.0]  # 0: no model points there to say
        return centroid + float(np.mean(offsets)) * n if offsets else self.model.onto_surface(centroid, n)

    def not_flat(self, report: GeometryReport, flatness: PointCloud, topic: str) -> list[Defect]:
        cells = flatness.xyz().astype(np.float64)
        if not len(cells) or not report.surfaces:
            return []
        dev = cloud_values(flatness, "deviation_mm").astype(float)
        threshold = report.surfaces[0].flatness_threshold_mm
        cell_m = float(np.median(cKDTree(cells).query(cells[: min(len(cells), 5000)], k=2)[0][:, 1]))
        beyond = np.flatnonzero(np.abs(dev) > threshold)
        if not len(beyond):
            return []
        pts = cells[beyond]
        pairs = cKDTree(pts).query_pairs(1.5 * cell_m, output_type="ndarray")
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
        _, label = connected_components(graph, directed=False)
        planes = [(s.id, np.array(s.normal), np.array(s.centroid_m)) for s in report.surfaces]
        out = []
        for k in range(label.max() + 1):
            idx = np.flatnonzero(label == k)
            area = len(idx) * (cell_m * 1e3) ** 2
            if area < self.config.min_region_mm2:
                continue
            d = dev[beyond[idx]]
            sid, n, c = min(planes, key=lambda pl: abs(float((pts[idx].mean(0) - pl[2]) @ pl[1])))
            surface_pts = pts[idx] + (d[:, None] * 1e-3) * n  # the cells are on the plane; the wall is off it
            centre = surface_pts.mean(axis=0)
            peak = float(d[np.argmax(np.abs(d))])
            out.append(Defect(id=f"not_flat_{len(out):02d}", kind="not_flat", source=f"{topic}:{sid}", surface=sid,
                              position_m=_vec(self._place(centre, normal=n)), believed_m=_vec(centre),
                              position_std_mm=self._std(cell_m * 1e3 / np.sqrt(12)), normal=_vec(n),
                              area_mm2=area, size_mm=peak))
        return out

    def one_per_defect(self, defects: list[Defect]) -> list[Defect]:
        """A volumetric defect where a screw is is that screw's head (a loose one stands out of the
        board): one physical defect, one entry, the screw's, keeping the relief's height."""
        screws = [d for d in defects if d.kind == "screw"]
        if not screws:
            return defects
        tree = cKDTree(np.array([d.position_m for d in screws]))
        out = []
        for d in defects:
            if d.kind == "volumetric":
                dist, k = tree.query(np.array(d.position_m))
                if dist < self.config.match_m:
                    if screws[k].size_mm is None:
                        screws[k].size_mm = d.size_mm
                    continue
            out.append(d)
        return out

