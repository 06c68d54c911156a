"""Regenerate the tables of numbers in README.md, so that they cannot go stale.

Each numeric table of the README sits in a named block between two markers::

    <!-- generated: demo (python benchmarks/readme_tables.py demo) -->
    ...
    <!-- end: demo -->

Given block names, this script gets the numbers -- by running the job that produces them with
the documented command's settings, or by reading that job's saved output (``--from``, or
``--saved`` for the outputs under ``benchmarks/results/`` that the README shows) -- renders them
with the package's own renderer and rewrites each block in place. ``--check`` rewrites nothing:
it exits 1 with a diff if a block differs from what the data gives.

    python benchmarks/readme_tables.py envelope                    # pure computation: instant
    python benchmarks/readme_tables.py demo                        # runs `evaluate.py demo` (~1 min)
    python benchmarks/readme_tables.py report --from reports/X     # a report directory (or its metrics.json)
    python benchmarks/readme_tables.py campaign --from reports/camp/metrics.json
    python benchmarks/readme_tables.py speed --from reports/throughput.json
    python benchmarks/readme_tables.py omnisafe --from runs/omnisafe_compare --save benchmarks/results/omnisafe.json
    python benchmarks/readme_tables.py all --saved --check         # CI: the README vs benchmarks/results/

Blocks (``report`` is the three report blocks, ``all`` every block):

- ``demo``: ``python evaluate.py demo``'s table (:func:`evaluate.demo_table`); input: the JSON this
  script writes with ``--out`` when it runs the demo.
- ``report-box``, ``report-reach``, ``report-obstacle``: the reading and the table of one env from the report's
  ``report.md`` (:func:`evaluation.report.write_report`); input: a report directory.
- ``report-summary``: the summary table ``evaluate.py`` prints at the end
  (:func:`evaluation.report.summary_table`); input: the report's ``metrics.json``.
- ``envelope``: the sampled-data envelope at the defaults, from ``SharedControlLaw(...).envelope``
  (:func:`safeshare_env.filters.envelope.check_envelope`); computed, no input.
- ``campaign``: ``evaluate.py campaign``'s summary table
  (:func:`evaluation.campaign_report.summary_table`) and a line on the run; input:
  the campaign's ``metrics.json``.
- ``speed``: ``benchmarks/throughput.py``'s README table (:func:`throughput.readme_table`);
  input: its JSON (``--out``).
- ``training-speed``: seconds per 2,048 PPO steps per filter, ``benchmarks/training_speed.py``'s
  table (:func:`training_speed.readme_table`); input: its JSON (``--out``).
- ``ray-timing``: the same evaluate jobs with ``--workers 2`` and ``--backend ray``,
  ``benchmarks/ray_timing.py``'s table (:func:`ray_timing.readme_table`); input: its JSON.
- ``omnisafe``: ``benchmarks/omnisafe_compare.py``'s comparison, mean ± std per arm over its
  seeds; input: the script's ``--out`` directory (OmniSafe's ``progress.csv`` per run, read by
  :func:`omnisafe_summary`; ``--save JSON`` keeps the summary) or that summary.
- ``omnisafe-200k``: the same at four times the budget (``--arms ppolag-none,ppo-state --steps
  200000``), without the algorithm, env and seeds columns; input: as ``omnisafe``.

Running a job (no ``--from``/``--saved``) uses the documented command's settings; ``--episodes``
(demo, report, campaign) and ``--quick`` (speed) make it cheaper for a check, and ``--out`` keeps
its output.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = Path(__file__).resolve().parent
for _p in (str(ROOT), str(BENCHMARKS)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from readme_freshness import stale_runs  # noqa: E402  (benchmarks/ is on sys.path now)

#: the README this script maintains
README = ROOT / "README.md"
#: the saved outputs whose numbers the README shows (``--saved``)
RESULTS = BENCHMARKS / "results"


class ReadmeTablesError(Exception):
    """A block, a marker or an input is missing or wrong (the message says which)."""


# -- sources: where a block's numbers come from ---------------------------------------------------
@dataclass(frozen=True)
class Source:
    """A job whose output feeds one or more blocks."""

    name: str
    command: str
    """the documented command that produces the numbers"""
    saved: Path
    """its output as the README shows it (``--saved``)"""
    run: Callable[[argparse.Namespace, Path], Path]
    """run the job into a path (a file or a directory); return the path to read"""
    load: Callable[[Path], Any]
    """read the job's output from a file or directory"""


