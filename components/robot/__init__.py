"""The robot model: a project-owned URDF (ABB IRB 4600-60/2.05 on a 5.8 m track, sensor kit on the flange)."""
from pathlib import Path

URDF = Path(__file__).resolve().parent / "qam_arm.urdf"
JOINTS = ("track", "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
SENSOR_FRAMES = {"kinect": "kinect_optical", "d415": "d415_optical", "lrf_0": "lrf_0", "lrf_1": "lrf_1",
                 "lrf_2": "lrf_2", "laser_cross": "laser_cross"}
