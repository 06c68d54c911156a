"""Throughput benchmark (issues 11 and 26): every filter against Gymnasium's own envs, in one run.

Every figure is a ratio to a reference measured in the same process, so that a loaded or slow
machine shifts both sides alike:

- single env (``gym.make``, random actions): each filter as a multiple of ``Pendulum-v1``;
- vector env (``gym.make_vec(..., vectorization_mode="vector_entry_point")``): each filter as a
  multiple of Gymnasium's ``CartPoleVectorEnv`` at the same ``N``;
- the batched cost of each filter per env per inner step (N = 1024), in the pass-through regime
  (operators at rest in the middle of the set) and the all-engaged regime (every operator pushing
  into a wall from next to it), the CBF-QP included: (filtered - unfiltered) / (N K);
- SB3 PPO training speed on Box-v0 under each filter, relative to PPO on ``Pendulum-v1`` and to
  PPO on the unfiltered Box-v0 (``torch.set_num_threads(1)``, the same hyperparameters; timed in turns);
- the kernels' JIT warm-up: a fresh process importing the package and taking its first filtered
  step, with the on-disk cache (warm) and with an empty one (cold); and, in that fresh process,
  the single env's ``state`` rate over its first 3,000 steps as a multiple of Pendulum-v1's.

    python benchmarks/throughput.py [--seconds 1.0] [--ppo-steps 2048] [--quick] [--out FILE]

Targets (issue 26, printed at the end with what this run measured): single env ``state`` >= 1.2x
Pendulum-v1, in steady state and over a fresh process's first 3,000 steps (cache warm), ``output``
>= 0.8x; vector env at N = 1024 ``state`` >= 0.5x CartPoleVectorEnv, ``output`` >= 0.4x; all
engaged, <= 0.3 us per env per controller period under ``state`` and ``output`` (and the CBF-QP's
>= 10x the ``state`` filter's, issue 11); PPO under ``state`` and ``output`` >= 0.95x its speed on
the unfiltered env; cold JIT (an empty cache) <= 20 s.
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
from pathlib import Path

import gymnasium as gym
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import safeshare_env  # noqa: E402,F401
from safeshare_env.filters import FILTERS  # noqa: E402

ENV_ID = "safeshare/Box-v0"


def _interleaved(steppers: dict[str, tuple], seconds: float, rounds: int = 5) -> dict[str, float]:
    """Calls per second (times ``per_call``) of each ``name: (step, per_call)``, timed in turns:
    ``rounds`` rounds of ``seconds / rounds`` each, every stepper once per round, the best round
    of each. A change of the machine's load during the run then shifts all sides alike."""
    for step, _ in steppers.values():  # warm-up
        for _ in range(3):
            step()
    best = dict.fromkeys(steppers, 0.0)
    for _ in range(rounds):
        for name, (step, per_call) in steppers.items():
            n, t0 = 0, time.perf_counter()
            while True:
                for _ in range(10):
                    step()
                n += 10
                dt = time.perf_counter() - t0
                if dt >= seconds / rounds:
                    break
            best[name] = max(best[name], n * per_call / dt)
    return best


def single_env_stepper(env_id: str, filt: str | None):
    """``step()`` of one env (random actions, reset when done), for :func:`_interleaved`."""
    kw = {} if env_id == "Pendulum-v1" else {"safety_filter": filt}
    env = gym.make(env_id, **kw)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(512)]
    k = [0]

    def step():
        a = actions[k[0] % 512]
        k[0] += 1
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()

    return step


def vector_stepper(filt: str | None, N: int):
    """``step()`` of the vector env (random actions), or of CartPoleVectorEnv (``filt = "cartpole"``)."""
    if filt == "cartpole":
        from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

        venv = CartPoleVectorEnv(num_envs=N)
        actions = np.random.default_rng(0).integers(0, 2, (16, N))
    else:
        venv = _vector(filt, N)
        actions = np.random.default_rng(0).uniform(-1, 1, (16, N, 2)).astype(np.float32)
    venv.reset(seed=0)
    k = [0]

    def step():
        venv.step(actions[k[0] % 16])
        k[0] += 1

    return step


