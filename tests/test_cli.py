import subprocess
import sys
from pathlib import Path

import pytest
from inprocess import run_main

ROOT = Path(__file__).resolve().parents[1]


def test_demo_cli_prints_filtered_zero_and_unfiltered_violations():
    out = subprocess.run(
        [sys.executable, "evaluate.py", "demo", "--episodes", "1"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    rows = [line.split("|") for line in out.stdout.splitlines() if line.startswith("| ") and "operator" not in line]
    assert len(rows) == 6
    for r in rows:
        op, filt, viol = r[1].strip(), r[2].strip(), int(r[5])
        if filt == "state":
            assert viol == 0, op
        if op == "wall_pusher" and filt == "none":
            assert viol > 0


def test_demo_rejects_bad_episodes():
    out = run_main("evaluate", ["demo", "--episodes", "0"])
    assert out.returncode == 2 and "--episodes must be >= 1" in out.stderr


def test_paper_cli_writes_figures_and_report(tmp_path):
    out = run_main("evaluate", ["paper", "--out", str(tmp_path)])
    assert out.returncode == 0, out.stderr
    for name in ("fig1.png", "fig2.png", "fig3.png", "paper.md"):
        assert (tmp_path / name).stat().st_size > 1000 or name == "paper.md"
    import json

    summary = json.loads((tmp_path / "paper.json").read_text())
    assert summary["fig2/none"]["violating_inner_steps"] > 0
    assert summary["fig3/none"]["violating_inner_steps"] > 0
    for key, rec in summary.items():
        if not key.endswith("/none"):
            assert rec["violating_inner_steps"] == 0, key


def _evaluate_module():
    sys.path.insert(0, str(ROOT))
    try:
        import evaluate
    finally:
        sys.path.pop(0)
    return evaluate


def test_local_runs_default_to_every_cpu_and_one_worker_opts_out(monkeypatch):
    """Issue 25 item 1: no --workers means one local process per CPU this process may use
    (``$SAFESHARE_WORKERS`` unset: the suite sets it to 1)."""
    import argparse
    import os

    from evaluation.backend import default_workers

    monkeypatch.delenv("SAFESHARE_WORKERS")
    evaluate = _evaluate_module()
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert default_workers() == cpus >= 1
    parser = argparse.ArgumentParser()
    assert evaluate._check_backend_args("local", None, None, parser) == cpus
    assert evaluate._check_backend_args("local", 1, None, parser) == 1


def test_help_names_every_default_whole(monkeypatch, capsys):
    """Issue 25 item 7: the help wraps between filter names, never inside one, and names the default envs."""
    import pytest

    from evaluation.runner import DEFAULT_ENVS, DEFAULT_FILTERS

    evaluate = _evaluate_module()
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit):
        evaluate.main(["--help"])
    text = capsys.readouterr().out
    words = set(text.replace(",", " ").replace(";", " ").replace("(", " ").replace(")", " ").split())
    for spec in DEFAULT_FILTERS:
        assert spec is None or spec in words, spec
    assert "both registered envs" not in text
    assert all(e.split("/")[-1] in words for e in DEFAULT_ENVS)
    assert "every CPU" in text and "--workers 1" in text


def test_the_default_worker_count_can_be_set_for_a_machine(monkeypatch):
    from evaluation.backend import default_workers

    monkeypatch.setenv("SAFESHARE_WORKERS", "3")
    assert default_workers() == 3
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv("SAFESHARE_WORKERS", bad)
        with pytest.raises(ValueError, match=f"SAFESHARE_WORKERS must be a whole number >= 1.*got '{bad}'"):
            default_workers()
