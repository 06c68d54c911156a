r"""Interventions relative to the least restrictive filter: every filter's controller time and
intrusiveness as ratios to ``hj``'s on the same paired episodes (issue 27, item 3).

``hj`` (:mod:`safeshare_env.filters.hj`) lets ``u_h`` through unless the next state would leave
the viability kernel, so it takes authority only when it must (up to its grid's error). When a
run has it on an env, every other filter of that env (``none`` apart: it never acts) is compared
with it episode by episode: the same (operator, seed) under both, so the same starts, goals and
operator randomness (:mod:`.runner`'s paired seeds). Per (env, operator, filter):

- ``controller_time_ratio`` = mean over the paired episodes of the filter's controller time
  fraction / the same mean of ``hj``'s;
- ``intrusiveness_ratio`` = mean over the paired episodes of the filter's mean ``||u_s - u_h||``
  / the same mean of ``hj``'s.

A ratio of means (not a mean of per-episode ratios, which an episode where ``hj`` never acts
would make infinite). **Zero denominator**: where ``hj``'s mean is 0 the ratio is null in
metrics.json and, in report.md, ``∞`` if the filter's mean is above 0 (it acted where the least
restrictive filter never had to) or ``–`` if both are 0 (neither acted: nothing to compare).
Per env the same ratios over all the env's operators (their paired episodes pooled) give the
sentence the report opens with.

``hj`` needs a finite input bound. Where the env declares none (Box-v0, Reach-v0, Obstacle-v0 by
default), its factory takes the stick's full scale ``input_scale``: ``hj`` then runs under
``|u|_inf <= input_scale`` while the other filters run without a bound (their ``u_s`` may exceed
the stick, the ``peak ‖u_s‖∞ / stick`` column); the report says so (:func:`reference_bound`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from safeshare_env.filters.spec import parse_filter_spec

from .metrics import EpisodeResult, controller_time_fraction, filter_label, intrusiveness

__all__ = ["REFERENCE", "ZERO_RULE", "paired_ratio", "ratio_cell", "reference_label", "ratio_rows",
           "reference_bound", "ratios_document", "opening_sentence", "ratio_section"]

#: the least restrictive filter's registered name
REFERENCE = "hj"
#: the rule for a zero denominator, as the report states it
ZERO_RULE = ("where `hj`'s mean is 0, the ratio is `∞` if the filter's is above 0 (it acted where the least "
             "restrictive filter never had to) and `–` if both are 0 (neither acted); metrics.json keeps null "
             "there, with both means")
#: the two compared metrics: row key -> per-episode function
_METRICS = {"controller_time": controller_time_fraction, "intrusiveness": intrusiveness}


def paired_ratio(value: float, reference: float) -> float | None:
    """``value / reference``, or None where ``reference`` is 0 (:func:`ratio_cell` tells ``∞``
    from ``–``).

    Raises:
        TypeError: not real numbers.
        ValueError: a negative or non-finite value (both are means of non-negative metrics).
    """
    for name, v in (("value", value), ("reference", reference)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise TypeError(f"{name} must be a real number, got {type(v).__name__} {v!r}")
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"{name} must be finite and >= 0 (a mean of a non-negative metric), got {v!r}")
    return None if reference == 0 else float(value) / float(reference)


def ratio_cell(value: float, reference: float) -> str:
    """The report's cell of :func:`paired_ratio`: ``1.40×`` (two decimals below 10, one below 100;
    ``<0.01×`` above 0 but below 0.005), ``∞`` (``reference`` 0, ``value`` > 0) or ``–`` (both 0)."""
    r = paired_ratio(value, reference)
    if r is None:
        return "∞" if value > 0 else "–"
    if 0 < r < 0.005:  # not rounded to a zero it is not
        return "<0.01×"
    return f"{r:.2f}×" if r < 10 else f"{r:.1f}×" if r < 100 else f"{r:.0f}×"


def reference_label(labels: Sequence[str]) -> str | None:
    """The label of the least restrictive filter among ``labels``: ``"hj"`` if present, else the
    first ``hj[...]`` spec; None without one."""
    if REFERENCE in labels:
        return REFERENCE
    return next((lab for lab in labels if lab != "none" and parse_filter_spec(lab)[0] == REFERENCE), None)


def _means(eps: Sequence[EpisodeResult]) -> dict[str, float]:
    return {k: float(np.mean([f(r) for r in eps])) for k, f in _METRICS.items()}


def _row(base: dict[str, Any], mine: Sequence[EpisodeResult], ref: Sequence[EpisodeResult]) -> dict[str, Any]:
    a, b = _means(mine), _means(ref)
    row = dict(base)
    for k in _METRICS:
        row[k] = a[k]
        row[f"reference_{k}"] = b[k]
        row[f"{k}_ratio"] = paired_ratio(a[k], b[k])
    return row


def ratio_rows(results: Sequence[EpisodeResult],
               labels: dict[str, Sequence[str]] | None = None) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``(rows, env_rows)``: per (env, operator, filter) and per (env, filter) over the env's
    operators, the paired means and ratios (module docstring) of every filter but ``none`` and
    the reference, on each env whose labels have a reference (:func:`reference_label`).

    Args:
        results: the run's episodes (:class:`~.metrics.EpisodeResult`).
        labels: per env, its filter labels in report order (default: in order of appearance).

    ``rows`` are ordered by env, operator, then filter (``labels``' order). Each row: ``env``,
    ``operator`` (not in ``env_rows``), ``filter``, ``reference``, ``episodes``
    and ``seeds`` (the paired ones: the seeds both ran), then for ``controller_time`` and
    ``intrusiveness``: the filter's mean, ``reference_<metric>`` and ``<metric>_ratio`` (None
    where the reference's mean is 0). An (operator, filter) without a paired episode has no row.

    Raises:
        TypeError: ``results`` holds something other than episode results.
    """
    results = list(results)
    if not all(isinstance(r, EpisodeResult) for r in results):
        raise TypeError("results must be EpisodeResult objects (Evaluation.results)")
    by: dict[tuple[str, str, str], dict[int, EpisodeResult]] = {}
    order: dict[str, list[str]] = {}
    ops: dict[str, list[str]] = {}
    for r in results:
        lab = filter_label(r.safety_filter)
        by.setdefault((r.env_id, r.operator, lab), {})[r.seed] = r
        if lab not in order.setdefault(r.env_id, []):
            order[r.env_id].append(lab)
        if r.operator not in ops.setdefault(r.env_id, []):
            ops[r.env_id].append(r.operator)
    rows: list[dict[str, Any]] = []
    env_rows: list[dict[str, Any]] = []
    for env, seen in order.items():
        env_labels = [lab for lab in (labels or {}).get(env, seen) if lab in seen]
        ref = reference_label(env_labels)
        if ref is None:
            continue
        env_ops: list[dict[str, Any]] = []
        for lab in env_labels:
            if lab in ("none", ref):
                continue
            mine_all: list[EpisodeResult] = []
            ref_all: list[EpisodeResult] = []
            for op in ops[env]:
                a, b = by.get((env, op, lab), {}), by.get((env, op, ref), {})
                seeds = sorted(set(a) & set(b))
                if not seeds:
                    continue
                mine, theirs = [a[s] for s in seeds], [b[s] for s in seeds]
                mine_all += mine
                ref_all += theirs
                env_ops.append(_row({"env": env, "operator": op, "filter": lab, "reference": ref,
                                     "episodes": len(seeds), "seeds": seeds}, mine, theirs))
            if mine_all:
                env_rows.append(_row({"env": env, "filter": lab, "reference": ref, "episodes": len(mine_all),
                                      "seeds": sorted({r.seed for r in mine_all})}, mine_all, ref_all))
        rows += sorted(env_ops, key=lambda r: ops[env].index(r["operator"]))  # by operator, then filter (stable)
    return rows, env_rows


