"""train.py: tiny training runs in subprocesses (PPO, SAC, TD3), metrics, resume, reproducibility."""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents import resolve_operator

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["--no-progress-bar", "--torch-threads", "1"]


def _train(out, *args, timeout=120):
    cmd = [sys.executable, "train.py", "--out", str(out), *QUIET, *args]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    return res


def _ok(res):
    assert res.returncode == 0, res.stderr[-3000:]
    return res


def _rows(out):
    with (Path(out) / "training_metrics.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def _actions(model_path, n=100, seed=0):
    """Deterministic actions of a saved model over a fixed 100-step rollout."""
    env = gym.make("safeshare/Box-v0")
    model = resolve_operator(str(model_path), env)
    obs, _ = env.reset(seed=seed)
    acts = []
    for _ in range(n):
        a, _ = model.predict(obs, deterministic=True)
        acts.append(np.asarray(a))
        obs, *_ = env.step(a)
    return np.array(acts)


PPO_ARGS = ["--algo", "ppo", "--filter", "state", "--timesteps", "1024", "--n-steps", "256", "--seed", "7",
            "--checkpoint-freq", "512"]


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo_state")
    _ok(_train(out, *PPO_ARGS))
    return out


def test_help_lists_every_setting():
    res = _ok(subprocess.run([sys.executable, "train.py", "--help"], cwd=ROOT, capture_output=True, text=True))
    for flag in ["--env", "--algo", "--filter", "--timesteps", "--seed", "--out", "--n-envs", "--resume", "--n-steps"]:
        assert flag in res.stdout
    assert "output" in res.stdout and "td3" in res.stdout


def test_ppo_filtered_writes_outputs_and_no_training_violations(ppo_run):
    for name in ["model.zip", "config.json", "training_metrics.csv", "progress.csv"]:
        assert (ppo_run / name).is_file(), name
    rows = _rows(ppo_run)
    assert len(rows) == 5  # 1024 steps, 200-step episodes
    assert all(float(r["ep_cost"]) == 0.0 and int(r["ep_violations"]) == 0 for r in rows)
    assert float(rows[-1]["cumulative_cost"]) == 0.0
    assert int(rows[-1]["cumulative_interventions"]) > 0  # the filter did work
    cfg = json.loads((ppo_run / "config.json").read_text())
    assert cfg["settings"]["seed"] == 7 and cfg["settings"]["filter"] == "state"
    assert cfg["monitor_info_keywords"] == ["total_cost", "total_violations", "total_interventions"]
    assert cfg["versions"]["stable_baselines3"] and cfg["versions"]["torch"]
    assert cfg["summary"]["num_timesteps"] == 1024
    progress = (ppo_run / "progress.csv").read_text().splitlines()[0]
    assert "safety/cumulative_cost" in progress and "rollout/ep_return" in progress


def test_saved_model_loads_as_operator_and_acts(ppo_run):
    env = gym.make("safeshare/Box-v0", safety_filter="state")
    op = resolve_operator(str(ppo_run / "model.zip"), env)
    assert type(op).__name__ == "PPO"
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        a, _ = op.predict(obs, deterministic=True)
        assert env.action_space.shape == a.shape and np.all(np.isfinite(a))
        obs, *_ = env.step(a)


def test_same_seed_same_first_100_actions(ppo_run, tmp_path):
    _ok(_train(tmp_path, *PPO_ARGS))
    np.testing.assert_array_equal(_actions(ppo_run / "model.zip"), _actions(tmp_path / "model.zip"))
    ret_a = [r["ep_return"] for r in _rows(ppo_run)]
    ret_b = [r["ep_return"] for r in _rows(tmp_path)]
    assert ret_a == ret_b


def test_resume_continues_from_checkpoint(ppo_run, tmp_path):
    out = tmp_path / "resumed"
    shutil.copytree(ppo_run, out)
    _ok(_train(out, *PPO_ARGS[:-6], "--timesteps", "512", "--n-steps", "256", "--seed", "7", "--resume"))
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["resumed_from"].endswith("model_1024_steps.zip")
    assert cfg["summary"]["num_timesteps"] == 1536 and cfg["summary"]["trained_timesteps"] == 512
    assert len(cfg["previous_runs"]) == 1
    assert (out / "checkpoints" / "model_1536_steps.zip").is_file()
    rows = _rows(out)
    assert [int(r["episode"]) for r in rows] == list(range(1, len(rows) + 1)) and len(rows) >= 6
    assert int(rows[-1]["timesteps"]) > 1024


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_tiny_run_and_resume_with_replay_buffer(algo, tmp_path):
    args = ["--algo", algo, "--filter", "none", "--timesteps", "400", "--learning-starts", "300",
            "--buffer-size", "2000", "--batch-size", "64", "--checkpoint-freq", "400", "--seed", "1"]
    _ok(_train(tmp_path, *args))
    for name in ["model.zip", "config.json", "training_metrics.csv"]:
        assert (tmp_path / name).is_file(), name
    assert (tmp_path / "checkpoints" / "model_replay_buffer_400_steps.pkl").is_file()
    rows = _rows(tmp_path)
    assert len(rows) == 2 and "ep_interventions" in rows[0]
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["monitor_info_keywords"] == ["total_cost", "total_violations"]
    op = resolve_operator(str(tmp_path / "model.zip"), gym.make("safeshare/Box-v0"))
    assert type(op).__name__ == algo.upper()
    _ok(_train(tmp_path, *args[:4], "--timesteps", "200", "--learning-starts", "300", "--buffer-size", "2000",
               "--batch-size", "64", "--resume"))
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["summary"]["num_timesteps"] == 600
    assert cfg["replay_buffer_loaded"].endswith("model_replay_buffer_400_steps.pkl")


def test_bad_arguments_exit_with_clear_message(tmp_path):
    res = _train(tmp_path, "--timesteps", "0")
    assert res.returncode == 2 and "--timesteps must be >= 1" in res.stderr
    res = _train(tmp_path, "--resume", "--timesteps", "10")
    assert res.returncode == 2 and "no checkpoint" in res.stderr
    res = _train(tmp_path, "--filter", "output", "--timesteps", "10")
    if res.returncode != 0:  # the output filter may not be registered yet
        assert res.returncode == 2 and "output" in res.stderr


def test_batched_vector_env_training(tmp_path):
    """--n-envs 4 --batched: one SafeShare vector env behind SB3's VecEnv interface."""
    _ok(_train(tmp_path, "--algo", "ppo", "--filter", "state", "--timesteps", "1024", "--n-envs", "4", "--batched",
               "--n-steps", "128", "--seed", "3"))
    rows = _rows(tmp_path)
    assert len(rows) >= 4
    assert all(float(r["ep_cost"]) == 0.0 for r in rows)
    assert (tmp_path / "model.zip").is_file()
