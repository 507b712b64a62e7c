"""The surface-anomaly detector against the truth: per anomaly mask IoU and area, misses and false ones.

The last ``qam.AnomalyDetections`` of a run (its surfaces' (s, t) grids and label masks; the
registrar's, moved by the robot's self-calibration, where the run has it: those are the report's) is
compared with the scene's truth masks (``scene/masks/<face>.png``, the texture's own pixels): each
truth pixel is carried to the world on its true face (the scene is rebuilt from
``scene/scene_spec.json``: the evaluator is a truth-holder) and dropped into the detector's grid
whose plane it lies on, so the two are compared cell by cell in the detector's raster, whatever
frame the robot chose for its surfaces. A truth anomaly counts when the detector's frames saw at
least half of it. Its detection is the union of the detected anomalies overlapping it (one split
in two is still measured whole): IoU = |T ∩ D| / |T ∪ D|, area error = detected / true - 1 (both
areas as each side states them); beside the IoU, one with a 2 mm tolerance (``tolerant_iou``): a
crack 2 mm wide is halved by the believed poses' ~1 mm error, which registration (next issue)
may reduce; and one with the surface's common offset removed (``surface_offset``: the one whole-
cell shift, within ``max_offset_mm``, that best lays all of a surface's detected cells on its truth
cells, as trajectory benchmarks align before they measure): what is left is the segmentation's and
the frames' disagreement, not where the robot believed the wall was. The strict IoU is the one
judged; beside it, what it asks (``perfect_iou_1mm``): the IoU the truth mask itself keeps when
moved 1 mm along the surface (the mean of the four moves along s and t). A crack 3-6 mm wide keeps
0.4-0.75 of it, so a strict IoU of 0.7 asks that the crack be placed to about a millimetre, the
absolute accuracy of a calibrated arm (``schemas.robot.RobotSpec``). A detection overlapping no
truth anomaly is false.

    python -m components.evaluate.anomalies RUN_DIR [TOPIC]
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from components.anomalies.grid import Surface, shifted  # noqa: F401 (shifted: the evaluator's too)
from runtime.recording import Recording
from schemas.inspection import AnomalyDetections, InspectionReport


def detections(run_dir: Path, topic: str = "anomalies/anomalies") -> AnomalyDetections | None:
    with Recording(run_dir) as rec:
        return rec.last(topic, AnomalyDetections)


def truth_faces(run_dir: Path) -> list[tuple]:
    """(face, label image, labels, mm_per_px) of every surface with anomalies, from a run's scene."""
    from components.evaluate.run_scene import run_scene

    scene_dir = Path(run_dir) / "scene"
    truth = InspectionReport.model_validate_json((scene_dir / "ground_truth.json").read_text())
    scene = run_scene(run_dir)
    return [(scene.face(rep.id), cv2.imread(str(scene_dir / rep.anomaly_mask.path), cv2.IMREAD_UNCHANGED),
             rep.anomaly_mask.labels, rep.anomaly_mask.mm_per_px)
            for rep in truth.surfaces if rep.anomaly_mask is not None and rep.anomaly_mask.labels]


def pixel_points(face, rows: np.ndarray, cols: np.ndarray, mm_per_px: float) -> np.ndarray:
    """(n, 3) world centres of a truth mask's pixels (``rows``, ``cols``; row 0 at the face's top)."""
    px = mm_per_px / 1000
    return face.point((np.asarray(cols) + 0.5) * px, face.height_m - (np.asarray(rows) + 0.5) * px).reshape(-1, 3)


def truth_in_grids(faces: list[tuple], grids, assign_m: float = 0.05) -> list[dict[str, np.ndarray]]:
    """Per detector grid: truth anomaly id -> bool cell mask (a cell is the anomaly's where at least
    half the truth pixels falling in it are)."""
    surfaces = [Surface.of_grid(g) for g in grids]
    out: list[dict[str, np.ndarray]] = [{} for _ in surfaces]
    for face, labels, ids, mm_per_px in faces:
        rows, cols = np.indices(labels.shape).reshape(2, -1)
        every = pixel_points(face, rows, cols, mm_per_px)
        flat = labels.ravel()
        for k, surf in enumerate(surfaces):
            if abs(surf.normal @ face.normal) < np.cos(np.radians(15)):
                continue
            idx, cell = surf.cells(every, assign_m)
            if not len(idx):
                continue
            per_cell = np.bincount(cell, minlength=surf.width * surf.height)
            for anomaly_id, label in ids.items():
                mine = flat[idx] == label
                count = np.bincount(cell[mine], minlength=surf.width * surf.height)
                m = (count > 0) & (count * 2 >= per_cell)
                if m.any():
                    out[k][anomaly_id] = m.reshape(surf.height, surf.width)
    return out


