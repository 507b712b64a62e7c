"""Surface anomalies on sim captures with known truth: the paper's 2-D pipeline, the merge on the
surfaces' (s, t) grids, the 3-D relief, Dempster-Shafer fusion (by hand and under shadows), and
the twins without anomalies where nothing may be found."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from components.anomalies.dempster import Mass, combine, combine_all
from components.anomalies.edges import select
from components.anomalies.pipeline import AnomalyPipeline, PipelineConfig
from components.anomalies.relief import ReliefConfig, depth_residual
from components.evaluate.anomalies import compare
from components.scene.generator import generate
from components.scene.truth import label_image, mask_labels
from components.sim.cameras import D415, CameraUnit
from components.sim.color import Light
from components.sim.render import Raycaster
from components.sim.screw_dataset import render_d415
from components.sweep.node import look_at_face
from schemas.planning import Patch
from schemas.scene import SceneSpec
from schemas.site import NominalSurface

WALL_A = NominalSurface(id="wall_a", start_m=(2.1, 1.6), end_m=(3.6, 1.6), height_m=1.98)
WALL_B = NominalSurface(id="wall_b", start_m=(3.6, 1.6), end_m=(3.6, 0.855), height_m=1.98)
EVEN = Light((2.9, 0.2, 2.4), 0.8, 0.35, 4500.0)
# behind the mockup, above it: leg B in its shadow but for a corner of its top the light grazes
HARSH = Light((-0.02, 2.79, 2.42), 0.9, 0.35, 6400.0)


def _sweep(spec: SceneSpec, face: NominalSurface, centres: list[tuple[float, float]], lights=None, seed: int = 7,
           config: PipelineConfig = PipelineConfig(), tilt_deg: float = 0.0):
    scene = generate(spec, seed)
    caster = Raycaster(scene.meshes)
    rng = np.random.default_rng(5)
    unit = CameraUnit.build(D415.scaled(0.5), rng, D415.width)
    pipe = AnomalyPipeline(config, [(face.id, Patch.of_nominal(0, face))])
    for k, (s, t) in enumerate(centres):
        pos, R = look_at_face(face, s, t, 0.38)
        if tilt_deg:  # looking down at the same spot from above
            target = pos + 0.38 * R[:, 2]
            a = np.radians(tilt_deg)
            x = R[:, 0]
            K_ = np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
            turn = np.eye(3) + np.sin(a) * K_ + (1 - np.cos(a)) * K_ @ K_
            R = turn @ R
            pos = target - 0.38 * R[:, 2]
        light = None if lights is None else lights[k % len(lights)]
        rgb, depth, _ = render_d415(scene, caster, unit, pos, R, rng, light)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, pos
        pipe.add(rgb, depth, unit.published_K, unit.published_D, pose, capture_id=f"view_{k}")
    faces = [(scene.face(fid), label_image(tex), mask_labels(tex), tex.mm_per_px)
             for fid, tex in scene.textures.items() if tex.masks]
    return scene, pipe.result(), faces


def _grid(s_values, t_values):
    return [(s, t) for t in t_values for s in s_values]


LEG_B_LOW = _grid([0.19, 0.56], [0.25, 0.44, 0.64, 0.83])  # leg B's stain and crack (default scene)


@pytest.fixture(scope="module")
def leg_b():
    return _sweep(SceneSpec(room={"obstacles": 0}), WALL_B, LEG_B_LOW)


def test_stain_and_crack_are_found_with_their_masks_areas_and_kinds(leg_b):
    scene, result, faces = leg_b
    r = compare(result, scene.ground_truth, faces)
    rows = {a["truth"]: a for a in r["anomalies"]}
    assert set(rows) == {"discoloration_00", "crack_00"} and r["missed"] == [] and r["false"] == []
    assert r["unseen"] == []
    strict = compare(result, scene.ground_truth, faces, min_seen=1.01)  # as if the frames had not looked there
    assert strict["anomalies"] == [] and {u["truth"] for u in strict["unseen"]} == {"discoloration_00", "crack_00"}
    stain, crack = rows["discoloration_00"], rows["crack_00"]
    assert stain["kinds"] == ["discoloration"] and crack["kinds"] == ["crack"]
    assert stain["iou"] >= 0.9 and abs(stain["area_error"]) <= 0.1, stain
    assert abs(crack["area_error"]) <= 0.15 and crack["iou_2mm"] >= 0.8, crack
    # masks on the surface's (s, t) grid, one label per accepted anomaly
    grid, mask = result.grids[0], result.mask(0)
    assert mask.shape == (grid.height_px, grid.width_px) and grid.mm_per_px == 1.0
    assert set(np.unique(mask)) == {0} | {a.label for a in result.anomalies}


def test_a_stain_seen_from_above_at_35_degrees_keeps_its_area():
    """A pixel's footprint on the wall grows as 1 / cos(incidence): views tilted 35 deg (a low row
    looked at from above) measure the stain's true area, not 18 % less."""
    scene, result, faces = _sweep(SceneSpec(room={"obstacles": 0}), WALL_B, LEG_B_LOW, tilt_deg=35.0)
    r = compare(result, scene.ground_truth, faces)
    stain = next(a for a in r["anomalies"] if a["truth"] == "discoloration_00")
    assert stain["iou"] >= 0.85 and abs(stain["area_error"]) <= 0.1, stain