def vector_profile(filt: str | None, N: int, steps: int = 400) -> dict[str, float]:
    """Where a vector step's time goes (process time, random actions, ``steps`` steps: two whole
    episodes with their autoresets): the pass-through stage, the full law's kernel for the envs
    the stage leaves, the resets, and everything else (action checks, bookkeeping, task, info);
    ms per step, and the share of env-steps the stage finishes."""
    venv = _vector(filt, N)
    u = venv.unwrapped
    ks = u._kernel
    acc = {"stage": 0.0, "law_kernel": 0.0, "resets": 0.0, "rest_envs": 0}
    clock = time.process_time

    def timed(key, fn):
        def call(*a, **kw):
            t0 = clock()
            out = fn(*a, **kw)
            acc[key] += clock() - t0
            if key == "stage":
                acc["rest_envs"] += len(out)
            return out
        return call

    law_kernel = ks._step  # the full kernel (sized for the problem, or the generic one)
    if ks.stage is not None:
        ks.stage.run = timed("stage", ks.stage.run)
    u._reset_envs = timed("resets", u._reset_envs)
    venv.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (16, N, 2)).astype(np.float32)
    for k in range(3):
        venv.step(actions[k])
    for key in acc:
        acc[key] = 0
    ks._step = timed("law_kernel", law_kernel)
    try:
        t0 = clock()
        for k in range(steps):
            venv.step(actions[k % 16])
        total = clock() - t0
    finally:
        ks._step = law_kernel
    out = {k: acc[k] / steps * 1e3 for k in ("stage", "law_kernel", "resets")}
    out["other"] = total / steps * 1e3 - sum(out.values())
    out["total"] = total / steps * 1e3
    out["stage_finished"] = 1.0 - acc["rest_envs"] / (steps * N) if ks.stage is not None else 0.0
    return out


def _vector(filt: str | None, N: int, filter_kwargs: dict | None = None):
    return gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", safety_filter=filt,
                        filter_kwargs=filter_kwargs)


def regime_seconds_per_step(filt: str | None, N: int, regime: str, steps: int) -> tuple[float, float]:
    """Seconds per vector step in a regime, and the fraction of inner periods under the controller.

    ``pass``: every env at rest inside the set, holding it there (``u_h = G p0``; the law passes
    ``u_h`` through); ``engaged``: every env started at rest 0.6 from the wall ``p1 = -1`` (far
    enough for the output filter's error budget), pushing into it at full stick (the controller
    holds it there). The first 20 steps (the approach) are not timed. In the engaged regime the
    shared-control filters use ``release="predictive"`` (issue 12), which keeps authority while
    the push lasts: the paper's release (14) hands it back at once (5% of periods engaged).
    """
    kw = {"release": "predictive"} if regime == "engaged" and filt in ("state", "output") else None
    venv = _vector(filt, N, kw)
    e = venv.unwrapped.env
    p0 = np.array([0.2, 0.3] if regime == "pass" else [-0.4, 1.75])
    venv.reset(seed=0, options={"p0": p0})
    a = e.system.G @ p0 / e.input_scale if regime == "pass" else np.array([-1.0, 0.0])
    act = np.tile(a.astype(np.float32), (N, 1))
    for _ in range(20):
        venv.step(act)
    law = venv.unwrapped.law
    count = law is not None and hasattr(law, "total_controller_inner_steps")
    inner0 = int(np.sum(law.total_controller_inner_steps)) if count else 0
    dt = np.inf
    for _ in range(3):  # the best of three
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(act)
        dt = min(dt, (time.perf_counter() - t0) / steps)
    frac = (int(np.sum(law.total_controller_inner_steps)) - inner0) / (3 * steps * N * venv.unwrapped.env.n_inner) if count else 0.0
    return dt, frac


def ppo_rates(runs: dict[str, tuple[str, str | None]], steps: int, rounds: int = 8) -> dict[str, float]:
    """SB3 PPO timesteps per second of each ``name: (env_id, filter)`` (1 torch thread,
    MlpPolicy, n_steps = 1024, one env), timed in turns: ``rounds`` rounds in which every model
    learns ``steps`` more timesteps, the best round of each. A change of the machine's load during
    the run then shifts all sides alike. (Timed one after the other, a minute apart, the ratios
    moved by 10% between runs; in turns, a model's rate still moves by up to 15% from round to
    round, in process time too: many short rounds, the best of each.)"""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    models = {}
    for name, (env_id, filt) in runs.items():
        kw = {} if env_id == "Pendulum-v1" else {"safety_filter": filt}
        model = PPO("MlpPolicy", gym.make(env_id, **kw), n_steps=1024, batch_size=256, n_epochs=4, seed=0,
                    verbose=0, device="cpu")
        model.learn(1024)  # warm-up (first rollout and update)
        models[name] = model
    best = dict.fromkeys(runs, 0.0)
    for _ in range(rounds):
        for name, model in models.items():
            t0 = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            best[name] = max(best[name], steps / (time.perf_counter() - t0))
    return best


