"""The same evaluate jobs with ``--workers 2`` and with ``--backend ray``: the README's Ray table.

Each job runs as ``evaluate.py ... --workers 2`` and as ``evaluate.py ... --backend ray`` (a new
local Ray), one after the other, and records the wall time the job writes in its ``metrics.json``
(the report's ``settings.wall_time_s``, the campaign's ``run.wall_time_s``), the whole process's
wall time (with Ray's start-up) and the load average before and after::

    python benchmarks/ray_timing.py --out benchmarks/results/ray_timing.json
    python benchmarks/ray_timing.py --ray-python /work/venv-ray/bin/python ...   # Ray in another venv

``python benchmarks/readme_tables.py ray-timing --from THAT.json`` renders the README table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: (label, evaluate.py arguments, where metrics.json keeps the wall time)
JOBS = (
    ("python evaluate.py --episodes 5", ["--episodes", "5"], ("settings", "wall_time_s")),
    ("python evaluate.py campaign --episodes 200", ["campaign", "--episodes", "200"], ("run", "wall_time_s")),
)


def _one(python: str, args: list[str], backend_args: list[str], key: tuple[str, str], out: Path) -> dict:
    cmd = [python, "evaluate.py", *args, *backend_args, "--quiet", "--out", str(out)]
    print("$ " + " ".join(cmd), file=sys.stderr, flush=True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "PYTHONPATH": str(ROOT)})
    wall = time.perf_counter() - t0
    doc = json.loads((out / "metrics.json").read_text())
    job_s = doc[key[0]][key[1]]
    print(f"  {job_s:.1f} s (process {wall:.1f} s)", file=sys.stderr, flush=True)
    return {"wall_time_s": round(job_s, 2), "process_seconds": round(wall, 2),
            "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2)}


def run(python: str = sys.executable, ray_python: str | None = None, jobs=JOBS) -> dict:
    """Run every job both ways; return the JSON document (see the module doc)."""
    ray_python = ray_python or python
    rows = []
    with tempfile.TemporaryDirectory(prefix="ray_timing_") as tmp:
        for i, (label, args, key) in enumerate(jobs):
            local = _one(python, args, ["--workers", "2"], key, Path(tmp) / f"{i}-local")
            ray = _one(ray_python, args, ["--backend", "ray"], key, Path(tmp) / f"{i}-ray")
            rows.append({"job": label, "workers_2": local, "ray": ray})
    ray_version = subprocess.run([ray_python, "-c", "import ray; print(ray.__version__)"],
                                 capture_output=True, text=True).stdout.strip()
    return {"command": "python benchmarks/ray_timing.py", "ray": ray_version, "cpus": os.cpu_count(),
            "finished_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "rows": rows}


def readme_table(doc: dict) -> list[str]:
    """The README's Ray table (markdown lines) from :func:`run`'s document."""
    loads = [r[b][k] for r in doc["rows"] for b in ("workers_2", "ray") for k in ("load_before", "load_after")]

    def cell(t: dict) -> str:
        return f"{t['wall_time_s']:.0f} s ({t['process_seconds']:.0f} s)"

    return [
        f"Measured by `python benchmarks/ray_timing.py` (finished {doc['finished_utc']}, Ray {doc['ray']}, a new local Ray "
        f"per run, {doc['cpus']} cores shared with other jobs: load average {min(loads):.1f} to {max(loads):.1f}). "
        "Each cell: the job's wall time from its `metrics.json` (in brackets: the whole process, Ray's start-up "
        "included):",
        "",
        "| job | `--workers 2` | `--backend ray` |",
        "|---|---:|---:|",
        *(f"| `{r['job']}` | {cell(r['workers_2'])} | {cell(r['ray'])} |" for r in doc["rows"]),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("ray_timing.json"))
    ap.add_argument("--ray-python", help="the Python that has Ray (default: this one)")
    args = ap.parse_args(argv)
    doc = run(sys.executable, args.ray_python)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print("\n".join(readme_table(doc)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
