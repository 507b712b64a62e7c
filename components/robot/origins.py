"""The robot model's error model: small errors of its URDF joint origins, and what they do to a frame.

A calibrated industrial arm on a track differs from its model by a fraction of a millimetre and
a few thousandths of a degree at every joint origin, by its track's placement, and by each sensor
mount's hand-eye calibration (``schemas.robot.RobotSpec`` states the sizes). The simulator draws
such errors to make the *real* robot; the registrar estimates them back from what the sensors see
(``components.registration.calibration``). Both describe them here, the one way:

- ``OriginErrors``: per URDF joint, a translation (added to the origin's ``xyz``, in the parent's
  frame) and a rotation vector (after the origin's ``rpy``, in the joint's own frame);
- ``with_origin_errors``: the URDF text with them applied;
- ``Corrected``: for estimated errors, how a frame's believed pose is corrected at given joints;
- ``OriginParameters``: the errors that move one frame (the joints on its chain), each with its
  1-sigma size from the spec, and ``twists``: how each moves the frame at given joint readings
  (the numeric Jacobian of the frame's world pose; numeric because it uses exactly the
  perturbation ``with_origin_errors`` applies).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from components.robot import URDF
from schemas.registration import RobotCalibration
from schemas.robot import RobotSpec

ARM_JOINTS = ("carriage_to_base", "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "link_6_to_tool0")
TRACK_JOINT = "world_to_track"
SENSOR_MOUNTS = ("kinect_to_optical", "d415_to_optical", "kit_to_lrf_0", "kit_to_lrf_1", "kit_to_lrf_2",
                 "kit_to_laser_cross")
MOUNT_OF = {"kinect_optical": "kinect_to_optical", "d415_optical": "d415_to_optical", "lrf_0": "kit_to_lrf_0",
            "lrf_1": "kit_to_lrf_1", "lrf_2": "kit_to_lrf_2", "laser_cross": "kit_to_laser_cross"}


@dataclass(frozen=True)
class OriginErrors:
    """Per URDF joint: (translation error m, rotation error as a rotation vector rad)."""

    origins: dict[str, tuple[np.ndarray, np.ndarray]]

    def is_zero(self) -> bool:
        return all(not np.any(d) and not np.any(r) for d, r in self.origins.values())


def _floats(text: str | None) -> np.ndarray:
    return np.array([float(v) for v in (text or "0 0 0").split()])


def with_origin_errors(errors: OriginErrors) -> str:
    """The robot model's URDF text with ``errors`` applied to its joint origins."""
    tree = ET.parse(URDF)
    joints = {j.get("name"): j for j in tree.getroot().iter("joint")}
    for name, (dxyz, drot) in errors.origins.items():
        joint = joints[name]
        origin = joint.find("origin")
        if origin is None:
            origin = ET.SubElement(joint, "origin")
        xyz, rpy = _floats(origin.get("xyz")), _floats(origin.get("rpy"))
        R = Rotation.from_euler("xyz", rpy) * Rotation.from_rotvec(drot)  # the error, in the joint's own frame
        origin.set("xyz", " ".join(f"{v:.12g}" for v in xyz + np.asarray(dxyz, float)))
        origin.set("rpy", " ".join(f"{v:.12g}" for v in R.as_euler("xyz")))
    return ET.tostring(tree.getroot(), encoding="unicode")


def world_twist(moved: np.ndarray, base: np.ndarray) -> np.ndarray:
    """(v, w): the small world-frame motion taking pose ``base`` to ``moved`` (x -> x + w x x + v)."""
    D = moved @ np.linalg.inv(base)
    return np.concatenate([D[:3, 3], pin.log3(D[:3, :3])])


class Corrected:
    """A frame's pose as the robot model with ``errors`` gives it, against the plain model's."""

    def __init__(self, errors: OriginErrors, frame: str):
        from components.arm.kinematics import Kinematics

        self.frame = frame
        self._believed = Kinematics()
        self._calibrated = Kinematics(xml=with_origin_errors(errors))

    @classmethod
    def of(cls, calibration: RobotCalibration) -> "Corrected":
        """A published self-calibration (its estimated origin errors, its frame)."""
        return cls(OriginErrors({o.joint: (np.array(o.translation_mm) / 1000, np.radians(o.rotation_deg))
                                 for o in calibration.origins}), calibration.frame)

    def correction(self, joints) -> np.ndarray:
        """World transform: believed -> calibrated pose of the frame at these joint readings."""
        q = np.asarray(joints, float)
        return self._calibrated.fk(q, self.frame).homogeneous @ np.linalg.inv(self._believed.fk(q, self.frame).homogeneous)


@dataclass(frozen=True)
class OriginParameters:
    """The origin errors that move ``frame``, in a fixed order: the track's placement (translation),
    every arm joint's origin (translation, rotation), the sensor's mount (translation, rotation)."""

    frame: str
    names: tuple[tuple[str, str, int], ...]  # (joint, "t" | "r", axis)
    sigma: np.ndarray  # 1 sigma of each, from the spec (m, rad)

    @classmethod
    def of(cls, spec: RobotSpec, frame: str = "d415_optical") -> "OriginParameters":
        names, sigma = [], []
        for a in range(3):
            names.append((TRACK_JOINT, "t", a))
            sigma.append(spec.track_error_mm / 1000)
        for j in ARM_JOINTS:
            for kind, s in (("t", spec.link_offset_mm / 1000), ("r", np.radians(spec.joint_offset_deg))):
                for a in range(3):
                    names.append((j, kind, a))
                    sigma.append(s)
        mount = MOUNT_OF[frame]
        he = spec.hand_eye_error
        for kind, s in (("t", he.translation_mm / 1000), ("r", np.radians(he.rotation_deg))):
            for a in range(3):
                names.append((mount, kind, a))
                sigma.append(s)
        keep = np.array(sigma) > 0  # an error the spec says is absent is not estimated
        return cls(frame, tuple(n for n, k in zip(names, keep) if k), np.array(sigma)[keep])

    def errors(self, theta: np.ndarray) -> OriginErrors:
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for (joint, kind, axis), value in zip(self.names, np.asarray(theta, float)):
            d, r = out.setdefault(joint, (np.zeros(3), np.zeros(3)))
            (d if kind == "t" else r)[axis] += value
        return OriginErrors(out)

    def twists(self, joints: list[np.ndarray], step: float = 1e-6) -> np.ndarray:
        """(n readings, 6, parameters): d(v, w) of the frame's world pose per unit of each error."""
        from components.arm.kinematics import Kinematics

        def poses(kin) -> list[np.ndarray]:
            return [kin.fk(q, self.frame).homogeneous for q in joints]

        base = poses(Kinematics())
        out = np.zeros((len(joints), 6, len(self.names)))
        for k in range(len(self.names)):
            theta = np.zeros(len(self.names))
            theta[k] = step
            moved = poses(Kinematics(xml=with_origin_errors(self.errors(theta))))
            for i, (m, b) in enumerate(zip(moved, base)):
                out[i, :, k] = world_twist(m, b) / step
        return out
