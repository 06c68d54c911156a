"""The robustness sweep says where a filter is guaranteed (issue 23): its declared range is in
the table and shaded in the figure, with the peak input and speed per value."""

from __future__ import annotations

import json

import pytest

from evaluation.runner import EvalConfig
from evaluation.sweep import guaranteed, run_sweep


@pytest.mark.parametrize(
    "axis, value, label, env_kwargs, expected",
    [
        ("model_mismatch", 0.0, "state", None, True),
        ("model_mismatch", 0.1, "state", None, False),
        ("u_max", 20.0, "output", None, True),
        ("u_max", 20.0, "cbf", None, False),
        ("disturbance", 5.0, "state[disturbance_bound=5]", None, True),
        ("disturbance", 6.0, "state[disturbance_bound=5]", None, False),
        ("disturbance", 5.0, "output", None, False),
        ("measurement_noise", 0.01, "state[noise_bound=0.01]", {"noise": "bounded"}, True),
        ("measurement_noise", 0.01, "state[noise_bound=0.01]", {"noise": "gaussian"}, False),
        ("disturbance", 0.0, "none", None, False),
        ("disturbance", 0.0, "state[guard=False]", None, False),
    ],
)
def test_which_points_are_guaranteed(axis, value, label, env_kwargs, expected):
    assert guaranteed(axis, value, label, env_kwargs) is expected


def test_a_disturbance_sweep_marks_the_declared_range(tmp_path):
    cfg = EvalConfig(envs=["safeshare/Box-v0"], operators={"safeshare/Box-v0": ["wall_pusher"]},
                     filters=[None, "state", "state[disturbance_bound=300]"], episodes=1, progress=False,
                     env_kwargs={"disturbance_mode": "wall"})
    run_sweep("disturbance", [0.0, 300.0, 900.0], cfg, tmp_path)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    rows = {(r["value"], r["filter"]): r for r in doc["summary"]}
    assert [rows[(v, "state[disturbance_bound=300]")]["guaranteed"] for v in (0.0, 300.0, 900.0)] == [True, True, False]
    assert rows[(300.0, "state[disturbance_bound=300]")]["violating_inner_steps"] == 0
    assert rows[(300.0, "state")]["violating_inner_steps"] > 0  # the same push, undeclared
    assert rows[(300.0, "none")]["violating_inner_steps"] > 0
    for r in doc["summary"]:
        assert r["peak_speed"] >= 0.0 and r["peak_input_over_stick"] >= 0.0
    md = (tmp_path / "sweep.md").read_text()
    assert "| guaranteed |" in md and "| 300 | state[disturbance_bound=300] | yes |" in md
    assert (tmp_path / "sweep_disturbance.png").stat().st_size > 1000
