"""Evaluation reports: the CLI writes every output, the metrics follow the schema, workers agree."""

from __future__ import annotations

import copy
import csv
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from evaluation.metrics import TIMING_FIELDS, EpisodeResult, path_deviation, strip_timing
from evaluation.runner import parse_filters, resolve_env_id
from evaluation.schema import SchemaError, validate_metrics
from inprocess import run_main

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--env", "safeshare/Box-v0", "--operator", "goal_reacher", "wall_pusher",
        "--filters", "none,state,output", "--episodes", "2", "--seed", "3"]


def _cli(args: list[str]) -> SimpleNamespace:
    """evaluate.py on ``args``, in this process (tests/inprocess.py)."""
    return run_main("evaluate", args)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SimpleNamespace]:
    out = tmp_path_factory.mktemp("eval") / "w1"
    r = _cli([*TINY, "--workers", "1", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    return out, r


@pytest.fixture(scope="module")
def tiny(tiny_run: tuple[Path, SimpleNamespace]) -> Path:
    return tiny_run[0]


def test_progress_lines_off_a_terminal(tiny_run: tuple[Path, SimpleNamespace]) -> None:
    """Captured stderr is not a tty: a plain line after the first episode and per tenth of the 12, the last at 100%."""
    lines = [ln for ln in tiny_run[1].stderr.splitlines() if ln.startswith("evaluate: ")]
    assert 2 <= len(lines) <= 11 and "\r" not in tiny_run[1].stderr
    last = lines[-1]
    assert last.startswith("evaluate: 12/12 episodes (100%)"), last
    # 2 operators x 2 seeds unfiltered: wall_pusher and goal_reacher both leave P_a (test below)
    assert "; episodes violating: filtered 0, unfiltered 4; " in last
    assert lines[0].startswith("evaluate: 1/12 episodes (8%)")  # from the first episode on


def test_summary_table_is_printed_at_the_end(tiny_run: tuple[Path, SimpleNamespace]) -> None:
    out, r = tiny_run
    lines = r.stdout.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("env "))
    assert lines[head].split() == ["env", "filter", "episodes", "violating", "violating", "inner", "steps",
                                   "controller", "time", "switches/min", "intervention", "s", "smoothness",
                                   "intrusiveness", "task"]
    rows = {ln.split()[1]: ln.split() for ln in lines[head + 2:head + 5]}
    assert set(rows) == {"none", "state", "output"} and all(v[0] == "Box-v0" for v in rows.values())
    doc = json.loads((out / "metrics.json").read_text())
    for filt, row in rows.items():
        recs = [x for x in doc["records"] if x["filter"] == filt]
        bad, viol = sum(x["episodes_violating"] for x in recs), sum(x["violating_inner_steps"] for x in recs)
        assert row[2] == f"{bad}/4" and row[4] == f"{viol}/8000", row
        assert row[-3] == "success"  # Box-v0 is a goal task
    # the 95% Wilson interval of the episodes violating (0 of 4: 0-49%, 4 of 4: 51-100%)
    assert rows["state"][2:4] == ["0/4", "(0–49%)"] and rows["none"][2:4] == ["4/4", "(51–100%)"]
    assert "\x1b" not in r.stdout and "|" not in lines[head] and set(lines[head + 1]) == {"-"}  # plain text
    assert lines[-1].startswith("wrote ")


def test_cli_writes_every_output(tiny: Path) -> None:
    for name in ("metrics.json", "metrics.csv", "report.md", "schema.json",
                 "paths_Box-v0.png", "metrics_Box-v0.png", "authority_Box-v0.png"):
        assert (tiny / name).stat().st_size > 200, name
    report = (tiny / "report.md").read_text()
    for fig in ("paths_Box-v0.png", "metrics_Box-v0.png", "authority_Box-v0.png"):
        assert f"]({fig})" in report
    assert "| wall_pusher | none |" in report and "Safety: under `state`, 0 of 4 episodes violated" in report
    assert "`path_deviation`:" in report  # the definitions
    # issue 25 item 4: the report opens with the ranked trade-off and its figure, the cost table has intervals
    head = report.index("## Which filter, at what cost?")
    assert head < report.index("## What a filter costs the operator") < report.index("## safeshare/Box-v0")
    opening = report[head:report.index("## What a filter costs the operator")]
    assert "**Box-v0**: unfiltered, 4 of 4 episodes left P_a" in opening
    assert "every filter kept all 4 episodes inside P_a. The one that costs the operator least is `" in opening
    assert "1. `" in opening and "2. `" in opening and "![tradeoff](tradeoff.png)" in opening
    assert (tiny / "tradeoff.png").stat().st_size > 1000
    assert "| Box-v0 | state | 0/4 (0–49%) |" in report
    assert "switches/min is about twice interventions/min" in report
    rows = list(csv.DictReader((tiny / "metrics.csv").open()))
    assert len(rows) == 6 and {r["filter"] for r in rows} == {"none", "state", "output"}


def test_metrics_follow_schema_and_filters_are_safe(tiny: Path) -> None:
    doc = json.loads((tiny / "metrics.json").read_text())
    validate_metrics(doc)
    assert json.loads((tiny / "schema.json").read_text())["title"] == "SafeShare evaluation metrics"
    assert doc["settings"]["seeds"] == [3, 4]
    recs = {(r["operator"], r["filter"]): r for r in doc["records"]}
    assert len(recs) == 6
    for (op, filt), r in recs.items():
        assert r["episodes"] == 2 and r["seeds"] == [3, 4] and r["inner_steps"] == 2 * 200 * 10
        if filt != "none":
            assert r["violating_inner_steps"] == 0 and r["episodes_violating"] == 0 and r["deepest_violation"] == 0.0
            assert r["controller_time_fraction_mean"] > 0 and r["intrusiveness_mean"] > 0
        else:
            assert r["controller_time_fraction_mean"] == 0 and r["intrusiveness_mean"] == 0
            assert r["path_deviation_mean"] in (None, 0.0)
        assert r["success_rate"] is not None and r["tracking_rmse_mean"] is None  # goal task
        assert r["compute_us_per_inner_step_mean"] > 0
    bad = recs[("wall_pusher", "none")]
    assert bad["violating_inner_steps"] > 0 and bad["failure_rate"] == 1.0 and bad["deepest_violation"] > 0


def test_schema_rejects_broken_documents(tiny: Path) -> None:
    doc = json.loads((tiny / "metrics.json").read_text())
    for breaks in (
        lambda d: d["records"][0].pop("failure_rate"),
        lambda d: d["records"][0].__setitem__("failure_rate", 1.5),
        lambda d: d["records"][0].__setitem__("episodes", "two"),
        lambda d: d["records"][0].__setitem__("surprise", 1),
        lambda d: d.pop("settings"),
    ):
        broken = copy.deepcopy(doc)
        breaks(broken)
        with pytest.raises(SchemaError):
            validate_metrics(broken)


def test_workers_give_the_same_metrics(tiny: Path, tmp_path: Path) -> None:
    r = _cli([*TINY, "--workers", "2", "--no-figures", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    one = json.loads((tiny / "metrics.json").read_text())["records"]
    two = json.loads((tmp_path / "metrics.json").read_text())["records"]
    assert all(f in one[0] for f in TIMING_FIELDS)
    assert strip_timing(one) == strip_timing(two)


def test_saved_sb3_model_is_evaluated(tmp_path: Path) -> None:
    import gymnasium as gym
    from stable_baselines3 import PPO

    env = gym.make("safeshare/Box-v0")
    model = tmp_path / "runs" / "ppo_box_state" / "model.zip"  # where train.py --out runs/ppo_box_state saves it
    model.parent.mkdir(parents=True)
    PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu").learn(64).save(model)
    r = _cli(["--env", "Box-v0", "--operator", str(model), "--filters", "none,state", "--episodes", "1", "--no-figures",
              "--out", str(tmp_path / "rep")])
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    validate_metrics(doc)
    recs = {r["filter"]: r for r in doc["records"]}
    assert set(recs) == {"none", "state"} and recs["none"]["operator"] == str(model)
    assert recs["state"]["violating_inner_steps"] == 0 and recs["state"]["inner_steps"] == 2000
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "| ppo_box_state | state |" in report and "| model.zip |" not in report


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "Nope-v0"], "unknown env 'Nope-v0'; expected one of ['safeshare/Box-v0'"),
        (["--filters", "none,magic"], "unknown filter(s) ['magic']; expected names among ['none', "),
        (["--operator", "dancer"], "'dancer': not a registered name nor a .zip path; expected a registered operator"),
        (["--operator", "missing.zip"], "the file does not exist"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--episodes", "x"], "invalid int value"),
    ],
)
def test_bad_values_exit_2_and_name_the_allowed_ones(args: list[str], message: str, capsys, tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT))
    try:
        import evaluate
    finally:
        sys.path.pop(0)
    with pytest.raises(SystemExit) as exc:
        evaluate.main([*args, "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()


def test_api_values() -> None:
    assert parse_filters("none,state") == [None, "state"]
    with pytest.raises(ValueError, match="repeats"):
        parse_filters("state,state")
    assert resolve_env_id("Obstacle-v0") == "safeshare/Obstacle-v0"


def _episode(positions: list[list[float]], violations: list[int], flt: str | None) -> EpisodeResult:
    k = len(violations)
    return EpisodeResult("e", "o", flt, 0, 0, 0.05, 10, np.array(positions, float), np.array(violations),
                         np.zeros(k, bool), np.zeros(k), np.zeros(k), np.zeros(k), np.zeros(0), None, None)


def test_path_deviation_counts_only_steps_before_the_unfiltered_run_leaves() -> None:
    unf = _episode([[0, 0], [1, 0], [2, 0], [3, 0]], [0, 0, 4], None)
    fil = _episode([[0, 0], [1, 1], [2, 3], [9, 9]], [0, 0, 0], "state")
    assert path_deviation(fil, unf) == pytest.approx((1 + 3) / 2)  # steps 1, 2; step 3 is outside
    assert path_deviation(fil, _episode([[0, 0], [5, 5], [2, 0], [3, 0]], [1, 0, 0], None)) is None


def test_robustness_sweep_cli(tmp_path):
    """--sweep writes sweep.md/json/png; the nominal value equals a plain evaluation's numbers."""
    import json

    out = tmp_path / "sweep"
    res = _cli(["--sweep", "model_mismatch", "--values", "0,0.3", "--env", "Box-v0", "--operator", "wall_pusher",
                "--filters", "none,state", "--episodes", "1", "--out", str(out)])
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["axis"] == "model_mismatch" and "measurements, not guarantees" in doc["guarantee"]
    rows = {(r["value"], r["filter"]): r for r in doc["summary"]}
    assert rows[(0.0, "state")]["guaranteed"] and not rows[(0.3, "state")]["guaranteed"]
    assert (out / "sweep_model_mismatch.png").stat().st_size > 1000
    nominal = {r["filter"]: r for r in doc["summary"] if r["value"] == 0.0}
    assert nominal["state"]["violating_inner_steps"] == 0 and nominal["none"]["violating_inner_steps"] > 0
    bad = _cli(["--sweep", "u_max", "--values", "0"])
    assert bad.returncode == 2 and "u_max values must be" in bad.stderr


def test_warm_up_changes_no_metric(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 25 item 2: the untimed warm-up episode before a process's first (env, filter) leaves
    every metric as it was without it; only the timing fields differ."""
    from evaluation import runner

    def config() -> runner.EvalConfig:
        return runner.EvalConfig(envs=["safeshare/Box-v0"], operators={"safeshare/Box-v0": ["goal_reacher"]},
                                 filters=[None, "state"], episodes=2, seed=5, workers=1, progress=False)

    monkeypatch.setattr(runner, "_WARM", set())
    warm = runner.evaluate(config())
    assert all(r.warmup_inner_steps > 0 for r in warm.results if r.episode == 0)
    assert all(r.warmup_s == 0.0 for r in warm.results if r.episode == 1)
    monkeypatch.setattr(runner, "_WARM", set())
    monkeypatch.setattr(runner, "warm_up", lambda env, seed: (0.0, 0))
    cold = runner.evaluate(config())
    assert "compile_s" in TIMING_FIELDS and all(r["compile_s"] >= 0.0 for r in warm.records)
    assert strip_timing(warm.records) == strip_timing(cold.records)


def test_compile_time_is_the_warm_up_beyond_its_warm_cost() -> None:
    """compile_s: the warm-up's env.step seconds minus its inner periods at the warm rate."""
    from evaluation.metrics import aggregate

    first = _episode([[0, 0], [1, 0]], [0], "state")
    first.compute_s, first.warmup_s, first.warmup_inner_steps = 10 * 1e-5, 2.0, 1000  # 10 µs per inner step warm
    second = _episode([[0, 0], [1, 0]], [0], "state")
    second.episode, second.seed, second.compute_s = 1, 1, 10 * 1e-5
    (rec,) = aggregate([first, second])
    assert rec["compute_us_per_inner_step_mean"] == pytest.approx(10.0)
    assert rec["compile_s"] == pytest.approx(2.0 - 1000 * 10e-6)


def test_validator_is_strict_about_json_numbers() -> None:
    """jsonschema with the number types of metrics.json: NaN is no number, 2.0 no integer; the path is named."""
    from evaluation.schema import validate

    schema = {"type": "object", "properties": {"n": {"type": "integer"}, "x": {"type": "number", "maximum": 1}}}
    validate({"n": 2, "x": 0.5}, schema)
    for doc, where in (({"n": 2.0}, "$.n"), ({"x": float("nan")}, "$.x"), ({"x": 1.5}, "$.x"), ({"n": True}, "$.n")):
        with pytest.raises(SchemaError, match=where.replace("$", r"\$")):
            validate(doc, schema)


def test_a_refused_episode_names_the_job(monkeypatch: pytest.MonkeyPatch) -> None:
    """A filter's ValueError inside an episode (hj: a start outside its kernel) comes back with the job."""
    from evaluation import runner

    def refuse(*args, **kwargs):
        raise ValueError("the start (p, p') = [1.5, 0.7, 0.0, 0.0] is outside the viability kernel")

    monkeypatch.setattr(runner, "run_episode", refuse)
    job = runner.Job(0, "safeshare/Box-v0", "wall_pusher", None, (), 3, 0)
    with pytest.raises(ValueError, match=r"^safeshare/Box-v0, operator wall_pusher, filter none, seed 3: the start "
                                         r"\(p, p'\) = .* is outside the viability kernel$"):
        runner.run_job(job)


def test_no_figures_writes_the_report_without_pngs(tmp_path: Path) -> None:
    r = _cli(["--env", "Box-v0", "--operator", "wall_pusher", "--filters", "none,state", "--episodes", "1",
              "--max-steps", "20", "--no-figures", "--quiet", "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    assert not list(tmp_path.glob("*.png")) and (tmp_path / "metrics.json").is_file()
    report = (tmp_path / "report.md").read_text()
    assert "no figures (`--no-figures`)" in report and "![" not in report
    assert "(and metrics.json, metrics.csv) in" in r.stdout
