"""SafeShare evaluation: filtered vs unfiltered operation of scripted and learned operators.

The command line (``python evaluate.py --help`` prints it as plain text, see :func:`description`):
the benchmark report (no command), ``demo``, ``paper``, ``campaign`` and ``redteam``; the report, the
campaign and the robustness sweeps run their episodes in this process, in ``--workers``
processes, or as Ray tasks (``--backend ray [--address ADDR]``), and show progress bars
(``--quiet``: none). The report ends with a summary table per env and filter.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
import time
from dataclasses import dataclass

import gymnasium as gym

import agents
import safeshare_env  # noqa: F401  (registers the ids)
from evaluation.campaign import ADVERSARIES
from evaluation.backend import BACKENDS, RAY_INSTALL_HINT, Progress, default_workers
from evaluation.episodes import run_episode
from evaluation.runner import DEFAULT_EPISODES
from safeshare_env.filters import FILTERS


@dataclass
class DemoArgs:
    """Options of the demo."""

    env: str = "safeshare/Box-v0"
    """environment id"""
    episodes: int = 10
    """episodes per (operator, filter)"""
    seed: int = 0
    """base seed: episode k uses seed + k for the start, the goal and the operator"""
    progress: bool = True
    """show a progress bar on stderr"""


@dataclass(frozen=True)
class DemoRow:
    """One row of the demo's table: an adversary under one filter, summed over the episodes."""

    operator: str
    filter: str
    """``"none"`` or the filter's name"""
    episodes: int
    inner_steps: int
    violating_inner_steps: int
    episodes_violating: int
    intervened_fraction: float
    """intervened operator steps / operator steps"""


def demo_rows(args: DemoArgs) -> list[DemoRow]:
    """Run each adversary filtered (``state``) and unfiltered over the same seeds; one row each."""
    rows = []
    jobs = [(op, filt) for op in ADVERSARIES for filt in (None, "state")]
    with Progress(len(jobs) * args.episodes, "demo", enabled=args.progress) as bar:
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
            rows.append(DemoRow(op_name, filt or "none", args.episodes, inner, viol, bad_eps, iv / max(steps, 1)))
    return rows


def demo_table(rows: list[DemoRow]) -> list[str]:
    """The demo's markdown table (what ``evaluate.py demo`` prints and the README shows)."""
    lines = [
        "| operator        | filter | episodes | inner steps | violating inner steps | episodes violating | intervened steps |",
        "|-----------------|--------|---------:|------------:|----------------------:|-------------------:|-----------------:|",
    ]
    for r in rows:
        lines.append(f"| {r.operator:<15} | {r.filter:<6} | {r.episodes:>8} | {r.inner_steps:>11} | "
                     f"{r.violating_inner_steps:>21} | {r.episodes_violating:>18} | {100 * r.intervened_fraction:>15.1f}% |")
    return lines


def demo(args: DemoArgs) -> int:
    """Run each adversary filtered and unfiltered over the same seeds; print a table."""
    t0 = time.perf_counter()
    rows = demo_rows(args)
    print(f"\n{args.env}: {args.episodes} episodes per row, same seeds and starts in every row\n")
    print("\n".join(demo_table(rows)))
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


def filter_names() -> list[str]:
    """``none`` and the registered filters (:data:`safeshare_env.filters.FILTERS`), in registration order."""
    return ["none", *FILTERS]


def _default_filters(sep: str = ",") -> str:
    """The default filter specs joined by ``sep`` (``", "`` in help text, so it wraps between names)."""
    from evaluation.runner import DEFAULT_FILTERS

    return sep.join("none" if f is None else f for f in DEFAULT_FILTERS)


