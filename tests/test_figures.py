"""The figures: what a reader sees, checked on the matplotlib objects before they are saved
(small synthetic episodes and records, no simulation of a filter)."""

from __future__ import annotations

import gymnasium as gym
import matplotlib
import numpy as np
import pytest

import safeshare_env  # noqa: F401  (registers the ids)
from evaluation import figures, paper
from evaluation.metrics import EpisodeResult
from safeshare_env.sets import AdmissibleSet, box_17, set_18

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

BOX = "safeshare/Box-v0"
OBSTACLE = "safeshare/Obstacle-v0"


def _episode(env_id: str, filt: str | None, positions: np.ndarray, violations: np.ndarray | None = None,
             operator: str = "op") -> EpisodeResult:
    steps = len(positions) - 1
    aset = gym.make(env_id).unwrapped.set
    return EpisodeResult(
        env_id=env_id, operator=operator, safety_filter=filt, seed=0, episode=0, dt=0.05, n_inner=10,
        positions=positions, violations=np.zeros(steps, int) if violations is None else violations,
        intervened=np.zeros(steps, bool), margins=aset.margin(positions[1:]), intrusion=np.zeros(steps),
        rewards=np.zeros(steps), tracking_errors=np.zeros(0), final_success=False, controller_inner_steps=None,
    )


def _box_episodes() -> dict[str, dict[str, EpisodeResult]]:
    """An unfiltered path that leaves P_a through p1 = -1 to p1 = -1.83 (depth 0.83), a filtered
    one that stops at the wall."""
    t = np.linspace(0.0, 1.0, 41)[:, None]
    start = np.array([1.5, 1.0])
    out = start + t * (np.array([-1.83, 1.0]) - start)
    inside = start + t * (np.array([-0.95, 1.0]) - start)
    viol = (out[1:, 0] < -1.0).astype(int) * 10
    return {"op": {"none": _episode(BOX, None, out, viol), "state": _episode(BOX, "state", inside)}}


def _bbox(artist, fig):
    return artist.get_window_extent(fig.canvas.get_renderer())


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


# -- rates and scales ------------------------------------------------------------------------------
def test_wilson_interval_stays_in_unit_interval_and_covers_the_rate():
    for n in (1, 2, 5, 20):
        for k in range(n + 1):
            lo, hi = figures.wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            assert hi - lo > 0  # never an empty interval, even at 0 or n successes
    lo, hi = figures.wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert figures.wilson_interval(0, 2)[0] == 0.0 and figures.wilson_interval(2, 2)[1] == 1.0
    with pytest.raises(ValueError, match="successes"):
        figures.wilson_interval(3, 2)
    with pytest.raises(ValueError, match="whole"):
        figures.wilson_interval(1.5, 3)
    assert figures.wilson_interval(3, 20, z=2.576)[1] > figures.wilson_interval(3, 20)[1]  # 99% is wider


def test_choose_scale_takes_log_only_when_values_span_decades():
    assert figures.choose_scale([1.0, 2.0, 10.0]) == ("linear", {})
    assert figures.choose_scale([0.0, 0.0]) == ("linear", {})
    assert figures.choose_scale([0.5, 100.0]) == ("log", {})
    scale, kw = figures.choose_scale([0.0, 55.0, 2500.0])  # zeros (unfiltered switches) stay on the axis
    assert scale == "symlog" and kw["linthresh"] == 55.0
    scale, kw = figures.choose_scale([1e-15, 0.02, 1.0])  # round-off does not stretch the axis
    assert scale == "symlog" or scale == "log"
    assert figures.choose_scale([-7000.0, -10.0, 0.0])[0] == "symlog"


# -- the plane --------------------------------------------------------------------------------------
def test_clip_polygon_and_the_exact_walls():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    half = figures.clip_polygon(square, [[1.0, 0.0]], [-0.5])  # p1 - 0.5 <= 0
    x, y = half[:, 0], half[:, 1]
    assert 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))) == pytest.approx(0.5)
    assert len(figures.clip_polygon(square, [[1.0, 0.0]], [2.0])) == 0  # p1 <= -2: nothing left
    inside, obstacles = figures.admissible_polygons(AdmissibleSet(*set_18()), (1.0, 5.0, 0.0, 4.0))
    assert inside[:, 1].max() == pytest.approx(3.0)  # cut at the wall p2 = 3
    assert len(obstacles) == 1 and len(obstacles[0]) == 4  # the diamond, exactly


