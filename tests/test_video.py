"""Videos: Gymnasium's RecordVideo on a SafeShare env (the ``.[video]`` extra: moviepy; skipped without it), and
``evaluate.py --video N`` (evaluation.video: MP4 with moviepy, else GIF with Pillow)."""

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


def _gif_frames(path):
    from PIL import Image

    with Image.open(path) as im:
        return im.n_frames, im.size


def test_evaluate_video_films_each_filter(tmp_path, monkeypatch, capsys):
    """``evaluate.py --video 1`` on 8-step episodes: one GIF per (env, operator, filter), the reset's
    frame and one per step, of the env's rgb_array size, named in report.md."""
    import evaluate
    from evaluation import video

    monkeypatch.setattr(video, "video_format", lambda: "gif")  # the GIF path, with or without moviepy
    out = tmp_path / "film"
    rc = evaluate.main(["--env", "Box-v0", "--operator", "wall_pusher", "--filters", "none,state", "--episodes", "2",
                        "--max-steps", "8", "--video", "1", "--workers", "1", "--no-figures", "--quiet", "--out", str(out)])
    assert rc == 0
    env = gym.make("safeshare/Box-v0", render_mode="rgb_array")
    env.reset(seed=0)
    h, w, _ = env.render().shape
    names = sorted(p.name for p in (out / "videos").iterdir())
    assert names == ["Box-v0_wall_pusher_none_ep0.gif", "Box-v0_wall_pusher_state_ep0.gif"]  # N=1 of 2 episodes
    for name in names:
        assert _gif_frames(out / "videos" / name) == (9, (w, h))  # the reset and 8 steps
    report = (out / "report.md").read_text()
    assert "## Videos" in report and all(f"(videos/{n})" in report for n in names)
    assert "2 video(s)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        evaluate.main(["--env", "Box-v0", "--operator", "wall_pusher", "--video", "-1", "--quiet",
                       "--out", str(tmp_path / "x")])
    assert "--video N needs N >= 0" in capsys.readouterr().err


def test_video_refuses_bad_input(tmp_path):
    from evaluation.runner import EvalConfig
    from evaluation.video import video_jobs, write_video

    config = EvalConfig(envs=["safeshare/Box-v0"], operators={"safeshare/Box-v0": ["wall_pusher"]},
                        filters=["state"], episodes=3, progress=False)
    with pytest.raises(ValueError, match="N >= 0"):
        video_jobs(config, -1)
    with pytest.raises(TypeError, match="must be an int"):
        video_jobs(config, 1.5)
    assert video_jobs(config, 0) == [] and len(video_jobs(config, 5)) == 3  # state only, at most the episodes
    frame = np.zeros((4, 6, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="at least one frame"):
        write_video([], tmp_path / "a.gif", 20)
    with pytest.raises(ValueError, match="one size"):
        write_video([frame, frame[:2]], tmp_path / "a.gif", 20)
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        write_video([frame], tmp_path / "a.avi", 20)
    assert _gif_frames(write_video([frame, frame + 1, frame + 2], tmp_path / "a.gif", 20)) == (3, (6, 4))


def test_write_video_mp4_with_moviepy(tmp_path):
    pytest.importorskip("moviepy", reason='moviepy is not installed (pip install -e ".[video]")')
    from evaluation.video import write_video

    frames = [np.full((64, 96, 3), 10 * k, dtype=np.uint8) for k in range(10)]
    path = write_video(frames, tmp_path / "v.mp4", 20)
    assert path.stat().st_size > 500 and path.read_bytes()[4:8] == b"ftyp"
