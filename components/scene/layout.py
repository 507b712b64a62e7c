"""Where things go: studs, boards, screws, defects and clutter, drawn from the scene seed.

Each concept draws from its own generator (seeded by the scene seed and the concept's name), so
changing the number of screws does not move the bulges.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from components.scene.surfaces import Bulge, Dimple, Face, Warp
from schemas.scene import SceneSpec


def rng_for(seed: int, concept: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(concept.encode())]))


@dataclass(frozen=True)
class Screw:
    id: str
    face: str
    s: float
    t: float
    state: str  # ok | loose | recessed
    protrusion_m: float  # head top relative to the undimpled board surface


@dataclass(frozen=True)
class Stain:
    """A discoloration: a blob with a wavy outline (radius varies with angle)."""

    id: str
    face: str
    s: float
    t: float
    radius_m: float
    harmonics: tuple[tuple[float, float], ...]  # (amplitude fraction, phase) for k = 2, 3, …
    tint: tuple[float, float, float]  # RGB multiplier


@dataclass(frozen=True)
class Crack:
    id: str
    face: str
    points: tuple[tuple[float, float], ...]  # polyline in (s, t) metres
    width_m: float


@dataclass(frozen=True)
class Distractor:
    """A screw-like mark painted on a face: ``kind`` nail | speck | hole."""

    id: str
    face: str
    kind: str
    s: float
    t: float
    radius_m: float


@dataclass(frozen=True)
class Box:
    id: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw_rad: float


def stud_lines(length_m: float, spacing_m: float, inset_m: float = 0.025) -> list[float]:
    """Stud centre lines of one leg: every ``spacing`` from the corner end, plus the far end."""
    lines = [inset_m] + [k * spacing_m for k in range(1, int(length_m / spacing_m) + 1)
                         if k * spacing_m < length_m - 2 * inset_m]
    return lines + [length_m - inset_m]


def board_edges(length_m: float, board_width_m: float) -> list[float]:
    edges = list(np.arange(0.0, length_m, board_width_m)) + [length_m]
    return [float(e) for e in edges]


def place_screws(spec: SceneSpec, faces: list[Face]) -> list[Screw]:
    sc, mk = spec.screws, spec.mockup
    rng = rng_for(spec.seed, "screws")
    rows = [(f, s) for f in faces for s in stud_lines(f.length_m, mk.stud_spacing_mm / 1000)]
    per_row = [sc.count // len(rows) + (1 if i < sc.count % len(rows) else 0) for i in range(len(rows))]
    res = mk.resolution_mm / 1000
    positions = []
    for (face, s), n in zip(rows, per_row):
        if n == 0:
            continue
        lo, hi = sc.edge_margin_mm / 1000, face.height_m - sc.edge_margin_mm / 1000
        for t in (np.linspace(lo, hi, n) if n > 1 else [0.5 * (lo + hi)]):
            positions.append((face, *face.snap(s, float(t), res)))
    states = np.array(["ok"] * len(positions), dtype=object)
    order = rng.permutation(len(positions))
    states[order[: sc.loose]] = "loose"
    states[order[sc.loose: sc.loose + sc.recessed]] = "recessed"
    screws = []
    for i, ((face, s, t), state) in enumerate(zip(positions, states)):
        if state == "loose":
            p = rng.uniform(*sc.loose_mm) / 1000
        elif state == "recessed":
            p = -rng.uniform(*sc.recessed_mm) / 1000
        else:
            p = 0.0003  # a driven screw's head sits flush, a hair proud of the paper
        screws.append(Screw(f"screw_{i:02d}", face.id, s, t, str(state), float(p)))
    return screws


def shape_terms(spec: SceneSpec, faces: list[Face], screws: list[Screw]) -> None:
    """Add bulges, warped boards and screw dimples to the faces' displacement."""
    fl = spec.flatness
    rng = rng_for(spec.seed, "flatness")
    areas = np.array([f.length_m * f.height_m for f in faces])
    for _ in range(fl.bulges):
        f = faces[rng.choice(len(faces), p=areas / areas.sum())]
        sigma = rng.uniform(*fl.bulge_radius_mm) / 1000
        margin = min(1.2 * sigma, 0.45 * f.length_m)
        f.terms.append(Bulge(float(rng.uniform(margin, f.length_m - margin)),
                             float(rng.uniform(1.2 * sigma, f.height_m - 1.2 * sigma)),
                             float(rng.uniform(*fl.bulge_amplitude_mm) / 1000), float(sigma)))
    boards = [(f, a, b) for f in faces for a, b in zip(board_edges(f.length_m, spec.mockup.board_width_mm / 1000)[:-1],
                                                      board_edges(f.length_m, spec.mockup.board_width_mm / 1000)[1:])]
    for k in rng.permutation(len(boards))[: fl.warped_boards]:
        f, a, b = boards[k]
        f.terms.append(Warp(a, b, float(rng.uniform(*fl.warp_mm) / 1000)))
    by_id = {f.id: f for f in faces}
    for sc in screws:
        if sc.state == "recessed":
            by_id[sc.face].terms.append(Dimple(sc.s, sc.t, -sc.protrusion_m, spec.screws.head_diameter_mm / 2000))


