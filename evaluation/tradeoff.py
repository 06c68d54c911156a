"""Which filter, at what cost? The ranked trade-off that opens ``report.md``.

Per env, the filters are ranked by what they cost the operator, among those that kept every
episode inside ``P_a`` first: by intrusiveness (mean ``‖u_s − u_h‖``), then by the task metric.
Every number comes with its 95% interval: a Wilson interval for a rate over episodes
(:func:`~.figures.wilson_interval`), a Student-t interval of the mean over episodes for the
others (:func:`mean_interval`; episodes pooled over the env's operators, :func:`pooled`).

Two things a reader would otherwise ask about are said in the report itself:

- a *structural zero*: a task metric that is 0 under every filter, unfiltered included, is the
  task's, not a filter's (:func:`structural_notes`; on a goal task it counts the episodes whose
  goal the stick can hold at all, ``‖G g‖∞ <= input_scale``);
- switches/min is about twice interventions/min: every controller interval is one engage and one
  release (:data:`SWITCHES_NOTE`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

from .figures import wilson_interval

__all__ = ["SWITCHES_NOTE", "mean_interval", "pooled", "rank_filters", "tradeoff_sentence", "structural_notes",
           "holdable_goals", "tradeoff_figure"]

#: why the two authority rates differ by a factor of about 2
SWITCHES_NOTE = (
    "switches/min counts engage and release events, interventions/min the controller intervals (engage → "
    "release): each interval is two switches, so switches/min is about twice interventions/min (less when an "
    "interval is still open at the episode's end; more for a filter that switches between its controller's "
    "groups without releasing)."
)


def mean_interval(mean: float | None, std: float | None, n: int, level: float = 0.95) -> tuple[float, float] | None:
    """The Student-t interval of a mean over ``n`` episodes from its ``std`` (ddof 0, as the
    records keep it); ``(mean, mean)`` for one episode (no spread is known); None without a mean.

    Raises:
        ValueError: ``n < 1`` or ``level`` outside ``(0, 1)``.
    """
    if n < 1 or not 0.0 < level < 1.0:
        raise ValueError(f"need n >= 1 and 0 < level < 1, got n={n}, level={level}")
    if mean is None:
        return None
    if n == 1 or not std:
        return float(mean), float(mean)
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * float(std) * np.sqrt(n / (n - 1)) / np.sqrt(n)
    return float(mean - half), float(mean + half)


def pooled(records: Sequence[Mapping[str, Any]], name: str,
           weight: str = "episodes") -> tuple[float | None, float | None, int]:
    """``(mean, std, n)`` over the episodes of ``records`` (the operators of one env and filter):
    ``name + "_mean"`` and ``"_std"`` (ddof 0) pooled with ``weight`` episodes each."""
    rows = [(r[f"{name}_mean"], r.get(f"{name}_std") or 0.0, int(r.get(weight, r["episodes"])))
            for r in records if r.get(f"{name}_mean") is not None and int(r.get(weight, r["episodes"])) > 0]
    n = sum(w for _, _, w in rows)
    if n == 0:
        return None, None, 0
    m = sum(mu * w for mu, _, w in rows) / n
    var = sum(w * (s * s + (mu - m) ** 2) for mu, s, w in rows) / n
    return float(m), float(np.sqrt(max(var, 0.0))), n


def _task_key(row: Mapping[str, Any]) -> float:
    """Smaller is better: minus the success rate, or the tracking RMSE (0 without a task metric)."""
    if row.get("success_rate") is not None:
        return -float(row["success_rate"])
    if row.get("tracking_rmse") is not None:
        return float(row["tracking_rmse"])
    return 0.0


def rank_filters(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The filtered rows of one env (``summary_rows``), best first: those with no violating
    episode before the others, then fewer violating episodes, less intrusive, better task."""
    filtered = [r for r in rows if r["filter"] != "none"]
    return sorted(filtered, key=lambda r: (r["episodes_violating"] > 0, r["episodes_violating"],
                                           r["intrusiveness"] if r["intrusiveness"] is not None else np.inf,
                                           _task_key(r)))


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def _task_phrase(row: Mapping[str, Any]) -> str:
    if row.get("success_rate") is not None:
        lo, hi = row["success_ci"]
        return f"success {100 * row['success_rate']:.0f}% ({100 * lo:.0f}–{100 * hi:.0f}%)"
    if row.get("tracking_rmse") is not None:
        lo, hi = row["tracking_rmse_ci"]
        return f"tracking RMSE {_fmt(row['tracking_rmse'])} ({_fmt(lo)}–{_fmt(hi)})"
    return "no task metric"