def test_fit_view_contains_the_walls_and_not_far_more():
    aset = AdmissibleSet(*box_17())
    region = (np.array([-1.0, -0.5]), np.array([3.0, 4.0]))
    x0, x1, y0, y1 = figures.fit_view(aset, region)
    assert -1.6 < x0 < -1.0 and -1.1 < y0 < -0.5 and 4.0 < y1 < 4.6  # every wall, a strip outside
    assert 3.0 < x1 < 3.6  # the open side: the region of play
    # a violating point far outside does not widen the view; one inside P_a far away is capped
    assert figures.fit_view(aset, region, [[-30.0, 50.0]]) == (x0, x1, y0, y1)
    assert figures.fit_view(aset, region, [[100.0, 1.0]])[1] < 3.0 + 0.25 * 4.5 + 0.5


def test_violation_depth_and_note():
    aset = AdmissibleSet(*box_17())
    assert figures.violation_depth(aset, [[0.0, 0.0], [-1.83, 1.0]]) == pytest.approx(0.83)
    assert figures.violation_depth(aset, [[0.0, 0.0]]) == 0.0
    assert figures.violation_note("none", 0.83, 874) == "none: left $P_a$ by up to 0.83 (874 violating inner steps)"
    assert figures.violation_note("state", 0.0, 0) == ""


# -- the report's figures ---------------------------------------------------------------------------
def test_paths_figure_marks_goal_walls_depth_and_keeps_the_legend_outside():
    eps = _box_episodes()
    fig = figures.paths_figure(BOX, eps, ["none", "state"])
    try:
        assert isinstance(fig, matplotlib.figure.Figure)
        ax = fig.axes[0]
        fig.canvas.draw()
        # the legend is the figure's, outside every axes
        assert len(fig.legends) == 1 and not ax.get_legend()
        assert not _overlaps(_bbox(fig.legends[0], fig), _bbox(ax, fig))
        # the view: P_a's three walls with a strip of the outside, not far more
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert -1.6 < x0 < -1.0 and -1.1 < y0 < -0.5 and 4.0 < y1 < 4.6
        walls = [ln for ln in ax.get_lines() if ln.get_color() == "k" and ln.get_marker() == "None"]
        assert len(walls) == 3
        aset = gym.make(BOX).unwrapped.set
        for ln in walls:  # on the boundary of P_a
            assert np.allclose(aset.margin(ln.get_xydata()), 0.0, atol=1e-9)
        # the episode's goal (env.reset(seed=0)) is marked, and the start
        goal = gym.make(BOX).unwrapped.reset(seed=0)[1]["goal"]
        stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
        assert len(stars) == 1 and np.allclose(np.ravel(stars[0].get_xydata()), goal)
        assert any(ln.get_marker() == "o" and len(ln.get_xydata()) == 1
                   and np.allclose(np.ravel(ln.get_xydata()), [1.5, 1.0]) for ln in ax.get_lines())
        # how deep the violating path went, on the panel; the filtered one is clean
        title = ax.get_title(loc="left")
        assert "none: left $P_a$ by up to 0.83 (" + str(int(eps["op"]["none"].violations.sum())) in title
        assert "state: 0 violating inner steps" in title
    finally:
        plt.close(fig)


def test_paths_figure_draws_the_obstacle_and_the_reference():
    t = np.linspace(0.0, 1.0, 21)[:, None]
    path = np.array([3.8, 1.5]) + t * np.array([-0.2, 1.0])
    eps = {"circle_tracker": {"none": _episode(OBSTACLE, None, path), "state": _episode(OBSTACLE, "state", path)}}
    fig = figures.paths_figure(OBSTACLE, eps, ["none", "state"])
    try:
        ax = fig.axes[0]
        diamonds = [p for p in ax.patches if isinstance(p, matplotlib.patches.Polygon) and len(p.get_xy()) >= 4
                    and p.get_facecolor()[:3] == matplotlib.colors.to_rgb(figures.OUTSIDE_COLOR)]
        assert len(diamonds) == 1
        task = gym.make(OBSTACLE).unwrapped.task
        ref = [ln for ln in ax.get_lines() if len(ln.get_xydata()) > 100]
        assert len(ref) == 1
        r = np.linalg.norm(ref[0].get_xydata() - task.centre, axis=1)
        assert np.allclose(r, task.radius)
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert 3.0 < y1 < 3.5  # the wall p2 = 3 with a strip above it
        assert x0 < task.centre[0] - task.radius and x1 > task.centre[0] + task.radius
    finally:
        plt.close(fig)