def _free(face: Face, s: float, t: float, r: float, taken: list[tuple[str, float, float, float]]) -> bool:
    return all(f != face.id or np.hypot(s - ts, t - tt) > r + tr for f, ts, tt, tr in taken)


def place_anomalies(spec: SceneSpec, faces: list[Face], screws: list[Screw]) -> tuple[list[Stain], list[Crack]]:
    an = spec.anomalies
    rng = rng_for(spec.seed, "anomalies")
    taken = [(sc.face, sc.s, sc.t, 0.02) for sc in screws]
    areas = np.array([f.length_m * f.height_m for f in faces])
    stains, cracks = [], []
    for i in range(an.discolorations):
        for _ in range(200):
            f = faces[rng.choice(len(faces), p=areas / areas.sum())]
            r = rng.uniform(*an.discoloration_radius_mm) / 1000
            s, t = rng.uniform(1.4 * r, f.length_m - 1.4 * r), rng.uniform(1.4 * r, f.height_m - 1.4 * r)
            if _free(f, s, t, 1.4 * r, taken):
                break
        harmonics = tuple((float(rng.uniform(0.02, 0.09)), float(rng.uniform(0, 2 * np.pi))) for _ in range(5))
        tint = tuple(float(x) for x in rng.uniform([0.80, 0.70, 0.56], [0.92, 0.83, 0.70]))
        stains.append(Stain(f"discoloration_{i:02d}", f.id, float(s), float(t), float(r), harmonics, tint))
        taken.append((f.id, s, t, 1.4 * r))
    for i in range(an.cracks):
        for _ in range(200):
            f = faces[rng.choice(len(faces), p=areas / areas.sum())]
            length = rng.uniform(*an.crack_length_mm) / 1000
            s, t = rng.uniform(0.1, f.length_m - 0.1), rng.uniform(0.15, f.height_m - 0.15)
            heading = rng.uniform(0, 2 * np.pi)
            pts, step = [(s, t)], 0.01
            for _ in range(int(length / step)):
                # mostly straight with jagged kinks, as cracks run in gypsum
                heading += rng.normal(0, 0.08) + (rng.normal(0, 0.6) if rng.random() < 0.08 else 0.0)
                s, t = s + step * np.cos(heading), t + step * np.sin(heading)
                pts.append((float(s), float(t)))
            ps = np.array(pts)
            inside = (ps[:, 0].min() > 0.03 and ps[:, 0].max() < f.length_m - 0.03
                      and ps[:, 1].min() > 0.03 and ps[:, 1].max() < f.height_m - 0.03)
            mid = ps.mean(axis=0)
            radius = float(np.max(np.hypot(*(ps - mid).T)))
            if inside and _free(f, mid[0], mid[1], radius + 0.01, taken):
                break
        width = rng.uniform(*an.crack_width_mm) / 1000
        cracks.append(Crack(f"crack_{i:02d}", f.id, tuple(map(tuple, ps.tolist())), float(width)))
        taken.append((f.id, float(mid[0]), float(mid[1]), radius + 0.01))
    return stains, cracks


