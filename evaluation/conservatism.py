r"""Conservatism, measured against the viability kernel: how much of the safe state space each
filter gives up.

``python evaluate.py conservatism --out DIR`` (needs the extra ``.[hj]`` unless the grids are
cached). Box-v0 and Reach-v0 share the plant (16) and the set (17); they differ only in the
stick's scale (``input_scale`` 1 and 10), which none of the sets below depends on. So the
measurement is per actuator bound ``u_max``: the default ``1, 2`` (Box-v0's stick scale and
twice it) and ``5, 10`` (Reach-v0's).

For each ``u_max``, states ``x = (p, p')`` are drawn uniformly with ``p`` in the env's start region
``[-1, 3] x [-0.5, 4]`` and ``|p'_i| <= w / 2`` (``w`` the kernel grid's speed bound, so the
samples keep away from the grid's artificial limits ``p1 <= 4`` and ``|p'| <= w``), and classified
by

- the kernel ``V >= 0`` (the ``hj`` filter's grid, :mod:`safeshare_env.filters.hj_grid`);
- the ``state`` filter's certified set: :meth:`BrakingCertificate.passes
  <safeshare_env.filters.certificate.BrakingCertificate.passes>` (``p`` and the braking stopping
  point ``delta`` inside ``P_a``, and the brake within ``u_max`` all the way to the stop);
- the CBF's safe set: every row's ``h = -x - delta >= 0`` and ``psi = h' + l1 h >= 0``
  (:meth:`CBFFilter.psi <safeshare_env.filters.cbf.CBFFilter.psi>`), what its condition keeps.

Reported: the kernel's share of the samples; each set's coverage of the kernel,
``P(in set | in kernel)``; the share of what each treats as unsafe that is safe,
``P(in kernel | not in set)``; and the share of each set outside the kernel,
``P(not in kernel | in set)`` (states the set calls safe from which no bounded input is: the CBF
with an input bound has no guarantee; for the certificate it is the grid's error). States with
``|V| <`` the grid's margin are counted by the sign of ``V`` and their share is reported too.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ConservatismRow", "measure", "markdown_table", "plot_slices", "add_arguments", "main", "DEFAULT_U_MAX"]

#: the actuator bounds measured by default: Box-v0's stick scale (1) and twice it, Reach-v0's (10) and half it
DEFAULT_U_MAX = (1.0, 2.0, 5.0, 10.0)


@dataclass
class ConservatismRow:
    """One ``u_max``'s measurement (module docstring); shares in ``[0, 1]``."""

    u_max: float
    samples: int
    kernel: float  #: P(V >= 0)
    band: float  #: P(|V| < margin): the grid's uncertain band
    state_cover: float  #: P(certified | kernel)
    cbf_cover: float  #: P(CBF safe | kernel)
    state_false_unsafe: float  #: P(kernel | not certified)
    cbf_false_unsafe: float  #: P(kernel | not CBF safe)
    state_outside: float  #: P(not kernel | certified)
    cbf_outside: float  #: P(not kernel | CBF safe)
    grid: str
    compute_s: float
    cached: bool


def _share(a: NDArray, given: NDArray) -> float:
    return float(a[given].mean()) if given.any() else float("nan")


def _filters(u_max: float, **hj_kwargs: Any) -> tuple[Any, Any, Any, Any]:
    from safeshare_env.env import SafeShareEnv
    from safeshare_env.filters import SharedControlLaw
    from safeshare_env.filters.baselines import CBFFilter, HJFilter

    env = SafeShareEnv()
    hj = HJFilter(env.system, env.set, env.control_dt, u_max=u_max, region=env.start_region, **hj_kwargs)
    state = SharedControlLaw(env.system, env.set, env.control_dt, u_max=u_max)
    cbf = CBFFilter(env.system, env.set, env.control_dt, u_max=u_max)
    return env, hj, state, cbf


