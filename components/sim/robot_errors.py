"""The real robot is not its model: calibration errors, drawn once per run, and encoder noise.

The robot model (``components/robot/qam_arm.urdf``) is what every node plans and reasons with.
The simulated *real* robot differs from it the way a calibrated industrial arm on a track does
(magnitudes from the mission's ``robot:`` section; sources in the README):

- the track is installed a little off its nominal place (``track_error_mm`` per axis);
- every arm joint's origin is off by a fraction of a millimetre and its axis by a few thousandths
  of a degree (``link_offset_mm``, ``joint_offset_deg``): together about 1 mm absolute accuracy at
  the flange, of the order ABB states for calibrated arms;
- every sensor mount differs from the hand-eye calibration (``hand_eye_error``);
- joint readings carry encoder noise.

The simulator renders and collides with the real robot (:func:`real_urdf`); what it tells the nodes
is the encoders' reading, and the poses the model gives for it (the robot's *belief*).
"""
from __future__ import annotations

import zlib

import numpy as np

from components.robot import JOINTS
from components.robot.origins import (ARM_JOINTS, SENSOR_MOUNTS, TRACK_JOINT, OriginErrors,  # noqa: F401
                                      with_origin_errors)
from schemas.robot import RobotSpec

RobotErrors = OriginErrors  # the simulator's name for them: the real robot's draw


def draw_errors(spec: RobotSpec, seed: int) -> OriginErrors:
    """The run's calibration errors, from the mission seed (its own stream: independent of the
    order of anything else the simulator draws)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(b"robot calibration")]))
    out = {}
    out[TRACK_JOINT] = (rng.normal(0, spec.track_error_mm / 1000, 3), np.zeros(3))
    rot = np.radians(spec.joint_offset_deg)
    for j in ARM_JOINTS:
        out[j] = (rng.normal(0, spec.link_offset_mm / 1000, 3), rng.normal(0, rot, 3))
    he = spec.hand_eye_error
    for j in SENSOR_MOUNTS:
        out[j] = (rng.normal(0, he.translation_mm / 1000, 3), rng.normal(0, np.radians(he.rotation_deg), 3))
    return OriginErrors(out)


def real_urdf(errors: OriginErrors) -> str:
    """The robot model with the errors applied to its joint origins: the robot as it really is."""
    return with_origin_errors(errors)


class Encoders:
    """Joint readings: the real positions plus noise, from the simulator's own noise stream."""

    def __init__(self, spec: RobotSpec, seed: int):
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(b"joint encoders")]))
        self.sigma = np.array([spec.track_encoder_noise_mm / 1000] + [spec.encoder_noise_rad] * (len(JOINTS) - 1))

    def read(self, q_real: np.ndarray) -> np.ndarray:
        if not np.any(self.sigma):
            return np.asarray(q_real, float).copy()
        return np.asarray(q_real, float) + self.rng.normal(0.0, 1.0, len(self.sigma)) * self.sigma
