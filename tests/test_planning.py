"""The planners' pieces on inputs small enough to check: the mean entropy of a view, region growing
on the L-shaped wall, stage 3's viewpoints, the visiting order, and an arm controller that will not
go through what the map says is occupied."""
import itertools
import json

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import messages, run_mission
from components.mapping.grid import FREE, OCCUPIED, UNKNOWN, GridSpec, OccupancyGrid
from components.planning.raycast import mean_entropy, visible_voxels
from components.planning.tour import greedy_order, order, path_length
from components.scanning.viewpoints import covered_fraction, footprint, viewpoints
from components.segmentation.regions import segment
from schemas.planning import Patch


def test_mean_entropy_of_a_view_matches_a_hand_computation():
    spec = GridSpec.from_bounds((0, 0, 0), (1.0, 0.1, 0.1), 0.1)  # a row of 10 voxels along x
    grid = OccupancyGrid(spec)
    grid.update(np.array([6]), np.array([0, 1, 2]))  # free, free, free, unknown x3, occupied, unknown...
    state = grid.state()
    assert list(state[:8]) == [FREE, FREE, FREE, UNKNOWN, UNKNOWN, UNKNOWN, OCCUPIED, UNKNOWN]
    seen = visible_voxels(spec, state, np.array([0.01, 0.05, 0.05]), np.array([[1.0, 0, 0]]), 0.0, 2.0)
    assert list(seen) == [0, 1, 2, 3, 4, 5, 6]  # up to the occupied voxel, not behind it
    p = grid.probability(seen)

    def h(x):
        return -(x * np.log(x) + (1 - x) * np.log(1 - x))
    expected = (3 * h(0.4) + 3 * h(0.5) + h(0.7)) / 7  # OctoMap's miss 0.4, unknown 0.5, hit 0.7
    assert abs(mean_entropy(p) - expected) < 1e-6


def _l_wall_cloud(res=0.02):
    """Surface points of the mockup's inner faces, the floor in front, the back of leg B and a box,
    as the fine model's surface voxels would give them (with the side they were seen from)."""
    pts, out = [], []

    def plane(origin, a, b, la, lb, outward):
        s = np.arange(0, la, res) + res / 2
        t = np.arange(0, lb, res) + res / 2
        S, T = np.meshgrid(s, t)
        p = np.asarray(origin) + S.reshape(-1, 1) * np.asarray(a) + T.reshape(-1, 1) * np.asarray(b)
        pts.append(p)
        out.append(np.repeat(np.asarray(outward, float)[None], len(p), 0))

    plane((2.1, 1.6, 0.02), (1, 0, 0), (0, 0, 1), 1.5, 1.96, (0, -1, 0))       # wall_a, faces -y
    plane((3.6, 0.855, 0.02), (0, 1, 0), (0, 0, 1), 0.745, 1.96, (-1, 0, 0))   # wall_b, faces -x
    plane((3.69, 0.855, 0.02), (0, 1, 0), (0, 0, 1), 0.745, 1.96, (1, 0, 0))   # back of leg B's frame
    plane((2.0, 0.7, 0.0), (1, 0, 0), (0, 1, 0), 1.55, 0.85, (0, 0, 1))        # floor in front
    plane((2.3, 0.9, 0.4), (1, 0, 0), (0, 1, 0), 0.4, 0.4, (0, 0, 1))          # a box's top
    plane((2.3, 0.9, 0.02), (1, 0, 0), (0, 0, 1), 0.4, 0.38, (0, -1, 0))       # its front
    return np.vstack(pts), np.vstack(out)


