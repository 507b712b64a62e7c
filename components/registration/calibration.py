"""Self-calibration: the robot's joint-origin errors from the screw heads it saw from several postures.

Written here (no library estimates an arm-on-a-track's origin errors from point sightings). Why it
is needed: the believed D415 poses are 1-3.6 mm off along the wall (seed 7: +2.3..+3.3 mm on one
wall, +1 mm on the other; smoothly with the posture), and nothing else the robot senses sees that:
ICP between frames of a flat wall cannot say where along it a frame is, and the Kinect's site
model is good to centimetres. A thin crack's mask is halved by such a shift.

A screw seen from two postures is seen at two believed places; the difference is the two poses'
error difference. For small errors that is linear in the origin errors ``theta``
(``components.robot.origins``: the chain of the sensor frame; ``J_i`` the twist of capture i's
pose per unit error): a sighting at believed ``p`` really is at ``p + v + w x p``, (v, w) = J_i theta.
The estimate is the maximum a posteriori one, a linear least-squares problem in ``theta`` and the
screws' positions ``P_j``:

    sum_ij |W_ij (p_ij + [I, -[p_ij]x] J_i theta - P_j)|^2 + |theta / sigma|^2

``W_ij`` whitens a sighting's error (``across_mm`` across the camera ray: the head's centre in the
image; ``along_mm`` along it: the stereo depth), ``sigma`` is the spec's size of each error (a
prior a calibrated robot's data sheet states). Sightings then farther than ``outlier`` whitened
units from their screw are dropped and the problem solved once more. What no sighting can tell
(the whole site moved alike: the track's placement, most of the base) the prior keeps at zero.

Surveyed control points (the site's targets on the floor, ``components.survey``) fix what screws
cannot: a target's sighting at believed ``p`` really is at its surveyed centre ``C``, so it adds
``|W (p + [I, -[p]x] J_i theta - C)|^2`` with no unknown point, whitened by the sighting's
error (``control_across_mm`` across the ray: a saddle point found to a tenth of a pixel;
``along_mm`` along it) and the survey's own (``sigma_mm`` of each point, isotropic).

Whether the estimate is applied is decided on screws it was not fitted to (``folds``-fold, by
screw): each fold's screws are left out, the errors estimated from the others, and the left-out
screws' sightings judged by how well they then agree. Only when that held-out disagreement falls
by ``min_held_out_gain`` is the calibration applied; otherwise the believed poses are kept (noise
always explains a little of itself in the fit: seed 11's run, in-sample 0.73 -> 0.65 mm, left out
0.73 -> 0.69, not applied; seed 7's 1.03 -> 0.67, left out 0.73, applied).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from components.robot.origins import Corrected, OriginParameters
from schemas.registration import OriginEstimate, RobotCalibration
from schemas.robot import RobotSpec


class CalibrationConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    enabled: bool = Field(True, description="off: the believed poses are kept")
    frame: str = Field("d415_optical", description="the sensor whose sightings are used, and whose chain is estimated")
    across_mm: float = Field(0.5, gt=0, description="a sighting's error across its camera ray (1 sigma)")
    along_mm: float = Field(2.0, gt=0, description="... along it (the stereo depth)")
    outlier: float = Field(4.0, gt=0, description="sightings farther from their screw (whitened) are dropped")
    min_screws: int = Field(3, ge=1, description="fewer screws seen twice: nothing is estimated")
    wall_m: float = Field(0.4, gt=0, description="the correction is reported at this distance along the optical axis")
    folds: int = Field(5, ge=0, description="held-out check: screws left out per fold (0: applied unchecked)")
    min_held_out_gain: float = Field(0.1, ge=0, lt=1, description="applied only when the left-out screws' "
                                     "disagreement falls by this share")
    control_across_mm: float = Field(0.2, gt=0, description="a control point's sighting error across its ray (1 sigma)")


@dataclass
class Calibration:
    """The estimated origin errors of one sensor's chain, and what they do to its believed poses."""

    parameters: OriginParameters
    theta: np.ndarray
    report: RobotCalibration

    @property
    def applied(self) -> bool:
        return self.report.applied

    def __post_init__(self):
        self._corrected = Corrected(self.parameters.errors(self.theta), self.parameters.frame)

    def correction(self, joints) -> np.ndarray:
        """World transform believed -> calibrated pose of the frame at these joint readings."""
        return self._corrected.correction(joints)