def jit_warmup(cold: bool) -> tuple[float, float]:
    """Seconds for a fresh process to import the package and take a first ``state`` and
    ``output`` step (the full kernels and the pass-through stages, all on from the first step),
    with the kernels' on-disk cache (warm) or an empty cache directory (cold); and the ratio of
    the single env's ``state`` rate to Pendulum-v1's over that process's first 3,000 steps (timed
    in turns of 500 steps)."""
    code = (
        "import time; t = time.perf_counter()\n"
        "import gymnasium as gym, numpy as np, safeshare_env\n"
        "envs = [gym.make('safeshare/Box-v0', safety_filter=f) for f in ('state', 'output')]\n"
        "a = np.zeros(2, np.float32)\n"
        "for e in envs:\n"
        "    e.reset(seed=0); e.step(a)\n"
        "first = time.perf_counter() - t\n"
        "pairs = [(gym.make(i, **kw), [0.0]) for i, kw in (('safeshare/Box-v0', {'safety_filter': 'state'}), ('Pendulum-v1', {}))]\n"
        "for e, _ in pairs:\n"
        "    e.reset(seed=0); e.action_space.seed(0)\n"
        "    e.acts = [e.action_space.sample() for _ in range(500)]\n"
        "for _ in range(6):\n"
        "    for e, acc in pairs:\n"
        "        t = time.perf_counter()\n"
        "        for b in e.acts:\n"
        "            _, _, te, tr, _ = e.step(b)\n"
        "            if te or tr: e.reset()\n"
        "        acc[0] += time.perf_counter() - t\n"
        "print(first, pairs[1][1][0] / pairs[0][1][0])\n"
    )
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if cold:
            env["NUMBA_CACHE_DIR"] = tmp
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    first, ratio = map(float, out.stdout.strip().splitlines()[-1].split())
    return first, ratio


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


#: the columns of :func:`readme_table`, in order (the README's Speed table)
README_FILTERS = ("none", "state", "output", "cbf", "projection")
#: the vector env size the README's table shows
README_N = 1024


