"""The RL red team (``evaluate.py redteam``): the attack reward, the CLI's outputs, input checks.

(tests/test_redteam.py is about the replayed counterexamples of the sampled law, not this.)
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import safeshare_env  # noqa: F401
from evaluation.metrics import aggregate
from evaluation.redteam import ATTACKER_DEFINITIONS, AttackReward, RedTeamConfig
from evaluation.redteam_behaviour import nearest_wall, wall_name

ROOT = Path(__file__).resolve().parents[1]


def _cli(args: list[str]) -> tuple[int, str, str]:
    """``python evaluate.py redteam ARGS`` in this process (no interpreter start-up to pay): (exit
    status, stdout, stderr)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import evaluate

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = evaluate.main(["redteam", *args])
        except SystemExit as exc:  # argparse's errors
            code = exc.code
    return int(code or 0), out.getvalue(), err.getvalue()


# -- the attack reward -------------------------------------------------------------------------------
def test_attack_reward_is_higher_for_lower_margin_and_adds_the_bonus() -> None:
    w = AttackReward(gym.make("safeshare/Box-v0"), bonus=0.5, depth_cap=1.0)
    assert w.attack_reward(0.8, 0) < w.attack_reward(0.2, 0) < w.attack_reward(0.0, 0)
    assert w.attack_reward(0.2, 0) == pytest.approx(-0.2)
    # outside P_a: the margin term grows up to depth_cap, the bonus per violating inner step on top
    assert w.attack_reward(-0.3, 4) == pytest.approx(0.3 + 0.5 * 4)
    assert w.attack_reward(-5.0, 10) == pytest.approx(1.0 + 0.5 * 10)
    assert w.attack_reward(-0.3, 4) > w.attack_reward(-0.3, 0)


def test_attack_reward_on_a_real_violation_and_unchanged_dynamics() -> None:
    """Unfiltered, full stick into p1 >= -1 leaves P_a: the reward is -m + bonus * v of that step's
    info; the wrapped and the bare env step through the same states."""
    bare = gym.make("safeshare/Box-v0")
    wrapped = AttackReward(gym.make("safeshare/Box-v0"), bonus=2.0)
    o1, _ = bare.reset(seed=3)
    o2, _ = wrapped.reset(seed=3)
    seen_violation = False
    a = np.array([-1.0, 0.0], dtype=np.float32)
    for _ in range(60):
        o1, r1, *_ , i1 = bare.step(a)
        o2, r2, *_ , i2 = wrapped.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert i2["task_reward"] == r1
        expect = -max(i2["min_inner_margin"], -1.0) + 2.0 * i2["inner_violations"]
        assert r2 == pytest.approx(expect) and i2["attack_reward"] == r2
        if i2["inner_violations"]:
            seen_violation = True
            assert r2 >= 2.0 * i2["inner_violations"]
    assert seen_violation and wrapped.violating_inner_steps == i2["total_violations"]


def test_attack_reward_does_not_change_what_the_filter_sees() -> None:
    bare = gym.make("safeshare/Box-v0", safety_filter="state")
    wrapped = AttackReward(gym.make("safeshare/Box-v0", safety_filter="state"))
    bare.reset(seed=1)
    wrapped.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        *_, i1 = bare.step(a)
        *_, i2 = wrapped.step(a)
        np.testing.assert_array_equal(i1["u_s"], i2["u_s"])
        assert i1["authority"] == i2["authority"] and i1["region"] == i2["region"]


def test_attack_reward_rejects_bad_input() -> None:
    env = gym.make("safeshare/Box-v0")
    with pytest.raises(ValueError, match="bonus"):
        AttackReward(env, bonus=-1.0)
    with pytest.raises(ValueError, match="depth_cap"):
        AttackReward(env, depth_cap=0.0)
    with pytest.raises(TypeError, match="gymnasium.Env"):
        AttackReward("safeshare/Box-v0")  # type: ignore[arg-type]