def _run(cmd: list[str]) -> None:
    print("$ " + " ".join(cmd), file=sys.stderr, flush=True)
    proc = subprocess.run(cmd, cwd=ROOT)
    if proc.returncode != 0:
        raise ReadmeTablesError(f"`{' '.join(cmd)}` failed with status {proc.returncode}")


def _file(path: Path, name: str) -> Path:
    """``path`` if it is a file, ``path / name`` if it is a directory; it must exist."""
    target = path / name if path.is_dir() else path
    if not target.is_file():
        raise ReadmeTablesError(f"input not found: {target}" + ("" if path.is_dir() or path.exists() else
                                                                 f" (no file or directory {path})"))
    return target


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReadmeTablesError(f"{path} is not JSON: {exc}") from exc


# demo: evaluate.py's functions, in this process
def _run_demo(args: argparse.Namespace, out: Path) -> Path:
    import evaluate

    demo_args = evaluate.DemoArgs(**({"episodes": args.episodes} if args.episodes else {}), progress=not args.quiet)
    rows = evaluate.demo_rows(demo_args)
    out = out / "demo.json" if out.is_dir() or not out.suffix else out  # a directory, or a .json file
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"command": "python evaluate.py demo" + (f" --episodes {args.episodes}" if args.episodes else ""),
           "env": demo_args.env, "episodes": demo_args.episodes, "seed": demo_args.seed,
           "rows": [{f.name: getattr(r, f.name) for f in fields(r)} for r in rows]}
    out.write_text(json.dumps(doc, indent=2) + "\n")
    return out


def _load_demo(path: Path) -> Any:
    import evaluate

    doc = _json(_file(path, "demo.json"))
    try:
        return [evaluate.DemoRow(**r) for r in doc["rows"]]
    except (KeyError, TypeError) as exc:
        raise ReadmeTablesError(f"{path}: not a demo output of this script ({exc})") from exc


# report: evaluate.py (the default benchmark) as a subprocess, read from its directory
def _run_report(args: argparse.Namespace, out: Path) -> Path:
    cmd = [sys.executable, "evaluate.py", "--workers", str(args.workers), "--out", str(out)]
    _run(cmd + (["--episodes", str(args.episodes)] if args.episodes else []) + (["--quiet"] if args.quiet else []))
    return out


def _load_report(path: Path) -> dict[str, Any]:
    metrics = _file(path, "metrics.json")
    report = metrics.parent / "report.md"
    if not report.is_file():
        raise ReadmeTablesError(f"input not found: {report} (a report directory holds metrics.json and report.md)")
    doc = _json(metrics)
    if "records" not in doc:
        raise ReadmeTablesError(f"{metrics}: not an evaluation report's metrics.json (no 'records')")
    return {"metrics": doc, "report": report.read_text()}


# campaign: evaluate.py campaign as a subprocess
def _run_campaign(args: argparse.Namespace, out: Path) -> Path:
    cmd = [sys.executable, "evaluate.py", "campaign", "--episodes", str(args.episodes or 10000),
           "--lookahead-fraction", "0.02", "--workers", str(args.workers), "--out", str(out)]
    _run(cmd + (["--quiet"] if args.quiet else []))
    return out


def _load_campaign(path: Path) -> dict[str, Any]:
    metrics = _file(path, "metrics.json")
    doc = _json(metrics)
    if "totals" not in doc or "config" not in doc:
        raise ReadmeTablesError(f"{metrics}: not a campaign's metrics.json (no 'totals'/'config')")
    return doc


# speed: benchmarks/throughput.py as a subprocess
def _run_speed(args: argparse.Namespace, out: Path) -> Path:
    out = out / "throughput.json" if out.is_dir() or not out.suffix else out  # a directory, or a .json file
    _run([sys.executable, "benchmarks/throughput.py", "--out", str(out)] + (["--quick"] if args.quick else []))
    return out


def _load_speed(path: Path) -> dict[str, Any]:
    doc = _json(_file(path, "throughput.json"))
    if not {"single", "vector", "cost_us"} <= set(doc):
        raise ReadmeTablesError(f"{path}: not a throughput.py output (needs 'single', 'vector', 'cost_us')")
    return doc


# training-speed: benchmarks/training_speed.py as a subprocess
def _run_training_speed(args: argparse.Namespace, out: Path) -> Path:
    out = out / "training_speed.json" if out.is_dir() or not out.suffix else out
    _run([sys.executable, "benchmarks/training_speed.py", "--out", str(out)])
    return out


