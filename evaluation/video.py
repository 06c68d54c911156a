"""Videos for reports: ``evaluate.py --video N`` films the first N episodes of every (env, operator,
filter) of an evaluation.

Each film is the report's episode run again (the same job: env, operator, filter, kwargs and
seed, and the env is deterministic given them) in an env made with ``render_mode="rgb_array"``:
the frame of :mod:`safeshare_env.frame` (the plane, the trail, both inputs as arrows, who has
authority, the time and the legend) after the reset and after every step, at the env's rate
(``1 / dt`` frames per second). It is written as MP4 when moviepy is importable (the
``.[video]`` extra), else as a GIF with Pillow, to ``DIR/videos/<env>_<operator>_<filter>_ep<k>.<ext>``
(``env`` without ``safeshare/``; characters other than letters, digits, ``.``, ``-`` and ``_`` in
the labels become ``_``). A frame takes a few tens of milliseconds to draw: a 200-step episode
is about five seconds; with ``--max-steps`` the episodes are shorter.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import agents

from .metrics import filter_label
from .runner import EvalConfig, Job, make_jobs, parse_filter_spec

__all__ = ["VIDEO_DIR", "video_format", "video_jobs", "video_name", "film", "write_video", "write_videos"]

#: the videos' folder under the report's directory
VIDEO_DIR = "videos"


def video_format() -> str:
    """``"mp4"`` if moviepy is importable (``pip install -e ".[video]"``), else ``"gif"`` (Pillow)."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        return "gif"
    return "mp4"


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("_")


def video_name(job: Job, ext: str) -> str:
    """``<env>_<operator>_<filter>_ep<k>.<ext>`` of ``job`` (``Box-v0_wall_pusher_state_ep0.gif``)."""
    env = job.env_id.removeprefix("safeshare/")
    op = agents.operator_label(job.operator)
    return f"{_slug(env)}_{_slug(op)}_{_slug(filter_label(job.safety_filter))}_ep{job.episode}.{ext}"


def video_jobs(config: EvalConfig, n: int) -> list[Job]:
    """The jobs of ``config`` to film: the first ``min(n, config.episodes)`` episodes of every
    (env, operator, requested filter), in report order.

    Raises:
        TypeError: ``n`` is not an int.
        ValueError: ``n < 0``.
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
        raise TypeError(f"the number of videos must be an int, got {type(n).__name__}")
    if n < 0:
        raise ValueError(f"--video N needs N >= 0 episodes per (env, operator, filter), got {n}")
    unfiltered = None in config.filters  # make_jobs always runs the unfiltered arm; film it only if asked
    return [j for j in make_jobs(config) if j.episode < n and (j.safety_filter is not None or unfiltered)]


def film(job: Job) -> tuple[list[NDArray[np.uint8]], float]:
    """The frames of ``job``'s episode (the reset's and one per step) and its frames per second."""
    name = None if job.safety_filter is None else parse_filter_spec(job.safety_filter)[0]
    env = gym.make(job.env_id, safety_filter=name, filter_kwargs=dict(job.filter_kwargs) or None,
                   render_mode="rgb_array", **dict(job.env_kwargs))
    try:
        op = agents.resolve_operator(job.operator, env, seed=job.seed)
        obs, _ = env.reset(seed=job.seed)  # as evaluation.episodes.run_episodes: the env, then the operator
        if hasattr(op, "reset"):
            op.reset(seed=job.seed)
        frames = [np.asarray(env.render())]
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(op.predict(obs, deterministic=True)[0])
            frames.append(np.asarray(env.render()))
            done = bool(terminated or truncated)
        return frames, 1.0 / float(env.unwrapped.dt)
    finally:
        env.close()


def write_video(frames: Sequence[NDArray[np.uint8]], path: Path, fps: float) -> Path:
    """Write ``frames`` (``(H, W, 3)`` uint8) to ``path``: MP4 with moviepy, GIF with Pillow (by suffix).

    Raises:
        ValueError: no frames, frames not ``(H, W, 3)`` uint8 of one size, ``fps <= 0``, or a suffix
            other than ``.mp4`` and ``.gif``.
    """
    if not frames:
        raise ValueError("a video needs at least one frame")
    shape = np.shape(frames[0])
    if len(shape) != 3 or shape[2] != 3 or any(np.shape(f) != shape or np.asarray(f).dtype != np.uint8 for f in frames):
        raise ValueError(f"frames must be (H, W, 3) uint8 arrays of one size; the first is {shape}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".mp4":
        try:
            from moviepy import ImageSequenceClip  # moviepy >= 2
        except ImportError:  # moviepy 1
            from moviepy.editor import ImageSequenceClip
        ImageSequenceClip([np.asarray(f) for f in frames], fps=fps).write_videofile(str(path), logger=None, audio=False)
    elif path.suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(np.asarray(f)) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    else:
        raise ValueError(f"a video is .mp4 or .gif, got {path.name!r}")
    return path


def write_videos(config: EvalConfig, n: int, out: Path, ext: str | None = None) -> list[Path]:
    """Film :func:`video_jobs` of ``config`` into ``out/videos``; the files written, in report order.

    Args:
        config: the evaluation (its envs, operators, filters, seeds and env kwargs).
        n: episodes per (env, operator, filter); 0 writes nothing.
        out: the report's directory.
        ext: ``"mp4"`` or ``"gif"`` (default :func:`video_format`).

    Raises:
        TypeError, ValueError: a bad ``n`` (:func:`video_jobs`) or ``ext``.
    """
    ext = video_format() if ext is None else ext
    if ext not in ("mp4", "gif"):
        raise ValueError(f"ext must be 'mp4' or 'gif', got {ext!r}")
    paths = []
    for job in video_jobs(config, n):
        frames, fps = film(job)
        paths.append(write_video(frames, Path(out) / VIDEO_DIR / video_name(job, ext), fps))
    return paths
