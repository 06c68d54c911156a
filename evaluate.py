"""SafeShare evaluation: filtered vs unfiltered operation of adversarial and scripted operators.

``python evaluate.py paper --out DIR`` reproduces the paper's figures 1-3 with ``paper.md``.
``python evaluate.py`` runs the quick demo: ``safeshare/Box-v0`` driven by adversarial
operators, unfiltered and with the shared-control filter, same seeds and starts, and prints
violating inner steps and interventions. ``python evaluate.py demo --help`` lists the options.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import agents
import safeshare_env  # noqa: F401  (registers the ids)
from safeshare_env.campaign import ADVERSARIES, run_episode


@dataclass
class DemoArgs:
    """Options of the demo."""

    env: str = "safeshare/Box-v0"
    """environment id"""
    episodes: int = 10
    """episodes per (operator, filter)"""
    seed: int = 0
    """base seed: episode k uses seed + k for the start, the goal and the operator"""


def demo(args: DemoArgs) -> int:
    """Run each adversary filtered and unfiltered over the same seeds; print a table."""
    rows = []
    t0 = time.perf_counter()
    jobs = [(op, filt) for op in ADVERSARIES for filt in (None, "state")]
    with tqdm(total=len(jobs) * args.episodes, desc="demo", unit="ep", file=sys.stderr) as bar:
        for op_name, filt in jobs:
            env = gym.make(args.env, safety_filter=filt)
            op = agents.make_operator(op_name, env, seed=args.seed)
            inner = viol = iv = steps = bad_eps = 0
            for k in range(args.episodes):
                st = run_episode(env, op, args.seed + k)
                inner += st.inner_steps
                viol += st.violating_inner_steps
                iv += st.intervened_steps
                steps += st.steps
                bad_eps += st.violating_inner_steps > 0
                bar.update()
            rows.append((op_name, filt or "none", args.episodes, inner, viol, bad_eps, iv / max(steps, 1)))
    print(f"\n{args.env}: {args.episodes} episodes per row, same seeds and starts in every row\n")
    print(f"| operator        | filter | episodes | inner steps | violating inner steps | episodes violating | intervened steps |")
    print(f"|-----------------|--------|---------:|------------:|----------------------:|-------------------:|-----------------:|")
    for op_name, f, e, inner, viol, bad, frac in rows:
        print(f"| {op_name:<15} | {f:<6} | {e:>8} | {inner:>11} | {viol:>21} | {bad:>18} | {100 * frac:>15.1f}% |")
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    p_demo = sub.add_parser("demo", help="adversaries on Box-v0, filtered vs unfiltered (the default)")
    d = DemoArgs()
    p_demo.add_argument("--env", default=d.env, help="environment id (default %(default)s)")
    p_demo.add_argument("--episodes", type=int, default=d.episodes, help="episodes per row (default %(default)s)")
    p_demo.add_argument("--seed", type=int, default=d.seed, help="base seed (default %(default)s)")
    p_paper = sub.add_parser("paper", help="reproduce the paper's Fig. 1-3 and write paper.md")
    p_paper.add_argument("--out", required=True, help="output directory")
    ns = parser.parse_args(argv)
    if ns.command == "paper":
        from pathlib import Path

        from safeshare_env.evaluation.paper import write_paper_report

        report = write_paper_report(Path(ns.out))
        print(report.read_text())
        return 0
    if ns.command in (None, "demo"):
        if ns.command is None:
            ns = p_demo.parse_args([])
        if ns.episodes < 1:
            parser.error(f"--episodes must be >= 1, got {ns.episodes}")
        return demo(DemoArgs(env=ns.env, episodes=ns.episodes, seed=ns.seed))
    parser.error(f"unknown command {ns.command!r}")  # pragma: no cover
    return 2


if __name__ == "__main__":
    sys.exit(main())
