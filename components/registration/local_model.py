"""Common-source registration: dense frames, one after the other, onto the local model they build.

Each D415 frame arrives in the world through the pose the robot believes (a millimetre or so off,
differently for each arm posture). It is thinned (``icp_m``) and registered onto the part of the
local model it overlaps (point-to-plane ICP, coarse to fine, the model's normals), and only
the degrees of freedom its geometry pins down are corrected (``icp.constrained``: a frame of a
flat wall cannot say where along the wall it is). A correction larger than the calibration can
explain (``max_correction_*``), or a frame overlapping too little of the model, keeps its believed
pose. The corrected frame joins the fused model (``spacing_m``). The first frame anchors the model.

``correction_at(p)``: the correction for a point a detector lifted from these frames, blended from
the frames nearest it (inverse-distance weights on their corrections taken about ``p``).
"""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from components.registration.cicp import thinned
from components.registration.icp import (constrained, estimate_normals, gauss_newton, pose_error,
                                         transform_of_twist, transform_points, twist_about)
from schemas.registration import FrameCorrection


class LocalModelConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    spacing_m: float = Field(0.003, gt=0, description="the fused local model's spacing")
    icp_m: float = Field(0.006, gt=0, description="frames and model are thinned to this for ICP")
    schedule_m: tuple[float, ...] = Field((0.02, 0.008, 0.004), description="ICP correspondence distances")
    min_fitness: float = Field(0.1, ge=0, le=1, description="overlapping less of the model: believed pose kept")
    min_pairs: int = Field(500, ge=10, description="fewer matched points: believed pose kept")
    max_correction_mm: float = Field(8.0, gt=0, description="larger: not a calibration error, believed pose kept")
    max_correction_deg: float = Field(0.5, gt=0)
    min_share: float = Field(0.02, gt=0, lt=1, description="see icp.constrained")
    blend_frames: int = Field(4, ge=1, description="frames blended for correction_at")
    prior_deg: float | None = Field(0.06, gt=0, description="a frame's believed pose is this good in rotation "
                                    "(1 sigma per axis; None: no prior): chained frames cannot drift in tilt")
    prior_mm: float = Field(1.0, gt=0, description="... and in translation")
    noise_mm: float = Field(1.0, gt=0, description="the D415 points' noise, the scale the prior is weighed in")


class LocalModel:
    def __init__(self, config: LocalModelConfig = LocalModelConfig()):
        self.config = config
        self._chunks: list[np.ndarray] = []
        self._points: np.ndarray | None = None
        self.frames: list[FrameCorrection] = []
        self._T: list[np.ndarray] = []
        self._centres: list[np.ndarray] = []
        self._tree: cKDTree | None = None

    @property
    def points(self) -> np.ndarray:
        if self._points is None:
            self._points = thinned(np.concatenate(self._chunks), self.config.spacing_m) if self._chunks \
                else np.zeros((0, 3))
            self._chunks = [self._points] if len(self._points) else []
        return self._points

    def add(self, capture_id: str, world_points: np.ndarray) -> FrameCorrection:
        c = self.config
        frame = thinned(world_points, c.icp_m)
        centre = frame.mean(axis=0) if len(frame) else np.zeros(3)
        T, fitness, rmse, dof = np.eye(4), 0.0, 0.0, 0
        target = self._overlapping(frame)
        if len(target) > 100 and len(frame) > 100:
            normals = estimate_normals(target, radius_m=3 * c.icp_m)
            prior = None if c.prior_deg is None else (np.radians(c.prior_deg), c.prior_mm / 1000)
            a = gauss_newton(frame, target, normals, schedule_m=c.schedule_m, prior=prior, noise_m=c.noise_mm / 1000)
            fitness, rmse = a.fitness, a.rmse_m
            if fitness >= c.min_fitness and len(a.pairs) >= c.min_pairs:
                moved = transform_points(a.transform, frame[a.pairs[:, 0]])
                T, dof = constrained(a.transform, moved, normals[a.pairs[:, 1]], centre, c.min_share)
                rot, trans = pose_error(T, np.eye(4), centre)
                if trans * 1e3 > c.max_correction_mm or rot > c.max_correction_deg:
                    T, dof = np.eye(4), 0
        rot, trans = pose_error(T, np.eye(4), centre)
        fc = FrameCorrection(capture_id=capture_id, translation_mm=1e3 * trans, rotation_deg=rot, constrained=dof,
                             fitness=fitness, rmse_mm=1e3 * rmse, centre_m=tuple(centre.tolist()),
                             transform=tuple(tuple(float(v) for v in row) for row in T))
        self.frames.append(fc)
        self._T.append(T)
        self._centres.append(centre)
        self._chunks.append(thinned(transform_points(T, world_points), c.spacing_m))
        self._points, self._tree = None, None
        return fc

    def _overlapping(self, frame: np.ndarray, margin_m: float = 0.03) -> np.ndarray:
        if not self._chunks or not len(frame):
            return np.zeros((0, 3))
        model = self.points
        lo, hi = frame.min(axis=0) - margin_m, frame.max(axis=0) + margin_m
        near = model[np.all((model >= lo) & (model <= hi), axis=1)]
        return thinned(near, self.config.icp_m)

    def _kdtree(self) -> cKDTree | None:
        """The fused model's KD-tree, built once per model state (adding a frame drops it)."""
        if self._tree is None and len(self.points):
            self._tree = cKDTree(self.points)
        return self._tree

    def normal_at(self, p: np.ndarray, radius_m: float = 0.04) -> np.ndarray | None:
        """The model's surface normal around ``p`` (PCA of its points within ``radius_m``)."""
        tree = self._kdtree()
        if tree is None:
            return None
        near = self.points[tree.query_ball_point(np.asarray(p, float), radius_m)]
        if len(near) < 10:
            return None
        return np.linalg.eigh(np.cov((near - near.mean(0)).T))[1][:, 0]

    def onto_surface(self, p: np.ndarray, normal: np.ndarray, radius_m: float = 0.015, reach_m: float = 0.06) -> np.ndarray:
        """``p`` moved along ``normal`` onto the model's surface (the median offset of the model points
        within ``radius_m`` of that line, up to ``reach_m`` off): a point a detector put on a fitted
        plane, back on the wall as it bulges."""
        p, n = np.asarray(p, float), np.asarray(normal, float) / np.linalg.norm(normal)
        tree = self._kdtree()
        if tree is None:
            return p
        near = self.points[tree.query_ball_point(p, np.hypot(radius_m, reach_m))]
        if not len(near):
            return p
        along = (near - p) @ n
        side = np.linalg.norm((near - p) - along[:, None] * n, axis=1)
        keep = (side <= radius_m) & (np.abs(along) <= reach_m)
        return p + float(np.median(along[keep])) * n if keep.sum() >= 5 else p

    def correction(self, capture_id: str) -> np.ndarray | None:
        for fc, T in zip(self.frames, self._T):
            if fc.capture_id == capture_id:
                return T
        return None

    def correction_at(self, p: np.ndarray) -> np.ndarray:
        if not self._T:
            return np.eye(4)
        p = np.asarray(p, float)
        k = min(self.config.blend_frames, len(self._T))
        d, idx = cKDTree(np.array(self._centres)).query(p, k=k)
        d, idx = np.atleast_1d(d), np.atleast_1d(idx)
        w = 1.0 / (d ** 2 + 1e-4)
        xi = sum(wi * twist_about(self._T[i], p) for wi, i in zip(w, idx)) / w.sum()
        return transform_of_twist(xi, p)
