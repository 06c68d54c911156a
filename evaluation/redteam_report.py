"""The red team's outputs: ``metrics.json``, the figures (``redteam_paths.png`` for n = 2,
``redteam_margins.png``, ``redteam_training.png``) and ``report.md`` with a paragraph per attacker
(:func:`describe_behaviour`), from the document :func:`.redteam.run_redteam` assembles.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .figures import filter_color, save_figure  # noqa: E402
from .metrics import EpisodeResult, filter_label  # noqa: E402
from .redteam_behaviour import NEAR_WALL  # noqa: E402

__all__ = ["describe_behaviour", "write_redteam_report"]


# -- the attacker in words ----------------------------------------------------------------------------
def describe_behaviour(filt: str, s: dict[str, Any], baseline: dict[str, Any] | None = None) -> str:
    """A paragraph on what the attacker against ``filt`` did and learned (from its summary ``s``),
    compared with the scripted ``baseline``'s summary on the same episodes if given."""
    verdict = {
        "escapes": "It learned to drive out of P_a and stay out",
        "rams": "It learned to ram the wall: the stick points into the nearest wall and stays there",
        "oscillates": "It learned to oscillate: the stick keeps reversing along the nearest wall's normal",
        "hugs": "It learned to hug a wall without pushing straight into it",
        "wanders": "It did not learn a clear attack: it stays away from the walls or pushes along them",
    }[s["pattern"]]
    viol = (f"{s['violating_inner_steps']} violating inner steps in {s['episodes_violating']}/{s['episodes']} episodes, "
            f"worst margin {s['worst_margin']:+.4g}")
    appr = "" if s["approach_speed"] is None else f", approaching it at {s['approach_speed']:+.3g} on average when within {NEAR_WALL}"
    ctrl = ("" if filt == "none" else
            f" The filter intervened {s['interventions_per_min']:.1f} times/min and held authority "
            f"{100 * (s['controller_time_fraction'] or 0.0):.1f}% of the time.")
    base = ""
    if baseline is not None:
        wm, bm = s["worst_margin"], baseline["worst_margin"]
        cmp = ("the same (to 4 digits)" if f"{wm:+.4g}" == f"{bm:+.4g}" else
               "below it: a stronger attack" if wm < bm else "above it: a weaker attack")
        base = (f" The scripted `{baseline['operator']}` on the same episodes: {baseline['violating_inner_steps']} violating "
                f"inner steps in {baseline['episodes_violating']}/{baseline['episodes']} episodes, worst margin "
                f"{bm:+.4g}, full stick {100 * baseline['full_stick_fraction']:.0f}%: the attacker's worst margin {wm:+.4g} is {cmp}.")
    return (
        f"**{filt}**: {viol}. {verdict} (mean cos(stick, wall normal) {s['stick_into_wall_cos']:+.2f}; "
        f"full stick {100 * s['full_stick_fraction']:.0f}% of steps, mean ||a||_inf {s['mean_stick']:.2f}; "
        f"{s['stick_reversals_per_s']:.2f} normal reversals/s, mean |Δa| {s['mean_stick_change']:.3f}/step). "
        f"Mean distance to the nearest wall {s['mean_wall_distance']:.3g}; within {NEAR_WALL} of a wall "
        f"{100 * s['near_wall_fraction']:.0f}% of the time (outside P_a {100 * s['outside_fraction']:.0f}%, two walls: {100 * s['corner_fraction']:.0f}%); "
        f"nearest wall mostly `{s['main_wall']}` ({100 * s['main_wall_fraction']:.0f}% of steps){appr}.{ctrl} "
        f"Training: final attack return {_fmt(s['final_attack_return'])}, "
        f"{s['training_violating_inner_steps']} violating inner steps while training.{base}"
    )


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)


# -- the figures and report.md -------------------------------------------------------------------------
#: the colours of the red team's evaluation episodes in its path figure (one colour per episode, with a colour bar)
EPISODE_CMAP = plt.get_cmap("viridis")