def description() -> str:
    """The text of ``evaluate.py --help`` (plain text; the filters come from the registry)."""
    from evaluation.runner import DEFAULT_ENVS, DEFAULT_EPISODES, DEFAULT_OPERATORS
    from evaluation.sweep import AXES

    ops = "; ".join(f"{e.split('/')[-1]}: {' '.join(o)}" for e, o in DEFAULT_OPERATORS.items())
    intro = textwrap.fill(
        "With no command, runs the benchmark report: every env, operator and filter over paired seeds (episode k "
        "uses seed + k under every filter), writes metrics.json, metrics.csv, figures and report.md into --out "
        "(default reports/<UTC timestamp>/) and prints a summary table per env and filter. "
        f"Defaults: envs {' '.join(DEFAULT_ENVS)}; operators {ops}; filters {_default_filters(', ')}; "
        f"{DEFAULT_EPISODES} episodes.", width=96, break_long_words=False, break_on_hyphens=False)
    return f"""SafeShare evaluation: filtered vs unfiltered operation of scripted and learned operators.

{intro}

filters: {', '.join(filter_names())} ('none': unfiltered;
  the others: the registered safety filters); NAME[key=value,...] is that filter with keyword
  arguments, e.g. 'state[eps=0.04,delta=0.01]' (numbers, strings, true/false), labelled by the
  spec in tables, records and figures
sweep axes: {', '.join(AXES)}
backends: local (the default; --workers K processes, by default one per CPU) or ray (Ray tasks
  on a local Ray, or on the cluster at --address;
  needs: {RAY_INSTALL_HINT})

commands:
  demo       adversaries on Box-v0, filtered vs unfiltered, printed table
  paper      reproduce the paper's Fig. 1-3 and write paper.md
  campaign   randomized adversarial safety campaign (python evaluate.py campaign --help)
  redteam    train an RL attacker against each filter (python evaluate.py redteam --help)

examples:
  python evaluate.py                                   # the default benchmark, one process per CPU
  python evaluate.py --workers 1                       # the same in this process
  python evaluate.py --env Box-v0 --operator goal_reacher runs/ppo_box_state/model.zip \\
      --filters none,state,cbf --episodes 50 --seed 100 --workers 2 --out reports/ppo
  python evaluate.py --env Box-v0 --operator wall_pusher --filters none state "state[eps=0.04]" \\
      --episodes 5 --out reports/eps
  python evaluate.py --env Box-v0 --operator wall_pusher --filters none,state --episodes 2 \\
      --max-steps 100 --video 1 --out reports/film     # + videos/<env>_<operator>_<filter>_ep0.gif
  python evaluate.py --sweep model_mismatch --values 0,0.1,0.2 --episodes 5 --out reports/mm
  python evaluate.py --env Box-v0 Reach-v0 --filters "none,state,cbf,hj[u_max=10]" --episodes 5 \\
      --out reports/hj                                 # + ratios to the least restrictive (.[hj])
  python evaluate.py --backend ray                     # a local Ray, every CPU
  python evaluate.py --backend ray --address auto      # the cluster started by `ray start --head`
"""


def _check_backend_args(ns_backend: str, workers: int | None, address: str | None,
                        parser: argparse.ArgumentParser) -> int:
    """The workers to use (default: :func:`~evaluation.backend.default_workers`, every CPU of the
    machine, with the local backend); exits with status 2 on a backend that cannot run as asked."""
    from evaluation.backend import check_backend, default_workers

    if workers is not None and workers < 1:
        parser.error(f"--workers must be >= 1, got {workers}")
    if ns_backend == "ray" and workers is not None:
        parser.error("--workers is for --backend local; Ray runs on every CPU of the local Ray or of the cluster "
                     "(to use fewer, start one with `ray start --head --num-cpus K` and pass --address)")
    if ns_backend == "local" and address is not None:
        parser.error("--address needs --backend ray")
    try:
        if workers is None:
            workers = default_workers() if ns_backend == "local" else 1
        check_backend(ns_backend, workers, address)
    except (ImportError, ValueError) as exc:
        parser.error(str(exc))
    return workers