def _cost_phrase(row: Mapping[str, Any]) -> str:
    parts = []
    if row["intrusiveness"] is not None:
        lo, hi = row["intrusiveness_ci"]
        parts.append(f"‖u_s − u_h‖ {_fmt(row['intrusiveness'])} ({_fmt(lo)}–{_fmt(hi)})")
    if row["controller_time_fraction"] is not None:
        parts.append(f"controller {100 * row['controller_time_fraction']:.1f}% of the time")
    parts.append(_task_phrase(row))
    return ", ".join(parts)


def tradeoff_sentence(env: str, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The ranked trade-off of one env as the sentences a user would write, then the ranking
    (markdown list items). ``rows``: that env's ``summary_rows`` (with their intervals)."""
    ranked = rank_filters(rows)
    if not ranked:
        return [f"**{env}**: no filter was run; nothing to rank."]
    base = next((r for r in rows if r["filter"] == "none"), None)
    safe = [r for r in ranked if r["episodes_violating"] == 0]
    eps = ranked[0]["episodes"]
    lead = f"**{env}**"
    if base is not None and base["episodes_violating"]:
        lead += (f": unfiltered, {base['episodes_violating']} of {base['episodes']} episodes left P_a "
                 f"({base['violating_inner_steps']} violating inner steps)")
    elif base is not None:
        lead += ": unfiltered, no episode left P_a (a filter can only cost the task here)"
    if safe:
        best = safe[0]
        kept = "every filter" if len(safe) == len(ranked) else f"{len(safe)} of {len(ranked)} filters"
        text = (f"{lead}; {kept} kept all {eps} episodes inside P_a. The one that costs the operator least is "
                f"`{best['filter']}`: {_cost_phrase(best)}"
                + (f", against {_task_phrase(base)} unfiltered" if base is not None else "") + ".")
        if len(safe) > 1:
            worst = safe[-1]
            text += f" The costliest safe one is `{worst['filter']}` ({_cost_phrase(worst)})."
    else:
        text = f"{lead}; no filter kept every episode inside P_a (the fewest violations first below)."
    unsafe = [r for r in ranked if r["episodes_violating"]]
    if unsafe:
        text += " Violations under " + ", ".join(
            f"`{r['filter']}` ({r['episodes_violating']}/{r['episodes']} episodes, "
            f"{r['violating_inner_steps']} inner steps)" for r in unsafe) + "."
    out = [text, ""]
    out += [f"{i}. `{r['filter']}`: {r['episodes_violating']}/{r['episodes']} episodes violating; {_cost_phrase(r)}"
            for i, r in enumerate(ranked, 1)]
    return out


def holdable_goals(env_id: str, seeds: Sequence[int], env_kwargs: Mapping[str, Any] | None = None) -> tuple[int, int]:
    """``(k, n)``: of the goals of ``seeds`` (``env.reset(seed)``), the ``k`` the operator's full
    stick can hold at rest, ``‖G g‖∞ <= input_scale``; ``(0, 0)`` for a task without a goal."""
    import gymnasium as gym

    env = gym.make(env_id, **dict(env_kwargs or {}))
    try:
        base = env.unwrapped
        G = np.asarray(base.plant.G, dtype=np.float64)
        k = n = 0
        for s in seeds:
            _, info = env.reset(seed=int(s))
            if info.get("goal") is None:
                return 0, 0
            n += 1
            k += bool(np.max(np.abs(G @ np.asarray(info["goal"], dtype=np.float64))) <= base.input_scale)
        return k, n
    finally:
        env.close()


def structural_notes(env_id: str, rows: Sequence[Mapping[str, Any]], seeds: Sequence[int],
                     env_kwargs: Mapping[str, Any] | None = None) -> list[str]:
    """The sentences that explain a task metric that is 0 under every filter, unfiltered included."""
    succ = [r["success_rate"] for r in rows if r.get("success_rate") is not None]
    if not succ or len(succ) != len(rows) or max(succ) > 0:
        return []
    k, n = holdable_goals(env_id, seeds, env_kwargs)
    why = (f" The full stick can hold the goal at rest (‖G g‖∞ ≤ input_scale) for only {k} of the {n} goals "
           "(one per seed, the same for every operator and filter), and no operator reached and held one."
           if n else "")
    return [f"Success is 0% under every filter, `none` included: a structural zero of {env_id}'s task, not a "
            f"cost of any filter, so the filters are compared here on intrusiveness and safety.{why}"]


def tradeoff_figure(rows: Sequence[Mapping[str, Any]], filters: Sequence[str]) -> Any:
    """The trade-off, one panel per env: intrusiveness (mean ``‖u_s − u_h‖``) against the task
    metric, one marker per filter (:func:`~.figures.filter_style`) with its 95% intervals on
    both axes; a filter with a violating episode is drawn hollow. ``rows``: ``summary_rows``."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from .figures import filter_style

    envs = list(dict.fromkeys(r["env"] for r in rows))
    if not envs:
        raise ValueError("tradeoff_figure needs at least one summary row")
    fig, axes = plt.subplots(1, len(envs), figsize=(4.6 * len(envs), 4.2), squeeze=False, layout="constrained")
    for ax, env in zip(axes[0], envs):
        goal = any(r["env"] == env and r.get("success_rate") is not None for r in rows)
        for r in (r for r in rows if r["env"] == env):
            x, xci = r["intrusiveness"], r.get("intrusiveness_ci")
            y, yci = (r["success_rate"], r.get("success_ci")) if goal else (r["tracking_rmse"], r.get("tracking_rmse_ci"))
            if x is None or y is None:
                continue
            colour, marker = filter_style(r["filter"], filters)
            xe = [[x - xci[0]], [xci[1] - x]] if xci else None
            ye = [[y - yci[0]], [yci[1] - y]] if yci else None
            ax.errorbar(x, y, xerr=xe, yerr=ye, ls="none", marker=marker, ms=8, color=colour, ecolor=colour,
                        elinewidth=0.8, capsize=2, mec=colour if r["episodes_violating"] else "k", mew=0.8,
                        mfc="none" if r["episodes_violating"] else colour, zorder=3)
        ax.set_xlabel("intrusiveness: mean ‖u_s − u_h‖ (input units)")
        ax.set_ylabel("task: success rate" if goal else "task: tracking RMSE (position units; lower is better)")
        if goal:
            ax.set_ylim(-0.03, 1.03)
        ax.set_xlim(left=min(0.0, ax.get_xlim()[0]))
        ax.set_title(env.split("/")[-1], fontsize=10)
        ax.grid(lw=0.3, alpha=0.6)
    handles = [Line2D([], [], ls="none", marker=filter_style(f, filters)[1], ms=8, color=filter_style(f, filters)[0],
                      mec="k", mew=0.8, label=f) for f in filters]
    handles.append(Line2D([], [], ls="none", marker="o", ms=8, mfc="none", mec="0.3", label="hollow: episodes violating"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8, frameon=False)
    fig.suptitle("Which filter, at what cost? Mean over each env's episodes, bars: 95% intervals "
                 "(Student-t for means, Wilson for success)", fontsize=10)
    return fig