def observable_shares(run_dir: Path, faces: list[tuple], ids, sensor: str = "d415", reach_m: float = 0.03,
                      every: int = 3) -> dict[str, float]:
    """Per truth anomaly of ``ids``: the share of its pixels (every ``every``-th row and column)
    whose nearest surfel of the scene's observable surface (``scene/observable.npz``, within
    ``reach_m``, on its face) ``sensor`` sees from some sampled reachable pose. Absent (no file, no
    surfel near): not in the answer, so it is not excused."""
    path = Path(run_dir) / "scene" / "observable.npz"
    ids = set(ids)
    if not ids or not path.exists():
        return {}
    from scipy.spatial import cKDTree

    data = np.load(path)
    names = [str(n) for n in data["names"]]
    out = {}
    for face, labels, label_of, mm_per_px in faces:
        mine = [(i, lab) for i, lab in label_of.items() if i in ids]
        if not mine or face.id not in names:
            continue
        on_face = data["object_index"] == names.index(face.id)
        tree, seen = cKDTree(data["points"][on_face]), data[f"observable_{sensor}"][on_face]
        for anomaly_id, label in mine:
            r, c = np.nonzero(labels[::every, ::every] == label)
            pts = pixel_points(face, r * every, c * every, mm_per_px)
            dist, near = tree.query(pts, distance_upper_bound=reach_m)
            ok = np.isfinite(dist)
            if ok.any():
                out[anomaly_id] = float(seen[near[ok]].mean())
    return out


def evaluate(run_dir: Path, topic: str = "anomalies/anomalies", min_seen: float = 0.5, decision: str | None = None) -> dict:
    run_dir = Path(run_dir)
    dets = detections(run_dir, topic)
    if dets is None:
        raise ValueError(f"{run_dir}: no {topic} in the recording (was the anomalies stage run?)")
    truth = InspectionReport.model_validate_json((run_dir / "scene" / "ground_truth.json").read_text())
    return compare(dets, truth, truth_faces(run_dir), min_seen, decision)


def tolerant_iou(T: np.ndarray, D: np.ndarray, tolerance_px: float) -> float:
    """IoU where a cell within ``tolerance_px`` of the other mask counts as matching (the
    tolerance of crack-segmentation benchmarks, e.g. CrackForest's 2-5 pixels): the share of both
    masks' cells that lie near the other one."""
    if not T.any() and not D.any():
        return 1.0
    near_T = cv2.distanceTransform((~T).astype(np.uint8), cv2.DIST_L2, 5) <= tolerance_px
    near_D = cv2.distanceTransform((~D).astype(np.uint8), cv2.DIST_L2, 5) <= tolerance_px
    return float(((near_T & D).sum() + (near_D & T).sum()) / max(T.sum() + D.sum(), 1))


def surface_offset(truth: np.ndarray, detected: np.ndarray, max_cells: int) -> tuple[int, int]:
    """The whole-cell shift (rows, cols), each within ``max_cells``, that lays the most of
    ``detected`` on ``truth`` (ties: the smallest shift)."""
    if not truth.any() or not detected.any():
        return 0, 0
    shifts = sorted(((r, c) for r in range(-max_cells, max_cells + 1) for c in range(-max_cells, max_cells + 1)),
                    key=lambda rc: rc[0] ** 2 + rc[1] ** 2)
    return max(shifts, key=lambda rc: int((truth & shifted(detected, *rc)).sum()))


