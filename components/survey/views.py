"""Where to look at the site's control points from: above each, offset along x and towards the
track, looking at its centre, rolled about the camera's axis (different postures: their errors
differ, which is what the self-calibration needs). Shared by the planners that take survey views
(``scanning``, ``sweep``)."""
from __future__ import annotations

import numpy as np

from components.planning.stage import look_at
from schemas.site import ControlPoint


def survey_poses(points: list[ControlPoint], offsets) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, eye, camera rotation: optical z at the centre) per control point and offset
    (along x, towards the track, up: m; roll: deg)."""
    out = []
    for cp in points:
        centre = np.array(cp.position_m, float)
        toward = np.array([0.0, -np.sign(centre[1]) or -1.0, 0.0])
        for dx, dy, up, roll in offsets:
            eye = centre + np.array([dx, 0.0, up]) + dy * toward
            a = np.radians(roll)
            about_z = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
            out.append((f"control point {cp.id} ({dx:+.2f}, {dy:+.2f}, {up:.2f} m, roll {roll:+.0f} deg)",
                        eye, look_at(eye, centre) @ about_z))
    return out
