"""Time-optimal, jerk-limited joint trajectories with Ruckig, segment by segment.

Ruckig plans from a state (position, velocity, acceleration) to a target state under per-joint
velocity, acceleration and jerk limits; its intermediate-waypoint mode needs Ruckig's cloud
service, so a path through waypoints is planned as consecutive rest-to-rest segments. Trajectories
are sampled at the sim's control rate into arrays the sim can execute.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory


@dataclass(frozen=True)
class Limits:
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def for_robot(cls, velocity: np.ndarray, lower: np.ndarray, upper: np.ndarray, speed_scale: float = 0.5,
                  accel_time_s: float = 0.4, jerk_time_s: float = 0.2) -> "Limits":
        """Limits from the URDF's joint speeds: reach ``speed_scale`` of top speed in ``accel_time_s``."""
        v = np.asarray(velocity, float) * speed_scale
        a = v / accel_time_s
        return cls(v, a, a / jerk_time_s, np.asarray(lower, float), np.asarray(upper, float))


@dataclass
class SampledTrajectory:
    times: np.ndarray  # (n,) seconds from the start, last = duration
    positions: np.ndarray  # (n, dof)
    velocities: np.ndarray
    accelerations: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])


class TrajectoryError(ValueError):
    pass


class Planner:
    def __init__(self, limits: Limits):
        self.limits = limits
        self.dof = len(limits.velocity)
        self._otg = Ruckig(self.dof)

    def segment(self, q0, q1, v0=None, a0=None) -> Trajectory:
        lim = self.limits
        q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
        for name, q in (("start", q0), ("target", q1)):
            bad = np.nonzero((q < lim.lower - 1e-9) | (q > lim.upper + 1e-9))[0]
            if len(bad):
                raise TrajectoryError(f"{name} outside joint limits at joint index {bad.tolist()}")
        inp = InputParameter(self.dof)
        inp.current_position = q0.tolist()
        inp.current_velocity = (np.zeros(self.dof) if v0 is None else np.asarray(v0, float)).tolist()
        inp.current_acceleration = (np.zeros(self.dof) if a0 is None else np.asarray(a0, float)).tolist()
        inp.target_position = q1.tolist()
        inp.target_velocity = [0.0] * self.dof
        inp.target_acceleration = [0.0] * self.dof
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = (lim.velocity.tolist(), lim.acceleration.tolist(),
                                                               lim.jerk.tolist())
        traj = Trajectory(self.dof)
        result = self._otg.calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"Ruckig could not plan the segment: {result}")
        return traj

    def through(self, waypoints: np.ndarray, dt: float) -> SampledTrajectory:
        """Rest-to-rest segments through ``waypoints`` (k, dof), sampled every ``dt`` seconds."""
        waypoints = np.asarray(waypoints, float)
        parts, offset = [], 0.0
        for q0, q1 in zip(waypoints[:-1], waypoints[1:]):
            traj = self.segment(q0, q1)
            parts.append((offset, traj))
            offset += traj.duration
        n = max(2, int(np.ceil(offset / dt)) + 1)
        times = np.minimum(np.arange(n) * dt, offset)
        times[-1] = offset
        pos, vel, acc = (np.zeros((n, self.dof)) for _ in range(3))
        k = 0
        for i, t in enumerate(times):
            while k + 1 < len(parts) and t > parts[k][0] + parts[k][1].duration:
                k += 1
            start, traj = parts[k]
            p, v, a = traj.at_time(min(max(t - start, 0.0), traj.duration))
            pos[i], vel[i], acc[i] = p, v, a
        return SampledTrajectory(times, pos, vel, acc)
