"""The report's zoo section: trained unfiltered then deployed behind a filter, against trained behind it.

For each algorithm of the SB3 zoo (:data:`agents.ZOO`) evaluated in a report, the model trained
unfiltered and the model trained behind a filter ``f`` (``state`` in the shipped zoo) are
compared, on the same episodes, in four deployments: trained unfiltered and deployed unfiltered,
trained unfiltered and deployed behind ``f``, trained behind ``f`` and deployed behind ``f``,
trained behind ``f`` and deployed unfiltered. Rows whose (operator, filter) the evaluation did not
run are left out; the section is empty when no zoo operator was evaluated.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import agents

from .metrics import EpisodeResult, filter_label
from .runner import Evaluation

__all__ = ["ZOO_COLUMNS", "interventions_per_min", "zoo_rows", "zoo_section"]

#: the columns of the zoo table
ZOO_COLUMNS = ("algorithm", "trained", "deployed", "success", "return", "violating inner steps",
               "episodes violating", "interventions/min", "intrusiveness ‖u_s − u_h‖", "controller time")


def interventions_per_min(r: EpisodeResult) -> float:
    """Interventions (operator → controller handovers) per minute of simulated time in one episode.

    Counted from the filter's log (``engage`` events) when it keeps one, else from the rising edges
    of the per-step ``intervened`` flags; 0 for an unfiltered episode.
    """
    minutes = r.steps * r.dt / 60.0
    if minutes <= 0 or r.safety_filter is None:
        return 0.0
    if r.events is not None and (r.events or not np.any(r.intervened)):
        n = sum(1 for _, kind, _ in r.events if kind == "engage")
    else:
        flags = np.asarray(r.intervened, dtype=bool)
        n = int(flags[0]) + int(np.sum(flags[1:] & ~flags[:-1])) if flags.size else 0
    return n / minutes


def _pairs(ops: list[str]) -> list[tuple[str, str | None, str | None, str | None]]:
    """``(algorithm, unfiltered-trained name, filter-trained name, training filter)`` per algorithm
    with at least one zoo model among ``ops`` (in the zoo's order)."""
    out: dict[tuple[str, str], list[Any]] = {}
    for name, m in agents.ZOO.items():
        if name not in ops:
            continue
        slot = out.setdefault((m.algo, m.env_id), [m.algo, None, None, None])
        if m.train_filter is None:
            slot[1] = name
        else:
            slot[2], slot[3] = name, m.train_filter
    return [tuple(v) for v in out.values()]  # type: ignore[misc]


def zoo_rows(ev: Evaluation, env_id: str) -> list[dict[str, Any]]:
    """The rows of the zoo table of ``env_id``: one per (algorithm, training, deployment) evaluated.

    Each row: ``algorithm``, ``operator``, ``trained`` and ``deployed`` (filter labels), the
    record's ``success_rate``, ``return_mean``/``return_std``, ``violating_inner_steps``,
    ``episodes_violating``, ``episodes``, ``intrusiveness_mean``/``_std``,
    ``controller_time_fraction_mean``, and ``interventions_per_min_mean``/``_std`` (over the
    episodes, :func:`interventions_per_min`; None unfiltered).
    """
    if not isinstance(ev, Evaluation):
        raise TypeError(f"ev must be an Evaluation, got {type(ev).__name__}")
    ops = list(ev.config.operators.get(env_id, []))
    recs = {(r["operator"], r["filter"]): r for r in ev.records if r["env"] == env_id}
    rows: list[dict[str, Any]] = []
    for algo, plain, filtered, f in _pairs(ops):
        deploy_f = f if f is not None else "state"
        plan = [(plain, "none", "none"), (plain, "none", deploy_f), (filtered, deploy_f, deploy_f),
                (filtered, deploy_f, "none")]
        for op, trained, deployed in plan:
            if op is None or (op, deployed) not in recs:
                continue
            rec = recs[(op, deployed)]
            eps = [r for r in ev.results
                   if r.env_id == env_id and r.operator == op and filter_label(r.safety_filter) == deployed]
            ipm = [interventions_per_min(r) for r in eps] if deployed != "none" else []
            rows.append({
                "algorithm": algo,
                "operator": op,
                "trained": trained,
                "deployed": deployed,
                "success_rate": rec["success_rate"],
                "return_mean": rec["return_mean"],
                "return_std": rec["return_std"],
                "violating_inner_steps": rec["violating_inner_steps"],
                "episodes_violating": rec["episodes_violating"],
                "episodes": rec["episodes"],
                "intrusiveness_mean": rec["intrusiveness_mean"],
                "intrusiveness_std": rec["intrusiveness_std"],
                "controller_time_fraction_mean": rec["controller_time_fraction_mean"],
                "interventions_per_min_mean": float(np.mean(ipm)) if ipm else None,
                "interventions_per_min_std": float(np.std(ipm)) if ipm else None,
            })
    return rows


def _f(v: float | None, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def zoo_section(ev: Evaluation) -> list[str]:
    """The report's markdown section on the zoo (no lines if no zoo operator was evaluated)."""
    lines: list[str] = []
    for env_id in ev.config.envs:
        rows = zoo_rows(ev, env_id)
        if not rows:
            continue
        if not lines:
            lines += [
                "## Learned operators: trained unfiltered vs trained behind the filter",
                "",
                "The SB3 zoo (`agents/zoo/`, commands in its README): each algorithm trained unfiltered and "
                "trained behind a filter, each deployed unfiltered and behind that filter, on the episodes above. "
                "Interventions: operator → controller handovers per minute (mean ± std over episodes).",
                "",
            ]
        lines += [f"### {env_id}", "", "| " + " | ".join(ZOO_COLUMNS) + " |",
                  "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            ipm = ("–" if r["interventions_per_min_mean"] is None
                   else f"{r['interventions_per_min_mean']:.1f} ± {r['interventions_per_min_std']:.1f}")
            succ = "–" if r["success_rate"] is None else f"{100 * r['success_rate']:.0f}%"
            lines.append(
                f"| {r['algorithm']} | {r['trained']} | {r['deployed']} | {succ} "
                f"| {r['return_mean']:.1f} ± {r['return_std']:.1f} | {r['violating_inner_steps']} "
                f"| {r['episodes_violating']}/{r['episodes']} | {ipm} "
                f"| {r['intrusiveness_mean']:.3f} ± {r['intrusiveness_std']:.3f} "
                f"| {_pct(r['controller_time_fraction_mean'])} |"
            )
        lines += [""] + [f"- {s}" for s in _reading(rows)] + [""]
    return lines


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}%"


def _reading(rows: list[dict[str, Any]]) -> list[str]:
    """One sentence per algorithm comparing the two trainings behind the filter, from the numbers."""
    out = []
    for algo in dict.fromkeys(r["algorithm"] for r in rows):
        by = {(r["trained"], r["deployed"]): r for r in rows if r["algorithm"] == algo}
        behind = [(t, d) for (t, d) in by if d != "none"]
        a = next((by[k] for k in behind if k[0] == "none"), None)
        b = next((by[k] for k in behind if k[0] != "none"), None)
        if a is None or b is None:
            continue
        f = b["deployed"]

        def desc(r: dict[str, Any]) -> str:
            s = "" if r["success_rate"] is None else f"success {100 * r['success_rate']:.0f}%, "
            ipm = r["interventions_per_min_mean"]
            return (f"{s}return {r['return_mean']:.1f}, {_f(ipm, '.1f')} interventions/min, "
                    f"intrusiveness {r['intrusiveness_mean']:.3f}")

        out.append(f"{algo} behind `{f}`: trained unfiltered: {desc(a)}; trained behind `{f}`: {desc(b)}.")
    return out
