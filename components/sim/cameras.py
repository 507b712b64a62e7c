"""The cameras of the sensor kit: their datasheet models, and the units of one run.

A :class:`CameraModel` is the datasheet: resolution, field of view, range, and the factory's
radial-tangential (OpenCV ``plumb_bob``: k1, k2, p1, p2, k3) distortion. A :class:`CameraUnit` is
the physical camera on this run's robot: its true intrinsics and distortion differ slightly from
what its factory calibration publishes (as real ones do), it is rendered through its *true* lens
(each pixel's ray is the true undistortion of that pixel), and it publishes the *factory*
calibration. Sources of the numbers:

- Kinect V2 IR camera, 512x424, 70.6 x 60 deg: factory intrinsics of a unit as read by
  libfreenect2 (fx = fy = 365.456, cx 254.878, cy 205.395, k1 0.0905474, k2 -0.26819,
  k3 0.0950862, p1 = p2 = 0); another unit calibrated by a user gave fx 362.3, k1 0.098,
  k2 -0.282, k3 0.106 (libfreenect2 issue #670), so unit-to-unit spread is of a few percent.
- RealSense D415 colour, 1280x720, 69.4 x 42.5 deg: Intel's SDK reports the colour distortion as
  (inverse) Brown-Conrady and, for D415 units, usually all zeros; the D455's colour stream reports
  [-0.057, 0.068, 0.0004, 0.0007, -0.022] (realsense-ros #1580, librealsense #9551). We give the
  D415 half of the D455's lens distortion, published as measured.
- Factory calibration error (published minus true): no vendor publishes it; assumed at the level
  of a good chessboard calibration: focal length 0.2 %, principal point 0.5 px (full
  resolution), distortion k1 0.002, k2 0.003, p 0.0002, k3 0.002 (1 sigma): a pixel or two at
  the image corners, a fraction of a pixel in the middle.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

CALIBRATION_SIGMA = {"focal": 0.002, "principal_px": 0.5, "k1": 0.002, "k2": 0.003, "p": 0.0002, "k3": 0.002}


@dataclass(frozen=True)
class CameraModel:
    name: str
    frame: str  # optical frame in the URDF
    width: int
    height: int
    hfov_deg: float
    vfov_deg: float
    min_m: float
    max_m: float
    color: bool
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def K(self) -> np.ndarray:
        """The principal point at the image's centre in OpenCV's pixel convention (pixel (col, row)'s
        centre at coordinates (col, row), so the centre is at ((w - 1) / 2, (h - 1) / 2)): the one a
        calibration states K in and every OpenCV call (Hough, cornerSubPix, undistortPoints) reads
        pixels by."""
        fx = self.width / 2 / np.tan(np.radians(self.hfov_deg) / 2)
        fy = self.height / 2 / np.tan(np.radians(self.vfov_deg) / 2)
        return np.array([[fx, 0, (self.width - 1) / 2], [0, fy, (self.height - 1) / 2], [0, 0, 1.0]])

    def scaled(self, factor: float) -> "CameraModel":
        return CameraModel(self.name, self.frame, int(round(self.width * factor)), int(round(self.height * factor)),
                           self.hfov_deg, self.vfov_deg, self.min_m, self.max_m, self.color, self.distortion)


KINECT = CameraModel("kinect", "kinect_optical", 512, 424, 70.6, 60.0, 0.5, 4.5, color=False,
                     distortion=(0.0905474, -0.26819, 0.0, 0.0, 0.0950862))
D415 = CameraModel("d415", "d415_optical", 1280, 720, 69.4, 42.5, 0.3, 10.0, color=True,
                   distortion=(-0.0285, 0.034, 0.0002, 0.00035, -0.011))


def pixel_rays(K: np.ndarray, D, width: int, height: int) -> np.ndarray:
    """(h, w, 3) camera-frame ray of every pixel centre through a lens (K, D): z = 1, so a ray's
    hit distance is the pixel's z-depth. Pixel (col, row)'s centre is at image coordinates (col,
    row), OpenCV's convention (``CameraModel.K``). (The sim once cast through col + 0.5 with the
    detectors reading OpenCV's: every feature they lifted was half a pixel, 0.4 mm on the wall at
    the close scan's standoff, off.)"""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2).astype(np.float64)
    D = np.asarray(D, float)
    if np.any(D):
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        xy = cv2.undistortPoints(pts, K, D, None, None, criteria=criteria).reshape(height, width, 2)
    else:
        xy = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=-1)
    return np.concatenate([xy, np.ones((height, width, 1))], axis=-1)


@dataclass
class CameraUnit:
    """One physical camera: rendered through its true lens, described by its factory calibration."""

    model: CameraModel
    true_K: np.ndarray
    true_D: np.ndarray
    published_K: np.ndarray
    published_D: np.ndarray
    rays: np.ndarray = field(repr=False)  # (h, w, 3), camera frame, z = 1

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def frame(self) -> str:
        return self.model.frame

    @property
    def width(self) -> int:
        return self.model.width

    @property
    def height(self) -> int:
        return self.model.height

    @classmethod
    def build(cls, model: CameraModel, rng: np.random.Generator | None, full_width: int | None = None) -> "CameraUnit":
        """A unit of ``model``; ``rng`` None = a perfect calibration (published = true)."""
        published_K, published_D = model.K(), np.array(model.distortion, float)
        true_K, true_D = published_K.copy(), published_D.copy()
        if rng is not None:
            s = CALIBRATION_SIGMA
            px = model.width / (full_width or model.width)  # the principal point error is in full-res pixels
            true_K[0, 0] *= 1 + rng.normal(0, s["focal"])
            true_K[1, 1] *= 1 + rng.normal(0, s["focal"])
            true_K[0, 2] += rng.normal(0, s["principal_px"]) * px
            true_K[1, 2] += rng.normal(0, s["principal_px"]) * px
            true_D += rng.normal(0, 1, 5) * np.array([s["k1"], s["k2"], s["p"], s["p"], s["k3"]])
        return cls(model, true_K, true_D, published_K, published_D,
                   pixel_rays(true_K, true_D, model.width, model.height))