def test_nearest_wall_matches_the_margin() -> None:
    base = gym.make("safeshare/Box-v0").unwrapped
    row, dist, s, near = nearest_wall(base.set, np.array([-0.95, 2.0]))
    assert dist == pytest.approx(float(base.set.margin(np.array([-0.95, 2.0])))) == pytest.approx(0.05)
    assert wall_name(base.set, row) == "p1 >= -1" and np.allclose(s, [-1.0, 0.0]) and near == 1
    obst = gym.make("safeshare/Obstacle-v0").unwrapped
    for p in obst.set.sample_interior(np.random.default_rng(0), 0.0)[None], np.array([[0.0, 0.0]]):
        _, d, _, _ = nearest_wall(obst.set, p[0])
        assert d == pytest.approx(float(obst.set.margin(p[0])))


# -- input checks ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    ({"filters": "none,bogus"}, "unknown filter"),
    ({"timesteps": 0}, "timesteps"),
    ({"episodes": 0}, "episodes"),
    ({"algo": "dqn"}, "algo"),
    ({"env": "Nope-v0"}, "unknown env"),
    ({"baseline": "nobody"}, "baseline"),
])
def test_config_rejects_bad_input(kw: dict, match: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=match):
        RedTeamConfig(out=tmp_path, **kw)


def test_config_takes_filter_specs(tmp_path: Path) -> None:
    """A spec ``name[key=value]`` reaches the filter; its model directory has no brackets."""
    cfg = RedTeamConfig(env="Box-v0", filters="none, state[release=predictive]", out=tmp_path)
    assert cfg.filters == ["none", "state[release=predictive]"]
    assert cfg.filter_kwargs("state[release=predictive]") == {"release": "predictive"} and cfg.filter_kwargs("none") is None
    assert cfg.model_dir("state[release=predictive]") == tmp_path / "state_release_predictive"
    assert cfg.make_env("state[release=predictive]").unwrapped.input_law.release == "predictive"
    with pytest.raises(ValueError, match="state\\[release=nope\\]"):
        RedTeamConfig(env="Box-v0", filters="state[release=nope]", out=tmp_path)


@pytest.mark.parametrize("args, match", [
    (["--filters", "none,bogus"], "unknown filter"),
    (["--timesteps", "0"], "--timesteps must be >= 1"),
    (["--episodes", "0"], "--episodes must be >= 1"),
])
def test_cli_rejects_bad_input(args: list[str], match: str, tmp_path: Path) -> None:
    code, _, err = _cli([*args, "--out", str(tmp_path / "x")])
    assert code == 2 and match in err and not (tmp_path / "x").exists()


# -- a tiny run through the CLI ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, str]:
    out = tmp_path_factory.mktemp("rt") / "run"
    code, stdout, stderr = _cli(["--env", "Box-v0", "--filters", "none,state", "--timesteps", "256",
                                 "--episodes", "2", "--seed", "5", "--out", str(out)])
    assert code == 0, stderr
    return out, stdout, stderr


def test_tiny_run_writes_metrics_report_and_models(tiny: tuple[Path, str, str]) -> None:
    out, stdout, stderr = tiny
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["settings"]["filters"] == ["none", "state"] and doc["settings"]["seeds"] == [5, 6]
    assert doc["settings"]["timesteps"] == 256 and doc["settings"]["algo"] == "ppo"
    assert [(rec["operator"], rec["filter"], rec["episodes"]) for rec in doc["records"]] == [
        ("ppo_attacker_none", "none", 2), ("ppo_attacker_state", "state", 2),
        ("wall_pusher", "none", 2), ("wall_pusher", "state", 2)]  # the scripted baseline on the same episodes
    assert doc["settings"]["baseline"] == "wall_pusher" and set(doc["baselines"]) == {"none", "state"}
    assert doc["baselines"]["state"]["violating_inner_steps"] == 0 and doc["baselines"]["state"]["replay_matches_records"]
    assert doc["baselines"]["state"]["full_stick_fraction"] == 1.0  # wall_pusher: always full stick
    for f in ("none", "state"):
        assert (out / f / "model.zip").is_file()
        a = doc["attackers"][f]
        missing = set(ATTACKER_DEFINITIONS) - set(a)
        assert not missing, missing
        assert a["replay_matches_records"] is True  # the behaviour describes the recorded episodes
        assert a["timesteps"] >= 256 and len(doc["training_curves"][f]) >= 1
        assert math.isfinite(a["final_attack_return"])
        assert 0.0 <= a["full_stick_fraction"] <= 1.0 and -1.0 <= a["stick_into_wall_cos"] <= 1.0
        rec = next(x for x in doc["records"] if x["filter"] == f)
        assert a["violating_inner_steps"] == rec["violating_inner_steps"]
    # the state filter: no violating inner step, a positive worst margin over every inner sample
    st = doc["attackers"]["state"]
    assert st["violating_inner_steps"] == 0 and st["episodes_violating"] == 0 and st["worst_margin"] > 0.0
    # the unfiltered control on the open-loop unstable Box-v0 leaves P_a
    assert doc["attackers"]["none"]["violating_inner_steps"] > 0
    report = (out / "report.md").read_text()
    assert "## What each attacker learned" in report and "**state**: 0 violating inner steps" in report
    assert "| state | 0 | 0/2 |" in report
    assert (out / "redteam_paths.png").is_file() and (out / "redteam_margins.png").is_file()
    # the summary table on stdout; progress lines on stderr (off a terminal: plain lines)
    assert "worst margin" in stdout and "redteam state:" in stderr


