"""The faces' colour textures: gypsum paper, joint compound, screw heads, screw-like distractors
and surface anomalies.

Pixel (row, col) of a face's texture covers s = col*mm_per_px, t = height - row*mm_per_px (row 0
is the top edge). Every anomaly is drawn from its own mask, and the masks are kept: the ground
truth's anomaly areas and centroids are counted from the very pixels that were painted.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from components.scene.layout import Crack, Distractor, Screw, Stain, board_edges, rng_for
from components.scene.surfaces import Face

PAPER_RGB = np.array([214.0, 209.0, 197.0])
COMPOUND_RGB = np.array([226.0, 223.0, 214.0])
SCREW_RGB = np.array([96.0, 96.0, 100.0])
CRACK_RGB = np.array([78.0, 70.0, 62.0])


@dataclass
class FaceTexture:
    face: str
    image: np.ndarray  # (rows, cols, 3) uint8, RGB
    mm_per_px: float
    masks: dict[str, np.ndarray]  # anomaly id -> bool (rows, cols)

    def st_of_pixels(self, rows: np.ndarray, cols: np.ndarray, height_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres to face coordinates (m)."""
        px = self.mm_per_px / 1000
        return (cols + 0.5) * px, height_m - (rows + 0.5) * px


def _shape(face: Face, mm_per_px: float) -> tuple[int, int]:
    return int(round(face.height_m * 1000 / mm_per_px)), int(round(face.length_m * 1000 / mm_per_px))


def _to_px(face: Face, s, t, mm_per_px: float) -> tuple[np.ndarray, np.ndarray]:
    px = mm_per_px / 1000
    return np.asarray(s) / px - 0.5, (face.height_m - np.asarray(t)) / px - 0.5


def _noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float, amplitude: float) -> np.ndarray:
    """Smooth value noise: a coarse random grid resized (cubic) to ``shape``."""
    coarse = rng.normal(0, 1, (max(2, int(shape[0] / cell_px) + 2), max(2, int(shape[1] / cell_px) + 2)))
    return amplitude * cv2.resize(coarse.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def stain_mask(face: Face, stain: Stain, shape: tuple[int, int], mm_per_px: float) -> np.ndarray:
    cx, cy = _to_px(face, stain.s, stain.t, mm_per_px)
    r_px = stain.radius_m * 1000 / mm_per_px
    reach = int(r_px * 1.6) + 2
    r0, r1 = max(0, int(cy) - reach), min(shape[0], int(cy) + reach)
    c0, c1 = max(0, int(cx) - reach), min(shape[1], int(cx) + reach)
    rows, cols = np.mgrid[r0:r1, c0:c1]
    dx, dy = cols - cx, cy - rows
    theta = np.arctan2(dy, dx)
    wobble = sum(a * np.cos((k + 2) * theta + ph) for k, (a, ph) in enumerate(stain.harmonics))
    mask = np.zeros(shape, bool)
    mask[r0:r1, c0:c1] = np.hypot(dx, dy) <= r_px * (1 + wobble)
    return mask


def crack_mask(face: Face, crack: Crack, shape: tuple[int, int], mm_per_px: float, rng: np.random.Generator) -> np.ndarray:
    pts = np.array(crack.points)
    cols, rows = _to_px(face, pts[:, 0], pts[:, 1], mm_per_px)
    canvas = np.zeros(shape, np.uint8)
    width_px = crack.width_m * 1000 / mm_per_px
    # a crack is a jagged line whose width varies along it
    for (c0, r0), (c1, r1) in zip(zip(cols[:-1], rows[:-1]), zip(cols[1:], rows[1:])):
        w = max(1, int(round(width_px * rng.uniform(0.6, 1.3))))
        jitter = rng.normal(0, 0.25 * width_px, 2)
        cv2.line(canvas, (int(round(c0)), int(round(r0))), (int(round(c1 + jitter[0])), int(round(r1 + jitter[1]))),
                 1, thickness=w, lineType=cv2.LINE_8)
    return canvas.astype(bool)


def paint_distractor(img: np.ndarray, face: Face, d: Distractor, mm_per_px: float, rng: np.random.Generator) -> None:
    """A nail head (a plain grey disc, lighter than a screw's), a speck (a dark, ragged blot) or a
    drilled hole (a near-black bore inside a pale torn-paper rim)."""
    cx, cy = _to_px(face, d.s, d.t, mm_per_px)
    c = (int(round(cx)), int(round(cy)))
    r = max(1, int(round(d.radius_m * 1000 / mm_per_px)))
    if d.kind == "nail":
        shade = float(rng.uniform(105, 140))
        cv2.circle(img, c, r, (shade, shade, shade + 4), -1, lineType=cv2.LINE_AA)
    elif d.kind == "speck":
        angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        radii = r * rng.uniform(0.55, 1.1, len(angles))
        pts = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], axis=1)
        dark = rng.uniform(40, 85, 3)
        cv2.fillPoly(img, [np.round(pts).astype(np.int32)], dark.tolist(), lineType=cv2.LINE_AA)
    else:
        cv2.circle(img, c, int(round(1.25 * r)) + 1, (236.0, 233.0, 226.0), -1, lineType=cv2.LINE_AA)
        cv2.circle(img, c, r, (34.0, 31.0, 29.0), -1, lineType=cv2.LINE_AA)


