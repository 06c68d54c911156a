"""``--backend ray``: the report, the campaign and the sweeps as Ray tasks give the local run's
metrics (timing apart), in-process and from the CLI through ``--address``. Skipped without Ray
(``pip install -e ".[ray]"``); CI installs only ``.[test]``."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from evaluation.backend import dispatch  # noqa: E402
from evaluation.metrics import strip_timing  # noqa: E402
from evaluation.runner import EvalConfig, evaluate  # noqa: E402
from evaluation.campaign import CampaignConfig, run_safety_campaign  # noqa: E402
from evaluation.campaign_report import RUN_INFO_KEYS, campaign_document  # noqa: E402
from evaluation.sweep import run_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY_EVAL = dict(envs=["safeshare/Box-v0", "safeshare/Obstacle-v0"],
                 operators={"safeshare/Box-v0": ["wall_pusher"], "safeshare/Obstacle-v0": ["circle_tracker"]},
                 filters=[None, "state"], episodes=2, seed=5, progress=False)
TINY_CAMPAIGN = dict(episodes=8, episodes_per_case=2, seed=7, max_steps=30, lookahead_fraction=0.0,
                     box_fraction=0.2, obstacle_fraction=0.2, progress=False)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[str]:
    """A local Ray of 2 CPUs for this module; yields its address for a CLI to connect to."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def test_dispatch_on_ray_returns_every_result_and_raises_the_units_error(local_ray: str) -> None:
    assert sorted(dispatch(math.sqrt, [9, 1, 4, 16, 25], backend="ray", max_in_flight=2)) == [1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="math domain error"):
        list(dispatch(math.sqrt, [1, -1], backend="ray"))


def test_evaluation_on_ray_equals_the_local_one(local_ray: str) -> None:
    local = evaluate(EvalConfig(**TINY_EVAL))
    on_ray = evaluate(EvalConfig(**TINY_EVAL, backend="ray"))
    assert len(local.records) == 4 and len(local.results) == len(on_ray.results) == 8
    assert strip_timing(on_ray.records) == strip_timing(local.records)
    assert [r.key for r in on_ray.results] == [r.key for r in local.results]  # in job order
    bad = {(r["env"], r["filter"]): r["episodes_violating"] for r in on_ray.records}
    assert bad[("safeshare/Box-v0", "none")] == 2 and bad[("safeshare/Box-v0", "state")] == 0


def test_campaign_on_ray_equals_the_local_one(local_ray: str) -> None:
    strip = lambda d: {k: v for k, v in d.items() if k not in RUN_INFO_KEYS}  # noqa: E731
    local = campaign_document(run_safety_campaign(CampaignConfig(**TINY_CAMPAIGN)), command="t")
    on_ray = campaign_document(run_safety_campaign(CampaignConfig(**TINY_CAMPAIGN, backend="ray")), command="t")
    assert on_ray["run"]["backend"] == "ray" and local["run"]["backend"] == "local"
    assert strip(on_ray) == strip(local)
    assert on_ray["totals"]["filtered"]["episodes"] == 8 and on_ray["totals"]["filtered"]["violating_inner_steps"] == 0


def test_sweep_on_ray_equals_the_local_one(local_ray: str, tmp_path: Path) -> None:
    base = EvalConfig(**{**TINY_EVAL, "envs": ["safeshare/Box-v0"], "episodes": 1})
    docs = []
    for name, cfg in (("local", base), ("ray", dataclasses.replace(base, backend="ray"))):
        run_sweep("model_mismatch", [0.0, 0.3], cfg, tmp_path / name)
        doc = json.loads((tmp_path / name / "sweep.json").read_text())
        for p in doc["points"]:
            p.pop("wall_time_s")
        docs.append(doc)
    assert docs[0] == docs[1]
    assert len(docs[0]["summary"]) == 4


def test_cli_runs_on_the_cluster_at_address(local_ray: str, tmp_path: Path) -> None:
    """``evaluate.py --backend ray --address ADDR`` connects to a running Ray (here the module's)."""
    args = ["--env", "Box-v0", "--operator", "wall_pusher", "--filters", "none,state", "--episodes", "2", "--seed", "5"]
    runs = {}
    for name, extra in (("ray", ["--backend", "ray", "--address", local_ray]), ("local", ["--quiet"])):
        r = subprocess.run([sys.executable, "evaluate.py", *args, *extra, "--out", str(tmp_path / name)], cwd=ROOT,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        runs[name] = (json.loads((tmp_path / name / "metrics.json").read_text()), r)
    (ray_doc, ray_run), (local_doc, local_run) = runs["ray"], runs["local"]
    assert ray_doc["settings"]["backend"] == "ray" and local_doc["settings"]["backend"] == "local"
    assert strip_timing(ray_doc["records"]) == strip_timing(local_doc["records"])
    assert "evaluate: 4/4 episodes (100%)" in ray_run.stderr and "evaluate:" not in local_run.stderr  # --quiet
    assert "Ray tasks" in (tmp_path / "ray" / "report.md").read_text()
