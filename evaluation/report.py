"""Write an evaluation's outputs: metrics.json (+ schema.json), metrics.csv, figures and report.md.

``report.md`` opens with "What a filter costs the operator" (one row per env and filter label:
authority, intervention length, intrusiveness, input smoothness, task, violations; :func:`cost_table`),
then has one table per env, the figures (paths of every filter over ``P_a`` for one episode per
operator, bar charts of the main metrics with std over episodes as error bars and Wilson
intervals for rates, and an authority timeline of one episode; drawn by :mod:`.figures`), a short
reading generated from the numbers and the one-line definition of each metric. When ``hj`` (the least
restrictive filter) is in the run, the opening reads every filter's controller time and
intrusiveness as ratios to ``hj``'s on the same paired episodes, and a section tables them
(:mod:`.hj_ratios`; metrics.json's ``ratios_to_least_restrictive``).
"""

from __future__ import annotations

import csv
import json
import platform
import subprocess
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np  # noqa: E402

import agents  # noqa: E402

from . import figures
from . import hj_ratios
from .figures import save_figure
from .metrics import METRIC_DEFINITIONS, EpisodeResult, controller_intervals, filter_label  # noqa: E402
from .runner import Evaluation  # noqa: E402
from .schema import SCHEMA, SCHEMA_VERSION, validate_metrics  # noqa: E402
from .figures import wilson_interval
from .tradeoff import SWITCHES_NOTE, mean_interval, pooled, structural_notes, tradeoff_sentence
from .zoo import zoo_section  # noqa: E402

__all__ = ["controller_intervals", "least_restrictive", "metrics_document", "write_report", "reading",
           "package_versions", "summary_rows", "summary_table", "cost_table"]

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


def _op_label(op: str) -> str:
    """The operator's name in tables and figures (a saved model: its run directory)."""
    return agents.operator_label(op)


def _slug(env_id: str) -> str:
    return env_id.split("/")[-1]


def least_restrictive(ev: Evaluation) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """The ratios to ``hj`` of :func:`.hj_ratios.ratio_rows` (``rows``, ``env_rows``) and, per env
    with ``hj``, the bound it ran under (:func:`.hj_ratios.reference_bound`); empty without ``hj``."""
    cfg = ev.config
    labels = {e: cfg.labels(e) for e in cfg.envs}
    rows, env_rows = hj_ratios.ratio_rows(ev.results, labels)
    bounds = {}
    for env in dict.fromkeys(r["env"] for r in env_rows):
        ref = next(r["reference"] for r in env_rows if r["env"] == env)
        spec = next(f for f in cfg.filters if f is not None and cfg.label(env, f) == ref)
        bounds[env] = hj_ratios.reference_bound(env, cfg.effective_filter_kwargs(env, spec), cfg.env_kwargs)
    return rows, env_rows, bounds


def metrics_document(ev: Evaluation, command: str | None = None, ratios: tuple[Any, Any, Any] | None = None
                     ) -> dict[str, Any]:
    """The content of metrics.json (validated against :data:`SCHEMA`); ``ratios``: the run's
    :func:`least_restrictive` if already computed."""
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
            "filter_kwargs": {f"{e}|{f}": kw for e in cfg.envs for f in cfg.filters
                              if f is not None and (kw := cfg.effective_filter_kwargs(e, f))},
            "started_utc": ev.started_utc,
            "wall_time_s": ev.wall_time_s,
            "command": command if command is not None else " ".join(sys.argv),
            "git_commit": _git_commit(),
        },
        "versions": package_versions(),
        "metric_definitions": dict(METRIC_DEFINITIONS),
        "records": ev.records,
        "ratios_to_least_restrictive": hj_ratios.ratios_document(*(ratios or least_restrictive(ev))),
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


# -- figures (drawn by .figures) -------------------------------------------------------------------
def shown_episodes(ev: Evaluation, env_id: str) -> dict[str, int]:
    """Per operator of ``env_id``, the episode its path and authority figures show: the one whose
    unfiltered run violated the most inner steps, then the one where the filters intervened the
    most (summed over the filters), then the first; the same episode under every filter."""
    score: dict[tuple[str, int], list[float]] = {}
    for r in ev.results:
        if r.env_id != env_id:
            continue
        sc = score.setdefault((r.operator, r.episode), [0.0, 0.0])
        if r.safety_filter is None:
            sc[0] += float(np.sum(r.violations))
        else:
            sc[1] += float(np.sum(r.intervened))
    out = {}
    for op in ev.config.operators[env_id]:
        eps = sorted(k for o, k in score if o == op)
        out[op] = max(eps, key=lambda k: (score[(op, k)][0], score[(op, k)][1], -k))
    return out


