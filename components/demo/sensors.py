"""Synthetic sensor load: RGB-D frames and joint states at the rates the real sim will produce.

Used by the recorder benchmark and the zero-drop test. Frames are drawn from a small seeded pool
and stamped with the sim clock, so the load is realistic in size and the run stays reproducible.
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from runtime.node import Node, NodeConfig
from schemas.header import Header
from schemas.sensors import JointState, RawImage

JOINTS = ["track", "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]


class FakeRgbd(Node):
    class Config(NodeConfig):
        rate_hz: float = Field(30.0, gt=0)
        width: int = Field(1280, ge=1)
        height: int = Field(720, ge=1)
        pool: int = Field(4, ge=1, description="distinct frames cycled through")

    outputs = {"color": RawImage, "depth": RawImage}
    timers = {"frame": 1 / 30}

    def setup(self) -> None:
        self.timers = {"frame": 1.0 / self.config.rate_hz}
        h, w = self.config.height, self.config.width
        self.colors = [self.rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(self.config.pool)]
        self.depths = [self.rng.uniform(0.3, 4.0, (h, w)).astype(np.float32) for _ in range(self.config.pool)]
        self.n = 0

    def on_frame(self) -> None:
        i = self.n % self.config.pool
        stamp = self.now()
        self.publish("color", RawImage.from_numpy(self.colors[i], "rgb8", Header(stamp_ns=stamp, frame_id="camera")))
        self.publish("depth", RawImage.from_numpy(self.depths[i], "32FC1", Header(stamp_ns=stamp, frame_id="camera")))
        self.n += 1


class FakeJoints(Node):
    class Config(NodeConfig):
        rate_hz: float = Field(100.0, gt=0)

    outputs = {"joint_states": JointState}
    timers = {"tick": 0.01}

    def setup(self) -> None:
        self.timers = {"tick": 1.0 / self.config.rate_hz}

    def on_tick(self) -> None:
        t = self.now_s()
        pos = [0.5 * np.sin(0.2 * t)] + [0.3 * np.sin(t + k) for k in range(6)]
        self.publish("joint_states", JointState(names=JOINTS, position=[float(p) for p in pos]))


class ImageThrottle(Node):
    """Forwards every ``every``-th image, like ROS's ``topic_tools throttle``. It never reads the
    pixels, so none are copied: each forwarded frame leaves in the shared-memory buffer it came in
    (see ``schemas.bulk``)."""

    class Config(NodeConfig):
        every: int = Field(2, ge=1)

    inputs = {"image": RawImage}
    outputs = {"image": RawImage}

    def setup(self) -> None:
        self.seen = 0

    def on_image(self, msg: RawImage) -> None:
        if self.seen % self.config.every == 0:
            self.publish("image", msg)
        self.seen += 1
