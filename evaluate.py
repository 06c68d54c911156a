"""SafeShare evaluation: filtered vs unfiltered operation of scripted and learned operators.

``python evaluate.py`` runs the default benchmark (``safeshare/Box-v0`` and
``safeshare/Obstacle-v0``, their default scripted operators, filters none, state and output,
paired seeds) and writes ``metrics.json``, ``metrics.csv``, figures and ``report.md`` into
``reports/<timestamp>/``; ``--env``, ``--operator`` (a name or a saved SB3 ``.zip``), ``--filters``,
``--episodes``, ``--seed``, ``--workers`` and ``--out`` change it.
``python evaluate.py demo`` runs the quick demo (adversaries on ``safeshare/Box-v0``, unfiltered
and filtered, same seeds; it prints violating inner steps and interventions).
``python evaluate.py paper --out DIR`` reproduces the paper's figures 1-3 with ``paper.md``.
``python evaluate.py campaign --episodes N --out DIR`` runs the randomized adversarial safety
campaign (random systems and the registered envs, every adversary, filtered vs unfiltered over
the same seeds) and writes ``metrics.json``, ``report.md``, ``episodes.csv`` and a histogram of
per-episode worst margins.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import gymnasium as gym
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
    print("| operator        | filter | episodes | inner steps | violating inner steps | episodes violating | intervened steps |")
    print("|-----------------|--------|---------:|------------:|----------------------:|-------------------:|-----------------:|")
    for op_name, f, e, inner, viol, bad, frac in rows:
        print(f"| {op_name:<15} | {f:<6} | {e:>8} | {inner:>11} | {viol:>21} | {bad:>18} | {100 * frac:>15.1f}% |")
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


def _benchmark(ns: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    """Run the evaluation the options describe and write its report."""
    from pathlib import Path

    from safeshare_env.evaluation.report import write_report
    from safeshare_env.evaluation.runner import DEFAULT_ENVS, DEFAULT_OPERATORS, EvalConfig, evaluate, parse_filters, resolve_env_id

    if ns.bench_episodes < 1:
        parser.error(f"--episodes must be >= 1, got {ns.bench_episodes}")
    if ns.workers < 1:
        parser.error(f"--workers must be >= 1, got {ns.workers}")
    try:
        envs = [resolve_env_id(e) for e in (ns.envs or DEFAULT_ENVS)]
        if len(set(envs)) != len(envs):
            raise ValueError(f"--env repeats an id: {envs}")
        filters = parse_filters(ns.filters)
        operators = {e: list(ns.operators) if ns.operators else list(DEFAULT_OPERATORS.get(e, ())) for e in envs}
        for e, ops in operators.items():
            if not ops:
                raise ValueError(f"no default operators for {e}; give --operator")
            if len(set(ops)) != len(ops):
                raise ValueError(f"--operator repeats a name: {ops}")
        config = EvalConfig(envs=envs, operators=operators, filters=filters, episodes=ns.bench_episodes,
                            seed=ns.bench_seed, workers=ns.workers)
        out = Path(ns.out) if ns.out else Path("reports") / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        if ns.sweep or ns.values:
            from safeshare_env.evaluation.sweep import parse_values, run_sweep

            if not (ns.sweep and ns.values):
                raise ValueError("--sweep AXIS and --values LIST go together")
            values = parse_values(ns.sweep, ns.values)
            report = run_sweep(ns.sweep, values, config, out)
            print(report.read_text())
            return 0
        ev = evaluate(config)
    except ValueError as exc:
        parser.error(str(exc))
    report = write_report(out, ev, command=" ".join(["python evaluate.py", *argv]))
    print(f"wrote {report} (and metrics.json, metrics.csv, figures) in {ev.wall_time_s:.1f} s")
    return 0


CAMPAIGN_HELP = """The randomized adversarial safety campaign.

