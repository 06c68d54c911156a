"""train.py / safeshare_env.training: tiny training runs (PPO, SAC, TD3), metrics, curves, resume, reproducibility."""

import contextlib
import csv
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from agents import resolve_operator
from safeshare_env.filters import FILTERS
from safeshare_env.filters.baselines import EXTRA_FILTERS
from safeshare_env.training import (
    CURVE_COLUMNS,
    build_parser,
    filter_choices,
    format_summary,
    plot_training_curves,
    progress_bar_available,
    read_training_metrics,
    train,
)
from safeshare_env.training import run as training_run

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["--no-progress-bar", "--torch-threads", "1"]


def _train(out, *args):
    """train.py's ``main`` on these arguments in this process (what the script runs, without the
    2-3 s of importing torch and SB3 again per run): its exit status, stdout and stderr.
    ``test_help_lists_every_setting`` and the cbf run take the script itself through a subprocess."""
    from safeshare_env.training import main

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            code = main(["--out", str(out), *QUIET, *args])
        except SystemExit as exc:  # argparse's own errors
            code = exc.code
    return SimpleNamespace(returncode=code, stdout=stdout.getvalue(), stderr=stderr.getvalue())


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


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _assert_curves(out, n_episodes):
    """training_curves.png is a real PNG of three panels' size; its data has one row per episode."""
    png = Path(out) / "training_curves.png"
    assert png.read_bytes()[:8] == PNG_MAGIC
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] >= 600 and img.shape[1] >= 600 and img.std() > 0.01  # drawn, not blank
    data = read_training_metrics(Path(out) / "training_metrics.csv")
    assert set(CURVE_COLUMNS) <= set(data)
    assert len(data["timesteps"]) == n_episodes and np.all(np.diff(data["timesteps"]) > 0)


def test_ppo_filtered_writes_outputs_and_no_training_violations(ppo_run):
    for name in ["model.zip", "config.json", "training_metrics.csv", "training_curves.png", "progress.csv"]:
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
    _assert_curves(ppo_run, 5)
    s = cfg["summary"]
    assert s["training_curves"].endswith("training_curves.png") and s["final_episodes"] == 5
    assert s["final_mean_return"] == pytest.approx(np.mean([float(r["ep_return"]) for r in rows]))
    assert s["final_mean_cost"] == 0.0 and s["final_mean_interventions"] > 0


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


# SAC in the default suite; TD3 (the same replay-buffer path, another algorithm) under -m slow
@pytest.mark.parametrize("algo", ["sac", pytest.param("td3", marks=pytest.mark.slow)])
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
    code, err = res.returncode, res.stderr
    assert code == 2 and "--timesteps must be >= 1" in err
    res = _train(tmp_path, "--resume", "--timesteps", "10")
    code, err = res.returncode, res.stderr
    assert code == 2 and "no checkpoint" in err
    res = _train(tmp_path, "--n-steps", "1", "--timesteps", "10")
    code, err = res.returncode, res.stderr
    assert code == 2 and "--n-steps must be >= 2" in err
    res = _train(tmp_path, "--env", "safeshare/Nope-v0", "--timesteps", "10")
    code, err = res.returncode, res.stderr
    assert code == 2 and "not a registered Gymnasium id" in err and "safeshare/Box-v0" in err


def test_batched_vector_env_training(tmp_path):
    """--n-envs 4 --batched: one SafeShare vector env behind SB3's VecEnv interface."""
    _ok(_train(tmp_path, "--algo", "ppo", "--filter", "state", "--timesteps", "1024", "--n-envs", "4", "--batched",
               "--n-steps", "128", "--seed", "3"))
    rows = _rows(tmp_path)
    assert len(rows) >= 4
    assert all(float(r["ep_cost"]) == 0.0 for r in rows)
    assert (tmp_path / "model.zip").is_file()


# -- every registered filter --------------------------------------------------------------------
def test_filter_choices_are_the_registry():
    assert filter_choices() == ("none", *sorted(FILTERS))
    assert {"state", "output", "cbf", "projection"} <= set(filter_choices())
    action = next(a for a in build_parser()._actions if a.dest == "filter")
    assert action.choices is None  # a spec NAME[key=value,...] is not a choice: validated by the config
    assert all(name in action.help for name in filter_choices()) and "NAME[key=value,...]" in action.help


