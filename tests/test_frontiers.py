"""The occupancy grid, frontiers and the paper's information gain, on maps small enough to check by hand."""
import itertools

import numpy as np

from components.mapping.frontiers import FrontierMap, clusters, full_frontiers, information_gain, sphere_offsets
from components.mapping.grid import FREE, OCCUPIED, UNKNOWN, GridSpec, OccupancyGrid


def _naive_frontiers(state3):
    """Independent reference: loops over every voxel and its six neighbours."""
    out = np.zeros(state3.shape, bool)
    for i, j, k in itertools.product(*map(range, state3.shape)):
        if state3[i, j, k] != FREE:
            continue
        for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            n = (i + d[0], j + d[1], k + d[2])
            if all(0 <= n[a] < state3.shape[a] for a in range(3)) and state3[n] == UNKNOWN:
                out[i, j, k] = True
    return out


def test_frontiers_of_a_hand_built_map_are_the_free_unknown_boundary():
    s = np.full((5, 5, 5), UNKNOWN, np.uint8)
    s[1:4, 1:4, 1:4] = FREE          # a free cube in the unknown
    s[2, 2, 2] = OCCUPIED            # with something in it
    s[0, :, :] = FREE                # and a free wall plane at one side
    f = full_frontiers(s.reshape(-1), s.shape).reshape(s.shape)
    assert np.array_equal(f, _naive_frontiers(s))
    assert f[1, 1, 1] and f[3, 3, 3]  # corners of the free cube touch unknown
    assert not f[2, 2, 2]  # occupied is never a frontier
    # the free plane at x=0 is a frontier wherever the voxel behind it (x=1) is unknown
    assert f[0].sum() == (s[1] == UNKNOWN).sum()


def test_incremental_frontiers_agree_with_the_full_scan_after_thousands_of_updates():
    spec = GridSpec.from_bounds((0, 0, 0), (1.2, 1.0, 0.8), 0.05)
    grid = OccupancyGrid(spec)
    fm = FrontierMap(spec)
    rng = np.random.default_rng(0)
    for step in range(2500):
        centre = rng.integers(0, spec.size)
        blob = np.unique(np.clip(centre + rng.integers(-60, 60, rng.integers(1, 40)), 0, spec.size - 1))
        split = rng.integers(0, len(blob) + 1)
        _, state_changed = grid.update(blob[:split], blob[split:])
        before = fm.mask.copy()
        flipped = fm.update(grid.state(), state_changed)
        assert len(np.unique(flipped)) == len(flipped)  # each flip reported once
        assert np.array_equal(np.sort(flipped), np.flatnonzero(before != fm.mask))
        if step % 250 == 0 or step == 2499:
            assert np.array_equal(fm.mask, full_frontiers(grid.state(), spec.shape)), step
    assert 0 < fm.mask.sum() < spec.size


def test_information_gain_matches_a_hand_count():
    spec = GridSpec.from_bounds((0, 0, 0), (0.5, 0.5, 0.5), 0.1)  # 5 x 5 x 5
    state = np.full(spec.size, FREE, np.uint8)
    s3 = state.reshape(spec.shape)
    s3[3:, :, :] = UNKNOWN  # the +x side unknown
    cell = int(np.ravel_multi_index((2, 2, 2), spec.shape))
    # sphere of radius 0.1 m: the voxel and its 6 face neighbours; one of them (+x) is unknown
    assert len(sphere_offsets(0.1, 0.1)) == 7
    p0 = spec.centers([cell])[0] + np.array([0.0, 0.0, 2.0])  # the sensor 2 m above it
    gain = information_gain(spec, state, np.array([cell]), p0, 0.1)
    assert abs(gain[0] - (1 / 7) / 2.0) < 1e-12
    # at the grid's corner only the voxels inside count in N
    corner = int(np.ravel_multi_index((4, 0, 0), spec.shape))
    g = information_gain(spec, state, np.array([corner]), spec.centers([corner])[0] + [1.0, 0, 0], 0.1)
    assert abs(g[0] - (4 / 4) / 1.0) < 1e-12  # itself, -x (unknown, x=3), +y, +z: all unknown


def test_clusters_split_separate_frontiers_and_keep_their_cells():
    spec = GridSpec.from_bounds((0, 0, 0), (1.0, 1.0, 1.0), 0.1)
    a = spec.flat(np.array([[1, 1, 1], [1, 2, 1], [2, 2, 2]]))  # 26-connected
    b = spec.flat(np.array([[7, 7, 7], [8, 7, 7]]))
    cl = clusters(spec, np.sort(np.concatenate([a, b])))
    assert [len(c.cells) for c in cl] == [3, 2]
    assert set(cl[0].cells) == set(a) and set(cl[1].cells) == set(b)
    assert cl[0].representative in set(a)


def test_grid_update_counts_hits_and_misses_with_octomaps_clamps():
    spec = GridSpec.from_bounds((0, 0, 0), (0.3, 0.1, 0.1), 0.1)
    grid = OccupancyGrid(spec)
    changed, state_changed = grid.update(np.array([0]), np.array([0, 1]))  # a hit wins over a miss
    assert set(changed) == {0, 1} and set(state_changed) == {0, 1}
    assert grid.state()[0] == OCCUPIED and grid.state()[1] == FREE and grid.state()[2] == UNKNOWN
    for _ in range(50):
        grid.update(np.array([0]), np.array([1]))
    assert abs(grid.probability()[0] - 0.97) < 1e-6 and abs(grid.probability()[1] - 0.12) < 1e-6
    changed, state_changed = grid.update(np.array([0]), np.array([]))  # clamped: nothing changes
    assert len(changed) == 0 and len(state_changed) == 0
