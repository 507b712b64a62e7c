"""The laser cross-line module's light, as the D415's colour camera sees it.

A cross-line module (a red diode behind a cross-generating lens, as on the paper's kit) projects two
fans of light from the ``laser_cross`` frame: the planes x = 0 and y = 0 of that frame, each
``FAN_HALF_ANGLE`` to either side of its z axis, where it meets a surface a line ``LINE_HALF_WIDTH_M``
to each side (focused modules draw ~1 mm at 0.3-0.5 m). A surface point the module cannot see (a
ray from it meets something first) stays dark. The red light is added to the radiance before the
camera's response (so exposure, white balance and noise treat it as any light); it is far
brighter than the work light, and the wall's albedo scales it. Capturing with the module on is
the capture request's ``laser_cross``. Written here: no library renders a structured-light line.
"""
from __future__ import annotations

import numpy as np

from components.sim.render import Hits, Raycaster

LINE_HALF_WIDTH_M = 0.0006
FAN_HALF_ANGLE = np.radians(30.0)
LASER_RGB = np.array([3.0, 0.12, 0.08])  # in radiance units: the work light gives ~0.3-1


def add_cross(radiance: np.ndarray, hits: Hits, rotation: np.ndarray, origin: np.ndarray, caster: Raycaster) -> np.ndarray:
    """``radiance`` (h, w, 3) with the cross the module at (``rotation``, ``origin``: its real
    pose, z along the beam) draws on the surfaces ``hits`` saw."""
    hit = np.isfinite(hits.depth)
    local = (hits.points - origin) @ rotation  # in the module's frame
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    reach = np.maximum(z, 0.0) * np.tan(FAN_HALF_ANGLE)
    on = hit & (z > 0.02) & (((np.abs(x) <= LINE_HALF_WIDTH_M) & (np.abs(y) <= reach))
                             | ((np.abs(y) <= LINE_HALF_WIDTH_M) & (np.abs(x) <= reach)))
    rows, cols = np.nonzero(on)
    if not len(rows):
        return radiance
    to = hits.points[rows, cols] - origin
    dist = np.linalg.norm(to, axis=1)
    first = caster.cast(np.repeat(origin[None], len(rows), 0), to / dist[:, None])["t"]
    seen = first >= dist - 2e-3  # nothing between the module and the point
    rows, cols = rows[seen], cols[seen]
    out = radiance.copy()
    albedo = np.clip(radiance[rows, cols].mean(axis=1, keepdims=True) / max(float(np.median(radiance[hit])), 1e-6),
                     0.05, 2.0)  # a dark stain reflects less of the laser too
    out[rows, cols] += albedo * LASER_RGB
    return out
