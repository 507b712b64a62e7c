"""A probabilistic occupancy grid of the mission's bounded space: dense log-odds, clamped.

The bounded space is small enough to hold densely (7.8 x 4.8 x 2.9 m at 5 cm is 0.87 M voxels,
3.5 MB of float32), so every operation is a vectorised numpy expression over flat indices, and
updates, frontiers and viewers all speak the same flat index. A voxel is *unknown* until a
measurement touched it, then *occupied* above log-odds 0 and *free* below. Hit/miss log-odds and
the clamps are OctoMap's defaults (p_hit 0.7, p_miss 0.4, clamps 0.12 / 0.97), so the two maps
are compared like for like (``bench/mapping.py``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNKNOWN, FREE, OCCUPIED = 0, 1, 2


def logit(p: float) -> float:
    return float(np.log(p / (1 - p)))


@dataclass(frozen=True)
class GridSpec:
    origin: tuple[float, float, float]  # world position of voxel (0, 0, 0)'s lower corner
    resolution: float
    shape: tuple[int, int, int]

    @classmethod
    def from_bounds(cls, min_m, max_m, resolution: float) -> "GridSpec":
        lo, hi = np.asarray(min_m, float), np.asarray(max_m, float)
        shape = tuple(int(v) for v in np.maximum(1, np.ceil((hi - lo) / resolution - 1e-9)))
        return cls(tuple(float(v) for v in lo), float(resolution), shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def ijk(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel coordinates of world points, and which of them are inside the grid."""
        ijk = np.floor((np.asarray(points, float) - self.origin) / self.resolution).astype(np.int64)
        # one compare per axis, a negative index seen unsigned being huge: cheaper than np.all(axis=-1)
        # over six (the arm's map checks run this on thousands of body points per configuration)
        unsigned = ijk.view(np.uint64)
        inside = unsigned[..., 0] < self.shape[0]
        for axis in (1, 2):
            inside &= unsigned[..., axis] < self.shape[axis]
        return ijk, inside

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        """Flat (C-order) indices of in-grid voxel coordinates (n, 3) or (3,)."""
        ijk = np.asarray(ijk)
        if ijk.ndim > 2:
            return np.ravel_multi_index(tuple(ijk.T), self.shape)
        _, ny, nz = self.shape  # the arithmetic of ravel_multi_index without its bounds checks, 4x faster
        return (ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2]

    def unflat(self, flat: np.ndarray) -> np.ndarray:
        return np.stack(np.unravel_index(np.asarray(flat), self.shape), axis=-1)

    def centers(self, flat: np.ndarray) -> np.ndarray:
        return (self.unflat(flat) + 0.5) * self.resolution + np.asarray(self.origin)

    def flat_of_points(self, points: np.ndarray) -> np.ndarray:
        """Flat indices of the points inside the grid (the others dropped)."""
        ijk, inside = self.ijk(points)
        return self.flat(ijk[inside])


@dataclass(frozen=True)
class SensorModel:
    """Log-odds increments and clamps (OctoMap's defaults)."""

    hit: float = logit(0.7)
    miss: float = logit(0.4)
    clamp_min: float = logit(0.12)
    clamp_max: float = logit(0.97)


class OccupancyGrid:
    def __init__(self, spec: GridSpec, model: SensorModel = SensorModel()):
        self.spec, self.model = spec, model
        self.log_odds = np.zeros(spec.size, np.float32)
        self.known = np.zeros(spec.size, bool)

    def state(self, flat: np.ndarray | None = None) -> np.ndarray:
        """UNKNOWN / FREE / OCCUPIED of the given voxels (all when None), uint8."""
        lo = self.log_odds if flat is None else self.log_odds[flat]
        kn = self.known if flat is None else self.known[flat]
        return np.where(kn, np.where(lo > 0, OCCUPIED, FREE), UNKNOWN).astype(np.uint8)

    def probability(self, flat: np.ndarray | None = None) -> np.ndarray:
        lo = self.log_odds if flat is None else self.log_odds[flat]
        return 1.0 / (1.0 + np.exp(-lo))

    def update(self, hits: np.ndarray, misses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One measurement: voxels seen occupied and voxels seen through (each once). A voxel in
        both counts as hit (a surface is there). Returns the flat indices whose value changed, and
        those among them whose state (unknown / free / occupied) changed."""
        hits = np.unique(np.asarray(hits, np.int64))
        misses = np.setdiff1d(np.asarray(misses, np.int64), hits, assume_unique=False)
        touched = np.concatenate([hits, misses])
        state_before = self.state(touched)
        before = self.log_odds[touched].copy()
        was_known = self.known[touched].copy()
        m = self.model
        self.log_odds[hits] = np.minimum(self.log_odds[hits] + m.hit, m.clamp_max)
        self.log_odds[misses] = np.maximum(self.log_odds[misses] + m.miss, m.clamp_min)
        self.known[touched] = True
        changed = (self.log_odds[touched] != before) | ~was_known
        return touched[changed], touched[self.state(touched) != state_before]

    def set_values(self, flat: np.ndarray, log_odds: np.ndarray) -> None:
        """Apply an update received from the mapper (a replica's way to stay in step)."""
        self.log_odds[flat] = log_odds
        self.known[flat] = True

    def counts(self) -> dict[str, int]:
        s = self.state()
        return {"unknown": int((s == UNKNOWN).sum()), "free": int((s == FREE).sum()),
                "occupied": int((s == OCCUPIED).sum())}
