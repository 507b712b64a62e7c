"""Locking the local model to the world: the site registration weighed against the robot's own pose.

CICP says where the local model sits in the stage-1 site model. Whether to move it there depends
on which is better known. The robot's believed poses are as good as its calibration (the
magnitudes the mission's ``robot:`` section states: track, joints, hand-eye): about a
millimetre. The site model is as good as its sensor: the Kinect's multipath makes the mockup's
inside corner 1-4 cm too far (bench/registration.py), which no registration can see from the
site model alone. So the two estimates of the correction, the prior (none, with the
calibration's spread) and CICP's (with the site model's), are fused as Gaussians, per
rotation and translation:

    applied = w * measured,   w = s_prior² / (s_prior² + s_site²)

A robot on a calibrated track keeps its own frame (w ~ 0.5 %); a mobile one whose pose is known to
centimetres (a large prior) moves onto the site model. ``lock = "site"`` applies CICP's transform
whole, ``"robot"`` (default) the fusion. Written here: the fusion is two lines of algebra.
"""
from __future__ import annotations

import numpy as np

from components.registration.icp import transform_of_twist, twist_about
from schemas.robot import RobotSpec

ARM_LEVER_M = 1.5  # joint-zero errors act through the arm's reach


def prior_sigma(spec: RobotSpec | None) -> tuple[float, float]:
    """(translation mm, rotation deg), 1 sigma per axis, of a believed sensor pose: the spread of
    the track's placement, the arm's joint origins and zeros (through its reach) and the hand-eye
    calibration, as the mission states them."""
    spec = spec or RobotSpec()
    joints = 6
    rot_deg = np.hypot(spec.hand_eye_error.rotation_deg, np.sqrt(joints) * spec.joint_offset_deg)
    trans = np.sqrt(spec.track_error_mm ** 2 + (joints + 2) * spec.link_offset_mm ** 2
                    + spec.hand_eye_error.translation_mm ** 2
                    + joints * (1e3 * ARM_LEVER_M * np.radians(spec.joint_offset_deg)) ** 2)
    return float(trans), float(rot_deg)


def fuse(measured: np.ndarray, centre: np.ndarray, prior_mm: float, prior_deg: float, site_mm: float,
         radius_m: float, lock: str = "robot") -> np.ndarray:
    """The correction to apply, given CICP's ``measured`` one (taken about ``centre``)."""
    if lock == "site":
        return measured
    xi = twist_about(measured, centre)
    site_deg = np.degrees(site_mm * 1e-3 / max(radius_m, 0.1))  # the site's error seen as a tilt across the model
    w_t = prior_mm ** 2 / (prior_mm ** 2 + site_mm ** 2)
    w_r = prior_deg ** 2 / (prior_deg ** 2 + site_deg ** 2)
    return transform_of_twist(np.concatenate([w_r * xi[:3], w_t * xi[3:]]), centre)

