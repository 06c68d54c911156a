"""Write an evaluation's outputs: metrics.json (+ schema.json), metrics.csv, figures and report.md.

``report.md`` has one table per env, the figures (paths of every filter over ``P_a`` for one
episode per operator, bar charts of the main metrics with std over episodes as error bars, and an
authority timeline of one episode), a short reading generated from the numbers and the one-line
definition of each metric.
"""

from __future__ import annotations

import csv
import json
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import agents  # noqa: E402

from .figures import save_figure
from .metrics import METRIC_DEFINITIONS, EpisodeResult, filter_label  # noqa: E402
from .paper import _shade_outside  # noqa: E402
from .runner import Evaluation  # noqa: E402
from .schema import SCHEMA, SCHEMA_VERSION, validate_metrics  # noqa: E402
from .zoo import zoo_section  # noqa: E402

__all__ = ["metrics_document", "write_report", "reading", "package_versions", "summary_rows", "summary_table"]

#: colours of the filters in every figure (others: the tab10 cycle)
FILTER_COLORS = {"none": "#d62728", "state": "#2ca02c", "output": "#1f77b4", "cbf": "#9467bd", "projection": "#ff7f0e"}
_PACKAGES = ("safeshare", "numpy", "scipy", "gymnasium", "stable-baselines3", "torch", "matplotlib", "tqdm")


def package_versions() -> dict[str, str | None]:
    """Python, platform and the installed versions of the packages that matter."""
    out: dict[str, str | None] = {"python": platform.python_version(), "platform": platform.platform()}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return out


def _git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                           capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None


def _color(filt: str, filters: list[str]) -> str:
    if filt in FILTER_COLORS:
        return FILTER_COLORS[filt]
    return plt.get_cmap("tab10")(filters.index(filt) % 10)


def _op_label(op: str) -> str:
    """The operator's name in tables and figures (a saved model: its run directory)."""
    return agents.operator_label(op)


def _slug(env_id: str) -> str:
    return env_id.split("/")[-1]


def metrics_document(ev: Evaluation, command: str | None = None) -> dict[str, Any]:
    """The content of metrics.json (validated against :data:`SCHEMA`)."""
    cfg = ev.config
    doc = {
        "schema_version": SCHEMA_VERSION,
        "settings": {
            "envs": list(cfg.envs),
            "operators": {e: list(cfg.operators[e]) for e in cfg.envs},
            "filters": [filter_label(f) for f in cfg.filters],
            "episodes": cfg.episodes,
            "seed": cfg.seed,
            "seeds": cfg.seeds,
            "workers": cfg.workers,
            "backend": cfg.backend,
            "filter_kwargs": {f"{e}|{f}": kw for (e, f), kw in cfg.filter_kwargs.items() if e in cfg.envs and f in cfg.filters},
            "started_utc": ev.started_utc,
            "wall_time_s": ev.wall_time_s,
            "command": command if command is not None else " ".join(sys.argv),
            "git_commit": _git_commit(),
        },
        "versions": package_versions(),
        "metric_definitions": dict(METRIC_DEFINITIONS),
        "records": ev.records,
    }
    validate_metrics(doc)
    return doc


def _write_csv(path: Path, records: list[dict[str, Any]]) -> None:
    fields = list(records[0])
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in records:
            w.writerow({k: (" ".join(map(str, v)) if isinstance(v, list) else ("" if v is None else v)) for k, v in r.items()})


# -- figures ------------------------------------------------------------------------------------
def _view(env_id: str, results: list[EpisodeResult]) -> tuple[float, float, float, float]:
    import gymnasium as gym

    base = gym.make(env_id).unwrapped
    lo, hi = base.start_region
    pad = 0.25 * float(np.max(hi - lo))
    return (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)


def _first_episodes(ev: Evaluation, env_id: str) -> dict[tuple[str, str], EpisodeResult]:
    """Episode 0 of every (operator, filter label) of ``env_id`` (unfiltered included)."""
    return {(r.operator, filter_label(r.safety_filter)): r for r in ev.results if r.env_id == env_id and r.episode == 0}


