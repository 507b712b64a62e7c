"""A screw's state from the laser range finders: how far its head stands off the board.

Readings of the same finder (``lrf_0``, ±0.5 mm), each turned into a world point through the
believed pose of its capture: on the head, and ``beside_m`` to each side of it along the wall. The
board's level at the screw is the mean of the two beside points, which cancels the wall's local
slope (a bulge); the head's height above it along the wall's normal is the protrusion. The head
may be read at a few spots around where the detector put it (``standing_out``): one beam misses a
4 mm head when the detection and the believed pose are off by that much together (seed 3's loose
screw_28 read flush so). Beyond ``loose_mm`` the screw is loose, below ``recessed_mm`` recessed (thresholds from
the mission), else ok. Written here: no library has it.
"""
from __future__ import annotations

import numpy as np

from schemas.robot import LaserRanges


def beam_point(ranges: LaserRanges, finder: str = "lrf_0") -> np.ndarray | None:
    """The world point the finder's beam measured (None: no return)."""
    k = ranges.names.index(finder)
    d = ranges.distances_m[k]
    if not d > 0:
        return None
    return np.array(ranges.origins_m[k]) + d * np.array(ranges.directions[k])


def protrusion_mm(head: np.ndarray, beside: list[np.ndarray], normal: np.ndarray) -> float:
    """Head above (+) / below (-) the board level the beside points give, along ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return float(1e3 * n @ (np.asarray(head) - np.mean(beside, axis=0)))


def standing_out(heads: list[np.ndarray], beside: list[np.ndarray], normal: np.ndarray,
                 margin_mm: float = 0.5) -> tuple[int, float]:
    """Of several readings around a head (the centre's first), the head's and its protrusion: the
    centre's, unless others differ from it by more than ``margin_mm`` (the finder's noise between
    two readings is σ 0.24 mm) — then, of those and the centre, the one standing out most from the
    board level (above it for a loose head, into its dimple for a recessed one). A reading that
    missed the head reads the board, level with the beside points, one on it the head; an ok head
    (0.3 mm proud) keeps its centre's reading, so noise elsewhere cannot push it to a threshold."""
    p = [protrusion_mm(h, beside, normal) for h in heads]
    apart = [0] + [k for k in range(1, len(p)) if abs(p[k] - p[0]) > margin_mm]
    k = max(apart, key=lambda j: abs(p[j]))
    return k, p[k]


def state(protrusion: float, loose_mm: float, recessed_mm: float) -> str:
    if protrusion > loose_mm:
        return "loose"
    if protrusion < recessed_mm:
        return "recessed"
    return "ok"
