"""Robustness sweeps: violations and interventions of every filter along one robustness axis.

``python evaluate.py sweep --axis model_mismatch --values 0,0.1,0.2,0.4 --out DIR`` runs the
paired evaluation once per value of the axis (an environment argument of
:class:`~safeshare_env.SafeShareEnv`) and writes ``sweep.json``, ``sweep.md`` and
``sweep_<axis>.png`` (violating inner steps and controller time against the axis, per filter).
Which (value, filter) points are guaranteed is decided by :func:`guaranteed` and said in the
table, and the figure shades them: the shared-control filters (``state``, ``output``) at the
nominal value; under an actuator bound (``u_max``, their bounded-input certificate); and the
``state`` filter under a disturbance or bounded noise within its declaration
(``state[disturbance_bound=...]``, ``state[noise_bound=...]`` with ``noise="bounded"``: the
robust tube). Everywhere else the numbers are measurements, not guarantees.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .figures import filter_linestyle, filter_style, save_figure
from .metrics import strip_timing  # noqa: E402
from .report import package_versions  # noqa: E402
from .runner import EvalConfig, evaluate  # noqa: E402

__all__ = ["AXES", "UNBOUNDED_FACTOR", "guarantee_lines", "guaranteed", "parse_values", "run_sweep", "unbounded"]

#: the robustness axes: env argument -> (what it is, the value that means "nominal")
AXES: dict[str, tuple[str, Any]] = {
    "model_mismatch": ("relative perturbation of the plant's M, K, G against the filters' nominal model", 0.0),
    "measurement_noise": ("std of Gaussian noise on what the filter measures (p, and p' for state feedback)", 0.0),
    "u_max": ("actuator saturation |u_s|_inf <= u_max ('inf': none)", None),
    "disturbance": ("bound of an additive force, uniform in [-d, d]^n, drawn each operator step", 0.0),
}

GUARANTEE = (
    "The shared-control filters (state, output) are proved safe on the exact model, under an actuator bound "
    "(their bounded-input certificate), and -- the state filter -- under a disturbance and bounded sensor noise "
    "within its declaration (disturbance_bound, noise_bound: the robust tube). The 'guaranteed' column says "
    "where that holds; elsewhere the numbers are measurements, not guarantees."
)

#: the shared-control filters (the ones with a certificate)
_CERTIFIED = ("state", "output")


def guaranteed(axis: str, value: Any, label: str, env_kwargs: dict[str, Any] | None = None) -> bool:
    """Whether the filter ``label`` (a spec, :func:`~.runner.parse_filter_spec`) is proved safe at
    ``axis = value`` (module docstring); ``env_kwargs`` the sweep's other env arguments."""
    from .runner import parse_filter_spec

    name, kw = parse_filter_spec(label)
    if name not in _CERTIFIED or kw.get("guard", True) is False:
        return False
    nominal = AXES[axis][1]
    if axis == "u_max":
        return True  # the bounded-input certificate: the filter takes the env's u_max
    if value == nominal:
        return True
    if name != "state":
        return False
    if axis == "disturbance":
        return float(value) <= float(kw.get("disturbance_bound", 0.0))
    if axis == "measurement_noise":
        return (env_kwargs or {}).get("noise") == "bounded" and float(value) <= float(kw.get("noise_bound", 0.0))
    return False


#: a filter whose peak ‖u_s‖∞ exceeds this many full sticks is flagged as unbounded: three orders of
#: magnitude above what the operator can command (a filter's brake may well need tens of sticks on Box-v0,
#: whose stick is weak against its springs; thousands are a runaway, no actuator gives them)
UNBOUNDED_FACTOR = 1000.0


def _value(v: Any) -> str:
    return "∞" if v is None else f"{v:g}"


def unbounded(row: dict[str, Any]) -> bool:
    """Whether a sweep row's filter asked for more than :data:`UNBOUNDED_FACTOR` full sticks."""
    return row["filter"] != "none" and row["peak_input_over_stick"] > UNBOUNDED_FACTOR