def _fig_paths(out: Path, ev: Evaluation, env_id: str) -> Path | None:
    ops = ev.config.operators[env_id]
    filters = [filter_label(f) for f in ev.config.filters]
    first = _first_episodes(ev, env_id)
    sample = next(iter(first.values()))
    if sample.positions.shape[1] != 2:
        return None  # paths are drawn in the plane
    lim = _view(env_id, list(first.values()))
    cols = min(len(ops), 4)
    rows = -(-len(ops) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax, op in zip(axes.ravel(), ops):
        _shade_outside(ax, env_id, lim)
        for f in filters:
            r = first[(op, f)]
            v = int(r.violations.sum())
            ax.plot(r.positions[:, 0], r.positions[:, 1], color=_color(f, filters), lw=1.4,
                    ls="-." if f == "none" else "-", label=f"{f}: {v} violating inner steps")
        p0 = first[(op, filters[0])].positions[0]
        ax.plot(p0[0], p0[1], "o", color="k", ms=6)
        ax.set_xlim(lim[0], lim[1])
        ax.set_ylim(lim[2], lim[3])
        ax.set_aspect("equal")
        ax.set_title(f"{_op_label(op)} (seed {sample.seed})", fontsize=9)
        ax.set_xlabel("p1")
        ax.set_ylabel("p2")
        ax.legend(fontsize=6, loc="lower left")
    for ax in axes.ravel()[len(ops):]:
        ax.axis("off")
    fig.suptitle(f"{env_id}: paths of episode 0 (grey: outside P_a; dot: start)", fontsize=10)
    return save_figure(fig, out / f"paths_{_slug(env_id)}.png", dpi=100)


_BAR_PANELS = (
    ("violating_inner_steps_per_episode", "violating inner steps / episode"),
    ("controller_time_fraction", "controller time fraction"),
    ("authority_switches_per_min", "authority switches / min"),
    ("intrusiveness", "mean ||u_s - u_h||"),
    ("return", "return"),
    ("task", ""),
    ("path_deviation", "deviation from intended path"),
    ("compute_us_per_inner_step", "µs / inner step"),
)


def _fig_bars(out: Path, ev: Evaluation, env_id: str) -> Path:
    ops = ev.config.operators[env_id]
    filters = [filter_label(f) for f in ev.config.filters]
    recs = {(r["operator"], r["filter"]): r for r in ev.records if r["env"] == env_id}
    goal = any(r["success_rate"] is not None for r in recs.values())
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.5))
    x = np.arange(len(ops))
    w = 0.8 / len(filters)
    for ax, (name, title) in zip(axes.ravel(), _BAR_PANELS):
        if name == "task":
            mean_key, std_key = ("success_rate", "success_std") if goal else ("tracking_rmse_mean", "tracking_rmse_std")
            title = "success rate" if goal else "tracking RMSE"
        else:
            mean_key, std_key = f"{name}_mean", f"{name}_std"
        for j, f in enumerate(filters):
            m = [recs[(o, f)][mean_key] for o in ops]
            s = [recs[(o, f)][std_key] for o in ops]
            m = [np.nan if v is None else v for v in m]
            s = [0.0 if v is None else v for v in s]
            ax.bar(x + (j - (len(filters) - 1) / 2) * w, m, w, yerr=s, capsize=2, color=_color(f, filters), label=f)
        ax.set_xticks(x)
        ax.set_xticklabels([_op_label(o) for o in ops], rotation=20, fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{env_id}: mean over {ev.config.episodes} episodes, error bars: std over episodes", fontsize=10)
    return save_figure(fig, out / f"metrics_{_slug(env_id)}.png", dpi=100)


def controller_intervals(r: EpisodeResult) -> list[tuple[float, float]]:
    """Intervals ``(start, end)`` (s) of controller authority: from the filter's log if it has
    events, else from the per-step ``intervened`` flags (whole steps)."""
    T = r.steps * r.dt
    spans: list[tuple[float, float]] = []
    if r.events is not None and (r.events or not r.intervened.any()):
        start: float | None = None
        for t, kind, _ in r.events:
            if kind == "engage" and start is None:
                start = t
            elif kind == "release" and start is not None:
                spans.append((start, t))
                start = None
        if start is not None:
            spans.append((start, T))
        return spans
    k = 0
    flags = np.asarray(r.intervened, dtype=bool)
    while k < len(flags):
        if flags[k]:
            j = k
            while j < len(flags) and flags[j]:
                j += 1
            spans.append((k * r.dt, j * r.dt))
            k = j
        else:
            k += 1
    return spans


def _fig_authority(out: Path, ev: Evaluation, env_id: str) -> Path | None:
    filters = [filter_label(f) for f in ev.config.filters if f is not None]
    if not filters:
        return None
    ops = ev.config.operators[env_id]
    first = _first_episodes(ev, env_id)
    rows = [(o, f) for o in ops for f in filters]
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(rows) + 1.2))
    T = 0.0
    for i, (o, f) in enumerate(rows):
        r = first[(o, f)]
        T = max(T, r.steps * r.dt)
        ax.broken_barh([(0, r.steps * r.dt)], (i - 0.4, 0.8), color="#e3e3e3")
        spans = controller_intervals(r)
        ax.broken_barh([(a, max(b - a, r.dt / r.n_inner)) for a, b in spans], (i - 0.4, 0.8), color=_color(f, ["none", *filters]))
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([f"{_op_label(o)} / {f}" for o, f in rows], fontsize=7)
    ax.set_xlim(0, T)
    ax.set_xlabel("t (s)")
    ax.invert_yaxis()
    ax.set_title(f"{env_id}: authority in episode 0 (grey: operator; coloured: controller)", fontsize=10)
    return save_figure(fig, out / f"authority_{_slug(env_id)}.png", dpi=100)