def test_filter_spec_and_filter_kwargs_reach_the_filter(tmp_path):
    """--filter "state[release=predictive]" and --filter-kwargs, as evaluate.py takes them: the envs
    trained on are built with them (config.json records the name and the merged kwargs)."""
    from safeshare_env.training import TrainConfig
    from safeshare_env.training.run import make_env

    cfg = TrainConfig(filter="state[release=predictive]", filter_kwargs='{"eps": 0.05}')
    cfg.validate()
    assert cfg.filter_spec() == ("state", {"release": "predictive", "eps": 0.05}) and cfg.filter_name == "state"
    assert TrainConfig().filter_spec() == (None, None) and TrainConfig().filter_name == "none"
    for batched in (False, True):
        venv = make_env(TrainConfig.from_settings(cfg, batched=batched, n_envs=2))
        law = venv.venv.venv.law if batched else venv.envs[0].get_wrapper_attr("law")
        assert law.release == "predictive" and float(law.eps) == 0.05
        venv.close()
    summary = train(cfg, timesteps=128, n_steps=64, checkpoint_freq=128, out=str(tmp_path), progress_bar=False)
    doc = json.loads((tmp_path / "config.json").read_text())
    assert doc["settings"]["filter"] == "state[release=predictive]" and doc["filter_name"] == "state"
    assert doc["filter_kwargs"] == {"release": "predictive", "eps": 0.05}
    assert doc["monitor_info_keywords"][-1] == "total_interventions" and summary["trained_timesteps"] == 128


@pytest.mark.parametrize("args, expected", [
    (["--filter", "state[release=bogus]"], "--filter 'state[release=bogus]'"),
    (["--filter", "state[nope=1]"], "nope"),
    (["--filter", "state[eps=0.04", ], "ending with ']'"),
    (["--filter", "none", "--filter-kwargs", '{"eps": 0.04}'], "unfiltered"),
    (["--filter", "state[eps=0.04]", "--filter-kwargs", '{"eps": 0.05}'], "both set ['eps']"),
    (["--filter-kwargs", "[1, 2]", "--filter", "state"], "--filter-kwargs must be a JSON object"),
    (["--filter-kwargs", "{eps: 1}", "--filter", "state"], "--filter-kwargs must be a JSON object"),
])
def test_bad_filter_specs_are_refused_once_by_name(tmp_path, args, expected):
    res = _train(tmp_path / "x", *args, "--timesteps", "10")
    assert res.returncode == 2 and expected in res.stderr, res.stderr
    assert res.stderr.count("error:") == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "x").exists()


def test_a_filter_registered_later_is_accepted(monkeypatch):
    monkeypatch.setitem(FILTERS, "my_filter", FILTERS["state"])
    assert "my_filter" in filter_choices()
    assert build_parser().parse_args(["--filter", "my_filter"]).filter == "my_filter"


def test_filter_cbf_tiny_run_with_progress_bar_and_summary(tmp_path):
    """train.py --filter cbf: no training violation, the curves, the bar (rich installed), the summary."""
    cmd = [sys.executable, "train.py", "--out", str(tmp_path), "--filter", "cbf", "--timesteps", "400",
           "--n-steps", "200", "--batch-size", "50", "--checkpoint-freq", "400", "--seed", "2"]
    res = _ok(subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120))
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["settings"]["filter"] == "cbf"
    assert cfg["monitor_info_keywords"] == ["total_cost", "total_violations", "total_interventions"]
    rows = _rows(tmp_path)
    assert len(rows) == 2 and all(float(r["ep_cost"]) == 0.0 for r in rows)
    _assert_curves(tmp_path, 2)
    bar_ok, why_not = progress_bar_available()
    assert cfg["progress_bar"] is bar_ok
    if bar_ok:
        assert "400/400" in res.stdout  # SB3's rich bar (on stdout), finished
    else:
        assert why_not in res.stderr
    assert "trained 400 steps of PPO on safeshare/Box-v0 (filter: cbf)" in res.stdout
    assert "steps/s" in res.stdout and "mean return" in res.stdout and "training_curves.png" in res.stdout
    assert str(tmp_path) in res.stdout


def test_unknown_filter_is_refused_with_the_registered_names(tmp_path):
    res = _train(tmp_path / "x", "--filter", "bogus", "--timesteps", "10")
    assert res.returncode == 2 and "bogus" in res.stderr
    assert all(name in res.stderr for name in filter_choices())
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match=r"unknown filter.*expected names among \['none', 'cbf'"):
        train(filter="bogus", out=str(tmp_path / "y"))
    with pytest.raises(TypeError, match="unknown training setting.*'filters'.*expected some of"):
        train(filters="cbf", out=str(tmp_path / "y"))
    with pytest.raises(TypeError, match="timesteps must be int, got str"):
        train(timesteps="100", out=str(tmp_path / "y"))
    with pytest.raises(TypeError, match="config must be a TrainConfig"):
        train({"filter": "cbf"})
    assert not (tmp_path / "y").exists()


