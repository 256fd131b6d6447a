"""Rollout videos: a trained policy's deterministic episodes, rendered to a GIF or an MP4.

GIFs need only Pillow (which matplotlib already brings); MP4s need the ``video`` extra
(``imageio`` with its ``imageio-ffmpeg`` encoder). The file is written beside its target and
renamed onto it, so an encoder failure leaves no half-written video.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import InvalidParameterError, MissingDependencyError
from .files import atomic_target
from .metrics import deterministic_policy, run_episode
from .registry import algorithm_spec

FORMATS = (".gif", ".mp4")


def check_video_path(path: str | Path) -> Path:
    """``path`` as a Path, if its format is one :func:`write_video` can encode (checked before any rollout)."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise InvalidParameterError(f"video {str(path)!r}: the file name must end in one of {FORMATS}")
    if path.suffix.lower() == ".mp4":
        _mp4_writer()
    return path


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float) -> Path:
    """Encode ``frames`` (H x W x 3 uint8, all one size) at ``fps`` frames per second into ``path``."""
    path = check_video_path(path)
    if not len(frames):
        raise InvalidParameterError(f"video {str(path)!r}: no frames to write")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] not in (3, 4):
        raise InvalidParameterError(f"video {str(path)!r}: frames must share one H x W x 3 shape, got {sorted(shapes)}")
    if not fps > 0:
        raise InvalidParameterError(f"video fps must be > 0, got {fps!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [np.ascontiguousarray(f[..., :3], dtype=np.uint8) for f in frames]
    with atomic_target(path, path.suffix) as tmp:
        if path.suffix.lower() == ".gif":
            from PIL import Image

            first, *rest = (Image.fromarray(f) for f in images)
            # GIF delays are whole hundredths of a second: 50 fps is the fastest that plays as written.
            first.save(tmp, format="GIF", save_all=True, append_images=rest, loop=0,
                       duration=max(20, round(1000.0 / fps)))
        else:
            with _mp4_writer()(tmp, fps=fps, codec="libx264", format="FFMPEG", macro_block_size=1) as writer:
                for f in images:
                    writer.append_data(f)
    return path


def record_video(model, config, path: str | Path, episodes: int = 1, seed: int | None = None) -> Path:
    """Render ``episodes`` deterministic episodes of ``model`` on the task of ``config`` into ``path``.

    The first episode is reset with ``seed`` (default: the config's evaluation seed), so the video
    shows the first episode that :func:`~roscom_opt.experiments.evaluation.evaluate_run` scores.
    """
    path = check_video_path(path)
    if int(episodes) < 1:
        raise InvalidParameterError(f"video episodes must be >= 1, got {episodes!r}")
    rendered = config.replace(env_kwargs={**config.env_kwargs, "render_mode": "rgb_array"})
    env = algorithm_spec(config.algo).make_env(rendered)
    act = deterministic_policy(model) or (lambda obs: model.predict(obs, deterministic=True)[0])
    frames: list[np.ndarray] = []

    def filmed(obs):
        frames.append(env.render())
        return act(obs)

    try:
        for k in range(int(episodes)):
            run_episode(env, filmed, config.gamma, seed=(config.evaluation_seed if seed is None else seed)
                        if k == 0 else None)
            frames.append(env.render())
        fps = env.metadata.get("render_fps") or 30
    finally:
        env.close()
    return write_video(frames, path, fps)


def _mp4_writer():
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the encoder imageio's FFMPEG format runs)
    except ImportError:
        raise MissingDependencyError("an .mp4 video needs imageio and imageio-ffmpeg: pip install 'roscom-opt[video]', "
                                     "or ask for a .gif, which needs nothing more") from None
    return imageio.get_writer
