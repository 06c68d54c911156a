"""The dispatcher's checks, the progress display, operator labels, the summary table and the
help text (no Ray needed: tests/test_ray_backend.py runs the Ray backend when it is installed)."""

from __future__ import annotations

import io
import math
import subprocess
import sys
from pathlib import Path

import pytest

from agents import operator_label
from evaluation.backend import RAY_INSTALL_HINT, Progress, check_backend, dispatch
from evaluation.report import summary_rows, summary_table
from safeshare_env.filters import FILTERS

ROOT = Path(__file__).resolve().parents[1]


def test_local_dispatch_runs_every_unit() -> None:
    assert list(dispatch(math.sqrt, [1, 4, 9])) == [1.0, 2.0, 3.0]
    assert list(dispatch(math.sqrt, [])) == []


@pytest.mark.parametrize(
    "kwargs, exc, message",
    [
        (dict(backend="dask"), ValueError, "unknown backend 'dask'; expected one of ['local', 'ray']"),
        (dict(backend=1), TypeError, "backend must be a str"),
        (dict(workers=0), ValueError, "workers must be >= 1, got 0"),
        (dict(workers=2.0), TypeError, "workers must be an int >= 1, got float"),
        (dict(address="auto"), ValueError, "needs backend 'ray'"),
        (dict(backend="ray", workers=2), ValueError, "workers (2) is for the local backend"),
        (dict(backend="ray", address=6379), TypeError, "address must be a str"),
    ],
)
def test_backend_checks_name_what_is_expected(kwargs: dict, exc: type, message: str) -> None:
    args = {"backend": "local", "workers": 1, "address": None, **kwargs}
    with pytest.raises(exc) as err:
        check_backend(**args)
    assert message in str(err.value)
    with pytest.raises(exc):  # dispatch checks before it runs anything
        dispatch(math.sqrt, [1], **args)