def reference_bound(env_id: str, kwargs: dict[str, Any], env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """The input bound the reference ran under on ``env_id`` with its filter ``kwargs`` (as
    :func:`~safeshare_env.filters.hj.hj_factory` takes it): ``u_max`` (the filter's), ``env_u_max``
    (the env's, None without one: the other filters then run unbounded), ``input_scale`` (the
    stick's full scale) and ``source`` (``"filter_kwargs"``, ``"env"`` or ``"stick"``)."""
    import gymnasium as gym

    env = gym.make(env_id, **(env_kwargs or {}))
    try:
        base = env.unwrapped
        env_u = None if base.u_max is None else float(base.u_max)
        scale = float(base.input_scale)
    finally:
        env.close()
    if kwargs.get("u_max") is not None:
        u, source = float(kwargs["u_max"]), "filter_kwargs"
    elif env_u is not None:
        u, source = env_u, "env"
    else:
        u, source = scale, "stick"
    return {"u_max": u, "env_u_max": env_u, "input_scale": scale, "source": source}


def _bound_text(bound: dict[str, Any], ref: str) -> str:
    u, env_u = _g(bound["u_max"]), bound["env_u_max"]
    if env_u is None:
        why = "the stick's full scale" if bound["source"] == "stick" else "its filter_kwargs" + (
            ", the stick's full scale" if bound["u_max"] == bound["input_scale"] else "")
        return f"`{ref}` runs under |u|∞ ≤ {u} ({why}) while the other filters run without an input bound"
    if bound["u_max"] == env_u:
        return f"every filter runs under the env's bound |u|∞ ≤ {u}"
    return f"`{ref}` runs under |u|∞ ≤ {u}, the other filters under the env's |u|∞ ≤ {_g(env_u)}"


def _g(v: float) -> str:
    return f"{v:g}"


def ratios_document(rows: list[dict[str, Any]], env_rows: list[dict[str, Any]],
                    bounds: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """metrics.json's ``ratios_to_least_restrictive``: the rule, per env the reference and its
    bound with the pooled rows, and the per-operator rows."""
    envs = []
    for env in dict.fromkeys(r["env"] for r in env_rows):
        envs.append({"env": env, "reference": next(r["reference"] for r in env_rows if r["env"] == env),
                     "bound": bounds[env], "filters": [r for r in env_rows if r["env"] == env]})
    return {"reference": REFERENCE, "zero_rule": ZERO_RULE.replace("`", ""), "envs": envs, "rows": rows}


def opening_sentence(env_slug: str, env_rows: list[dict[str, Any]], bound: dict[str, Any]) -> list[str]:
    """The report's opening reading of the ratios on one env (empty without rows): ``state holds
    authority 1.40× as long as the least restrictive filter and changes the input 2.10× as much;
    cbf 9.00× and 0.58×``."""
    if not env_rows:
        return []
    ref = env_rows[0]["reference"]
    first, rest = env_rows[0], env_rows[1:]
    parts = [f"`{first['filter']}` holds authority {_times(first, 'controller_time')} as long as the least restrictive "
             f"filter and changes the input {_times(first, 'intrusiveness')} as much",
             *(f"`{r['filter']}` {_times(r, 'controller_time')} and {_times(r, 'intrusiveness')}" for r in rest)]
    eps = max(r["episodes"] for r in env_rows)
    return [f"**{env_slug}, against `{ref}`** (the least restrictive filter, on the same {eps} paired episodes; "
            f"{_bound_text(bound, ref)}): " + "; ".join(parts) + "."]


def _times(row: dict[str, Any], key: str) -> str:
    cell = ratio_cell(row[key], row[f"reference_{key}"])
    return {"∞": f"∞× (`{row['reference']}`: 0)", "–": "–× (both 0)"}.get(cell, cell)


def ratio_section(rows: list[dict[str, Any]], env_rows: list[dict[str, Any]], bounds: dict[str, dict[str, Any]],
                  op_label: Any = str) -> list[str]:
    """The report's section "Against the least restrictive filter": the rule, per env the bound
    and one table row per operator and filter (then the env's operators pooled)."""
    if not rows:
        return []
    lines = ["## Against the least restrictive filter (hj)", "",
             "Per env, operator and filter, controller time and intrusiveness (mean ‖u_s − u_h‖) as ratios to "
             "`hj`'s on the same paired episodes (same seeds: same starts, goals and operator randomness): the mean "
             "over those episodes of the filter's value over the same mean of `hj`'s. `hj` takes authority only "
             "where the next state would leave the viability kernel, so a ratio above 1 is authority (or input "
             "change) beyond what safety needed, up to `hj`'s grid error; below 1, the filter acted less than the "
             "kernel under `hj`'s bound demands: it brakes later and harder than that bound allows (where the other "
             "filters run unbounded), or keeps a smaller margin. "
             f"Zero denominator: {ZERO_RULE}.", ""]
    for env in dict.fromkeys(r["env"] for r in rows):
        ref = next(r["reference"] for r in rows if r["env"] == env)
        lines += [f"- {env.split('/')[-1]}: {_bound_text(bounds[env], ref)}."]
    lines += ["", "| env | operator | filter | paired episodes | controller time (filter / hj) | ratio "
              "| ‖u_s − u_h‖ (filter / hj) | ratio |", "|---|---|---|---:|---:|---:|---:|---:|"]

    def line(r: dict[str, Any], op: str) -> str:
        return (f"| {r['env'].split('/')[-1]} | {op} | {r['filter']} | {r['episodes']} "
                f"| {100 * r['controller_time']:.1f}% / {100 * r['reference_controller_time']:.1f}% "
                f"| {ratio_cell(r['controller_time'], r['reference_controller_time'])} "
                f"| {_num(r['intrusiveness'])} / {_num(r['reference_intrusiveness'])} "
                f"| {ratio_cell(r['intrusiveness'], r['reference_intrusiveness'])} |")

    for env in dict.fromkeys(r["env"] for r in rows):
        lines += [line(r, op_label(r["operator"])) for r in rows if r["env"] == env]
        lines += [line(r, "**all**") for r in env_rows if r["env"] == env]
    return [*lines, ""]


def _num(v: float) -> str:
    return "0" if v == 0 else f"{v:.3g}"
