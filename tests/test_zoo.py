"""The SB3 zoo: the shipped models load as operators ``sb3_*``, act, refuse a wrong env, and the
report's section compares training unfiltered with training behind the filter."""

from __future__ import annotations

import json
import shlex

import gymnasium as gym
import numpy as np
import pytest

import agents
from agents.sb3_zoo import ZOO, ZOO_DIR, ZooOperator, load_zoo_operator, zoo_model
from evaluation.metrics import EpisodeResult
from evaluation.report import write_report
from evaluation.runner import DEFAULT_OPERATORS, EvalConfig, evaluate
from evaluation.zoo import interventions_per_min, zoo_rows, zoo_section
from safeshare_env.training import TrainConfig, algo_kwargs
from safeshare_env.training.config import net_arch_layers

NAMES = sorted(ZOO)


def test_the_zoo_is_ppo_and_sac_trained_unfiltered_and_behind_state():
    assert NAMES == ["sb3_ppo_reach", "sb3_ppo_reach_state", "sb3_sac_reach", "sb3_sac_reach_state"]
    for name in NAMES:
        m = ZOO[name]
        assert name.startswith("sb3_") and name in agents.OPERATORS
        assert m.env_id == "safeshare/Reach-v0"
        assert m.train_filter == ("state" if name.endswith("_state") else None)
        assert m.algo == name.split("_")[1].upper()


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("filt", [None, "state"])
def test_each_zoo_operator_loads_and_acts_in_bounds(name, filt):
    env = gym.make("safeshare/Reach-v0", safety_filter=filt)
    op = agents.make_operator(name, env, seed=0)
    assert isinstance(op, ZooOperator) and op.spec is ZOO[name]
    op.reset(seed=0)
    obs, _ = env.reset(seed=3)
    actions = []
    for _ in range(20):
        a, state = op.predict(obs, deterministic=True)
        assert state is None
        assert a.dtype == np.float32 and a.shape == env.action_space.shape
        assert np.all(np.isfinite(a)) and np.all(a >= -1.0) and np.all(a <= 1.0)
        actions.append(a)
        obs, *_ = env.step(a)
    # deterministic: the same observation gives the same action; the policy reacts to the state
    again, _ = op.predict(obs, deterministic=True)
    assert np.array_equal(again, op.predict(obs, deterministic=True)[0])
    assert np.ptp(np.array(actions), axis=0).max() > 0.0
    # a batch of observations (a VecEnv's) gives a batch of actions
    batch, _ = op.predict(np.stack([obs, obs]), deterministic=True)
    assert batch.shape == (2, *env.action_space.shape) and np.allclose(batch[0], again, atol=1e-6)
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_shipped_files_are_small_and_the_config_records_the_command(name):
    m = ZOO[name]
    assert m.directory.parent == ZOO_DIR
    assert m.model_path.is_file() and m.model_path.stat().st_size < 400_000
    assert not (m.directory / "checkpoints").exists()
    cfg = m.config()
    settings = cfg["settings"]
    assert settings["env"] == m.env_id
    assert settings["algo"] == m.algo.lower()
    assert settings["filter"] == (m.train_filter or "none")
    assert cfg["algo_class"] == m.algo
    command = cfg["command"]
    assert command[0].endswith("train.py")
    assert command[command.index("--algo") + 1] == m.algo.lower()
    assert command[command.index("--filter") + 1] == (m.train_filter or "none")
    assert int(command[command.index("--timesteps") + 1]) == settings["timesteps"]
    assert settings["timesteps"] <= cfg["summary"]["num_timesteps"] < settings["timesteps"] + 2048  # PPO: whole rollouts
    # the README lists the exact command that made the model
    readme = (ZOO_DIR / "README.md").read_text()
    assert "python " + shlex.join(command) in readme
    assert f"`{name}`" in readme


