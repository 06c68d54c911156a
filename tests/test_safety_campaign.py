"""The randomized safety campaign: outputs follow the schema, unfiltered adversaries violate,
refusals are counted, workers agree, the vector path equals single envs, the CLI works."""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.campaign import (
    ADVERSARIES,
    LOOKAHEAD,
    CampaignConfig,
    Case,
    lookahead_available,
    make_case,
    make_cases,
    random_plant,
    run_case,
    run_safety_campaign,
)
from evaluation.campaign_report import CAMPAIGN_SCHEMA, GROUP_FIELDS, RUN_INFO_KEYS, write_campaign_report
from evaluation.schema import SchemaError, validate
from safeshare_env.sets import random_polytope

ROOT = Path(__file__).resolve().parents[1]
# 6 cases x 2 episodes, short episodes; an Obstacle-v0 and a Box-v0 share; no lookahead (slow)
TINY = dict(episodes=12, episodes_per_case=2, seed=7, max_steps=30, lookahead_fraction=0.0,
            box_fraction=0.2, obstacle_fraction=0.2, progress=False)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("campaign")
    camp = run_safety_campaign(CampaignConfig(**TINY))
    report, doc = write_campaign_report(out, camp, command="test")
    return out, doc


def _unstable_case(operator: str = "wall_pusher", episodes: int = 2, **extra) -> Case:
    rng = np.random.default_rng(3)
    S, T = random_polytope(rng, 2, 5)
    kw = {**random_plant(rng, 2, True), "S": S, "T": T, "input_scale": 2.0, "start_margin": 0.5, **extra}
    return Case(0, "n=2 m=5 unstable scale=2", "random", "safeshare/Box-v0", kw, 2, 5, True, 2.0, operator, 11,
                episodes)


def test_tiny_campaign_writes_documented_outputs(tiny) -> None:
    out, doc = tiny
    for name in ("metrics.json", "report.md", "schema.json", "episodes.csv", "worst_margins.png"):
        assert (out / name).stat().st_size > 200, name
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk == doc
    validate(on_disk, json.loads((out / "schema.json").read_text()))
    cfg = doc["config"]
    assert cfg["seed"] == 7 and cfg["episodes"] == 12 and cfg["cases"] == 6 and cfg["filter"] == "state"
    assert all(doc["versions"][p] for p in ("numpy", "scipy", "gymnasium"))
    assert doc["run"]["wall_time_s"] > 0 and doc["run"]["workers"] == 1
    assert set(doc["schema"]["group"]) == set(GROUP_FIELDS) and doc["schema"]["config"]
    for arm in ("filtered", "unfiltered"):
        t = doc["totals"][arm]
        assert set(t) == set(GROUP_FIELDS)
        assert t["episodes"] == 12 and t["refused_cases"] == 0
        assert t["steps"] == 12 * 30 and t["inner_steps"] == 12 * 30 * 10
        assert sum(g["episodes"] for g in doc["by_adversary"][arm].values()) == 12
        assert sum(g["episodes"] for g in doc["by_n"][arm].values()) == 12
        assert t["worst_case"]["worst_margin"] == t["worst_margin"]
    assert set(doc["by_adversary"]["filtered"]) >= set(ADVERSARIES)
    assert doc["totals"]["unfiltered"]["interventions"] == 0 and doc["totals"]["unfiltered"]["guard_fires"] == 0
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 24 and {r["arm"] for r in rows} == {"filtered", "unfiltered"}
    worst = min(float(r["worst_margin"]) for r in rows if r["arm"] == "unfiltered")
    assert worst == doc["totals"]["unfiltered"]["worst_margin"]
    report = (out / "report.md").read_text()
    for text in ("| arm | filter | episodes | inner steps | violating inner steps | episodes violating | worst margin",
                 "| filtered | state | 12 | 3600 |", "| unfiltered | none | 12 | 3600 |",
                 "## By adversary", "| wall_pusher | filtered |", "## By degrees of freedom",
                 "](worst_margins.png)", "`guard_fires`:"):
        assert text in report, text