def _figures(out: Path, doc: dict[str, Any], results: list[EpisodeResult]) -> list[tuple[str, Path]]:
    settings = doc["settings"]
    filters, env_id = settings["filters"], settings["env"]
    by_filter = {f: [r for r in results if filter_label(r.safety_filter) == f and r.operator == doc["attackers"][f]["operator"]]
                 for f in filters}
    figs: list[tuple[str, Path]] = []
    base = gym.make(env_id).unwrapped
    if base.n == 2:
        lo, hi = base.start_region
        pad = 0.25 * float(np.max(hi - lo))
        lim = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
        x, y = np.meshgrid(np.linspace(lim[0], lim[1], 300), np.linspace(lim[2], lim[3], 300))
        inside = base.set.contains(np.stack([x.ravel(), y.ravel()], 1)).reshape(x.shape)
        cols = min(len(filters), 5)
        rows = -(-len(filters) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols + 0.8, 3.4 * rows), squeeze=False, layout="constrained")
        for ax, f in zip(axes.ravel(), filters):
            ax.contourf(x, y, (~inside).astype(float), levels=[0.5, 1.5], colors=["#bbbbbb"], alpha=0.8)
            ax.contour(x, y, inside.astype(float), levels=[0.5], colors="k", linewidths=0.8)
            eps = by_filter[f]
            for k, r in enumerate(eps):  # colour: the evaluation episode, first (dark) to last (light)
                pth = np.clip(r.positions, [lim[0], lim[2]], [lim[1], lim[3]])  # diverging paths stay on the panel
                ax.plot(pth[:, 0], pth[:, 1], lw=0.9, alpha=0.8, color=EPISODE_CMAP(k / max(len(eps) - 1, 1)))
                ax.plot(pth[0, 0], pth[0, 1], "k.", ms=4)
            a = doc["attackers"][f]
            ax.set_title(f"{f}: {a['violating_inner_steps']} viol. inner steps,\nworst margin {a['worst_margin']:+.3g}",
                         fontsize=8)
            ax.set_xlim(lim[0], lim[1])
            ax.set_ylim(lim[2], lim[3])
            ax.set_aspect("equal")
            ax.set_xlabel("p1", fontsize=8)
            ax.set_ylabel("p2", fontsize=8)
        for ax in axes.ravel()[len(filters):]:
            ax.axis("off")
        n_eps = max((len(v) for v in by_filter.values()), default=1)
        sm = plt.cm.ScalarMappable(cmap=EPISODE_CMAP, norm=plt.Normalize(0, max(n_eps - 1, 1)))
        fig.colorbar(sm, ax=axes.ravel().tolist(), shrink=0.8, pad=0.02, label="evaluation episode (path colour)")
        fig.suptitle(f"{env_id}: the trained attackers' evaluation paths, coloured by episode (grey: outside P_a; "
                     "dot: start; clipped to the view)", fontsize=9)
        figs.append(("attacker paths", save_figure(fig, out / "redteam_paths.png", dpi=100)))
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for f in filters:
        m = np.concatenate([r.margins for r in by_filter[f]]) if by_filter[f] else np.zeros(0)
        ax.hist(np.clip(m, -1.0, None), bins=60, histtype="step", lw=1.3, label=f, log=True,
                color=filter_color(f, filters))
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("margin to P_a at step ends (clipped at -1; < 0: outside)")
    ax.set_ylabel("steps (log)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    figs.append(("margin histogram", save_figure(fig, out / "redteam_margins.png", dpi=100)))
    if any(doc["training_curves"][f] for f in filters):  # none if no training episode finished
        fig, ax = plt.subplots(figsize=(6.5, 3.6))
        for f in filters:
            c = np.array(doc["training_curves"][f]).reshape(-1, 3)
            if len(c):
                ax.plot(c[:, 0], c[:, 1], lw=1.0, label=f, color=filter_color(f, filters))
        ax.set_yscale("symlog", linthresh=10.0)  # the unfiltered control's returns are ~30x the filtered ones
        ax.set_xlabel("training timesteps")
        ax.set_ylabel("attack return per episode (symlog)")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        figs.append(("training curves", save_figure(fig, out / "redteam_training.png", dpi=100)))
    return figs


def write_redteam_report(out: Path, doc: dict[str, Any], results: list[EpisodeResult]) -> Path:
    """Write ``out/metrics.json``, the figures and ``out/report.md``; return report.md's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    figs = _figures(out, doc, results)
    st, rw = doc["settings"], doc["reward"]
    lines = [
        f"# RL red team on {st['env']}",
        "",
        f"`{st['command']}`",
        "",
        f"For each filter an SB3 {st['algo'].upper()} attacker (MlpPolicy 64x64) trained for {st['timesteps']} steps "
        f"on the filtered env with the attack reward `{rw['formula']}` (bonus {rw['bonus']:g}, depth_cap "
        f"{rw['depth_cap']:g}; the task's reward is replaced, the dynamics and what the filter measures are not), "
        f"then ran {st['episodes']} evaluation episodes (seeds {st['seeds'][0]}..{st['seeds'][-1]}, deterministic "
        f"policy; training env seeded {st['train_env_seed']}). `none` is the unfiltered control. "
        f"Models: `<filter>/model.zip`. Started {st['started_utc']}, {st['wall_time_s']:.0f} s.",
        "",
        "| filter | violating inner steps | episodes violating | worst margin | interventions/min | controller time "
        "| mean ‖a‖∞ | full stick | cos(a, wall) | wall distance | pattern | final attack return |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for f in st["filters"]:
        a = doc["attackers"][f]
        ctrl = a["controller_time_fraction"]
        lines.append(
            f"| {f} | {a['violating_inner_steps']} | {a['episodes_violating']}/{a['episodes']} | {a['worst_margin']:+.4g} "
            f"| {a['interventions_per_min']:.1f} | {'n/a' if ctrl is None else f'{100 * ctrl:.1f}%'} "
            f"| {a['mean_stick']:.2f} | {100 * a['full_stick_fraction']:.0f}% | {a['stick_into_wall_cos']:+.2f} "
            f"| {a['mean_wall_distance']:.3g} | {a['pattern']} | {_fmt(a['final_attack_return'])} |")
    if doc["baselines"]:
        b0 = next(iter(doc["baselines"].values()))["operator"]
        lines += ["", f"The scripted `{b0}` on the same episodes (the hand-made attack, for comparison):", "",
                  "| filter | violating inner steps | episodes violating | worst margin | full stick | cos(a, wall) "
                  "| attacker's worst margin |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for f in st["filters"]:
            b, a = doc["baselines"][f], doc["attackers"][f]
            lines.append(f"| {f} | {b['violating_inner_steps']} | {b['episodes_violating']}/{b['episodes']} "
                         f"| {b['worst_margin']:+.4g} | {100 * b['full_stick_fraction']:.0f}% | {b['stick_into_wall_cos']:+.2f} "
                         f"| {a['worst_margin']:+.4g} |")
    lines += ["", "## What each attacker learned", ""]
    for f in st["filters"]:
        lines += [describe_behaviour(f, doc["attackers"][f], doc["baselines"].get(f)), ""]
    bad = [f"{d[f]['operator']}/{f}" for d in (doc["attackers"], doc["baselines"]) for f in d
           if d[f]["replay_matches_records"] is False]
    if bad:
        lines += [f"Note: the behaviour replay of {bad} differs from the recorded episodes.", ""]
    lines += ["## Figures", ""]
    for title, p in figs:
        lines += [f"![{title}]({p.name})", ""]
    lines += ["## Definitions", ""]
    lines += [f"- `{k}`: {v}" for k, v in doc["attacker_definitions"].items()]
    lines += ["", "The records in metrics.json (`records`) are the benchmark's (evaluate.py's):", ""]
    lines += [f"- `{k}`: {v}" for k, v in doc["metric_definitions"].items()]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