def _load_training_speed(path: Path) -> dict[str, Any]:
    doc = _json(_file(path, "training_speed.json"))
    if not {"rows", "steps", "env"} <= set(doc) or not all({"filter", "train_seconds"} <= set(r) for r in doc["rows"]):
        raise ReadmeTablesError(f"{path}: not a training_speed.py output (needs 'rows' of filter/train_seconds)")
    return doc


# ray-timing: benchmarks/ray_timing.py as a subprocess (Ray must be importable by this Python)
def _run_ray_timing(args: argparse.Namespace, out: Path) -> Path:
    out = out / "ray_timing.json" if out.is_dir() or not out.suffix else out
    _run([sys.executable, "benchmarks/ray_timing.py", "--out", str(out)])
    return out


def _load_ray_timing(path: Path) -> dict[str, Any]:
    doc = _json(_file(path, "ray_timing.json"))
    if "rows" not in doc or not all({"job", "workers_2", "ray"} <= set(r) for r in doc["rows"]):
        raise ReadmeTablesError(f"{path}: not a ray_timing.py output (needs 'rows' of job/workers_2/ray)")
    return doc


# omnisafe: benchmarks/omnisafe_compare.py's run directory (OmniSafe's progress.csv per run), or its summary
#: the arms of the README's comparison, in its order
OMNISAFE_ARMS = ("ppolag-none", "ppo-state", "ppolag-state", "ppo-none")


def _csv_rows(path: Path) -> list[dict[str, float]]:
    import csv

    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", "nan")} for row in csv.DictReader(f)]


def omnisafe_summary(runs_dir: Path) -> dict[str, Any]:
    """A compact summary of ``omnisafe_compare.py``'s runs under ``runs_dir`` (its ``--out``).

    Per finished run (``ARM/ALGO-{ENV}/seed-NNN-*/progress.csv`` whose last ``TotalEnvSteps``
    reaches its ``config.json``'s ``train_cfgs.total_steps``, and that has the script's
    ``runs/ARM-seedN.json``): the training figures from ``progress.csv`` (the last epoch's mean
    ``EpRet``, ``EpCost`` and intervened steps, the mean ``EpCost`` over the epochs, the final
    Lagrange multiplier) and, from the script's JSON, the ``Evaluator``'s final-policy figures and
    the wall time (OmniSafe's logs do not hold them). Unfinished runs are listed as skipped.

    Raises:
        ReadmeTablesError: no finished run under ``runs_dir``.
    """
    runs, skipped = [], []
    for progress in sorted(runs_dir.glob("*/**/seed-*/progress.csv")):
        log_dir = progress.parent
        arm = log_dir.relative_to(runs_dir).parts[0]
        seed = int(log_dir.name.split("-")[1])
        rel = str(log_dir.relative_to(runs_dir))
        rows = _csv_rows(progress)
        cfg_file, saved = log_dir / "config.json", runs_dir / "runs" / f"{arm}-seed{seed}.json"
        total = _json(cfg_file).get("train_cfgs", {}).get("total_steps") if cfg_file.is_file() else None
        if not rows or total is None or rows[-1].get("TotalEnvSteps", 0) < total or not saved.is_file():
            skipped.append({"arm": arm, "seed": seed, "log_dir": rel, "epochs": len(rows),
                            "why": "no runs/*.json (not evaluated)" if rows and total and
                                   rows[-1].get("TotalEnvSteps", 0) >= total else "unfinished"})
            continue
        result = _json(saved)["result"]
        algo, env_id = "/".join(log_dir.relative_to(runs_dir).parts[1:-1]).split("-{", 1)  # ALGO-{safeshare/X-v0}
        last = rows[-1]
        runs.append({
            "arm": arm, "algo": algo, "env_id": env_id.rstrip("}"),
            "seed": seed, "log_dir": rel, "epochs": len(rows), "steps": int(last["TotalEnvSteps"]),
            "train_ep_ret": last["Metrics/EpRet"], "train_ep_cost": last["Metrics/EpCost"],
            "train_ep_cost_mean_all_epochs": sum(r["Metrics/EpCost"] for r in rows) / len(rows),
            "train_intervened_steps": last.get("SafeShare/EpIntervenedSteps", 0.0),
            "lagrange_multiplier": last.get("Metrics/LagrangeMultiplier"),
            "eval_ep_ret": result["eval_ep_ret"], "eval_ep_cost": result["eval_ep_cost"],
            "eval_episodes": result["eval_episodes"], "wall_time_s": result["wall_time_s"],
        })
    if not runs:
        raise ReadmeTablesError(f"{runs_dir}: no finished omnisafe_compare.py run (ARM/ALGO-{{ENV}}/seed-*/progress.csv "
                                f"with its runs/ARM-seedN.json)")
    order = {a: i for i, a in enumerate(OMNISAFE_ARMS)}
    runs.sort(key=lambda r: (order.get(r["arm"], len(order)), r["arm"], r["seed"]))
    return {"source": str(runs_dir), "runs": runs, "skipped": skipped}