def test_a_wall_without_anomalies_gives_none(leg_b):
    spec = SceneSpec(room={"obstacles": 0}, anomalies={"discolorations": 0, "cracks": 0})
    _, result, _ = _sweep(spec, WALL_B, LEG_B_LOW)
    assert result.accepted == [] and result.frames == len(LEG_B_LOW)
    assert [a.id for a in result.anomalies] == []  # not even a 2-D candidate


def _four_frames_meeting_at(face: NominalSurface, s: float, t: float, standoff_m: float = 0.38):
    """Four views whose corners meet at (s, t): whatever is there is cut by every frame's edge."""
    K = D415.scaled(0.5).K()
    half_w, half_h = 0.95 * standoff_m * 320 / K[0, 0], 0.95 * standoff_m * 180 / K[1, 1]
    return _grid([s - half_w, s + half_w], [t - half_h, t + half_h])


@pytest.mark.parametrize("stains", [1, 0])
def test_a_stain_cut_by_every_frames_edge_is_found_whole(stains):
    """No frame sees the stain whole (a quarter in each): the quarters are one anomaly on the
    surface, with its full area; the twin without the stain finds nothing in the same views."""
    spec = SceneSpec(room={"obstacles": 0})
    truth = generate(spec, 7).ground_truth
    stain = next(a for a in truth.anomalies if a.surface == "wall_a" and a.kind == "discoloration")
    s, t = stain.centroid_m[0] - WALL_A.start_m[0], stain.centroid_m[2]
    if not stains:
        spec = SceneSpec(room={"obstacles": 0}, anomalies={"discolorations": 0, "cracks": 0})
    scene, result, faces = _sweep(spec, WALL_A, _four_frames_meeting_at(WALL_A, s, t))
    if not stains:
        assert result.accepted == [] and result.anomalies == []
        return
    r = compare(result, scene.ground_truth, faces)
    row = next(a for a in r["anomalies"] if a["truth"] == stain.id)
    assert row["kinds"] == ["discoloration"] and row["iou"] >= 0.9 and abs(row["area_error"]) <= 0.1, row
    assert r["false"] == []
    # its mask was blended from all four frames alike (the registrar moves it by their corrections)
    found = min(result.accepted, key=lambda a: np.linalg.norm(np.subtract(a.centroid_m, stain.centroid_m)))
    weights = {v.capture_id: v.weight for v in found.views}
    assert sorted(weights) == [f"view_{k}" for k in range(4)]
    assert sum(weights.values()) == pytest.approx(1.0) and min(weights.values()) > 0.15, weights


def test_the_papers_area_rule_and_the_min_area_rule():
    areas = np.array([20.0, 30.0, 25.0, 40000.0, 600.0])  # grain, a screw, a stain, a crack
    assert list(select(areas, "paper", 150)) == [3]  # mean + 1 sigma: only the stain (the crack is lost)
    assert list(select(areas, "min", 150)) == [3, 4]
    assert list(select(np.array([30.0, 25.0, 35.0]), "paper", 150)) == [2]  # plain board: a screw passes...
    assert list(select(np.array([30.0, 25.0, 35.0]), "paper+min", 150)) == []  # ... unless it is too small


def test_dempster_rule_matches_hand_computation():
    a, b = Mass(0.6, 0.1, 0.3), Mass(0.5, 0.3, 0.2)
    m, k = combine(a, b)
    assert k == pytest.approx(0.6 * 0.3 + 0.1 * 0.5)
    assert m.defect == pytest.approx((0.6 * 0.5 + 0.6 * 0.2 + 0.3 * 0.5) / (1 - k))
    assert m.clear == pytest.approx((0.1 * 0.3 + 0.1 * 0.2 + 0.3 * 0.3) / (1 - k))
    assert m.uncertain == pytest.approx(0.3 * 0.2 / (1 - k))
    c = Mass(0.2, 0.5, 0.3)
    m_abc, k_abc = combine_all([a, b, c])
    m_cab, k_cab = combine_all([c, a, b])
    assert m_abc.defect == pytest.approx(m_cab.defect) and k_abc == pytest.approx(k_cab)
    m_ab, k_ab = combine(a, b)
    _, k_last = combine(m_ab, c)
    assert k_abc == pytest.approx(1 - (1 - k_ab) * (1 - k_last))  # total conflict, the empty set's mass
    assert Mass.saying(True, 0.6).discounted(0.5) == Mass(0.3, 0.0, 0.7)
    with pytest.raises(ValueError, match="contradict"):
        combine(Mass(1.0, 0.0, 0.0), Mass(0.0, 1.0, 0.0))
    with pytest.raises(ValueError):
        Mass(0.7, 0.7, 0.0)


