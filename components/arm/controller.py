"""The arm controller node: goal poses in, trajectories out, one result per goal.

For each :class:`MoveGoal`: inverse kinematics over all 7 joints (seeded restarts from the node's
rng), a collision check of the goal posture and of the planned path against what the robot knows
(itself, its track, the floor, the site's declared walls and keep-out boxes, and, when wired, the
mapper's map: occupied voxels, and unknown ones for goals that say ``avoid_unknown``), a Ruckig
trajectory from the arm's state, then execution by the sim, watched
through the joint readings in sim time. The result is ``reached``, or a failure with its reason
(``unreachable``, ``in_collision``, ``timeout``, ``rejected``, ``preempted``), never silence.

A goal that arrives while another runs is rejected, unless it says ``preempt``: the running goal
is answered ``preempted`` and the new one is planned from where the arm will be, moving, when the
new trajectory starts (position, velocity and acceleration sampled from the old one). A ``hold``
goal stops the arm where it is (with ``preempt``: a cancel).
"""
from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
from pydantic import Field

from components.arm.collision import CollisionChecker, site_obstacles
from components.arm.kinematics import Kinematics
from components.arm.map_collision import Blocked, MapCollision
from components.arm.rrt import rrt_connect
from components.arm.trajectory import Limits, Planner, SampledTrajectory, TrajectoryError
from components.robot import JOINTS
from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.map import MapInfo
from schemas.robot import JointTrajectory, MoveGoal, MoveResult
from schemas.sensors import JointState, PointCloud


ROLLS = tuple(np.radians([0, 90, -90, 180, 45, -45, 135, -135]))  # tried in turn for free_roll goals


