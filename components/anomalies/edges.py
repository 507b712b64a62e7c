"""One colour frame to surface-anomaly regions: the paper's 2-D pipeline (Sec. II-B).

Blur, then CLAHE (contrast-limited adaptive histogram equalisation, against the work light's
uneven falloff), Canny edges, and morphology that covers the regions where edges are dense: the
rougher texture of discoloration and the two lips of a crack. Pixels farther than ``max_depth_m``
are discarded (not on the wall). Among the remaining regions, the paper keeps those whose contour
area is more than one standard deviation above the mean (``rule="paper"``); ``rule="paper+min"``
also asks for ``min_area_mm2`` on the wall, which a frame of plain board needs (its largest
region, a screw head, is always above its own mean + 1 sigma); ``rule="min"`` (the default) asks
only for ``min_area_mm2``: a crack in the same frame as a stain is far below the frame's mean +
1 sigma, and the paper's rule loses it (measured: README, "Surface anomalies"). The pipeline itself is OpenCV's;
only the selection rule and the refinement are ours.

``refine``: a dense-edge region is wider than what it covers (morphology grows it by its kernel):
inside it, only the pixels whose colour departs from the board's (the frame's median outside every
region, in CIE Lab) by more than half the region's own departure are kept. Both the plain and the refined masks are measured against the truth
(README, "Surface anomalies").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class EdgeConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    blur_px: int = Field(5, ge=1, description="Gaussian kernel (odd) before CLAHE")
    clahe_clip: float = Field(2.0, gt=0)
    clahe_tiles: int = Field(8, ge=1)
    canny: tuple[float, float] = Field((20.0, 50.0), description="hysteresis thresholds, at least")
    canny_adaptive: tuple[float, float] = Field((2.5, 5.0), description="... and at least these multiples of the "
                                                "frame's median gradient (a dim frame's CLAHE lifts the grain)")
    canny_max: tuple[float, float] = Field((35.0, 70.0), description="... but no more (a brightly lit stain's own "
                                           "blotches raise the median; its rim must still be found)")
    close_mm: float = Field(14.0, gt=0, description="morphological closing that joins dense edges, on the wall")
    open_mm: float = Field(1.5, ge=0, description="opening after it: lone edge pixels out")
    max_depth_m: float = Field(0.5, gt=0, description="pixels farther are not on the wall (paper: 50 cm)")
    rule: Literal["paper", "paper+min", "min"] = "min"
    min_area_mm2: float = Field(150.0, ge=0, description="with rules paper+min and min: smaller regions are not anomalies")
    refine: bool = True
    colour_delta: float = Field(7.0, gt=0, description="refine: Lab distance from the board's colour")
    thin_mm: float = Field(15.0, gt=0, description="refine: regions thinner on average (cracks) are narrowed to "
                           "their colour; wider ones (stains) are their filled dense-edge region")
    even_light: float = Field(1.6, gt=1, description="a frame whose broad brightness varies less (p99/p1) is "
                              "evenly lit: fully reliable")
    harsh_light: float = Field(3.0, gt=1, description="... and this much or more: a shadowed frame, least reliable")
    least_reliable: float = Field(0.2, ge=0, le=1)


@dataclass
class Regions:
    mask: np.ndarray  # (h, w) bool: the anomaly pixels of this frame
    coverage: np.ndarray  # (h, w) float32: the share of each pixel the anomaly covers (its area's weight)
    valid: np.ndarray  # (h, w) bool: pixels on the wall (depth known and near enough)
    areas_mm2: list[float]  # every region's area, selected or not (for the rule)
    selected: list[int]  # indices into areas_mm2
    light_ratio: float  # p99 / p1 of the frame's broad brightness on the wall (shadows: high)
    reliability: float  # of this frame's 2-D evidence, from its light (see lighting_reliability)
    cut: np.ndarray | None = None  # (h, w) bool: anomaly pixels where its outline is the frame's edge (cut_pixels)


def _odd(n: float) -> int:
    n = max(1, int(round(n)))
    return n if n % 2 else n + 1


def pixel_area_mm2(depth: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Area each pixel covers on a surface square to the camera: (z/fx)(z/fy), in mm²."""
    return (depth * 1000.0) ** 2 / (fx * fy)


