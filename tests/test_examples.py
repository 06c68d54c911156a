"""The examples run as the README gives them (a few hundred steps each)."""

import csv
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CLEANRL = ["examples/cleanrl_ppo_continuous.py", "--total-timesteps", "512", "--num-envs", "2", "--num-steps", "128",
           "--num-minibatches", "4", "--update-epochs", "2"]


def _cleanrl(tmp_path, *args):
    res = subprocess.run([sys.executable, *CLEANRL, "--out", str(tmp_path), *args], cwd=ROOT, capture_output=True,
                         text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    with (tmp_path / "episodes.csv").open(newline="") as fh:
        return res, list(csv.DictReader(fh))


def test_cleanrl_port_logs_return_and_cost_behind_the_filter(tmp_path):
    """Gymnasium 1.x, same-step SyncVectorEnv: one row per finished episode (the two envs end at
    step 200 each, global step 400), with its raw return, cost and the filter's interventions."""
    res, rows = _cleanrl(tmp_path, "--env-id", "safeshare_env:safeshare/Box-state-v0")
    assert [r["global_step"] for r in rows] == ["400", "400"] and all(r["length"] == "200" for r in rows)
    assert all(float(r["return"]) < 0 and float(r["cost"]) == 0.0 and int(r["interventions"]) > 0 for r in rows)
    assert "episodic_cost=0" in res.stdout and "512 steps, 2 episodes, cost 0" in res.stdout
    assert (tmp_path / "agent.pt").is_file()


@pytest.mark.slow
def test_cleanrl_port_unfiltered_and_with_a_filter_on_a_base_id(tmp_path):
    _, rows = _cleanrl(tmp_path / "a", "--env-id", "safeshare/Box-v0")
    assert len(rows) == 2 and all(int(r["interventions"]) == 0 for r in rows)
    _, rows = _cleanrl(tmp_path / "b", "--env-id", "safeshare/Obstacle-v0", "--safety-filter", "cbf")
    assert all(float(r["cost"]) == 0.0 for r in rows)


def test_cleanrl_port_refuses_bad_settings(tmp_path):
    res = subprocess.run([sys.executable, *CLEANRL, "--num-minibatches", "3", "--out", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "must be a multiple of --num-minibatches (3)" in res.stderr