class ArmController(Node):
    class Config(NodeConfig):
        dt_s: float = Field(0.01, gt=0, description="trajectory sample period (sim s)")
        start_delay_s: float = Field(0.1, ge=0, description="first sample this long after planning")
        settle_s: float = Field(2.0, ge=0, description="time allowed after the plan's end to settle")
        position_tol_m: float = Field(1e-3, gt=0, description="reached: flange within this of the goal")
        rotation_tol_rad: float = Field(2e-3, gt=0)
        rest_speed: float = Field(0.02, gt=0, description="reached: every joint slower than this (rad/s, m/s)")
        check_every: int = Field(3, ge=1, description="collision-check every n-th trajectory sample")
        ik_attempts: int = Field(8, ge=1, description="IK solutions tried before giving up on collisions")
        wall_margin_m: float = Field(0.03, ge=0, description="declared walls are taken this much nearer")
        map_margin_m: float = Field(0.02, ge=0, description="the body is grown by this against the map")
        map_clearance_m: float = Field(0.03, ge=0, description="a goal posture keeps this from occupied voxels "
                                       "(beyond the margin)")
        backoff_m: float = Field(0.25, ge=0, description="a route may first pull the goal frame back this far")
        search_iterations: int = Field(2500, ge=0, description="RRT-Connect's budget when no simple route is free")
        explore_search_iterations: int = Field(150, ge=0, description="... while exploring (avoid_unknown)")

    inputs = {"goal": MoveGoal, "joint_states": JointState, "map_info": MapInfo, "map_updates": PointCloud,
              "fine_info": MapInfo, "fine_updates": PointCloud}
    # the fine grid of the target volume (optional): the kit's collisions near a surface at 2 cm
    optional_inputs = frozenset({"map_info", "map_updates", "fine_info", "fine_updates"})
    # planning takes a while: act on the newest joint reading, not on a backlog (free-running runs)
    input_queues = {"joint_states": "latest"}
    outputs = {"trajectory": JointTrajectory, "result": MoveResult}

    def setup(self) -> None:
        self.kin = Kinematics()
        self.collisions = CollisionChecker(self.kin, boxes=site_obstacles(self.mission.site, self.config.wall_margin_m))
        self.map = MapCollision(self.kin, self.config.map_margin_m, self.config.map_clearance_m)
        self.q: np.ndarray | None = None
        self.active: dict | None = None
        self.waiting: MoveGoal | None = None  # a goal that came before the first joint reading

    # --- inputs -----------------------------------------------------------------------------
    def on_map_info(self, msg: MapInfo) -> None:
        self.map.on_info(msg)

    def on_map_updates(self, msg: PointCloud) -> None:
        self.map.on_update(msg)

    def on_fine_info(self, msg: MapInfo) -> None:
        self.map.on_fine_info(msg)

    def on_fine_updates(self, msg: PointCloud) -> None:
        self.map.on_fine_update(msg)

    def on_joint_states(self, msg: JointState) -> None:
        self.q = np.array(msg.position)
        if self.waiting is not None:
            goal, self.waiting = self.waiting, None
            self.on_goal(goal)
        if self.active is not None:
            self._watch(msg)

    def on_goal(self, goal: MoveGoal) -> None:
        if self.q is None:
            if self.waiting is not None:
                self._result(self.waiting, "preempted" if goal.preempt else "rejected", f"replaced by {goal.goal_id!r}")
            self.waiting = goal
            return
        if goal.frame not in {f.name for f in self.kin.model.frames}:
            return self._result(goal, "rejected", f"unknown frame {goal.frame!r}")
        start_state = None
        if self.active is not None:
            if not goal.preempt:
                return self._result(goal, "rejected", f"busy with goal {self.active['goal'].goal_id!r}")
            start_state = self._preempt(goal)
        start = self.now() + int(self.config.start_delay_s * 1e9)
        if goal.hold:
            q_hold = start_state[0] if start_state is not None else self.q
            traj = self._planner(goal).stop(start_state, self.config.dt_s) if start_state is not None else \
                SampledTrajectory(np.array([0.0, self.config.dt_s]), np.array([q_hold, q_hold]),
                                  np.zeros((2, len(q_hold))), np.zeros((2, len(q_hold))))
            q_goal, target = traj.positions[-1], None
        else:
            planned = self._plan(goal, start_state)
            if planned is None:
                if start_state is not None:  # the old trajectory is still running: stop it, go nowhere
                    self._send_stop(goal, start_state)
                return
            q_goal, traj, target = planned
        self.publish("trajectory", JointTrajectory.from_arrays(goal.goal_id, JOINTS, start, self.config.dt_s,
                                                               traj.positions, traj.velocities))
        # the pose the frame must reach, fixed once: every joint reading is compared with it
        wanted = target if target is not None else self.kin.fk(q_goal, goal.frame)
        self.active = {"goal": goal, "wanted": wanted, "start": start, "traj": traj,
                       "end": start + int(traj.duration * 1e9),
                       "deadline": min(start + int((traj.duration + self.config.settle_s) * 1e9),
                                       self.now() + int(goal.timeout_s * 1e9))}

    # --- steps --------------------------------------------------------------------------------
    def _preempt(self, goal: MoveGoal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Answer the running goal, and say where the arm will be (moving) when the new plan starts."""
        a = self.active
        self.active = None
        self._result(a["goal"], "preempted", f"replaced by goal {goal.goal_id!r}", q=self.q)
        t = (self.now() + self.config.start_delay_s * 1e9 - a["start"]) / 1e9
        return a["traj"].sample(t)

    def _send_stop(self, goal: MoveGoal, state) -> None:
        traj = self._planner(goal).stop(state, self.config.dt_s)
        start = self.now() + int(self.config.start_delay_s * 1e9)
        self.publish("trajectory", JointTrajectory.from_arrays(goal.goal_id + ":stop", JOINTS, start,
                                                               self.config.dt_s, traj.positions, traj.velocities))

    def _planner(self, goal: MoveGoal) -> Planner:
        return Planner(Limits.for_robot(self.kin.velocity_limit, self.kin.lower, self.kin.upper,
                                        speed_scale=goal.speed_scale))

    def _target(self, goal: MoveGoal, roll: float = 0.0) -> pin.SE3:
        x, y, z, w = goal.orientation_xyzw
        quat = pin.Quaternion(w, x, y, z)
        quat.normalize()
        c, s = np.cos(roll), np.sin(roll)
        about_z = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        return pin.SE3(quat.matrix() @ about_z, np.array(goal.position_m, float))

    def _plan(self, goal: MoveGoal, start_state=None):
        """A collision-free (goal posture, trajectory), trying other IK solutions when one collides."""
        planner = self._planner(goal)
        q_from = self.q if start_state is None else start_state[0]
        q_from = np.clip(q_from, self.kin.lower, self.kin.upper)  # a reading at a limit can be a hair beyond it
        if start_state is not None:
            start_state = (q_from, start_state[1], start_state[2])
        if goal.joints is not None:
            q = np.array(goal.joints, float)
            if not self.kin.within_limits(q):
                return self._result(goal, "unreachable", "joint target outside the joint limits", lasting=True)
            candidates = [q]
        else:
            candidates = None
        collision, best, at, here = None, None, None, None
        failed_at, transient = "", False  # transient: some attempt failed only on what is mapped so far
        if candidates:
            attempts = [(0, 0.0)]
        elif goal.free_roll:  # every roll from the arm's posture, then fresh seeds
            attempts = [(0, r) for r in ROLLS] + [(a, ROLLS[a % len(ROLLS)]) for a in range(1, self.config.ik_attempts)]
        else:
            attempts = [(a, 0.0) for a in range(self.config.ik_attempts)]
        for attempt, roll in attempts:
            target = self._target(goal, roll) if candidates is None else None
            if candidates:
                q_goal = candidates[0]
            else:
                seed = q_from if attempt == 0 else self.kin.random_configuration(self.rng)
                restarts = 4 if (attempt == 0 and roll == 0.0) else 1
                res = self.kin.ik(target, goal.frame, seed, rng=self.rng, restarts=restarts)
                if not res.ok:
                    best = res if best is None or res.position_error_m < best.position_error_m else best
                    continue
                q_goal = res.q
            contacts = self.collisions.contacts(q_goal)
            if contacts:
                collision = "goal posture collides: " + ", ".join(f"{c.a}~{c.b}" for c in contacts[:3])
                failed_at = failed_at or "goal"
                continue
            if at is None:  # where the body is now (once per plan: each costs milliseconds)
                at, here = self.map.touched(q_from), self.map.touched(q_from, grow=1)
            in_map = self.map.blocked(q_goal, goal.avoid_unknown, here=at)
            if in_map is None:
                close = self.map.too_close(q_goal, here)
                in_map = None if close is None else Blocked(0, close)
            if in_map is not None:
                collision = f"goal posture collides with the {in_map.reason}"
                failed_at, transient = failed_at or "goal", transient or not in_map.lasting
                continue
            routes = self._routes(q_from, q_goal, goal.frame)
            # a path may pass through the voxels next to where the body is now (``here``: an obstacle
            # the sensors saw only once the arm was beside it must not trap the arm); the goal may not
            # a blocked route is searched around (RRT-Connect; while exploring only briefly: the
            # explorer has other frontiers to look at)
            for waypoints in itertools.chain(routes, [None]):
                if waypoints is None:  # the simple routes collide: search one (RRT-Connect)
                    waypoints = self._search(q_from, q_goal, goal.avoid_unknown, here)
                    if waypoints is None:
                        break
                try:
                    traj = planner.through(np.array(waypoints), self.config.dt_s, start_state=start_state)
                except TrajectoryError as exc:
                    return self._result(goal, "rejected", str(exc))
                samples = traj.positions[:: self.config.check_every]
                hit = self.collisions.path_contacts(samples)
                if hit is None:
                    in_map = self.map.blocked(samples, goal.avoid_unknown, here=here)
                    if in_map is None:
                        return q_goal, traj, target
                    collision = f"path collides at t={in_map.index * self.config.check_every * self.config.dt_s:.2f}" \
                                f" s with the {in_map.reason}"
                    failed_at, transient = "path", True  # the way depends on where the arm is
                    continue
                i, contacts = hit
                collision = (f"path collides at t={i * self.config.check_every * self.config.dt_s:.2f} s:"
                             f" {contacts[0].a}~{contacts[0].b}")
                failed_at, transient = "path", True
        if collision is not None:
            return self._result(goal, "in_collision", collision, failed_at=failed_at, lasting=not transient)
        return self._result(goal, "unreachable", f"no IK solution (best: {best.position_error_m * 1000:.1f} mm,"
                            f" {np.degrees(best.rotation_error_rad):.2f} deg off)", q=best.q,
                            perr=best.position_error_m, rerr=best.rotation_error_rad, lasting=True)

    def _routes(self, q_from: np.ndarray, q_goal: np.ndarray, frame: str):
        """The simple routes, in order (yielded: the later ones cost an IK each, computed only when
        the earlier collide): straight in joint space; via the tucked posture (facing along the
        track either way: at the track's ends one side sticks out of the site); tucked along the
        track, then unfolded; each also after backing the frame out first; backed out, then
        straight; last retreat, transfer, approach: backed out, to the goal backed out, then in along
        the goal's optical axis (a straight joint move between two postures close to one wall swings
        the kit into it: seed 3's close views at wall_b's foot)."""
        yield [q_from, q_goal]
        tucked = [np.concatenate([[q_from[0], yaw], self.kin.q_rest[2:]]) for yaw in (0.0, np.pi - 0.05)]
        if q_from[0] > 0.5 * self.kin.upper[0]:
            tucked.reverse()  # beyond the middle, face back along the track first
        via = [[t] for t in tucked] + [[t, np.concatenate([[q_goal[0]], t[1:]])] for t in tucked]
        for v in via:
            yield [q_from] + v + [q_goal]
        backed = self._backed_off(q_from, frame)
        if backed is not None:
            for v in via:
                yield [q_from, backed] + v + [q_goal]
            yield [q_from, backed, q_goal]
        approach = self._backed_off(q_goal, frame)
        if approach is not None:
            yield ([q_from, backed] if backed is not None else [q_from]) + [approach, q_goal]

    def _search(self, q_from: np.ndarray, q_goal: np.ndarray, avoid_unknown: bool, here):
        """RRT-Connect; while exploring (the unknown is an obstacle, little room to search in) with
        a small budget, enough to find the way out of a tight spot."""
        def valid(q: np.ndarray) -> bool:
            return (self.kin.within_limits(q) and not self.collisions.in_collision(q)
                    and self.map.blocked(q, avoid_unknown, here=here) is None)
        budget = self.config.explore_search_iterations if avoid_unknown else self.config.search_iterations
        if budget == 0:
            return None
        return rrt_connect(q_from, q_goal, self.kin.lower, self.kin.upper, valid, self.rng, max_iterations=budget)

    def _backed_off(self, q: np.ndarray, frame: str) -> np.ndarray | None:
        """The arm with ``frame`` pulled back along its z axis (out of a corner) and up: a waypoint."""
        pose = self.kin.fk(q, frame)
        target = pin.SE3(pose.rotation, pose.translation - self.config.backoff_m * pose.rotation[:, 2] + [0, 0, 0.1])
        res = self.kin.ik(target, frame, q, rng=self.rng, restarts=0, max_iterations=60)
        return res.q if res.ok and not self.collisions.in_collision(res.q) else None

    def _watch(self, msg: JointState) -> None:
        a = self.active
        t = msg.header.stamp_ns
        goal = a["goal"]
        q = np.array(msg.position)
        perr, rerr = self._errors(goal.frame, q, a["wanted"])
        at_rest = not msg.velocity or max(abs(v) for v in msg.velocity) <= self.config.rest_speed
        if t >= a["end"] and perr <= self.config.position_tol_m and rerr <= self.config.rotation_tol_rad and at_rest:
            self.active = None
            return self._result(goal, "reached", q=q, perr=perr, rerr=rerr, duration=(t - a["start"]) / 1e9)
        if t >= a["deadline"]:
            self.active = None
            # stop where the arm is: a hold trajectory replaces what the sim is still executing
            self.publish("trajectory", JointTrajectory.from_arrays(goal.goal_id + ":hold", JOINTS, self.now(),
                                                                   self.config.dt_s, [q, q], np.zeros((2, len(q)))))
            self._result(goal, "timeout", f"not at the goal {(t - a['start']) / 1e9:.2f} s after the start"
                         f" ({perr * 1000:.2f} mm, {np.degrees(rerr):.3f} deg off); arm held where it was",
                         q=q, perr=perr, rerr=rerr)

    def _errors(self, frame: str, q: np.ndarray, wanted: pin.SE3) -> tuple[float, float]:
        err = self.kin.fk(q, frame).actInv(wanted)
        return float(np.linalg.norm(err.translation)), float(np.linalg.norm(pin.log3(err.rotation)))

    def _result(self, goal: MoveGoal, status: str, detail: str = "", q=None, perr=None, rerr=None, duration=0.0,
                failed_at: str = "", lasting: bool = False) -> None:
        if status not in ("reached", "preempted"):
            self.log(f"goal {goal.goal_id!r}: {status}: {detail}", "warning")
        self.publish("result", MoveResult(header=Header(), goal_id=goal.goal_id, status=status, detail=detail,
                                          failed_at=failed_at, lasting=lasting,
                                          joints=[] if q is None else [float(v) for v in q],
                                          position_error_m=perr, rotation_error_rad=rerr, duration_s=duration))