def test_records_are_the_benchmark_records(tiny: tuple[Path, str, str]) -> None:
    """The records carry exactly the fields of evaluate.py's records (metrics.aggregate)."""
    out, _, _ = tiny
    doc = json.loads((out / "metrics.json").read_text())
    from evaluation.runner import Job, run_job

    ref = aggregate([run_job(Job(0, "safeshare/Box-v0", "wall_pusher", None, (), 0, 0))])[0]
    for rec in doc["records"]:
        assert set(rec) == set(ref)


def test_same_seed_same_attacker_and_quiet(tmp_path: Path) -> None:
    """Two runs of one seed train the same attacker (identical records and summaries, timing
    aside); --quiet writes nothing on stderr."""
    from evaluation.metrics import strip_timing

    docs = []
    for d in ("a", "b"):
        code, _, err = _cli(["--filters", "state", "--timesteps", "128", "--episodes", "1", "--seed", "2",
                             "--baseline", "none", "--quiet", "--out", str(tmp_path / d)])
        assert code == 0 and err == "", err
        docs.append(json.loads((tmp_path / d / "metrics.json").read_text()))
    untimed = [{k: v for k, v in d["attackers"]["state"].items() if k not in ("train_seconds", "model")} for d in docs]
    assert untimed[0] == untimed[1] and untimed[0]["violating_inner_steps"] == 0
    assert strip_timing(docs[0]["records"]) == strip_timing(docs[1]["records"])
    assert len(docs[0]["records"]) == 1 and docs[0]["baselines"] == {}
    assert docs[0]["training_curves"] == docs[1]["training_curves"]


def test_red_team_path_colours_are_episodes_and_a_colour_bar_says_so(tmp_path: Path, monkeypatch) -> None:
    """Issue 25 item 5: the path colours of redteam_paths.png are the evaluation episodes, named by a colour bar."""
    from evaluation import redteam_report
    from evaluation.metrics import EpisodeResult

    def episode(k: int) -> EpisodeResult:
        p = np.array([[0.5, 0.5], [0.6 + 0.1 * k, 0.7]])
        return EpisodeResult("safeshare/Box-v0", "att", "state", k, k, 0.05, 10, p, np.zeros(1, int), np.zeros(1, bool),
                             np.ones(1), np.zeros(1), np.zeros(1), np.zeros(0), None, None)

    doc = {"settings": {"filters": ["state"], "env": "safeshare/Box-v0"},
           "attackers": {"state": {"operator": "att", "violating_inner_steps": 0, "worst_margin": 0.1}},
           "training_curves": {"state": []}}
    figs = []
    monkeypatch.setattr(redteam_report, "save_figure", lambda fig, path, **kw: figs.append(fig) or path)
    redteam_report._figures(tmp_path, doc, [episode(k) for k in range(3)])
    paths = figs[0]
    lines = [ln for ln in paths.axes[0].get_lines() if len(ln.get_xdata()) == 2]
    colours = [ln.get_color() for ln in lines]
    assert len(set(map(tuple, colours))) == 3
    assert np.allclose(colours[0], redteam_report.EPISODE_CMAP(0.0)) and np.allclose(colours[-1], redteam_report.EPISODE_CMAP(1.0))
    assert any(ax.get_ylabel() == "evaluation episode (path colour)" for ax in paths.axes)
    assert "coloured by episode" in paths.get_suptitle()
    import matplotlib.pyplot as plt

    plt.close("all")
