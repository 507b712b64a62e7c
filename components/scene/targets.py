"""Survey targets on the floor: where the mission's control points really are, and their meshes.

A control point (``schemas.site.ControlPoint``) is stated where the surveyor measured its centre;
the printed target really lies off that by the survey's error (``sigma_mm`` per floor axis, drawn
from the scene seed: the robot never learns it). Each is a flat square tile 0.5 mm proud of the
floor, its printed face at the stated height (a mission states it on the floor, 0.5 mm up: the
tile's thickness): a disc of four quadrants, black where x and y have the same sign, white elsewhere, in a
white border (the classic survey target; its centre is the quadrants' saddle point).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from components.scene.layout import rng_for
from components.scene.mesh import Material, MeshObject
from schemas.scene import SceneSpec

TEXTURE_MM_PER_PX = 0.5
BORDER = 0.25  # of the radius: white paper around the disc
PROUD_M = 0.0005  # the least height of a tile's face over the floor (no coplanar faces for the ray caster)
BLACK, WHITE = 20, 235


@dataclass(frozen=True)
class Target:
    id: str
    center: tuple[float, float, float]  # where it really is (the stated centre + the survey's error)
    radius_m: float

    @property
    def half_m(self) -> float:
        return self.radius_m * (1 + BORDER)


def place_targets(spec: SceneSpec) -> list[Target]:
    rng = rng_for(spec.seed, "control_points")
    out = []
    for c in spec.control_points:
        dx, dy = rng.normal(0.0, c.sigma_mm / 1000, 2)
        x, y, z = c.position_m
        out.append(Target(c.id, (float(x + dx), float(y + dy), float(z)), c.radius_mm / 1000))
    return out


def target_image(target: Target) -> np.ndarray:
    """The tile's RGB texture (uint8), row 0 at +y (the uv convention: v up)."""
    n = int(round(2 * target.half_m * 1000 / TEXTURE_MM_PER_PX))
    c = (np.arange(n) + 0.5) * TEXTURE_MM_PER_PX / 1000 - target.half_m
    x, y = np.meshgrid(c, -c)
    disc = np.hypot(x, y) <= target.radius_m
    black = disc & (np.sign(x) == np.sign(y))
    img = np.full((n, n, 3), WHITE, np.uint8)
    img[black] = BLACK
    return img


def target_mesh(target: Target) -> tuple[MeshObject, Material]:
    h, (x, y, z) = target.half_m, target.center
    z = max(z, PROUD_M)
    verts = np.array([[x - h, y - h, z], [x + h, y - h, z], [x + h, y + h, z], [x - h, y + h, z]])
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])  # counter-clockwise seen from above
    name = f"target_{target.id}"
    return MeshObject(name, name, verts, tris, uvs, kind="target"), Material(name, (0.5, 0.5, 0.5), target_image(target))
