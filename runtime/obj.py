"""A small Wavefront OBJ + MTL reader: objects with vertices, triangles, uvs and their material.

Enough for the scenes qam writes (one ``o`` per object, triangles, ``v/vt`` indices, ``map_Kd``
textures) so that ``qam view`` can show a run's scene with its textures.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class ObjMesh:
    name: str
    material: str
    vertices: np.ndarray  # (n, 3)
    triangles: np.ndarray  # (m, 3) indices into vertices
    uvs: np.ndarray | None  # (n, 2) per vertex, or None
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    texture: Path | None = None


def read_mtl(path: Path) -> dict[str, dict]:
    out: dict[str, dict] = {}
    current = None
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "newmtl":
            current = out.setdefault(parts[1], {})
        elif current is not None and parts[0] == "Kd":
            current["color"] = tuple(float(x) for x in parts[1:4])
        elif current is not None and parts[0] == "map_Kd":
            current["texture"] = path.parent / parts[1]
    return out


def read_obj(path: Path) -> list[ObjMesh]:
    path = Path(path)
    v, vt = [], []
    objects: list[dict] = []
    materials: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            v.append(line.split()[1:4])
        elif line.startswith("vt "):
            vt.append(line.split()[1:3])
        elif line.startswith("f "):
            corners = [tok.split("/") for tok in line.split()[1:4]]
            objects[-1]["f"].append([int(c[0]) - 1 for c in corners])
            if len(corners[0]) > 1 and corners[0][1]:
                objects[-1]["ft"].append([int(c[1]) - 1 for c in corners])
        elif line.startswith("o "):
            objects.append({"name": line[2:].strip(), "material": "", "f": [], "ft": []})
        elif line.startswith("usemtl ") and objects:
            objects[-1]["material"] = line.split()[1]
        elif line.startswith("mtllib "):
            mtl = path.parent / line.split()[1]
            if mtl.exists():
                materials = read_mtl(mtl)
    verts = np.array(v, float)
    uvs_all = np.array(vt, float) if vt else None
    meshes = []
    for o in objects:
        f = np.array(o["f"], np.int64)
        used, inverse = np.unique(f, return_inverse=True)
        uvs = None
        if o["ft"] and uvs_all is not None:
            uvs = np.zeros((len(used), 2))
            uvs[inverse.reshape(-1)] = uvs_all[np.array(o["ft"]).reshape(-1)]
        mat = materials.get(o["material"], {})
        meshes.append(ObjMesh(o["name"], o["material"], verts[used], inverse.reshape(-1, 3), uvs,
                              mat.get("color", (0.7, 0.7, 0.7)), mat.get("texture")))
    return meshes