def dense_edges(rgb: np.ndarray, cfg: EdgeConfig, px_mm: float) -> np.ndarray:
    """The paper's blur -> CLAHE -> Canny -> morphology, as a bool mask of dense-edge regions."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    k = _odd(cfg.blur_px)
    blurred = cv2.GaussianBlur(grey, (k, k), 0)
    clahe = cv2.createCLAHE(clipLimit=cfg.clahe_clip, tileGridSize=(cfg.clahe_tiles, cfg.clahe_tiles))
    equalised = clahe.apply(blurred)
    gradient = np.abs(cv2.Sobel(equalised, cv2.CV_32F, 1, 0)) + np.abs(cv2.Sobel(equalised, cv2.CV_32F, 0, 1))
    median = float(np.median(gradient))
    low, high = (min(max(c, k * median), top) for c, k, top in zip(cfg.canny, cfg.canny_adaptive, cfg.canny_max))
    edges = cv2.Canny(equalised, low, high)
    close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_odd(cfg.close_mm / px_mm),) * 2)
    covered = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, close)
    covered = _fill_holes(covered)
    if cfg.open_mm > 0:
        opening = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_odd(cfg.open_mm / px_mm),) * 2)
        covered = cv2.morphologyEx(covered, cv2.MORPH_OPEN, opening)
    return covered > 0


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Closed outlines filled (a stain's rim closes around its smoother middle). A region the
    frame's edge cuts is closed along that edge first (between where it meets it), or its middle
    would leak out through the cut."""
    m = (mask > 0).astype(np.uint8)
    n, labels = cv2.connectedComponents(m, connectivity=8)
    closed = m.copy()
    for line, put in ((labels[0, :], lambda a, b: closed.__setitem__((0, slice(a, b)), 1)),
                      (labels[-1, :], lambda a, b: closed.__setitem__((-1, slice(a, b)), 1)),
                      (labels[:, 0], lambda a, b: closed.__setitem__((slice(a, b), 0), 1)),
                      (labels[:, -1], lambda a, b: closed.__setitem__((slice(a, b), -1), 1))):
        for label in np.unique(line[line > 0]):
            at = np.flatnonzero(line == label)
            put(at.min(), at.max() + 1)
    contours, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(out, contours, -1, 1, thickness=cv2.FILLED)
    return out


def select(areas: np.ndarray, rule: str, min_area: float) -> np.ndarray:
    """Indices of the regions that are anomalies: area > mean + 1 sigma (the paper), and with
    ``paper+min`` at least ``min_area``."""
    if not len(areas):
        return np.zeros(0, int)
    if rule == "min":
        return np.flatnonzero(areas >= min_area)
    keep = areas > areas.mean() + areas.std()
    if len(areas) == 1:
        keep[:] = True  # one region: nothing to compare it with; its size decides (paper+min)
    if rule == "paper+min":
        keep &= areas >= min_area
    return np.flatnonzero(keep)


def detect(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, cfg: EdgeConfig,
           exclude: np.ndarray | None = None) -> Regions:
    """This frame's anomaly pixels (see the module's docstring); ``exclude``: pixels not on the
    wall whatever their depth (an inside corner's other wall)."""
    valid = np.isfinite(depth) & (depth > 0) & (depth <= cfg.max_depth_m)
    if exclude is not None:
        valid &= ~exclude
    z = float(np.median(depth[valid])) if valid.any() else cfg.max_depth_m
    px_mm = 1000.0 * z / K[0, 0]
    covered = dense_edges(rgb, cfg, px_mm) & valid
    n, labels, stats, _ = cv2.connectedComponentsWithStats(covered.astype(np.uint8), connectivity=8)
    px_area = pixel_area_mm2(np.where(valid, depth, 0.0), K[0, 0], K[1, 1])
    areas = np.bincount(labels.ravel(), weights=px_area.ravel(), minlength=n)[1:]
    chosen = select(areas, cfg.rule, cfg.min_area_mm2)
    mask = np.isin(labels, chosen + 1)
    coverage = mask.astype(np.float32)
    if cfg.refine and mask.any():
        mask, coverage = _coverage(rgb, labels, chosen + 1, covered, valid, cfg.colour_delta,
                                   cfg.thin_mm / px_mm, cfg.min_area_mm2 / px_mm ** 2)
    ratio = light_ratio(rgb, valid)  # with the regions: a shadow's lit side is one of them
    return Regions(mask=mask, coverage=coverage, valid=valid, areas_mm2=[float(a) for a in areas], selected=[int(i) for i in chosen],
                   light_ratio=ratio, reliability=lighting_reliability(ratio, cfg), cut=cut_pixels(mask, valid))