def _classify(env: Any, hj: Any, state: Any, cbf: Any, y: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    n = env.system.n
    p, v = y[..., :n], y[..., n:]
    V = hj.values(y)
    cert = state.cert.passes(y)
    x = p @ cbf.S.T + cbf.T
    cbf_safe = ((-x - cbf.delta >= 0.0) & (cbf.psi(p, v) >= 0.0)).all(-1)
    return V, cert, cbf_safe, env.set.contains(p)


def measure(u_max: float, samples: int = 200_000, seed: int = 0, **hj_kwargs: Any) -> ConservatismRow:
    """The measurement at one ``u_max`` (module docstring); ``hj_kwargs`` go to the ``hj`` filter (grid)."""
    env, hj, state, cbf = _filters(u_max, **hj_kwargs)
    rng = np.random.default_rng(seed)
    lo, hi = env.start_region
    n = env.system.n
    p = rng.uniform(lo, hi, size=(samples, n))
    v = rng.uniform(-hj.speed / 2, hj.speed / 2, size=(samples, n))
    y = np.hstack([p, v])
    V, cert, cbf_safe, _ = _classify(env, hj, state, cbf, y)
    ker = V >= 0.0
    meta = hj.value.meta
    return ConservatismRow(
        u_max=float(u_max), samples=int(samples), kernel=float(ker.mean()),
        band=float((np.abs(V) < hj.margin).mean()),
        state_cover=_share(cert, ker), cbf_cover=_share(cbf_safe, ker),
        state_false_unsafe=_share(ker, ~cert), cbf_false_unsafe=_share(ker, ~cbf_safe),
        state_outside=_share(~ker, cert), cbf_outside=_share(~ker, cbf_safe),
        grid="x".join(str(s) for s in hj.shape), compute_s=float(meta["compute_s"]), cached=bool(meta.get("cached")),
    )


def markdown_table(rows: list[ConservatismRow]) -> str:
    """The table of the measurement, in markdown (percentages)."""
    head = ("| u_max | kernel | state covers | CBF covers | state: unsafe but safe | CBF: unsafe but safe "
            "| state outside kernel | CBF outside kernel | band |V|<m | grid, solve |\n"
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n")
    pct = lambda x: "n/a" if np.isnan(x) else f"{100 * x:.1f}%"  # noqa: E731
    body = "".join(
        f"| {r.u_max:g} | {pct(r.kernel)} | {pct(r.state_cover)} | {pct(r.cbf_cover)} | {pct(r.state_false_unsafe)} "
        f"| {pct(r.cbf_false_unsafe)} | {pct(r.state_outside)} | {pct(r.cbf_outside)} | {pct(r.band)} "
        f"| {r.grid}, {r.compute_s:.0f} s |\n" for r in rows)
    return head + body


def plot_slices(u_maxes: list[float], path: Path, speed_fraction: float = 0.25, **hj_kwargs: Any) -> Path:
    """Slices of the kernel and of the two filters' sets in the ``p`` plane, at ``p' = 0`` and at
    ``p' = (s, s)`` with ``s = speed_fraction * w``: one row of panels per ``u_max``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(u_maxes), 2, figsize=(9, 3.6 * len(u_maxes)), squeeze=False)
    for row, u in enumerate(u_maxes):
        env, hj, state, cbf = _filters(u, **hj_kwargs)
        lo, hi = hj.domain
        g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], 241), np.linspace(lo[1], hi[1], 221), indexing="xy")
        p = np.stack([g1, g2], -1)
        for col, s in enumerate((0.0, speed_fraction * hj.speed)):
            y = np.concatenate([p, np.full_like(p, s)], -1)
            V, cert, cbf_safe, inside = _classify(env, hj, state, cbf, y)
            ax = axes[row, col]
            ax.contourf(g1, g2, np.where(inside, 0.0, 1.0), levels=[0.5, 1.5], colors=["0.85"])
            ax.contourf(g1, g2, (V >= 0).astype(float), levels=[0.5, 1.5], colors=["tab:green"], alpha=0.35)
            ax.contour(g1, g2, cert.astype(float), levels=[0.5], colors=["tab:blue"], linewidths=1.5)
            ax.contour(g1, g2, cbf_safe.astype(float), levels=[0.5], colors=["tab:red"], linewidths=1.5,
                       linestyles="--")
            ax.set_title(f"u_max = {u:g}, p' = ({s:.2g}, {s:.2g})", fontsize=9)
            ax.set_xlabel("p1")
            ax.set_ylabel("p2")
            ax.set_aspect("equal")
    handles = [plt.Rectangle((0, 0), 1, 1, color="tab:green", alpha=0.35), plt.Line2D([], [], color="tab:blue"),
               plt.Line2D([], [], color="tab:red", linestyle="--"), plt.Rectangle((0, 0), 1, 1, color="0.85")]
    fig.legend(handles, ["HJ viability kernel (V >= 0)", "state filter: certified set", "CBF: safe set",
                         "outside P_a"], loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


HELP = __doc__.split("\n\n", 1)[0]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``conservatism`` subcommand's options."""
    p.add_argument("--out", dest="cons_out", required=True, metavar="DIR",
                   help="output directory: conservatism.md, conservatism.json, conservatism.png")
    p.add_argument("--u-max", dest="cons_u_max", default=",".join(f"{u:g}" for u in DEFAULT_U_MAX), metavar="LIST",
                   help="actuator bounds, comma-separated (default %(default)s)")
    p.add_argument("--samples", dest="cons_samples", type=int, default=200_000, metavar="N",
                   help="states sampled per u_max (default %(default)s)")
    p.add_argument("--seed", dest="cons_seed", type=int, default=0, metavar="S", help="sampling seed (default 0)")


def main(ns: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Run the measurement, print the table (rich), write the markdown, the JSON and the figure."""
    try:
        u_maxes = [float(s) for s in ns.cons_u_max.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--u-max must be comma-separated numbers, got {ns.cons_u_max!r}")
    if not u_maxes or not all(np.isfinite(u) and u > 0 for u in u_maxes):
        parser.error(f"--u-max must be finite positive numbers, got {ns.cons_u_max!r}")
    if ns.cons_samples < 1:
        parser.error(f"--samples must be >= 1, got {ns.cons_samples}")
    out = Path(ns.cons_out)
    rows = [measure(u, ns.cons_samples, ns.cons_seed) for u in u_maxes]
    table = markdown_table(rows)
    fig = plot_slices(u_maxes, out / "conservatism.png")
    out.mkdir(parents=True, exist_ok=True)
    (out / "conservatism.md").write_text("# Conservatism against the HJ viability kernel\n\n" + table
                                         + f"\n![slices]({fig.name})\n")
    (out / "conservatism.json").write_text(json.dumps([asdict(r) for r in rows], indent=2))
    from rich.console import Console
    from rich.table import Table

    t = Table(title="Conservatism against the HJ viability kernel (Box-v0 / Reach-v0: plant (16), set (17))")
    for col in ("u_max", "kernel", "state covers", "CBF covers", "state: unsafe but safe", "CBF: unsafe but safe",
                "state outside", "CBF outside"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(*(f"{r.u_max:g}",) + tuple(f"{100 * x:.1f}%" for x in (
            r.kernel, r.state_cover, r.cbf_cover, r.state_false_unsafe, r.cbf_false_unsafe, r.state_outside,
            r.cbf_outside)))
    Console().print(t)
    print(f"wrote {out / 'conservatism.md'}, {out / 'conservatism.json'}, {fig}")
    return 0