def _shown(ev: Evaluation, env_id: str) -> dict[tuple[str, str], EpisodeResult]:
    """The :func:`shown_episodes` of every (operator, filter label) of ``env_id`` (unfiltered included)."""
    pick = shown_episodes(ev, env_id)
    return {(r.operator, filter_label(r.safety_filter)): r for r in ev.results
            if r.env_id == env_id and r.episode == pick.get(r.operator)}


def _fig_paths(out: Path, ev: Evaluation, env_id: str) -> Path | None:
    filters = ev.config.labels(env_id)
    shown = _shown(ev, env_id)
    if next(iter(shown.values())).positions.shape[1] != 2:
        return None  # paths are drawn in the plane
    episodes = {op: {f: shown[(op, f)] for f in filters} for op in ev.config.operators[env_id]}
    fig = figures.paths_figure(env_id, episodes, filters, ev.config.env_kwargs, label=_op_label)
    return save_figure(fig, out / f"paths_{_slug(env_id)}.png")


def _fig_bars(out: Path, ev: Evaluation, env_id: str) -> Path:
    filters = ev.config.labels(env_id)
    fig = figures.metrics_figure(ev.records, env_id, ev.config.operators[env_id], filters, ev.config.episodes,
                                 label=_op_label)
    return save_figure(fig, out / f"metrics_{_slug(env_id)}.png")


def _fig_authority(out: Path, ev: Evaluation, env_id: str) -> Path | None:
    filters = [f for f in ev.config.labels(env_id) if f != "none"]
    if not filters:
        return None
    shown = _shown(ev, env_id)
    rows, idle = [], []
    for o in ev.config.operators[env_id]:
        quiet = []
        for f in filters:
            r = shown[(o, f)]
            spans = controller_intervals(r)
            if spans:
                rows.append((f"{_op_label(o)} / {f} (ep. {r.episode})", f, r.steps * r.dt, r.dt / r.n_inner, spans))
            else:
                quiet.append(f)
        if quiet:
            idle.append(f"{_op_label(o)} ({'every filter' if len(quiet) == len(filters) else ', '.join(quiet)})")
    title = f"{env_id}: who has authority (operator or controller), the episode of the paths figure"
    if not rows:
        return None
    fig = figures.authority_figure(rows, ["none", *filters], title, idle=idle)
    return save_figure(fig, out / f"authority_{_slug(env_id)}.png")


def _fig_tradeoff(out: Path, ev: Evaluation) -> Path:
    from .tradeoff import tradeoff_figure

    labels = list(dict.fromkeys(f for e in ev.config.envs for f in ev.config.labels(e)))
    fig = tradeoff_figure(summary_rows(ev.records), labels)
    return save_figure(fig, out / "tradeoff.png")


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
        f"| mean intervention (s) | ‖u_s − u_h‖ | ‖Δu_s‖ / s | peak ‖u_s‖∞ / stick | return | {task} | path deviation "
        f"| µs/inner step |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in records:
        task_val = (f"{r['success_rate']:.2f}" if r["success_rate"] is not None else "–") if goal else _pm(r, "tracking_rmse")
        lines.append(
            f"| {_op_label(r['operator'])} | {r['filter']} | {r['violating_inner_steps']} / {r['inner_steps']} "
            f"| {r['episodes_violating']}/{r['episodes']} | {_num(r['deepest_violation'])} "
            f"| {_pct(r, 'controller_time_fraction')} | {_pm(r, 'authority_switches_per_min')} "
            f"| {_pm(r, 'mean_intervention_length')} | {_pm(r, 'intrusiveness')} | {_pm(r, 'input_smoothness')} "
            f"| {_opt(r.get('peak_input_over_stick'))} | {_pm(r, 'return', 4)} | {task_val} | {_pm(r, 'path_deviation')} "
            f"| {_pm(r, 'compute_us_per_inner_step')} |"
        )
    return lines