# -- the package API, the progress note, the curves ---------------------------------------------
def test_train_in_process_without_rich_says_so(tmp_path, monkeypatch, capsys):
    """train(...) from Python; with rich missing, one clear line on stderr instead of a silent no-bar."""
    real = training_run._installed
    monkeypatch.setattr(training_run, "_installed", lambda *n: "rich" not in n and real(*n))
    ok, why_not = progress_bar_available()
    assert not ok and "rich" in why_not and "pip install rich" in why_not and "\n" not in why_not
    summary = train(filter="projection", timesteps=256, n_steps=128, checkpoint_freq=256, out=str(tmp_path),
                    torch_threads=1)
    err = capsys.readouterr().err
    assert why_not in err
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["progress_bar"] is False and cfg["settings"]["progress_bar"] is True
    assert summary["trained_timesteps"] == 256 and summary["episodes"] == 1
    assert summary["steps_per_second"] > 0 and summary["wall_seconds"] >= summary["train_seconds"]
    _assert_curves(tmp_path, 1)
    text = format_summary(summary)
    assert "trained 256 steps" in text and "last 1 of 1 episodes" in text and str(tmp_path) in text


def test_curves_without_episodes_and_bad_input(tmp_path):
    csv_path = tmp_path / "m.csv"
    csv_path.write_text("episode,timesteps,ep_return,ep_cost,ep_interventions\n")
    png = plot_training_curves(csv_path, tmp_path / "c.png", title="empty")
    assert png.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError, match="window must be an int >= 1"):
        plot_training_curves(csv_path, tmp_path / "c.png", window=0)
    (tmp_path / "bad.csv").write_text("episode,timesteps,ep_return\n1,200,-3.0\n")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['ep_cost', 'ep_interventions'\]"):
        plot_training_curves(tmp_path / "bad.csv", tmp_path / "c.png")


# -- rl_zoo3's hyperparameter file (checked where PyYAML / rl_zoo3 are installed) ---------------
def test_rl_zoo3_hyperparams_make_the_monitored_env():
    """One entry per registered id; a filtered id carries its filter (no env_kwargs: rl_zoo3 would
    not pass them to its evaluation env), and Monitor's keywords are in every step's info."""
    yaml = pytest.importorskip("yaml")
    conf = yaml.safe_load((ROOT / "hyperparams" / "ppo.yml").read_text())
    assert set(conf) == {k for k in gym.registry if k.startswith("safeshare/")}
    for env_id, hp in conf.items():
        assert hp["policy"] == "MlpPolicy" and hp["n_timesteps"] > 0 and "env_kwargs" not in hp
        keywords = eval(hp["monitor_kwargs"])["info_keywords"]  # rl_zoo3 evals this string too
        filtered = "fixed_filter" in gym.spec(env_id).kwargs
        assert keywords == ("total_cost", "total_violations") + (("total_interventions",) if filtered else ())
        if gym.spec(env_id).kwargs.get("fixed_filter") in EXTRA_FILTERS:
            continue  # built in tests/test_hj.py: its HJ solve takes a minute the first time
        env = gym.make(env_id)
        env.reset(seed=0)
        *_, info = env.step(env.action_space.sample())
        assert all(k in info for k in keywords), (env_id, keywords)
        env.close()


def _zoo(tmp_path, env_id, *extra):
    pytest.importorskip("rl_zoo3")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", env_id,
           "--gym-packages", "safeshare_env", "--conf-file", "hyperparams/ppo.yml", "--num-threads", "1",
           "--device", "cpu", "--seed", "0", "-f", str(tmp_path), "-n", "400",
           "--hyperparams", "n_steps:200", "batch_size:50", *extra]
    return _ok(subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180))


def test_rl_zoo3_trains_and_evaluates_behind_the_filter(tmp_path):
    """The README's command (a filtered id), with rl_zoo3's evaluation on: the evaluation env is
    behind the same filter (its Monitor finds total_interventions; no KeyError at the first one)."""
    _zoo(tmp_path, "safeshare/Box-state-v0", "--eval-freq", "200", "--eval-episodes", "1")
    (run,) = tmp_path.glob("ppo/safeshare-Box-state-v0_*")
    lines = (run / "0.monitor.csv").read_text().splitlines()
    assert lines[1] == "r,l,t,total_cost,total_violations,total_interventions" and len(lines) == 4
    assert all(float(line.split(",")[3]) == 0.0 for line in lines[2:])  # behind `state`: no cost
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [200, 400] and evaluations["results"].shape == (2, 1)


@pytest.mark.slow
def test_rl_zoo3_trains_unfiltered_and_with_filter_kwargs(tmp_path):
    """The base id (unfiltered, no total_interventions), and a filtered id with --env-kwargs filter_kwargs."""
    _zoo(tmp_path / "a", "safeshare/Obstacle-v0", "--eval-freq", "200", "--eval-episodes", "1")
    (monitor,) = (tmp_path / "a").glob("ppo/safeshare-Obstacle-v0_*/0.monitor.csv")
    assert monitor.read_text().splitlines()[1] == "r,l,t,total_cost,total_violations"
    _zoo(tmp_path / "b", "safeshare/Reach-state-v0", "--eval-freq", "200", "--eval-episodes", "1",
         "--env-kwargs", "filter_kwargs:dict(eps=0.05)")
    (monitor,) = (tmp_path / "b").glob("ppo/safeshare-Reach-state-v0_*/0.monitor.csv")
    assert monitor.read_text().splitlines()[1].endswith("total_interventions")