def _replay_seeds(ns: argparse.Namespace) -> None:
    """A recorded drive (``--operator minari:<dataset id>``) is replayed from its recorded starts:
    without ``--seed`` and ``--episodes``, the drive's first seed and episode count (its seeds are
    consecutive, as play.py records them); with them, every seed must be one of the drive's.

    Raises:
        ValueError: drives with different seeds, or a seed the drive does not have.
    """
    from agents.replay import PREFIX, cached_drive, is_replay_spec

    drives = [cached_drive(o[len(PREFIX):]) for o in ns.operators or () if is_replay_spec(o)]
    if not drives:
        ns.bench_seed = 0 if ns.bench_seed is None else ns.bench_seed
        ns.bench_episodes = DEFAULT_EPISODES if ns.bench_episodes is None else ns.bench_episodes
        return
    seeds = sorted(drives[0].seeds)
    if any(sorted(d.seeds) != seeds for d in drives[1:]):
        raise ValueError("the recorded drives have different seeds: replay them in separate runs")
    if ns.bench_seed is None and ns.bench_episodes is None:
        if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
            raise ValueError(f"drive {drives[0].dataset_id!r} has seeds {seeds}, not consecutive: give --seed and --episodes")
        ns.bench_seed, ns.bench_episodes = seeds[0], len(seeds)
        return
    ns.bench_seed = seeds[0] if ns.bench_seed is None else ns.bench_seed
    ns.bench_episodes = len(seeds) if ns.bench_episodes is None else ns.bench_episodes
    missing = sorted(set(range(ns.bench_seed, ns.bench_seed + ns.bench_episodes)) - set(seeds))
    if missing:
        raise ValueError(f"drive {drives[0].dataset_id!r} has no episode of seed(s) {missing}; its seeds are {seeds}")