def guarantee_lines(axis: str, values: list[Any], summary: list[dict[str, Any]]) -> list[str]:
    """Per value of the axis, which filters keep their guarantee (guaranteed, and no episode
    violated), which are measured only (and how they did), and which asked for unbounded inputs."""
    out = [f"**Which filters keep their guarantee at each value of `{axis}`:**", ""]
    for v in values:
        rows = [r for r in summary if r["value"] == v and r["filter"] != "none"]
        kept = [f"`{r['filter']}`" for r in rows if r["guaranteed"] and not r["episodes_violating"]]
        broken = [f"`{r['filter']}` ({r['episodes_violating']}/{r['episodes']} episodes violating)"
                  for r in rows if r["guaranteed"] and r["episodes_violating"]]
        measured = [f"`{r['filter']}` " + (f"{r['episodes_violating']}/{r['episodes']} episodes violating"
                                           if r["episodes_violating"] else "0 violating")
                    for r in rows if not r["guaranteed"]]
        parts = [f"guaranteed and kept: {', '.join(kept) if kept else 'none'}"]
        if broken:
            parts.append(f"guaranteed but violated (a bug, please report it): {', '.join(broken)}")
        if measured:
            parts.append(f"no guarantee here, measured: {', '.join(measured)}")
        out.append(f"- `{axis}` = {_value(v)}: " + "; ".join(parts) + ".")
    big = [r for r in summary if unbounded(r)]
    if big:
        out += ["", f"**Unbounded inputs** (⚠): a peak ‖u_s‖∞ above {UNBOUNDED_FACTOR:g} full sticks, a runaway no "
                "actuator gives: " + "; ".join(
                    f"`{r['filter']}` at {_value(r['value'])} (peak {r['peak_input_over_stick']:.3g} sticks, mean "
                    f"‖u_s − u_h‖ {r['intrusiveness']:.3g})" for r in big)
                + ". Such a filter is safe here only because the simulated actuator has no limit; with a real "
                "one, see the `u_max` axis (the shared-control filters' bounded-input certificate)."]
    return out


def parse_values(axis: str, spec: str) -> list[Any]:
    """``"0,0.1,0.2"`` -> ``[0.0, 0.1, 0.2]``; ``inf`` means no saturation for ``u_max``."""
    if axis not in AXES:
        raise ValueError(f"unknown axis {axis!r}; expected one of {sorted(AXES)}")
    out: list[Any] = []
    for tok in spec.split(","):
        tok = tok.strip()
        if not tok:
            continue
        if axis == "u_max" and tok.lower() in ("inf", "none"):
            out.append(None)
            continue
        try:
            v = float(tok)
        except ValueError:
            raise ValueError(f"--values must be numbers separated by commas, got {tok!r}") from None
        if not np.isfinite(v) or v < 0 or (axis == "u_max" and v == 0):
            raise ValueError(f"{axis} values must be finite and {'> 0' if axis == 'u_max' else '>= 0'}, got {tok!r}")
        out.append(v)
    if not out:
        raise ValueError("--values is empty")
    return out


