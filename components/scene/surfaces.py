"""The inspected faces of the mockup as height fields: a plane frame plus a normal displacement.

A face is parametrised by ``s`` (metres along the face, from its origin) and ``t`` (metres up).
Its world points are ``origin + s*e_s + t*e_t + w(s, t)*normal``: ``w`` > 0 bulges towards the
inspector. Defects that change the shape (bulges, warped boards, screw dimples) are terms of ``w``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Bulge:
    s: float
    t: float
    amplitude_m: float
    sigma_m: float

    def __call__(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        r2 = (s - self.s) ** 2 + (t - self.t) ** 2
        return self.amplitude_m * np.exp(-r2 / (2 * self.sigma_m ** 2))


@dataclass(frozen=True)
class Warp:
    """A bowed board between its two vertical edges ``s0``..``s1``: zero at the edges, ``bow_m`` midway."""

    s0: float
    s1: float
    bow_m: float

    def __call__(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        x = np.clip((s - self.s0) / (self.s1 - self.s0), 0.0, 1.0)
        return self.bow_m * np.sin(np.pi * x) * np.ones_like(t)


@dataclass(frozen=True)
class Dimple:
    """A recessed screw pressing the board face in: ``depth_m`` at the centre, gone by 2 radii."""

    s: float
    t: float
    depth_m: float
    radius_m: float

    def __call__(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        r = np.hypot(s - self.s, t - self.t) / (2 * self.radius_m)
        return -self.depth_m * np.where(r < 1.0, 0.5 * (1 + np.cos(np.pi * np.minimum(r, 1.0))), 0.0)


@dataclass
class Face:
    id: str
    origin: np.ndarray  # world point at s = 0, t = 0 on the undisplaced plane
    e_s: np.ndarray  # unit, along the face
    e_t: np.ndarray  # unit, up
    normal: np.ndarray  # unit, towards the inspector
    length_m: float
    height_m: float
    terms: list = field(default_factory=list)

    def w(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        s, t = np.asarray(s, float), np.asarray(t, float)
        out = np.zeros(np.broadcast(s, t).shape)
        for term in self.terms:
            out = out + term(s, t)
        return out

    def point(self, s, t, extra_m=0.0) -> np.ndarray:
        """World points (..., 3) on the displaced surface (plus ``extra_m`` along the normal)."""
        s, t = np.asarray(s, float), np.asarray(t, float)
        w = self.w(s, t) + extra_m
        return (self.origin + s[..., None] * self.e_s + t[..., None] * self.e_t + w[..., None] * self.normal)

    def grid(self, resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Grid sample positions (s, t), each (nt, ns), spanning the face exactly."""
        ns = max(2, int(round(self.length_m / resolution_m)) + 1)
        nt = max(2, int(round(self.height_m / resolution_m)) + 1)
        s, t = np.meshgrid(np.linspace(0, self.length_m, ns), np.linspace(0, self.height_m, nt))
        return s, t

    def snap(self, s: float, t: float, resolution_m: float) -> tuple[float, float]:
        """The grid vertex nearest (s, t): screws sit on vertices so a dimple's bottom is a vertex."""
        gs, gt = self.grid(resolution_m)
        ds, dt = gs[0, 1] - gs[0, 0], gt[1, 0] - gt[0, 0]
        return float(round(s / ds) * ds), float(round(t / dt) * dt)


def mockup_faces(corner_x: float, face_y: float, length_m: float, width_m: float, height_m: float,
                 corner_deviation_deg: float) -> list[Face]:
    """Leg A faces the track (normal -y); leg B returns from the inside corner towards the track.

    Leg B is turned about the vertical corner edge so that the free-space angle between the faces
    is 90 + ``corner_deviation_deg`` degrees.
    """
    up = np.array([0.0, 0.0, 1.0])
    corner = np.array([corner_x, face_y, 0.0])
    a = Face("wall_a", corner - np.array([length_m, 0, 0]), np.array([1.0, 0, 0]), up,
             np.array([0.0, -1.0, 0]), length_m, height_m)
    d = np.radians(corner_deviation_deg)
    along_b = np.array([np.sin(d), -np.cos(d), 0.0])  # from the corner towards the track
    normal_b = np.array([-np.cos(d), -np.sin(d), 0.0])  # into the corner's free space
    b = Face("wall_b", corner.copy(), along_b, up, normal_b, width_m, height_m)
    return [a, b]