def cut_pixels(mask: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``mask``'s outline pixels where its outline is not the anomaly's but the frame's: on the
    image's border, or against a pixel off the wall (past the depth cut, the other wall of a
    corner, the wall's end). A region is closed along the frame's edge before it is filled
    (``_fill_holes``), so a straight shadow line across a corner of the frame closes into a triangle
    as a stain cut by that corner does (seed 11: the lit side of the arm's shadow at wall_a's free
    end, in one frame only): what the frames saw of a candidate's outline is weighed in
    ``merge.SurfaceVotes._evidence``."""
    off = cv2.dilate((~valid).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    off[0, :] = off[-1, :] = off[:, 0] = off[:, -1] = True
    return rim(mask) & off


def rim(mask: np.ndarray) -> np.ndarray:
    """``mask``'s outline: its pixels with a neighbour (8-connected) outside it or past the array's border."""
    m = mask.astype(np.uint8)
    return (m > 0) & (cv2.erode(m, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) == 0)


def light_ratio(rgb: np.ndarray, board: np.ndarray) -> float:
    """How unevenly the board is lit: p99 / p1 of its brightness blurred over ~1/20 of the frame
    (the paper grain and the anomalies gone, the work light's falloff and cast shadows kept)."""
    if board.sum() < 100:
        return 1.0
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    sigma = max(rgb.shape[:2]) / 40
    f = board.astype(np.float32)
    broad = cv2.GaussianBlur(grey * f, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(f, (0, 0), sigma), 1e-3)
    lo, hi = np.percentile(broad[board], [1, 99])  # a lit corner a few percent of the frame counts
    return float(hi / max(lo, 1.0))


def lighting_reliability(ratio: float, cfg: EdgeConfig) -> float:
    """1 for an evenly lit frame, falling linearly to ``least_reliable`` for a harshly shadowed one:
    CLAHE evens the light only so far, and a shadow's lit side shows the paper's grain as edges."""
    x = (ratio - cfg.even_light) / max(cfg.harsh_light - cfg.even_light, 1e-6)
    return float(np.clip(1.0 - x * (1.0 - cfg.least_reliable), cfg.least_reliable, 1.0))


def _coverage(rgb: np.ndarray, labels: np.ndarray, chosen: np.ndarray, regions: np.ndarray, valid: np.ndarray,
              delta: float, thin_px: float, min_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(mask, coverage) of the chosen regions.

    A wide region whose colour departs from the board's by ``2 delta`` or more (its median) is a
    stain: its filled dense-edge region, wholly covered; a wide one that departs less is no stain,
    and only a crack in it is kept (its pixels darker than the board by ``2 delta``). A thin one (a crack,
    mean width under ``thin_px``: the morphology that covered it is wider than it) keeps the pixels
    whose Lab colour departs from the board's by more than half the region's own departure (its
    90th percentile, the crack's core: the edge at the half-way colour) and than ``delta``; its
    coverage unmixes each pixel between board and crack (departure over the core), so its sum, the
    area, measures a crack two pixels wide to the sub-pixel. The board's colour is local (the wall
    pixels outside every region, blurred over ~1/8 of the frame and carried into the regions), as
    the work light's falloff and shadows change it across a frame."""
    mask = np.zeros(labels.shape, bool)
    coverage = np.zeros(labels.shape, np.float32)
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    board = valid & ~cv2.dilate(regions.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if board.sum() >= 100:
        sigma = max(rgb.shape[:2]) / 8
        weight = cv2.GaussianBlur(board.astype(np.float32), (0, 0), sigma)
        local = cv2.GaussianBlur(lab * board[..., None], (0, 0), sigma) / np.maximum(weight, 1e-4)[..., None]
        local[weight < 1e-3] = np.median(lab[board], axis=0)  # far from any board pixel: the frame's
        distance = np.linalg.norm(lab - local, axis=2)
    for label in chosen:
        region = labels == label
        if board.sum() < 100:
            mask |= region
            coverage[region] = 1.0
            continue
        wide, d = _mean_width_px(region) >= thin_px, distance[region]
        if wide and np.median(d) >= 2 * delta:  # a stain: its colour departs throughout
            mask |= region
            coverage[region] = 1.0
            continue
        # a crack, or a wide region of nearly the board's colour (seed 7: a taped joint's whiter band
        # that a crack and the frame's edge closed in): there only the crack, darker than the board
        # by as much as a stain departs from it, in pieces of an anomaly's size
        floor = 2 * delta if wide else delta
        core = max(float(np.percentile(d, 90)), 2 * delta)
        keep = region & (distance > max(floor, 0.5 * core))
        if wide:
            keep = _pieces_of(keep & (lab[..., 0] < local[..., 0]), min_px)
            region = region & (cv2.dilate(keep.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
        mask |= keep
        partly = region & (distance > floor)
        coverage[partly] = np.maximum(coverage[partly], np.clip(distance[partly] / core, 0.0, 1.0))
    return mask, coverage


def _pieces_of(mask: np.ndarray, min_px: float) -> np.ndarray:
    """``mask``'s connected pieces of at least ``min_px`` pixels."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return np.isin(labels, np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_px) + 1)


def _mean_width_px(region: np.ndarray) -> float:
    """Area over length (the longer side of its minimum-area rectangle)."""
    rows, cols = np.nonzero(region)
    (_, _), (w, h), _ = cv2.minAreaRect(np.column_stack([cols, rows]).astype(np.float32))
    return len(rows) / max(w, h, 1.0)