def _point_jacobian(p: np.ndarray) -> np.ndarray:
    return np.hstack([np.eye(3), -pin.skew(p)])


@dataclass
class _Sighting:
    capture: str
    point: np.ndarray  # believed world position
    screw: int  # column of its screw
    twist: np.ndarray  # (6, K): the capture pose's twist per unit error
    ray: np.ndarray  # unit, from the camera
    W: np.ndarray  # (3, 3) whitening: across and along the ray

    def moved(self, theta: np.ndarray) -> np.ndarray:
        return self.point + _point_jacobian(self.point) @ self.twist @ theta


@dataclass(frozen=True)
class Reference:
    """A control point's sighting: capture, believed world position, surveyed centre, its 1 sigma (m)."""

    capture: str
    point: np.ndarray
    surveyed: np.ndarray
    sigma_m: float


def _whitening(ray: np.ndarray, across_m: float, along_m: float, isotropic_m: float = 0.0) -> np.ndarray:
    """W with W.T @ W the inverse covariance of a point's error: ``across_m`` across the unit
    ``ray``, ``along_m`` along it, plus ``isotropic_m`` in every direction."""
    along = np.outer(ray, ray)
    if isotropic_m == 0:
        return (np.eye(3) - along) / across_m + along / along_m
    cov = (np.eye(3) - along) * across_m ** 2 + along * along_m ** 2 + np.eye(3) * isotropic_m ** 2
    vals, vecs = np.linalg.eigh(cov)
    return (vecs / np.sqrt(vals)).T


