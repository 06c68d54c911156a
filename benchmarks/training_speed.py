"""Seconds per 2,048 PPO steps per filter: the README's training table.

Runs ``train.py --timesteps 2048 --n-steps 2048 --torch-threads 1`` (one rollout of 2,048 steps
and its update, PPO on ``safeshare/Box-v0``) once per filter, each in a fresh process, and records
the training time that ``train.py`` reports (after one untimed process that steps every filter's env
once, so that numba's kernel cache is written before the first timed run) (``summary.train_seconds`` of its ``config.json``:
``model.learn``, without start-up) and the process's wall time, with the load average::

    python benchmarks/training_speed.py --out benchmarks/results/training_speed.json   # ~1-2 min

``python benchmarks/readme_tables.py training-speed --from THAT.json`` renders the README table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILTERS = ("none", "state", "output", "cbf", "projection")
STEPS = 2048


def run(filters=FILTERS, steps: int = STEPS, env: str = "safeshare/Box-v0", seed: int = 0) -> dict:
    """Train each filter for ``steps`` PPO steps; return the JSON document (see the module doc)."""
    started = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    warm = ("import gymnasium as gym, safeshare_env\n"
            f"for f in {list(filters)!r}:\n"
            f"    e = gym.make({env!r}, **({{}} if f == 'none' else {{'safety_filter': f}}))\n"
            "    e.reset(seed=0); e.step(e.action_space.sample()); e.close()\n")
    subprocess.run([sys.executable, "-c", warm], cwd=ROOT, check=True)  # the compiled kernels' cache: not timed
    rows = []
    with tempfile.TemporaryDirectory(prefix="training_speed_") as tmp:
        for f in filters:
            out = Path(tmp) / f
            cmd = [sys.executable, "train.py", "--env", env, "--filter", f, "--timesteps", str(steps),
                   "--n-steps", str(steps), "--torch-threads", "1", "--seed", str(seed),
                   "--no-progress-bar", "--out", str(out)]
            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            print("$ " + " ".join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
            wall = time.perf_counter() - t0
            summary = json.loads((out / "config.json").read_text())["summary"]
            rows.append({"filter": f, "train_seconds": summary["train_seconds"], "process_seconds": round(wall, 2),
                         "trained_timesteps": summary["trained_timesteps"],
                         "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2)})
            print(f"  {f}: {summary['train_seconds']:.1f} s training, {wall:.1f} s process", file=sys.stderr)
    return {"command": f"python benchmarks/training_speed.py  (train.py --timesteps {steps} --n-steps {steps} "
                       f"--torch-threads 1 per filter)",
            "env": env, "algo": "ppo", "steps": steps, "seed": seed, "torch_threads": 1,
            "started_utc": started,
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
            "rows": rows}


def readme_table(doc: dict) -> list[str]:
    """The README's training table (markdown lines) from :func:`run`'s document."""
    rows = doc["rows"]
    loads = [r[k] for r in rows for k in ("load_before", "load_after")]
    return [
        f"Measured by `python benchmarks/training_speed.py` ({doc['started_utc']}; PPO, `{doc['env']}`, one rollout "
        f"of {doc['steps']:,} steps and its update, `--torch-threads {doc['torch_threads']}`, each filter in a fresh "
        f"process; load average {min(loads):.1f} to {max(loads):.1f} on {doc['machine']['cpus']} cores):",
        "",
        "| `--filter` | " + " | ".join(r["filter"] for r in rows) + " |",
        "|---|" + "---:|" * len(rows),
        f"| s per {doc['steps']:,} steps | " + " | ".join(f"{r['train_seconds']:.1f}" for r in rows) + " |",
        "| s for the whole `train.py` process | " + " | ".join(f"{r['process_seconds']:.1f}" for r in rows) + " |",
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("training_speed.json"))
    ap.add_argument("--filters", default=",".join(FILTERS))
    ap.add_argument("--steps", type=int, default=STEPS)
    args = ap.parse_args(argv)
    doc = run(tuple(args.filters.split(",")), args.steps)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print("\n".join(readme_table(doc)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