def test_a_lone_frame_under_a_harsh_light_is_no_defect_by_dominance_but_one_under_an_even_light_is():
    from components.anomalies.fusion import FusionConfig, fuse

    # one frame flagging it, its light's reliability 0.2, the relief flat: Bel 0.11, Bel(clear) 0.09
    m, _, defect = fuse([(1.0, 0.2)], 0.0, FusionConfig())
    assert m.defect == pytest.approx(0.12 * 0.9 / (1 - 0.12 * 0.1))
    assert m.clear == pytest.approx(0.88 * 0.1 / (1 - 0.12 * 0.1))
    assert m.defect > m.clear and not defect  # the maximum-belief rule would have taken it
    assert fuse([(1.0, 0.2)], 0.0, FusionConfig(rule="belief"))[2]
    # the same frame under an even light: Bel 0.57 > Pl(clear) 0.43
    m, _, defect = fuse([(1.0, 1.0)], 0.0, FusionConfig())
    assert m.defect == pytest.approx(0.54 / 0.94) and defect
    # harsh frames that agree add up: five are not enough, six are (1 - 0.88^6 = 0.54 before the relief)
    assert not fuse([(1.0, 0.2)] * 5, 0.0, FusionConfig())[2] and fuse([(1.0, 0.2)] * 6, 0.0, FusionConfig())[2]


def test_fusion_cuts_the_false_positives_of_2d_alone_under_shadows():
    """Leg B seen twice, under an even light and under a light from behind the mockup that leaves
    all but a grazed corner of the view in shadow: 2-D alone takes the bright corner for an
    anomaly (one of the two frames flagged it: the vote passes), the fused decision, the shadowed
    frame discounted by its light, does not; the stain, flagged under both lights, stays."""
    views = [(0.56, 1.6), (0.56, 1.6), (0.3, 0.5), (0.3, 0.5)]
    scene, result, faces = _sweep(SceneSpec(room={"obstacles": 0}), WALL_B, views, lights=[HARSH, EVEN])
    alone = compare(result, scene.ground_truth, faces, decision="2d")
    fused = compare(result, scene.ground_truth, faces)
    assert len(alone["false"]) >= 1, alone
    assert fused["false"] == [], fused["false"]
    assert "discoloration_00" in [a["truth"] for a in fused["anomalies"] if a["detections"]]
    rejected = [a for a in result.anomalies if not a.accepted]
    assert rejected and all(a.belief < 0.5 < a.plausibility + 0.5 for a in rejected)
    assert all(0 <= a.conflict < 1 and a.sources >= 2 for a in result.anomalies)


@pytest.mark.parametrize("outline", [True, False])
def test_a_lone_frames_bright_corner_closed_by_the_frames_edge_is_no_defect(outline):
    """Leg B under the light from behind the mockup, one frame, its light's discount off (seed 11's
    frame with the arm's shadow was even by that measure, 1.49): the shadow's straight line across
    the frame's corner and the frame's edge close a bright triangle, which the 2-D vote takes. The
    frame saw only part of its outline (the rest is its own edge), so alone it is no defect. Its
    twin, without the outline's discount: a defect (seed 11's false 439 mm² patch)."""
    from components.anomalies.edges import EdgeConfig
    from components.anomalies.fusion import FusionConfig

    cfg = PipelineConfig(edges=EdgeConfig(even_light=50.0, harsh_light=60.0), fusion=FusionConfig(outline=outline))
    scene, result, faces = _sweep(SceneSpec(room={"obstacles": 0}), WALL_B, [(0.56, 1.6)], lights=[HARSH], config=cfg)
    assert len(result.anomalies) == 1  # the candidate: the bright corner
    assert compare(result, scene.ground_truth, faces)["false"] == ([] if outline else [result.anomalies[0].id])
    a = result.anomalies[0]
    assert a.accepted is not outline
    assert a.belief == (pytest.approx(0.6 * 0.9 / 0.94) if not outline else pytest.approx(0.28, abs=0.1))


def test_a_regions_outline_is_cut_where_it_is_the_frames_edge_or_the_walls_end():
    from components.anomalies.edges import cut_pixels

    h, w = 120, 200
    rows, cols = np.mgrid[0:h, 0:w]
    valid = np.ones((h, w), bool)
    disc = (rows - 60) ** 2 + (cols - 100) ** 2 <= 20 ** 2
    corner = rows + cols < 40  # a triangle the frame's corner closes
    valid[:, 185:] = False  # the wall ends at column 185: past it, no depth
    beyond = ((rows - 60) ** 2 + (cols - 180) ** 2 <= 20 ** 2) & valid
    cut = cut_pixels(disc | corner | beyond, valid)
    assert not cut[disc].any()  # wholly in view: its outline is its own
    assert cut[0, :40].all() and cut[:40, 0].all() and not cut[10, 10] and not cut[20, 19]  # the hypotenuse is its own
    assert cut[45:76, 184].all() and not cut[60, 160]  # against the wall's end


def test_the_relief_map_keeps_a_screw_head_and_drops_a_stereo_sized_blob():
    """On a wall's 1 mm grid: a loose head (8.5 mm across, +3 mm) is a sharp change; a blob of
    the stereo's own size (20 mm2 beyond 2 mm once denoised, as seed 7 had three of on plain
    board; kept at the old 8 mm2) is not."""
    from components.anomalies.relief import relief_map

    rng = np.random.default_rng(1)
    count = np.full((200, 300), 3)
    residual = rng.normal(0, 0.3, count.shape)
    r, c = np.mgrid[0:200, 0:300]
    head = (r - 100) ** 2 + (c - 80) ** 2 <= 4.25 ** 2
    blob = (r - 100) ** 2 + (c - 220) ** 2 <= 3 ** 2
    residual[head], residual[blob] = 3.0, -2.5
    mask, mean = relief_map(residual * count, count, 1.0, ReliefConfig())
    assert mask[head].mean() > 0.6 and not mask[blob].any() and mask.sum() < 1.5 * head.sum()
    old, _ = relief_map(residual * count, count, 1.0, ReliefConfig(min_area_mm2=8.0))
    assert old[blob].sum() >= 15  # what the test tells apart


