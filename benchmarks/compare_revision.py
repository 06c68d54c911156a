"""Speed of this tree against another git revision, measured in one run (interleaved rounds).

Each round runs, in a fresh process per tree, the same stepping loop: the single env (``none``,
``state``, ``output`` on Box-v0) as a multiple of Pendulum-v1, and the vector env at ``N`` as a
multiple of Gymnasium's CartPoleVectorEnv, every rate timed in turns with its reference inside
that process. The trees alternate round by round, so a change of the machine's load shifts both
alike; the table gives the best round of each. The other revision is checked out into a
temporary git worktree (its numba cache warmed in a first, untimed process).

    python benchmarks/compare_revision.py REV [--rounds 3] [--steps 3000] [--first-steps]

``--first-steps``: time the single env over a fresh process's first ``--steps`` steps (after one
warm-up step), as a user's first minute runs them, instead of after a warm-up of 10,000 steps.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the timed loop, run with the tree's own package first on sys.path
PROBE = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import gymnasium as gym, numpy as np
import safeshare_env  # noqa: F401
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
steps, warm, N = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])

def single(eid, **kw):
    e = gym.make(eid, **kw); e.reset(seed=0); e.action_space.seed(0)
    acts = [e.action_space.sample() for _ in range(512)]
    def run(n):
        for k in range(n):
            _, _, te, tr, _ = e.step(acts[k % 512])
            if te or tr:
                e.reset()
    return run

def vector(filt):
    if filt == "cart":
        v = CartPoleVectorEnv(num_envs=N); acts = np.random.default_rng(0).integers(0, 2, (16, N))
    else:
        v = gym.make_vec("safeshare/Box-v0", num_envs=N, vectorization_mode="vector_entry_point", safety_filter=filt)
        acts = np.random.default_rng(0).uniform(-1, 1, (16, N, 2)).astype(np.float32)
    v.reset(seed=0)
    def run(n):
        for k in range(n):
            v.step(acts[k % 16])
    return run

def rates(runs, n, rounds):
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(rounds):
        for k, r in runs.items():
            t = time.perf_counter(); r(n); best[k] = min(best[k], time.perf_counter() - t)
    return best

s = {"Pendulum-v1": single("Pendulum-v1"), "none": single("safeshare/Box-v0"),
     "state": single("safeshare/Box-v0", safety_filter="state"), "output": single("safeshare/Box-v0", safety_filter="output")}
for r in s.values():
    r(warm)
bs = rates(s, steps // 5, 5)
v = {"cart": vector("cart"), "none": vector(None), "state": vector("state"), "output": vector("output")}
for r in v.values():
    r(3)
bv = rates(v, 10, 5)
out = {f"single {k}": bs["Pendulum-v1"] / t for k, t in bs.items() if k != "Pendulum-v1"}
out.update({f"vector N={N} {k}": bv["cart"] / t for k, t in bv.items() if k != "cart"})
print(json.dumps(out))
"""


def _probe(tree: Path, steps: int, warm: int, N: int) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", PROBE, str(tree), str(steps), str(warm), str(N)], cwd=tree,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rev", help="the git revision to compare with (e.g. a commit of main)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds per tree (default 3)")
    ap.add_argument("--steps", type=int, default=3000, help="single-env steps timed per round (default 3000)")
    ap.add_argument("--first-steps", action="store_true", help="no 10,000-step warm-up before timing the single env")
    ap.add_argument("-N", type=int, default=1024, help="vector env size (default 1024)")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.steps < 5 or args.N < 1:
        ap.error("--rounds >= 1, --steps >= 5 and -N >= 1")
    warm = 1 if args.first_steps else 10_000
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(other), args.rev], cwd=ROOT, check=True)
        try:
            trees = {"this tree": ROOT, args.rev[:12]: other}
            for tree in trees.values():  # warm each tree's numba cache (untimed)
                _probe(tree, 10, 1, 8)
            best: dict[str, dict[str, float]] = {name: {} for name in trees}
            for k in range(args.rounds):
                for name, tree in trees.items():
                    for key, val in _probe(tree, args.steps, warm, args.N).items():
                        best[name][key] = max(best[name].get(key, 0.0), val)
                print(f"round {k + 1}/{args.rounds} done", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, check=False)
    names = list(best)
    print(f"\n| rate (x reference) | {' | '.join(names)} | ratio |\n|---|" + "---:|" * (len(names) + 1))
    for key in best[names[0]]:
        a, b = best[names[0]][key], best[names[1]].get(key, float("nan"))
        print(f"| {key} | {a:.2f} | {b:.2f} | {a / b:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
