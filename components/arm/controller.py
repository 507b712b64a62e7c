"""The arm controller node: goal poses in, trajectories out, one result per goal.

For each :class:`MoveGoal`: inverse kinematics over all 7 joints (seeded restarts from the node's
rng), a collision check of the goal posture and of the planned path against the arm itself and the
known scene, a Ruckig trajectory from the measured joint state, then execution by the sim, watched
through the joint states in sim time. The result is ``reached``, or a failure with its reason
(``unreachable``, ``in_collision``, ``timeout``, ``rejected``), never silence.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
from pydantic import Field

from components.arm.collision import CollisionChecker
from components.arm.kinematics import Kinematics
from components.arm.trajectory import Limits, Planner, TrajectoryError
from components.robot import JOINTS
from components.scene.generator import scene_for_mission
from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.robot import JointTrajectory, MoveGoal, MoveResult
from schemas.sensors import JointState


class ArmController(Node):
    class Config(NodeConfig):
        dt_s: float = Field(0.01, gt=0, description="trajectory sample period (sim s)")
        start_delay_s: float = Field(0.1, ge=0, description="first sample this long after planning")
        settle_s: float = Field(2.0, ge=0, description="time allowed after the plan's end to settle")
        position_tol_m: float = Field(1e-3, gt=0, description="reached: flange within this of the goal")
        rotation_tol_rad: float = Field(2e-3, gt=0)
        check_every: int = Field(3, ge=1, description="collision-check every n-th trajectory sample")
        ik_attempts: int = Field(8, ge=1, description="IK solutions tried before giving up on collisions")
        scene_collisions: bool = Field(True, description="check against the known scene")

    inputs = {"goal": MoveGoal, "joint_states": JointState}
    outputs = {"trajectory": JointTrajectory, "result": MoveResult}

    def setup(self) -> None:
        self.kin = Kinematics()
        objects = [o for o in scene_for_mission(self.mission).meshes.objects if o.kind != "screw"] \
            if self.config.scene_collisions else []
        self.collisions = CollisionChecker(self.kin, objects)
        self.q: np.ndarray | None = None
        self.active: dict | None = None

    # --- inputs -----------------------------------------------------------------------------
    def on_joint_states(self, msg: JointState) -> None:
        self.q = np.array(msg.position)
        if self.active is not None:
            self._watch(msg)

    def on_goal(self, goal: MoveGoal) -> None:
        if self.active is not None:
            return self._result(goal, "rejected", f"busy with goal {self.active['goal'].goal_id!r}")
        if self.q is None:
            return self._result(goal, "rejected", "no joint state received yet")
        if goal.frame not in {f.name for f in self.kin.model.frames}:
            return self._result(goal, "rejected", f"unknown frame {goal.frame!r}")
        planned = self._plan(goal)
        if planned is None:
            return
        q_goal, traj = planned
        start = self.now() + int(self.config.start_delay_s * 1e9)
        self.publish("trajectory", JointTrajectory.from_arrays(goal.goal_id, JOINTS, start, self.config.dt_s,
                                                               traj.positions, traj.velocities))
        # the pose the flange must reach, fixed once: every joint state is compared with it
        wanted = self._target(goal) if goal.joints is None else self.kin.fk(q_goal, goal.frame)
        self.active = {"goal": goal, "wanted": wanted, "start": start,
                       "end": start + int(traj.duration * 1e9),
                       "deadline": min(start + int((traj.duration + self.config.settle_s) * 1e9),
                                       self.now() + int(goal.timeout_s * 1e9))}

    # --- steps --------------------------------------------------------------------------------
    def _target(self, goal: MoveGoal) -> pin.SE3:
        x, y, z, w = goal.orientation_xyzw
        quat = pin.Quaternion(w, x, y, z)
        quat.normalize()
        return pin.SE3(quat.matrix(), np.array(goal.position_m, float))

    def _plan(self, goal: MoveGoal):
        """A collision-free (goal posture, trajectory), trying other IK solutions when one collides."""
        limits = Limits.for_robot(self.kin.velocity_limit, self.kin.lower, self.kin.upper, speed_scale=goal.speed_scale)
        planner = Planner(limits)
        if goal.joints is not None:
            q = np.array(goal.joints, float)
            if not self.kin.within_limits(q):
                return self._result(goal, "unreachable", "joint target outside the joint limits")
            candidates = [q]
        else:
            candidates = None
        collision, best = None, None
        for attempt in range(1 if candidates else self.config.ik_attempts):
            if candidates:
                q_goal = candidates[0]
            else:
                start = self.q if attempt == 0 else self.kin.random_configuration(self.rng)
                res = self.kin.ik(self._target(goal), goal.frame, start, rng=self.rng, restarts=4 if attempt == 0 else 1)
                if not res.ok:
                    best = res if best is None or res.position_error_m < best.position_error_m else best
                    continue
                q_goal = res.q
            contacts = self.collisions.contacts(q_goal)
            if contacts:
                collision = "goal posture collides: " + ", ".join(f"{c.a}~{c.b}" for c in contacts[:3])
                continue
            # straight in joint space, else via the tucked posture (arm folded back over the carriage)
            retreat = np.concatenate([[self.q[0]], self.kin.q_rest[1:]])
            for waypoints in ([self.q, q_goal], [self.q, retreat, q_goal]):
                try:
                    traj = planner.through(np.array(waypoints), self.config.dt_s)
                except TrajectoryError as exc:
                    return self._result(goal, "rejected", str(exc))
                hit = self.collisions.path_contacts(traj.positions[:: self.config.check_every])
                if hit is None:
                    return q_goal, traj
                i, contacts = hit
                collision = (f"path collides at t={i * self.config.check_every * self.config.dt_s:.2f} s:"
                             f" {contacts[0].a}~{contacts[0].b}")
        if collision is not None:
            return self._result(goal, "in_collision", collision)
        return self._result(goal, "unreachable", f"no IK solution (best: {best.position_error_m * 1000:.1f} mm,"
                            f" {np.degrees(best.rotation_error_rad):.2f} deg off)", q=best.q,
                            perr=best.position_error_m, rerr=best.rotation_error_rad)

    def _watch(self, msg: JointState) -> None:
        a = self.active
        t = msg.header.stamp_ns
        goal = a["goal"]
        q = np.array(msg.position)
        perr, rerr = self._errors(goal.frame, q, a["wanted"])
        if t >= a["end"] and perr <= self.config.position_tol_m and rerr <= self.config.rotation_tol_rad:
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

    def _result(self, goal: MoveGoal, status: str, detail: str = "", q=None, perr=None, rerr=None, duration=0.0) -> None:
        if status != "reached":
            self.log(f"goal {goal.goal_id!r}: {status}: {detail}", "warning")
        self.publish("result", MoveResult(header=Header(), goal_id=goal.goal_id, status=status, detail=detail,
                                          joints=[] if q is None else [float(v) for v in q],
                                          position_error_m=perr, rotation_error_rad=rerr, duration_s=duration))