def test_a_sharp_change_only_one_frame_measured_is_not_a_3d_defect_and_two_frames_make_it_one():
    """Seeds 3 and 7's false 3-D defects (27-78 mm², +2.8 to +3 mm) were each measured by one
    frame alone over most of their cells; the loose screw by two to five. A head-sized change where
    only one frame looked is dropped; the same where two looked is kept."""
    from components.anomalies.relief import relief_map

    residual = np.random.default_rng(2).normal(0, 0.3, (200, 300))
    r, c = np.mgrid[0:200, 0:300]
    head = (r - 100) ** 2 + (c - 150) ** 2 <= 5 ** 2
    residual[head] = 3.0
    for views, kept in ((1, False), (2, True)):
        count = np.full(residual.shape, 3)
        count[:, 100:200] = views  # the board around is seen three times
        mask, _ = relief_map(residual * count, count, 1.0, ReliefConfig())
        assert mask[head].any() == kept, views
    assert relief_map(residual * count, count, 1.0, ReliefConfig(min_views=1))[0][head].any()


def test_relief_finds_a_screw_head_standing_out_and_nothing_on_a_plane():
    K = np.array([[462.0, 0, 320], [0, 462.0, 180], [0, 0, 1]])
    rng = np.random.default_rng(0)
    plane = 0.38 + 0.0004 * (np.arange(640)[None, :] - 320) / 10 + rng.normal(0, 0.0003, (360, 640))
    flat = depth_residual(plane, K, ReliefConfig())
    assert np.nanmax(np.abs(flat)) < 2.0 and 0.75 < np.isfinite(flat).mean() < 0.95  # all but the border judged
    head = plane.copy()
    v, u = np.mgrid[0:360, 0:640]
    head[(u - 320) ** 2 + (v - 180) ** 2 <= 5 ** 2] -= 0.003  # 3 mm proud, 8.5 mm across at 0.38 m
    r = depth_residual(head, K, ReliefConfig())
    assert r[180, 320] == pytest.approx(3.0, abs=0.6)


def test_a_walls_edge_its_flying_pixels_and_a_step_across_the_frame_corner_give_no_relief():
    """A board's free edge (missing depth beyond, three flying pixels ~40 mm deep along it, as on
    seed 3's wall_b) and an 18 mm step across a frame's corner: without ``steps`` both read as
    sharp depth changes beside them; with it, nothing beyond 2 mm is left there. A loose screw's
    head (4 mm proud) is no step and keeps its relief; a plain frame has no steps at all."""
    from components.anomalies.creases import steps

    K = np.array([[462.0, 0, 320], [0, 462.0, 180], [0, 0, 1]])
    rng = np.random.default_rng(2)
    v, u = np.mgrid[0:360, 0:640]
    plane = 0.389 + 0.0003 * (v - 180) / 10 + rng.normal(0, 0.0003, (360, 640))
    assert not steps(plane, K, margin_mm=35).any()
    edge = plane.copy()
    edge[:, 622:] = 0.0  # beyond the board's edge: too far, cut
    for c, dz in ((622, 0.032), (624, 0.001), (626, 0.067)):
        edge[:, c] = plane[:, c] + dz  # flying pixels, mixed depths at the edge
    edge[v + (639 - u) < 120] += 0.018  # the far surface across the frame's top-right corner
    head = (u - 300) ** 2 + (v - 180) ** 2 <= 5 ** 2
    edge[head] -= 0.004
    cfg = ReliefConfig()
    plain = depth_residual(edge, K, cfg)
    off = steps(edge, K, cfg.step_mm, margin_mm=cfg.corner_margin_mm)
    kept = depth_residual(np.where(off, 0.0, edge), K, cfg)
    beside_edge, beside_corner = (u > 590) & (u < 622), (v + (639 - u) >= 120) & (v + (639 - u) < 140)
    assert np.nanmax(np.abs(plain[beside_edge])) > 2.0 and np.nanmax(np.abs(plain[beside_corner])) > 2.0  # what it tells apart
    assert not (np.abs(kept[beside_edge | beside_corner]) > 2.0).any()  # judged within 2 mm, or not judged
    assert not off[head].any() and kept[180, 300] == pytest.approx(4.0, abs=0.8)


def _votes_of(frames, h: int = 120, w: int = 200, **votes_config):
    """A 1 mm surface of ``h`` x ``w`` cells and the result of its votes from ``frames``: (first
    column it could judge, its optical axis's cell, its flagged cells (bool, h x w), placed share of
    each). Returns (result, surface)."""
    from components.anomalies.grid import Surface
    from components.anomalies.merge import Footprint, SurfaceVotes

    surface = Surface("wall", np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0]),
                      0.001, w, h)
    votes = SurfaceVotes([surface], **votes_config)
    rows, cols = np.mgrid[0:h, 0:w]
    for c0, centre, flagged, placed in frames:
        hull = np.array([[[c0, 0]], [[w - 1, 0]], [[w - 1, h - 1]], [[c0, h - 1]]], np.int32)
        cells = np.flatnonzero(flagged.ravel())
        votes.footprints[0].append(Footprint(hull, centre, cells, np.ones(len(cells)), np.ones(len(cells), bool), 1.0,
                                             np.full(len(cells), placed)))
        votes.seen[0] += (cols >= c0).ravel().astype(np.uint16)
        votes.hits[0] += flagged.ravel().astype(np.uint16)
        votes.frames += 1
    return votes.result(), surface