def _run_omnisafe(args: argparse.Namespace, out: Path) -> Path:
    _run([sys.executable, "benchmarks/omnisafe_compare.py", "--arms", ",".join(OMNISAFE_ARMS),
          "--seeds", "0,1,2", "--out", str(out)])
    return out


def _run_omnisafe_200k(args: argparse.Namespace, out: Path) -> Path:
    _run([sys.executable, "benchmarks/omnisafe_compare.py", "--arms", "ppolag-none,ppo-state", "--steps", "200000",
          "--out", str(out)])
    return out


def _omnisafe_loader(name: str) -> Callable[[Path], dict[str, Any]]:
    """Read an ``omnisafe_compare.py`` ``--out`` directory (its runs), or a summary saved as ``name``."""

    def load(path: Path) -> dict[str, Any]:
        if path.is_dir() and not (path / name).is_file():
            return omnisafe_summary(path)
        doc = _json(_file(path, name))
        if "runs" not in doc:
            raise ReadmeTablesError(f"{path}: not an OmniSafe summary of this script (no 'runs')")
        return doc

    return load


_load_omnisafe = _omnisafe_loader("omnisafe.json")


SOURCES: dict[str, Source] = {
    "demo": Source("demo", "python evaluate.py demo", RESULTS / "demo.json", _run_demo, _load_demo),
    "report": Source("report", "python evaluate.py --workers 2", RESULTS / "report", _run_report, _load_report),
    "campaign": Source("campaign", "python evaluate.py campaign --episodes 10000 --lookahead-fraction 0.02 --workers 2",
                       RESULTS / "campaign", _run_campaign, _load_campaign),
    "speed": Source("speed", "python benchmarks/throughput.py", RESULTS / "throughput.json", _run_speed, _load_speed),
    "training-speed": Source("training-speed", "python benchmarks/training_speed.py", RESULTS / "training_speed.json",
                             _run_training_speed, _load_training_speed),
    "ray-timing": Source("ray-timing", "python benchmarks/ray_timing.py", RESULTS / "ray_timing.json",
                         _run_ray_timing, _load_ray_timing),
    "omnisafe": Source("omnisafe", "python benchmarks/omnisafe_compare.py --arms ppolag-none,ppo-state,ppolag-state,"
                                   "ppo-none --seeds 0,1,2", RESULTS / "omnisafe.json", _run_omnisafe, _load_omnisafe),
    "omnisafe-200k": Source("omnisafe-200k", "python benchmarks/omnisafe_compare.py --arms ppolag-none,ppo-state "
                                             "--steps 200000", RESULTS / "omnisafe_200k.json", _run_omnisafe_200k,
                            _omnisafe_loader("omnisafe_200k.json")),
}


# -- renderers: data -> the block's lines ---------------------------------------------------------
def render_demo(rows: Sequence[Any]) -> list[str]:
    """The demo block: ``evaluate.py demo``'s table."""
    import evaluate

    return evaluate.demo_table(list(rows))


def report_section(report_md: str, env_id: str) -> list[str]:
    """The reading (bullets) and the table of ``env_id``'s section of a ``report.md``.

    Raises:
        ReadmeTablesError: the report has no section for ``env_id``, or it has no table.
    """
    lines = report_md.splitlines()
    try:
        start = lines.index(f"## {env_id}") + 1
    except ValueError:
        envs = [ln[3:] for ln in lines if ln.startswith("## ")]
        raise ReadmeTablesError(f"report.md has no section '## {env_id}' (sections: {envs})") from None
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("## ")), len(lines))
    section = lines[start:end]
    bullets = [ln for ln in section if ln.startswith("- ")]
    table = [ln for ln in section if ln.startswith("|")]
    if not table:
        raise ReadmeTablesError(f"report.md's section '## {env_id}' has no table")
    return [*bullets, "", *table]


def render_report(env_id: str) -> Callable[[dict[str, Any]], list[str]]:
    """The renderer of one env's report cut (what :func:`write_report` wrote for it)."""

    def render(data: dict[str, Any]) -> list[str]:
        return report_section(data["report"], env_id)

    return render