Cases are drawn from --seed: random systems (n in {2, 3, 4}, 4 to 12 faces, half open-loop
unstable, input_scale in {1, 2, 5}) plus a share of safeshare/Box-v0 and safeshare/Obstacle-v0;
each case is one system and one adversary (wall_pusher, bang_bang, velocity_pusher, and
lookahead_attacker on --lookahead-fraction of the cases if it is registered) and runs
--episodes-per-case episodes as one vector env. Every case runs filtered (--filter) and
unfiltered over the same seeds. A configuration the filter refuses (ValueError) is counted as
a refusal. Writes DIR/metrics.json (with schema.json), report.md, episodes.csv and
worst_margins.png, and prints the summary table. The numbers do not depend on --workers.

example: python evaluate.py campaign --episodes 400 --out /tmp/camp --workers 2
"""


def _campaign(ns: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    """Run the safety campaign the options describe, write its report, print the summary."""
    import json
    from pathlib import Path

    from safeshare_env.evaluation.safety_campaign import (
        CampaignConfig,
        run_safety_campaign,
        summary_table,
        write_campaign_report,
    )

    try:
        fk = json.loads(ns.camp_filter_kwargs) if ns.camp_filter_kwargs else None
    except json.JSONDecodeError as exc:
        parser.error(f"--filter-kwargs must be a JSON object: {exc}")
    if fk is not None and not isinstance(fk, dict):
        parser.error(f"--filter-kwargs must be a JSON object, got {ns.camp_filter_kwargs!r}")
    try:
        config = CampaignConfig(
            episodes=ns.camp_episodes, seed=ns.camp_seed, safety_filter=ns.camp_filter, filter_kwargs=fk,
            episodes_per_case=ns.camp_per_case, workers=ns.camp_workers, box_fraction=ns.camp_box,
            obstacle_fraction=ns.camp_obstacle, lookahead_fraction=ns.camp_lookahead, max_steps=ns.camp_max_steps,
        )
    except ValueError as exc:
        parser.error(str(exc))
    camp = run_safety_campaign(config)
    report, doc = write_campaign_report(Path(ns.camp_out), camp, command=" ".join(["python evaluate.py", *argv]))
    print("\n".join(summary_table(doc)))
    print(f"\nwrote {report} (and metrics.json, schema.json, episodes.csv, worst_margins.png) "
          f"in {camp.wall_time_s:.1f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line: the benchmark (no subcommand), ``demo`` or ``paper``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", dest="envs", nargs="+", metavar="ID",
                        help="environment ids (default: safeshare/Box-v0 safeshare/Obstacle-v0)")
    parser.add_argument("--operator", dest="operators", nargs="+", metavar="NAME_OR_MODEL_PATH",
                        help="registered operators or saved SB3 .zip models, for every env (default: per env, "
                             "Box-v0: goal_reacher random_joystick wall_pusher noisy; "
                             "Obstacle-v0: circle_tracker random_joystick wall_pusher)")
    parser.add_argument("--filters", default="none,state,output,cbf,projection", metavar="LIST",
                        help="comma-separated filters, 'none' for unfiltered (default %(default)s)")
    parser.add_argument("--episodes", dest="bench_episodes", type=int, default=None, metavar="N",
                        help="episodes per (env, operator, filter) (default 20)")
    parser.add_argument("--seed", dest="bench_seed", type=int, default=0, metavar="S",
                        help="base seed: episode k uses seed + k under every filter (default %(default)s)")
    parser.add_argument("--workers", type=int, default=1, metavar="K", help="processes (default %(default)s)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default reports/<UTC timestamp>)")
    parser.add_argument("--sweep", default=None, metavar="AXIS",
                        choices=["model_mismatch", "measurement_noise", "u_max", "disturbance"],
                        help="robustness sweep along an env argument: model_mismatch, measurement_noise, u_max "
                             "or disturbance (with --values); writes sweep.md, sweep.json, sweep_AXIS.png")
    parser.add_argument("--values", default=None, metavar="LIST",
                        help="the sweep's values, comma-separated (u_max: 'inf' for no saturation)")
    sub = parser.add_subparsers(dest="command", metavar="{demo,paper,campaign}")
    p_demo = sub.add_parser("demo", help="adversaries on Box-v0, filtered vs unfiltered, printed table")
    d = DemoArgs()
    p_demo.add_argument("--env", default=d.env, help="environment id (default %(default)s)")
    p_demo.add_argument("--episodes", type=int, default=d.episodes, help="episodes per row (default %(default)s)")
    p_demo.add_argument("--seed", type=int, default=d.seed, help="base seed (default %(default)s)")
    p_paper = sub.add_parser("paper", help="reproduce the paper's Fig. 1-3 and write paper.md")
    p_paper.add_argument("--out", required=True, help="output directory")
    from safeshare_env.evaluation.safety_campaign import CampaignConfig

    c = CampaignConfig()
    p_camp = sub.add_parser("campaign", help="randomized adversarial safety campaign, filtered vs unfiltered",
                            description=CAMPAIGN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p_camp.add_argument("--episodes", dest="camp_episodes", type=int, default=c.episodes, metavar="N",
                        help="episodes per arm (filtered and unfiltered; default %(default)s)")
    p_camp.add_argument("--out", dest="camp_out", required=True, metavar="DIR", help="output directory")
    p_camp.add_argument("--seed", dest="camp_seed", type=int, default=c.seed, metavar="S",
                        help="the seed every case is drawn from (default %(default)s)")
    p_camp.add_argument("--filter", dest="camp_filter", default=c.safety_filter, metavar="NAME",
                        help="the filtered arm's safety filter (default %(default)s)")
    p_camp.add_argument("--filter-kwargs", dest="camp_filter_kwargs", default=None, metavar="JSON",
                        help='its parameters as a JSON object, e.g. \'{"b1": 0.2, "b2": 0.5}\'')
    p_camp.add_argument("--workers", dest="camp_workers", type=int, default=c.workers, metavar="W",
                        help="processes (default %(default)s)")
    p_camp.add_argument("--episodes-per-case", dest="camp_per_case", type=int, default=c.episodes_per_case,
                        metavar="K", help="episodes per case, the envs of one vector env (default %(default)s)")
    p_camp.add_argument("--max-steps", dest="camp_max_steps", type=int, default=None, metavar="T",
                        help="cut episodes after T steps (default: the registered max_episode_steps)")
    p_camp.add_argument("--lookahead-fraction", dest="camp_lookahead", type=float, default=c.lookahead_fraction,
                        metavar="F",
                        help="share of cases driven by lookahead_attacker, if registered (default %(default)s)")
    p_camp.add_argument("--box-fraction", dest="camp_box", type=float, default=c.box_fraction, metavar="F",
                        help="share of safeshare/Box-v0 cases (default %(default)s)")
    p_camp.add_argument("--obstacle-fraction", dest="camp_obstacle", type=float, default=c.obstacle_fraction,
                        metavar="F", help="share of safeshare/Obstacle-v0 cases (default %(default)s)")
    ns = parser.parse_args(argv)
    if ns.command == "campaign":
        return _campaign(ns, p_camp, argv)
    if ns.command == "paper":
        from pathlib import Path

        from safeshare_env.evaluation.paper import write_paper_report

        report = write_paper_report(Path(ns.out))
        print(report.read_text())
        return 0
    if ns.command == "demo":
        if ns.episodes < 1:
            parser.error(f"--episodes must be >= 1, got {ns.episodes}")
        return demo(DemoArgs(env=ns.env, episodes=ns.episodes, seed=ns.seed))
    if ns.bench_episodes is None:
        from safeshare_env.evaluation.runner import DEFAULT_EPISODES

        ns.bench_episodes = DEFAULT_EPISODES
    return _benchmark(ns, parser, argv)


if __name__ == "__main__":
    sys.exit(main())