def paint_face(face: Face, board_width_m: float, screws: list[Screw], stains: list[Stain], cracks: list[Crack],
               head_diameter_mm: float, mm_per_px: float, seed: int,
               distractors: list[Distractor] = ()) -> FaceTexture:
    rng = rng_for(seed, f"texture:{face.id}")
    shape = _shape(face, mm_per_px)
    img = np.empty((*shape, 3), np.float32)
    img[:] = PAPER_RGB
    img += _noise(rng, shape, 60 / mm_per_px, 2.5)[..., None]  # cloudy paper
    img += rng.normal(0, 2.0, (*shape, 1)).astype(np.float32)  # paper grain
    # taped and filled joints between boards: a slightly whiter band with feathered edges
    cols = (np.arange(shape[1]) + 0.5) * mm_per_px / 1000
    for edge in board_edges(face.length_m, board_width_m)[1:-1]:
        band = np.clip(1.0 - np.abs(cols - edge) / 0.06, 0.0, 1.0) ** 0.7
        img += (band[None, :, None] * (COMPOUND_RGB - PAPER_RGB)).astype(np.float32)
    # screw heads (with a Phillips cross), filled over with compound on ok screws only partly
    r_head = head_diameter_mm / 2 / mm_per_px
    for sc in (sc for sc in screws if sc.face == face.id):
        cx, cy = _to_px(face, sc.s, sc.t, mm_per_px)
        c = (int(round(cx)), int(round(cy)))
        cv2.circle(img, c, int(round(r_head)), SCREW_RGB.tolist(), -1, lineType=cv2.LINE_AA)
        arm = int(round(0.55 * r_head))
        for d in ((arm, 0), (0, arm)):
            cv2.line(img, (c[0] - d[0], c[1] - d[1]), (c[0] + d[0], c[1] + d[1]), (48, 48, 52),
                     max(1, int(round(0.18 * r_head))), lineType=cv2.LINE_AA)
    marks = rng_for(seed, f"distractors:{face.id}")  # its own stream: the stains' blotches stay put
    for d in (d for d in distractors if d.face == face.id):
        paint_distractor(img, face, d, mm_per_px, marks)
    masks: dict[str, np.ndarray] = {}
    for st in (st for st in stains if st.face == face.id):
        m = stain_mask(face, st, shape, mm_per_px)
        rough = _noise(rng, shape, 3 / mm_per_px, 9.0)[m]  # stained paper is blotchy
        img[m] = img[m] * np.array(st.tint, np.float32) + rough[:, None]
        masks[st.id] = m
    for cr in (cr for cr in cracks if cr.face == face.id):
        m = crack_mask(face, cr, shape, mm_per_px, rng)
        img[m] = CRACK_RGB + rng.normal(0, 6, (int(m.sum()), 3))
        masks[cr.id] = m
    return FaceTexture(face.id, np.clip(np.round(img), 0, 255).astype(np.uint8), mm_per_px, masks)