def perfect_iou(T: np.ndarray, mm_per_px: float, move_mm: float = 1.0) -> float:
    """The IoU a perfect mask keeps ``move_mm`` off along the surface: the truth against itself
    moved by whole cells along s and t (both signs), the mean of the four."""
    n = max(1, int(round(move_mm / mm_per_px)))
    moves = [shifted(T, dr, dc) for dr, dc in ((n, 0), (-n, 0), (0, n), (0, -n))]
    return float(np.mean([(T & m).sum() / max((T | m).sum(), 1) for m in moves]))


def compare(dets: AnomalyDetections, truth: InspectionReport, faces: list[tuple], min_seen: float = 0.5,
            decision: str | None = None, tolerance_mm: float = 2.0, max_offset_mm: float = 5.0) -> dict:
    """``decision``: None, the detector's own (its ``accepted``); "2d", every candidate of the 2-D vote."""
    if decision == "2d":
        dets = dets.model_copy(update={"anomalies": [a.model_copy(update={"accepted": True}) for a in dets.anomalies]})
    kinds = {a.id: a.kind for a in truth.anomalies}
    true_area = {a.id: a.area_mm2 for a in truth.anomalies}
    rows, used, unseen = [], set(), []
    for k, (grid, truth_masks) in enumerate(zip(dets.grids, truth_in_grids(faces, dets.grids))):
        labels, seen = dets.mask(k), dets.seen(k)
        mine = [a for a in dets.accepted if a.surface == grid.surface]
        judged = {i: T for i, T in truth_masks.items() if seen[T].mean() >= min_seen}
        offset = surface_offset(np.any(list(judged.values()), axis=0) if judged else labels > 0,
                                np.isin(labels, [a.label for a in mine]), int(round(max_offset_mm / grid.mm_per_px)))
        for anomaly_id, T in truth_masks.items():
            seen_share = float(seen[T].mean())
            if seen_share < min_seen:  # not judged for its mask, but the inspection did not look there
                unseen.append({"truth": anomaly_id, "surface": grid.surface, "seen": seen_share})
                continue
            over = [a for a in mine if (labels[T] == a.label).any()]
            used.update(a.id for a in over)
            D = np.isin(labels, [a.label for a in over])
            iou = float((T & D).sum() / max((T | D).sum(), 1))
            near = tolerant_iou(T, D, tolerance_mm / grid.mm_per_px)
            moved = shifted(D, *offset)
            aligned = float((T & moved).sum() / max((T | moved).sum(), 1))
            area = sum(a.area_mm2 for a in over)
            rows.append({"truth": anomaly_id, "kind_truth": kinds.get(anomaly_id), "surface": grid.surface,
                         "detections": [a.id for a in over], "kinds": [a.kind for a in over], "iou": iou,
                         f"iou_{tolerance_mm:g}mm": near, "iou_aligned": aligned,
                         "surface_offset_mm": [v * grid.mm_per_px for v in offset],
                         "perfect_iou_1mm": perfect_iou(T, grid.mm_per_px),
                         "area_truth_mm2": true_area.get(anomaly_id), "area_mm2": area,
                         "area_error": area / true_area[anomaly_id] - 1 if over else -1.0, "seen": seen_share})
    false = [a.id for a in dets.accepted if a.id not in used]
    found = [r for r in rows if r["detections"]]
    return {"rule": dets.rule, "frames": dets.frames, "truth": len(rows), "found": len(found),
            "missed": [r["truth"] for r in rows if not r["detections"]], "false": false, "unseen": unseen,
            "kinds_right": sum(r["kinds"] and all(k == r["kind_truth"] for k in r["kinds"]) for r in found),
            "iou_min": min((r["iou"] for r in found), default=None),
            f"iou_{tolerance_mm:g}mm_min": min((r[f"iou_{tolerance_mm:g}mm"] for r in found), default=None),
            "area_error_max": max((abs(r["area_error"]) for r in found), default=None),
            "area_truth_mm2": sum(r["area_truth_mm2"] for r in rows),
            "area_mm2": sum(a.area_mm2 for a in dets.accepted), "decision": decision or dets.decision, "anomalies": rows}


def main() -> None:
    import sys

    r = evaluate(Path(sys.argv[1]), *(sys.argv[2:3]))
    print(json.dumps(r, indent=1))


if __name__ == "__main__":
    main()
