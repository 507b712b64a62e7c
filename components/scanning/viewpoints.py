"""Stage 3's viewpoints: the chosen patches tiled by the D415's footprint, square to each patch.

At ``standoff_m`` the camera sees w x h = 2 d tan(hfov/2) x 2 d tan(vfov/2) of a plane it faces;
views are laid out in a grid over the patch's extent so neighbours overlap by at least ``overlap``
of a footprint and the outer footprints end ``margin_m`` beyond the patch's ends along its
horizontal axis (a screw a few cm from a wall's free end or an inside corner then lies inside a
frame, not at its border, where the detector's crop would run off the image; not past the top and
bottom, where the floor and the arm's reach would push the views oblique). Each view looks along the
patch's normal (optical z = -normal), its x along the patch's horizontal axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.planning import Patch


@dataclass(frozen=True)
class Viewpoint:
    patch: int
    row: int
    col: int
    position: np.ndarray
    rotation: np.ndarray
    footprint: tuple[float, float, float, float]  # (u0, u1, v0, v1) in the patch's axes, from its centroid


def footprint(standoff_m: float, hfov_deg: float, vfov_deg: float) -> tuple[float, float]:
    return 2 * standoff_m * np.tan(np.radians(hfov_deg) / 2), 2 * standoff_m * np.tan(np.radians(vfov_deg) / 2)


def _centres(lo: float, hi: float, size: float, overlap: float) -> np.ndarray:
    length = hi - lo
    if length <= size:
        return np.array([(lo + hi) / 2])
    n = int(np.ceil((length - size) / (size * (1 - overlap)) - 1e-9)) + 1
    return np.linspace(lo + size / 2, hi - size / 2, n)


def viewpoints(patch: Patch, standoff_m: float, overlap: float, hfov_deg: float, vfov_deg: float,
               margin_m: float = 0.0) -> list[Viewpoint]:
    n, u, v = (np.array(x, float) for x in (patch.normal, patch.axis_u, patch.axis_v))
    c = np.array(patch.centroid_m)
    w, h = footprint(standoff_m, hfov_deg, vfov_deg)
    rotation = np.column_stack([u, np.cross(-n, u), -n])  # x along u, z into the patch
    out = []
    (u0, u1), (v0, v1) = patch.extent_u_m, patch.extent_v_m
    vs = _centres(v0, v1, h, overlap)[::-1]  # top row first
    for r, b in enumerate(vs):
        us = _centres(u0 - margin_m, u1 + margin_m, w, overlap)
        for k, a in enumerate(us if r % 2 == 0 else us[::-1]):  # serpentine (the tour reorders anyway)
            out.append(Viewpoint(patch.id, r, k, c + a * u + b * v + standoff_m * n, rotation,
                                 (a - w / 2, a + w / 2, b - h / 2, b + h / 2)))
    return out


def covered_fraction(patch: Patch, views: list[Viewpoint], samples: int = 200) -> float:
    """Share of the patch's extent rectangle inside at least one view's footprint (a grid estimate)."""
    a = np.linspace(*patch.extent_u_m, samples)
    b = np.linspace(*patch.extent_v_m, samples)
    A, B = np.meshgrid(a, b)
    inside = np.zeros(A.shape, bool)
    for vp in views:
        u0, u1, v0, v1 = vp.footprint
        inside |= (A >= u0 - 1e-9) & (A <= u1 + 1e-9) & (B >= v0 - 1e-9) & (B <= v1 + 1e-9)
    return float(inside.mean())