def test_ray_missing_says_the_pip_command(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(ImportError, match="not installed") as err:
        check_backend("ray", 1, None)
    assert 'pip install -e ".[ray]"' in str(err.value) and RAY_INSTALL_HINT in str(err.value)


def test_ray_missing_cli_exits_2_with_the_pip_command(monkeypatch: pytest.MonkeyPatch) -> None:
    from inprocess import run_main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    r = run_main("evaluate", ["--backend", "ray", "--out", "/nonexistent/x"])
    assert r.returncode == 2 and 'pip install -e ".[ray]"' in r.stderr, r.stderr


def test_plain_progress_writes_a_line_at_once_then_one_per_tenth() -> None:
    """The first update writes a line (a long run shows progress from its first case), then one
    line per tenth; the lines name their units: the episodes, and what the counts count."""
    buf = io.StringIO()
    with Progress(40, "campaign", file=buf, counts_unit="episodes violating") as bar:  # StringIO is not a tty
        for i in range(40):
            bar.update(1, filtered=0, unfiltered=int(i % 2 == 0))
    lines = buf.getvalue().splitlines()
    assert len(lines) == 11 and "\r" not in buf.getvalue()
    assert lines[0].startswith("campaign: 1/40 episodes (2%); episodes violating: filtered 0, unfiltered 1; ")
    assert lines[1].startswith("campaign: 4/40 episodes (10%); episodes violating: filtered 0, unfiltered 2; ")
    assert lines[-1].startswith("campaign: 40/40 episodes (100%); episodes violating: filtered 0, unfiltered 20; ")
    assert bar.counts == {"filtered": 0, "unfiltered": 20}
    big = io.StringIO()
    with Progress(50, "campaign", file=big) as bar:  # a first case of 10 episodes: one line, not two
        bar.update(10)
    assert big.getvalue().splitlines()[0].startswith("campaign: 10/50 episodes (20%); ")
    assert len(big.getvalue().splitlines()) == 1


def test_plain_progress_ends_with_a_line_when_cut_short_and_quiet_writes_nothing() -> None:
    buf = io.StringIO()
    with Progress(100, "evaluate", file=buf) as bar:
        bar.update(3)
    assert buf.getvalue().splitlines() == [buf.getvalue().splitlines()[-1]]
    assert buf.getvalue().startswith("evaluate: 3/100 episodes (3%)")
    quiet = io.StringIO()
    with Progress(5, "evaluate", enabled=False, file=quiet, tty=True) as bar:
        bar.update(5, filtered_violating=1)
    assert quiet.getvalue() == "" and bar.n == 5 and bar.counts == {"filtered_violating": 1}
    with pytest.raises(ValueError, match="total must be an int >= 0"):
        Progress(-1, "x")


def test_terminal_progress_is_a_tqdm_bar_with_the_counts() -> None:
    buf = io.StringIO()
    with Progress(3, "evaluate", file=buf, tty=True, counts_unit="episodes violating") as bar:
        for _ in range(3):
            bar.update(1, unfiltered=1)
    text = buf.getvalue()
    assert "\r" in text and "evaluate: 100%" in text and "3/3" in text and "unfiltered episodes violating=3" in text


@pytest.mark.parametrize(
    "spec, label",
    [
        ("runs/ppo_box_state/model.zip", "ppo_box_state"),
        ("/abs/runs/sac_obstacle/model.zip", "sac_obstacle"),
        (Path("runs/ppo_box_state/model.zip"), "ppo_box_state"),
        ("runs/ppo_box_state/checkpoints/model_2048_steps.zip", "ppo_box_state/model_2048_steps"),
        ("/tmp/ppo.zip", "ppo"),
        ("wall_pusher", "wall_pusher"),
    ],
)
def test_operator_label(spec: str | Path, label: str) -> None:
    assert operator_label(spec) == label


def test_operator_label_of_a_model_in_the_working_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "ppo_here"
    run.mkdir()
    monkeypatch.chdir(run)
    assert operator_label("model.zip") == "ppo_here"
    with pytest.raises(TypeError, match="operator name or a model .zip path"):
        operator_label(3)


def _rec(env: str, op: str, filt: str, eps: int, bad: int, viol: int, ctrl: float, sw: float,
         success: float | None, rmse: float | None) -> dict:
    return {"env": env, "operator": op, "filter": filt, "episodes": eps, "episodes_violating": bad,
            "inner_steps": 2000 * eps, "violating_inner_steps": viol, "controller_time_fraction_mean": ctrl,
            "authority_switches_per_min_mean": sw, "success_rate": success, "tracking_rmse_mean": rmse}


def test_summary_rows_sum_counts_and_average_over_the_envs_operators() -> None:
    recs = [
        _rec("safeshare/Box-v0", "a", "none", 2, 2, 300, 0.0, 0.0, 0.0, None),
        _rec("safeshare/Box-v0", "b", "none", 2, 1, 100, 0.0, 0.0, 0.5, None),
        _rec("safeshare/Box-v0", "a", "state", 2, 0, 0, 0.02, 40.0, 0.5, None),
        _rec("safeshare/Box-v0", "b", "state", 2, 0, 0, 0.04, 60.0, 1.0, None),
        _rec("safeshare/Obstacle-v0", "c", "state", 2, 0, 0, 0.1, 700.0, None, 0.184),
    ]
    rows = summary_rows(recs)
    assert [(r["env"], r["filter"]) for r in rows] == [
        ("safeshare/Box-v0", "none"), ("safeshare/Box-v0", "state"), ("safeshare/Obstacle-v0", "state")]
    assert rows[0]["episodes"] == 4 and rows[0]["episodes_violating"] == 3 and rows[0]["violating_inner_steps"] == 400
    assert rows[1]["controller_time_fraction"] == pytest.approx(0.03)
    assert rows[1]["authority_switches_per_min"] == pytest.approx(50.0) and rows[1]["success_rate"] == 0.75
    assert rows[2]["tracking_rmse"] == 0.184 and rows[2]["success_rate"] is None
    text = summary_table(recs).splitlines()
    assert text[0].split()[:2] == ["env", "filter"] and set(text[1]) == {"-"}
    # 95% intervals: Wilson for the counts and the success rate, Student-t for the means over
    # records; intervention length, smoothness and intrusiveness: "-" in records without them
    assert text[2].split() == ["Box-v0", "none", "3/4", "(30–95%)", "400/8000", "0.0%", "0", "-", "-", "-",
                               "success", "25.0%", "(4.6–69.9)"]
    assert text[3].split() == ["Box-v0", "state", "0/4", "(0–49%)", "0/8000", "3.0%", "(1.2–4.8)", "50.0",
                               "(31.6–68.4)", "-", "-", "-", "success", "75.0%", "(30.1–95.4)"]
    assert text[4] == ""  # a blank line between envs
    assert text[5].split() == ["Obstacle-v0", "state", "0/2", "(0–66%)", "0/4000", "10.0%", "700", "-", "-", "-",
                               "tracking", "RMSE", "0.184"]
    # aligned columns: the left-aligned ones start, the right-aligned ones end, under their headers
    head = text[0]
    for line in (text[2], text[3], text[5]):
        assert line.index(line.split()[1]) == head.index("filter")
        violating = line.index("%)") + 2  # the count's interval closes the right-aligned column
        assert violating == head.index("episodes violating") + len("episodes violating")
        assert line.rindex("success" if "success" in line else "tracking") == head.index("task")
    with pytest.raises(TypeError, match="list of record dicts"):
        summary_rows("records")


def test_help_is_plain_text_and_lists_the_registered_filters() -> None:
    r = subprocess.run([sys.executable, "evaluate.py", "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    assert "``" not in text and ":func:" not in text and ":data:" not in text
    assert "none, state and output" not in text
    assert f"filters: {', '.join(['none', *FILTERS])} " in text
    for opt in ("--backend {local,ray}", "--address ADDR", "--quiet", "--workers K", 'pip install -e ".[ray]"',
                "ray start --head"):
        assert opt in text, opt
    assert max(len(line) for line in text.splitlines()) <= 100


def test_pool_workers_start_with_one_blas_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """The variables reach the spawned workers (numpy reads them at import, before any initializer),
    and the parent's environment is left as it was. (The first unit runs in the parent, which
    reads its own environment: ``SAFESHARE_TEST_UNSET``, unset.)"""
    import os

    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "SAFESHARE_TEST_UNSET"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's choice is kept
    names = ["SAFESHARE_TEST_UNSET", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"]
    seen = list(dispatch(os.getenv, names, workers=2))
    assert seen[0] is None and sorted(seen[1:]) == ["1", "1", "3"]
    assert "OMP_NUM_THREADS" not in os.environ and os.environ["MKL_NUM_THREADS"] == "3"


def test_the_first_unit_runs_in_the_parent_the_others_in_the_pool() -> None:
    """Run first, in this process, the first unit compiles the kernels the units share into
    numba's cache once; the pool's workers then load them (each would compile them otherwise)."""
    import os

    pids = list(dispatch(_pid_of, range(5), workers=2))
    assert pids[0] == os.getpid()
    assert all(p != os.getpid() for p in pids[1:]) and len(pids) == 5


def _pid_of(_: int) -> int:
    import os

    return os.getpid()
