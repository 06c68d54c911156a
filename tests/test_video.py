"""Gymnasium's RecordVideo on a SafeShare env (the ``.[video]`` extra: moviepy; skipped without it)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest


def test_record_video_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy", reason='moviepy is not installed (pip install -e ".[video]")')
    env = gym.make("safeshare/Box-state-v0", render_mode="rgb_array", max_episode_steps=20)
    folder = tmp_path / "videos"  # a new folder (RecordVideo warns when it overwrites one)
    env = gym.wrappers.RecordVideo(env, str(folder), episode_trigger=lambda episode: True, name_prefix="box")
    env.reset(seed=0)
    done = False
    while not done:
        *_, terminated, truncated, _ = env.step(np.array([1.0, 0.5], dtype=np.float32))
        done = terminated or truncated
    env.close()
    (video,) = folder.glob("box-episode-0.mp4")
    assert video.stat().st_size > 1000 and video.read_bytes()[4:8] == b"ftyp"  # an MP4 container
