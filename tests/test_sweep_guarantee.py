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


def _sweep_row(value, filt, guaranteed, violating, peak=2.0, intr=0.5):
    return {"value": value, "filter": filt, "guaranteed": guaranteed, "episodes": 4, "episodes_violating": violating,
            "peak_input_over_stick": peak, "intrusiveness": intr}


def test_sweep_md_says_which_filters_keep_their_guarantee_and_flags_unbounded_inputs():
    """Issue 25 item 6: per value, kept / broken / measured filters, and a runaway input named."""
    from evaluation.sweep import UNBOUNDED_FACTOR, guarantee_lines, unbounded

    summary = [_sweep_row(0.0, "none", False, 4, peak=1.0), _sweep_row(0.0, "state", True, 0),
               _sweep_row(0.0, "cbf", False, 0), _sweep_row(0.4, "state", False, 0),
               _sweep_row(0.4, "projection", False, 3, peak=3.2e8, intr=5.6e3)]
    text = "\n".join(guarantee_lines("model_mismatch", [0.0, 0.4], summary))
    assert "- `model_mismatch` = 0: guaranteed and kept: `state`; no guarantee here, measured: `cbf` 0 violating." in text
    assert ("- `model_mismatch` = 0.4: guaranteed and kept: none; no guarantee here, measured: `state` 0 violating, "
            "`projection` 3/4 episodes violating.") in text
    assert "`projection` at 0.4 (peak 3.2e+08 sticks, mean ‖u_s − u_h‖ 5.6e+03)" in text
    assert unbounded(summary[-1]) and not unbounded(_sweep_row(0.0, "state", True, 0, peak=UNBOUNDED_FACTOR))
    broken = "\n".join(guarantee_lines("u_max", [None], [_sweep_row(None, "state", True, 1)]))
    assert "`u_max` = ∞" in broken and "guaranteed but violated" in broken


def test_sweep_figure_ticks_inf_as_infinity_and_keeps_the_legend_off_the_lines(tmp_path):
    """Issue 25 item 5: no saturation is ticked ∞ (not 3.00), one colour and marker per filter."""
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    from evaluation import sweep
    from evaluation.figures import filter_style

    filters = ["none", "state", "state[release=predictive]", "output", "cbf", "projection"]
    summary = [{**_sweep_row(v, f, f == "state", 0), "violating_inner_steps": 0, "controller_time_fraction": 0.1,
                "peak_speed": 1.0} for v in (1.0, 2.0, None) for f in filters]
    captured = {}
    real_save = sweep.save_figure

    def keep(fig: Figure, path, **kw):
        captured["fig"] = fig
        fig.canvas.draw()
        captured["ticks"] = [t.get_text() for t in fig.axes[0].get_xticklabels()]
        captured["lines"] = [(ln.get_color(), ln.get_marker()) for ln in fig.axes[0].get_lines()]
        captured["legend_in_axes"] = [ax.get_legend() is not None for ax in fig.axes]
        return real_save(fig, path, **kw)

    sweep.save_figure = keep
    try:
        sweep._figure(tmp_path, "u_max", [1.0, 2.0, None], filters, summary)
    finally:
        sweep.save_figure = real_save
        plt.close("all")
    assert captured["ticks"] == ["1", "2", "∞"]
    assert captured["lines"] == [filter_style(f, filters) for f in filters]
    assert len(set(captured["lines"])) == len(filters) and not any(captured["legend_in_axes"])
