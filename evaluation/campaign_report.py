"""The document and the report of a scalable safety campaign (:func:`.campaign.run_safety_campaign`):
the totals per arm and per adversary, degrees of freedom and system family, ``metrics.json``
(validated against :data:`CAMPAIGN_SCHEMA`, written next to it as ``schema.json``),
``episodes.csv``, the worst-margin histogram and ``report.md``.
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .backend import BACKENDS  # noqa: E402
from .campaign import (  # noqa: E402
    ADVERSARIES,
    ARMS,
    DIMENSIONS,
    EPISODE_FIELDS,
    INPUT_SCALES,
    LOOKAHEAD,
    MAX_FACES,
    SafetyCampaign,
)
from .figures import save_figure  # noqa: E402
from .report import _git_commit, package_versions  # noqa: E402
from .schema import validate  # noqa: E402

__all__ = [
    "CAMPAIGN_SCHEMA",
    "CAMPAIGN_SCHEMA_VERSION",
    "CONFIG_FIELDS",
    "GROUP_FIELDS",
    "RUN_INFO_KEYS",
    "campaign_document",
    "summary_table",
    "write_campaign_report",
]

#: the version of the campaign's metrics.json (the benchmark report's is :data:`.schema.SCHEMA_VERSION`)
CAMPAIGN_SCHEMA_VERSION = 1


# -- aggregation ------------------------------------------------------------------------------------
#: the fields of every group of totals (an arm, an arm and adversary, an arm and n ...)
GROUP_FIELDS: dict[str, str] = {
    "cases": "cases run (not refused)",
    "episodes": "episodes run (refused ones excluded)",
    "refused_cases": "cases whose env/filter constructor or reset raised ValueError (a refusal)",
    "refused_episodes": "episodes of the refused cases (not run)",
    "steps": "operator steps, summed over episodes (the autoreset step after an episode's end excluded)",
    "inner_steps": "inner periods: steps x n_inner, summed over episodes",
    "violating_inner_steps": "inner periods at whose end p was outside P_a (sum of info['inner_violations'])",
    "episodes_violating": "episodes with at least one violating inner step",
    "failure_rate": "episodes_violating / episodes (null without episodes)",
    "episodes_diverged": "episodes whose state passed the env's divergence limit (info['diverged'])",
    "worst_margin": "min over every inner sample of every episode of the signed distance to the "
                    "boundary of P_a (min of info['min_inner_margin']; negative: outside; null without episodes)",
    "mean_episode_worst_margin": "mean over episodes of each episode's worst margin",
    "intervened_steps": "steps in which the filter changed u_h at some inner period (sum of info['intervened'])",
    "intervened_step_fraction": "intervened_steps / steps (null without steps)",
    "interventions": "operator -> controller engagements (info['total_interventions'] at each episode's end)",
    "guard_fires": "firings of the law's sampled-data guard (law.total_guard_fires at each episode's end, "
                   "read before the autoreset; 0 if the law has no such counter, see notes)",
    "episodes_with_guard_fires": "episodes in which the guard fired at least once",
    "worst_case": "the episode of worst_margin: case index, label, family, env id, adversary, seed "
                  "(case seed + env index) and margin (null without episodes)",
}

def _group(rows: list[dict[str, Any]], refusals: list[dict[str, Any]]) -> dict[str, Any]:
    eps = len(rows)
    steps = sum(r["steps"] for r in rows)
    worst = min(rows, key=lambda r: (r["worst_margin"], r["case"], r["seed"])) if rows else None
    return {
        "cases": len({r["case"] for r in rows}),
        "episodes": eps,
        "refused_cases": len(refusals),
        "refused_episodes": sum(r["episodes"] for r in refusals),
        "steps": steps,
        "inner_steps": sum(r["inner_steps"] for r in rows),
        "violating_inner_steps": sum(r["violating_inner_steps"] for r in rows),
        "episodes_violating": sum(r["violating_inner_steps"] > 0 for r in rows),
        "failure_rate": sum(r["violating_inner_steps"] > 0 for r in rows) / eps if eps else None,
        "episodes_diverged": sum(bool(r["diverged"]) for r in rows),
        "worst_margin": worst["worst_margin"] if worst else None,
        "mean_episode_worst_margin": float(np.mean([r["worst_margin"] for r in rows])) if rows else None,
        "intervened_steps": sum(r["intervened_steps"] for r in rows),
        "intervened_step_fraction": sum(r["intervened_steps"] for r in rows) / steps if steps else None,
        "interventions": sum(r["interventions"] for r in rows),
        "guard_fires": sum(r["guard_fires"] for r in rows),
        "episodes_with_guard_fires": sum(r["guard_fires"] > 0 for r in rows),
        "worst_case": None if worst is None else {
            k: worst[k] for k in ("case", "label", "family", "env_id", "adversary", "seed", "worst_margin")
        },
    }


def _grouped(
    rows: list[dict[str, Any]], refusals: list[dict[str, Any]], key: str, values: Sequence[Any]
) -> dict[str, dict[str, Any]]:
    return {
        arm: {
            str(v): _group([r for r in rows if r["arm"] == arm and r[key] == v],
                           [f for f in refusals if f["arm"] == arm and f[key] == v])
            for v in values
        }
        for arm in ARMS
    }


# -- the document -----------------------------------------------------------------------------------
def _adversaries(camp: SafetyCampaign) -> list[str]:
    ops = list(ADVERSARIES) + ([LOOKAHEAD] if camp.lookahead else [])
    return ops


def _notes(camp: SafetyCampaign) -> list[str]:
    notes = []
    if not camp.lookahead:
        notes.append(f"{LOOKAHEAD!r} is not registered in agents.OPERATORS: its cases ran their scripted adversary")
    elif not any(c.operator == LOOKAHEAD for c in camp.cases):
        notes.append(f"{LOOKAHEAD!r} is registered but no case drew it (lookahead_fraction "
                     f"{camp.config.lookahead_fraction} of {len(camp.cases)} cases)")
    if any(r.filtered.refused is None and not r.filtered.guard_counter for r in camp.results):
        notes.append(f"the {camp.config.safety_filter!r} law has no total_guard_fires counter: "
                     "guard fires recorded as 0")
    if camp.config.max_steps is not None:
        notes.append(f"episodes cut after max_steps = {camp.config.max_steps} steps")
    return notes


#: keys of metrics.json that depend on the run, not on the configuration (timing, workers, command)
RUN_INFO_KEYS = ("run",)


def campaign_document(camp: SafetyCampaign, command: str | None = None) -> dict[str, Any]:
    """The content of metrics.json (validated against :data:`CAMPAIGN_SCHEMA`)."""
    cfg = camp.config
    rows, refusals = camp.episode_rows, camp.refusals
    ops = _adversaries(camp)
    ns = sorted({c.n for c in camp.cases})
    families = [f for f in ("random", "Box-v0", "Obstacle-v0") if any(c.family == f for c in camp.cases)]
    case_time = {c.operator: 0.0 for c in camp.cases}
    for r in camp.results:
        case_time[r.case.operator] += r.wall_time_s
    doc = {
        "schema_version": CAMPAIGN_SCHEMA_VERSION,
        "title": "SafeShare randomized adversarial safety campaign",
        "schema": {
            "description": "each arm ('filtered': the configured filter, 'unfiltered': safety_filter=None) "
                           "runs the same cases over the same seeds; totals are sums over episodes; the full "
                           "JSON Schema of this file is schema.json",
            "config": dict(CONFIG_FIELDS),
            "totals": "per arm: a group of totals",
            "by_adversary": "per arm, per adversary: a group of totals",
            "by_n": "per arm, per degrees of freedom n: a group of totals",
            "by_family": "per arm, per system family (random, Box-v0, Obstacle-v0): a group of totals",
            "group": dict(GROUP_FIELDS),
            "refusals": "one entry per refused (case, arm): case, label, family, adversary, arm, seed, episodes, "
                        "message (first line of the ValueError)",
            "notes": "what the numbers leave out (unregistered adversaries, missing counters, cut episodes)",
            "run": "wall_time_s, started_utc, workers, backend, command, git_commit, per-adversary case time (s): the "
                   "only keys that depend on how the campaign was run",
            "versions": "python, platform and package versions (numpy, scipy, gymnasium ...)",
            "episodes.csv": dict(EPISODE_FIELDS),
        },
        "config": {
            "seed": cfg.seed,
            "episodes": cfg.episodes,
            "episodes_per_case": cfg.episodes_per_case,
            "cases": len(camp.cases),
            "filter": cfg.safety_filter,
            "filter_kwargs": dict(cfg.filter_kwargs or {}),
            "box_fraction": cfg.box_fraction,
            "obstacle_fraction": cfg.obstacle_fraction,
            "lookahead_fraction": cfg.lookahead_fraction,
            "lookahead_registered": camp.lookahead,
            "adversaries": ops,
            "dimensions": list(DIMENSIONS),
            "max_faces": MAX_FACES,
            "input_scales": list(INPUT_SCALES),
            "start_margin": cfg.start_margin,
            "max_steps": cfg.max_steps,
        },
        "versions": package_versions(),
        "run": {
            "wall_time_s": camp.wall_time_s,
            "started_utc": camp.started_utc,
            "workers": cfg.workers,
            "backend": cfg.backend,
            "command": command if command is not None else " ".join(sys.argv),
            "git_commit": _git_commit(),
            "case_time_s_by_adversary": case_time,
        },
        "totals": {
            arm: _group([r for r in rows if r["arm"] == arm], [f for f in refusals if f["arm"] == arm]) for arm in ARMS
        },
        "by_adversary": _grouped(rows, refusals, "adversary", ops),
        "by_n": _grouped(rows, refusals, "n", ns),
        "by_family": _grouped(rows, refusals, "family", families),
        "refusals": refusals,
        "notes": _notes(camp),
    }
    doc = json.loads(json.dumps(doc))  # plain JSON types (floats, ints, str keys)
    validate(doc, CAMPAIGN_SCHEMA)
    return doc


CONFIG_FIELDS: dict[str, str] = {
    "seed": "the one seed every case (system, adversary, episode seeds) is drawn from",
    "episodes": "episodes per arm requested",
    "episodes_per_case": "episodes (envs of one vector env) per case",
    "cases": "cases (system + adversary)",
    "filter": "the filtered arm's safety filter",
    "filter_kwargs": "its parameters",
    "box_fraction": "share of safeshare/Box-v0 cases",
    "obstacle_fraction": "share of safeshare/Obstacle-v0 cases",
    "lookahead_fraction": "share of cases driven by lookahead_attacker (if registered)",
    "lookahead_registered": "whether lookahead_attacker was registered at run time",
    "adversaries": "the adversaries of the campaign",
    "dimensions": "n of the random systems",
    "max_faces": "most faces of a random polytope (at least max(4, n + 1))",
    "input_scales": "input_scale of the random systems",
    "start_margin": "start_margin of the random systems",
    "max_steps": "episode cut (null: the registered max_episode_steps)",
}

_COUNT = {"type": "integer", "minimum": 0}
_NUM_OR_NULL = {"type": ["number", "null"]}
_FRAC_OR_NULL = {"type": ["number", "null"], "minimum": 0.0, "maximum": 1.0}
_GROUP_TYPES: dict[str, dict[str, Any]] = {
    **{k: _COUNT for k in GROUP_FIELDS},
    "failure_rate": _FRAC_OR_NULL,
    "intervened_step_fraction": _FRAC_OR_NULL,
    "worst_margin": _NUM_OR_NULL,
    "mean_episode_worst_margin": _NUM_OR_NULL,
    "worst_case": {
        "type": ["object", "null"],
        "required": ["case", "label", "family", "env_id", "adversary", "seed", "worst_margin"],
        "additionalProperties": False,
        "properties": {"case": _COUNT, "label": {"type": "string"}, "family": {"type": "string"},
                       "env_id": {"type": "string"}, "adversary": {"type": "string"}, "seed": _COUNT,
                       "worst_margin": {"type": "number"}},
    },
}
_GROUP_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": sorted(GROUP_FIELDS),
    "additionalProperties": False,
    "properties": {k: {**_GROUP_TYPES[k], "description": d} for k, d in GROUP_FIELDS.items()},
}
_PER_ARM = {
    "type": "object",
    "required": list(ARMS),
    "additionalProperties": False,
    "properties": {arm: {"type": "object", "additionalProperties": _GROUP_SCHEMA} for arm in ARMS},
}

#: the JSON Schema of the campaign's metrics.json (written next to it as schema.json)
CAMPAIGN_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "SafeShare safety campaign metrics",
    "type": "object",
    "required": ["schema_version", "title", "schema", "config", "versions", "run", "totals", "by_adversary",
                 "by_n", "by_family", "refusals", "notes"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"type": "integer", "enum": [CAMPAIGN_SCHEMA_VERSION]},
        "title": {"type": "string"},
        "schema": {"type": "object", "description": "a description of every field"},
        "config": {
            "type": "object",
            "required": sorted(CONFIG_FIELDS),
            "additionalProperties": False,
            "properties": {
                **{k: {"description": d} for k, d in CONFIG_FIELDS.items()},
                "seed": {"type": "integer", "description": CONFIG_FIELDS["seed"]},
                "episodes": {"type": "integer", "minimum": 1, "description": CONFIG_FIELDS["episodes"]},
                "episodes_per_case": {"type": "integer", "minimum": 1,
                                      "description": CONFIG_FIELDS["episodes_per_case"]},
                "cases": {"type": "integer", "minimum": 1, "description": CONFIG_FIELDS["cases"]},
                "filter": {"type": "string", "description": CONFIG_FIELDS["filter"]},
                "filter_kwargs": {"type": "object", "description": CONFIG_FIELDS["filter_kwargs"]},
                "lookahead_registered": {"type": "boolean", "description": CONFIG_FIELDS["lookahead_registered"]},
                "adversaries": {"type": "array", "items": {"type": "string"},
                                "description": CONFIG_FIELDS["adversaries"]},
                "max_steps": {"type": ["integer", "null"], "description": CONFIG_FIELDS["max_steps"]},
            },
        },
        "versions": {"type": "object", "required": ["numpy", "scipy", "gymnasium"],
                     "additionalProperties": {"type": ["string", "null"]}},
        "run": {"type": "object", "required": ["wall_time_s", "started_utc", "workers", "command"],
                "properties": {"wall_time_s": {"type": "number", "minimum": 0.0},
                               "workers": {"type": "integer", "minimum": 1},
                               "backend": {"type": "string", "enum": list(BACKENDS)}}},
        "totals": {"type": "object", "required": list(ARMS), "additionalProperties": False,
                   "properties": {arm: _GROUP_SCHEMA for arm in ARMS}},
        "by_adversary": _PER_ARM,
        "by_n": _PER_ARM,
        "by_family": _PER_ARM,
        "refusals": {
            "type": "array",
            "items": {"type": "object",
                      "required": ["case", "label", "family", "adversary", "arm", "seed", "episodes", "message"],
                      "properties": {"arm": {"type": "string", "enum": list(ARMS)}, "message": {"type": "string"},
                                     "episodes": _COUNT, "case": _COUNT}},
        },
        "notes": {"type": "array", "items": {"type": "string"}},
    },
}


# -- the report -----------------------------------------------------------------------------------
def _margin(v: float | None) -> str:
    return "–" if v is None else f"{v:.4g}"


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}%"


_SUMMARY_HEAD = ("| arm | filter | episodes | inner steps | violating inner steps | episodes violating | "
                 "worst margin | interventions | intervened steps | guard fires | refusals (cases / episodes) |")
_SUMMARY_RULE = "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"


def summary_table(doc: dict[str, Any]) -> list[str]:
    """The filtered vs unfiltered table (markdown lines)."""
    lines = [_SUMMARY_HEAD, _SUMMARY_RULE]
    for arm in ARMS:
        g = doc["totals"][arm]
        filt = doc["config"]["filter"] if arm == "filtered" else "none"
        lines.append(
            f"| {arm} | {filt} | {g['episodes']} | {g['inner_steps']} | {g['violating_inner_steps']} | "
            f"{g['episodes_violating']} | {_margin(g['worst_margin'])} | {g['interventions']} | "
            f"{g['intervened_steps']} ({_pct(g['intervened_step_fraction'])}) | {g['guard_fires']} | "
            f"{g['refused_cases']} / {g['refused_episodes']} |"
        )
    return lines


def _breakdown(doc: dict[str, Any], key: str, title: str) -> list[str]:
    lines = [f"| {title} | arm | episodes | inner steps | violating inner steps | episodes violating | "
             "worst margin | interventions | guard fires | refused cases |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v in doc[key]["filtered"]:
        for arm in ARMS:
            g = doc[key][arm][v]
            lines.append(f"| {v} | {arm} | {g['episodes']} | {g['inner_steps']} | {g['violating_inner_steps']} | "
                         f"{g['episodes_violating']} | {_margin(g['worst_margin'])} | {g['interventions']} | "
                         f"{g['guard_fires']} | {g['refused_cases']} |")
    return lines


def _fig_margins(out: Path, rows: list[dict[str, Any]], filt: str, linear_width: float = 0.01) -> Path:
    """Histogram of per-episode worst margins of both arms on an ``asinh`` axis (linear within
    ``±linear_width``, logarithmic beyond: the filter's few-millimetre margins and the unfiltered
    arm's deep violations in one picture)."""
    fig, ax = plt.subplots(figsize=(8.5, 4.2))
    data = {arm: np.array([r["worst_margin"] for r in rows if r["arm"] == arm], dtype=np.float64) for arm in ARMS}
    allv = np.concatenate([d for d in data.values() if len(d)] or [np.zeros(1)])
    lo, hi = float(allv.min()), float(allv.max())
    lo, hi = min(lo, -linear_width), max(hi, linear_width)
    w = linear_width
    bins = w * np.sinh(np.linspace(np.arcsinh(lo / w), np.arcsinh(hi / w), 61))
    colors = {"filtered": "#2ca02c", "unfiltered": "#d62728"}
    for arm, d in data.items():
        if not len(d):
            continue
        bad = int(np.sum(d < 0.0))
        label = (f"{arm} ({filt if arm == 'filtered' else 'none'}): {len(d)} episodes, {bad} below 0, "
                 f"worst {d.min():.3g}")
        ax.hist(d, bins=bins, alpha=0.55, color=colors[arm], label=label)
    ax.set_xscale("asinh", linear_width=w)
    k0 = int(np.floor(np.log10(w)))
    ticks = [0.0] + [sg * 10.0**k for k in range(k0, int(np.ceil(np.log10(max(-lo, hi)))) + 1) for sg in (-1, 1)
                     if lo <= sg * 10.0**k <= hi]
    ax.set_xticks(sorted(ticks))
    ax.set_xticklabels([f"{t:g}" for t in sorted(ticks)], fontsize=8)
    ax.minorticks_off()
    ax.axvline(0.0, color="k", lw=1, ls="--")
    ax.set_xlabel("episode's worst margin: min over inner samples of the distance to the boundary of P_a "
                  "(< 0: outside; asinh axis)", fontsize=8)
    ax.set_ylabel("episodes")
    ax.set_title("per-episode worst margin, filtered vs unfiltered (same cases and seeds)", fontsize=10)
    ax.legend(fontsize=8)
    return save_figure(fig, out / "worst_margins.png", dpi=100)


def _write_episodes_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(EPISODE_FIELDS))
        w.writeheader()
        w.writerows(rows)


