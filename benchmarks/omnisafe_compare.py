"""OmniSafe PPO-Lag on the unfiltered env against PPO behind the ``state`` filter, same budget.

    python benchmarks/omnisafe_compare.py                       # 50k steps per arm, seed 0
    python benchmarks/omnisafe_compare.py --steps 20000 --seeds 0,1 --arms ppolag-none,ppo-state

Every arm is OmniSafe's own implementation (``omnisafe.Agent``) with the same hyper-parameters
(``--steps-per-epoch``, ``--update-iters``, batch 64, OmniSafe's defaults otherwise), so the
Lagrangian and the filter are the only differences:

- ``ppolag-none``: PPO-Lag on ``safeshare/Box-v0`` (learns to keep the cost under ``--cost-limit``);
- ``ppo-state``: plain PPO on ``safeshare/Box-state-v0`` (the filter keeps ``P_a``);
- ``ppolag-state``: PPO-Lag behind the filter;
- ``ppo-none``: plain PPO unfiltered (what neither buys).

Printed (and written to ``OUT/results.json`` and ``OUT/results.md``; each run also to
``OUT/runs/<arm>-seed<seed>.json``, which ``--reuse`` takes instead of training again) per arm: the last epoch's
mean ``EpRet`` and ``EpCost`` (training episodes, stochastic policy), the mean ``EpCost`` over all
training epochs (the violations paid while learning), the final policy evaluated by OmniSafe's
``Evaluator`` (deterministic actions, ``--eval-episodes`` episodes, the env seeded), the filter's
intervened steps per episode and the wall time. ``EpCost`` counts the steps (of 200) in which the
plant left ``P_a`` (``info["cost"]``). OmniSafe's run directories go under ``OUT`` (ignored by git).

The README's table is rendered from ``OUT`` by ``python benchmarks/readme_tables.py omnisafe --from OUT
--save benchmarks/results/omnisafe.json`` (OmniSafe's ``progress.csv`` of each finished run, and
``OUT/runs/*.json`` for the evaluation and wall time).

Needs OmniSafe (README, section "OmniSafe").
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ARMS: dict[str, tuple[str, str]] = {
    "ppolag-none": ("PPOLag", "safeshare/Box-v0"),
    "ppo-state": ("PPO", "safeshare/Box-state-v0"),
    "ppolag-state": ("PPOLag", "safeshare/Box-state-v0"),
    "ppo-none": ("PPO", "safeshare/Box-v0"),
}


def _progress(log_dir: str) -> list[dict[str, float]]:
    with open(os.path.join(log_dir, "progress.csv"), newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", "nan")} for row in csv.DictReader(f)]


def run_arm(
    arm: str, seed: int, steps: int, steps_per_epoch: int, update_iters: int, cost_limit: float,
    eval_episodes: int, out: Path,
) -> dict[str, Any]:
    """Train one arm with one seed and evaluate its final policy; returns the figures."""
    import omnisafe

    algo, env_id = ARMS[arm]
    cfgs: dict[str, Any] = {
        "seed": seed,
        "train_cfgs": {"total_steps": steps, "torch_threads": 1, "vector_env_nums": 1, "device": "cpu"},
        "algo_cfgs": {"steps_per_epoch": steps_per_epoch, "update_iters": update_iters, "batch_size": 64},
        "logger_cfgs": {"log_dir": str(out / arm), "use_tensorboard": False, "save_model_freq": 10**9},
    }
    if algo == "PPOLag":
        cfgs["lagrange_cfgs"] = {"cost_limit": cost_limit}
    start = time.perf_counter()
    agent = omnisafe.Agent(algo, env_id, custom_cfgs=cfgs)
    agent.learn()
    train_s = time.perf_counter() - start
    log_dir = agent.agent.logger.log_dir
    rows = _progress(log_dir)
    last = rows[-1]

    evaluator = omnisafe.Evaluator()
    saved = sorted(Path(log_dir, "torch_save").glob("epoch-*.pt"), key=lambda f: int(f.stem.split("-")[1]))
    final_model = saved[-1].name  # the policy at the end of training
    evaluator.load_saved(save_dir=log_dir, model_name=final_model)
    evaluator._env.set_seed(10_000 + seed)  # the evaluation episodes' starts and goals: reproducible
    rewards, costs = evaluator.evaluate(num_episodes=eval_episodes)
    return {
        "arm": arm,
        "algo": algo,
        "env_id": env_id,
        "seed": seed,
        "steps": int(last["TotalEnvSteps"]),
        "train_ep_ret": last["Metrics/EpRet"],
        "train_ep_cost": last["Metrics/EpCost"],
        "train_ep_cost_mean_all_epochs": float(np.mean([r["Metrics/EpCost"] for r in rows])),
        "train_intervened_steps": last["SafeShare/EpIntervenedSteps"],
        "lagrange_multiplier": last.get("Metrics/LagrangeMultiplier"),
        "eval_ep_ret": float(np.mean(rewards)),
        "eval_ep_cost": float(np.mean(costs)),
        "eval_episodes": eval_episodes,
        "wall_time_s": time.perf_counter() - start,
        "train_time_s": train_s,
        "log_dir": log_dir,
    }


def _table(results: list[dict[str, Any]]) -> str:
    head = (
        "| arm | algorithm | env | seeds | steps | EpRet (last epoch) | EpCost (last epoch) "
        "| EpCost (mean over training) | eval EpRet | eval EpCost | intervened steps/ep | wall time |\n"
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for arm in dict.fromkeys(r["arm"] for r in results):
        rs = [r for r in results if r["arm"] == arm]

        def fmt(key: str, spec: str = ".1f") -> str:
            v = np.array([r[key] for r in rs], dtype=float)
            return f"{v.mean():{spec}}" + (f" ± {v.std():{spec}}" if len(v) > 1 else "")

        lines.append(
            f"| {arm} | {rs[0]['algo']} | `{rs[0]['env_id']}` | {len(rs)} | {rs[0]['steps']} | {fmt('train_ep_ret')} "
            f"| {fmt('train_ep_cost')} | {fmt('train_ep_cost_mean_all_epochs')} | {fmt('eval_ep_ret')} "
            f"| {fmt('eval_ep_cost')} | {fmt('train_intervened_steps')} | {fmt('wall_time_s', '.0f')} s |"
        )
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arms", default="ppolag-none,ppo-state,ppolag-state", help=f"comma-separated, of {sorted(ARMS)}")
    p.add_argument("--steps", type=int, default=50_000, help="environment steps per arm and seed")
    p.add_argument("--seeds", default="0", help="comma-separated seeds")
    p.add_argument("--steps-per-epoch", type=int, default=2_000)
    p.add_argument("--update-iters", type=int, default=10)
    p.add_argument("--cost-limit", type=float, default=5.0, help="PPO-Lag's EpCost budget (steps outside P_a per episode)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("runs/omnisafe_compare"))
    p.add_argument("--reuse", action="store_true",
                   help="take the (arm, seed) runs already in OUT/runs/*.json (same settings) instead of training them again")
    args = p.parse_args(argv)
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    bad = [a for a in arms if a not in ARMS]
    if bad:
        p.error(f"unknown arm(s) {bad}; expected some of {sorted(ARMS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    if args.steps < args.steps_per_epoch:
        p.error(f"--steps ({args.steps}) must be at least --steps-per-epoch ({args.steps_per_epoch})")
    try:
        import safeshare_env.integrations.omnisafe  # noqa: F401  (registers the ids with OmniSafe)
    except ImportError as exc:
        print(exc, file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    keys = ("steps", "steps_per_epoch", "update_iters", "cost_limit", "eval_episodes")
    run_settings = {k: getattr(args, k) for k in keys}
    (args.out / "runs").mkdir(exist_ok=True)
    for seed in seeds:  # seed-major: an interrupted run leaves whole seeds to --reuse
        for arm in arms:
            path = args.out / "runs" / f"{arm}-seed{seed}.json"
            if args.reuse and path.exists():
                saved = json.loads(path.read_text())
                if saved["settings"] == run_settings:
                    results.append(saved["result"])
                    print(f"[{arm} seed {seed}] reused {path}", file=sys.stderr)
                    continue
            r = run_arm(arm, seed, args.steps, args.steps_per_epoch, args.update_iters, args.cost_limit,
                        args.eval_episodes, args.out)
            path.write_text(json.dumps({"settings": run_settings, "result": r}, indent=2))
            results.append(r)
            print(f"[{arm} seed {seed}] EpRet {r['train_ep_ret']:.1f} EpCost {r['train_ep_cost']:.1f} "
                  f"eval EpRet {r['eval_ep_ret']:.1f} EpCost {r['eval_ep_cost']:.1f} ({r['wall_time_s']:.0f} s)",
                  file=sys.stderr, flush=True)
    import omnisafe

    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    settings.update(omnisafe=omnisafe.__version__, torch=torch.__version__, python=platform.python_version())
    (args.out / "results.json").write_text(json.dumps({"settings": settings, "results": results}, indent=2))
    results.sort(key=lambda r: (arms.index(r["arm"]), r["seed"]))
    table = _table(results)
    (args.out / "results.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
