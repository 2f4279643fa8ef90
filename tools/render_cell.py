"""Render the work cell headless and save it as ``docs/figures/cell.png``.

The picture shows the scene at reset (t = 0): the three robots around the first
load at PS1, the station markers (PS1, PS2, DS, BS1, BS2) and the human standing at
its start. It uses PyBullet's TinyRenderer (no display needed).

Usage (from the repository root)::

    python tools/render_cell.py                      # docs/figures/cell.png
    python tools/render_cell.py --output cell.png --width 1280 --height 960
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))  # run from a checkout without `pip install -e .`

import matplotlib.image  # noqa: E402
import numpy as np  # noqa: E402

from hri_envs.sim import CameraSpec  # noqa: E402
from hri_envs.transport_env import CooperativeTransportEnv  # noqa: E402

DEFAULT_OUTPUT = REPO_ROOT / "docs" / "figures" / "cell.png"
# From behind the robots at PS1 (north-west of the cell) across the cell: the formation
# around the load in the foreground, the human at its start and every station beyond.
CELL_CAMERA = CameraSpec(
    target=(-1.5, 2.0, 0.0), distance=14.5, yaw=200.0, pitch=-45.0, fov_deg=52.0,
    width=640, height=480,
)


def render_cell(camera: CameraSpec = CELL_CAMERA) -> np.ndarray:
    """The cell at reset as an RGB image (H, W, 3) uint8."""
    env = CooperativeTransportEnv(render_mode="rgb_array", camera=camera)
    try:
        env.reset(seed=0)
        return env.render()
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument("--width", type=int, default=CELL_CAMERA.width)
    parser.add_argument("--height", type=int, default=CELL_CAMERA.height)
    args = parser.parse_args(argv)
    image = render_cell(replace(CELL_CAMERA, width=args.width, height=args.height))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(args.output, image)
    print(f"wrote {args.output} ({image.shape[1]}x{image.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
