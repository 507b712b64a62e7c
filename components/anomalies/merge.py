"""Frames' anomaly pixels, merged on each surface's (s, t) grid (merging across views).

Every wall pixel of a frame is lifted to the world by its depth, the published intrinsics and
the believed pose, and dropped on the surface whose plane it lies on (within ``assign_m``, inside
the extent). A cell counts the frames that saw it and the frames that flagged it (2-D), and sums
the lifted (fused stereo + laser) depth's residuals from each frame's smooth surface (3-D:
``relief.relief_map``). A cell is a candidate where at least ``vote`` of its frames flagged it
(the 2-D decision: an anomaly cut by one frame's edge is whole in the next); connected cells
(within ``join_m``) are one candidate. Its cells and its area (mm², from the frames' pixels: depth
and intrinsics) are blended from the frames, each weighted by how near its optical axis it saw
them; its kind from its shape (a crack is long and thin: mean width = area / length under
``crack_width_mm``). Whether it is a defect is then the evidence's (``fusion``): each frame
that saw it and the 3-D relief, combined by Dempster's rule.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from components.anomalies.continuity import linked
from components.anomalies.creases import facing
from components.anomalies.edges import pixel_area_mm2, rim
from components.anomalies.fusion import FusionConfig, fuse, view_weight
from components.anomalies.grid import Surface, lift_pixels, shifted
from components.anomalies.relief import ReliefConfig, relief_map
from schemas.inspection import AnomalyDetection, AnomalyDetections, AnomalyView, VolumetricDefect, mask_png


@dataclass
class Footprint:
    """What one frame left on one surface: the outline of the cells it could judge (its pixels away
    from its edge), the cell its optical axis met, and the cells it flagged with the wall area
    (mm²) its pixels there cover."""

    hull: np.ndarray  # (n, 1, 2) int32, (col, row)
    centre: tuple[float, float]  # (row, col)
    flagged: np.ndarray  # flat indices of the cells with flagged pixels
    flagged_mm2: np.ndarray  # per such cell: the wall area of its flagged pixels
    majority: np.ndarray  # per such cell: most of its pixels flagged (the cell is the anomaly's)
    reliability: float  # of its 2-D evidence (its light)
    placed: np.ndarray | None = None  # per such cell: share of its flagged pixels whose depth was measured
    capture_id: str = ""
    cut: np.ndarray | None = None  # flat indices of the flagged cells where its region's outline was its own edge

    def placed_share(self, cells: np.ndarray) -> float:
        """Of its flagged cells among ``cells``, the share it placed by measured depth (1: all)."""
        if self.placed is None:
            return 1.0
        at = np.isin(self.flagged, cells)
        return float(self.placed[at].mean()) if at.any() else 1.0

    def sees(self, row: float, col: float) -> bool:
        return cv2.pointPolygonTest(self.hull, (float(col), float(row)), False) >= 0

    def judges(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Which of these cells lie inside the outline of what it could judge."""
        r0, c0 = int(rows.min()), int(cols.min())
        local = np.zeros((int(rows.max()) - r0 + 1, int(cols.max()) - c0 + 1), np.uint8)
        cv2.fillPoly(local, [self.hull - np.array([c0, r0], np.int32)], 1)
        return local[rows - r0, cols - c0] > 0

    def weight(self, rows: np.ndarray, cols: np.ndarray, reach_cells: float) -> np.ndarray:
        """Its say in the blend at these cells: by how near its optical axis it saw them (falling to
        0.05 at ``reach_cells`` from it), 0 outside what it could judge."""
        near = np.clip(1.0 - np.hypot(rows - self.centre[0], cols - self.centre[1]) / reach_cells, 0.05, 1.0)
        return near * self.judges(rows, cols)