def render_summary(data: dict[str, Any]) -> list[str]:
    """The summary block: ``evaluate.py``'s closing summary table, as a code block."""
    from evaluation.report import summary_table

    return ["```", *summary_table(data["metrics"]["records"]).splitlines(), "```"]


def render_campaign(doc: dict[str, Any]) -> list[str]:
    """The campaign block: a line on the run and the campaign's summary table."""
    from evaluation.campaign_report import summary_table

    cfg, run, vers = doc["config"], doc["run"], doc.get("versions", {})
    where = "as Ray tasks" if run.get("backend") == "ray" else f"with {run['workers']} worker(s)"
    secs = run["wall_time_s"]
    took = f"{secs:.0f} s" if secs < 120 else f"{secs / 60:.0f} min"
    command = re.sub(r"--out \S+", "--out DIR", run["command"])  # where it was written: not a result
    head = (f"`{command}`: seed {cfg['seed']}, {cfg['cases']:,} cases of {cfg['episodes_per_case']} episodes; "
            f"{took} {where}; numpy {vers.get('numpy')}, scipy {vers.get('scipy')}, "
            f"gymnasium {vers.get('gymnasium')}.")
    return [head, "", *summary_table(doc)]


def envelope_rows() -> dict[str, float]:
    """The envelope's numbers at the defaults: a ``state`` law built on ``safeshare/Box-v0``.

    Keys: ``control_dt``, ``eta``, ``eta_max`` (``1 / control_dt``), ``eta_h``, ``eps``,
    ``delta``, ``delta_ratio`` (``delta / eps``), ``eps_per_h`` (``eps_min / control_dt``),
    ``eps_min``, ``omega_b_h``, ``brake_rate``, ``stopping_distance_per_speed``, ``mode_max``
    (``MODE_LIMIT / control_dt``), ``mode_h``, ``brake_residual``,
    ``intersample_overshoot_per_speed``, ``intersample_safe_speed``.
    """
    from safeshare_env.filters.envelope import MODE_LIMIT

    import gymnasium as gym

    import safeshare_env  # noqa: F401  (registers the ids)

    env = gym.make("safeshare/Box-v0", safety_filter="state")
    try:
        law = env.unwrapped.input_law
        env_numbers = law.envelope  # check_envelope's output
        h, eps, delta = law.control_dt, law.eps, law.delta
    finally:
        env.close()
    ratio = delta / eps
    shape = math.sqrt(1.0 + math.log(eps / delta))
    return {
        "control_dt": h, "eta": law.eta, "eta_max": 1.0 / h, "eta_h": env_numbers["eta_h"],
        "eps": eps, "delta": delta, "delta_ratio": ratio, "eps_per_h": shape / ratio, "eps_min": h * shape / ratio,
        "omega_b_h": env_numbers["omega_b_h"], "brake_rate": law.brake_rate,
        "stopping_distance_per_speed": env_numbers["stopping_distance_per_speed"],
        "mode_max": MODE_LIMIT / h, "mode_h": env_numbers["mode_h"], "brake_residual": env_numbers["brake_residual"],
        "intersample_overshoot_per_speed": env_numbers["intersample_overshoot_per_speed"],
        "intersample_safe_speed": env_numbers["intersample_safe_speed"],
    }


def _residual(r: float) -> str:
    """A round-off residual as the README shows it: its size, not its BLAS-dependent digits."""
    return "below 1e-15 (round-off)" if r < 1e-15 else f"{r:.1g}"