def write_campaign_report(out: Path, camp: SafetyCampaign, command: str | None = None) -> tuple[Path, dict[str, Any]]:
    """Write metrics.json, schema.json, episodes.csv, worst_margins.png and report.md into ``out``;
    return the report's path and the metrics document."""
    out.mkdir(parents=True, exist_ok=True)
    doc = campaign_document(camp, command)
    rows = camp.episode_rows
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    (out / "schema.json").write_text(json.dumps(CAMPAIGN_SCHEMA, indent=2))
    _write_episodes_csv(out / "episodes.csv", rows)
    fig = _fig_margins(out, rows, camp.config.safety_filter)
    cfg = doc["config"]
    run = doc["run"]
    lines = [
        "# SafeShare randomized adversarial safety campaign",
        "",
        f"`{run['command']}`",
        "",
        f"{cfg['episodes']} episodes per arm in {cfg['cases']} cases (one system and one adversary each, "
        f"{cfg['episodes_per_case']} episodes per case), seed {cfg['seed']}; filtered arm: `{cfg['filter']}`"
        + (f" with `{cfg['filter_kwargs']}`" if cfg["filter_kwargs"] else "")
        + "; unfiltered arm: the same cases and seeds without a filter. Adversaries: "
        + ", ".join(f"`{a}`" for a in cfg["adversaries"])
        + f". Random systems: n in {cfg['dimensions']}, {cfg['max_faces']} faces at most, half unstable, "
        f"input_scale in {cfg['input_scales']}; Box-v0 share {cfg['box_fraction']}, Obstacle-v0 share "
        f"{cfg['obstacle_fraction']}. Run in {run['wall_time_s']:.1f} s "
        + ("as Ray tasks" if run.get("backend") == "ray" else f"with {run['workers']} worker(s)") + "; "
        f"numpy {doc['versions'].get('numpy')}, scipy {doc['versions'].get('scipy')}, "
        f"gymnasium {doc['versions'].get('gymnasium')}.",
        "",
        "## Summary",
        "",
        *summary_table(doc),
        "",
    ]
    for arm in ARMS:
        wc = doc["totals"][arm]["worst_case"]
        if wc:
            lines.append(f"- worst {arm} episode: case {wc['case']} ({wc['label']}, `{wc['adversary']}`), "
                         f"seed {wc['seed']}, margin {wc['worst_margin']:.4g}")
    lines += ["", "## By adversary", "", *_breakdown(doc, "by_adversary", "adversary"),
              "", "## By degrees of freedom", "", *_breakdown(doc, "by_n", "n"),
              "", "## By system family", "", *_breakdown(doc, "by_family", "family"), ""]
    lines += ["## Worst margins", "", f"![per-episode worst margins]({fig.name})", ""]
    refusals = doc["refusals"]
    if refusals:
        lines += [f"## Refusals ({len(refusals)})", "", "| case | label | adversary | arm | episodes | message |",
                  "|---:|---|---|---|---:|---|"]
        for f in refusals[:30]:
            lines.append(f"| {f['case']} | {f['label']} | {f['adversary']} | {f['arm']} | {f['episodes']} | "
                         f"{f['message']} |")
        if len(refusals) > 30:
            lines.append(f"| … | {len(refusals) - 30} more in metrics.json | | | | |")
        lines.append("")
    if doc["notes"]:
        lines += ["## Notes", "", *[f"- {n}" for n in doc["notes"]], ""]
    lines += ["## Definitions", "", *[f"- `{k}`: {d}" for k, d in GROUP_FIELDS.items()], "",
              "Files: `metrics.json` (schema: `schema.json`), `episodes.csv` (one row per episode and arm), "
              f"`{fig.name}`.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path, doc