@pytest.mark.parametrize("name", ["sb3_ppo_reach", "sb3_sac_reach_state"])
def test_a_wrong_env_is_refused_with_a_clear_message(name):
    env = gym.make("safeshare/Obstacle-v0")
    with pytest.raises(ValueError, match=r"trained on safeshare/Reach-v0 \(observation space Box\(6,\)\).*"
                                         r"Obstacle-v0.*Box\(8,\)"):
        agents.make_operator(name, env)
    env.close()


def test_spaces_are_checked_by_shape_and_action_bounds():
    # another divergence limit changes the observation bounds only: the model still fits
    env = gym.make("safeshare/Reach-v0", divergence_limit=1e3)
    op = agents.make_operator("sb3_ppo_reach", env)
    assert op.predict(env.reset(seed=0)[0])[0].shape == (2,)
    env.close()
    env = gym.wrappers.RescaleAction(gym.make("safeshare/Reach-v0"), np.full(2, -2.0, np.float32), np.full(2, 2.0, np.float32))
    with pytest.raises(ValueError, match=r"action space Box\(2,\)"):
        agents.make_operator("sb3_ppo_reach", env)
    env.close()


def test_bad_names_and_envs_raise():
    env = gym.make("safeshare/Reach-v0")
    with pytest.raises(ValueError, match="unknown zoo model 'sb3_nope'.*sb3_ppo_reach"):
        load_zoo_operator("sb3_nope", env)
    with pytest.raises(TypeError, match="zoo model name must be a str"):
        zoo_model(3)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="env must be a Gymnasium env"):
        load_zoo_operator("sb3_ppo_reach", None)
    env.close()


def test_the_default_report_evaluates_the_zoo_on_box():
    assert set(NAMES) <= set(DEFAULT_OPERATORS["safeshare/Reach-v0"])
    assert not set(NAMES) & set(DEFAULT_OPERATORS["safeshare/Obstacle-v0"])
    assert set(NAMES) <= set(EvalConfig().operators["safeshare/Reach-v0"])


def _episode(safety_filter, events, intervened, dt=0.05):
    steps = len(intervened)
    return EpisodeResult(
        env_id="safeshare/Reach-v0", operator="x", safety_filter=safety_filter, seed=0, episode=0, dt=dt,
        n_inner=10, positions=np.zeros((steps + 1, 2)), violations=np.zeros(steps, dtype=np.int64),
        intervened=np.asarray(intervened, dtype=bool), margins=np.ones(steps), intrusion=np.zeros(steps),
        rewards=np.zeros(steps), tracking_errors=np.zeros(0), final_success=False,
        controller_inner_steps=None, events=events, compute_s=0.0,
    )


def test_interventions_per_min_counts_engagements():
    flags = [False] * 1200
    flags[10:20] = [True] * 10
    flags[100:101] = [True]
    # 1200 steps of 0.05 s = 1 minute; the log has 3 engagements, the flags 2 rising edges
    log = [(0.5, "engage", 0), (1.0, "release", 0), (5.0, "engage", 1), (5.1, "release", 1), (7.0, "engage", 0)]
    assert interventions_per_min(_episode("state", log, flags)) == 3.0
    assert interventions_per_min(_episode("cbf", None, flags)) == 2.0
    assert interventions_per_min(_episode(None, [], [False] * 1200)) == 0.0
    assert interventions_per_min(_episode("state", [], [False] * 600)) == 0.0