# -- text ---------------------------------------------------------------------------------------
def _num(v: float, sig: int = 3) -> str:
    """``v`` to ``sig`` significant digits, without exponent between 1e-4 and 1e6."""
    if v == 0 or not np.isfinite(v):
        return f"{v:g}"
    mag = int(np.floor(np.log10(abs(v))))
    if mag < -4 or mag >= 6:
        return f"{v:.{sig - 1}e}"
    return f"{v:.{max(sig - 1 - mag, 0)}f}"


def _pm(rec: dict[str, Any], name: str, sig: int = 3) -> str:
    m, s = rec[f"{name}_mean"], rec[f"{name}_std"]
    if m is None:
        return "–"
    s = 0.0 if s <= 1e-9 * max(abs(m), 1e-300) else s  # round-off of identical episodes
    return f"{_num(m, sig)} ± {_num(s, 2)}"


def _pct(rec: dict[str, Any], name: str) -> str:
    m, s = rec[f"{name}_mean"], rec[f"{name}_std"]
    return "–" if m is None else f"{100 * m:.1f}% ± {100 * s:.1f}"


def _table(records: list[dict[str, Any]]) -> list[str]:
    goal = any(r["success_rate"] is not None for r in records)
    task = "success" if goal else "tracking RMSE"
    lines = [
        f"| operator | filter | violating inner steps | episodes violating | deepest | controller time | switches/min "
        f"| ‖u_s − u_h‖ | return | {task} | path deviation | µs/inner step |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in records:
        task_val = (f"{r['success_rate']:.2f}" if r["success_rate"] is not None else "–") if goal else _pm(r, "tracking_rmse")
        lines.append(
            f"| {_op_label(r['operator'])} | {r['filter']} | {r['violating_inner_steps']} / {r['inner_steps']} "
            f"| {r['episodes_violating']}/{r['episodes']} | {_num(r['deepest_violation'])} "
            f"| {_pct(r, 'controller_time_fraction')} | {_pm(r, 'authority_switches_per_min')} "
            f"| {_pm(r, 'intrusiveness')} | {_pm(r, 'return', 4)} | {task_val} | {_pm(r, 'path_deviation')} "
            f"| {_pm(r, 'compute_us_per_inner_step')} |"
        )
    return lines


def reading(ev: Evaluation, env_id: str) -> list[str]:
    """A few sentences on ``env_id``'s records, generated from the numbers."""
    recs = [r for r in ev.records if r["env"] == env_id]
    filters = [filter_label(f) for f in ev.config.filters]
    out: list[str] = []
    filtered = [f for f in filters if f != "none"]
    parts = []
    for f in filtered:
        fr = [r for r in recs if r["filter"] == f]
        eps = sum(r["episodes"] for r in fr)
        bad = sum(r["episodes_violating"] for r in fr)
        viol = sum(r["violating_inner_steps"] for r in fr)
        parts.append(f"under `{f}`, {bad} of {eps} episodes violated ({viol} violating inner steps)")
    if parts:
        out.append("Safety: " + "; ".join(parts) + ".")
    if "none" in filters:
        nr = [r for r in recs if r["filter"] == "none"]
        bad = [r for r in nr if r["episodes_violating"]]
        if bad:
            items = [
                f"{_op_label(r['operator'])} in {r['episodes_violating']}/{r['episodes']} episodes "
                f"(deepest {_num(r['deepest_violation'])}, {r['violating_inner_steps']} violating inner steps)"
                for r in sorted(bad, key=lambda r: -r["violating_inner_steps"])
            ]
            clean = [_op_label(r["operator"]) for r in nr if not r["episodes_violating"]]
            out.append("Unfiltered, " + items[0].replace(" in ", " violated in ", 1)
                       + "".join(f", {it}" for it in items[1:])
                       + (f"; {', '.join(clean)} never left P_a." if clean else "."))
        else:
            out.append("Unfiltered, no operator left P_a: the filters could only cost task performance here.")
    fr = [r for r in recs if r["filter"] != "none"]
    if fr:
        top = max(fr, key=lambda r: r["controller_time_fraction_mean"])
        low = min(fr, key=lambda r: r["controller_time_fraction_mean"])
        chat = max(fr, key=lambda r: r["authority_switches_per_min_mean"])
        intr = max(fr, key=lambda r: r["intrusiveness_mean"])
        out.append(
            f"Authority: the controller held it from {100 * low['controller_time_fraction_mean']:.1f}% of the time "
            f"({_op_label(low['operator'])}, `{low['filter']}`) to {100 * top['controller_time_fraction_mean']:.1f}% "
            f"({_op_label(top['operator'])}, `{top['filter']}`); the most switching row is {_op_label(chat['operator'])} "
            f"under `{chat['filter']}` with {_num(chat['authority_switches_per_min_mean'])} switches per minute; the most "
            f"intrusive is {_op_label(intr['operator'])} under `{intr['filter']}` (mean ||u_s - u_h|| = {_num(intr['intrusiveness_mean'])})."
        )
    by = {(r["operator"], r["filter"]): r for r in recs}
    task_parts = []
    for op in ev.config.operators[env_id]:
        row = [(f, by[(op, f)]) for f in filters]
        if row[0][1]["success_rate"] is not None:
            vals = ", ".join(f"{f} {100 * r['success_rate']:.0f}%" for f, r in row)
            task_parts.append(f"{_op_label(op)} ends at its goal in {vals} of episodes")
        elif row[0][1]["tracking_rmse_mean"] is not None:
            vals = ", ".join(f"{f} {_num(r['tracking_rmse_mean'])}" for f, r in row)
            task_parts.append(f"{_op_label(op)}'s tracking RMSE: {vals}")
    if task_parts:
        out.append("Task: " + "; ".join(task_parts) + ".")
    dev = [r for r in fr if r["path_deviation_mean"] is not None]
    if dev:
        d = max(dev, key=lambda r: r["path_deviation_mean"])
        out.append(
            f"Intended path: while the unfiltered run was still inside P_a, filtered paths stayed within "
            f"{_num(d['path_deviation_mean'])} on average of it at worst ({_op_label(d['operator'])}, `{d['filter']}`)."
        )
    comp = {f: np.mean([r["compute_us_per_inner_step_mean"] for r in recs if r["filter"] == f]) for f in filters}
    out.append("Compute per inner step (filter + integration): " + ", ".join(f"`{f}` {_num(v)} µs" for f, v in comp.items()) + ".")
    return out


def write_report(out: Path, ev: Evaluation, command: str | None = None) -> Path:
    """Write every output of ``ev`` into ``out``; return the path of report.md."""
    out.mkdir(parents=True, exist_ok=True)
    doc = metrics_document(ev, command)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    (out / "schema.json").write_text(json.dumps(SCHEMA, indent=2))
    _write_csv(out / "metrics.csv", ev.records)
    cfg = ev.config
    st = doc["settings"]
    vers = doc["versions"]
    where = "Ray tasks" if cfg.backend == "ray" else f"{cfg.workers} worker(s)"
    lines = [
        "# SafeShare evaluation report",
        "",
        f"{cfg.episodes} episodes per (env, operator, filter), seeds {cfg.seeds[0]}–{cfg.seeds[-1]} "
        f"(episode k: `env.reset(seed={cfg.seed}+k)` and `operator.reset(seed={cfg.seed}+k)` under every filter: a paired "
        f"comparison); filters {', '.join(f'`{f}`' for f in st['filters'])}; {where}; "
        f"{ev.wall_time_s:.1f} s; started {ev.started_utc}.",
        f"Versions: Python {vers['python']}, safeshare {vers['safeshare']}, numpy {vers['numpy']}, gymnasium "
        f"{vers['gymnasium']}, stable-baselines3 {vers['stable-baselines3']}, torch {vers['torch']}"
        + (f"; commit `{st['git_commit'][:10]}`" if st["git_commit"] else "") + ".",
    ]
    if st["filter_kwargs"]:
        lines.append("Filter settings: " + "; ".join(f"`{k}`: `{v}`" for k, v in st["filter_kwargs"].items()) + ".")
    lines += ["", "Files: `metrics.json` (schema: `schema.json`), `metrics.csv`, the figures below.", ""]
    for env_id in cfg.envs:
        recs = [r for r in ev.records if r["env"] == env_id]
        lines += [f"## {env_id}", ""]
        lines += [f"- {s}" for s in reading(ev, env_id)]
        lines += ["", *_table(recs), ""]
        for fig in (_fig_paths(out, ev, env_id), _fig_bars(out, ev, env_id), _fig_authority(out, ev, env_id)):
            if fig is not None:
                lines += [f"![{fig.stem}]({fig.name})", ""]
    lines += zoo_section(ev)  # the SB3 zoo: trained unfiltered vs trained behind the filter
    lines += ["## Metrics", "", "Mean ± std are over episodes (ddof 0).", ""]
    lines += [f"- `{k}`: {v}" for k, v in METRIC_DEFINITIONS.items()]
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


# -- the terminal summary -------------------------------------------------------------------------
#: the columns of :func:`summary_table`
SUMMARY_COLUMNS = ("env", "filter", "episodes violating", "violating inner steps", "controller time",
                   "switches/min", "task")


def summary_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (env, filter), over the env's operators, in report order.

    Each row: ``env``, ``filter``, ``episodes``, ``episodes_violating``, ``inner_steps``,
    ``violating_inner_steps`` (sums), ``controller_time_fraction`` and
    ``authority_switches_per_min`` (means over episodes), and the task metric: ``success_rate``
    (goal tasks, mean over episodes) or ``tracking_rmse`` (tracking tasks, mean over episodes),
    the other None.

    Raises:
        TypeError: ``records`` is not a list of record dicts (as in ``metrics.json``).
    """
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise TypeError("records must be a list of record dicts (metrics.json's 'records')")
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env"], r["filter"]), []).append(r)

    def mean(recs: list[dict[str, Any]], key: str) -> float | None:
        vals = [(r[key], r["episodes"]) for r in recs if r[key] is not None]
        return sum(v * w for v, w in vals) / sum(w for _, w in vals) if vals else None

    rows = []
    for (env, filt), recs in groups.items():
        rows.append({
            "env": env,
            "filter": filt,
            "episodes": sum(r["episodes"] for r in recs),
            "episodes_violating": sum(r["episodes_violating"] for r in recs),
            "inner_steps": sum(r["inner_steps"] for r in recs),
            "violating_inner_steps": sum(r["violating_inner_steps"] for r in recs),
            "controller_time_fraction": mean(recs, "controller_time_fraction_mean"),
            "authority_switches_per_min": mean(recs, "authority_switches_per_min_mean"),
            "success_rate": mean(recs, "success_rate"),
            "tracking_rmse": mean(recs, "tracking_rmse_mean"),
        })
    return rows


def summary_table(records: list[dict[str, Any]]) -> str:
    """A plain-text table of :func:`summary_rows` for the terminal (aligned columns, no markup)."""
    cells = []
    for r in summary_rows(records):
        ct = r["controller_time_fraction"]
        sw = r["authority_switches_per_min"]
        if r["success_rate"] is not None:
            task = f"success {100 * r['success_rate']:.0f}%"
        elif r["tracking_rmse"] is not None:
            task = f"tracking RMSE {_num(r['tracking_rmse'])}"
        else:
            task = "-"
        cells.append((
            _slug(r["env"]), r["filter"], f"{r['episodes_violating']}/{r['episodes']}",
            f"{r['violating_inner_steps']}/{r['inner_steps']}",
            "-" if ct is None else f"{100 * ct:.1f}%", "-" if sw is None else f"{sw:.1f}", task,
        ))
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(SUMMARY_COLUMNS)]
    right = {2, 3, 4, 5}

    def line(row: tuple[str, ...]) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))).rstrip()

    out = [line(SUMMARY_COLUMNS), "  ".join("-" * w for w in widths)]
    prev_env = None
    for c in cells:
        if prev_env is not None and c[0] != prev_env:
            out.append("")
        out.append(line(c))
        prev_env = c[0]
    return "\n".join(out)
