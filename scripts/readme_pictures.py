"""The README's pictures: the mockup and the robot rendered from the sim, and one inspection frame.

    .venv/bin/python scripts/readme_pictures.py [RUN_FOLDER]   # frame from a sweep recording if given
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from components.arm.kinematics import Kinematics  # noqa: E402
from components.scene.generator import generate  # noqa: E402
from components.sim.pictures import Snapshot  # noqa: E402
from components.sweep.node import look_at_face  # noqa: E402
from runtime.mission import parse_mission  # noqa: E402

OUT = REPO / "docs" / "images"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    sweep = REPO / "missions" / "sweep.yaml"  # the scene of every mission at seed 7; look_at_face is the sweep's
    mission = parse_mission(sweep.read_text(), str(sweep))
    scene = generate(mission.scene, mission.seed)
    kin = Kinematics()
    import pinocchio as pin

    face = scene.face("wall_a")
    pos, rot = look_at_face(face, 0.9, 1.1, 0.5)
    q = kin.ik(pin.SE3(rot, pos), "d415_optical", rng=np.random.default_rng(0)).q
    snap = Snapshot(scene, Path("/tmp/qam-readme"))
    snap.pose_robot(q)
    overview = snap.render(eye=(0.4, -2.6, 2.6), target=(2.9, 1.0, 0.9))
    cv2.imwrite(str(OUT / "sim_overview.png"), cv2.cvtColor(overview, cv2.COLOR_RGB2BGR))
    snap.close()
    if len(sys.argv) > 1:
        from runtime.recording import Recording
        from schemas.sensors import RawImage

        with Recording(Path(sys.argv[1])) as rec:
            frames = [RawImage.codec().decode(m.data) for m in rec.messages(topics=["sim/d415_color"])]
        # the most telling frame: the most edges (cracks, stains and screws have many, a shadow few)
        def edges(a):
            return int((cv2.Canny(cv2.GaussianBlur(cv2.cvtColor(a, cv2.COLOR_RGB2GRAY), (5, 5), 0), 30, 90) > 0).sum())

        frame = max((f.to_numpy() for f in frames), key=edges)
        cv2.imwrite(str(OUT / "inspection_frame.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
