"""Throughput benchmark: steps/s of SafeShare envs and filters, as ratios to Pendulum-v1.

Everything is measured in one run on this machine: Gymnasium's ``Pendulum-v1`` (the reference,
``gym.make`` with its default wrappers, random actions), our env unfiltered and filtered
(``state``, ``output``, and any other registered filter such as ``cbf``), single env and the
batched vector env at N = 1, 64, 1024, 4096, and the filter's cost per inner step. Every figure
is printed with its ratio to Pendulum-v1 measured in the same run, and all are written to JSON.

    python benchmarks/throughput.py [--seconds 1.0] [--out reports/throughput.json] [--quick]

Targets (issue 7): filtered single env >= 0.25 x Pendulum-v1 with a random operator; filtered
vector env >= 1,000,000 env-steps/s at N = 1024; shared control >= 10x cheaper per inner step
than the CBF-QP filter.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import safeshare_env  # noqa: E402,F401
from safeshare_env.filters import FILTERS  # noqa: E402


def _rate(step, seconds: float, per_call: int = 1) -> float:
    """Calls of ``step()`` per second (times ``per_call``), over at least ``seconds``."""
    for _ in range(3):  # warm-up
        step()
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(20):
            step()
        n += 20
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n * per_call / dt


def single_env_rate(env_id: str | None, filt: str | None, seconds: float, **kw) -> float:
    env = gym.make(env_id or "Pendulum-v1", **({} if env_id is None else {"safety_filter": filt, **kw}))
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

    return _rate(step, seconds)


def vector_env_rate(env_id: str, filt: str | None, N: int, seconds: float) -> float:
    venv = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", safety_filter=filt)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (16, N, venv.unwrapped.n)).astype(np.float32)
    k = [0]

    def step():
        venv.step(actions[k[0] % 16])
        k[0] += 1

    return _rate(step, seconds, per_call=N)


def filter_cost_per_inner_step(env_id: str, filt: str, seconds: float) -> float:
    """Microseconds per inner step of the filter alone: env with the plain inner loop
    (``fast_path=False``), minus the same env unfiltered, per inner step."""
    n_inner = gym.make(env_id).unwrapped.n_inner
    r_f = single_env_rate(env_id, filt, seconds, fast_path=False)
    r_0 = single_env_rate(env_id, None, seconds)
    return max(1e6 / r_f - 1e6 / r_0, 0.0) / n_inner


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.0, help="time per measurement (default 1 s)")
    ap.add_argument("--out", default="reports/throughput.json", help="JSON output (default reports/throughput.json)")
    ap.add_argument("--quick", action="store_true", help="skip N = 4096 and the output filter")
    args = ap.parse_args(argv)
    if args.seconds <= 0:
        ap.error("--seconds must be > 0")
    env_id = "safeshare/Box-v0"
    filters = [None, "state"] + ([] if args.quick else ["output"]) + [f for f in sorted(FILTERS) if f not in ("state", "output")]
    sizes = [1, 64, 1024] + ([] if args.quick else [4096])
    ref = single_env_rate(None, None, args.seconds)
    rows: list[dict] = [{"what": "Pendulum-v1 (reference)", "filter": "-", "N": 1, "steps_per_s": ref}]
    for f in filters:
        rows.append({"what": "single env", "filter": f or "none", "N": 1, "steps_per_s": single_env_rate(env_id, f, args.seconds)})
    for f in filters:
        for N in sizes:
            try:
                r = vector_env_rate(env_id, f, N, args.seconds)
            except Exception as exc:  # a filter without batch support: say so, keep going
                print(f"vector env, filter {f}, N={N}: {type(exc).__name__}: {exc}", file=sys.stderr)
                continue
            rows.append({"what": "vector env", "filter": f or "none", "N": N, "steps_per_s": r})
    costs = {f: filter_cost_per_inner_step(env_id, f, args.seconds) for f in filters if f}
    for r in rows:
        r["ratio_to_pendulum"] = r["steps_per_s"] / ref
    print(f"\n{env_id}, random actions, {platform.processor() or platform.machine()}, numpy {np.__version__}\n")
    print("| what | filter | N | env-steps/s | x Pendulum-v1 |")
    print("|---|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['what']} | {r['filter']} | {r['N']} | {r['steps_per_s']:,.0f} | {r['ratio_to_pendulum']:.3f} |")
    print("\n| filter | cost per inner step (us) |")
    print("|---|---:|")
    for f, c in costs.items():
        print(f"| {f} | {c:.1f} |")
    if "cbf" in costs and costs.get("state"):
        print(f"\nCBF-QP / shared control cost per inner step: {costs['cbf'] / costs['state']:.1f}x")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"reference_steps_per_s": ref, "rows": rows, "filter_cost_us_per_inner_step": costs}, indent=2))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