def _benchmark(ns: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    """Run the evaluation the options describe, write its report and print the summary table."""
    from pathlib import Path

    from evaluation.report import summary_table, write_report
    from evaluation.runner import DEFAULT_ENVS, DEFAULT_OPERATORS, EvalConfig, evaluate, parse_filters, resolve_env_id

    try:
        _replay_seeds(ns)
    except (ImportError, ValueError) as exc:
        parser.error(str(exc))
    if ns.bench_episodes < 1:
        parser.error(f"--episodes must be >= 1, got {ns.bench_episodes}")
    workers = _check_backend_args(ns.backend, ns.workers, ns.address, parser)
    try:
        envs = [resolve_env_id(e) for e in (ns.envs or DEFAULT_ENVS)]
        if len(set(envs)) != len(envs):
            raise ValueError(f"--env repeats an id: {envs}")
        filters = parse_filters(ns.filters or _default_filters())
        operators = {e: list(ns.operators) if ns.operators else list(DEFAULT_OPERATORS.get(e, ())) for e in envs}
        for e, ops in operators.items():
            if not ops:
                raise ValueError(f"no default operators for {e}; give --operator")
            if len(set(ops)) != len(ops):
                raise ValueError(f"--operator repeats a name: {ops}")
        env_kwargs = {k: v for k, v in (("disturbance_mode", ns.disturbance_mode), ("noise", ns.noise)) if v}
        if env_kwargs and not ns.sweep:
            raise ValueError("--disturbance-mode and --noise go with --sweep")
        if ns.bench_max_steps is not None:
            if ns.bench_max_steps < 1:
                raise ValueError(f"--max-steps must be >= 1, got {ns.bench_max_steps}")
            env_kwargs["max_episode_steps"] = ns.bench_max_steps  # gym.make's TimeLimit
        if ns.bench_video < 0:
            raise ValueError(f"--video N needs N >= 0 episodes per (env, operator, filter), got {ns.bench_video}")
        if ns.bench_video and (ns.sweep or ns.values):
            raise ValueError("--video films the benchmark report's episodes, not a --sweep")
        config = EvalConfig(envs=envs, operators=operators, filters=filters, episodes=ns.bench_episodes,
                            seed=ns.bench_seed, workers=workers, progress=not ns.quiet, backend=ns.backend,
                            address=ns.address, env_kwargs=env_kwargs)
        out = Path(ns.out) if ns.out else Path("reports") / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        if ns.sweep or ns.values:
            from evaluation.sweep import parse_values, run_sweep

            if not (ns.sweep and ns.values):
                raise ValueError("--sweep AXIS and --values LIST go together")
            values = parse_values(ns.sweep, ns.values)
            report = run_sweep(ns.sweep, values, config, out)
            print(report.read_text())
            return 0
        ev = evaluate(config)
    except ValueError as exc:
        parser.error(str(exc))
    from evaluation.video import write_videos

    videos = write_videos(ev.config, ns.bench_video, out)
    report = write_report(out, ev, command=" ".join(["python evaluate.py", *argv]), videos=videos,
                          figures=not ns.bench_no_figures)
    print(f"\n{summary_table(ev.records)}\n")
    drawn = "" if ns.bench_no_figures else ", figures"
    print(f"wrote {report} (and metrics.json, metrics.csv{drawn}{f', {len(videos)} video(s)' if videos else ''}) "
          f"in {ev.wall_time_s:.1f} s")
    return 0


CAMPAIGN_HELP = """The randomized adversarial safety campaign.

Cases are drawn from --seed: random systems (n in {2, 3, 4}, 4 to 12 faces, half open-loop
unstable, input_scale in {1, 2, 5}) plus a share of safeshare/Box-v0 and safeshare/Obstacle-v0;
each case is one system and one adversary (wall_pusher, bang_bang, velocity_pusher, and
lookahead_attacker on --lookahead-fraction of the cases if it is registered) and runs
--episodes-per-case episodes as one vector env. Every case runs filtered (--filter) and
unfiltered over the same seeds. A configuration the filter refuses (ValueError) is counted as
a refusal. Writes DIR/metrics.json (with schema.json), report.md, episodes.csv and
worst_margins.png, and prints the summary table. The numbers depend neither on --workers nor
on --backend.

quick: --lookahead-fraction 0 leaves out lookahead_attacker, the slow model-based adversary (it
plans on a copy of the env, one single env per episode; its cases run first and take most of a
small campaign's time); with --max-steps T for shorter episodes, a check takes seconds.

examples:
  python evaluate.py campaign --episodes 50 --lookahead-fraction 0 --out /tmp/camp       # quick
  python evaluate.py campaign --episodes 400 --out /tmp/camp --workers 2
  python evaluate.py campaign --episodes 10000 --out /tmp/camp --backend ray --address auto
"""


def _campaign(ns: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    """Run the safety campaign the options describe, write its report, print the summary."""
    from pathlib import Path

    from evaluation.campaign import CampaignConfig, run_safety_campaign
    from evaluation.campaign_report import summary_table, write_campaign_report

    from safeshare_env.filters.spec import merge_filter_kwargs, parse_filter_kwargs_json, parse_filter_spec

    try:
        fk = parse_filter_kwargs_json(ns.camp_filter_kwargs)
    except ValueError as exc:
        parser.error(str(exc))
    workers = _check_backend_args(ns.camp_backend, ns.camp_workers, ns.camp_address, parser)
    if ns.camp_robust:
        return _robust_campaign(ns, parser, workers)
    try:
        if parse_filter_spec(ns.camp_filter)[0] is None:  # NAME or NAME[key=value,...]
            raise ValueError("--filter needs a safety filter (the campaign runs the unfiltered arm itself)")
        name, fk = merge_filter_kwargs(ns.camp_filter, fk)  # the spec's keywords and the JSON's
        config = CampaignConfig(
            episodes=ns.camp_episodes, seed=ns.camp_seed, safety_filter=name, filter_kwargs=fk,
            episodes_per_case=ns.camp_per_case, workers=workers, box_fraction=ns.camp_box,
            obstacle_fraction=ns.camp_obstacle, lookahead_fraction=ns.camp_lookahead, max_steps=ns.camp_max_steps,
            progress=not ns.camp_quiet, backend=ns.camp_backend, address=ns.camp_address,
        )
    except ValueError as exc:
        parser.error(str(exc))
    camp = run_safety_campaign(config)
    report, doc = write_campaign_report(Path(ns.camp_out), camp, command=" ".join(["python evaluate.py", *argv]))
    print("\n".join(summary_table(doc)))
    print(f"\nwrote {report} (and metrics.json, schema.json, episodes.csv, worst_margins.png) "
          f"in {camp.wall_time_s:.1f} s")
    return 0


def _robust_campaign(ns: argparse.Namespace, parser: argparse.ArgumentParser, workers: int | None) -> int:
    """``campaign --robust``: :mod:`evaluation.robust_campaign`, its table printed and written."""
    import dataclasses
    import json
    import time
    from pathlib import Path

    from evaluation.robust_campaign import MEASUREMENTS, run_robust_campaign, summary_lines

    if ns.camp_backend != "local":
        parser.error("--robust runs on local processes only (--backend local)")
    if ns.camp_episodes < 1 or ns.camp_per_case < 1:
        parser.error("--episodes and --episodes-per-case must be >= 1")
    measurements = tuple(m.strip() for m in ns.camp_measurement.split(",") if m.strip())
    if not measurements or set(measurements) - set(MEASUREMENTS):
        parser.error(f"--measurement takes some of {','.join(MEASUREMENTS)} (comma-separated), got "
                     f"{ns.camp_measurement!r}")
    if not 0.0 <= ns.camp_obstacle <= 1.0:
        parser.error(f"--obstacle-fraction must be in [0, 1], got {ns.camp_obstacle}")
    if ns.camp_comparison is not None and ns.camp_comparison < 0:
        parser.error(f"--comparison-cases must be >= 0, got {ns.camp_comparison}")
    cases = max(1, ns.camp_episodes // ns.camp_per_case)
    t0 = time.perf_counter()
    camp = run_robust_campaign(
        cases, ns.camp_per_case, seed=ns.camp_seed, max_steps=ns.camp_max_steps, workers=workers or 1,
        progress=not ns.camp_quiet, measurements=measurements, obstacle_fraction=ns.camp_obstacle,
        comparison_cases=ns.camp_comparison,
    )
    wall = time.perf_counter() - t0
    lines = summary_lines(camp)
    if ns.camp_comparison is not None and ns.camp_comparison < cases:
        lines.insert(1, f"(the undeclared, unfiltered and beyond arms on the first {ns.camp_comparison} cases only)")
    out = Path(ns.camp_out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robust.md").write_text("# Robustness campaign\n\n" + "\n".join(lines) + "\n")

    def arm_doc(t) -> dict:
        return {k: v for k, v in dataclasses.asdict(t).items() if k != "failures"} | {
            "failures": [list(f) for f in t.failures[:50]]}

    doc = {"seed": ns.camp_seed, "measurements": list(measurements), "obstacle_fraction": ns.camp_obstacle,
           "comparison_cases": ns.camp_comparison, "cases": len(camp.cases),
           "refused_cases": len(camp.refused), "wall_time_s": wall,
           "arms": {a: arm_doc(t) for a, t in camp.totals.items()},
           "by_feedback": {m: {a: arm_doc(t) for a, t in per.items()} for m, per in camp.by_feedback().items()},
           "declarations": [[c.label, c.measurement, c.disturbance_bound, c.noise_bound, c.model_error]
                            for c in camp.cases],
           "refused": [[c.index, c.label, c.measurement, c.refusal] for c in camp.refused]}
    (out / "robust.json").write_text(json.dumps(doc, indent=2, default=float))
    print("\n".join(lines))
    print(f"\nwrote {out / 'robust.md'} and robust.json in {wall:.1f} s")
    return 0


def _default_workers_text() -> str:
    try:
        return str(default_workers())
    except ValueError as exc:  # a bad $SAFESHARE_WORKERS: said when a run needs it, not by --help
        return f"none ({exc})"


def _add_run_options(p: argparse.ArgumentParser, prefix: str = "", workers_metavar: str = "K") -> None:
    """--workers, --backend, --address and --quiet (dests prefixed with ``prefix``)."""
    p.add_argument("--workers", dest=f"{prefix}workers", type=int, default=None, metavar=workers_metavar,
                   help="local processes (--backend local; default: $SAFESHARE_WORKERS, else every CPU this "
                        f"process may use, {_default_workers_text()} here; --workers 1 runs in this process)")
    p.add_argument("--backend", dest=f"{prefix}backend", default="local", choices=BACKENDS,
                   help="where the episodes run: local processes, or Ray tasks (default %(default)s)")
    p.add_argument("--address", dest=f"{prefix}address", default=None, metavar="ADDR",
                   help="--backend ray: a running Ray cluster ('auto' for the one `ray start --head` started "
                        "here, HOST:6379, ray://HOST:10001); default: start a local Ray")
    p.add_argument("--quiet", dest=f"{prefix}quiet", action="store_true",
                   help="no progress bar (off a terminal the bar is one line per tenth of the run)")


def main(argv: list[str] | None = None) -> int:
    """The command line: the benchmark (no subcommand), ``demo``, ``paper``, ``campaign``, ``redteam`` or
    ``conservatism``."""
    from evaluation.runner import DEFAULT_ENVS

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="evaluate.py", description=description(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", dest="envs", nargs="+", metavar="ID",
                        help="environment ids (Box-v0 is read as safeshare/Box-v0; default: "
                             f"{' '.join(e.split('/')[-1] for e in DEFAULT_ENVS)})")
    parser.add_argument("--operator", dest="operators", nargs="+", metavar="NAME_OR_MODEL_PATH",
                        help="registered operators, saved SB3 .zip models, recorded drives minari:<dataset id> "
                             "(play.py --record) or their behaviour clones bc:<dataset id>, used on every env "
                             "(default: per env, see above); a model is labelled by its run directory")
    parser.add_argument("--filters", "--filter", dest="filters", nargs="+", default=None,
                        metavar="SPEC",
                        help=f"filters, space- or comma-separated, among {', '.join(filter_names())}; a spec "
                             "NAME[key=value,...] (e.g. 'state[eps=0.04]', quoted for the shell) is that filter with "
                             f"these keyword arguments, labelled by the spec (default: {_default_filters(', ')})")
    parser.add_argument("--episodes", dest="bench_episodes", type=int, default=None, metavar="N",
                        help="episodes per (env, operator, filter) (default 20; a recorded drive: its episodes)")
    parser.add_argument("--seed", dest="bench_seed", type=int, default=None, metavar="S",
                        help="base seed: episode k uses seed + k under every filter (default 0; a recorded drive: "
                             "its first seed)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default reports/<UTC timestamp>)")
    parser.add_argument("--max-steps", dest="bench_max_steps", type=int, default=None, metavar="T",
                        help="cut every episode after T steps (default: the env's registered max_episode_steps)")
    parser.add_argument("--no-figures", dest="bench_no_figures", action="store_true",
                        help="write metrics.json, metrics.csv and report.md without the PNGs (a quick or batch run)")
    parser.add_argument("--video", dest="bench_video", type=int, default=0, metavar="N",
                        help="film the first N episodes of every (env, operator, filter) into DIR/videos, as MP4 "
                             "with moviepy (.[video]) else as GIF, named in report.md (default 0: none)")
    from evaluation.sweep import AXES

    parser.add_argument("--sweep", default=None, metavar="AXIS", choices=list(AXES),
                        help=f"robustness sweep along an env argument, one of {', '.join(AXES)} (with --values); "
                             "writes sweep.md, sweep.json, sweep_AXIS.png")
    parser.add_argument("--values", default=None, metavar="LIST",
                        help="the sweep's values, comma-separated (u_max: 'inf' for no saturation)")
    parser.add_argument("--disturbance-mode", default=None, choices=("uniform", "wall"),
                        help="with --sweep disturbance: uniform in [-d, d]^n (the env's default) or the worst case, "
                             "d toward the nearest face at every step")
    parser.add_argument("--noise", default=None, choices=("gaussian", "bounded"),
                        help="with --sweep measurement_noise: Gaussian of that std (the env's default) or uniform "
                             "within that bound (what a declared noise_bound covers)")
    _add_run_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="{demo,paper,campaign,redteam,conservatism}")
    p_demo = sub.add_parser("demo", help="adversaries on Box-v0, filtered vs unfiltered, printed table")
    d = DemoArgs()
    p_demo.add_argument("--env", default=d.env, help="environment id (default %(default)s)")
    p_demo.add_argument("--episodes", type=int, default=d.episodes, help="episodes per row (default %(default)s)")
    p_demo.add_argument("--seed", type=int, default=d.seed, help="base seed (default %(default)s)")
    p_demo.add_argument("--quiet", dest="demo_quiet", action="store_true", help="no progress bar")
    p_paper = sub.add_parser("paper", help="reproduce the paper's Fig. 1-3 and write paper.md")
    p_paper.add_argument("--out", required=True, help="output directory")
    from evaluation.campaign import CampaignConfig

    c = CampaignConfig()
    p_camp = sub.add_parser("campaign", help="randomized adversarial safety campaign, filtered vs unfiltered",
                            description=CAMPAIGN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p_camp.add_argument("--episodes", dest="camp_episodes", type=int, default=c.episodes, metavar="N",
                        help="episodes per arm (filtered and unfiltered; default %(default)s)")
    p_camp.add_argument("--out", dest="camp_out", required=True, metavar="DIR", help="output directory")
    p_camp.add_argument("--seed", dest="camp_seed", type=int, default=c.seed, metavar="S",
                        help="the seed every case is drawn from (default %(default)s)")
    p_camp.add_argument("--filter", dest="camp_filter", default=c.safety_filter, metavar="NAME",
                        help=f"the filtered arm's safety filter, one of {', '.join(FILTERS)}, or a spec "
                             "NAME[key=value,...] (default %(default)s)")
    p_camp.add_argument("--filter-kwargs", dest="camp_filter_kwargs", default=None, metavar="JSON",
                        help='its parameters as a JSON object, e.g. \'{"b1": 0.2, "b2": 0.5}\'')
    p_camp.add_argument("--episodes-per-case", dest="camp_per_case", type=int, default=c.episodes_per_case,
                        metavar="K", help="episodes per case, the envs of one vector env (default %(default)s)")
    p_camp.add_argument("--max-steps", dest="camp_max_steps", type=int, default=None, metavar="T",
                        help="cut episodes after T steps (default: the registered max_episode_steps)")
    p_camp.add_argument("--lookahead-fraction", dest="camp_lookahead", type=float, default=c.lookahead_fraction,
                        metavar="F",
                        help="share of cases driven by lookahead_attacker, if registered (default %(default)s; "
                             "0: the quick campaign, without this slow adversary)")
    p_camp.add_argument("--box-fraction", dest="camp_box", type=float, default=c.box_fraction, metavar="F",
                        help="share of safeshare/Box-v0 cases (default %(default)s)")
    p_camp.add_argument("--obstacle-fraction", dest="camp_obstacle", type=float, default=c.obstacle_fraction,
                        metavar="F", help="share of safeshare/Obstacle-v0 cases (default %(default)s)")
    p_camp.add_argument("--robust", dest="camp_robust", action="store_true",
                        help="the robustness campaign instead: random plants under a declared worst-case "
                             "disturbance and sensor noise, in four arms (declared, undeclared, unfiltered, "
                             "beyond: 3x the declaration); writes DIR/robust.md and robust.json")
    p_camp.add_argument("--measurement", dest="camp_measurement", default="state,output", metavar="MODES",
                        help="--robust: the feedback modes its cases draw from, comma-separated: state (the "
                             "state filter), output (the output filter on its observer's estimate); default "
                             "%(default)s")
    p_camp.add_argument("--comparison-cases", dest="camp_comparison", type=int, default=None, metavar="K",
                        help="--robust: run the undeclared, unfiltered and beyond arms on the first K cases only "
                             "(they must violate, which few cases show; default: every case)")
    _add_run_options(p_camp, prefix="camp_", workers_metavar="W")
    from evaluation import redteam

    p_red = sub.add_parser("redteam", help="train an RL attacker against each filter, evaluate it, describe it",
                           description=redteam.HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    redteam.add_arguments(p_red)
    from evaluation import conservatism

    p_cons = sub.add_parser("conservatism", help="each filter's safe set against the HJ viability kernel (.[hj])",
                            description=conservatism.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    conservatism.add_arguments(p_cons)
    ns = parser.parse_args(argv)
    if ns.command == "conservatism":
        return conservatism.main(ns, p_cons)
    if ns.command == "redteam":
        return redteam.main(ns, p_red, argv)
    if ns.command == "campaign":
        return _campaign(ns, p_camp, argv)
    if ns.command == "paper":
        from pathlib import Path

        from evaluation.paper import write_paper_report

        report = write_paper_report(Path(ns.out))
        print(report.read_text())
        return 0
    if ns.command == "demo":
        if ns.episodes < 1:
            parser.error(f"--episodes must be >= 1, got {ns.episodes}")
        return demo(DemoArgs(env=ns.env, episodes=ns.episodes, seed=ns.seed, progress=not ns.demo_quiet))
    return _benchmark(ns, parser, argv)


if __name__ == "__main__":
    sys.exit(main())
