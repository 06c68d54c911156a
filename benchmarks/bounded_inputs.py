"""What the bounded-input certificate asks of the actuator on the registered envs.

For each of Box-v0, Reach-v0 and Obstacle-v0 under the ``state`` filter:

- the smallest ``u_max`` whose certified set holds every start of the env's start distribution
  (the largest ``BrakingCertificate.input_need`` over ``--resets`` resets; below it a start is
  refused at reset with the bound it needs);
- the largest step-mean ``|u_s|_inf`` under ``wall_pusher``, as a multiple of the stick, with the
  filter unbounded and at that ``u_max``; and the violating inner steps and worst margin of
  ``wall_pusher`` and ``bang_bang`` (``--episodes`` each) at both.

    python benchmarks/bounded_inputs.py --resets 2000 --episodes 8

The README's table "Bounded inputs and the robustness campaign" comes from this run.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import agents
from evaluation.episodes import run_episode
import safeshare_env  # noqa: F401  (registers the ids)

ENVS = ("safeshare/Box-v0", "safeshare/Reach-v0", "safeshare/Obstacle-v0")


def smallest_u_max(env_id: str, resets: int) -> float:
    """The largest input the brake needs from a start of ``env_id`` (``resets`` seeds)."""
    env = gym.make(env_id, safety_filter="state", u_max=1e9)  # bounded (the input rows), never binding
    base = env.unwrapped
    need = 0.0
    for seed in range(resets):
        env.reset(seed=seed)
        need = max(need, float(base.input_law.cert.input_need(base.state[None, :])[0]))
    return need


def drive(env_id: str, u_max: float | None, episodes: int) -> tuple[int, float, float]:
    """``(violating inner steps, worst margin, wall_pusher's peak |u_s| / stick)``."""
    env = gym.make(env_id, safety_filter="state", u_max=u_max)
    stick = env.unwrapped.input_scale
    viol, worst, peak = 0, math.inf, 0.0
    for name in ("wall_pusher", "bang_bang"):
        op = agents.make_operator(name, env, seed=0)
        for seed in range(episodes):
            ep = run_episode(env, op, seed)
            viol += ep.violating_inner_steps
            worst = min(worst, ep.min_margin)
            if name == "wall_pusher":
                peak = max(peak, ep.peak_input / stick)
    return viol, worst, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resets", type=int, default=2000)
    parser.add_argument("--episodes", type=int, default=8)
    ns = parser.parse_args()
    print("| env | stick | unbounded: peak |u_s| / stick | smallest admissible u_max | peak |u_s| / stick at it "
          "| violating inner steps (unbounded, at it) | worst margin (unbounded, at it) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for env_id in ENVS:
        need = smallest_u_max(env_id, ns.resets)
        u_max = math.ceil(need * 1.01 * 10) / 10  # a hair above: every start of the run certified
        v0, w0, p0 = drive(env_id, None, ns.episodes)
        v1, w1, p1 = drive(env_id, u_max, ns.episodes)
        stick = gym.make(env_id).unwrapped.input_scale
        print(f"| {env_id.split('/')[1]} | {stick:g} | {p0:.3g} | {need:.3g} (ran at {u_max:g}) | {p1:.3g} "
              f"| {v0}, {v1} | {w0:+.4g}, {w1:+.4g} |")


if __name__ == "__main__":
    main()