def run_sweep(axis: str, values: list[Any], base: EvalConfig, out: Path) -> Path:
    """Evaluate ``base`` at every value of ``axis``; write the sweep's outputs into ``out``.

    Each value is one evaluation on ``base.backend`` (local processes or Ray tasks), with its own
    progress bar (``sweep AXIS=VALUE``); the numbers do not depend on the backend.
    """
    out.mkdir(parents=True, exist_ok=True)
    points = []
    for i, v in enumerate(values):
        cfg = dataclasses.replace(base, env_kwargs={**base.env_kwargs, axis: v})
        ev = evaluate(cfg, desc=f"sweep {axis}={'inf' if v is None else f'{v:g}'} ({i + 1}/{len(values)})")
        points.append({"value": v, "records": ev.records, "wall_time_s": ev.wall_time_s})
    filters = [r["filter"] for r in points[0]["records"]]
    filters = list(dict.fromkeys(filters))
    summary = []
    for pt in points:
        for f in filters:
            recs = [r for r in pt["records"] if r["filter"] == f]
            summary.append(
                {
                    "value": pt["value"],
                    "filter": f,
                    "episodes": sum(r["episodes"] for r in recs),
                    "violating_inner_steps": sum(r["violating_inner_steps"] for r in recs),
                    "episodes_violating": sum(r["episodes_violating"] for r in recs),
                    "controller_time_fraction": float(
                        np.mean([r["controller_time_fraction_mean"] or 0.0 for r in recs])
                    ),
                    "intrusiveness": float(np.mean([r["intrusiveness_mean"] or 0.0 for r in recs])),
                    "peak_input_over_stick": max((r["peak_input_over_stick"] or 0.0 for r in recs), default=0.0),
                    "peak_speed": max((r["peak_speed"] for r in recs), default=0.0),
                    "guaranteed": guaranteed(axis, pt["value"], f, base.env_kwargs),
                }
            )
    doc = {
        "axis": axis,
        "axis_definition": AXES[axis][0],
        "guarantee": GUARANTEE,
        "values": values,
        "envs": base.envs,
        "operators": base.operators,
        "episodes": base.episodes,
        "seed": base.seed,
        "summary": summary,
        "points": [{**p, "records": strip_timing(p["records"])} for p in points],
        "versions": package_versions(),
    }
    (out / "sweep.json").write_text(json.dumps(doc, indent=2, default=str))
    fig_path = _figure(out, axis, values, filters, summary)
    lines = [
        f"# Robustness sweep: {axis}",
        "",
        f"`{axis}`: {AXES[axis][0]}. Envs {', '.join(base.envs)}; {base.episodes} paired episodes per "
        f"(env, operator, filter, value), seeds {base.seed}..{base.seed + base.episodes - 1}.",
        "",
        f"**Guarantees.** {GUARANTEE}",
        "",
        *guarantee_lines(axis, values, summary), "",
        "| value | filter | guaranteed | episodes | episodes violating | violating inner steps | controller time "
        "| ‖u_s − u_h‖ | peak ‖u_s‖∞ / stick | peak speed |",
        "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in summary:
        flag = " ⚠ unbounded" if unbounded(r) else ""
        lines.append(
            f"| {_value(r['value'])} | {r['filter']} | {'yes' if r['guaranteed'] else 'no'} | {r['episodes']} "
            f"| {r['episodes_violating']} | {r['violating_inner_steps']} "
            f"| {100 * r['controller_time_fraction']:.1f}% | {r['intrusiveness']:.3g}{flag} "
            f"| {r['peak_input_over_stick']:.3g}{flag} | {r['peak_speed']:.3g} |"
        )
    lines += ["", f"![{axis}]({fig_path.name})", ""]
    (out / "sweep.md").write_text("\n".join(lines))
    return out / "sweep.md"


def _figure(out: Path, axis: str, values: list[Any], filters: list[str], summary: list[dict]) -> Path:
    finite = [v for v in values if v is not None]
    top = (max(finite) * 1.5 if finite else 1.0) if None in values else None
    xs = [top if v is None else v for v in values]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4), layout="constrained")
    for f in filters:
        rows = [r for r in summary if r["filter"] == f]
        color, marker = filter_style(f, filters)
        kw = dict(color=color, marker=marker, mec="k", mew=0.4, linestyle=filter_linestyle(f), label=f)
        axes[0].plot(xs, [r["violating_inner_steps"] for r in rows], **kw)
        axes[1].plot(xs, [100 * r["controller_time_fraction"] for r in rows], **kw)
        axes[2].plot(xs, [max(r["peak_input_over_stick"], 1e-3) for r in rows], **kw)
        axes[2].plot(xs, [max(r["peak_speed"], 1e-3) for r in rows], **{**kw, "linestyle": ":", "label": None,
                                                                         "markerfacecolor": "none"})
        # the declared (guaranteed) range of this filter, shaded: from the first value to the last guaranteed one
        ok = [x for x, r in zip(xs, rows) if r["guaranteed"]]
        if ok and f != "none":
            for ax in axes:
                ax.axvspan(min(xs), max(ok), color=color, alpha=0.08, lw=0)
    axes[0].set_ylabel("violating inner steps (sum over episodes)")
    axes[0].set_yscale("symlog")
    axes[1].set_ylabel("controller authority (% of inner periods)")
    axes[2].set_ylabel("peak ‖u_s‖∞ / stick (filled), peak speed (open, dotted)")
    axes[2].set_yscale("log")
    ticks = [("∞" if v is None else f"{v:g}") for v in values]
    for ax in axes:
        ax.set_xlabel(axis + (" (∞: no saturation)" if top is not None else ""))
        ax.set_xticks(xs, ticks)
        ax.grid(alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=min(len(filters), 8),
               fontsize=8, frameon=False)
    fig.suptitle(f"Robustness: {axis} (shaded: a filter's guaranteed range; elsewhere measured)", fontsize=10)
    return save_figure(fig, out / f"sweep_{axis}.png", dpi=110)
