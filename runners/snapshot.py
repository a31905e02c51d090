"""Render a PNG of the PyBullet scene, headless (TinyRenderer in DIRECT mode).

    python -m runners.snapshot [--out docs/scene.png] [--width 1200] [--height 800]

The arm is shown at waypoint 5 (in front of the shelf slot) holding nothing, the payload in
its bin, the shelf board and the crossbar behind it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def render(out: Path, width: int = 1200, height: int = 800) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pybullet as p

    from admitsim.backends.pybullet_backend import PyBulletBackend
    from admitsim.backends.pybullet_backend import PyBulletConf
    from admitsim.config import PayloadConf, TaskConf

    task = TaskConf()
    with PyBulletBackend(PyBulletConf(), PayloadConf(), task) as b:
        b.reset(0)
        target = np.asarray(task.waypoints[4], float)
        for _ in range(1500):  # drive to waypoint 5 (3 s)
            v = np.zeros(6)
            v[:3] = np.clip(4.0 * (target - b.read().tcp_pose[:3]), -0.25, 0.25)
            b.command(v)
        cid = b.client_id
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[0.35, -0.15, 0.25], distance=1.5, yaw=-35, pitch=-20, roll=0,
            upAxisIndex=2, physicsClientId=cid,
        )
        proj = p.computeProjectionMatrixFOV(60, width / height, 0.05, 5.0, physicsClientId=cid)
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view, proj, renderer=p.ER_TINY_RENDERER,
            lightDirection=[1.0, -0.6, 2.0], shadow=1, physicsClientId=cid,
        )
    img = np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))[:, :, :3]
    out.parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(out, img)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runners.snapshot", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/scene.png"))
    ap.add_argument("--width", type=int, default=1200)
    ap.add_argument("--height", type=int, default=800)
    args = ap.parse_args(argv)
    print(render(args.out, args.width, args.height))
    return 0


if __name__ == "__main__":
    sys.exit(main())
