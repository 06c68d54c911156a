"""What a filter costs the operator: input smoothness and intervention length per episode, filter
specs ``name[key=value,...]`` as report variants, and the report's cost table (issue 12)."""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.metrics import (
    METRIC_DEFINITIONS,
    EpisodeResult,
    aggregate,
    controller_intervals,
    input_smoothness,
)
from evaluation.report import cost_table, summary_rows
from evaluation.runner import (
    DEFAULT_FILTER_KWARGS,
    EvalConfig,
    evaluate,
    make_jobs,
    parse_filter_spec,
    parse_filters,
    run_job,
    split_filter_specs,
)
from evaluation.runner import _env_and_operator  # the per-process env cache

ROOT = Path(__file__).resolve().parents[1]
NEW_FIELDS = ("input_smoothness", "interventions_per_min", "mean_intervention_length")


def _episode(steps: int = 10, dt: float = 0.1, *, u_s=None, events=(), intervened=None, flt: str | None = "state",
             episode: int = 0) -> EpisodeResult:
    """A synthetic episode of ``steps`` steps: only the fields under test carry information."""
    flags = np.zeros(steps, bool) if intervened is None else np.asarray(intervened, bool)
    return EpisodeResult(
        env_id="e", operator="o", safety_filter=flt, seed=episode, episode=episode, dt=dt, n_inner=10,
        positions=np.zeros((steps + 1, 2)), violations=np.zeros(steps, np.int64), intervened=flags,
        margins=np.ones(steps), intrusion=np.zeros(steps), rewards=np.zeros(steps), tracking_errors=np.zeros(0),
        final_success=None, controller_inner_steps=None, events=None if events is None else list(events),
        u_s=None if u_s is None else np.asarray(u_s, float),
    )


# -- the per-episode metrics, by hand ------------------------------------------------------------
def test_input_smoothness_is_the_mean_input_change_per_second() -> None:
    # ||Δu_s|| = 5, 0, 5 over three consecutive pairs, dt = 0.1 s: (10 / 3) / 0.1
    r = _episode(4, 0.1, u_s=[[0, 0], [3, 4], [3, 4], [0, 0]])
    assert input_smoothness(r) == pytest.approx(100 / 3)
    assert input_smoothness(_episode(3, 0.5, u_s=[1.0, 2.0, 4.0])) == pytest.approx((1 + 2) / 2 / 0.5)  # m = 1
    assert input_smoothness(_episode(1, 0.1, u_s=[[1.0, 2.0]])) is None  # no consecutive pair
    assert input_smoothness(_episode(4, 0.1)) is None  # not recorded
    rec = aggregate([_episode(4, 0.1, u_s=[[0, 0], [3, 4], [3, 4], [0, 0]]),
                     _episode(4, 0.1, u_s=np.zeros((4, 2)), episode=1)])[0]
    assert rec["input_smoothness_mean"] == pytest.approx(50 / 3)
    assert rec["input_smoothness_std"] == pytest.approx(50 / 3)


def test_intervention_length_from_the_log_counts_an_open_interval_until_the_end() -> None:
    # T = 10 x 0.1 = 1 s: engage 0.1, a switch between groups (same interval), release 0.35; engage 0.8, still open
    events = [(0.1, "engage", 0), (0.2, "switch", 1), (0.35, "release", -1), (0.8, "engage", 0)]
    r = _episode(10, 0.1, events=events, intervened=[0, 1, 1, 1, 0, 0, 0, 0, 1, 1])
    assert controller_intervals(r) == [(0.1, 0.35), pytest.approx((0.8, 1.0))]
    rec = aggregate([r])[0]
    assert rec["mean_intervention_length_mean"] == pytest.approx((0.25 + 0.2) / 2)
    assert rec["interventions_per_min_mean"] == pytest.approx(2 / (1 / 60))
    assert rec["authority_switches_per_min_mean"] == pytest.approx(3 / (1 / 60))  # engage, release, engage
    assert rec["mean_intervention_length_episodes"] == 1