def test_segmentation_splits_the_l_wall_into_faces_floor_and_clutter_and_the_rule_picks_the_faces():
    from components.segmentation.node import Rule, Segmenter

    pts, outward = _l_wall_cloud()
    rng = np.random.default_rng(0)
    pts = pts + rng.normal(0, 0.003, pts.shape)  # a reconstruction is not exact
    patches = segment(pts, outward, 0.02)
    assert patches == segment(pts, outward, 0.02)  # the same cloud, the same ids
    big = {p.id: p for p in patches if p.area_m2 > 0.1}
    normals = {pid: np.round(p.normal, 1).tolist() for pid, p in big.items()}
    assert sorted(map(tuple, normals.values())) == sorted([(0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (1.0, 0.0, 0.0),
                                                          (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)])
    wall_a = next(p for p in patches if np.allclose(np.round(p.normal, 1), [0, -1, 0]) and p.area_m2 > 2)
    assert abs(wall_a.area_m2 - 1.5 * 1.96) < 0.1 and abs(wall_a.centroid_m[1] - 1.6) < 0.01
    rule = Segmenter.Config(target={"min_m": [1.9, 0.7, 0.0], "max_m": [3.8, 1.8, 2.1]}, rule=Rule())
    node = Segmenter.__new__(Segmenter)
    node.config = rule
    chosen = [p for p in patches if node.chosen(p)]
    assert len(chosen) == 2  # both faces; not the back of leg B (faces away), not the floor, not the box
    assert {tuple(np.round(p.normal, 1)) for p in chosen} == {(0.0, -1.0, 0.0), (-1.0, 0.0, 0.0)}


def _wall_patch(length=1.5, height=1.96):
    return Patch(id=0, normal=(0.0, -1.0, 0.0), d=1.6, centroid_m=(2.85, 1.6, 1.0), axis_u=(1.0, 0.0, 0.0),
                 axis_v=(0.0, 0.0, 1.0), extent_u_m=(-length / 2, length / 2), extent_v_m=(-height / 2, height / 2),
                 area_m2=length * height, points=1000, vertical=True)


@pytest.mark.parametrize("overlap", [0.1, 0.2, 0.4])
def test_scan_viewpoints_cover_the_patch_at_the_set_overlap_square_to_it(overlap):
    patch = _wall_patch()
    views = viewpoints(patch, 0.5, overlap, 69.4, 42.5)
    assert covered_fraction(patch, views) >= 0.99
    w, h = footprint(0.5, 69.4, 42.5)
    centres = np.round([((a.footprint[0] + a.footprint[1]) / 2, (a.footprint[2] + a.footprint[3]) / 2)
                        for a in views], 9)
    rows = {v: np.sort(centres[centres[:, 1] == v, 0]) for v in np.unique(centres[:, 1])}
    cols = {u: np.sort(centres[centres[:, 0] == u, 1]) for u in np.unique(centres[:, 0])}
    assert len(rows) >= 2 and len(cols) >= 2  # a grid: the wall needs several views each way
    steps_u = np.concatenate([np.diff(r) for r in rows.values()])  # neighbours in a row
    steps_v = np.concatenate([np.diff(c) for c in cols.values()])  # neighbours in a column
    assert len(steps_u) and len(steps_v)
    # neighbouring footprints overlap by at least the set share of a footprint
    assert np.all(1 - steps_u / w >= overlap - 1e-9), (steps_u, w, overlap)
    assert np.all(1 - steps_v / h >= overlap - 1e-9), (steps_v, h, overlap)
    for vp in views:  # square to the wall, at the standoff, on its side
        assert np.allclose(vp.rotation[:, 2], [0, 1, 0]) and abs(1.6 - vp.position[1] - 0.5) < 1e-9
        assert abs(np.linalg.det(vp.rotation) - 1) < 1e-9
    # with a margin, the outer footprints reach that far past both ends along the wall (a screw 2 cm
    # from the corner sits well inside a frame), top and bottom as before
    framed = viewpoints(patch, 0.5, overlap, 69.4, 42.5, margin_m=0.05)
    fp = np.array([v.footprint for v in framed])
    (u0, u1), (v0, v1) = patch.extent_u_m, patch.extent_v_m
    assert fp[:, 0].min() == pytest.approx(u0 - 0.05) and fp[:, 1].max() == pytest.approx(u1 + 0.05)
    assert fp[:, 2].min() == pytest.approx(v0) and fp[:, 3].max() == pytest.approx(v1)
    assert len(framed) >= len(views)


def test_scan_viewpoints_reach_without_colliding_with_the_real_wall():
    """Every viewpoint of the mockup's faces has a collision-free IK solution against the true
    scene (the planner checks against its map; here against the truth, which is stricter)."""
    from components.arm.collision import CollisionChecker
    from components.arm.kinematics import Kinematics
    from components.scene.generator import generate
    from schemas.scene import SceneSpec
    import pinocchio as pin

    scene = generate(SceneSpec(room={"obstacles": 0}, mockup={"resolution_mm": 20}), 1)
    kin = Kinematics()
    checker = CollisionChecker(kin, [o for o in scene.meshes.objects if o.kind != "screw"])
    rng = np.random.default_rng(0)
    solved = 0
    views = viewpoints(_wall_patch(), 0.5, 0.2, 69.4, 42.5)
    for vp in views:
        res = kin.ik(pin.SE3(vp.rotation, vp.position), "d415_optical", rng=rng)
        if res.ok and not checker.in_collision(res.q):
            solved += 1
    assert solved >= len(views) - 3  # the lowest row near the floor may be out of the arm's reach


def _wall_cloud(patch, spacing=0.01, hole=None):
    """Points on the patch's plane; ``hole`` (u0, u1, v0, v1) left out."""
    u = np.arange(patch.extent_u_m[0], patch.extent_u_m[1], spacing)
    v = np.arange(patch.extent_v_m[0], patch.extent_v_m[1], spacing)
    U, V = (a.ravel() for a in np.meshgrid(u, v))
    if hole is not None:
        keep = ~((U >= hole[0]) & (U <= hole[1]) & (V >= hole[2]) & (V <= hole[3]))
        U, V = U[keep], V[keep]
    c, au, av = (np.array(x) for x in (patch.centroid_m, patch.axis_u, patch.axis_v))
    return c + U[:, None] * au + V[:, None] * av


def test_measured_patch_coverage_finds_the_hole_and_only_the_hole():
    from components.scanning.gaps import PatchCoverage

    patch = _wall_patch()
    full = PatchCoverage([patch])
    full.add(_wall_cloud(patch))
    assert full.fraction() == 1.0 and full.gaps() == []  # no hole: nothing to fill
    holed = PatchCoverage([patch])
    holed.add(_wall_cloud(patch, hole=(-0.3, 0.0, -0.9, -0.6)))
    holed.add(_wall_cloud(patch)[::7] + np.array([0.0, -0.2, 0.0]))  # points off the plane count for nothing
    gaps = holed.gaps()
    assert len(gaps) == 1
    g = gaps[0].points
    assert np.all((g[:, 0] > 2.85 - 0.33) & (g[:, 0] < 2.85 + 0.03) & (g[:, 2] > 0.1 - 0.03) & (g[:, 2] < 0.4 + 0.03))
    assert 0.9 < holed.fraction() < 0.98


def test_the_region_to_cover_follows_the_surface_past_a_short_patch():
    """The segmenter's rectangle stops 0.3 m short of the wall's free end: where the dense cloud
    shows the wall going on, its unseen low corner becomes a gap; a wall that ends at the
    rectangle adds nothing (the first test)."""
    from components.scanning.gaps import PatchCoverage

    patch = _wall_patch()
    u1 = patch.extent_u_m[1]
    wall = patch.model_copy(update={"extent_u_m": (patch.extent_u_m[0], u1 + 0.3)})
    v0, v1 = patch.extent_v_m
    cover = PatchCoverage([patch])
    cover.add(_wall_cloud(wall, hole=(u1 + 0.05, u1 + 0.3, v0, v0 + 0.4)))
    gaps = cover.gaps()
    assert len(gaps) == 1
    c, au, av = (np.array(x) for x in (patch.centroid_m, patch.axis_u, patch.axis_v))
    uv = np.stack([(gaps[0].points - c) @ au, (gaps[0].points - c) @ av], axis=1)
    assert uv[:, 0].min() > u1 and uv[:, 0].max() < u1 + 0.3  # beyond the rectangle, inside the wall
    assert uv[:, 1].min() > v0 - 0.01 and uv[:, 1].max() < v0 + 0.43
    assert 0.9 < cover.fraction() < 0.99
    cover.add(_wall_cloud(wall))  # now seen: nothing left
    assert cover.gaps() == [] and cover.fraction() == 1.0


def test_gap_views_look_past_an_obstacle_the_map_knows():
    """A box stands in front of the low part of the wall: the square view is hidden, the view the
    gap planner picks sees the hole's cells from above or the side, the box's voxels not in the way."""
    from components.scanning.gaps import PatchCoverage, plan_gap_views, sees

    patch = _wall_patch()
    cover = PatchCoverage([patch])
    cover.add(_wall_cloud(patch, hole=(-0.3, 0.0, -0.9, -0.6)))
    grid = OccupancyGrid(GridSpec.from_bounds((1.5, 0.0, 0.0), (4.0, 2.0, 2.2), 0.05))
    box = grid.spec.flat_of_points(np.stack(np.meshgrid(np.arange(2.5, 2.85, 0.02), np.arange(1.25, 1.45, 0.02),
                                                        np.arange(0.0, 0.5, 0.02), indexing="ij"), -1).reshape(-1, 3))
    grid.update(np.unique(box), np.zeros(0, np.int64))
    state = grid.state()
    gap = cover.gaps()[0]
    square = gap.centroid + 0.5 * gap.normal
    assert sees(square, gap.centroid, gap.points, grid.spec, state, 19, (0.3, 1.1)).mean() < 0.2  # hidden
    views = plan_gap_views(cover.gaps(), grid.spec, state, lambda p, R: np.zeros(7), max_views=3,
                           distances_m=[0.5, 0.7], tilts_deg=[0, 20, 35, 50], azimuths=8, half_angle_deg=19,
                           range_m=(0.3, 1.1))
    assert views and np.any([v.sees for v in views], axis=0).mean() > 0.95  # together they see it all
    assert all(v.position[1] < 1.6 for v in views)  # on the side of the wall the sensor sees it from
    none = plan_gap_views(cover.gaps(), grid.spec, state, lambda p, R: None, max_views=3, distances_m=[0.5],
                          tilts_deg=[0, 30], azimuths=8, half_angle_deg=19, range_m=(0.3, 1.1))
    assert none == []  # nothing reachable: nothing planned


def test_a_tile_behind_a_box_is_seen_by_views_aimed_at_its_quarters_from_beside_the_box():
    """The lowest tile's square view would put the camera in the box in front of it: its four
    quarters (clipped to the patch) are aimed at from wherever they are seen past the box, by views
    the arm can take (here: any eye 10 cm clear of the box)."""
    from components.scanning.gaps import plan_gap_views, sees, tile_gaps
    from components.scanning.viewpoints import footprint

    patch = _wall_patch()
    grid = OccupancyGrid(GridSpec.from_bounds((1.5, 0.0, 0.0), (4.0, 2.0, 2.2), 0.05))
    lo, hi = np.array([2.3, 1.1, 0.0]), np.array([2.75, 1.45, 0.5])
    box = grid.spec.flat_of_points(np.stack(np.meshgrid(*(np.arange(a, b, 0.02) for a, b in zip(lo, hi)),
                                                        indexing="ij"), -1).reshape(-1, 3))
    grid.update(np.unique(box), np.zeros(0, np.int64))
    state = grid.state()
    spot = np.array([2.5, 1.6, 0.2])
    gaps = tile_gaps(patch, spot, footprint(0.5, 69.4, 42.5), 0.03)
    assert len(gaps) == 4
    points = np.vstack([g.points for g in gaps])
    assert points[:, 2].min() >= 0.02 and np.ptp(points[:, 0]) > 0.6  # on the patch, the tile's width
    clear = lambda eye, R: None if np.all((eye > lo - 0.1) & (eye < hi + 0.1)) else np.zeros(7)  # noqa: E731
    assert clear(spot + 0.5 * np.array(patch.normal), None) is None  # the square view is in the box
    views = plan_gap_views(gaps, grid.spec, state, clear, max_views=4, distances_m=[0.5], tilts_deg=[20, 35, 50],
                           azimuths=8, half_angle_deg=19, range_m=(0.3, 1.1))
    assert views, "no view takes the tile's quarters past the box"
    square = spot + 0.5 * np.array(patch.normal)
    assert sees(square, spot, points, grid.spec, state, 19, (0.3, 1.1)).mean() < 0.5  # the box hides it from there
    seen = np.zeros(len(points), bool)
    for v in views:
        seen |= sees(v.position, v.position + v.rotation[:, 2], points, grid.spec, state, 19, (0.3, 1.1))
    assert seen.mean() > 0.9, seen.mean()


def test_a_tiles_parts_end_at_its_edges_and_pooled_views_take_several_parts_at_once():
    """A blocked tile split 3 x 3: its parts' centres lie a sixth of the tile from its edges (a
    quarter's lay a quarter in: 12 cm from a screw at a wall's free end); scored on the whole
    tile's cells, one view takes several parts, so fewer views cover it than one per part."""
    from components.scanning.gaps import plan_gap_views, tile_gaps
    from components.scanning.viewpoints import footprint

    patch = _wall_patch()
    grid = OccupancyGrid(GridSpec.from_bounds((1.5, 0.0, 0.0), (4.0, 2.0, 2.2), 0.05))
    state = grid.state()
    w, h = footprint(0.38, 69.4, 42.5)
    spot = np.array([2.85, 1.6, 1.0])
    quarters, ninths = (tile_gaps(patch, spot, (w, h), 0.03, parts=k) for k in (2, 3))
    assert len(quarters) == 4 and len(ninths) == 9
    assert sum(len(g.points) for g in ninths) == pytest.approx(sum(len(g.points) for g in quarters), rel=0.15)
    corner = spot - np.array([w / 2, 0.0, h / 2])
    nearest = lambda gaps: min(np.linalg.norm(g.centroid - corner) for g in gaps)  # noqa: E731
    assert nearest(ninths) < 0.72 * nearest(quarters)
    kw = dict(max_views=9, distances_m=[0.38, 0.5], tilts_deg=[20, 35], azimuths=8, half_angle_deg=19,
              range_m=(0.3, 0.7))
    anywhere = lambda eye, R: np.zeros(7)  # noqa: E731
    one_each = plan_gap_views(ninths, grid.spec, state, anywhere, **kw)
    pooled = plan_gap_views(ninths, grid.spec, state, anywhere, pooled=True, **kw)
    assert len(one_each) == 9
    assert len(pooled) <= 3  # a third of the views or fewer (3 here: each takes about three parts)
    assert np.any([v.sees for v in pooled], axis=0).mean() > 0.95  # together they still see the whole tile
    assert plan_gap_views(ninths, grid.spec, state, lambda eye, R: None, pooled=True, **kw) == []


def test_the_close_scan_backs_a_blocked_view_off_no_farther_than_its_detector_sees():
    """The anomaly detector cuts at 50 cm: the close scan (0.38 m) backs a blocked view off once
    (0.48 m), not twice (0.58 m, where seed 3 lost a crack in the inside corner), then tilts and
    turns it at the standoff; stage 2's scan (for screws, 0.5 m) still backs off twice."""
    from components.planning.stage import ViewChoice
    from components.scanning.node import CloseScanner, Scanner

    def distances(cls):
        planner = cls.__new__(cls)
        planner.config = cls.Config()
        d = planner.config.standoff_m
        spot = np.array([2.85, 1.6, 1.0])
        R = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # looking along +y at the wall
        view = ViewChoice(spot - d * R[:, 2], R, ["d415"], "d415_optical", "t", {"patch": 0})
        return [(float(np.linalg.norm(p - spot)), note) for p, _, note in planner._alternatives(view)]

    close = distances(CloseScanner)
    assert max(d for d, _ in close) <= 0.5 + 1e-9
    assert [n for _, n in close][:4] == ["", "rolled 180 deg", "backed off 0.10 m", "rolled 180 deg, backed off 0.10 m"]
    assert any("tilted" in n for _, n in close)
    assert any(abs(d - 0.7) < 1e-9 for d, _ in distances(Scanner))


def test_tour_is_optimal_on_small_sets_and_beats_greedy_on_large_ones():
    rng = np.random.default_rng(4)
    start = np.zeros(3)
    pts = rng.random((7, 3)) * 3
    best, length, greedy = order(pts, start)
    brute = min(path_length(pts, list(p), start) for p in itertools.permutations(range(7)))
    assert abs(length - brute) < 1e-9 and greedy >= length
    pts = rng.random((60, 3)) * 3
    best, length, greedy = order(pts, start)
    assert sorted(best) == list(range(60))
    assert length < 0.97 * greedy and greedy == pytest.approx(path_length(pts, greedy_order(pts, start), start))
    assert order(pts, start) == (best, length, greedy)  # deterministic: replays identically


MAP_BLOCK = """
name: mapblock
seed: 2
stop_when: [goals]
duration_s: 60
clock: {{provider: sim, real_time_factor: null, lockstep: true}}
scene: {{mockup: {{resolution_mm: 20}}, room: {{obstacles: 0}}}}
site:
  bounds: {{min_m: [-1.0, -1.5, 0.0], max_m: [6.8, 3.3, 2.9]}}
nodes:
  - name: sim
    component: components.sim.node:Sim
    config: {{observable_poses: 0, export_scene: false}}
    inputs: {{trajectory: arm/trajectory}}
  - name: amap
    component: components.demo.probes:MapScript
    config: {{occupied: {occupied}}}
  - name: arm
    component: components.arm.controller:ArmController
    config: {{search_iterations: {iterations}}}
    inputs: {{goal: goals/goal, joint_states: sim/joint_states, map_info: amap/info, map_updates: amap/updates}}
  - name: goals
    component: components.demo.goals:GoalSequence
    config: {{start_after_s: 0.5, goals: [{{goal_id: across, joints: [4.4, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0]}}]}}
    inputs: {{result: arm/result}}
"""


@pytest.mark.parametrize("case", ["pillar", "wall"])
def test_the_controller_does_not_go_through_occupied_voxels(tmp_path, case):
    """A pillar on the straight path: the controller goes around it (searched path), every sample
    clear of it. A wall across the whole track: no path, in_collision, naming the map."""
    mockup = [{"min_m": [2.05, 1.55, 0.0], "max_m": [3.7, 1.75, 2.0]}, {"min_m": [3.55, 0.8, 0.0], "max_m": [3.75, 1.75, 2.0]}]
    occupied = {"pillar": [{"min_m": [1.5, 0.5, 0.8], "max_m": [1.9, 1.4, 2.9]}],
                "wall": [{"min_m": [1.6, -1.5, 0.0], "max_m": [1.9, 3.3, 2.9]}]}[case] + mockup  # the map knows the mockup
    # no way through a wall: a short search proves it as well as the default 2500 iterations (20 s)
    iterations = 300 if case == "wall" else 2500
    proc, out = run_mission(tmp_path, MAP_BLOCK.format(occupied=json.dumps(occupied), iterations=iterations), timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = messages(out, "arm/result")[0]
    if case == "wall":
        assert result["status"] == "in_collision" and "map: occupied" in result["detail"], result
        return
    assert result["status"] == "reached", result
    from components.arm.body import RobotBody
    from components.arm.kinematics import Kinematics

    body = RobotBody(Kinematics(), spacing_m=0.025)
    box = occupied[0]
    for s in messages(out, "sim/joint_states"):
        p = body.points(np.array(s["position"]))
        assert not np.any(np.all((p >= box["min_m"]) & (p <= box["max_m"]), axis=1))


def test_rrt_connect_goes_around_a_wall_and_gives_up_on_a_closed_one():
    """A 2-D wall with a gap: the path found has every edge clear; with the gap closed: None."""
    from components.arm.rrt import _edge_free, rrt_connect

    lower, upper = np.array([0.0, 0.0]), np.array([1.0, 1.0])

    def free_with_gap(q):
        return not (0.45 <= q[0] <= 0.55 and q[1] < 0.8)

    path = rrt_connect(np.array([0.1, 0.1]), np.array([0.9, 0.1]), lower, upper, free_with_gap,
                       np.random.default_rng(3), step=0.01, reach=0.2, max_iterations=3000)
    assert path is not None and len(path) >= 3
    assert all(_edge_free(a, b, free_with_gap, 0.01) for a, b in zip(path[:-1], path[1:]))
    assert max(q[1] for q in path) >= 0.8  # it went through the gap
    closed = rrt_connect(np.array([0.1, 0.1]), np.array([0.9, 0.1]), lower, upper,
                         lambda q: not (0.45 <= q[0] <= 0.55), np.random.default_rng(3),
                         step=0.01, reach=0.2, max_iterations=300)
    assert closed is None


def test_map_collision_occupied_unknown_and_where_the_robot_already_is():
    """A configuration whose body reaches into an occupied voxel is blocked, named; the unknown
    blocks only while exploring; voxels the body is in at the start do not count."""
    from components.arm.kinematics import Kinematics
    from components.arm.map_collision import MapCollision
    from components.mapping.grid import GridSpec, OccupancyGrid
    from components.mapping.replica import info_of

    kin = Kinematics()
    grid = OccupancyGrid(GridSpec.from_bounds([-1.0, -1.5, 0.0], [6.8, 3.3, 2.9], 0.05))
    centres = grid.spec.centers(np.arange(grid.spec.size))
    values = np.full(grid.spec.size, grid.model.clamp_min, np.float32)  # all known free
    q = np.array([2.0, 1.5708, 0.2, -0.2, 0.0, 0.4, 0.0])
    mc = MapCollision(kin)
    mc.on_info(info_of("coarse", grid))
    tip = mc.body.points(q)[np.argmax(mc.body.points(q)[:, 1])]  # the body's point farthest along +y
    block = np.all(np.abs(centres - tip) <= 0.06, axis=1)
    values[block] = grid.model.clamp_max
    mc.replica.grid.set_values(np.arange(grid.spec.size), values)
    free_q = q.copy()
    free_q[0] = 4.0
    assert mc.blocked(free_q, avoid_unknown=True) is None
    hit = mc.blocked(np.stack([free_q, q]), avoid_unknown=False)
    assert hit is not None and hit.index == 1 and "occupied voxel" in hit.reason and not hit.lasting
    assert mc.blocked(q, avoid_unknown=False, start=q) is None  # the robot is there already
    assert mc.blocked(q, avoid_unknown=False, here=mc.touched(free_q)) is not None  # elsewhere: it counts
    # a goal posture keeps a clearance: just clear of the block is still too close, farther is not
    shifts = np.arange(0.02, 0.5, 0.01)
    first_free = next(d for d in shifts if mc.blocked(q + [d, 0, 0, 0, 0, 0, 0], avoid_unknown=False) is None)
    assert "within 0.03 m" in mc.too_close(q + [first_free, 0, 0, 0, 0, 0, 0], np.zeros(0, np.int64))
    assert mc.too_close(q + [first_free + 0.12, 0, 0, 0, 0, 0, 0], np.zeros(0, np.int64)) is None
    unknown = values.copy()
    unknown[block] = 0.0
    mc.replica.grid.set_values(np.arange(grid.spec.size), unknown)
    mc.replica.grid.known[block] = False
    assert mc.blocked(q, avoid_unknown=False) is None
    hit = mc.blocked(q, avoid_unknown=True)
    assert "unknown voxel" in hit.reason and not hit.lasting  # a later look may clear it
    # the body past the site's bounds (the arm reaching beyond the track's end): never to be seen
    beyond = q.copy()
    beyond[0] = 6.75
    hit = mc.blocked(beyond, avoid_unknown=True)
    assert hit is not None and hit.lasting and "outside the site's bounds" in hit.reason
    assert mc.blocked(beyond, avoid_unknown=False) is None  # scanning: the unknown does not block


def _mapped_corner(lo, hi, resolution):
    """A grid as the mapper holds an inside corner (wall_a's face at y = 1.6, wall_b's at
    x = 3.595, the floor): every voxel a solid (grown by 5 mm of noise) reaches is occupied, the
    rest free."""
    from components.mapping.grid import GridSpec, OccupancyGrid
    solids = [((2.1, 1.6, 0.0), (3.7, 1.7, 1.98)), ((3.595, 0.855, 0.0), (3.7, 1.7, 1.98)),
              ((-1.0, -1.5, -0.05), (6.8, 3.3, 0.0))]
    grid = OccupancyGrid(GridSpec.from_bounds(lo, hi, resolution))
    centres = grid.spec.centers(np.arange(grid.spec.size))
    occupied = np.zeros(grid.spec.size, bool)
    for low, high in solids:
        occupied |= np.all((centres - resolution / 2 < np.array(high) + 0.005)
                           & (centres + resolution / 2 > np.array(low) - 0.005), axis=1)
    grid.set_values(np.arange(grid.spec.size),
                    np.where(occupied, grid.model.clamp_max, grid.model.clamp_min).astype(np.float32))
    return grid


def _collision(coarse, fine=None):
    from components.arm.kinematics import Kinematics
    from components.arm.map_collision import MapCollision
    from components.mapping.replica import info_of
    mc = MapCollision(Kinematics())
    mc.on_info(info_of("coarse", coarse))
    mc.coarse.replica.grid.set_values(np.arange(coarse.spec.size), coarse.log_odds)
    if fine is not None:
        mc.on_fine_info(info_of("fine", fine))
        mc.fine.replica.grid.set_values(np.arange(fine.spec.size), fine.log_odds)
        mc.fine.replica.grid.known[:] = fine.known
    return mc


def test_the_fine_map_lets_the_laser_reach_a_screw_two_centimetres_from_an_inside_corner():
    """Seed 5's loose screw_21: 2 cm from the inside corner, 15 cm up. In the coarse grid's 5 cm
    voxels, with the arm's margin and a goal's clearance, no view of the screw checker's is free;
    with the fine grid (2 cm) judging the kit and wrist where it knows the voxels, the wide yaws
    are. Where the fine grid has not seen, and for the rest of the body, the coarse one decides."""
    from components.planning.reach import Reachability
    from components.planning.stage import look_at, oblique_eye
    from components.screws.checker import ScrewChecker
    from runtime.mission import load_mission

    coarse = _mapped_corner((-1.0, -1.5, 0.0), (6.8, 3.3, 2.9), 0.05)
    fine = _mapped_corner((1.9, 0.7, 0.0), (3.8, 1.8, 2.1), 0.02)
    site = load_mission("missions/inspect.yaml").site
    screw, normal, along = np.array([3.595, 1.58, 0.15]), np.array([-1.0, 0, 0]), np.array([0, -1.0, 0])
    options = [(0.25, 0.0, 0.0)] + ScrewChecker.Config().alternatives

    def reachable(mc):
        reach = Reachability(site, np.random.default_rng(0), mc)
        out = {}
        for standoff, yaw, pitch in options:
            eye = oblique_eye(screw, normal, along, standoff, yaw, pitch)
            q = reach.solve("lrf_0", eye, look_at(eye, screw), free_roll=True)
            if q is not None:
                out[(standoff, yaw, pitch)] = q
        return out

    assert reachable(_collision(coarse)) == {}
    with_fine = reachable(_collision(coarse, fine))
    assert with_fine and all(yaw >= 40 for _, yaw, _ in with_fine)  # turned away from wall_a, not square on
    q = next(iter(with_fine.values()))
    # the fine grid blind there: the coarse one's call again
    blind = _mapped_corner((1.9, 0.7, 0.0), (3.8, 1.8, 2.1), 0.02)
    blind.known[:] = False
    mc = _collision(coarse, blind)
    assert mc.blocked(q, avoid_unknown=False) is not None or mc.too_close(q, np.zeros(0, np.int64)) is not None
    # the fine grid judges the forearm, wrist and kit only: a coarse voxel on the upper arm still blocks
    mc = _collision(coarse, fine)
    assert mc.blocked(q, avoid_unknown=False) is None and mc.too_close(q, np.zeros(0, np.int64)) is None
    # what the coarse grid excuses (its 5 cm voxels around where the arm is now) stays excused on the
    # fine grid: with the fine grid's 2 cm alone, seed 3's arm by wall_b's free end found every way
    # out blocked and the explorer gave up
    from components.arm.map_collision import Excused
    kit = mc.fine.body.points(q)[mc.fine.body.part(("kit_plate_0",))][0]
    trap = _collision(coarse, fine)
    cell = trap.fine.replica.spec.flat_of_points(kit[None])
    trap.fine.replica.grid.set_values(cell, np.array([trap.fine.replica.grid.model.clamp_max], np.float32))
    assert trap.blocked(q, avoid_unknown=False) is not None
    around = np.sort(trap.replica.spec.flat_of_points(kit[None]))
    assert trap.blocked(q, avoid_unknown=False, here=Excused(coarse=around)) is None
    upper_arm = mc.body.points(q)[mc.body.part(("link_2_0",))]
    cell = mc.replica.spec.flat_of_points(upper_arm[len(upper_arm) // 2][None])
    mc.replica.grid.set_values(cell, np.array([mc.replica.grid.model.clamp_max], np.float32))
    hit = mc.blocked(q, avoid_unknown=False)
    assert hit is not None and "occupied voxel" in hit.reason


def _corner_patches() -> list[Patch]:
    """An inside corner: wall_a in the plane y = 1 (x 2..3.5), wall_b in x = 3.5 coming towards
    the robot (y 0.2..1), both 2 m high; the robot is at y < 1, x < 3.5."""
    a = Patch(id=0, normal=(0.0, -1.0, 0.0), d=1.0, centroid_m=(2.75, 1.0, 1.0), axis_u=(1.0, 0.0, 0.0),
              axis_v=(0.0, 0.0, 1.0), extent_u_m=(-0.75, 0.75), extent_v_m=(-1.0, 1.0), area_m2=3.0, points=0,
              vertical=True)
    b = Patch(id=1, normal=(-1.0, 0.0, 0.0), d=3.5, centroid_m=(3.5, 0.6, 1.0), axis_u=(0.0, -1.0, 0.0),
              axis_v=(0.0, 0.0, 1.0), extent_u_m=(-0.4, 0.4), extent_v_m=(-1.0, 1.0), area_m2=1.6, points=0,
              vertical=True)
    return [a, b]


def test_an_oblique_view_behind_the_other_wall_of_a_corner_is_blocked_and_the_other_side_is_clear():
    """A target on wall_a 2 cm from the corner: the square view and the view turned away from the
    corner see it; turned 25 deg towards the corner the sensor is behind wall_b (its line crosses
    wall_b 4 cm in front of wall_a, inside wall_b even if its patch stops 3 cm short of the corner);
    a target in the middle of the wall is clear from both sides."""
    from components.planning.stage import blocking_surface, oblique_eye

    walls = _corner_patches()
    target, n, u = np.array([3.48, 1.0, 1.0]), np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    assert blocking_surface(target + 0.35 * n, target, walls) is None
    towards = oblique_eye(target, n, u, 0.35, 25.0, 0.0)
    assert towards[0] > 3.5 and blocking_surface(towards, target, walls).id == 1
    short = [walls[0], walls[1].model_copy(update={"extent_u_m": (-0.37, 0.4)})]  # stops 3 cm short
    assert blocking_surface(towards, target, short).id == 1
    assert blocking_surface(oblique_eye(target, n, u, 0.35, -25.0, 0.0), target, walls) is None
    assert blocking_surface(oblique_eye(target, n, u, 0.35, 0.0, 25.0), target, walls) is None
    middle = np.array([2.75, 1.0, 1.0])
    for yaw in (-40.0, 40.0):
        assert blocking_surface(oblique_eye(middle, n, u, 0.5, yaw, 0.0), middle, walls) is None
    # a view from behind wall_a itself (the wrong side) is blocked by wall_a
    assert blocking_surface(middle - 0.35 * n, middle + 0.02 * n, walls).id == 0


def test_a_scan_view_whose_way_collides_is_tried_once_more_after_the_others():
    """The arm accepted the goal but not the way there (from the posture it was in): the view goes
    to the end of the scan, once; a second refusal, or a goal that itself collides, skips it."""
    from components.planning.stage import ViewChoice
    from components.scanning.node import Scanner
    from schemas.robot import MoveResult

    scanner = Scanner.__new__(Scanner)  # the planner's bookkeeping only: no bus
    scanner.stage, scanner.lengths, scanner.published = "scan", (0.0, 0.0), []
    scanner.publish = lambda output, msg: scanner.published.append(msg)
    views = [ViewChoice(np.array([0.0, 0.1 * i, 1.0]), np.eye(3), ["d415"], "d415_optical", f"v{i}",
                        {"patch": 0, "index": i}) for i in range(3)]
    scanner.record = [scanner._view(i, v, "planned") for i, v in enumerate(views)]
    scanner.plan = list(views[1:])
    path = MoveResult(goal_id="g", status="in_collision", detail="path collides at t=0.30 s with the map: x",
                      failed_at="path")
    goal = MoveResult(goal_id="g", status="in_collision", detail="goal posture collides with the map: x",
                      failed_at="goal")

    scanner.view_failed(views[0], path)
    assert [v.label for v in scanner.plan] == ["v1", "v2", "v0"] and scanner.record[0].status == "planned"
    assert "retried after the others" in scanner.record[0].detail
    scanner.view_failed(scanner.plan[-1], path)
    assert len(scanner.plan) == 3 and scanner.record[0].status == "skipped"
    scanner.view_failed(views[1], goal)
    assert len(scanner.plan) == 3 and scanner.record[1].status == "skipped"
    assert scanner.published[-1].views[0].status == "skipped"


def test_a_view_failing_for_good_stays_set_aside_when_the_explorer_comes_back():
    """A frontier the arm could not look at because of the map is tried again once the sensor has
    moved on (more may be known then); one it could not look at for a lasting reason (past the
    site's bounds, no IK, its own body) stays set aside whenever the sensor is back there."""
    from components.exploration.node import Explorer
    from components.planning.stage import ViewChoice
    from schemas.robot import MoveResult

    explorer = Explorer.__new__(Explorer)  # the planner's bookkeeping only: no bus
    explorer.config = Explorer.Config()
    explorer.aside, explorer.futile, explorer.seen_in_vain = [], [], []
    here, away = np.array([5.6, 0.0, 1.5]), np.array([4.0, 0.0, 1.5])
    explorer.sensor_pose = {"kinect": np.eye(4)}
    explorer.sensor_pose["kinect"][:3, 3] = here
    unknown_ahead, past_the_end = np.array([5.5, 1.2, 1.0]), np.array([6.7, 0.3, 1.8])
    for target, lasting in ((unknown_ahead, False), (past_the_end, True)):
        view = ViewChoice(here, np.eye(3), ["kinect"], "kinect_optical", "f", {"target": target})
        explorer.view_failed(view, MoveResult(goal_id="g", status="in_collision", failed_at="goal", lasting=lasting,
                                              detail="goal posture collides with the map: ..."))
    assert len(explorer.set_aside(here)) == 2
    assert len(explorer.set_aside(away)) == 0  # elsewhere both may be tried
    back = explorer.set_aside(here + [0.05, 0, 0])
    assert len(back) == 1 and np.allclose(back[0], past_the_end)  # the map-dependent one is tried again
    # a travel along the track whose posture fails for good there (it reached past the site's end
    # on seed 3, 33 times) is not taken there again: the sensor steps towards the frontier instead
    explorer.config = Explorer.Config(travel_posture=[0.0, -0.3, 0.6, 0.0, 0.9, 0.0])
    explorer.mission = SimpleNamespace(site=SimpleNamespace(track=SimpleNamespace(length_m=5.8)))
    explorer.last_joints, explorer.no_travel = [1.0] + [0.0] * 6, []
    far = np.array([6.6, 0.5, 1.0])
    ride = explorer.travel(far, dist=5.0)
    assert ride is not None and ride.joints[0] == pytest.approx(5.8)
    assert explorer.travel(far, dist=2.0) is None  # near enough to look at
    explorer.view_failed(ride, MoveResult(goal_id="g", status="in_collision", failed_at="goal", lasting=False,
                                          detail="goal posture collides with the map: unknown voxel"))
    assert explorer.travel(far, dist=5.0) is not None  # the map may clear: ride there again later
    explorer.view_failed(ride, MoveResult(goal_id="g", status="in_collision", failed_at="goal", lasting=True,
                                          detail="goal posture collides with the map: outside the site's bounds"))
    assert explorer.travel(far, dist=5.0) is None and explorer.travel(np.array([3.0, 0.5, 1.0]), dist=5.0) is not None


def test_the_close_scan_sees_some_tiles_again_rolled_and_takes_them_as_planned_or_not_at_all():
    """For the registrar's self-calibration: per patch two tiles of its middle row, away from its
    ends, each followed at once by the same view rolled 90, 180 and 270 degrees about the camera's
    axis; such a view is never backed off, tilted or aimed around (it is the posture that counts);
    stage 2's scan has none."""
    from components.scanning.node import CloseScanner, Scanner
    from schemas.planning import SurfacePatches

    def planned(cls):
        planner = cls.__new__(cls)  # the planner's bookkeeping only: no bus
        planner.config, planner.stage, planner.published = cls.Config(), cls.stage, []
        planner.patches = SurfacePatches(source="fine", patches=[_wall_patch()], chosen=[0])
        planner.sensor_pose, planner.spec_wired = {}, lambda name: False
        planner.publish = lambda output, msg: planner.published.append(msg)
        planner.begin()
        return planner

    close = planned(CloseScanner)
    rolled = [i for i, v in enumerate(close.plan) if v.extra.get("calibration")]
    tiles = [v for v in close.plan if not v.extra.get("calibration")]
    assert len(rolled) == 6 and len(tiles) == len(close.plan) - 6
    cols = sorted({int(v.label.split("c")[-1]) for v in tiles})
    for i in rolled[::3]:
        tile = close.plan[i - 1]
        assert not tile.extra.get("calibration")
        assert int(tile.label.split("c")[-1]) not in (cols[0], cols[-1])  # not at the patch's ends
        for k, roll in enumerate((90, 180, 270)):
            v = close.plan[i + k]
            assert np.allclose(v.position, tile.position)
            assert np.allclose(v.rotation[:, 2], tile.rotation[:, 2])  # the same axis, the same spot
            angle = np.degrees(np.arctan2(tile.rotation[:, 1] @ v.rotation[:, 0], tile.rotation[:, 0] @ v.rotation[:, 0]))
            assert abs((angle - roll + 180) % 360 - 180) < 1e-6
    assert [r.detail for r in close.published[-1].views if "calibration" in r.detail][0].endswith("(calibration)")
    assert list(close._alternatives(close.plan[rolled[0] - 1]))[1:]  # a tile has alternatives ...
    close.reach = SimpleNamespace(solve=lambda *a, **k: None)
    close.last_joints, close.replica = None, None
    assert close._replan(close.plan[rolled[0]]) is None  # ... a rolled view, if blocked, is skipped
    assert close.record[rolled[0]].status == "skipped"
    assert not any(v.extra.get("calibration") for v in planned(Scanner).plan)