def place_distractors(spec: SceneSpec, faces: list[Face], screws: list[Screw], stains: list[Stain],
                      cracks: list[Crack]) -> list[Distractor]:
    """Nail heads, specks and holes, anywhere on the faces clear of screws and anomalies."""
    ds = spec.distractors
    rng = rng_for(spec.seed, "distractors")
    taken = [(sc.face, sc.s, sc.t, 0.03) for sc in screws] + [(st.face, st.s, st.t, 1.5 * st.radius_m) for st in stains]
    for cr in cracks:
        ps = np.array(cr.points)
        taken += [(cr.face, float(x), float(y), 0.02) for x, y in ps[::3]]
    areas = np.array([f.length_m * f.height_m for f in faces])
    out = []
    for kind, count, diameter in (("nail", ds.nails, ds.nail_diameter_mm), ("speck", ds.specks, ds.speck_diameter_mm),
                                  ("hole", ds.holes, ds.hole_diameter_mm)):
        for i in range(count):
            for _ in range(200):
                f = faces[rng.choice(len(faces), p=areas / areas.sum())]
                r = rng.uniform(*diameter) / 2000
                s, t = rng.uniform(0.04, f.length_m - 0.04), rng.uniform(0.04, f.height_m - 0.04)
                if _free(f, s, t, r + 0.02, taken):
                    break
            out.append(Distractor(f"{kind}_{i:02d}", f.id, kind, float(s), float(t), float(r)))
            taken.append((f.id, float(s), float(t), r + 0.02))
    return out


def place_obstacles(spec: SceneSpec, faces: list[Face]) -> list[Box]:
    """Clutter on the floor. The first box always stands between the track and leg A's far end,
    so part of the wall is hidden from the track until the robot moves past it."""
    room, mk = spec.room, spec.mockup
    rng = rng_for(spec.seed, "obstacles")
    a = faces[0]
    x0, x1 = float(a.origin[0]), float(a.origin[0] + a.length_m)
    face_y = mk.face_y_m
    boxes = []
    lo, hi = room.obstacle_size_m
    for i in range(room.obstacles):
        for _ in range(500):
            sx, sy, sz = rng.uniform(lo, hi, 3)
            yaw = float(rng.uniform(-0.4, 0.4))
            if i == 0:
                x = rng.uniform(x0 - 0.3, x0 + 0.3)
                y = rng.uniform(0.75 + sy / 2, face_y - 0.25 - sy / 2) if face_y - 1.0 > sy else 0.5 * (0.75 + face_y)
            else:
                x = rng.uniform(room.origin_m[0] + hi, room.origin_m[0] + room.size_m[0] - hi)
                y = rng.uniform(room.origin_m[1] + hi, room.origin_m[1] + room.size_m[1] - hi)
            r = 0.75 * np.hypot(sx, sy)
            clear_track = abs(y) - r > (0.45 if i == 0 else 0.7)  # the carriage and the arm's base
            clear_wall = not (x0 - 0.3 - r < x < x1 + 0.3 + r and face_y - 0.9 - r < y < face_y + 0.3 + r) or i == 0
            clear_boxes = all(np.hypot(x - b.center[0], y - b.center[1]) > r + 0.75 * np.hypot(*b.size[:2]) for b in boxes)
            if clear_track and clear_wall and clear_boxes:
                boxes.append(Box(f"obstacle_{i}", (float(x), float(y), float(sz / 2)), (float(sx), float(sy), float(sz)), yaw))
                break
    return boxes