class SurfaceVotes:
    def __init__(self, surfaces: list[Surface], assign_m: float = 0.06, vote: float = 0.5, max_normal_deg: float = 30.0,
                 judge_margin_px: int = 12, feather_m: float = 0.3, join_m: float = 0.015,
                 min_area_mm2: float = 150.0, crack_width_mm: float = 12.0, fusion: FusionConfig = FusionConfig(),
                 relief_config: ReliefConfig = ReliefConfig(), align_m: float = 0.0, area_reach_m: float | None = None,
                 link_m: float = 0.0):
        self.surfaces = surfaces
        self.fusion = fusion
        self.cos_normal = float(np.cos(np.radians(max_normal_deg)))
        self.judge_margin_px, self.feather_m = judge_margin_px, feather_m
        # pieces of one anomaly closer than this are one (a crack the views split where they meet)
        self.join_cells = 2 * int(round(join_m / 2 / surfaces[0].px_m)) + 1 if surfaces else 1
        self.assign_m, self.vote = assign_m, vote
        self.align_cells = int(round(align_m / surfaces[0].px_m)) if surfaces else 0
        self.link_cells = link_m / surfaces[0].px_m if surfaces else 0.0
        self.area_reach_cells = None if area_reach_m is None or not surfaces else int(round(area_reach_m / surfaces[0].px_m))
        self.min_area_mm2, self.crack_width_mm = min_area_mm2, crack_width_mm
        self.seen = [np.zeros(s.width * s.height, np.uint16) for s in surfaces]
        self.hits = [np.zeros(s.width * s.height, np.uint16) for s in surfaces]
        self.residual_sum = [np.zeros(s.width * s.height) for s in surfaces]
        self.residual_count = [np.zeros(s.width * s.height, np.uint32) for s in surfaces]
        self.relief_config = relief_config
        self.footprints: list[list[Footprint]] = [[] for _ in surfaces]
        self.frames = 0

    def add(self, mask: np.ndarray, valid: np.ndarray, depth: np.ndarray, K: np.ndarray, D: np.ndarray,
            world_from_camera: np.ndarray, reliability: float = 1.0, coverage: np.ndarray | None = None,
            residual_mm: np.ndarray | None = None, measured: np.ndarray | None = None, capture_id: str = "",
            cut: np.ndarray | None = None) -> None:
        """One frame: its wall pixels (``valid``, their ``depth`` the fused one) and, among them,
        its anomaly pixels (``mask``; ``coverage``: how much of each the anomaly covers, for areas).
        ``measured``: the pixels whose depth the sensor measured (the rest were filled from the
        wall's plane: placed on the wall by assumption); ``cut``: the anomaly pixels where its outline is the
        frame's edge (``edges.cut_pixels``)."""
        points, pixel = lift_pixels(depth, K, D, world_from_camera, valid)
        flagged = mask.ravel()[pixel]
        by_depth = measured.ravel()[pixel] if measured is not None else np.ones(len(pixel), bool)
        at_cut = cut.ravel()[pixel] if cut is not None else np.zeros(len(pixel), bool)
        cover = (coverage if coverage is not None else mask).ravel()[pixel].astype(np.float64)
        residual = residual_mm.ravel()[pixel] if residual_mm is not None else np.full(len(pixel), np.nan)
        # near the edge of what a frame saw, an anomaly is cut and its edges do not close: a frame
        # says "not an anomaly" only for the pixels at least ``judge_margin_px`` inside (it may
        # still say "anomaly" anywhere)
        m = self.judge_margin_px
        judged = cv2.erode(np.pad(valid, 1).astype(np.uint8), np.ones((2 * m + 1, 2 * m + 1), np.uint8))[1:-1, 1:-1]
        judging = judged.ravel()[pixel] > 0
        normals = facing(depth, K, world_from_camera, pixel)
        z = depth.ravel()[pixel]
        square_mm2 = cover * pixel_area_mm2(z, K[0, 0], K[1, 1])
        rays = points - world_from_camera[:3, 3]
        rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-9)
        off_axis = rays @ world_from_camera[:3, 2]  # cos of the ray's angle to the optical axis
        self.frames += 1
        for k, surface in enumerate(self.surfaces):
            idx, cell = surface.cells(points, self.assign_m)
            keep = normals[idx] @ surface.normal >= self.cos_normal
            idx, cell = idx[keep], cell[keep]
            if len(idx) < 3:
                continue
            # a pixel's footprint on the surface: (z/fx)(z/fy) on a plane square to the optical axis,
            # x cos(off axis) / cos(incidence) on this one (a view tilted 25 deg saw 10 % less area)
            incidence = np.maximum(np.abs(rays[idx] @ surface.normal), 0.3)
            footprint_mm2 = square_mm2[idx] * off_axis[idx] / incidence
            on = flagged[idx]
            # a cell is flagged by this frame when most of its pixels there are (a thin crack's
            # edge pixels, a cell partly on it, do not widen it)
            size = len(self.seen[k])
            counted = judging[idx] | on
            pixels_in = np.bincount(cell[counted], minlength=size)
            flagged_in = np.bincount(cell[on], minlength=size)
            hit = flagged_in * 2 > pixels_in
            self.seen[k] += pixels_in > 0
            self.hits[k] += hit
            r = residual[idx]
            judged_3d = np.isfinite(r)  # NaN: no measured depth there, or a one-sided fit
            self.residual_sum[k] += np.bincount(cell[judged_3d], weights=r[judged_3d], minlength=size)
            self.residual_count[k] += np.bincount(cell[judged_3d], minlength=size).astype(np.uint32)
            judged_cells = cell[judging[idx]]
            if len(judged_cells) < 3:
                judged_cells = cell
            rows, cols = np.divmod(judged_cells, surface.width)
            hull = cv2.convexHull(np.stack([cols, rows], 1).astype(np.int32))  # what it could judge
            centre = self._centre(surface, world_from_camera)
            partly = cover[idx] > 0
            area_in = np.bincount(cell[partly], weights=footprint_mm2[partly], minlength=size)
            cells = np.flatnonzero(flagged_in | (area_in > 0))
            placed_in = np.bincount(cell[on & by_depth[idx]], minlength=size)
            placed = np.where(flagged_in[cells] > 0, placed_in[cells] / np.maximum(flagged_in[cells], 1), 1.0)
            cut_cells = np.unique(cell[on & at_cut[idx]])
            self.footprints[k].append(Footprint(hull, centre, cells, area_in[cells], hit[cells], float(reliability),
                                                placed, capture_id, cut_cells))

    @staticmethod
    def _centre(surface: Surface, world_from_camera: np.ndarray) -> tuple[float, float]:
        """Where the optical axis meets the surface's plane, in (row, col)."""
        eye, axis = world_from_camera[:3, 3], world_from_camera[:3, 2]
        denom = axis @ surface.normal
        lam = ((surface.origin - eye) @ surface.normal) / denom if abs(denom) > 1e-6 else 0.0
        rel = eye + lam * axis - surface.origin
        return surface.height - rel @ surface.e_t / surface.px_m, rel @ surface.e_s / surface.px_m

    def result(self, rule: str = "") -> AnomalyDetections:
        grids, masks, seen_out, anomalies, volumetric = [], [], [], [], []
        for k, surface in enumerate(self.surfaces):
            raised, residual = self.relief(k)
            volumetric += self._volumetric(surface, raised, residual, len(volumetric))
            seen = self.seen[k].reshape(surface.height, surface.width)
            hits = self.hits[k].reshape(surface.height, surface.width)
            flagged = (seen > 0) & (hits >= self.vote * np.maximum(seen, 1))
            # a cell a frame's lifted pixels skipped (sub-pixel gaps) is not a hole in an anomaly
            flagged = cv2.morphologyEx(flagged.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
            # cells of one anomaly that the frames' small misregistration split are one (a crack)
            joined = cv2.dilate(flagged.astype(np.uint8), np.ones((self.join_cells, self.join_cells), np.uint8))
            n, labels = cv2.connectedComponents(joined, connectivity=8)
            out = np.zeros(labels.shape, np.uint16)
            for i in range(1, n):
                near = labels == i
                for region, area, frames in self._pieces(near, *self._mask(k, surface, near, flagged & near)):
                    if area < self.min_area_mm2:
                        continue
                    rows, cols = np.nonzero(region)
                    if not surface.inside(rows.mean(), cols.mean()):
                        continue  # past the surface's end: the other wall of a corner, the edge beyond
                    label = int(out.max()) + 1
                    out[region & (out == 0)] = label
                    anomalies.append(self._describe(surface, region, label, area, seen, hits, len(anomalies), frames,
                                                    self._evidence(k, surface, region, area, raised),
                                                    self._views(k, surface, region)))
            grids.append(surface.grid())
            masks.append(mask_png(out))
            seen_out.append(mask_png((seen > 0).astype(np.uint8)))
        return AnomalyDetections(grids=grids, masks_png=masks, seen_png=seen_out, anomalies=anomalies,
                                 volumetric=volumetric, frames=self.frames, rule=rule, decision=self.fusion.decision)

    @staticmethod
    def _volumetric(surface: Surface, raised: np.ndarray, residual: np.ndarray, start: int) -> list[VolumetricDefect]:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(raised.astype(np.uint8), connectivity=8)
        out = []
        for i in range(1, n):
            rows, cols = np.nonzero(labels == i)
            if not surface.inside(rows.mean(), cols.mean()):
                continue
            r = residual[rows, cols]
            centroid = surface.world(np.array([rows.mean()]), np.array([cols.mean()]))[0]
            out.append(VolumetricDefect(id=f"volumetric_{start + len(out):02d}", surface=surface.name,
                                        centroid_m=tuple(float(x) for x in centroid),
                                        area_mm2=float(len(rows) * (surface.px_m * 1000) ** 2),
                                        height_mm=float(r[np.argmax(np.abs(r))])))
        return out

    def relief(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Surface ``k``'s sharp depth changes: (mask, residual mm), (height_px, width_px)."""
        s = self.surfaces[k]
        return relief_map(self.residual_sum[k].reshape(s.height, s.width), self.residual_count[k].reshape(s.height, s.width),
                          s.px_m * 1000, self.relief_config)

    def _evidence(self, k: int, surface: Surface, region: np.ndarray, area_mm2: float, raised: np.ndarray) -> dict:
        """The candidate's sources, fused (see ``fusion``): every frame that could judge part of it,
        by the share it flagged of what it judged, its say discounted by how much of the candidate
        that part is (``fusion.view_weight``: a stain cut by every frame's edge is a quarter in each
        of four frames, and four quarters say as much as one frame seeing it whole), and the
        relief over it. More discounts, for what a frame could not know:
        - its "defect" by the share of its flagged pixels there it placed by measured depth: the
          rest (the stereo's holes, the D415's left band) lie on the wall's plane by assumption,
          and where the wall ends in them the background beyond it is lifted onto that plane;
        - every frame's "defect" by the share of the candidate's outline some frame flagging it saw
          as its own (``_outline_seen``): where a frame's edge, or the wall's end in it, closed its
          region, the outline is the frame's, and a shadow's straight line across a frame's corner
          closes a triangle as a stain cut there does (four frames each seeing a quarter of a stain
          saw all of its outline between them: ``tests/test_anomalies.py``);
        - its "clear" by how much of the detector's least area (``min_area_mm2``) the part it judged
          is: a piece smaller than that is not flagged even where it is an anomaly (seed 11's
          crack_00: a frame that judged 15 % of it, 53 mm², outvoted the one frame seeing it whole)."""
        cells = np.flatnonzero(region.ravel())
        rows, cols = np.divmod(cells, surface.width)
        frames = []
        outline = self._outline_seen(surface, region, k) if self.fusion.outline else 1.0
        for f in self.footprints[k]:
            judged = f.judges(rows, cols)
            weight = view_weight(judged.sum() / len(cells), self.fusion)
            if weight <= 0:
                continue
            share = float(np.isin(cells[judged], f.flagged).mean())
            if share >= self.fusion.flagged_share:
                knew = f.placed_share(cells) * outline
            else:
                knew = min(1.0, area_mm2 * judged.mean() / self.min_area_mm2) if self.min_area_mm2 > 0 else 1.0
            if knew > 0:
                frames.append((share, f.reliability * weight * knew))
        relief_share = float(raised.ravel()[cells].mean())
        m, conflict, accepted = fuse(frames, relief_share, self.fusion)
        return {"relief_share": min(relief_share, 1.0), "belief": m.belief, "plausibility": m.plausibility,
                "conflict": conflict, "sources": len(frames) + 1, "accepted": accepted}

    def _outline_seen(self, surface: Surface, region: np.ndarray, k: int, cut_cells: int = 2, reach_cells: int = 15) -> float:
        """The share of the outline of what the frames flagged of the candidate (their flagged cells
        within ``reach_cells`` of it: the blend trims a region's edges by a few cells) that some frame
        flagged away from where its own region's outline was its edge (``Footprint.cut``, within
        ``cut_cells``): where one frame's edge cut a stain another's view goes on past it, and that
        outline is the stain's; a triangle only one frame's corner closed keeps the frame's edge."""
        rows, cols = np.nonzero(region)
        pad = reach_cells + cut_cells + 2
        r0, c0 = max(int(rows.min()) - pad, 0), max(int(cols.min()) - pad, 0)
        r1, c1 = min(int(rows.max()) + pad + 1, surface.height), min(int(cols.max()) + pad + 1, surface.width)
        near = cv2.dilate(region[r0:r1, c0:c1].astype(np.uint8), np.ones((2 * reach_cells + 1,) * 2, np.uint8)) > 0

        def placed(flat: np.ndarray | None) -> np.ndarray:
            out = np.zeros(near.shape, np.uint8)
            if flat is None or not len(flat):
                return out
            r, c = np.divmod(flat, surface.width)
            inside = (r >= r0) & (r < r1) & (c >= c0) & (c < c1)
            out[r[inside] - r0, c[inside] - c0] = 1
            return out

        union, own = np.zeros(near.shape, bool), np.zeros(near.shape, bool)
        grow = np.ones((2 * cut_cells + 1,) * 2, np.uint8)
        for f in self.footprints[k]:
            flagged = (placed(f.flagged) > 0) & near
            if not (flagged & region[r0:r1, c0:c1]).any():
                continue
            union |= flagged
            own |= flagged & ~(cv2.dilate(placed(f.cut), grow) > 0)
        outline = rim(union)
        return float((outline & own).sum() / outline.sum()) if outline.any() else 1.0

    def _views(self, k: int, surface: Surface, region: np.ndarray) -> list[AnomalyView]:
        """The frames the region's cells were blended from (``_mask``), each by its share of the
        blend's weight over them: the registrar moves the mask by these frames' pose corrections."""
        rows, cols = np.nonzero(region)
        reach = self.feather_m / surface.px_m
        weights = [(f.capture_id, float(f.weight(rows, cols, reach).sum())) for f in self.footprints[k]]
        total = sum(w for _, w in weights)
        return [AnomalyView(capture_id=c, weight=w / total) for c, w in weights if w > 0] if total > 0 else []

    def _pieces(self, near: np.ndarray, region: np.ndarray, cell_area: np.ndarray, flagging: list[np.ndarray]):
        """The blended vote's cells, split again into pieces (within ``join_cells`` of each other):
        the plain vote's candidate can bridge a stain and a separate false patch beside it (seed 3:
        a 4000 mm² triangle 10 cm from discoloration_00, joined through a few cells the blend then
        dropped, shifted its centroid by 12 mm), and each piece is an anomaly of its own. A piece's
        area is that of the candidate's cells nearest it; its frames, those that flagged there."""
        if not region.any():
            return []
        k = np.ones((self.join_cells, self.join_cells), np.uint8)
        n, pieces = cv2.connectedComponents(cv2.dilate(region.astype(np.uint8), k) & near.astype(np.uint8), connectivity=8)
        if n == 2:
            return [(region, float(cell_area[near].sum()), len(flagging))]
        # every cell of the candidate goes to the piece it is nearest (the dilation reached it first)
        _, nearest = cv2.distanceTransformWithLabels((pieces == 0).astype(np.uint8), cv2.DIST_L2, 5,
                                                     labelType=cv2.DIST_LABEL_PIXEL)
        seed_piece = np.zeros(int(nearest.max()) + 1, np.int32)
        seed_piece[nearest[pieces > 0]] = pieces[pieces > 0]
        owner = np.where(pieces > 0, pieces, seed_piece[nearest])
        out = []
        for i in range(1, n):
            zone = near & (owner == i)
            cells = np.flatnonzero(zone.ravel())
            out.append((region & zone, float(cell_area[zone].sum()), sum(bool(np.isin(cells, f).any()) for f in flagging)))
        return out

    def _mask(self, k: int, surface: Surface, near: np.ndarray, voted: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
        """An anomaly's cells and area (mm², from the depth and intrinsics of the frames' pixels),
        blended: each cell near it is the frames' vote, each frame weighted by how near its optical
        axis it saw the cell (``feather_m``: near a frame's edge an anomaly is cut and its outline
        least sure), and its area the same weighting, and the frames' light, of their flagged wall
        area there. The plain vote only said where to look. The area is the frames' only within
        ``area_reach_m`` of the blended cells (the frames' misregistration): farther, a frame's
        flagged pixels are something else its region joined (seed 7: a board's seam 1.5-3 cm beside
        crack_01, one frame's 141-pixel line, +9 % of the crack's area; stains move by 0.3 % or
        less). Returns the cells, each cell's area (mm², over ``near``) and the flagged cells of
        each frame that flagged some of ``near``."""
        rows, cols = np.nonzero(near)
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        h, w = r1 - r0, c1 - c0
        near_cells = np.flatnonzero(near.ravel())
        frames = [f for f in self.footprints[k] if np.isin(near_cells, f.flagged).any() or f.sees(rows.mean(), cols.mean())]
        if not frames:
            return voted, voted * (surface.px_m * 1000) ** 2, []
        yes, total, area, area_weight = np.zeros((h, w)), np.zeros((h, w)), np.zeros((h, w)), np.zeros((h, w))
        rr, cc = np.mgrid[r0:r1, c0:c1]
        reach = self.feather_m / surface.px_m
        said_by, mm2_by, weight_by = [], [], []
        for f in frames:
            # not by the frames' light: that is the fusion's to weigh (the 2-D decision alone is every candidate)
            weight_by.append(f.weight(rr, cc, reach))
            said, mm2 = np.zeros((h, w)), np.zeros((h, w))
            fr, fc = np.divmod(f.flagged, surface.width)
            here = (fr >= r0) & (fr < r1) & (fc >= c0) & (fc < c1)
            said[fr[here] - r0, fc[here] - c0] = f.majority[here]
            mm2[fr[here] - r0, fc[here] - c0] = f.flagged_mm2[here]
            said_by.append(said)
            mm2_by.append(mm2)
        thin = voted.any() and self._thin(surface, voted)
        if self.align_cells and thin:
            said_by, mm2_by = aligned(said_by, mm2_by, weight_by, self.align_cells)
        for f, weight, said, mm2 in zip(frames, weight_by, said_by, mm2_by):
            yes += weight * said
            # the area also by the frame's light: one in shadow misses part of a stain's extent
            # (seed 7's discoloration_00: -12 % without, -7 % with it); the cells stay the vote's
            area += weight * f.reliability * mm2
            area_weight += weight * f.reliability
            total += weight
        local_near = near[r0:r1, c0:c1]
        judged = total > 0
        answer = judged & (yes >= self.vote * total)
        # as in the plain vote: a cell the frames' lifted pixels skipped is not a hole (a frame at
        # 0.5 m, its pixel wider than a cell, left seed 7's crack_01 with rows of them: IoU 0.65 -> 0.73)
        answer = (cv2.morphologyEx(answer.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0) & local_near
        if self.link_cells and thin:  # a crack's lost hairline stretches
            answer = linked(answer, self.link_cells) & local_near
        region = np.zeros(near.shape, bool)
        region[r0:r1, c0:c1] = answer
        counted = judged & local_near
        if self.area_reach_cells is not None:
            reach = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.area_reach_cells + 1,) * 2)
            counted &= cv2.dilate(answer.astype(np.uint8), reach) > 0
        cell_area = np.zeros(near.shape)
        cell_area[r0:r1, c0:c1] = np.where(counted, area / np.maximum(area_weight, 1e-9), 0.0)
        return region, cell_area, [f.flagged for f in frames if np.isin(near_cells, f.flagged).any()]

    def _thin(self, surface: Surface, voted: np.ndarray) -> bool:
        """A crack-like candidate (mean width under ``crack_width_mm``): the only kind a millimetre
        between frames costs votes. A stain's vote does not need the frames aligned, and moving the
        frames that saw only part of one shrank it (seed 3: areas -2 to -4 %, IoU 0.98 -> 0.97)."""
        rows, cols = np.nonzero(voted)
        area = len(rows) * (surface.px_m * 1000) ** 2
        return area / self._length_mm(surface, rows, cols) < self.crack_width_mm

    @staticmethod
    def _length_mm(surface: Surface, rows: np.ndarray, cols: np.ndarray) -> float:
        (_, _), (w, h), _ = cv2.minAreaRect(np.column_stack([cols, rows]).astype(np.float32))
        return (max(w, h) + 1) * surface.px_m * 1000

    def _describe(self, surface: Surface, region: np.ndarray, label: int, area: float, seen: np.ndarray,
                  hits: np.ndarray, index: int, frames: int, evidence: dict,
                  views: list[AnomalyView] = ()) -> AnomalyDetection:
        rows, cols = np.nonzero(region)
        length = self._length_mm(surface, rows, cols)
        width = area / max(length, 1e-9)
        centroid = surface.world(np.array([rows.mean()]), np.array([cols.mean()]))[0]
        support = float(hits[region].sum() / max(seen[region].sum(), 1))
        kind = "crack" if width < self.crack_width_mm else "discoloration"
        return AnomalyDetection(id=f"anomaly_{index:02d}", kind=kind, surface=surface.name, label=label,
                                centroid_m=tuple(float(x) for x in centroid), area_mm2=area, length_mm=float(length),
                                mean_width_mm=float(width), frames=max(frames, 1), support=min(support, 1.0),
                                views=list(views), **evidence)


def aligned(said: list[np.ndarray], mm2: list[np.ndarray], weight: list[np.ndarray], reach: int,
            min_cells: int = 20, gain: float = 1.2) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each frame's flagged cells of one thin candidate moved by the whole-cell shift (within ``reach``
    either way) that lays them best on the other frames' weighted vote, if that lays ``gain``
    times as much of them on it as where they are. Frames lifted through
    believed poses disagree by a millimetre or two in the wall's plane (what their geometry does
    not pin: the common-source ICP corrects only off the wall); a crack 1-2 mm wide then gets
    fewer than half the votes along its thin stretches and loses them (seed 3's crack_00: its
    thin lower third, the centroid 8.7 mm up). Only frame against frame: where all of them are
    off together stays unknown, as it must. Written here: a 2-D search over a few cells, no
    library registers binary masks so."""
    said, mm2 = list(said), list(mm2)
    if len(said) < 3:
        return said, mm2
    shifts = [(r, c) for r in range(-reach, reach + 1) for c in range(-reach, reach + 1)]
    shifts.sort(key=lambda rc: (abs(rc[0]) + abs(rc[1]), rc))  # ties: the smallest shift
    total = sum(weight)
    for j in range(len(said)):
        if said[j].sum() < min_cells:
            continue
        others = sum(w * s for i, (w, s) in enumerate(zip(weight, said)) if i != j)
        share = np.where(total - weight[j] > 0, others / np.maximum(total - weight[j], 1e-9), 0.0)
        score = {rc: float((shifted(said[j], *rc) * share).sum()) for rc in shifts}
        best = max(shifts, key=score.get)
        # a frame that roughly agrees already stays: only a clear gain moves it (on seed 11 moving
        # every frame to its best overlap bent two cracks, IoU 0.52 -> 0.35; at 1.2 they stay 0.52,
        # at 1.5 seed 3's crack_00 lost what it gained)
        if best != (0, 0) and score[best] >= gain * score[(0, 0)]:
            said[j], mm2[j] = shifted(said[j], *best), shifted(mm2[j], *best)
    return said, mm2