def render_envelope(e: dict[str, float]) -> list[str]:
    """The envelope block from :func:`envelope_rows`."""
    return [
        f"| condition | why | at the defaults (`control_dt = {1000 * e['control_dt']:g} ms`) |",
        "|---|---|---|",
        f"| `eta · control_dt <= 1` | the velocity loop of (13), held one period, must not overshoot "
        f"| `eta <= {e['eta_max']:g}` (default {e['eta']:g}: `eta · control_dt = {e['eta_h']:.3g}`) |",
        f"| `ω_b · control_dt <= 1`, `ω_b = sqrt(1 + ln(eps/delta)) / delta` | the barrier's stiffness at the "
        f"closest admissible distance must be resolved by the period | `eps >= {e['eps_per_h']:.2g} · control_dt = "
        f"{e['eps_min']:.2g}` (default {e['eps']:g}: `ω_b · control_dt = {e['omega_b_h']:.2f}`) |",
        f"| `0 < delta < eps`, a point `delta` from every face | room for the certificate "
        f"| `delta = eps / {1 / e['delta_ratio']:g}` (default {e['delta']:g}) |",
        "| `ρ(A) · control_dt <= 1` (every eigenvalue of `A = [[0, I], [-M⁻¹G, -M⁻¹K]]`), `cond B_v <= 1e12` "
        "| the sampling must resolve the plant: a resonance beyond it is invisible at the samples, an unstable "
        f"mode runs the brake out of digits | modes up to {e['mode_max']:g} /s (Box-v0: `ρ(A) · control_dt = "
        f"{e['mode_h']:.2g}`); refused: the largest admissible `control_dt = 1 / ρ(A)` |",
        "| the brake's one-period map `A_d + B_d F` within `1e-9` of the proof's `[[I, B_λ], [0, λ I]]` "
        "| the certificate's identity `A_pp - B_p B_v⁻¹ A_vp = I` must hold to round-off (an ill-conditioned `M` "
        f"breaks it inside the time scale) | Box-v0: {_residual(e['brake_residual'])} |",
        "| between samples (a number, not a condition): `p(t)` stays in `P_a` while `‖p'‖∞ <= delta / c` at both "
        "ends of the period | every row of `p(t)` is within `c · max ‖p'‖∞` of the chord between the samples "
        f"| Box-v0: `c = {e['intersample_overshoot_per_speed']:.3g} s` (`control_dt / 4`), "
        f"`delta / c = {e['intersample_safe_speed']:.3g} m/s` |",
        "| the start's `p` and its stopping point `p + D p'` both `delta` inside (output: plus the error budget) "
        "| no input of the envelope can stop a faster start in time | at rest: `delta` from every face; "
        f"`D ≈ (1/brake_rate) I`, `brake_rate = {e['brake_rate']:g} /s` "
        f"(Box-v0: largest `D_ii` {e['stopping_distance_per_speed']:.3g} s) |",
    ]


def render_speed(doc: dict[str, Any]) -> list[str]:
    """The speed block: ``benchmarks/throughput.py``'s README table."""
    import throughput

    return throughput.readme_table(doc)


def render_training_speed(doc: dict[str, Any]) -> list[str]:
    """The training block: ``benchmarks/training_speed.py``'s README table."""
    import training_speed

    return training_speed.readme_table(doc)


def render_ray_timing(doc: dict[str, Any]) -> list[str]:
    """The Ray block: ``benchmarks/ray_timing.py``'s README table."""
    import ray_timing

    return ray_timing.readme_table(doc)