def test_intervention_length_without_a_log_uses_the_intervened_steps() -> None:
    # runs of whole steps: steps 1-2 (0.1..0.3 s), step 4 (0.4..0.5 s), steps 8-9 (open at the end, 0.8..1.0 s)
    r = _episode(10, 0.1, events=None, intervened=[0, 1, 1, 0, 1, 0, 0, 0, 1, 1])
    spans = controller_intervals(r)
    assert spans == [pytest.approx(s) for s in [(0.1, 0.3), (0.4, 0.5), (0.8, 1.0)]]
    rec = aggregate([r])[0]
    assert rec["mean_intervention_length_mean"] == pytest.approx((0.2 + 0.1 + 0.2) / 3)
    assert rec["interventions_per_min_mean"] == pytest.approx(3 * 60)


def test_episodes_without_an_interval_do_not_enter_the_mean_length() -> None:
    quiet = _episode(10, 0.1, events=[])  # a filter that never engaged
    busy = _episode(10, 0.1, events=[(0.0, "engage", 0), (0.5, "release", -1)], episode=1)
    rec = aggregate([quiet, busy])[0]
    assert rec["mean_intervention_length_mean"] == pytest.approx(0.5) and rec["mean_intervention_length_std"] == 0.0
    assert rec["mean_intervention_length_episodes"] == 1
    assert rec["interventions_per_min_mean"] == pytest.approx((0 + 60) / 2)
    only_quiet = aggregate([quiet])[0]
    assert only_quiet["mean_intervention_length_mean"] is None and only_quiet["interventions_per_min_mean"] == 0.0
    assert all(k in METRIC_DEFINITIONS for k in NEW_FIELDS)


def test_summary_rows_weight_the_length_by_the_episodes_with_an_interval() -> None:
    base = {"env": "safeshare/Box-v0", "filter": "state", "episodes_violating": 0, "inner_steps": 100,
            "violating_inner_steps": 0, "success_rate": None, "tracking_rmse_mean": 1.0}
    recs = [
        {**base, "operator": "a", "episodes": 4, "mean_intervention_length_mean": 0.1,
         "mean_intervention_length_episodes": 1, "input_smoothness_mean": 2.0, "interventions_per_min_mean": 6.0},
        {**base, "operator": "b", "episodes": 2, "mean_intervention_length_mean": 0.4,
         "mean_intervention_length_episodes": 2, "input_smoothness_mean": 5.0, "interventions_per_min_mean": 0.0},
    ]
    row = summary_rows(recs)[0]
    assert row["mean_intervention_length"] == pytest.approx((0.1 * 1 + 0.4 * 2) / 3)
    assert row["input_smoothness"] == pytest.approx((2.0 * 4 + 5.0 * 2) / 6)
    assert row["interventions_per_min"] == pytest.approx(4.0)
    assert cost_table(recs)[2].startswith("| Box-v0 | state | 0/6 (0–39%) | 0/200 |")  # with its Wilson interval