def self_calibrate(sightings: list[tuple[str, np.ndarray]], screws: list[np.ndarray], joints: dict[str, list[float]],
                   spec: RobotSpec, config: CalibrationConfig = CalibrationConfig(),
                   match_m: float = 0.01, references: list[Reference] = ()) -> Calibration | None:
    """``sightings``: (capture id, believed world position) of screw heads; ``screws``: the screws'
    believed positions (each sighting within ``match_m`` of one is of it); ``joints``: every
    capture's joint readings; ``references``: control points' sightings. None when too few screws
    were seen from two captures."""
    from components.arm.kinematics import Kinematics

    params = OriginParameters.of(spec, config.frame)
    if not config.enabled or not len(params.names) or not len(screws):
        return None
    tree = cKDTree(np.asarray(screws, float))
    matched = []
    for cid, p in sightings:
        d, j = tree.query(np.asarray(p, float))
        if d <= match_m and cid in joints:
            matched.append((cid, np.asarray(p, float), int(j)))
    captures_of: dict[int, set] = {}
    for cid, _, j in matched:
        captures_of.setdefault(j, set()).add(cid)
    twice = sorted(j for j, c in captures_of.items() if len(c) >= 2)
    if len(twice) < config.min_screws:
        return None
    column = {j: i for i, j in enumerate(twice)}
    matched = [m for m in matched if m[2] in column]
    references = [r for r in references if r.capture in joints]
    cids = sorted({cid for cid, _, _ in matched} | {r.capture for r in references})
    twists = dict(zip(cids, params.twists([np.asarray(joints[c], float) for c in cids])))
    kin = Kinematics()
    eye = {c: kin.fk(np.asarray(joints[c], float), config.frame).translation for c in cids}
    obs = []
    for cid, p, j in matched:
        r = (p - eye[cid]) / np.linalg.norm(p - eye[cid])
        W = _whitening(r, config.across_mm / 1000, config.along_mm / 1000)
        obs.append(_Sighting(cid, p, column[j], twists[cid], r, W))
    refs = []
    for ref in references:
        r = (ref.point - eye[ref.capture]) / np.linalg.norm(ref.point - eye[ref.capture])
        W = _whitening(r, config.control_across_mm / 1000, config.along_mm / 1000, ref.sigma_m)
        refs.append((_Sighting(ref.capture, np.asarray(ref.point, float), -1, twists[ref.capture], r, W),
                     np.asarray(ref.surveyed, float)))
    K, M = len(params.names), len(twice)

    def solve(keep: np.ndarray, keep_refs: np.ndarray | None = None) -> np.ndarray:
        rows, rhs = [], []
        for o in (o for o, k in zip(obs, keep) if k):
            A = np.zeros((3, K + 3 * M))
            A[:, :K] = _point_jacobian(o.point) @ o.twist
            A[:, K + 3 * o.screw: K + 3 * o.screw + 3] = -np.eye(3)
            rows.append(o.W @ A)
            rhs.append(o.W @ -o.point)
        for (o, C), k in zip(refs, np.ones(len(refs), bool) if keep_refs is None else keep_refs):
            if k:  # a known point: only the errors are unknown
                A = np.zeros((3, K + 3 * M))
                A[:, :K] = _point_jacobian(o.point) @ o.twist
                rows.append(o.W @ A)
                rhs.append(o.W @ (C - o.point))
        prior = np.zeros((K, K + 3 * M))
        prior[:, :K] = np.diag(1.0 / params.sigma)
        return np.linalg.lstsq(np.vstack(rows + [prior]), np.concatenate(rhs + [np.zeros(K)]), rcond=None)[0]

    x = solve(np.ones(len(obs), bool))
    P = x[K:].reshape(M, 3)
    keep = np.array([np.linalg.norm(o.W @ (o.moved(x[:K]) - P[o.screw])) <= config.outlier for o in obs])
    if keep.sum() >= 2 * config.min_screws:
        x = solve(keep)
    theta = x[:K]
    used = [o for o, k in zip(obs, keep) if k]
    held_before, held_after = _held_out(obs, keep, solve, K, M, config.folds, refs)
    applied = held_before is None or held_after <= (1 - config.min_held_out_gain) * held_before
    report = RobotCalibration(
        frame=config.frame, screws=len({o.screw for o in used}), sightings=len(used), rejected=int((~keep).sum()),
        control_points=len({tuple(C) for _, C in refs}),
        control_point_error_mm=_reference_rms(refs, np.zeros(K)) if refs else None,
        control_point_error_after_mm=_reference_rms(refs, theta) if refs else None,
        residual_before_mm=_across_rms(used, np.zeros(K)), residual_after_mm=_across_rms(used, theta),
        held_out_before_mm=held_before, held_out_after_mm=held_after, applied=applied)
    if applied:
        report.origins = _estimates(params, theta)
    else:
        theta = np.zeros(K)
    cal = Calibration(params, theta, report)
    moved = []
    for c in cids:
        pose = kin.fk(np.asarray(joints[c], float), config.frame).homogeneous
        wall = pose[:3, 3] + config.wall_m * pose[:3, 2]
        C = cal.correction(joints[c])
        moved.append(float(np.linalg.norm(C[:3, :3] @ wall + C[:3, 3] - wall) * 1e3))
    report.correction_median_mm, report.correction_max_mm = float(np.median(moved)), float(np.max(moved))
    return cal


def _held_out(obs: list[_Sighting], keep: np.ndarray, solve, K: int, M: int,
              folds: int, refs=()) -> tuple[float | None, float | None]:
    """rms across-ray disagreement of each fold's screws, believed and with the errors estimated
    from the other folds' screws alone (None when there are too few screws to fold); with two
    control points or more, each one's sightings too, against its surveyed centre, with the errors
    estimated from the others (every screw kept): that is the site-frame error screws cannot see."""
    if folds < 2 or M < 2 * folds:
        return None, None
    before, after = [], []
    for f in range(folds):
        out = np.array([o.screw % folds == f for o in obs])
        theta = solve(keep & ~out)[:K]
        held = [o for o, k, h in zip(obs, keep, out) if k and h]
        n = len(held)
        before.append((_across_rms(held, np.zeros(K)) ** 2, n))
        after.append((_across_rms(held, theta) ** 2, n))
    points = sorted({tuple(C) for _, C in refs})
    for P in points if len(points) >= 2 else []:
        mine = np.array([tuple(C) == P for _, C in refs])
        theta = solve(keep, ~mine)[:K]
        held = [r for r, m in zip(refs, mine) if m]
        before.append((_reference_rms(held, np.zeros(K)) ** 2, len(held)))
        after.append((_reference_rms(held, theta) ** 2, len(held)))
    rms = lambda parts: float(np.sqrt(sum(v * n for v, n in parts) / max(sum(n for _, n in parts), 1)))  # noqa: E731
    return rms(before), rms(after)