def _records(env_id: str = BOX) -> list[dict]:
    recs = []
    for op, spread in (("a", 1.0), ("b", 40.0)):
        for f in ("none", "state"):
            none = f == "none"
            rec = {"env": env_id, "operator": op, "filter": f, "episodes": 2,
                   "episodes_violating": 2 if none else 0, "failure_rate": 1.0 if none else 0.0,
                   "success_rate": 0.5, "success_std": 0.5, "tracking_rmse_mean": None, "tracking_rmse_std": None}
            vals = {
                "violating_inner_steps_per_episode": (900.0 if none else 0.0, 100.0),
                "controller_time_fraction": (0.0 if none else 0.9, 0.0 if none else 0.3),
                "authority_switches_per_min": (0.0 if none else 50.0 * spread, 10.0),
                "intrusiveness": (0.0 if none else 2.0, 3.0),
                "return": (-500.0, 100.0),
                "path_deviation": (0.0 if none else 0.1, 0.2),
                "compute_us_per_inner_step": (20.0 if op == "a" else 2000.0, 5.0),
            }
            for k, (m, s) in vals.items():
                rec[f"{k}_mean"], rec[f"{k}_std"] = m, s
            recs.append(rec)
    return recs


def _panel(fig, title: str):
    hits = [ax for ax in fig.axes if ax.get_title().startswith(title)]
    assert len(hits) == 1, [ax.get_title() for ax in fig.axes]
    return hits[0]


def _error_bar_ends(ax) -> np.ndarray:
    ys = [seg[:, 1] for c in ax.containers if isinstance(c, matplotlib.container.ErrorbarContainer)
          for coll in c.lines[2] for seg in coll.get_segments()]
    return np.concatenate(ys)


def test_metrics_figure_clips_rates_and_chooses_log_scales():
    fig = figures.metrics_figure(_records(), BOX, ["a", "b"], ["none", "state"], episodes=2)
    try:
        for title in ("task: success", "episodes violating", "controller authority"):
            ax = _panel(fig, title)
            lo, hi = ax.get_ylim()
            assert lo == 0.0 and hi <= 1.05
            ends = _error_bar_ends(ax)
            assert ends.min() >= 0.0 and ends.max() <= 1.0  # mean ± std would give 0.5 ± 0.5, 0.9 + 0.3
        success = _error_bar_ends(_panel(fig, "task: success"))
        assert np.allclose(sorted(set(np.round(success, 4))), [0.0945, 0.9055])  # Wilson, 1 of 2
        # switches/min from 50 to 2000 with the unfiltered zeros: a symlog axis; ~2 span: linear
        assert _panel(fig, "authority switches").get_yscale() == "symlog"
        assert _panel(fig, "intrusiveness").get_yscale() == "linear"
        compute = _panel(fig, "compute")  # 20 to 2000 µs, all positive: a log axis holding every bar
        lo, hi = compute.get_ylim()
        assert compute.get_yscale() == "log" and lo < 20.0 and hi > 2000.0
        # non-negative metrics: no error bar below 0
        assert _error_bar_ends(_panel(fig, "intrusiveness")).min() >= 0.0
        # zero bars carry the filter's marker on the axis, the legend is outside every panel, no panel of a
        # metric the records lack
        viol = _panel(fig, "violations")
        zeros = [ln for ln in viol.lines if ln.get_marker() == figures.filter_marker("state")]
        assert zeros and all(np.all(ln.get_ydata() == 0) for ln in zeros) and not viol.texts
        fig.canvas.draw()
        for ax in fig.axes:
            if ax.get_visible() and ax.axison:
                assert not _overlaps(_bbox(fig.legends[0], fig), _bbox(ax, fig))
        assert not any(ax.get_title().startswith("input smoothness") for ax in fig.axes)
    finally:
        plt.close(fig)


