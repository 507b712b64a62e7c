"""Can the robot take this view? A planner's own check before it commits to a viewpoint.

An IK solution for the sensor frame (any roll about its optical axis when ``free_roll``), free of
self-collisions and of the site's declared obstacles; when a map replica is given, also free of
its occupied voxels (and of unknown ones with ``avoid_unknown``) and keeping the clearance from
them that the arm controller asks of a goal (``MapCollision.too_close``, the voxels around the
body where the arm is now excused, as the arm does: without it, a view the planner took for free
was refused by the arm and skipped, where backing off or tilting would have taken it: seed 7's
close scan lost the wall above a box). The arm checks again, the path
included: this is what lets a planner rank only views it can have.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from components.arm.collision import CollisionChecker, site_obstacles
from components.arm.kinematics import Kinematics
from components.arm.map_collision import MapCollision

ROLLS = np.radians([0, 90, -90, 180])
NOTHING = np.zeros(0, np.int64)  # no voxel excused


class Reachability:
    def __init__(self, site, rng: np.random.Generator, map_collision: MapCollision | None = None):
        self.kin = Kinematics()
        self.collisions = CollisionChecker(self.kin, boxes=site_obstacles(site))
        self.map = map_collision
        self.rng = rng
        self._here_at: tuple[tuple | None, np.ndarray] = (None, NOTHING)

    def solve(self, frame: str, position: np.ndarray, rotation: np.ndarray, seed: np.ndarray | None = None,
              free_roll: bool = True, avoid_unknown: bool = False) -> np.ndarray | None:
        """A collision-free configuration putting ``frame`` there, or None."""
        for roll in (ROLLS if free_roll else ROLLS[:1]):
            c, s = np.cos(roll), np.sin(roll)
            R = rotation @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            res = self.kin.ik(pin.SE3(R, np.asarray(position, float)), frame, seed, rng=self.rng, restarts=1,
                              max_iterations=80)
            if not res.ok or self.collisions.in_collision(res.q):
                continue
            if self.map is not None and (self.map.blocked(res.q, avoid_unknown) is not None
                                         or self.map.too_close(res.q, self._here(seed)) is not None):
                continue
            return res.q
        return None

    def _here(self, seed: np.ndarray | None) -> np.ndarray:
        """The voxels the arm's goal check excuses: those around the body where the arm is now (the
        seed: the planners solve from the current joints), as ``ArmController`` does; without a
        seed, none (stricter than the arm: the floor beside a low view counts)."""
        if seed is None:
            return NOTHING
        key = tuple(np.round(seed, 6))
        if self._here_at[0] != key:
            self._here_at = (key, self.map.touched(np.asarray(seed, float), grow=1))
        return self._here_at[1]