def test_schema_rejects_broken_documents(tiny) -> None:
    _, doc = tiny
    for breaks in (
        lambda d: d["totals"]["filtered"].pop("worst_margin"),
        lambda d: d["totals"]["unfiltered"].__setitem__("failure_rate", 1.5),
        lambda d: d["by_n"]["filtered"]["2"].__setitem__("surprise", 1),
        lambda d: d.pop("config"),
        lambda d: d["versions"].pop("scipy"),
    ):
        broken = copy.deepcopy(doc)
        breaks(broken)
        with pytest.raises(SchemaError):
            validate(broken, CAMPAIGN_SCHEMA)


def test_cases_are_drawn_from_the_seed() -> None:
    cfg = CampaignConfig(episodes=196, seed=5, box_fraction=0.2, obstacle_fraction=0.2, progress=False)
    cases = make_cases(cfg, with_lookahead=False)
    assert len(cases) == 25 and sum(c.episodes for c in cases) == 196 and cases[-1].episodes == 4
    again = make_case(cfg, 3, with_lookahead=False)
    assert (again.label, again.seed, again.operator) == (cases[3].label, cases[3].seed, cases[3].operator)
    np.testing.assert_array_equal(again.env_kwargs.get("S"), cases[3].env_kwargs.get("S"))
    assert {c.operator for c in cases} == set(ADVERSARIES)
    rnd = [c for c in cases if c.family == "random"]
    assert {c.n for c in rnd} == {2, 3, 4} and {c.input_scale for c in rnd} == {1.0, 2.0, 5.0}
    assert all(max(4, c.n + 1) <= c.m <= 12 and c.env_kwargs["S"].shape == (c.m, c.n) for c in rnd)
    assert {c.unstable for c in rnd} == {True, False}
    assert {"Box-v0", "Obstacle-v0"} <= {c.family for c in cases}
    # a shorter campaign is a prefix (the last case may be shorter); the lookahead changes only its cases
    longer = dataclasses.replace(cfg, episodes=10_000)
    prefix = [make_case(longer, k, False) for k in range(25)]
    assert [(c.label, c.seed) for c in cases] == [(c.label, c.seed) for c in prefix]
    look = dataclasses.replace(cfg, lookahead_fraction=0.3)
    ops = [make_case(look, k, True).operator for k in range(25)]
    assert LOOKAHEAD in ops and not make_case(look, ops.index(LOOKAHEAD), True).vectorized
    assert all(o == LOOKAHEAD or o == c.operator for o, c in zip(ops, cases))


@pytest.mark.parametrize("fraction", [0.02, 0.05, 0.3, 1 / 3, 0.999])
def test_lookahead_share_formula_at_scale(fraction: float) -> None:
    """Over a 10,000-episode campaign's 1,250 cases (and each prefix), floor(n f) lookahead cases:
    the rule alone, without building the cases (make_case draws a system per case)."""
    from evaluation.campaign import is_lookahead_case

    picked = np.cumsum([is_lookahead_case(k, fraction) for k in range(1250)])
    expected = [int((n + 1) * fraction + 1e-9) for n in range(1250)]
    assert picked.tolist() == expected


@pytest.mark.parametrize("episodes, fraction, expected", [
    (50, 0.05, 0),  # 7 cases: none (a draw gave one case of 8 episodes, 16%, at 0.05)
    (400, 0.05, 2), (196, 0.3, 7), (80, 0.0, 0), (80, 1.0, 10),
])
def test_lookahead_cases_respect_their_share(episodes: int, fraction: float, expected: int) -> None:
    """The lookahead cases are spread evenly: floor(n f) of the n cases, at most the share of the
    episodes, and the same in a longer campaign's prefix."""
    from evaluation.campaign import is_lookahead_case, n_cases

    cfg = CampaignConfig(episodes=episodes, lookahead_fraction=fraction, progress=False)
    cases = make_cases(cfg, with_lookahead=True)
    look = [c for c in cases if c.operator == LOOKAHEAD]
    assert len(look) == expected == int(n_cases(cfg) * fraction + 1e-9)
    assert sum(c.episodes for c in look) <= fraction * episodes + 1e-9
    longer = dataclasses.replace(cfg, episodes=4 * episodes)
    assert [make_case(longer, c.index, True).operator for c in cases] == [c.operator for c in cases]
    assert [is_lookahead_case(k, fraction) for k in range(len(cases))] == [c.operator == LOOKAHEAD for c in cases]