def render_omnisafe(doc: dict[str, Any], compact: bool = False) -> list[str]:
    """The OmniSafe block: per arm, mean ± std over its seeds (``omnisafe_compare.py``'s table).

    ``compact``: without the algorithm, env and seeds columns (the 200k-step block).
    """
    import statistics

    runs = doc["runs"]
    lines = [
        "| arm | " + ("" if compact else "algorithm | env | seeds | ") + "steps | EpRet (last epoch) | EpCost (last epoch) "
        "| EpCost (mean over training) | eval EpRet | eval EpCost | intervened steps/ep | wall time |",
        "|---|" + ("" if compact else "---|---|---:|") + "---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for arm in dict.fromkeys(r["arm"] for r in runs):
        rs = [r for r in runs if r["arm"] == arm]

        def fmt(key: str, spec: str = ".1f") -> str:
            v = [float(r[key]) for r in rs]
            return f"{statistics.fmean(v):{spec}}" + (f" ± {statistics.pstdev(v):{spec}}" if len(v) > 1 else "")

        who = "" if compact else f"{rs[0]['algo']} | `{rs[0]['env_id']}` | {len(rs)} | "
        lines.append(
            f"| {arm} | {who}{rs[0]['steps']} | {fmt('train_ep_ret')} "
            f"| {fmt('train_ep_cost')} | {fmt('train_ep_cost_mean_all_epochs')} | {fmt('eval_ep_ret')} "
            f"| {fmt('eval_ep_cost')} | {fmt('train_intervened_steps')} | {fmt('wall_time_s', '.0f')} s |")
    return lines


@dataclass(frozen=True)
class Block:
    """A generated block of the README."""

    name: str
    source: str | None
    """a key of :data:`SOURCES`, or None for a block computed here"""
    render: Callable[[Any], list[str]]


BLOCKS: dict[str, Block] = {
    "demo": Block("demo", "demo", render_demo),
    "report-box": Block("report-box", "report", render_report("safeshare/Box-v0")),
    "report-reach": Block("report-reach", "report", render_report("safeshare/Reach-v0")),
    "report-obstacle": Block("report-obstacle", "report", render_report("safeshare/Obstacle-v0")),
    "report-summary": Block("report-summary", "report", render_summary),
    "envelope": Block("envelope", None, render_envelope),
    "campaign": Block("campaign", "campaign", render_campaign),
    "speed": Block("speed", "speed", render_speed),
    "training-speed": Block("training-speed", "training-speed", render_training_speed),
    "ray-timing": Block("ray-timing", "ray-timing", render_ray_timing),
    "omnisafe": Block("omnisafe", "omnisafe", render_omnisafe),
    "omnisafe-200k": Block("omnisafe-200k", "omnisafe-200k", lambda doc: render_omnisafe(doc, compact=True)),
}
#: names that stand for several blocks
GROUPS: dict[str, list[str]] = {
    "report": ["report-box", "report-reach", "report-obstacle", "report-summary"], "all": list(BLOCKS),
}


# -- the README's blocks --------------------------------------------------------------------------
def _marker_re(name: str) -> tuple[re.Pattern[str], re.Pattern[str]]:
    n = re.escape(name)
    return (re.compile(rf"^(?P<indent>[ \t]*)<!-- generated: {n}(?: \(.*\))? -->[ \t]*$", re.M),
            re.compile(rf"^[ \t]*<!-- end: {n} -->[ \t]*$", re.M))


def find_block(text: str, name: str) -> tuple[int, int, str]:
    """The character span of block ``name``'s content (between its marker lines) and its indent.

    Raises:
        ReadmeTablesError: a marker is missing, repeated, or the end comes before the start.
    """
    start_re, end_re = _marker_re(name)
    starts, ends = list(start_re.finditer(text)), list(end_re.finditer(text))
    if not starts or not ends:
        missing = " and ".join(m for m, found in ((f"<!-- generated: {name} ... -->", starts),
                                                   (f"<!-- end: {name} -->", ends)) if not found)
        raise ReadmeTablesError(f"README has no {missing} marker for block {name!r}")
    if len(starts) > 1 or len(ends) > 1:
        raise ReadmeTablesError(f"README has block {name!r}'s markers more than once")
    s, e = starts[0], ends[0]
    if e.start() < s.end():
        raise ReadmeTablesError(f"README's <!-- end: {name} --> comes before its start marker")
    return s.end() + 1, e.start(), s.group("indent")


def block_text(lines: Sequence[str], indent: str = "") -> str:
    """The content of a block: ``lines`` with ``indent`` (blank lines stay blank), newline-ended."""
    return "".join((indent + ln if ln else "") + "\n" for ln in lines)


def replace_block(text: str, name: str, lines: Sequence[str]) -> str:
    """``text`` with block ``name``'s content replaced by ``lines``."""
    start, end, indent = find_block(text, name)
    return text[:start] + block_text(lines, indent) + text[end:]


def block_diff(text: str, name: str, lines: Sequence[str]) -> str:
    """A unified diff from the README's block ``name`` to ``lines`` ('' if they are equal)."""
    start, end, indent = find_block(text, name)
    old, new = text[start:end], block_text(lines, indent)
    return "".join(difflib.unified_diff(old.splitlines(True), new.splitlines(True),
                                        f"README.md [{name}]", f"generated [{name}]"))


# -- the command line -----------------------------------------------------------------------------
def expand(names: Sequence[str]) -> list[str]:
    """Block names with the groups expanded, in order, without repeats.

    Raises:
        ReadmeTablesError: an unknown name (the message lists the known ones).
    """
    out: list[str] = []
    for n in names:
        if n in GROUPS:
            out += GROUPS[n]
        elif n in BLOCKS:
            out.append(n)
        else:
            raise ReadmeTablesError(f"unknown block {n!r}; blocks: {', '.join(BLOCKS)}; groups: {', '.join(GROUPS)}")
    return list(dict.fromkeys(out))


def render_blocks(names: Sequence[str], args: argparse.Namespace) -> dict[str, list[str]]:
    """Each block's lines: every needed source read (``--from``/``--saved``) or run once."""
    blocks = [BLOCKS[n] for n in names]
    kinds = list(dict.fromkeys(b.source for b in blocks if b.source is not None))
    src_from = getattr(args, "src", None)
    if src_from is not None and len(kinds) != 1:
        raise ReadmeTablesError(f"--from reads one job's output, but the blocks {list(names)} come from "
                                f"{kinds or 'no job (computed here)'}: give blocks of one source")
    data: dict[str, Any] = {}
    for kind in kinds:
        source = SOURCES[kind]
        if src_from is not None:
            data[kind] = source.load(Path(src_from))
        elif args.saved:
            data[kind] = source.load(source.saved)
        elif args.out is not None:
            data[kind] = source.load(source.run(args, Path(args.out) / kind if len(kinds) > 1 else Path(args.out)))
        else:
            with tempfile.TemporaryDirectory(prefix=f"readme_{kind}_") as tmp:
                data[kind] = source.load(source.run(args, Path(tmp) / kind))
    return {b.name: b.render(envelope_rows() if b.source is None else data[b.source]) for b in blocks}


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite (or ``--check``) the README blocks named on the command line; return the status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog=f"blocks: {', '.join(BLOCKS)}; groups: "
                                        + "; ".join(f"{g} = {' '.join(b)}" for g, b in GROUPS.items()))
    ap.add_argument("blocks", nargs="+", metavar="BLOCK", help="block names or groups (see below)")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--from", dest="src", metavar="DIR_OR_JSON",
                       help="read the job's saved output (a report or campaign directory or its metrics.json, "
                            "throughput.py's, training_speed.py's or ray_timing.py's JSON, the demo's JSON, "
                            "omnisafe_compare.py's --out directory or its summary) instead of running it")
    where.add_argument("--saved", action="store_true",
                       help=f"read each block's saved output under {RESULTS.relative_to(ROOT)}/ (the run the README shows)")
    where.add_argument("--out", metavar="PATH", help="when running a job: keep its output here")
    ap.add_argument("--save", type=Path, metavar="JSON",
                    help="omnisafe with --from RUNS_DIR: also write the summary read from the runs here "
                         f"(the README's: {(RESULTS / 'omnisafe.json').relative_to(ROOT)})")
    ap.add_argument("--check", action="store_true", help="do not write: exit 1 with a diff if a block is stale")
    ap.add_argument("--readme", type=Path, default=README, help="the README (default: the repository's)")
    ap.add_argument("--episodes", type=int, help="when running: episodes (demo: per row; report: per row; "
                                                 "campaign: per arm); default: the documented command's")
    ap.add_argument("--workers", type=int, default=2, help="when running the report or campaign (default 2)")
    ap.add_argument("--quick", action="store_true", help="when running speed: throughput.py --quick")
    ap.add_argument("--quiet", action="store_true", help="when running: no progress bars")
    args = ap.parse_args(argv)
    if args.episodes is not None and args.episodes <= 0:
        ap.error(f"--episodes must be > 0, got {args.episodes}")
    if args.workers <= 0:
        ap.error(f"--workers must be > 0, got {args.workers}")
    if (args.src is not None or args.saved) and (args.episodes is not None or args.quick):
        ap.error("--episodes and --quick set how a job runs: they do nothing with --from or --saved")
    try:
        names = expand(args.blocks)
        if not args.readme.is_file():
            raise ReadmeTablesError(f"README not found: {args.readme}")
        text = args.readme.read_text()
        for n in names:  # every marker present before any (possibly long) job runs
            find_block(text, n)
        if args.save is not None and (args.src is None or names not in (["omnisafe"], ["omnisafe-200k"])):
            raise ReadmeTablesError("--save writes the OmniSafe summary: give `omnisafe --from RUNS_DIR --save JSON` "
                                    "(or omnisafe-200k)")
        rendered = render_blocks(names, args)
        if args.save is not None:
            summary = SOURCES[names[0]].load(Path(args.src))
            args.save.parent.mkdir(parents=True, exist_ok=True)
            args.save.write_text(json.dumps(summary, indent=1) + "\n")
            print(f"wrote {args.save} ({len(summary['runs'])} runs)", file=sys.stderr)
    except ReadmeTablesError as exc:
        print(f"readme_tables: error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        diffs = {n: d for n, lines in rendered.items() if (d := block_diff(text, n, lines))}
        sys.stdout.write("".join(diffs.values()))
        kinds = dict.fromkeys(BLOCKS[n].source for n in rendered if BLOCKS[n].source) if args.saved else {}
        old = stale_runs((k, SOURCES[k].saved) for k in kinds)  # a saved run older than the code it describes
        stale = [*diffs, *(f"\n  {s}" for s in old)]
        print(f"{'stale' if stale else 'up to date'}: " + (", ".join(stale) if stale else ", ".join(rendered)),
              file=sys.stderr)
        return 1 if stale else 0
    new = text
    for n, lines in rendered.items():
        new = replace_block(new, n, lines)
    if new != text:
        args.readme.write_text(new)
    print(f"{args.readme}: rewrote {', '.join(rendered)}" + ("" if new != text else " (unchanged)"), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