@pytest.mark.parametrize("patch_beside", [True, False])
def test_a_false_patch_the_vote_joined_to_a_stain_is_its_own_candidate(patch_beside):
    """Two frames over a 200 x 120 mm stretch of wall: both flag a stain and a patch 40 mm to its
    right; the far-off frame also flags the cells between them, so the plain vote joins the two.
    The blend (the nearer frame weighs more) drops the bridge, and the patch is then a candidate
    of its own: the stain keeps its own cells, area and centroid (seed 3's discoloration_00 was
    shifted 12 mm by such a triangle). Without the patch there is one candidate, the stain."""
    rows, cols = np.mgrid[0:120, 0:200]
    stain = (rows - 60) ** 2 + (cols - 60) ** 2 <= 25 ** 2
    patch = (np.abs(rows - 60) <= 10) & (cols >= 125) & (cols <= 150) & patch_beside
    bridge = (np.abs(rows - 60) <= 2) & (cols > 80) & (cols < 125) & patch_beside
    result, surface = _votes_of([(0, (60.0, 60.0), stain | patch, 1.0), (0, (60.0, 400.0), stain | patch | bridge, 1.0)])
    labels = result.mask(0)
    found = sorted(result.anomalies, key=lambda a: a.centroid_m[0])
    assert len(found) == (2 if patch_beside else 1)
    s = found[0]
    assert np.array_equal(labels == s.label, stain)
    assert s.area_mm2 == pytest.approx(stain.sum(), rel=0.03) and s.kind == "discoloration"
    assert np.allclose(s.centroid_m, surface.world(np.array([60.0]), np.array([60.0]))[0], atol=1e-4)
    if patch_beside:
        assert np.array_equal(labels == found[1].label, patch) and found[1].area_mm2 == pytest.approx(patch.sum(), rel=0.03)


@pytest.mark.parametrize("reach_m", [0.003, None])
def test_a_line_one_frame_joined_to_a_crack_and_the_blend_dropped_is_not_in_the_cracks_area(reach_m):
    """Seed 7's crack_01 runs 1.5-3 cm beside the seam between two boards, and the one frame that
    saw its lower half took the seam's line for a crack too: the plain vote joined the two, the
    blend dropped the line (the frames beside it saw it and did not flag it), but the line's
    flagged area still counted in the crack's (+9 %). Here a 3 x 160 mm crack (480 mm²) that two
    frames flag, and a line 10 mm from it that only the one farther off flags (the plain vote, one
    of two, joins it; the blend, weighted to the nearer frame, drops it): the crack's area is the
    frames' within ``area_reach_m`` (3 mm) of its cells. The twin, without the reach: the line's
    share of the blend counts (528 mm², +10 %)."""
    rows, cols = np.mgrid[0:120, 0:200]
    crack = (np.abs(rows - 60) <= 1) & (cols >= 20) & (cols < 180)
    line = (rows == 70) & (cols >= 10) & (cols < 190)
    frames = [(0, (60.0, 300.0), crack | line, 1.0), (0, (60.0, 100.0), crack, 1.0)]
    result, _ = _votes_of(frames, area_reach_m=reach_m)
    (a,) = result.anomalies
    assert a.kind == "crack" and np.array_equal(result.mask(0) == a.label, crack)  # the line is not its cells
    if reach_m is None:
        assert a.area_mm2 > 1.05 * crack.sum()
    else:
        assert a.area_mm2 == pytest.approx(crack.sum(), rel=0.01)


@pytest.mark.parametrize("gap_rows", [1, 4])
def test_cells_a_lone_frames_pixels_skipped_are_no_holes_in_a_crack_but_a_real_gap_stays(gap_rows):
    """Seed 7's crack_01 was seen by one frame only, at 0.48 m, where a pixel is wider than a 1 mm
    cell: its lifted pixels skipped rows of cells across the crack, and those were holes in the
    crack's mask (IoU 0.65; 0.73 without them). Here one frame flags a 3 x 150 mm crack with every
    fifth row missing (``gap_rows`` = 1): the crack's cells are the whole crack. The twin: a gap
    four rows long is a gap the crack has (two pieces of one crack, the gap not in its cells)."""
    rows, cols = np.mgrid[0:200, 0:60]
    crack = (np.abs(cols - 30) <= 1) & (rows >= 25) & (rows < 175)
    skipped = np.zeros_like(crack)
    if gap_rows == 1:
        skipped[27:175:5] = True
    else:
        skipped[98:102] = True
    result, _ = _votes_of([(0, (100.0, 30.0), crack & ~skipped, 1.0)], h=200, w=60)
    cells = result.mask(0) > 0
    assert result.anomalies and all(a.kind == "crack" for a in result.anomalies)
    if gap_rows == 1:
        assert np.array_equal(cells, crack)
    else:
        assert np.array_equal(cells, crack & ~skipped)