def readme_table(result: dict) -> list[str]:
    """The README's Speed table (markdown lines) from a result of :func:`main` (or its JSON).

    Rows: single-env steps/s and the ratio to Pendulum-v1; vector-env env-steps/s at
    ``N = 1024`` and the ratio to CartPoleVectorEnv; the batched cost per env per inner step in
    both regimes; SB3 PPO's speed relative to the unfiltered env (only if the run timed PPO, i.e.
    not ``--quick``). The ``state`` and ``output`` ratios are bold (the targets of issue 11).

    Raises:
        KeyError: ``result`` lacks a section of the benchmark (not a throughput.py output).
    """
    cols = README_FILTERS
    single, pend = result["single"], result["single"]["Pendulum-v1"]
    vector = result["vector"].get(README_N, result["vector"].get(str(README_N)))
    if vector is None:
        raise KeyError(f"vector: no N = {README_N} in the result (sizes: {list(result['vector'])})")
    cost, cart = result["cost_us"], vector["CartPoleVectorEnv"]

    def bold(f: str, text: str) -> str:
        return f"**{text}**" if f in ("state", "output") else text

    def row(what: str, cells: list[str], ref: str = "") -> str:
        return "|" + "|".join(f" {c} " if c else " " for c in [what, *cells, ref]) + "|"

    lines = [
        "| what | " + " | ".join(f"`{f}`" for f in cols) + " | reference |",
        "|---|" + "---:|" * len(cols) + "---|",
        row("single env, steps/s", [f"{single[f]:,.0f}" for f in cols], f"Pendulum-v1 {pend:,.0f}"),
        row("single env, x Pendulum-v1", [bold(f, f"{single[f] / pend:.2f}") for f in cols]),
        row(f"vector env N = {README_N}, env-steps/s", [f"{vector[f]:,.0f}" for f in cols], f"CartPoleVectorEnv {cart:,.0f}"),
        row(f"vector env N = {README_N}, x CartPoleVectorEnv", [bold(f, f"{vector[f] / cart:.2f}") for f in cols]),
    ]
    for regime, label in (("pass", "pass-through"), ("engaged", "pushing into a wall")):
        lines.append(row(f"batched, us per env per inner step, {label}",
                         [f"{cost[f][regime]['us']:.3g}" if f in cost else "" for f in cols]))
    if "ppo" in result:
        ppo = result["ppo"]
        lines.append(row("SB3 PPO on Box-v0, x unfiltered", [bold(f, f"{ppo[f] / ppo['none']:.2f}") for f in cols],
                         f"PPO on Pendulum-v1: {ppo['none'] / ppo['Pendulum-v1']:.2f}x of it"))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.0, help="time per rate measurement (default 1 s)")
    ap.add_argument("--ppo-steps", type=int, default=2048, help="PPO timesteps per filter and round, 8 rounds (default 2048)")
    ap.add_argument("--quick", action="store_true", help="N = 1024 only, no PPO, no cold JIT run")
    ap.add_argument("--out", default="reports/throughput.json", help="JSON output (default reports/throughput.json)")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.ppo_steps <= 0:
        ap.error("--seconds and --ppo-steps must be > 0")
    # hj is the least-restrictive yardstick (a grid look-up, optional extra .[hj]) and refuses most
    # of Box-v0's starts at the stick's bound: evaluate.py's ratios measure it, not this benchmark
    filters = ["state", "output"] + sorted(f for f in FILTERS if f not in ("state", "output", "hj"))
    result: dict = {"machine": f"{platform.machine()}, {os.cpu_count()} cpus, numpy {np.__version__}"}
    print(f"{ENV_ID}; {result['machine']}; every ratio against a reference measured in this run\n", flush=True)

    # single env (timed in turns with the reference)
    steppers = {"Pendulum-v1": (single_env_stepper("Pendulum-v1", None), 1)}
    steppers.update({f or "none": (single_env_stepper(ENV_ID, f), 1) for f in [None, *filters]})
    rates = _interleaved(steppers, args.seconds * len(steppers))
    pend = rates.pop("Pendulum-v1")
    single = rates
    result["single"] = {"Pendulum-v1": pend, **single}
    rows = [[f, f"{r:,.0f}", f"{r / pend:.2f}"] for f, r in single.items()]
    print("Single env (steps/s), x Pendulum-v1 (" + f"{pend:,.0f} steps/s)\n")
    print(_table(["filter", "steps/s", "x Pendulum-v1"], rows), "\n", flush=True)

    # vector env
    sizes = [1024] if args.quick else [64, 1024, 4096]
    result["vector"] = {}
    rows = []
    for N in sizes:  # timed in turns with CartPoleVectorEnv at the same N
        steppers = {"CartPoleVectorEnv": (vector_stepper("cartpole", N), N)}
        steppers.update({f or "none": (vector_stepper(f, N), N) for f in [None, *filters]})
        rates = _interleaved(steppers, args.seconds * len(steppers))
        result["vector"][N] = rates
        cp = rates["CartPoleVectorEnv"]
        for f in [None, *filters]:
            r = rates[f or "none"]
            rows.append([f or "none", str(N), f"{r:,.0f}", f"{cp:,.0f}", f"{r / cp:.2f}"])
        del steppers
    print("Vector env (env-steps/s), x CartPoleVectorEnv at the same N\n")
    print(_table(["filter", "N", "env-steps/s", "CartPoleVectorEnv", "x CartPole"], rows), "\n", flush=True)

    # where the vector step's time goes (the profile behind the vector targets)
    result["vector_profile"] = {f or "none": vector_profile(f, 1024) for f in (None, "state", "output")}
    rows = [[f, *(f"{p[k]:.3f}" for k in ("total", "stage", "law_kernel", "resets", "other")), f"{p['stage_finished']:.1%}"]
            for f, p in result["vector_profile"].items()]
    print("Where a vector step goes, N = 1024 (ms of process time per step, random actions, two episodes)\n")
    print(_table(["filter", "total", "pass-through stage", "full law kernel", "resets", "other", "env-steps the stage finishes"],
                 rows), "\n", flush=True)

    # batched cost per env per inner step
    N, steps = 1024, 30
    K = gym.make(ENV_ID).unwrapped.n_inner
    result["cost_us"] = {}
    rows = []
    for regime in ("pass", "engaged"):
        base, _ = regime_seconds_per_step(None, N, regime, steps)
        for f in filters:
            dt, frac = regime_seconds_per_step(f, N, regime, steps)
            us = max(dt - base, 0.0) / (N * K) * 1e6
            result["cost_us"].setdefault(f, {})[regime] = {"us": us, "controller_fraction": frac}
    for f in filters:  # a controller period's cost: the engaged regime's extra over pass-through
        c = result["cost_us"][f]
        frac = c["engaged"]["controller_fraction"]
        c["per_controller_period_us"] = max(c["engaged"]["us"] - c["pass"]["us"], 0.0) / frac if frac > 0 else float("nan")
        for regime in ("pass", "engaged"):
            r = c[regime]
            rows.append([f, regime, f"{r['controller_fraction']:.0%}", f"{r['us']:.3f}",
                         f"{c['per_controller_period_us']:.2f}" if regime == "engaged" else ""])
    print(f"Batched cost per env per inner step, N = {N} (filtered minus unfiltered)\n")
    print(_table(["filter", "regime", "controller time", "us / env / inner step", "us / controller period"], rows))
    print("\n(engaged: every env pushing into a wall; the shared-control filters run with release='predictive',\n"
          "which holds authority while the push lasts (the paper's release (14) hands it back at once); the\n"
          "last column is the engaged regime's extra cost over pass-through per period with the controller\n"
          "in authority)")
    if "cbf" in result["cost_us"]:
        e = result["cost_us"]
        ratio = e["cbf"]["per_controller_period_us"] / max(e["state"]["per_controller_period_us"], 1e-9)
        result["cbf_over_state_engaged"] = ratio
        print(f"\nper controller period: CBF-QP / state = {ratio:.1f}x", flush=True)

    # PPO
    if not args.quick:
        runs = {"Pendulum-v1": ("Pendulum-v1", None), **{f or "none": (ENV_ID, f) for f in [None, *filters]}}
        ppo = ppo_rates(runs, args.ppo_steps)
        ref = ppo.pop("Pendulum-v1")
        result["ppo"] = {"Pendulum-v1": ref, **ppo}
        rows = [[f, f"{r:,.0f}", f"{r / ref:.2f}", f"{r / ppo['none']:.2f}"] for f, r in ppo.items()]
        print(f"\nSB3 PPO on Box-v0 (timesteps/s, 1 torch thread), the best of 8 rounds of {args.ppo_steps} timesteps\n")
        print(_table(["filter", "timesteps/s", "x PPO on Pendulum-v1", "x PPO unfiltered"], rows), flush=True)

    # JIT warm-up
    result["jit_s"], result["first_steps_state_x_pendulum"] = {}, {}
    for kind in ("warm",) if args.quick else ("warm", "cold"):
        result["jit_s"][kind], result["first_steps_state_x_pendulum"][kind] = jit_warmup(cold=kind == "cold")
    print("\nJIT: import + first state and output steps in a fresh process: "
          + ", ".join(f"{k} {v:.1f} s" for k, v in result["jit_s"].items())
          + "; single env state over a fresh process's first 3,000 steps: "
          + ", ".join(f"{k} {v:.2f}x Pendulum-v1" for k, v in result["first_steps_state_x_pendulum"].items()))

    # targets
    s, v = result["single"], result["vector"][1024]
    pc = {f: result["cost_us"][f]["per_controller_period_us"] for f in ("state", "output")}
    checks = [
        ("single env, state >= 1.2x Pendulum-v1", s["state"] / pend, 1.2, ">="),
        ("single env, state >= 1.2x Pendulum-v1 over a fresh process's first 3,000 steps (warm cache)",
         result["first_steps_state_x_pendulum"]["warm"], 1.2, ">="),
        ("single env, output >= 0.8x Pendulum-v1", s["output"] / pend, 0.8, ">="),
        ("vector env N=1024, state >= 0.5x CartPoleVectorEnv", v["state"] / v["CartPoleVectorEnv"], 0.5, ">="),
        ("vector env N=1024, output >= 0.4x CartPoleVectorEnv", v["output"] / v["CartPoleVectorEnv"], 0.4, ">="),
        ("state, engaged: <= 0.3 us per env per controller period", pc["state"], 0.3, "<="),
        ("output, engaged: <= 0.3 us per env per controller period", pc["output"], 0.3, "<="),
    ]
    if "cbf_over_state_engaged" in result:
        checks.append(("CBF-QP >= 10x the state filter's cost (engaged)", result["cbf_over_state_engaged"], 10.0, ">="))
    if "ppo" in result:
        for f in ("state", "output"):
            checks.append((f"PPO under {f} >= 0.95x unfiltered", result["ppo"][f] / result["ppo"]["none"], 0.95, ">="))
    if "cold" in result["jit_s"]:
        checks.append(("cold JIT (empty cache) <= 20 s", result["jit_s"]["cold"], 20.0, "<="))
    met = lambda m, g, op: m >= g if op == ">=" else m <= g  # noqa: E731
    print("\nTargets (issue 26)\n")
    print(_table(["target", "measured", "met"], [[t, f"{m:.2f}", "yes" if met(m, g, op) else "no"] for t, m, g, op in checks]))
    result["targets"] = [{"target": t, "measured": m, "goal": g, "met": met(m, g, op)} for t, m, g, op in checks]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=str))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