def _ci(v: float | None, ci: tuple[float, float] | None, pct: bool = False) -> str:
    """``v`` and its 95% interval: ``0.544 (0.50–0.59)``, ``12.0% (9.1–15.3)``; ``-`` without ``v``."""
    if v is None:
        return "-"
    f = (lambda x: f"{100 * x:.1f}") if pct else _num
    text = f(v) + ("%" if pct else "")
    if ci is None or ci[0] == ci[1] == v:
        return text
    return f"{text} ({f(max(ci[0], 0.0))}–{f(ci[1])})"


def _violating_cell(row: dict[str, Any]) -> str:
    lo, hi = row["failure_ci"]
    return f"{row['episodes_violating']}/{row['episodes']} ({100 * lo:.0f}–{100 * hi:.0f}%)"


def _task_cell(row: dict[str, Any], intervals: bool = False) -> str:
    if row["success_rate"] is not None:
        return "success " + (_ci(row["success_rate"], row["success_ci"], pct=True) if intervals
                             else f"{100 * row['success_rate']:.0f}%")
    if row["tracking_rmse"] is not None:
        return "tracking RMSE " + (_ci(row["tracking_rmse"], row.get("tracking_rmse_ci")) if intervals
                                   else _num(row["tracking_rmse"]))
    return "-"


def _opt(v: float | None, fmt: str = "{}") -> str:
    return "-" if v is None else fmt.format(_num(v))