@pytest.mark.parametrize("placed", [0.0, 1.0])
def test_a_lone_frames_flag_on_pixels_it_placed_on_the_wall_by_assumption_is_no_defect(placed):
    """One frame flags a 30 x 30 mm patch; where its pixels had no measured depth (the stereo's
    holes, the D415's left band: filled from the wall's plane, and past a wall's free end that
    lays the background onto it) its 2-D vote still makes the candidate, but it has no say on
    whether it is a defect. Its twin, the same
    flag on measured depth: a lone frame under an even light is a defect (Bel 0.57 > 0.43)."""
    rows, cols = np.mgrid[0:120, 0:200]
    patch = (np.abs(rows - 60) < 15) & (np.abs(cols - 100) < 15)
    result, _ = _votes_of([(0, (60.0, 100.0), patch, placed)])
    assert len(result.anomalies) == 1
    a = result.anomalies[0]
    assert a.accepted == (placed == 1.0)
    assert a.belief == (pytest.approx(0.6 * 0.9 / 0.94) if placed else 0.0)


@pytest.mark.parametrize("judged_from, accepted", [(156, True), (84, False)])
def test_a_frame_that_judged_less_of_a_crack_than_it_could_flag_does_not_outvote_one_that_saw_it_whole(judged_from,
                                                                                                      accepted):
    """A crack 3 x 160 mm (480 mm²): one frame sees it whole and flags it; another judged only its
    end (from column 156: 72 mm², under the detector's 150 mm² least region, so it could not have
    flagged it there) and did not: its "clear" counts 72/150 of its say, and the crack is a defect
    (seed 11's crack_00, 351 mm², rejected at Bel 0.498 by a frame that judged 15 % of it). The twin:
    the other frame judged 60 % of it (288 mm², enough to flag) and said clear: no defect."""
    rows, cols = np.mgrid[0:120, 0:200]
    crack = (np.abs(rows - 60) <= 1) & (cols >= 20) & (cols < 180)
    result, _ = _votes_of([(0, (60.0, 100.0), crack, 1.0), (judged_from, (60.0, 400.0), np.zeros_like(crack), 1.0)])
    assert len(result.anomalies) == 1
    a = result.anomalies[0]
    assert a.kind == "crack" and a.sources == 3
    assert a.accepted == accepted


# seed 7's work light of the close scan's frame that showed it (rounded)
JOINT_LIGHT = Light((1.18, 0.20, 2.67), 0.83, 0.14, 5990.0)


@pytest.mark.parametrize("s, t, crack", [(1.15, 0.2, True), (1.2, 1.0, False)])
def test_a_crack_beside_a_taped_joint_is_the_crack_not_the_band_between_them(s, t, crack):
    """Seed 7's crack_01 runs 2 cm from the taped joint between two boards (a slightly whiter band).
    Under this light the morphology closed the crack, the band's edge and the frame's edge into one
    wide region, which was filled: 3200 mm² of plain board taken for a stain (in the mission it
    doubled the crack's area, and a lone frame's false anomaly). Only the crack is kept, all of it
    dark; the joint without a crack (its twin) gives nothing."""
    import cv2

    from components.anomalies.creases import creases
    from components.anomalies.edges import EdgeConfig, detect

    scene = generate(SceneSpec(room={"obstacles": 0}), 7)
    unit = CameraUnit.build(D415.scaled(0.5), np.random.default_rng(5), D415.width)
    pos, R = look_at_face(WALL_A, s, t, 0.36)
    rgb, depth, _ = render_d415(scene, Raycaster(scene.meshes), unit, pos, R, np.random.default_rng(0), JOINT_LIGHT)
    regions = detect(rgb, depth, unit.published_K, EdgeConfig(), exclude=creases(depth, unit.published_K))
    if not crack:
        assert not regions.mask.any()
        return
    assert max(regions.areas_mm2) > 2500  # the wide region is there ...
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(float)
    board = np.median(grey[regions.valid & ~regions.mask])
    assert regions.mask.sum() > 800  # ... the crack is found in it ...
    assert np.mean(grey[regions.mask] < board - 20) > 0.95  # ... and is all the mask is