def test_zoo_section_in_a_tiny_report(tmp_path):
    cfg = EvalConfig(envs=["safeshare/Reach-v0"], operators={"safeshare/Reach-v0": ["goal_reacher", "sb3_ppo_reach"]},
                     filters=[None, "state"], episodes=1, progress=False)
    ev = evaluate(cfg)
    rows = zoo_rows(ev, "safeshare/Reach-v0")
    assert [(r["trained"], r["deployed"]) for r in rows] == [("none", "none"), ("none", "state")]
    recs = {(r["operator"], r["filter"]): r for r in ev.records}
    for r in rows:
        rec = recs[("sb3_ppo_reach", r["deployed"])]
        assert r["algorithm"] == "PPO" and r["return_mean"] == rec["return_mean"]
        assert r["violating_inner_steps"] == rec["violating_inner_steps"]
        assert r["intrusiveness_mean"] == rec["intrusiveness_mean"]
    assert rows[0]["interventions_per_min_mean"] is None
    assert rows[1]["interventions_per_min_mean"] >= 0.0 and rows[1]["violating_inner_steps"] == 0
    (ep,) = [r for r in ev.results if r.operator == "sb3_ppo_reach" and r.safety_filter == "state"]
    assert rows[1]["interventions_per_min_mean"] == interventions_per_min(ep)
    report = write_report(tmp_path, ev, command="test", figures=False).read_text()
    assert "## Learned operators: trained unfiltered vs trained behind the filter" in report
    assert "| PPO | none | none |" in report and "| PPO | none | state |" in report
    with pytest.raises(TypeError, match="ev must be an Evaluation"):
        zoo_rows(ev.records, "safeshare/Reach-v0")  # type: ignore[arg-type]
    assert report.index("## Learned operators") < report.index("## Metrics")
    json.loads((tmp_path / "metrics.json").read_text())  # the rest of the report is still written


def test_the_four_deployments_of_a_pair():
    ops = ["sb3_sac_reach_state", "sb3_sac_reach"]
    cfg = EvalConfig(envs=["safeshare/Reach-v0"], operators={"safeshare/Reach-v0": ops},
                     filters=["state", None], episodes=1, progress=False)
    rows = zoo_rows(evaluate(cfg), "safeshare/Reach-v0")
    assert [(r["operator"], r["trained"], r["deployed"]) for r in rows] == [
        ("sb3_sac_reach", "none", "none"), ("sb3_sac_reach", "none", "state"),
        ("sb3_sac_reach_state", "state", "state"), ("sb3_sac_reach_state", "state", "none"),
    ]
    assert all(r["algorithm"] == "SAC" for r in rows)
    assert [r["interventions_per_min_mean"] is None for r in rows] == [True, False, False, True]
    assert rows[1]["violating_inner_steps"] == rows[2]["violating_inner_steps"] == 0


def test_no_zoo_section_without_zoo_operators(tmp_path):
    cfg = EvalConfig(envs=["safeshare/Reach-v0"], operators={"safeshare/Reach-v0": ["goal_reacher"]},
                     filters=[None, "state"], episodes=1, progress=False)
    assert zoo_section(evaluate(cfg)) == []


def test_training_settings_of_the_zoo():
    assert net_arch_layers("") is None
    assert net_arch_layers("64,64") == [64, 64]
    for bad in ("64,", "a", "0,4", "-3"):
        with pytest.raises(ValueError, match="--net-arch must be comma-separated positive layer sizes"):
            TrainConfig.from_settings(net_arch=bad)
    kw = algo_kwargs(TrainConfig.from_settings(algo="sac", net_arch="64,64"))
    assert kw["policy_kwargs"] == {"net_arch": [64, 64]}
    assert "policy_kwargs" not in algo_kwargs(TrainConfig.from_settings(algo="ppo"))
    with pytest.raises(TypeError, match="normalize_reward must be bool"):
        TrainConfig.from_settings(normalize_reward="yes")


def test_a_tiny_run_with_net_arch_and_reward_normalisation(tmp_path):
    from safeshare_env.training import read_training_metrics, train

    summary = train(algo="ppo", filter="state", timesteps=256, n_steps=128, net_arch="16", normalize_reward=True,
                    checkpoint_freq=256, progress_bar=False, out=str(tmp_path))
    op = agents.load_operator(summary["model"])
    assert [m.out_features for m in op.policy.mlp_extractor.policy_net if hasattr(m, "out_features")] == [16]
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["settings"]["normalize_reward"] is True and cfg["algo_kwargs"]["policy_kwargs"] == {"net_arch": [16]}
    # the metrics keep the raw returns (-||p - g|| summed over 200 steps), not the normalised ones
    returns = read_training_metrics(tmp_path / "training_metrics.csv")["ep_return"]
    assert len(returns) == 1 and returns[0] < -20.0