def test_metrics_figure_shows_optional_metrics_and_checks_records():
    recs = _records()
    for r in recs:
        r["input_smoothness_mean"], r["input_smoothness_std"] = 3.0, 1.0
    fig = figures.metrics_figure(recs, BOX, ["a", "b"], ["none", "state"], episodes=2)
    try:
        assert _panel(fig, "input smoothness").get_ylabel().endswith("(input units / s)")
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="no record"):
        figures.metrics_figure(recs, BOX, ["a", "c"], ["none", "state"], episodes=2)


def test_authority_figure_has_units_and_an_outside_legend():
    rows = [("a / state", "state", 10.0, 0.005, [(1.0, 2.0)]), ("a / cbf", "cbf", 10.0, 0.005, [])]
    fig = figures.authority_figure(rows, ["none", "state", "cbf"], "authority")
    try:
        ax = fig.axes[0]
        assert ax.get_xlabel() == "time t (s)" and ax.get_xlim() == (0.0, 10.0)
        fig.canvas.draw()
        assert not _overlaps(_bbox(fig.legends[0], fig), _bbox(ax, fig))
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert labels == ["operator in authority", "controller (state)", "controller (cbf)"]
    finally:
        plt.close(fig)
    with pytest.raises(ValueError):
        figures.authority_figure([], ["none"], "x")


def test_filter_colours_are_fixed_per_filter():
    assert figures.filter_color("state") == figures.FILTER_COLORS["state"]
    a = figures.filter_color("state[release=predictive]", ["none", "state", "state[release=predictive]", "x"])
    b = figures.filter_color("x", ["none", "state", "state[release=predictive]", "x"])
    assert a != b and b not in figures.FILTER_COLORS.values()


DEFAULT_LABELS = ["none", "state", "state[release=predictive]", "state[release=dwell]", "output",
                  "output[release=predictive]", "cbf", "projection"]


def test_every_filter_has_its_own_colour_and_marker_in_every_figure():
    """Issue 25 item 5: one fixed (colour, marker) per filter, distinct within a figure, the same whatever
    the other labels of the figure are; other specs take free ones."""
    extra = ["state[eps=0.04]", "state[eps=0.05]", "cbf[gamma=2]", "output[guard=false]"]
    labels = DEFAULT_LABELS + extra
    styles = [figures.filter_style(f, labels) for f in labels]
    assert len({c for c, _ in styles}) == len(labels) and len({m for _, m in styles}) == len(labels)
    for f in DEFAULT_LABELS:
        assert figures.filter_style(f, labels) == figures.filter_style(f) == figures.filter_style(f, [f, "none"])
    assert figures.filter_style("state[eps=0.04]") == figures.filter_style("state[eps=0.04]", ["none", "state"])


def _crowded_records(ops: list[str]) -> list[dict]:
    """The default figures' records: 8 filters, zero bars everywhere, values spanning decades from 0
    (symlog axes, of both signs), tiny positive values (log axes)."""
    recs = []
    for i, op in enumerate(ops):
        for j, f in enumerate(DEFAULT_LABELS):
            rec = {r: v for r, v in _records()[0].items() if r not in ("operator", "filter")}
            rec.update(operator=op, filter=f, episodes_violating=0, failure_rate=0.0,
                       violating_inner_steps_per_episode_mean=0.0, violating_inner_steps_per_episode_std=0.0,
                       intrusiveness_mean=[0.0, 1e-4, 10.0][(i + j) % 3], intrusiveness_std=0.0,
                       path_deviation_mean=[0.0, 1e-6, 0.1][(i + j) % 3], path_deviation_std=0.0,
                       return_mean=[-0.1, 0.0, -300.0][(i + j) % 3], return_std=0.0,
                       mean_intervention_length_mean=[1e-3, 0.3, 10.0][(i + j) % 3], mean_intervention_length_std=0.0)
            recs.append(rec)
    return recs


REACH_OPERATORS = ["goal_reacher", "reckless_reacher", "noisy", "sb3_ppo_reach", "sb3_ppo_reach_state",
                   "sb3_sac_reach", "sb3_sac_reach_state"]


def _tick_labels(ax) -> list:
    return [t for t in ax.get_xticklabels() + ax.get_yticklabels() if t.get_visible() and t.get_text()]