def test_an_oblique_wall_with_a_band_and_a_corner_strip_without_depth_gives_no_relief():
    """A flat wall seen 30 deg off square (depth rising ~0.6 mm a pixel across the frame), the
    D415's left band and a strip at an inside corner without depth: depth itself curves across
    such a view, so a plane fitted in depth stands ~1 mm off in the middle and more at the borders
    (seed 11's false 3-D defect, -2.7 mm along the corner strip); in inverse depth it is exact. A
    4 mm head on the same wall keeps its relief."""
    K = np.array([[462.0, 0, 320], [0, 462.0, 180], [0, 0, 1]])
    rng = np.random.default_rng(4)
    v, u = np.mgrid[0:360, 0:640]
    th = np.radians(30)
    wall = 0.33 / (np.cos(th) - np.sin(th) * (u - 320) / 462)  # the plane's depth along each ray's z
    depth = wall + rng.normal(0, 0.0003, wall.shape)
    depth[:, :145] = 0.0  # the D415's left band
    depth[:, 500:600] = 0.0  # the inside corner's strip (``creases``)
    r = depth_residual(depth, K, ReliefConfig())
    judged = np.isfinite(r)
    assert np.isnan(r[:, :145]).all() and np.isnan(r[:, 500:600]).all() and judged.mean() > 0.45
    assert np.abs(r[judged]).max() < 1.5 and abs(np.median(r[judged])) < 0.1
    # what it tells apart: the same fit in depth
    z = np.where(depth > 0, depth - 0.4, 0.0)
    f = (depth > 0).astype(float)
    sigma = 25 / (1000 * 0.4 / 462)
    g = lambda a: cv2.GaussianBlur(a, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)  # noqa: E731
    x, y = (u - 320) / sigma, (v - 180) / sigma
    A = np.stack([np.stack([g(f), g(x * f), g(y * f)], -1), np.stack([g(x * f), g(x * x * f), g(x * y * f)], -1),
                  np.stack([g(y * f), g(x * y * f), g(y * y * f)], -1)], -2)[judged] + np.eye(3) * 1e-9
    coef = np.linalg.solve(A, np.stack([g(z), g(x * z), g(y * z)], -1)[judged][..., None])[..., 0]
    in_depth = 1000 * (coef[:, 0] + coef[:, 1] * x[judged] + coef[:, 2] * y[judged] - z[judged])
    assert np.median(in_depth) > 0.3 and np.abs(in_depth).max() > 2.0
    head = (u - 300) ** 2 + (v - 180) ** 2 <= 5 ** 2
    depth[head] -= 0.004
    assert depth_residual(depth, K, ReliefConfig())[180, 300] == pytest.approx(4.0, abs=0.8)


def test_the_stereos_filled_holes_are_no_3d_evidence():
    """The fused depth fills the stereo's holes (here the D415's left band) from a plane; on a
    bulging wall the fill's seam is a step. The pipeline's 3-D evidence judges only what the stereo
    measured: nothing beyond the 2 mm threshold; with the fill, the seam stands out."""
    from components.anomalies.pipeline import AnomalyPipeline, PipelineConfig
    from components.sensing.depth import fused_depth

    K = np.array([[462.0, 0, 320], [0, 462.0, 180], [0, 0, 1]])
    rng = np.random.default_rng(5)
    v, u = np.mgrid[0:360, 0:640]
    X, Y = (u - 320) * 0.38 / 462, (v - 180) * 0.38 / 462
    wall = 0.38 - 0.028 * np.exp(-((X - 0.05) ** 2 + Y ** 2) / (2 * 0.17 ** 2))  # a bulge, 28 mm at its crown
    stereo = wall + rng.normal(0, 0.0003, wall.shape)
    stereo[:, :145] = np.nan
    fused, _ = fused_depth(stereo, K, np.zeros(5), np.eye(4), None, max_depth_m=1.0)
    assert (fused[:, :145] > 0).all()  # filled
    r = AnomalyPipeline(PipelineConfig(), []).residual(stereo, fused, K)
    judged = np.isfinite(r)
    assert np.isnan(r[:, :145]).all() and judged.mean() > 0.5 and np.abs(r[judged]).max() < 2.0
    assert np.abs(fused[:, :145] - wall[:, :145]).max() < 0.005  # the fill follows the bulge (one plane: 18 mm)
    with_fill = depth_residual(fused, K, ReliefConfig())
    assert np.nanmax(np.abs(with_fill[:, 125:200])) > 1.0  # but it is no measurement: its seam shows


def test_a_hole_is_filled_from_the_surface_around_it_not_from_one_plane_through_the_frame():
    """Seed 7's scan_0007: wall_b seen 35 deg askew, its near band closer than the D415's 0.3 m
    minimum (a hole), another face beyond the wall's end filling the image's left. One plane
    through the whole frame (and linear in z) put a screw in the hole 7 cm off its wall: a false
    screw. The plane of inverse depth through the pixels around the hole puts it within a
    millimetre; where no pixel near enough is valid, nothing is filled."""
    from components.sensing.depth import fused_depth, local_plane_fill

    K = np.array([[462.0, 0, 319.5], [0, 462.0, 179.5], [0, 0, 1]])
    v, u = np.mgrid[0:360, 0:640]
    x, y = (u - 319.5) / 462, (v - 179.5) / 462

    def plane(normal, d):  # depth of the plane normal . X = d
        return d / (normal[0] * x + normal[1] * y + normal[2])

    a, b = np.radians(35), np.radians(50)
    wall = plane((np.sin(a), 0, np.cos(a)), 0.36 * np.cos(a))
    beyond = plane((-np.sin(b), 0, np.cos(b)), 0.9 * np.cos(b))
    truth = np.where(u >= 200, wall, beyond)
    stereo = truth + np.random.default_rng(3).normal(0, 0.0003, truth.shape)
    stereo[:, 535:] = np.nan  # nearer than the minimum range
    fused, _ = fused_depth(stereo, K, np.zeros(5), np.eye(4), None, max_depth_m=1.5)
    assert np.abs(fused[:, 535:] - wall[:, 535:]).max() < 0.001
    # only a corner of valid pixels: the windows that reach it fill, the far ones do not
    valid = np.zeros((360, 640), bool)
    valid[:20, :20] = True
    filled = local_plane_fill(np.where(valid, 0.4, 0.0), valid, ~valid, radii=(16, 32))
    assert np.allclose(filled[:25, :25][~valid[:25, :25]], 0.4) and not filled[100:, 100:].any()


