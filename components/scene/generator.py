"""The scene generator: from a ``scene:`` spec and a seed to a room, a defective wall mockup, its
meshes and textures, and the ground truth a perfect inspector would write.

    scene = generate(SceneSpec(seed=7))
    scene.export(run_dir / "scene")      # scene.obj/.mtl/.png + ground_truth.json + scene_spec.json
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from components.scene import layout, mesh, targets, texture, truth
from components.scene.surfaces import Face, mockup_faces
from schemas.inspection import InspectionReport
from schemas.scene import SceneSpec

FRAME_DEPTH_M = 0.0125 + 0.075  # board + stud


@dataclass
class Scene:
    spec: SceneSpec
    faces: list[Face]
    screws: list[layout.Screw]
    stains: list[layout.Stain]
    cracks: list[layout.Crack]
    distractors: list[layout.Distractor]
    obstacles: list[layout.Box]
    textures: dict[str, texture.FaceTexture]
    meshes: mesh.SceneMesh
    ground_truth: InspectionReport
    targets: list[targets.Target] = field(default_factory=list)  # the control points' survey targets

    def face(self, face_id: str) -> Face:
        return next(f for f in self.faces if f.id == face_id)

    def export(self, directory: Path, observable_poses: int = 1500) -> dict[str, Path]:
        """Meshes, textures, anomaly label masks, the observable surface (``observable_poses``
        robot poses; 0 = skip it) and ``ground_truth.json``."""
        directory.mkdir(parents=True, exist_ok=True)
        obj = mesh.write_obj(self.meshes, directory)
        (directory / "masks").mkdir(exist_ok=True)
        for f in self.faces:
            cv2.imwrite(str(directory / "masks" / f"{f.id}.png"), truth.label_image(self.textures[f.id]))
        report = self.ground_truth
        paths = {"obj": obj}
        if observable_poses > 0:
            from components.scene.observable import observable_surface
            from components.sim.render import Raycaster

            surfels, summary = observable_surface(self.meshes, Raycaster(self.meshes), observable_poses, self.spec.seed)
            surfels.save(directory / summary.path)
            report = report.model_copy(update={"observable": summary})
            paths["observable"] = directory / summary.path
        gt = directory / "ground_truth.json"
        gt.write_text(report.to_json())
        spec = directory / "scene_spec.json"
        spec.write_text(json.dumps(self.spec.model_dump(mode="json"), indent=2, sort_keys=True))
        return {**paths, "ground_truth": gt, "spec": spec}


class SceneGenerator:
    """``run()`` reads as the list of steps; each step is a function of the spec and the seed."""

    def __init__(self, spec: SceneSpec, seed: int | None = None):
        seed = spec.seed if spec.seed is not None else (seed if seed is not None else 0)
        self.spec = spec.model_copy(update={"seed": int(seed)})

    def run(self) -> Scene:
        faces = self.build_faces()
        screws = layout.place_screws(self.spec, faces)
        layout.shape_terms(self.spec, faces, screws)
        stains, cracks = layout.place_anomalies(self.spec, faces, screws)
        distractors = layout.place_distractors(self.spec, faces, screws, stains, cracks)
        obstacles = layout.place_obstacles(self.spec, faces)
        survey = targets.place_targets(self.spec)
        textures = self.paint(faces, screws, stains, cracks, distractors)
        meshes, surface_meshes, screw_meshes = self.build_meshes(faces, screws, obstacles, textures, survey)
        gt = truth.ground_truth(faces, surface_meshes, textures, screws, screw_meshes,
                                self.spec.flatness_threshold_mm / 1000, self.spec.seed)
        return Scene(self.spec, faces, screws, stains, cracks, distractors, obstacles, textures, meshes, gt, survey)

    # --- steps --------------------------------------------------------------------------------
    def build_faces(self) -> list[Face]:
        mk = self.spec.mockup
        return mockup_faces(mk.corner_x_m, mk.face_y_m, mk.length_mm / 1000, mk.width_mm / 1000, mk.height_mm / 1000,
                            self.spec.corner_angle_deviation_deg)

    def paint(self, faces, screws, stains, cracks, distractors) -> dict[str, texture.FaceTexture]:
        mk = self.spec.mockup
        return {f.id: texture.paint_face(f, mk.board_width_mm / 1000, screws, stains, cracks,
                                         self.spec.screws.head_diameter_mm, mk.texture_mm_per_px, self.spec.seed,
                                         distractors)
                for f in faces}

    def build_meshes(self, faces, screws, obstacles, textures, survey=()):
        mk, room = self.spec.mockup, self.spec.room
        sm = mesh.SceneMesh()
        for f in faces:
            sm.materials[f.id] = mesh.Material(f.id, tuple(texture.PAPER_RGB / 255), textures[f.id].image)
        sm.materials["frame"] = mesh.Material("frame", (0.80, 0.78, 0.74))
        sm.materials["room"] = mesh.Material("room", (0.62, 0.63, 0.66))
        sm.materials["floor"] = mesh.Material("floor", (0.42, 0.42, 0.44))
        sm.materials["obstacle"] = mesh.Material("obstacle", (0.55, 0.36, 0.20))
        res = mk.resolution_mm / 1000
        surface_meshes = {f.id: mesh.face_mesh(f, res) for f in faces}
        by_face = {f.id: f for f in faces}
        screw_meshes = {sc.id: mesh.screw_mesh(sc, by_face[sc.face], self.spec.screws.head_diameter_mm / 2000)
                        for sc in screws}
        sm.objects.extend(surface_meshes.values())
        sm.objects.extend(screw_meshes.values())
        for f in faces:
            front = float(((surface_meshes[f.id].vertices - f.origin) @ f.normal).min()) - 0.001
            sm.objects.append(mesh.frame_mesh(f, FRAME_DEPTH_M, min(front, -0.001)))
        ox, oy = room.origin_m
        sx, sy, sz = room.size_m
        sm.objects.append(mesh.box_mesh("room_floor", "floor", (ox + sx / 2, oy + sy / 2, -0.05), (sx, sy, 0.1),
                                        kind="room"))
        sm.objects.append(mesh.box_mesh("room_walls", "room", (ox + sx / 2, oy + sy / 2, sz / 2), (sx, sy, sz),
                                        kind="room", inward=True))
        sm.objects.extend(mesh.obstacle_mesh(b) for b in obstacles)
        for target in survey:
            obj, material = targets.target_mesh(target)
            sm.objects.append(obj)
            sm.materials[material.name] = material
        return sm, surface_meshes, screw_meshes


def generate(spec: SceneSpec | None = None, seed: int | None = None) -> Scene:
    return SceneGenerator(spec or SceneSpec(), seed).run()


_CACHE: dict[str, Scene] = {}


def scene_for_mission(mission) -> Scene:
    """The mission's scene (its ``scene:`` section, seeded by it or by the mission seed), once per
    process; the site's control points are laid where the survey says (give or take its error)."""
    spec = mission.scene or SceneSpec()
    if mission.site is not None and mission.site.control_points and not spec.control_points:
        spec = spec.model_copy(update={"control_points": list(mission.site.control_points)})
    key = spec.model_dump_json() + f"|{mission.seed}"
    if key not in _CACHE:
        _CACHE[key] = generate(spec, mission.seed)
    return _CACHE[key]


def main() -> None:  # python -m components.scene.generator OUT_DIR [SEED]
    import sys

    out = Path(sys.argv[1])
    scene = generate(SceneSpec(), int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    paths = scene.export(out, observable_poses=int(sys.argv[3]) if len(sys.argv) > 3 else 1500)
    gt = scene.ground_truth
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    print(f"not flat {gt.not_flat_fraction:.2%}  max dev {gt.max_deviation_mm:.2f} mm  corner {gt.corner_angle_deviation_deg:+.3f} deg"
          f"  anomalies {gt.anomaly_fraction:.2%} ({len(gt.anomalies)})  screws {len(gt.screws)}"
          f" loose {sum(s.state == 'loose' for s in gt.screws)}")


if __name__ == "__main__":
    main()
