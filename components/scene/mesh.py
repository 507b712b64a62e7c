"""Triangle meshes of the scene and their export as OBJ + MTL + PNG (metres, world frame).

Each object keeps its own vertices, triangles and (for textured faces) uv coordinates, so the
simulator can load them straight from memory and the exported file has one object per inspected
surface, named by its surface id. Numbers are written with a fixed format: same scene, same bytes.
"""
from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from components.scene.layout import Box, Screw
from components.scene.surfaces import Face


@dataclass
class Material:
    name: str
    color: tuple[float, float, float]  # diffuse RGB 0..1 (used where there is no texture)
    texture: np.ndarray | None = None  # RGB uint8


@dataclass
class MeshObject:
    name: str
    material: str
    vertices: np.ndarray  # (n, 3) float64
    triangles: np.ndarray  # (m, 3) int64, counter-clockwise seen from outside
    uvs: np.ndarray | None = None  # (n, 2) per vertex
    kind: str = "static"  # surface | screw | frame | room | obstacle

    def triangle_areas(self) -> np.ndarray:
        v = self.vertices[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


@dataclass
class SceneMesh:
    objects: list[MeshObject] = field(default_factory=list)
    materials: dict[str, Material] = field(default_factory=dict)

    def object(self, name: str) -> MeshObject:
        return next(o for o in self.objects if o.name == name)


def face_mesh(face: Face, resolution_m: float) -> MeshObject:
    s, t = face.grid(resolution_m)
    nt, ns = s.shape
    verts = face.point(s, t).reshape(-1, 3)
    uvs = np.stack([s / face.length_m, t / face.height_m], axis=-1).reshape(-1, 2)
    idx = np.arange(nt * ns).reshape(nt, ns)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return MeshObject(face.id, face.id, verts, tris, uvs, kind="surface")


def screw_mesh(screw: Screw, face: Face, head_radius_m: float, sides: int = 16) -> MeshObject:
    """A screw head: a short cylinder whose top shows the face texture where the head is painted."""
    w_here = float(face.w(screw.s, screw.t))
    top = screw.protrusion_m if screw.state != "recessed" else 0.0001  # recessed: sits in its dimple
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ds, dt = head_radius_m * np.cos(ang), head_radius_m * np.sin(ang)
    ring_s, ring_t = screw.s + ds, screw.t + dt
    base = face.origin + np.outer(ring_s, face.e_s) + np.outer(ring_t, face.e_t)
    top_ring = base + (w_here + top) * face.normal
    bottom_ring = base + (w_here - 0.006) * face.normal
    centre = face.origin + screw.s * face.e_s + screw.t * face.e_t + (w_here + top) * face.normal
    verts = np.vstack([centre[None], top_ring, bottom_ring])
    k = np.arange(sides)
    cap = np.stack([np.zeros(sides, int), 1 + k, 1 + (k + 1) % sides], -1)
    side_a = np.stack([1 + k, 1 + sides + k, 1 + sides + (k + 1) % sides], -1)
    side_b = np.stack([1 + k, 1 + sides + (k + 1) % sides, 1 + (k + 1) % sides], -1)
    uv_s = np.concatenate([[screw.s], ring_s, ring_s]) / face.length_m
    uv_t = np.concatenate([[screw.t], ring_t, ring_t]) / face.height_m
    return MeshObject(screw.id, face.id, verts, np.vstack([cap, side_a, side_b]), np.stack([uv_s, uv_t], -1), kind="screw")


def box_mesh(name: str, material: str, center, size, axes=None, kind: str = "obstacle", inward: bool = False) -> MeshObject:
    """A box; ``axes`` (3x3, columns) orient it. ``inward`` flips faces (a room seen from inside)."""
    axes = np.eye(3) if axes is None else np.asarray(axes, float)
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    verts = np.asarray(center, float) + (corners * np.asarray(size, float)) @ axes.T
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([tri for q in quads for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    if inward:
        tris = tris[:, ::-1]
    return MeshObject(name, material, verts, tris, None, kind=kind)


def yaw_axes(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def obstacle_mesh(box: Box) -> MeshObject:
    return box_mesh(box.id, "obstacle", box.center, box.size, yaw_axes(box.yaw_rad))


def frame_mesh(face: Face, depth_m: float, front_m: float) -> MeshObject:
    """The leg's body behind its inspected face: boards, studs and the back, as one slab."""
    axes = np.column_stack([face.e_s, face.e_t, face.normal])
    center = face.origin + 0.5 * face.length_m * face.e_s + 0.5 * face.height_m * face.e_t
    center = center + (front_m - 0.5 * depth_m) * face.normal
    return box_mesh(f"{face.id}_frame", "frame", center, (face.length_m, face.height_m, depth_m), axes, kind="frame")


# --- export ---------------------------------------------------------------------------------------
def _rows(fmt: str, array: np.ndarray) -> str:
    buf = io.StringIO()
    np.savetxt(buf, array, fmt=fmt)
    return buf.getvalue()


def write_obj(scene: SceneMesh, directory: Path, stem: str = "scene") -> Path:
    """``<stem>.obj`` + ``<stem>.mtl`` + one PNG per textured material, in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    mtl = ["# qam scene materials\n"]
    for m in scene.materials.values():
        mtl.append(f"newmtl {m.name}\nKd {m.color[0]:.4f} {m.color[1]:.4f} {m.color[2]:.4f}\nKa 0 0 0\nKs 0 0 0\nillum 1\n")
        if m.texture is not None:
            png = f"{stem}_{m.name}.png"
            ok, data = cv2.imencode(".png", cv2.cvtColor(m.texture, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6])
            (directory / png).write_bytes(data.tobytes())
            mtl.append(f"map_Kd {png}\n")
    (directory / f"{stem}.mtl").write_text("\n".join(mtl))
    out = [f"# qam scene: metres, world frame (z up, x along the track)\nmtllib {stem}.mtl\n"]
    v_base = vt_base = 1
    for o in scene.objects:
        out.append(f"o {o.name}\nusemtl {o.material}\n")
        out.append(_rows("v %.6f %.6f %.6f", o.vertices))
        tri = o.triangles + v_base
        if o.uvs is not None:
            out.append(_rows("vt %.7f %.7f", o.uvs))
            tri_uv = o.triangles + vt_base
            out.append(_rows("f %d/%d %d/%d %d/%d", np.stack([tri, tri_uv], -1).reshape(-1, 6)))
            vt_base += len(o.uvs)
        else:
            out.append(_rows("f %d %d %d", tri))
        v_base += len(o.vertices)
    path = directory / f"{stem}.obj"
    path.write_text("".join(out))
    return path