# -- filter specs --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("none", (None, {})),
        ("state", ("state", {})),
        ("state[eps=0.04]", ("state", {"eps": 0.04})),
        (" state[ eps = 0.04 , delta=0.01 ] ", ("state", {"eps": 0.04, "delta": 0.01})),
        ("state[release=predictive]", ("state", {"release": "predictive"})),
        ("output[release='dwell',backend=numpy]", ("output", {"release": "dwell", "backend": "numpy"})),
        ("cbf[u_max=inf,n=3,flag=true,other=False,pair=(1, 2),text='a,b']",
         ("cbf", {"u_max": float("inf"), "n": 3, "flag": True, "other": False, "pair": (1, 2), "text": "a,b"})),
    ],
)
def test_good_specs(spec: str, expected: tuple) -> None:
    name, kwargs = parse_filter_spec(spec)
    assert (name, kwargs) == expected
    assert [type(v) for v in kwargs.values()] == [type(v) for v in expected[1].values()]  # 3 stays int, True bool


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("magic", r"unknown filter\(s\) \['magic'\]; expected names among \['none', 'cbf'"),
        ("magic[eps=1]", r"unknown filter\(s\) \['magic'\]"),
        ("", "expected NAME or NAME\\[key=value"),
        ("st ate", "expected NAME or NAME\\[key=value"),
        ("state[eps=0.04", "ending with '\\]'"),
        ("state[eps=0.04]x", "ending with '\\]'"),
        ("state[]", "empty keyword list"),
        ("none[eps=0.04]", "'none' \\(unfiltered\\) takes no keyword arguments"),
        ("state[eps]", "expected key=value, got 'eps'"),
        ("state[eps=]", "expected key=value, got 'eps='"),
        ("state[=1]", "expected key=value"),
        ("state[1eps=1]", "expected key=value, got '1eps=1'"),
        ("state[eps=1,eps=2]", "keyword 'eps' given twice"),
        ("state[eps=0.0.4]", "value '0.0.4' is not a number, string, bool or literal"),
        ("state[eps=(1]", "unclosed '\\('"),
        ("state[eps=1]]", "unbalanced '\\]'"),
        ("state[text='a]", "unclosed \"'\""),
    ],
)
def test_bad_specs(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_filter_spec(spec)


def test_spec_lists_keep_commas_inside_brackets_and_label_without_blanks() -> None:
    assert split_filter_specs("none,state[eps=0.04, delta=0.01],cbf") == ["none", "state[eps=0.04, delta=0.01]", "cbf"]
    assert parse_filters(["none", "state", "state[ eps=0.04 , delta=0.01 ]", "cbf,projection"]) == [
        None, "state", "state[eps=0.04,delta=0.01]", "cbf", "projection"]
    with pytest.raises(ValueError, match="repeats"):
        parse_filters(["state[eps=0.04]", "state[ eps=0.04 ]"])
    with pytest.raises(TypeError, match="must be a string"):
        parse_filter_spec(None)  # type: ignore[arg-type]


def test_spec_kwargs_merge_over_the_defaults_and_reach_the_filter() -> None:
    cfg = EvalConfig(envs=["safeshare/Obstacle-v0"], operators={"safeshare/Obstacle-v0": ["circle_tracker"]},
                     filters=[None, "state", "state[eps=0.04]", "output[b1=0.3]", "output[initial_error_bound=0.02]"],
                     episodes=1, progress=False)
    default = DEFAULT_FILTER_KWARGS[("safeshare/Obstacle-v0", "output")]
    assert cfg.effective_filter_kwargs("safeshare/Obstacle-v0", "output[b1=0.3]") == {**default, "b1": 0.3}
    assert cfg.effective_filter_kwargs("safeshare/Obstacle-v0", "output[initial_error_bound=0.02]") == {
        "initial_error_bound": 0.02}
    assert cfg.effective_filter_kwargs("safeshare/Obstacle-v0", None) == {}
    jobs = {j.safety_filter: j for j in make_jobs(cfg)}
    # a job carries its label: the spec with the (env, name) defaults it does not set appended
    assert set(jobs) == {None, "state", "state[eps=0.04]", "output[b1=0.3,initial_error_bound=0.01]",
                         "output[initial_error_bound=0.02]"}
    law = _env_and_operator(jobs["state[eps=0.04]"])[0].unwrapped.input_law
    plain = _env_and_operator(jobs["state"])[0].unwrapped.input_law
    assert law.eps == 0.04 and plain.eps != 0.04 and type(law) is type(plain)
    out = _env_and_operator(jobs["output[b1=0.3,initial_error_bound=0.01]"])[0].unwrapped.input_law
    assert out.b1 == 0.3 and out.measurement == "output" and out.initial_error_bound == 0.01


def test_an_unknown_keyword_is_refused_before_anything_runs() -> None:
    cfg = EvalConfig(envs=["safeshare/Box-v0"], operators={"safeshare/Box-v0": ["wall_pusher"]},
                     filters=[None, "state[bogus=1]"], episodes=1, progress=False)
    with pytest.raises(ValueError, match=r"filter 'state\[bogus=1\]' on safeshare/Box-v0.*unknown keyword"):
        evaluate(cfg)


def test_an_episode_records_u_s_and_its_intervals_match_the_controller_time() -> None:
    cfg = EvalConfig(envs=["safeshare/Box-v0"], operators={"safeshare/Box-v0": ["wall_pusher"]},
                     filters=["state[eps=0.04]"], episodes=1, progress=False)
    unf, fil = (run_job(j) for j in make_jobs(cfg))
    assert unf.safety_filter is None and fil.safety_filter == "state[eps=0.04]"
    assert fil.u_s.shape == (fil.steps, 2) and np.isfinite(fil.u_s).all()
    assert unf.u_s.shape == (unf.steps, 2) and not unf.intrusion.any()  # unfiltered: u_s = u_h
    spans = controller_intervals(fil)
    assert spans and all(0 <= a < b <= fil.steps * fil.dt + 1e-9 for a, b in spans)
    # the log's intervals cover exactly the filter's controller inner periods
    total = sum(b - a for a, b in spans)
    assert total == pytest.approx(fil.controller_inner_steps * fil.dt / fil.n_inner, abs=1e-6)


# -- a tiny report end to end --------------------------------------------------------------------
def _evaluate_cli(args: list[str]) -> tuple[int, str, str]:
    """``python evaluate.py ARGS`` in this process (numba's compiled kernels stay loaded)."""
    sys.path.insert(0, str(ROOT))
    try:
        import evaluate as cli
    finally:
        sys.path.pop(0)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(args)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def tiny_variants(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("variants")
    code, stdout, stderr = _evaluate_cli(["--env", "safeshare/Box-v0", "--operator", "wall_pusher", "--filters", "none",
                                          "state", "state[eps=0.04]", "--episodes", "1", "--no-figures", "--quiet", "--out", str(out)])
    assert code == 0, stderr
    return out, stdout


def test_cli_refuses_a_bad_spec_with_status_2(tmp_path: Path) -> None:
    for spec, message in (("state[eps=0.04", "unclosed '['"), ("state[bogus=1]", "unknown keyword(s) ['bogus']"),
                          ("magic[x=1]", "unknown filter(s) ['magic']")):
        code, _, stderr = _evaluate_cli(["--env", "Box-v0", "--operator", "wall_pusher", "--filters", "none", spec,
                                         "--episodes", "1", "--quiet", "--out", str(tmp_path)])
        assert code == 2 and message in stderr, stderr
    assert not (tmp_path / "metrics.json").exists()
    # the campaign's --filter takes a spec too; a keyword set both ways, or 'none', is refused
    for spec, message in (("state[eps=0.04]", "both set ['eps']"), ("none", "needs a safety filter")):
        code, _, stderr = _evaluate_cli(["campaign", "--episodes", "2", "--filter", spec, "--filter-kwargs",
                                         '{"eps": 0.03}', "--quiet", "--out", str(tmp_path)])
        assert code == 2 and message in stderr, stderr
    assert not (tmp_path / "metrics.json").exists()


def test_report_labels_variants_and_shows_the_new_metrics(tiny_variants: tuple[Path, str]) -> None:
    out, stdout = tiny_variants
    doc = json.loads((out / "metrics.json").read_text())
    labels = ["none", "state", "state[eps=0.04]"]
    assert doc["settings"]["filters"] == labels
    assert doc["settings"]["filter_kwargs"] == {"safeshare/Box-v0|state[eps=0.04]": {"eps": 0.04}}
    recs = {r["filter"]: r for r in doc["records"]}
    assert list(recs) == labels
    for name in NEW_FIELDS:
        assert doc["metric_definitions"][name] == METRIC_DEFINITIONS[name]
    none, state, variant = (recs[f] for f in labels)
    assert none["mean_intervention_length_mean"] is None and none["interventions_per_min_mean"] == 0.0
    assert none["input_smoothness_mean"] > 0  # the operator's own input changes
    for rec in (state, variant):
        assert rec["violating_inner_steps"] == 0 and rec["mean_intervention_length_episodes"] == 1
        assert rec["mean_intervention_length_mean"] > 0 and rec["interventions_per_min_mean"] > 0
        # engage + release per interval, at most one interval open at the end
        per_min = rec["interventions_per_min_mean"]
        assert 2 * per_min - 6 <= rec["authority_switches_per_min_mean"] <= 2 * per_min
        assert rec["input_smoothness_mean"] > none["input_smoothness_mean"]  # the controller's input is rougher
    assert variant["controller_time_fraction_mean"] != state["controller_time_fraction_mean"]  # eps changed the law
    report = (out / "report.md").read_text()
    assert "## What a filter costs the operator" in report
    cost = [ln for ln in report.splitlines() if ln.startswith("| Box-v0 | ")]
    assert [ln.split(" | ")[1] for ln in cost] == labels
    assert any(ln.startswith("| wall_pusher | state[eps=0.04] | 0 / 2000 |") for ln in report.splitlines())
    assert "`state[eps=0.04]`" in report and "- `input_smoothness`: " in report
    assert "- `mean_intervention_length`: " in report
    rows = [ln.split() for ln in stdout.splitlines() if ln.startswith("Box-v0")]
    assert [r[1] for r in rows] == labels


def _row(filt: str, violating: int, intr: float, success: float, n: int = 20) -> dict:
    from evaluation.figures import wilson_interval

    return {"env": "safeshare/Box-v0", "filter": filt, "episodes": n, "episodes_violating": violating,
            "violating_inner_steps": 10 * violating, "intrusiveness": intr, "intrusiveness_ci": (0.9 * intr, 1.1 * intr),
            "controller_time_fraction": 0.1, "success_rate": success,
            "success_ci": wilson_interval(round(success * n), n), "tracking_rmse": None}


def test_the_ranked_trade_off_puts_safe_filters_first_then_the_least_intrusive() -> None:
    """Issue 25 item 4: the sentence a user would write, from the numbers."""
    from evaluation.tradeoff import rank_filters, tradeoff_sentence

    rows = [_row("none", 12, 0.0, 0.5), _row("cbf", 0, 0.8, 0.4), _row("state", 0, 0.3, 0.5),
            _row("projection", 2, 0.1, 0.5)]
    assert [r["filter"] for r in rank_filters(rows)] == ["state", "cbf", "projection"]
    text = tradeoff_sentence("Box-v0", rows)
    assert text[0].startswith("**Box-v0**: unfiltered, 12 of 20 episodes left P_a (120 violating inner steps); "
                              "2 of 3 filters kept all 20 episodes inside P_a. The one that costs the operator "
                              "least is `state`: ‖u_s − u_h‖ 0.3 (0.27–0.33)")
    assert "against success 50% (30–70%) unfiltered" in text[0] and "The costliest safe one is `cbf`" in text[0]
    assert "Violations under `projection` (2/20 episodes, 20 inner steps)." in text[0]
    assert text[2].startswith("1. `state`: 0/20 episodes violating") and text[4].startswith("3. `projection`")


def test_a_success_rate_of_zero_everywhere_is_explained_as_structural() -> None:
    """Box-v0's weak stick: the note counts the goals the full stick can hold at rest."""
    from evaluation.tradeoff import holdable_goals, structural_notes

    rows = [_row("none", 12, 0.0, 0.0), _row("state", 0, 0.3, 0.0)]
    k, n = holdable_goals("safeshare/Box-v0", range(20))
    assert n == 20 and 0 <= k < n
    (note,) = structural_notes("safeshare/Box-v0", rows, range(20))
    assert note.startswith("Success is 0% under every filter, `none` included: a structural zero")
    assert f"for only {k} of the 20 goals (one per seed" in note
    assert structural_notes("safeshare/Box-v0", [_row("none", 0, 0.0, 0.1), _row("state", 0, 0.3, 0.0)], range(3)) == []


def test_mean_interval_is_the_t_interval_of_the_episodes() -> None:
    from scipy import stats

    from evaluation.tradeoff import mean_interval, pooled

    x = np.array([1.0, 2.0, 4.0, 7.0])
    lo, hi = mean_interval(float(x.mean()), float(x.std()), len(x))
    ref = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert (lo, hi) == pytest.approx(ref)
    recs = [{"episodes": 2, "m_mean": 1.5, "m_std": 0.5}, {"episodes": 2, "m_mean": 5.5, "m_std": 1.5}]
    m, s, n = pooled(recs, "m")
    assert (m, s, n) == (pytest.approx(x.mean()), pytest.approx(x.std()), 4)
    assert mean_interval(None, None, 3) is None and mean_interval(2.0, 0.0, 1) == (2.0, 2.0)
    with pytest.raises(ValueError):
        mean_interval(1.0, 1.0, 0)


def test_summary_rows_carry_intervals() -> None:
    from evaluation.report import summary_rows

    rec = {"env": "e", "operator": "o", "filter": "state", "episodes": 10, "episodes_violating": 0, "inner_steps": 10,
           "violating_inner_steps": 0, "success_rate": 0.3, "tracking_rmse_mean": None,
           "mean_intervention_length_episodes": 10}
    for k in ("controller_time_fraction", "authority_switches_per_min", "interventions_per_min",
              "mean_intervention_length", "intrusiveness", "input_smoothness"):
        rec[f"{k}_mean"], rec[f"{k}_std"] = 0.5, 0.9  # t interval 0.5 ± 0.68: clipped to [0, 1] for a fraction
    (row,) = summary_rows([rec])
    assert row["failure_ci"][0] == 0.0 and 0.25 < row["failure_ci"][1] < 0.35
    assert row["success_ci"][0] < 0.3 < row["success_ci"][1]
    lo, hi = row["controller_time_fraction_ci"]
    assert (lo, hi) == (0.0, 1.0) and row["intrusiveness_ci"][0] == 0.0 and row["intrusiveness_ci"][1] > 1.0
    assert row["tracking_rmse_ci"] is None


def test_a_per_env_default_shows_in_the_label() -> None:
    """Issue 25 item 6: Obstacle-v0's output runs with initial_error_bound = 0.01, and its label says so."""
    from evaluation.runner import EvalConfig, make_jobs, parse_filter_spec

    cfg = EvalConfig(envs=["safeshare/Box-v0", "safeshare/Obstacle-v0"],
                     operators={"safeshare/Box-v0": ["wall_pusher"], "safeshare/Obstacle-v0": ["wall_pusher"]},
                     filters=[None, "output", "output[release=predictive]", "output[initial_error_bound=0.02]"],
                     episodes=1, workers=1)
    assert cfg.labels("safeshare/Box-v0") == ["none", "output", "output[release=predictive]",
                                              "output[initial_error_bound=0.02]"]
    obstacle = cfg.labels("safeshare/Obstacle-v0")
    assert obstacle == ["none", "output[initial_error_bound=0.01]",
                        "output[release=predictive,initial_error_bound=0.01]", "output[initial_error_bound=0.02]"]
    for label in obstacle[1:]:  # the label reads back as what runs
        name, kw = parse_filter_spec(label)
        assert kw == cfg.effective_filter_kwargs("safeshare/Obstacle-v0", label)
    jobs = {(j.env_id, j.safety_filter) for j in make_jobs(cfg)}
    assert ("safeshare/Obstacle-v0", "output[initial_error_bound=0.01]") in jobs
    assert {k[2] for k in cfg.record_keys() if k[0] == "safeshare/Obstacle-v0"} == set(obstacle)


def test_the_figures_show_the_episode_where_the_filters_matter_most() -> None:
    """Issue 25 item 5: not episode 0 everywhere: the unfiltered run's most violating episode, else the
    one the filters intervened in most, per operator."""
    from evaluation.report import shown_episodes
    from evaluation.runner import EvalConfig, Evaluation

    def ep(op: str, filt: str | None, k: int, viol: int, iv: int) -> EpisodeResult:
        return EpisodeResult("safeshare/Box-v0", op, filt, k, k, 0.05, 10, np.zeros((5, 2)),
                             np.array([viol, 0, 0, 0]), np.array([True] * iv + [False] * (4 - iv)), np.zeros(4),
                             np.zeros(4), np.zeros(4), np.zeros(0), None, None)

    cfg = EvalConfig(envs=["safeshare/Box-v0"], operators={"safeshare/Box-v0": ["a", "b"]}, filters=[None, "state"],
                     episodes=3, workers=1)
    results = [ep("a", None, 0, 0, 0), ep("a", None, 1, 7, 0), ep("a", None, 2, 3, 0),
               ep("a", "state", 0, 0, 4), ep("a", "state", 1, 0, 1), ep("a", "state", 2, 0, 1),
               ep("b", None, 0, 0, 0), ep("b", None, 1, 0, 0), ep("b", None, 2, 0, 0),
               ep("b", "state", 0, 0, 1), ep("b", "state", 1, 0, 0), ep("b", "state", 2, 0, 3)]
    ev = Evaluation(cfg, results, [], 0.0, "")
    assert shown_episodes(ev, "safeshare/Box-v0") == {"a": 1, "b": 2}
