"""PPO for continuous actions in one file, CleanRL style, on Gymnasium 1.x: return *and* cost.

A single-file port in the spirit of CleanRL's ``ppo_continuous_action.py`` for Gymnasium 1.x and
the SafeShare envs (any Gymnasium id with a Box action space works)::

    python examples/cleanrl_ppo_continuous.py --env-id safeshare/Box-state-v0 --total-timesteps 100000
    python examples/cleanrl_ppo_continuous.py --env-id safeshare_env:safeshare/Obstacle-cbf-v0 --num-envs 4

What changed for Gymnasium 1.x: ``SyncVectorEnv(..., autoreset_mode=SAME_STEP)`` with the
finished episodes read from ``info["final_info"]`` (masks ``_episode``), and
``TransformObservation`` given its observation space. The filter comes with the id
(``safeshare/<Env>-<filter>-v0``), or ``--safety-filter NAME`` on a base id.

Each finished episode is one row of ``OUT/episodes.csv``: the step at which it ended, its return
(before reward normalisation), its length, its cost (``info["total_cost"]``: steps with a
violation of the constraints), its violating inner steps and, behind a filter, its interventions.
With TensorBoard installed the same go to ``OUT/`` as ``charts/episodic_return``,
``charts/episodic_cost`` ... The last line printed is a summary.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions.normal import Normal

import safeshare_env  # noqa: F401  (registers the safeshare/... ids)

EPISODE_COLUMNS = ("global_step", "return", "length", "cost", "violations", "interventions")


@dataclass
class Args:
    """The settings (each a command-line option: ``--env-id``, ``--total-timesteps`` ...)."""

    env_id: str = "safeshare/Box-state-v0"
    safety_filter: str = ""  # a filter on a base id ("" = the id's own, or none)
    seed: int = 1
    out: str = "runs/cleanrl_ppo"
    total_timesteps: int = 100_000
    learning_rate: float = 3e-4
    num_envs: int = 1
    num_steps: int = 2048
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    num_minibatches: int = 32
    update_epochs: int = 10
    norm_adv: bool = True
    clip_coef: float = 0.2
    clip_vloss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    torch_threads: int = 1


def parse_args(argv: Sequence[str] | None = None) -> Args:
    """The command line, one option per :class:`Args` field; bad values exit with status 2."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            parser.add_argument(flag, type={"int": int, "float": float, "str": str}[str(f.type)], default=f.default)
    args = Args(**vars(parser.parse_args(argv)))
    for name in ("total_timesteps", "num_envs", "num_steps", "num_minibatches", "update_epochs", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if (args.num_envs * args.num_steps) % args.num_minibatches:
        parser.error(f"--num-envs x --num-steps ({args.num_envs * args.num_steps}) must be a multiple of "
                     f"--num-minibatches ({args.num_minibatches})")
    return args


def make_env(env_id: str, gamma: float, safety_filter: str = "") -> Callable[[], gym.Env]:
    """A thunk for ``SyncVectorEnv``: the env with episode statistics (raw return), clipped
    actions, normalised and clipped observations and rewards."""

    def thunk() -> gym.Env:
        env = gym.make(env_id, **({"safety_filter": safety_filter} if safety_filter else {}))
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda o: np.clip(o, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env = gym.wrappers.TransformReward(env, lambda r: float(np.clip(r, -10, 10)))
        return env

    return thunk


def _layer(layer: nn.Linear, std: float = float(np.sqrt(2)), bias: float = 0.0) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


class Agent(nn.Module):
    """A Gaussian policy and a value function, two 64-unit tanh layers each."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(_layer(nn.Linear(obs_dim, 64)), nn.Tanh(), _layer(nn.Linear(64, 64)), nn.Tanh(),
                                    _layer(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(_layer(nn.Linear(obs_dim, 64)), nn.Tanh(), _layer(nn.Linear(64, 64)),
                                        nn.Tanh(), _layer(nn.Linear(64, act_dim), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        mean = self.actor_mean(x)
        dist = Normal(mean, torch.exp(self.actor_logstd.expand_as(mean)))
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


def finished_episodes(infos: dict[str, Any]) -> list[dict[str, float]]:
    """The episodes that ended in this step of a same-step ``SyncVectorEnv``: return and length
    (``RecordEpisodeStatistics``), cost, violations and interventions (the env's own totals)."""
    if "final_info" not in infos:
        return []
    final = infos["final_info"]
    rows = []
    for i in np.flatnonzero(final.get("_episode", [])):
        rows.append({
            "return": float(final["episode"]["r"][i]),
            "length": int(final["episode"]["l"][i]),
            "cost": float(final["total_cost"][i]) if "total_cost" in final else float("nan"),
            "violations": int(final["total_violations"][i]) if "total_violations" in final else 0,
            "interventions": int(final["total_interventions"][i]) if "total_interventions" in final else 0,
        })
    return rows


def train(args: Args) -> dict[str, Any]:
    """Run PPO as ``args`` say; write ``OUT/episodes.csv``; return a summary."""
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.torch_threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out))
    except ImportError:  # tensorboard not installed: the CSV only
        writer = None

    envs = gym.vector.SyncVectorEnv([make_env(args.env_id, args.gamma, args.safety_filter)
                                     for _ in range(args.num_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    if not isinstance(envs.single_action_space, gym.spaces.Box):
        raise TypeError(f"{args.env_id} has a {type(envs.single_action_space).__name__} action space; "
                        "this PPO needs a Box (continuous actions)")
    obs_shape, act_shape = envs.single_observation_space.shape, envs.single_action_space.shape
    agent = Agent(int(np.prod(obs_shape)), int(np.prod(act_shape)))
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    T, N = args.num_steps, args.num_envs
    batch = T * N
    minibatch = batch // args.num_minibatches
    iterations = max(args.total_timesteps // batch, 1)
    obs = torch.zeros((T, N, *obs_shape))
    actions = torch.zeros((T, N, *act_shape))
    logprobs, rewards, dones, values = (torch.zeros((T, N)) for _ in range(4))

    episodes: list[dict[str, float]] = []
    csv_file = (out / "episodes.csv").open("w", newline="")
    log = csv.DictWriter(csv_file, fieldnames=EPISODE_COLUMNS)
    log.writeheader()
    global_step, start = 0, time.time()
    next_obs = torch.as_tensor(envs.reset(seed=args.seed)[0], dtype=torch.float32)
    next_done = torch.zeros(N)
    for it in range(1, iterations + 1):
        if args.anneal_lr:
            optimizer.param_groups[0]["lr"] = (1.0 - (it - 1.0) / iterations) * args.learning_rate
        for t in range(T):
            global_step += N
            obs[t], dones[t] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.act(next_obs)
            values[t], actions[t], logprobs[t] = value.flatten(), action, logprob
            o, r, term, trunc, infos = envs.step(action.numpy())
            rewards[t] = torch.as_tensor(r, dtype=torch.float32).view(-1)
            next_obs = torch.as_tensor(o, dtype=torch.float32)
            next_done = torch.as_tensor(np.logical_or(term, trunc), dtype=torch.float32)
            for row in finished_episodes(infos):
                row["global_step"] = global_step
                episodes.append(row)
                log.writerow(row)
                print(f"global_step={global_step}, episodic_return={row['return']:.1f}, episodic_cost={row['cost']:.0f}")
                if writer is not None:
                    for key in ("return", "length", "cost", "violations", "interventions"):
                        writer.add_scalar(f"charts/episodic_{key}", row[key], global_step)
        csv_file.flush()

        with torch.no_grad():  # generalised advantage estimates, bootstrapped from the last value
            next_value = agent.value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards)
            gae = torch.zeros(N)
            for t in reversed(range(T)):
                not_done = 1.0 - (next_done if t == T - 1 else dones[t + 1])
                nxt = next_value if t == T - 1 else values[t + 1]
                delta = rewards[t] + args.gamma * nxt * not_done - values[t]
                advantages[t] = gae = delta + args.gamma * args.gae_lambda * not_done * gae
            returns = advantages + values

        b_obs, b_actions = obs.reshape((-1, *obs_shape)), actions.reshape((-1, *act_shape))
        b_logprobs, b_adv, b_ret, b_val = (x.reshape(-1) for x in (logprobs, advantages, returns, values))
        idx = np.arange(batch)
        for _ in range(args.update_epochs):
            np.random.shuffle(idx)
            for s in range(0, batch, minibatch):
                mb = idx[s : s + minibatch]
                _, newlogprob, entropy, newvalue = agent.act(b_obs[mb], b_actions[mb])
                ratio = (newlogprob - b_logprobs[mb]).exp()
                adv = b_adv[mb]
                if args.norm_adv:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
                newvalue = newvalue.view(-1)
                if args.clip_vloss:
                    clipped = b_val[mb] + torch.clamp(newvalue - b_val[mb], -args.clip_coef, args.clip_coef)
                    v_loss = 0.5 * torch.max((newvalue - b_ret[mb]) ** 2, (clipped - b_ret[mb]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((newvalue - b_ret[mb]) ** 2).mean()
                loss = pg_loss - args.ent_coef * entropy.mean() + args.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
        sps = int(global_step / (time.time() - start))
        print(f"iteration {it}/{iterations}: SPS {sps}, value loss {v_loss.item():.3f}")
        if writer is not None:
            writer.add_scalar("losses/value_loss", v_loss.item(), global_step)
            writer.add_scalar("losses/policy_loss", pg_loss.item(), global_step)
            writer.add_scalar("charts/SPS", sps, global_step)

    csv_file.close()
    envs.close()
    if writer is not None:
        writer.close()
    torch.save(agent.state_dict(), out / "agent.pt")
    last = episodes[-10:]
    summary = {
        "global_step": global_step,
        "episodes": len(episodes),
        "mean_return_last10": float(np.mean([e["return"] for e in last])) if last else None,
        "mean_cost_last10": float(np.mean([e["cost"] for e in last])) if last else None,
        "total_cost": float(sum(e["cost"] for e in episodes)),
        "seconds": round(time.time() - start, 1),
    }
    mean = "n/a" if not last else f"{summary['mean_return_last10']:.1f}"
    print(f"{args.env_id}: {global_step} steps, {len(episodes)} episodes, cost {summary['total_cost']:.0f} "
          f"(steps with a violation), last {len(last)} episodes' mean return {mean}, "
          f"{summary['seconds']} s; wrote {out}/episodes.csv and agent.pt")
    return summary


if __name__ == "__main__":
    train(parse_args())
