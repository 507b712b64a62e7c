"""Merging sightings across overlapping frames: one physical screw, one detection.

A sighting joins the detection nearest to it within ``merge_m`` (world position from the
believed pose; the registrar of a later stage refines positions), else starts a new one. A
detection's probability is the mean of its sightings': a mark the CNN took for a screw in one
frame and for something else in three stays below the threshold. Ids follow creation order, so
they are stable as frames arrive, and the whole is a pure function of the sightings' order.
"""
from __future__ import annotations

import numpy as np
from schemas.inspection import ScrewDetection, ScrewSighting


def seen_from(members: list[ScrewSighting]) -> tuple[float, float, float] | None:
    """The unit mean direction from the sightings to their cameras (None: no camera known)."""
    rays = [np.subtract(m.camera_m, m.position_m) for m in members if m.camera_m is not None]
    rays = [r / np.linalg.norm(r) for r in rays if np.linalg.norm(r) > 0]
    if not rays:
        return None
    mean = np.mean(rays, axis=0)
    return tuple(float(v) for v in mean / np.linalg.norm(mean)) if np.linalg.norm(mean) > 0 else None


class ScrewMerger:
    def __init__(self, merge_m: float = 0.015, threshold: float = 0.5):
        self.merge_m, self.threshold = merge_m, threshold
        self.members: list[list[ScrewSighting]] = []
        self.centres = np.zeros((0, 3))

    def add(self, sightings: list[ScrewSighting]) -> None:
        for s in sightings:
            if s.position_m is None:
                continue
            p = np.array(s.position_m)
            k = -1
            if len(self.centres):  # a few dozen screws: a plain distance is cheaper than a tree per sighting
                d = np.linalg.norm(self.centres - p, axis=1)
                k = int(np.argmin(d)) if d.min() <= self.merge_m else -1
            if k < 0:
                self.members.append([s])
                self.centres = np.vstack([self.centres, p])
            else:
                self.members[k].append(s)
                self.centres[k] = np.mean([m.position_m for m in self.members[k]], axis=0)

    def detections(self) -> list[ScrewDetection]:
        out = []
        for i, (ms, c) in enumerate(zip(self.members, self.centres)):
            pts = np.array([m.position_m for m in ms])
            prob = float(np.mean([m.probability for m in ms]))
            out.append(ScrewDetection(id=f"screw_det_{i:03d}", position_m=tuple(float(v) for v in c), seen_from=seen_from(ms),
                                      position_std_mm=float(1e3 * np.sqrt(((pts - c) ** 2).sum(axis=1).mean())),
                                      probability=prob, sightings=len(ms), accepted=prob >= self.threshold))
        return out
