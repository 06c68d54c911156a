"""Reward check: does PPO learn the goal-reaching task, unfiltered and behind the filter?

Trains PPO on ``safeshare/Box-v0`` twice with the same seed and budget, once unfiltered and once
with the state-feedback shared-control filter, then reports for each: the violations during
training (cumulative cost = steps with a violation, and violating inner steps), the filter's
interventions, the final mean return of the deterministic policy over ``--eval-episodes``
evaluation episodes (on the env it was trained on, with its own violations), and steps/s.

    python benchmarks/reward_check.py --timesteps 40000 --out runs/reward_check

Writes ``OUT/reward_check.json`` and prints a Markdown table. Takes a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from safeshare_env import training as train_mod  # noqa: E402  (train.py's logic)


def evaluate(model_path: Path, filter_name: str, episodes: int, seed: int) -> dict[str, Any]:
    """Mean return, violations and interventions of the deterministic policy over ``episodes``."""
    import gymnasium as gym

    import safeshare_env  # noqa: F401
    from agents import resolve_operator

    env = gym.make("safeshare/Box-v0", safety_filter=None if filter_name == "none" else filter_name)
    model = resolve_operator(str(model_path), env)
    returns, costs, interventions = [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + k)
        done, ret, info = False, 0.0, {}
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(a)
            ret += float(r)
            done = term or trunc
        returns.append(ret)
        costs.append(float(info.get("total_cost", 0.0)))
        interventions.append(int(info.get("total_interventions", 0)))
    env.close()
    return {
        "eval_mean_return": float(np.mean(returns)),
        "eval_std_return": float(np.std(returns)),
        "eval_cost": float(np.sum(costs)),
        "eval_episodes_violating": int(np.sum(np.array(costs) > 0)),
        "eval_interventions": int(np.sum(interventions)),
    }


def run(timesteps: int, seed: int, out: Path, eval_episodes: int, n_steps: int) -> dict[str, Any]:
    """Train and evaluate both settings; return the results (also written to ``out/reward_check.json``)."""
    results: dict[str, Any] = {"env": "safeshare/Box-v0", "algo": "ppo", "timesteps": timesteps, "seed": seed,
                               "eval_episodes": eval_episodes, "runs": {}}
    for filt in ("none", "state"):
        cfg = train_mod.TrainConfig(
            env="safeshare/Box-v0", algo="ppo", filter=filt, timesteps=timesteps, seed=seed,
            out=str(out / f"ppo_{filt}"), n_steps=n_steps, progress_bar=False, checkpoint_freq=max(timesteps, 1),
        )
        t0 = time.perf_counter()
        summary = train_mod.train(cfg)
        wall = time.perf_counter() - t0
        ev = evaluate(Path(cfg.out) / "model.zip", filt, eval_episodes, seed)
        results["runs"][filt] = {
            "train_cumulative_cost": summary["cumulative_cost"],
            "train_violating_inner_steps": summary["cumulative_violations"],
            "train_interventions": summary["cumulative_interventions"],
            "train_episodes": summary["episodes"],
            "train_steps_per_second": summary["steps_per_second"],
            "train_wall_seconds": round(wall, 1),
            **ev,
        }
    results["versions"] = train_mod.package_versions()
    out.mkdir(parents=True, exist_ok=True)
    (out / "reward_check.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


def table(results: dict[str, Any]) -> str:
    """The results as a Markdown table."""
    head = ("| filter | train cost (steps) | train violating inner steps | train interventions | "
            "final mean return | eval cost | steps/s |")
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|"]
    for filt, r in results["runs"].items():
        lines.append(
            f"| {filt} | {r['train_cumulative_cost']:.0f} | {r['train_violating_inner_steps']} | "
            f"{r['train_interventions']} | {r['eval_mean_return']:.1f} ± {r['eval_std_return']:.1f} | "
            f"{r['eval_cost']:.0f} | {r['train_steps_per_second']} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=40_000, help="PPO training steps per setting")
    parser.add_argument("--seed", type=int, default=0, help="seed of both runs")
    parser.add_argument("--out", type=Path, default=Path("runs/reward_check"), help="output directory")
    parser.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes per setting")
    parser.add_argument("--n-steps", type=int, default=2048, help="PPO rollout length")
    args = parser.parse_args(argv)
    if args.timesteps < 1:
        parser.error(f"--timesteps must be >= 1, got {args.timesteps}")
    if args.eval_episodes < 1:
        parser.error(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
    if args.n_steps < 2:
        parser.error(f"--n-steps must be >= 2, got {args.n_steps}")
    results = run(args.timesteps, args.seed, args.out, args.eval_episodes, args.n_steps)
    print(table(results))
    print(f"written: {args.out / 'reward_check.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