def cost_table(records: list[dict[str, Any]]) -> list[str]:
    """The markdown table "What a filter costs the operator": one row per (env, filter label) of
    :func:`summary_rows` (means over the env's operators, weighted by their episodes), each with
    its 95% interval in brackets (Wilson for episodes violating and success, Student-t for means)."""
    lines = [
        "| env | filter | episodes violating | violating inner steps | controller time | switches/min "
        "| interventions/min | mean intervention (s) | ‖u_s − u_h‖ | ‖Δu_s‖ / s | task |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in summary_rows(records):
        lines.append(
            f"| {_slug(r['env'])} | {r['filter']} | {_violating_cell(r)} "
            f"| {r['violating_inner_steps']}/{r['inner_steps']} "
            f"| {_ci(r['controller_time_fraction'], r['controller_time_fraction_ci'], pct=True)} "
            f"| {_ci(r['authority_switches_per_min'], r['authority_switches_per_min_ci'])} "
            f"| {_ci(r['interventions_per_min'], r['interventions_per_min_ci'])} "
            f"| {_ci(r['mean_intervention_length'], r['mean_intervention_length_ci'])} "
            f"| {_ci(r['intrusiveness'], r['intrusiveness_ci'])} | {_ci(r['input_smoothness'], r['input_smoothness_ci'])} "
            f"| {_task_cell(r, intervals=True)} |"
        )
    return lines


def reading(ev: Evaluation, env_id: str) -> list[str]:
    """A few sentences on ``env_id``'s records, generated from the numbers."""
    recs = [r for r in ev.records if r["env"] == env_id]
    filters = ev.config.labels(env_id)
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
    rows = summary_rows(recs)
    smooth = [f"`{r['filter']}` {_num(r['input_smoothness'])}" for r in rows if r["input_smoothness"] is not None]
    length = [f"`{r['filter']}` {_num(r['mean_intervention_length'])} s" for r in rows
              if r["filter"] != "none" and r["mean_intervention_length"] is not None]
    if smooth:
        out.append("Input (means over operators): ‖Δu_s‖ per second " + ", ".join(smooth)
                   + ("" if "none" not in filters else " (`none`: the operators' own input)")
                   + ("; a controller interval lasts " + ", ".join(length) + " on average" if length else "") + ".")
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
    comp_s = {f: sum(r.get("compile_s", 0.0) for r in recs if r["filter"] == f) for f in filters}
    out.append("Compute per inner step (filter + integration, timed after a warm-up episode per process): "
               + ", ".join(f"`{f}` {_num(v)} µs" for f, v in comp.items())
               + ". Compile time apart (numba's compile or cache load and first calls, summed over processes): "
               + ", ".join(f"`{f}` {_num(v, 2)} s" for f, v in comp_s.items()) + ".")
    return out


def write_report(out: Path, ev: Evaluation, command: str | None = None, videos: Sequence[Path] = (),
                 figures: bool = True) -> Path:
    """Write every output of ``ev`` into ``out``; return the path of report.md. ``videos`` (files under
    ``out``, :func:`~.video.write_videos`) are named in a section of their own. ``figures=False``
    (``evaluate.py --no-figures``) skips the PNGs, most of the time of a small run, and says so."""
    out.mkdir(parents=True, exist_ok=True)
    lr = least_restrictive(ev)
    doc = metrics_document(ev, command, lr)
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
    lines += ["", "Files: `metrics.json` (schema: `schema.json`), `metrics.csv`, "
              + ("the figures below." if figures else "no figures (`--no-figures`)."), ""]
    rows = summary_rows(ev.records)
    lines += ["## Which filter, at what cost?", "",
              "Per env, the filters ranked: those that kept every episode inside P_a first, then by intrusiveness "
              "(mean ‖u_s − u_h‖, what the filter changes in the operator's input), then by the task; in brackets "
              "95% intervals over the env's episodes (Student-t for means, Wilson for rates).", ""]
    for env_id in cfg.envs:
        env_rows = [r for r in rows if r["env"] == env_id]
        lines += [*tradeoff_sentence(_slug(env_id), env_rows), ""]
        lines += [f"*Note.* {t}\n" for t in structural_notes(env_id, env_rows, cfg.seeds, cfg.env_kwargs)]
        lr_env = [r for r in lr[1] if r["env"] == env_id]
        if lr_env:
            lines += [*hj_ratios.opening_sentence(_slug(env_id), lr_env, lr[2][env_id]), ""]
    if figures and any(f is not None for f in cfg.filters):
        fig = _fig_tradeoff(out, ev)
        lines += [f"![{fig.stem}]({fig.name})", ""]
    lines += [
        "## What a filter costs the operator", "",
        "Per env and filter, means over the env's operators (weighted by their episodes), in brackets their 95% "
        "intervals: how often and how long "
        "the controller takes authority, how far and how fast it changes the input (the `none` row is the "
        "operators' own input, `u_s = u_h`), the task, and the violations it prevents. "
        f"A label `name[key=value,...]` is that filter with these keyword arguments. {SWITCHES_NOTE}", "",
        *cost_table(ev.records), "",
        *hj_ratios.ratio_section(lr[0], lr[1], lr[2], op_label=_op_label),
    ]
    for env_id in cfg.envs:
        recs = [r for r in ev.records if r["env"] == env_id]
        lines += [f"## {env_id}", ""]
        lines += [f"- {s}" for s in reading(ev, env_id)]
        lines += ["", *_table(recs), ""]
        drawn = (_fig_paths(out, ev, env_id), _fig_bars(out, ev, env_id), _fig_authority(out, ev, env_id)) if figures else ()
        for fig in drawn:
            if fig is not None:
                lines += [f"![{fig.stem}]({fig.name})", ""]
    lines += zoo_section(ev)  # the SB3 zoo: trained unfiltered vs trained behind the filter
    if videos:
        lines += ["## Videos", "", "The first episodes of each (env, operator, filter), run again with "
                  "`render_mode=\"rgb_array\"` (`evaluate.py --video N`):", ""]
        lines += [f"- [`{Path(v).relative_to(out).as_posix()}`]({Path(v).relative_to(out).as_posix()})"
                  for v in videos] + [""]
    lines += ["## Metrics", "", "Mean ± std are over episodes (ddof 0).", ""]
    lines += [f"- `{k}`: {v}" for k, v in METRIC_DEFINITIONS.items()]
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


# -- the terminal summary -------------------------------------------------------------------------
#: the columns of :func:`summary_table`
SUMMARY_COLUMNS = ("env", "filter", "episodes violating", "violating inner steps", "controller time",
                   "switches/min", "intervention s", "smoothness", "intrusiveness", "task")

#: the means of :func:`summary_rows`: row key -> (record key, the record's weight key)
_SUMMARY_MEANS = {
    "controller_time_fraction": ("controller_time_fraction_mean", "episodes"),
    "authority_switches_per_min": ("authority_switches_per_min_mean", "episodes"),
    "interventions_per_min": ("interventions_per_min_mean", "episodes"),
    "mean_intervention_length": ("mean_intervention_length_mean", "mean_intervention_length_episodes"),
    "intrusiveness": ("intrusiveness_mean", "episodes"),
    "input_smoothness": ("input_smoothness_mean", "episodes"),
    "success_rate": ("success_rate", "episodes"),
    "tracking_rmse": ("tracking_rmse_mean", "episodes"),
}


def summary_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (env, filter label), over the env's operators, in report order.

    Each row: ``env``, ``filter``, ``episodes``, ``episodes_violating``, ``inner_steps``,
    ``violating_inner_steps`` (sums); the means over the operators' records, weighted by their
    episodes, of ``controller_time_fraction``, ``authority_switches_per_min``,
    ``interventions_per_min``, ``intrusiveness``, ``input_smoothness`` and the task metric:
    ``success_rate`` (goal tasks) or ``tracking_rmse`` (tracking tasks), the other None;
    ``mean_intervention_length`` weighted by the episodes with an interval (None if none had one).
    Their 95% intervals: ``failure_ci`` and ``success_ci`` (Wilson, over episodes; None without a
    success rate), and ``<mean>_ci`` (Student-t over the pooled episodes,
    :func:`~.tradeoff.mean_interval`; None without values).

    Raises:
        TypeError: ``records`` is not a list of record dicts (as in ``metrics.json``).
    """
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise TypeError("records must be a list of record dicts (metrics.json's 'records')")
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env"], r["filter"]), []).append(r)

    def mean(recs: list[dict[str, Any]], key: str, weight: str) -> float | None:
        vals = [(r[key], r.get(weight, r["episodes"])) for r in recs if r.get(key) is not None]
        total = sum(w for _, w in vals)
        return sum(v * w for v, w in vals) / total if vals and total > 0 else None

    rows = []
    for (env, filt), recs in groups.items():
        row: dict[str, Any] = {
            "env": env,
            "filter": filt,
            "episodes": sum(r["episodes"] for r in recs),
            "episodes_violating": sum(r["episodes_violating"] for r in recs),
            "inner_steps": sum(r["inner_steps"] for r in recs),
            "violating_inner_steps": sum(r["violating_inner_steps"] for r in recs),
        }
        row.update({name: mean(recs, key, w) for name, (key, w) in _SUMMARY_MEANS.items()})
        row["failure_ci"] = wilson_interval(row["episodes_violating"], row["episodes"])
        succ = [(r["success_rate"], r["episodes"]) for r in recs if r.get("success_rate") is not None]
        n_succ = sum(n for _, n in succ)
        row["success_ci"] = wilson_interval(int(round(sum(v * n for v, n in succ))), n_succ) if succ else None
        for name, (key, w) in _SUMMARY_MEANS.items():
            if key.endswith("_mean"):
                m, sd, n = pooled(recs, key[:-5], w)
                ci = None if n == 0 else mean_interval(m, sd, n)
                if ci is not None:  # every one of these metrics is >= 0; a fraction is <= 1
                    ci = (max(ci[0], 0.0), min(ci[1], 1.0) if name == "controller_time_fraction" else ci[1])
                row[f"{name}_ci"] = ci
        rows.append(row)
    return rows


def summary_table(records: list[dict[str, Any]]) -> str:
    """A plain-text table of :func:`summary_rows` for the terminal (a ``rich`` table rendered
    without colour or markup: aligned columns, a rule under the header, a blank line between
    envs), the 95% intervals in brackets as in report.md's cost table."""
    import io

    from rich import box
    from rich.console import Console
    from rich.table import Table

    rule = box.Box("    \n    \n -- \n    \n    \n    \n    \n    \n", ascii=True)  # a dashed rule under the header
    table = Table(box=rule, show_edge=False, pad_edge=False, header_style="", collapse_padding=True)
    for i, h in enumerate(SUMMARY_COLUMNS):
        table.add_column(h, justify="right" if 2 <= i <= 8 else "left", no_wrap=True)
    prev_env = None
    for r in summary_rows(records):
        if prev_env is not None and r["env"] != prev_env:
            table.add_row(*[""] * len(SUMMARY_COLUMNS))  # a blank line between envs
        prev_env = r["env"]
        table.add_row(
            _slug(r["env"]), r["filter"], _violating_cell(r), f"{r['violating_inner_steps']}/{r['inner_steps']}",
            _ci(r["controller_time_fraction"], r["controller_time_fraction_ci"], pct=True),
            _ci(r["authority_switches_per_min"], r["authority_switches_per_min_ci"]),
            _ci(r["mean_intervention_length"], r["mean_intervention_length_ci"]),
            _ci(r["input_smoothness"], r["input_smoothness_ci"]), _ci(r["intrusiveness"], r["intrusiveness_ci"]),
            _task_cell(r, intervals=True),
        )
    buf = io.StringIO()
    Console(file=buf, width=100_000, color_system=None, force_terminal=False, highlight=False,
            emoji=False, markup=False).print(table)
    return "\n".join(ln.rstrip() for ln in buf.getvalue().splitlines()).strip("\n")