def test_finder_readings_off_by_their_chains_tilt_the_plane_correction_and_the_pipeline_lifts_by_the_stereo():
    """Three finder readings near the image's centre, off by what their believed chains put on them
    (seed 11's finders, steady over the run: +1.6, +0.7, -1.0 mm), on an exactly measured wall.
    A plane through their differences tilts the depth by more than 4 mm at the image's edge; an
    offset moves it all by their median; "none" (the anomaly pipeline's choice: measured on four
    runs, ``evaluate.depth``) keeps the stereo as measured and fills its holes from the stereo's
    own plane."""
    from components.anomalies.pipeline import PipelineConfig
    from components.sensing.depth import fused_depth
    from schemas.robot import LaserRanges

    K = np.array([[462.0, 0, 320], [0, 462.0, 180], [0, 0, 1]])
    stereo = np.full((360, 640), 0.38)
    stereo[:, :145] = np.nan  # the D415's left band
    spots, errors = [(320, 73), (320, 287), (260, 180)], [0.0016, 0.0007, -0.0010]
    points = [0.38 * np.linalg.inv(K) @ np.array([u, v, 1.0]) for u, v in spots]
    ranges = LaserRanges(names=["lrf_0", "lrf_1", "lrf_2"], origins_m=[(0.0, 0.0, 0.0)] * 3,
                         directions=[tuple(p / np.linalg.norm(p)) for p in points],
                         distances_m=[float(np.linalg.norm(p)) + e for p, e in zip(points, errors)])
    depth = {mode: fused_depth(stereo, K, np.zeros(5), np.eye(4), ranges, 0.5, mode) for mode in ("plane", "offset", "none")}
    assert all(n == 3 for _, n in depth.values())
    plane, offset, none = (depth[m][0] for m in ("plane", "offset", "none"))
    assert np.abs(plane[:, 600:] - 0.38).max() > 0.004
    assert np.allclose(offset[:, 145:], 0.38 + 0.0007, atol=2e-4)
    assert np.array_equal(none[:, 145:], stereo[:, 145:]) and np.allclose(none[:, :145], 0.38, atol=1e-6)
    assert PipelineConfig().finder_correction == "none"


def test_frames_a_millimetre_apart_are_aligned_before_they_vote_so_a_thin_crack_keeps_its_length():
    """Five frames flag the same 1 mm crack, each lifted through its own believed pose 1-2 cells
    (mm) off the others in the wall's plane: no cell has half the votes and the plain vote keeps
    nothing of it (seed 3's crack_00 lost its thin lower third so). Each frame moved onto the
    others' vote first, the crack is whole and still one cell wide; a frame alone is not moved,
    nor are frames that already agree."""
    from components.anomalies.grid import shifted
    from components.anomalies.merge import aligned

    h, w = 60, 40
    crack = np.zeros((h, w))
    crack[5:55, 20] = 1
    offsets = [(0, 0), (0, 2), (1, -2), (-1, 1), (0, -1)]
    said = [shifted(crack, *o) for o in offsets]
    weight = [np.ones((h, w))] * len(said)
    vote = lambda masks: sum(masks) >= 0.5 * len(masks)  # noqa: E731
    assert not vote(said).any()
    moved, _ = aligned(said, said, weight, 3)
    kept = vote(moved)
    rows, cols = np.nonzero(kept)
    assert len(set(rows)) >= 49 and len(set(cols)) == 1  # its length, one cell wide
    assert abs(cols[0] - 20) <= 2  # where the frames put it, not elsewhere
    same = [crack.copy() for _ in range(4)]
    assert all((m == crack).all() for m in aligned(same, same, weight[:4], 3)[0])
    assert (aligned(said[:2], said[:2], weight[:2], 3)[0][1] == said[1]).all()


def test_a_cracks_pieces_are_linked_along_it_but_not_across_a_long_gap_or_sideways():
    """``continuity.linked``: seed 7's crack_00 came out of the vote in 17 pieces (its one-pixel
    hairline stretches lost to the blur). Pieces of a line a few cells apart are joined along it;
    a gap longer than the limit stays; a piece beside the line (a parallel stroke 6 cells off)
    is not joined sideways to it."""
    from components.anomalies.continuity import linked

    line = np.zeros((120, 60), np.uint8)
    cv2.line(line, (10, 5), (40, 115), 1, 2)
    region = line.astype(bool).copy()
    region[30:36] = False  # a 6-row gap: linked
    region[60:64] = False  # a 4-row gap: linked
    region[85:105] = False  # a 20-row gap: too long
    out = linked(region, max_gap_cells=10)
    count, _ = cv2.connectedComponents(out.astype(np.uint8), connectivity=8)
    assert count - 1 == 2, count - 1  # the two short gaps closed, the long gap left
    assert (out & ~region).sum() < 16 and not out[88:102].any()  # thin links only, nothing in the long gap
    added = out & ~region
    assert (line.astype(bool) | cv2.dilate(line, np.ones((3, 3), np.uint8)).astype(bool))[added].all()  # on the line
    side = np.zeros((120, 60), bool)
    side[20:50, 10:12] = True  # a vertical stroke
    side[20:50, 18:20] = True  # another beside it, 6 cells off: parallel, never along the gap
    assert (linked(side, max_gap_cells=10) == side).all()
    assert (linked(line.astype(bool), 10) == line.astype(bool)).all()  # one piece: as it was