def _reference_rms(refs, theta: np.ndarray) -> float:
    """rms across-ray distance of control points' sightings from their surveyed centres (mm)."""
    d2 = []
    for o, C in refs:
        e = o.moved(theta) - C
        d2.append(float(np.sum((e - (e @ o.ray) * o.ray) ** 2)))
    return float(np.sqrt(np.mean(d2)) * 1e3) if d2 else 0.0


def _across_rms(obs: list[_Sighting], theta: np.ndarray) -> float:
    """rms across-ray distance of the sightings from their screw's mean (mm)."""
    by_screw: dict[int, list[_Sighting]] = {}
    for o in obs:
        by_screw.setdefault(o.screw, []).append(o)
    d2 = []
    for seen in by_screw.values():
        moved = np.array([o.moved(theta) for o in seen])
        for o, e in zip(seen, moved - moved.mean(axis=0)):
            d2.append(float(np.sum((e - (e @ o.ray) * o.ray) ** 2)))
    return float(np.sqrt(np.mean(d2)) * 1e3) if d2 else 0.0


def _estimates(params: OriginParameters, theta: np.ndarray) -> list[OriginEstimate]:
    errors = params.errors(theta)
    return [OriginEstimate(joint=j, translation_mm=tuple(float(v) for v in d * 1e3),
                           rotation_deg=tuple(float(v) for v in np.degrees(r)))
            for j, (d, r) in errors.origins.items()]


class AlongSurface:
    """The calibration's correction of a detection, along its surface only: the local model already
    placed it across the surface (ICP between frames pins that), the calibration is what says
    where along it. For a point seen in one capture that capture's correction; for one blended
    from several frames that names them (an anomaly's ``views``) their corrections, weighted as the
    blend weighted them; otherwise (a flatness region of the dense cloud) the corrections of the
    ``blend`` frames nearest it, by inverse squared distance of their centres (``centres``: the
    frames such a detection was made of; a sighting's own capture need not be among them).

    Why the named frames: seed 3's crack_01 was mosaicked from four close-scan frames, but its
    nearest centres were two scan-stage frames at another posture; their corrections moved its mask
    2.2 mm the wrong way (IoU 0.69 -> 0.37), the four frames' own 0.7 mm."""

    def __init__(self, calibration: Calibration, joints: dict[str, list[float]], centres: dict[str, np.ndarray],
                 blend: int = 4):
        self.calibration = calibration
        self.ids = [c for c in sorted(centres) if c in joints]
        self.C = {c: calibration.correction(q) for c, q in sorted(joints.items())}
        self.tree = cKDTree(np.array([centres[c] for c in self.ids])) if self.ids else None
        self.blend = blend

    def shift(self, p: np.ndarray, normal, capture: str | None = None, views=()) -> np.ndarray:
        """``views``: (capture id, weight) of the frames a blended detection was made of."""
        p = np.asarray(p, float)
        named = [(c, w) for c, w in views if c in self.C and w > 0]
        if capture in self.C:
            C = self.C[capture]
        elif named:
            C = sum(w * self.C[c] for c, w in named) / sum(w for _, w in named)  # small corrections: linear blend
        elif self.tree is not None:
            d, idx = self.tree.query(p, k=min(self.blend, len(self.ids)))
            d, idx = np.atleast_1d(d), np.atleast_1d(idx)
            w = 1.0 / (d ** 2 + 1e-4)
            C = sum(wi * self.C[self.ids[i]] for wi, i in zip(w, idx)) / w.sum()  # small corrections: linear blend
        else:
            return np.zeros(3)
        delta = C[:3, :3] @ p + C[:3, 3] - p
        if normal is None:
            return delta
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        return delta - (delta @ n) * n
