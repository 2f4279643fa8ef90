"""A GIF or MP4 of the shielded reproduction from a fixed camera, rendered headless.

MP4 goes through moviepy (the ``video`` extra, which also serves Gymnasium's
``RecordVideo``): ``pip install 'hri-envs[video]'``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.errors import InputError
from agents.progress import Progress, expected_end_s
from agents.rollout import EnvConfig, make_env, rollout

FRAME_PERIOD_S = 0.2  # one frame every 0.2 simulated seconds, played in real time
DEFAULT_DURATION_S = 20.0  # covers the first human encounter (t ~ 9-18 s)
FRAME_WIDTH, FRAME_HEIGHT = 400, 300
# Looking along +y from above the cell: x to the right, the stations and the human's start
# in view.
CAMERA_TARGET = (0.0, 1.5, 0.0)
CAMERA_DISTANCE = 16.5
CAMERA_YAW = 0.0
CAMERA_PITCH = -65.0
VIDEO_STEM = "reproduction"
FORMATS = ("gif", "mp4")
PALETTE_SIZE = 64
TEXT_XY = (6, 4)
TEXT_COLOR = (20, 20, 20)
TEXT_WARN_COLOR = (200, 30, 30)


@dataclass(frozen=True)
class RenderConfig:
    """Settings of ``hri render``.

    Attributes:
        out: output directory (must exist and be writable).
        duration_s: simulated seconds to film; None: until the task completes.
        seed: the env's reset seed.
        progress: draw a progress bar.
        format: "gif" or "mp4".
    """

    out: Path
    duration_s: float | None = DEFAULT_DURATION_S
    seed: int = 0
    progress: bool = True
    format: str = "gif"

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise InputError(f"format must be one of {FORMATS}, got {self.format!r}")


def _camera():
    from hri_envs.sim import CameraSpec

    return CameraSpec(
        target=CAMERA_TARGET, distance=CAMERA_DISTANCE, yaw=CAMERA_YAW, pitch=CAMERA_PITCH,
        width=FRAME_WIDTH, height=FRAME_HEIGHT,
    )


def annotate(frame: np.ndarray, text: str, warn: bool = False) -> np.ndarray:
    """Write ``text`` in the top-left corner of an RGB frame."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    ImageDraw.Draw(image).text(TEXT_XY, text, fill=TEXT_WARN_COLOR if warn else TEXT_COLOR)
    return np.asarray(image)


def require_video_writer(fmt: str) -> None:
    """InputError (one line, before any simulation) if ``fmt`` needs a missing package."""
    if fmt == "mp4":
        try:
            import moviepy  # noqa: F401
        except ImportError as exc:
            raise InputError(
                f"writing mp4 needs moviepy ({exc.name} is missing): "
                "pip install 'hri-envs[video]', or use --format gif"
            ) from exc


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> Path:
    """Write RGB ``frames`` as a GIF or an MP4 (by the suffix of ``path``)."""
    if path.suffix == ".mp4":
        from moviepy import ImageSequenceClip

        ImageSequenceClip(frames, fps=fps).write_videofile(
            str(path), codec="libx264", audio=False, logger=None
        )
    else:
        import imageio.v3 as iio

        iio.imwrite(path, np.stack(frames), duration=1000.0 / fps, loop=0,
                    palettesize=PALETTE_SIZE)
    return path


def render_video(config: RenderConfig) -> Path:
    """Film the shielded reproduction and write ``out/reproduction.<format>``; returns its path."""
    require_video_writer(config.format)
    from agents.policies import PaperController
    from agents.reproduce import CONTROL_HZ, SCENARIO_TIME_CAP_S

    env = make_env(
        EnvConfig(
            shielded=True, policy_hz=CONTROL_HZ, terminate_on_contact=False,
            max_episode_time=config.duration_s or SCENARIO_TIME_CAP_S,
            render_mode="rgb_array", camera=_camera(),
        )
    )
    every = max(1, round(FRAME_PERIOD_S * CONTROL_HZ))
    total = config.duration_s or env.unwrapped.core.trajectory.duration
    frames = []
    try:
        with Progress(total, "render", enabled=config.progress) as bar:
            for step in rollout(env, PaperController(), seed=config.seed):
                if step.index % every == 0 or step.done:
                    info = step.info
                    text = (
                        f"t = {info['t']:5.1f} s   F = {info['safety_field']:6.1f}"
                        f"   c_dot = {info['c_dot']:.2f}   shield: {info['shield']['status']}"
                    )
                    frames.append(annotate(env.render(), text, warn=info["c_dot"] < 1.0))
                t = step.info["t"]
                bar.update_to(t, None if config.duration_s else
                              expected_end_s(t, step.info["c"], total))
    finally:
        env.close()
    return write_video(config.out / f"{VIDEO_STEM}.{config.format}", frames,
                       fps=1.0 / FRAME_PERIOD_S)
