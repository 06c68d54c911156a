"""What any operator can achieve on the goal task: an upper bound by linear programming.

For each seeded episode of ``safeshare/Box-v0`` (its start and goal), and for each stick
authority ``input_scale``, two linear programs over the stick sequence (``|a| <= 1`` per axis,
held for each 0.05 s operator step; the plant is the env's exact zero-order hold):

- *safe*: some sequence keeps ``p`` in ``P_a`` at every inner step of the 10 s episode;
- *reach*: some sequence does that and ends within ``--radius`` (per axis, so inside the
  success ball of 0.1) of the goal at the final step.

No operator, scripted or learned, can reach more goals unfiltered without violating than the
*reach* fraction, nor stay in ``P_a`` in more episodes than the *safe* fraction. Also printed:
the fraction of goals the stick can hold at rest (``|G g| <= input_scale`` per axis).

    python benchmarks/goal_feasibility.py --episodes 20 --scales 1,5,10

The state constraints are checked every ``--check-every`` inner steps (default 2, and the last
inner step of every operator step), so a *safe* sequence may still graze a wall between checks;
the bound is on the side of feasibility. About 1.5 s per LP on one core.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from scipy.optimize import linprog  # noqa: E402

import safeshare_env  # noqa: E402, F401  (registers the ids)


def _constraints(env: gym.Env, x0: NDArray, check_every: int) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """``(A, b, Psi_T, phi_T)``: ``A a <= b`` keeps ``p`` in ``P_a`` at the checked inner steps;
    ``p(T) = Psi_T a + phi_T`` for the stacked stick sequence ``a`` of the episode."""
    base = env.unwrapped
    n, ni = base.n, base.n_inner
    steps = int(env.spec.max_episode_steps)
    Ad, Bd = base._Ad, base._Bd * base.input_scale  # one inner period, input = the stick
    S, T = base.set.outer.S, base.set.outer.T
    powers = [np.eye(2 * n)]
    for _ in range(ni):
        powers.append(Ad @ powers[-1])
    gains = [np.zeros_like(Bd)]
    for j in range(1, ni + 1):
        gains.append(Ad @ gains[-1] + Bd)
    nv = steps * n
    phi, Psi = x0.copy(), np.zeros((2 * n, nv))
    rows, rhs = [], []
    for k in range(steps):
        cols = slice(k * n, (k + 1) * n)
        for j in range(1, ni + 1):
            if j % check_every and j != ni:
                continue
            Pj = powers[j] @ Psi
            Pj[:, cols] += gains[j]
            rows.append(S @ Pj[:n])
            rhs.append(-T - S @ (powers[j] @ phi)[:n])
        Psi = powers[ni] @ Psi
        Psi[:, cols] += gains[ni]
        phi = powers[ni] @ phi
    return np.vstack(rows), np.concatenate(rhs), Psi[:n], phi[:n]


def _feasible(A: NDArray, b: NDArray) -> bool:
    res = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=b, bounds=[(-1.0, 1.0)] * A.shape[1], method="highs")
    return res.status == 0


def episode_bounds(env: gym.Env, seed: int, radius: float, check_every: int) -> tuple[bool, bool, bool]:
    """``(safe, reach, holdable)`` of the episode ``env.reset(seed=seed)``."""
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    n = base.n
    x0 = base.state.copy()
    goal = np.asarray(obs[2 * n : 3 * n], dtype=np.float64)
    A, b, Psi_T, phi_T = _constraints(env, x0, check_every)
    safe = _feasible(A, b)
    reach = safe and _feasible(
        np.vstack([A, Psi_T, -Psi_T]), np.concatenate([b, goal + radius - phi_T, radius - goal + phi_T])
    )
    holdable = bool(np.all(np.abs(base.system.G @ goal) <= base.input_scale))
    return safe, reach, holdable


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=20, help="seeded episodes 0..N-1 (default 20)")
    ap.add_argument("--scales", default="1,5,10", help="input_scale values, comma-separated (default 1,5,10)")
    ap.add_argument("--radius", type=float, default=0.07,
                    help="per-axis distance to the goal at the end (default 0.07)")
    ap.add_argument("--check-every", type=int, default=2, help="inner steps between state checks (default 2)")
    ns = ap.parse_args(argv)
    if ns.episodes < 1 or ns.check_every < 1 or not ns.radius > 0:
        ap.error("--episodes and --check-every must be >= 1 and --radius > 0")
    print("| input_scale | episodes | safe (some stick keeps p in P_a) | reach (and ends at the goal) "
          "| goal holdable at rest |")
    print("|---|---|---|---|---|")
    for scale in (float(s) for s in ns.scales.split(",")):
        env = gym.make("safeshare/Box-v0", input_scale=scale)
        res = np.array([episode_bounds(env, s, ns.radius, ns.check_every) for s in range(ns.episodes)])
        safe, reach, hold = res.mean(axis=0)
        print(f"| {scale:g} | {ns.episodes} | {safe:.0%} | {reach:.0%} | {hold:.0%} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
