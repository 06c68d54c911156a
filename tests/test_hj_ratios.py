"""Interventions relative to the least restrictive filter (issue 27, item 3): controller time and
intrusiveness as ratios to ``hj``'s on the same paired episodes, in report.md and metrics.json.

The arithmetic and the report run on synthetic episodes (no solve); the end-to-end run solves a
coarse grid (15 x 15 x 13 x 13 over 1.5 s, a few seconds) into a temporary cache and is skipped
without hj_reachability.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from evaluation.hj_ratios import paired_ratio, ratio_cell, ratio_rows, reference_bound, reference_label
from evaluation.metrics import EpisodeResult, aggregate
from evaluation.report import write_report
from evaluation.runner import EvalConfig, Evaluation, evaluate
from evaluation.schema import validate_metrics

BOX = "safeshare/Box-v0"
COARSE = {"u_max": 10.0, "shape": (15, 15, 13, 13), "horizon": 1.5}


def _ep(flt: str | None, seed: int, ctrl: int, intr: float, op: str = "wall_pusher", env: str = BOX,
        steps: int = 10) -> EpisodeResult:
    """A synthetic episode: ``ctrl`` controller inner periods of ``10 * steps``, ``||u_s - u_h|| = intr`` each step."""
    flags = np.arange(steps) < int(np.ceil(ctrl / 10))
    return EpisodeResult(
        env_id=env, operator=op, safety_filter=flt, seed=seed, episode=seed, dt=0.05, n_inner=10,
        positions=np.zeros((steps + 1, 2)), violations=np.zeros(steps, np.int64), intervened=flags,
        margins=np.ones(steps), intrusion=np.full(steps, intr), rewards=np.zeros(steps), tracking_errors=np.zeros(0),
        final_success=False, controller_inner_steps=None if flt is None else ctrl, events=None,
        u_s=np.zeros((steps, 2)),
    )


# -- the arithmetic ---------------------------------------------------------------------------------
def test_paired_ratio_and_its_cell_with_zero_denominators() -> None:
    assert paired_ratio(0.14, 0.1) == pytest.approx(1.4) and ratio_cell(0.14, 0.1) == "1.40×"
    assert paired_ratio(0.0, 0.2) == 0.0 and ratio_cell(0.0, 0.2) == "0.00×"
    assert ratio_cell(3.0, 0.2) == "15.0×" and ratio_cell(30.0, 0.2) == "150×" and ratio_cell(1e-4, 0.3) == "<0.01×"
    assert paired_ratio(0.3, 0.0) is None and ratio_cell(0.3, 0.0) == "∞"  # it acted where hj never had to
    assert paired_ratio(0.0, 0.0) is None and ratio_cell(0.0, 0.0) == "–"  # neither acted
    assert paired_ratio(np.float64(1.0), np.int64(2)) == 0.5
    for bad, exc in ((-0.1, ValueError), (math.inf, ValueError), (math.nan, ValueError), ("1", TypeError),
                     (None, TypeError), (True, TypeError)):
        with pytest.raises(exc, match="value must be"):
            paired_ratio(bad, 1.0)
        with pytest.raises(exc, match="reference must be"):
            paired_ratio(1.0, bad)


def test_reference_label_prefers_plain_hj_then_the_first_hj_spec() -> None:
    assert reference_label(["none", "state", "hj[u_max=5]", "hj"]) == "hj"
    assert reference_label(["none", "state", "hj[u_max=5]", "hj[u_max=10]"]) == "hj[u_max=5]"
    assert reference_label(["none", "state", "cbf"]) is None


def test_ratio_rows_pair_the_same_seeds_and_pool_the_operators() -> None:
    eps = [
        # wall_pusher, seeds 0-2 under state and hj; seed 2 has no hj episode: not paired
        _ep("hj", 0, 20, 1.0), _ep("hj", 1, 0, 0.0),
        _ep("state", 0, 30, 2.0), _ep("state", 1, 10, 1.0), _ep("state", 2, 99, 9.0),
        _ep(None, 0, 0, 0.0), _ep(None, 1, 0, 0.0),
        # goal_reacher: hj never acts; state acts in seed 0 (∞), cbf never acts (–)
        *(_ep("hj", s, 0, 0.0, op="goal_reacher") for s in (0, 1)),
        _ep("state", 0, 10, 0.5, op="goal_reacher"), _ep("state", 1, 0, 0.0, op="goal_reacher"),
        *(_ep("cbf", s, 0, 0.0, op="goal_reacher") for s in (0, 1)),
    ]
    rows, env_rows = ratio_rows(eps)
    by = {(r["operator"], r["filter"]): r for r in rows}
    assert set(by) == {("wall_pusher", "state"), ("goal_reacher", "state"), ("goal_reacher", "cbf")}  # none apart
    wp = by[("wall_pusher", "state")]
    assert wp["episodes"] == 2 and wp["seeds"] == [0, 1] and wp["reference"] == "hj"
    # controller time: state (0.3 + 0.1) / 2 = 0.2, hj (0.2 + 0) / 2 = 0.1; intrusiveness 1.5 / 0.5
    assert wp["controller_time"] == pytest.approx(0.2) and wp["reference_controller_time"] == pytest.approx(0.1)
    assert wp["controller_time_ratio"] == pytest.approx(2.0) and wp["intrusiveness_ratio"] == pytest.approx(3.0)
    gr = by[("goal_reacher", "state")]
    assert gr["controller_time_ratio"] is None and gr["controller_time"] == pytest.approx(0.05)
    assert ratio_cell(gr["controller_time"], gr["reference_controller_time"]) == "∞"
    cbf = by[("goal_reacher", "cbf")]
    assert cbf["intrusiveness_ratio"] is None
    assert ratio_cell(cbf["intrusiveness"], cbf["reference_intrusiveness"]) == "–"
    pooled = {r["filter"]: r for r in env_rows}
    st = pooled["state"]  # the 4 paired episodes of both operators: (0.3 + 0.1 + 0.1 + 0) / 4 over (0.2 + 0) / 4
    assert st["episodes"] == 4 and "operator" not in st
    assert st["controller_time_ratio"] == pytest.approx(0.5 / 0.2) and st["intrusiveness_ratio"] == pytest.approx(3.5)
    # no hj on an env: no rows; labels give the order and leave out what the run did not have
    assert ratio_rows([e for e in eps if e.safety_filter != "hj"]) == ([], [])
    rows2, _ = ratio_rows(eps, labels={BOX: ["none", "cbf", "state", "hj", "projection"]})
    assert [r["filter"] for r in rows2 if r["operator"] == "goal_reacher"] == ["cbf", "state"]
    with pytest.raises(TypeError, match="EpisodeResult"):
        ratio_rows([{"env": BOX}])


def test_reference_bound_says_where_u_max_came_from() -> None:
    assert reference_bound(BOX, {}) == {"u_max": 1.0, "env_u_max": None, "input_scale": 1.0, "source": "stick"}
    assert reference_bound(BOX, {"u_max": 10})["source"] == "filter_kwargs"
    assert reference_bound(BOX, {}, {"u_max": 5.0}) == {"u_max": 5.0, "env_u_max": 5.0, "input_scale": 1.0,
                                                          "source": "env"}


# -- the report -------------------------------------------------------------------------------------
def _synthetic_evaluation(filters: list[str | None]) -> Evaluation:
    cfg = EvalConfig(envs=[BOX], operators={BOX: ["wall_pusher"]}, filters=filters, episodes=2, progress=False)
    numbers = {None: (0, 0.0), "state": (30, 2.0), "cbf": (0, 0.0), "hj": (20, 1.0)}
    results = [_ep(f, s, *numbers[f]) for f in dict.fromkeys([None, *filters]) for s in (0, 1)]
    return Evaluation(cfg, results, aggregate(results, cfg.record_keys()), 1.0, "2026-01-01T00:00:00Z")


def test_report_has_the_ratio_table_and_the_opening_sentence_when_hj_is_in_the_run(tmp_path: Path) -> None:
    report = write_report(tmp_path, _synthetic_evaluation([None, "state", "cbf", "hj"]), command="test", figures=False).read_text()
    head = report.index("## Which filter, at what cost?")
    opening = report[head:report.index("## What a filter costs the operator")]
    assert ("**Box-v0, against `hj`** (the least restrictive filter, on the same 2 paired episodes; `hj` runs under "
            "|u|∞ ≤ 1 (the stick's full scale) while the other filters run without an input bound): `state` holds "
            "authority 1.50× as long as the least restrictive filter and changes the input 2.00× as much; `cbf` "
            "0.00× and 0.00×.") in opening
    section = report[report.index("## Against the least restrictive filter (hj)"):report.index("## safeshare/Box-v0")]
    assert "Zero denominator: where `hj`'s mean is 0, the ratio is `∞`" in section
    assert "| Box-v0 | wall_pusher | state | 2 | 30.0% / 20.0% | 1.50× | 2 / 1 | 2.00× |" in section
    assert "| Box-v0 | **all** | cbf | 2 | 0.0% / 20.0% | 0.00× | 0 / 1 | 0.00× |" in section
    doc = json.loads((tmp_path / "metrics.json").read_text())
    validate_metrics(doc)
    lr = doc["ratios_to_least_restrictive"]
    assert lr["envs"][0]["bound"]["source"] == "stick" and len(lr["rows"]) == 2
    assert lr["rows"][0]["controller_time_ratio"] == pytest.approx(1.5)


def test_zero_denominators_in_the_report_and_no_section_without_hj(tmp_path: Path) -> None:
    ev = _synthetic_evaluation([None, "state", "hj"])
    ev.results = [_ep(r.safety_filter, r.seed, 0, 0.0) if r.safety_filter == "hj" else r for r in ev.results]
    ev.records = aggregate(ev.results, ev.config.record_keys())
    report = write_report(tmp_path / "zero", ev, figures=False).read_text()
    assert "| Box-v0 | wall_pusher | state | 2 | 30.0% / 0.0% | ∞ | 2 / 0 | ∞ |" in report
    assert "holds authority ∞× (`hj`: 0) as long" in report
    doc = json.loads((tmp_path / "zero" / "metrics.json").read_text())
    assert doc["ratios_to_least_restrictive"]["rows"][0]["controller_time_ratio"] is None
    report = write_report(tmp_path / "none", _synthetic_evaluation([None, "state"]), figures=False).read_text()
    assert "least restrictive" not in report
    doc = json.loads((tmp_path / "none" / "metrics.json").read_text())
    assert doc["ratios_to_least_restrictive"] == {**doc["ratios_to_least_restrictive"], "envs": [], "rows": []}


# -- end to end -------------------------------------------------------------------------------------
@pytest.fixture()
def hj_tmp_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    pytest.importorskip("hj_reachability")
    from safeshare_env.filters.hj_grid import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "hj"))
    return tmp_path / "hj"


def test_a_tiny_run_with_hj_reports_the_ratios(hj_tmp_cache: Path, tmp_path: Path) -> None:
    cfg = EvalConfig(envs=[BOX], operators={BOX: ["wall_pusher"]}, filters=[None, "state", "hj"], episodes=1,
                     filter_kwargs={(BOX, "hj"): dict(COARSE)}, env_kwargs={"max_episode_steps": 30}, progress=False)
    ev = evaluate(cfg)
    report = write_report(tmp_path / "out", ev, figures=False).read_text()
    ref = cfg.label(BOX, "hj")
    assert ref.startswith("hj[u_max=10")
    assert f"**Box-v0, against `{ref}`** (the least restrictive filter, on the same 1 paired episodes; `{ref}` " \
           "runs under |u|∞ ≤ 10 (its filter_kwargs) while the other filters run without an input bound)" in report
    assert "| Box-v0 | wall_pusher | state | 1 |" in report
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    (row,) = doc["ratios_to_least_restrictive"]["rows"]
    recs = {r["filter"]: r for r in doc["records"]}
    assert recs[ref]["violating_inner_steps"] == 0 and recs["none"]["violating_inner_steps"] > 0
    assert recs[ref]["controller_time_fraction_mean"] > 0
    assert row["reference_controller_time"] == pytest.approx(recs[ref]["controller_time_fraction_mean"])
    assert row["controller_time_ratio"] == pytest.approx(
        recs["state"]["controller_time_fraction_mean"] / recs[ref]["controller_time_fraction_mean"])
    assert row["intrusiveness_ratio"] == pytest.approx(
        recs["state"]["intrusiveness_mean"] / recs[ref]["intrusiveness_mean"])
