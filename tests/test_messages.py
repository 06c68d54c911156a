"""Messages a user meets: a wrong-env model, a bad filter keyword, each reported once."""

import json
import shutil
from pathlib import Path

import gymnasium as gym
import pytest

import agents
from agents.sb3_loader import config_algo

ROOT = Path(__file__).resolve().parents[1]
ZOO = ROOT / "agents" / "zoo" / "sb3_sac_reach"


def _run_dir(tmp_path: Path, algo: str | None) -> Path:
    """A run directory as train.py writes it: model.zip (the zoo's SAC model) and config.json."""
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(ZOO / "model.zip", run / "model.zip")
    if algo is not None:
        (run / "config.json").write_text(json.dumps({"algo_class": algo}))
    return run


def test_a_wrong_env_model_is_refused_once_with_the_algorithm_of_its_config(tmp_path):
    run = _run_dir(tmp_path, "SAC")
    assert config_algo(run / "model.zip") == "SAC"
    (run / "checkpoints").mkdir()
    shutil.copy(run / "model.zip", run / "checkpoints" / "model_100_steps.zip")
    assert config_algo(run / "checkpoints" / "model_100_steps.zip") == "SAC"  # the run's config
    env = gym.make("safeshare/Obstacle-v0")  # 8 observations; the model was trained on 6
    with pytest.raises(ValueError) as err:
        agents.load_operator(run / "model.zip", env=env)
    msg = str(err.value)
    assert "as an SB3 SAC model (its config.json says SAC)" in msg and "Observation spaces do not match" in msg
    assert msg.count("do not match") == 1 and "PPO" not in msg and "tried" not in msg
    assert agents.load_operator(run / "model.zip", env=gym.make("safeshare/Reach-v0")).__class__.__name__ == "SAC"


def test_the_config_comes_before_the_zip_and_the_zip_before_trying_all(tmp_path):
    run = _run_dir(tmp_path, "PPO")  # a config that says PPO: PPO alone is tried, and named
    with pytest.raises(ValueError, match=r"as an SB3 PPO model \(its config.json says PPO\)"):
        agents.load_operator(run / "model.zip")
    (run / "config.json").write_text("{not json")  # unreadable: the zip's own hyperparameters say SAC
    assert config_algo(run / "model.zip") is None
    with pytest.raises(ValueError, match=r"as an SB3 SAC model \(the zip's hyperparameters say SAC\).*do not match"):
        agents.load_operator(run / "model.zip", env=gym.make("safeshare/Obstacle-v0"))


def test_a_bad_filter_keyword_is_reported_once():
    from inprocess import run_main

    res = run_main("evaluate", ["--env", "Box-v0", "--operator", "wall_pusher", "--filters", "none", "state[bogus=1]",
                                "--episodes", "1", "--quiet", "--out", "/nonexistent/never"])
    assert res.returncode == 2 and "unknown keyword(s) ['bogus']" in res.stderr
    assert res.stderr.count("bogus") == 3, res.stderr  # the spec, its kwargs, the filter's message: once each
    assert "environment creator" not in res.stderr