@pytest.mark.parametrize("ops", [REACH_OPERATORS, ["circle_tracker", "random_joystick", "wall_pusher"]])
def test_no_tick_label_overlaps_another_in_a_crowded_metrics_figure(ops: list[str]):
    """Issue 25 item 5: with Reach-v0's 7 operators (or Obstacle-v0's 3) and 8 filters, on linear, log and
    symlog axes, no two tick labels of a panel overlap (text extents after drawing), and no "0" texts
    pile up on zero bars."""
    fig = figures.metrics_figure(_crowded_records(ops), BOX, ops, DEFAULT_LABELS, episodes=20)
    try:
        assert {"symlog", "log"} <= {ax.get_yscale() for ax in fig.axes}
        fig.canvas.draw()
        for ax in fig.axes:
            if not ax.axison:
                continue
            boxes = [_bbox(t, fig) for t in _tick_labels(ax)]
            assert boxes, ax.get_title()
            for i, a in enumerate(boxes):
                for b in boxes[i + 1:]:
                    assert not _overlaps(a, b), (ax.get_title(), a, b)
            assert not [t for t in ax.texts if t.get_text() == "0"]
    finally:
        plt.close(fig)


def test_authority_figure_leaves_out_the_runs_without_a_controller_interval():
    rows = [("a / state (ep. 3)", "state", 10.0, 0.005, [(1.0, 2.0)])]
    fig = figures.authority_figure(rows, ["none", "state", "cbf"], "authority", idle=["a (cbf)", "b (every filter)"])
    try:
        assert len(fig.axes[0].get_yticklabels()) == 1
        assert "not shown, the operator in authority throughout: a (cbf); b (every filter)" in fig.axes[0].get_title(loc="left")
    finally:
        plt.close(fig)


def test_save_figure_writes_png_and_pdf_and_closes(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    path = figures.save_figure(fig, tmp_path / "f.png", formats=("png", "pdf"))
    assert path == tmp_path / "f.png"
    assert path.read_bytes()[:4] == b"\x89PNG" and (tmp_path / "f.pdf").read_bytes()[:4] == b"%PDF"
    assert not plt.fignum_exists(fig.number)
    assert figures.DPI >= 150


# -- the paper's figures -----------------------------------------------------------------------------
def test_fig2_starts_from_rest_and_says_so():
    assert paper.FIG2_START["p0"] == [1.0, 0.0] and not any(paper.FIG2_START["v0"])
    env = gym.make(BOX)
    env.reset(seed=0, options=paper.FIG2_START)
    assert np.array_equal(env.unwrapped.state, [1.0, 0.0, 0.0, 0.0])
    title = paper.fig2_title()
    assert "$p(0)$ = (1, 0) at rest" in title and "(-0.8, 1)" in title


def test_paper_paths_figure_notes_the_h_loop_depth_below_a_legend_outside():
    eps = _box_episodes()["op"]
    res = [paper.PathResult(None, eps["none"].positions, 4000, int(eps["none"].violations.sum()), 0, 40),
           paper.PathResult("state", eps["state"].positions, 4000, 0, 5, 40)]
    fig = paper.paths_figure(BOX, res, paper.fig2_title())
    try:
        ax = fig.axes[0]
        title = ax.get_title(loc="left")
        assert "h-loop: left $P_a$ by up to 0.83" in title and "s-loop (state): 0 violating inner steps" in title
        fig.canvas.draw()
        leg = _bbox(fig.legends[0], fig)
        assert leg.y1 <= _bbox(ax, fig).y0  # below the axes
        for text in [ax.xaxis.label, *ax.get_xticklabels()]:  # issue 25 item 5: not over the axis label
            assert not _overlaps(leg, _bbox(text, fig)), text.get_text()
        styles = {ln.get_label(): ln.get_linestyle() for ln in fig.legends[0].get_lines()}
        assert styles["h-loop, state feedback (unfiltered)"] == "-." and styles["s-loop, state feedback"] == ":"
    finally:
        plt.close(fig)


def test_fig1_figure_legend_outside_the_panels():
    fig = paper.fig1_figure(((0.0, 0.0), (1.0, 1.0)))
    try:
        fig.canvas.draw()
        leg = _bbox(fig.legends[0], fig)
        for ax in fig.axes:
            assert not _overlaps(leg, _bbox(ax, fig))
            assert ax.get_xlabel() == "position $p_1$"
    finally:
        plt.close(fig)