def test_unfiltered_wall_pusher_on_an_unstable_plant_violates() -> None:
    res = run_case(_unstable_case(), "state", max_steps=60)
    assert res.filtered.refused is None and res.unfiltered.refused is None
    assert sum(res.unfiltered.violating_inner_steps) > 0 and min(res.unfiltered.worst_margin) < 0
    assert sum(res.filtered.interventions) > 0  # the filter engaged (its safety is asserted elsewhere)
    assert res.unfiltered.interventions == [0, 0] and res.unfiltered.steps == [60, 60]


def test_refusals_are_counted_and_other_errors_propagate() -> None:
    cfg = CampaignConfig(**{**TINY, "episodes": 6, "filter_kwargs": {"b1": 0.5, "b2": 0.4}})
    camp = run_safety_campaign(cfg)
    refused = camp.refusals
    assert len(refused) == 3 and {f["arm"] for f in refused} == {"filtered"}
    assert all("b2 must be larger than b1" in f["message"] and "\n" not in f["message"] for f in refused)
    assert {f["label"] for f in refused} == {c.label for c in camp.cases}
    rows = camp.episode_rows
    assert {r["arm"] for r in rows} == {"unfiltered"} and len(rows) == 6  # the unfiltered arm still ran
    with pytest.raises(TypeError):  # not a refusal: an unknown parameter is a bug of the caller
        run_case(_unstable_case(), "state", {"no_such_parameter": 1.0}, max_steps=5)


def test_vector_cases_equal_single_envs() -> None:
    """One operator per env: the batched case equals single envs with the same seeds (discrete
    outcomes exactly, margins up to rounding), also when episodes end early (no autoreset step counted)."""
    cases = [dataclasses.replace(_unstable_case(op, episodes=3), index=i) for i, op in enumerate(ADVERSARIES)]
    cases.append(_unstable_case("wall_pusher", episodes=3, terminate_on_violation=True))
    for case in cases:
        vec = run_case(case, "state", max_steps=40, vectorized=True)
        single = run_case(case, "state", max_steps=40, vectorized=False)
        for arm in ("filtered", "unfiltered"):
            v, s = getattr(vec, arm), getattr(single, arm)
            for f in ("steps", "violating_inner_steps", "intervened_steps", "interventions", "guard_fires", "diverged"):
                assert getattr(v, f) == getattr(s, f), (case.operator, arm, f)
            np.testing.assert_allclose(v.worst_margin, s.worst_margin, rtol=1e-6, atol=1e-9)
    early = run_case(cases[-1], "state", max_steps=40).unfiltered
    assert max(early.steps) < 40 and all(v > 0 for v in early.violating_inner_steps)


def test_workers_give_the_same_result(tiny, tmp_path: Path) -> None:
    _, one = tiny
    camp = run_safety_campaign(CampaignConfig(**{**TINY, "workers": 2}))
    _, two = write_campaign_report(tmp_path, camp, command="test")
    assert two["run"]["workers"] == 2
    strip = lambda d: {k: v for k, v in d.items() if k not in RUN_INFO_KEYS}  # noqa: E731
    assert strip(one) == strip(two)


@pytest.mark.skipif(not lookahead_available(), reason="lookahead_attacker is not registered")
def test_lookahead_cases_run_on_single_envs() -> None:
    case = _unstable_case(LOOKAHEAD, episodes=1)
    assert not case.vectorized
    res = run_case(case, "state", max_steps=3)
    assert res.filtered.steps == [3] and res.unfiltered.steps == [3]


def test_cli_help_and_bad_values(capsys) -> None:
    r = subprocess.run([sys.executable, "evaluate.py", "campaign", "--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for opt in ("--episodes N", "--out DIR", "--seed S", "--filter NAME", "--workers W", "--max-steps T",
                "--lookahead-fraction F", "lookahead_attacker"):
        assert opt in r.stdout, opt
    sys.path.insert(0, str(ROOT))
    try:
        import evaluate
    finally:
        sys.path.pop(0)
    for args, message in ((["--filter", "magic"], "unknown filter(s) ['magic']"),
                          (["--episodes", "0"], "episodes must be an int >= 1"),
                          (["--filter-kwargs", "[1]"], "--filter-kwargs must be a JSON object")):
        with pytest.raises(SystemExit) as exc:
            evaluate.main(["campaign", "--out", "/nonexistent/never", *args])
        assert exc.value.code == 2, args
        assert message in capsys.readouterr().err, args
