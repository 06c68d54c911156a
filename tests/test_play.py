"""play.py headless: a keyboard and a virtual gamepad driven by posted pygame events, pause,
restart, live filter cycling and the episode summaries; the drive recorded as a Minari dataset
(read back with minari: metadata, seeds, infos) and replayed as an operator, through
evaluate.py, with the recorded unfiltered drive reproduced exactly."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pygame = pytest.importorskip("pygame")
minari = pytest.importorskip("minari")
os.environ["SDL_VIDEODRIVER"] = "dummy"

import gymnasium as gym  # noqa: E402

import play  # noqa: E402
from agents import resolve_operator  # noqa: E402
from agents.drives import INFO_KEYS, drive_dataset_id, load_drive  # noqa: E402
from evaluation.episodes import run_episode  # noqa: E402


def _post(kind, **kw):
    pygame.event.post(pygame.event.Event(kind, **kw))


def _script(events):
    """A before_frame hook posting ``events[k]`` (a list of (type, attributes)) before frame k."""
    def hook(k):
        for kind, kw in events.get(k, ()):
            _post(kind, **kw)
    return hook


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    path = tmp_path_factory.mktemp("minari")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    yield path
    if old is None:
        os.environ.pop("MINARI_DATASETS_PATH", None)
    else:
        os.environ["MINARI_DATASETS_PATH"] = old


@pytest.fixture(scope="module")
def keyboard_drive(datasets):
    """3 s on Box-v0 unfiltered: right held, a pause, up held, a restart; recorded as 'kb'."""
    K = pygame
    events = {
        0: [(K.KEYDOWN, {"key": K.K_RIGHT})],
        5: [(K.KEYDOWN, {"key": K.K_SPACE})],
        8: [(K.KEYDOWN, {"key": K.K_SPACE})],
        20: [(K.KEYUP, {"key": K.K_RIGHT}), (K.KEYDOWN, {"key": K.K_w})],
        30: [(K.KEYDOWN, {"key": K.K_r})],
        40: [(K.KEYUP, {"key": K.K_w})],
    }
    lines: list[str] = []
    cfg = play.PlayConfig(env="Box-v0", filter="none", record="kb", seconds=3.0, seed=7, realtime=False)
    summaries = play.run(cfg, _script(events), out=lines.append)
    return summaries, lines


def test_keyboard_drive_pause_restart_and_summaries(keyboard_drive):
    summaries, lines = keyboard_drive
    assert [s.ended for s in summaries] == ["restarted", "--seconds reached"]
    assert [s.seed for s in summaries] == [7, 8]
    assert sum(s.steps for s in summaries) == 60  # 3 s of dt = 0.05: the paused frames did not step
    assert "paused" in lines and "resumed" in lines and "restart: seed 8" in lines
    assert all(s.interventions == 0 and s.controller_steps == 0 for s in summaries)  # unfiltered
    assert any(ln.startswith("episode seed 7 (restarted)") and "under the controller's authority" in ln for ln in lines)
    assert any("recorded 2 episode(s), 60 steps" in ln for ln in lines)


def test_recorded_drive_reads_back_with_minari(keyboard_drive):
    ds_id = drive_dataset_id("safeshare/Box-v0", "kb")
    assert ds_id == "safeshare/Box/kb-v0"
    ds = minari.load_dataset(ds_id)
    assert ds.total_episodes == 2 and ds.total_steps == 60
    meta = ds.storage.metadata["safeshare"]
    assert meta["env_id"] == "safeshare/Box-v0" and meta["filter"] == "none" and meta["device"] == "keyboard"
    assert meta["seed"] == 7 and meta["date"].startswith("20")
    seeds = [m["seed"] for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    assert seeds == [7, 8]
    ep = ds[0]
    assert set(INFO_KEYS) <= set(ep.infos)
    a = ep.actions
    # the stick model: right held from the first frame rises at 4/s (0.2 a step); paused frames add nothing
    np.testing.assert_allclose(a[:5, 0], [0.2, 0.4, 0.6, 0.8, 1.0], atol=1e-6)
    np.testing.assert_allclose(ep.infos["u_h"][1:], a, atol=1e-6)  # Box-v0: input_scale 1
    np.testing.assert_allclose(ep.infos["u_s"][1:], a, atol=1e-6)  # unfiltered: u_s = u_h
    assert np.all(ep.infos["authority"] == -1) and ep.truncations[-1]
    assert ep.observations.shape == (len(ep) + 1, 6)


def test_replay_reproduces_the_unfiltered_drive_exactly(keyboard_drive):
    drive = load_drive("safeshare/Box/kb-v0")
    env = gym.make("safeshare/Box-v0")
    op = resolve_operator("minari:safeshare/Box/kb-v0", env)
    ds = minari.load_dataset("safeshare/Box/kb-v0")
    for i, seed in enumerate(drive.seeds):
        ep = run_episode(env, op, seed, max_steps=len(drive.actions[i]), trace=True)
        pos = np.array(ep.trace.positions, dtype=np.float32)
        np.testing.assert_array_equal(pos, ds[i].observations[:, :2])
        np.testing.assert_array_equal(np.array(ep.trace.actions, dtype=np.float32), drive.actions[i])
    with pytest.raises(ValueError, match="has no episode of seed 3"):
        op.reset(seed=3)
    with pytest.raises(ValueError, match="recorded on safeshare/Box-v0"):
        resolve_operator("minari:safeshare/Box/kb-v0", gym.make("safeshare/Reach-v0"))


def test_evaluate_replays_the_drive_under_none_and_state(keyboard_drive, tmp_path, capsys):
    import evaluate

    out = tmp_path / "rep"
    rc = evaluate.main(["--env", "Box-v0", "--operator", "minari:safeshare/Box/kb-v0", "--filters", "none,state",
                        "--no-figures", "--quiet", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "metrics.json").read_text())
    recs = doc["records"] if isinstance(doc, dict) and "records" in doc else doc
    labels = sorted((r["operator"], r["filter"]) for r in recs)
    assert labels == [("minari:safeshare/Box/kb-v0", "none"), ("minari:safeshare/Box/kb-v0", "state")]
    assert all(r["episodes"] == 2 for r in recs)  # the drive's two seeds, paired under both filters
    with pytest.raises(SystemExit):
        evaluate.main(["--env", "Box-v0", "--operator", "minari:safeshare/Box/kb-v0", "--seed", "0", "--quiet",
                       "--out", str(tmp_path / "x")])
    assert "has no episode of seed(s) [0, 1" in capsys.readouterr().err


def test_filter_cycles_live_and_the_summary_lists_them(datasets):
    K = pygame
    lines: list[str] = []
    session = play.PlaySession(play.PlayConfig(env="Reach-v0", filter="state", seconds=0.5, realtime=False),
                               out=lines.append)
    assert session.base.input_law.name == "state"
    summaries = session.run(_script({2: [(K.KEYDOWN, {"key": K.K_f})], 3: [(K.KEYDOWN, {"key": K.K_LEFT})]}))
    assert len(summaries) == 1 and summaries[0].steps == 10
    used = summaries[0].filters
    assert used[0] == "state" and len(used) == 2 and f"filter: {used[1]}" in lines
    assert session.filters[0] == "state" and session.filters[-1] == "none"


def test_virtual_gamepad_drive_is_recorded(datasets):
    K = pygame
    events = {0: [(K.JOYAXISMOTION, {"joy": 0, "instance_id": 0, "axis": 0, "value": 1.0})],
              4: [(K.JOYAXISMOTION, {"joy": 0, "instance_id": 0, "axis": 1, "value": -0.55}),
                  (K.JOYAXISMOTION, {"joy": 0, "instance_id": 0, "axis": 0, "value": 0.05})]}
    lines: list[str] = []
    play.run(play.PlayConfig(env="Box-v0", filter="state", record="pad", seconds=0.4, device="gamepad",
                             realtime=False), _script(events), out=lines.append)
    ds = minari.load_dataset("safeshare/Box/pad-v0")
    assert ds.storage.metadata["safeshare"]["device"] == "gamepad"
    a = ds[0].actions
    np.testing.assert_allclose(a[:4], [[1.0, 0.0]] * 4)
    np.testing.assert_allclose(a[4:], [[0.0, 0.5]] * 4, atol=1e-6)  # dead zone 0.1, y flipped: p2 up
    assert np.all(ds[0].infos["filter_index"] == 0)


def test_play_refuses_bad_arguments(datasets):
    with pytest.raises(ValueError, match="--device must be"):
        play.PlaySession(play.PlayConfig(device="mouse"))
    with pytest.raises(ValueError, match="unknown env"):
        play.PlaySession(play.PlayConfig(env="Nope-v0"))
    with pytest.raises(ValueError, match="letters, digits and '_' only"):
        play.PlaySession(play.PlayConfig(record="my drive"))
    with pytest.raises(SystemExit):
        play.main(["--seconds", "-1"])
