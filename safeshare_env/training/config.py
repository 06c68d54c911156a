"""Settings of a training run and the command line built from them."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import textwrap
from dataclasses import dataclass, field
from typing import Any, Sequence

__all__ = ["ALGOS", "OFF_POLICY", "TrainConfig", "filter_choices", "net_arch_layers", "build_parser", "parse_args"]

ALGOS = ("ppo", "sac", "td3")
OFF_POLICY = ("sac", "td3")


def filter_choices() -> tuple[str, ...]:
    """``"none"`` (unfiltered) and every filter in :data:`safeshare_env.filters.FILTERS`, sorted.

    Read from the registry each time, so a filter registered with
    :func:`safeshare_env.register_filter` before training is accepted too.
    """
    from ..filters import FILTERS

    return ("none", *sorted(FILTERS))


@dataclass
class TrainConfig:
    """Settings of one training run (the command line is built from these fields)."""

    env: str = "safeshare/Box-v0"
    """Gymnasium id of the environment (``safeshare/...``)."""
    algo: str = field(default="ppo", metadata={"choices": lambda: ALGOS})
    """SB3 algorithm: ppo (on-policy), sac or td3 (off-policy)."""
    filter: str = "none"
    """Safety filter between the agent and the plant: none, a registered filter name, or a spec NAME[key=value,...] such as state[release=predictive] (as evaluate.py takes them)."""
    filter_kwargs: str = ""
    """The filter's keyword arguments as a JSON object, e.g. '{"release": "predictive"}' (added to the spec's own; a keyword given in both is an error)."""
    timesteps: int = 100_000
    """Environment steps to train (with --resume: steps to train in addition to the checkpoint's)."""
    seed: int = 0
    """Seed of everything: Python, NumPy, torch, the envs (env i gets seed + i) and the algorithm."""
    out: str = "runs/train"
    """Output directory (model.zip, config.json, training_metrics.csv, training_curves.png, checkpoints/, logs)."""
    n_envs: int = 1
    """Number of envs stepped in parallel (a DummyVecEnv, or with --batched one batched vector env)."""
    batched: bool = False
    """Step the n_envs envs as one batched SafeShare vector env (numpy over the batch) instead of a DummyVecEnv."""
    resume: bool = False
    """Continue from the latest checkpoint in OUT/checkpoints (and its replay buffer for sac/td3)."""
    n_steps: int = 2048
    """PPO: steps per env per rollout (use a small value such as 256 for tiny budgets)."""
    batch_size: int = 0
    """Minibatch size; 0 = the algorithm's default (PPO: min(64, n_steps * n_envs); SAC/TD3: 256)."""
    learning_starts: int = 100
    """SAC/TD3: steps of random actions collected before the first gradient step."""
    buffer_size: int = 1_000_000
    """SAC/TD3: replay buffer capacity (it is pickled with every checkpoint: keep it small for short runs)."""
    learning_rate: float = 3e-4
    """Learning rate of the optimiser (SB3's default for all three algorithms)."""
    normalize_reward: bool = False
    """Scale the rewards the algorithm learns from by a running std of the return (SB3's VecNormalize(norm_obs=False)); observations are untouched, so the saved model acts without any statistics; training_metrics.csv keeps the raw returns; --resume starts the statistics afresh."""
    net_arch: str = ""
    """Hidden layer sizes of the actor and critic networks, comma-separated (e.g. 64,64); empty = SB3's default (PPO 64,64; SAC/TD3 256,256)."""
    checkpoint_freq: int = 10_000
    """Save a checkpoint every this many environment steps (counted over all envs)."""
    progress_bar: bool = True
    """Show SB3's progress bar (it needs tqdm and rich; a one-line note says so if one is missing)."""
    torch_threads: int = 1
    """Number of torch CPU threads (1 keeps runs reproducible and fast: this MLP is too small for more)."""
    verbose: int = 0
    """SB3 verbosity: 0 quiet, 1 training info."""

    def validate(self) -> None:
        """Check every field.

        Raises:
            TypeError: a field of the wrong type (the message names it, the expected and the actual type).
            ValueError: a value out of range or not among the choices (the message lists them).
        """
        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            expected = {"int": int, "float": float, "str": str, "bool": bool}[str(f.type)]
            if expected is float and isinstance(val, int) and not isinstance(val, bool):
                continue
            if not isinstance(val, expected) or (expected is int and isinstance(val, bool)):
                raise TypeError(f"{f.name} must be {expected.__name__}, got {type(val).__name__} ({val!r})")
            choices = _choices(f)
            if choices is not None and val not in choices:
                raise ValueError(f"{f.name} must be one of {list(choices)}, got {val!r}")
        for name, low in (("timesteps", 1), ("n_envs", 1), ("n_steps", 2), ("checkpoint_freq", 1),
                          ("torch_threads", 1), ("buffer_size", 1), ("batch_size", 0), ("learning_starts", 0),
                          ("seed", 0), ("verbose", 0)):
            if getattr(self, name) < low:
                raise ValueError(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(self, name)}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"--learning-rate must be finite and > 0, got {self.learning_rate}")
        net_arch_layers(self.net_arch)
        self.filter_spec()
        if not self.env:
            raise ValueError("--env must be a non-empty Gymnasium id")
        if not self.out:
            raise ValueError("--out must be a non-empty directory path")

    @property
    def filter_name(self) -> str:
        """The registered name of ``--filter`` (``"none"`` unfiltered), without the spec's keywords."""
        name, _ = self.filter_spec()
        return "none" if name is None else name

    def filter_spec(self) -> tuple[str | None, dict[str, Any] | None]:
        """``(name, kwargs)`` of the filter: ``--filter``'s spec with ``--filter-kwargs`` added
        (``(None, None)`` unfiltered), as ``gym.make(env, safety_filter=name, filter_kwargs=kwargs)``
        takes them.

        Raises:
            ValueError: a bad spec or JSON, an unknown filter (the message lists the registered
                ones and the spec syntax), kwargs for ``none``, or a keyword set in both.
        """
        from ..filters.spec import merge_filter_kwargs, parse_filter_kwargs_json

        kwargs = parse_filter_kwargs_json(self.filter_kwargs)  # its errors name --filter-kwargs
        try:
            return merge_filter_kwargs(self.filter, kwargs)
        except ValueError as exc:
            raise ValueError(f"--filter {self.filter!r}: {exc}") from None

    @classmethod
    def from_settings(cls, base: TrainConfig | None = None, **settings: Any) -> TrainConfig:
        """``base`` (or the defaults) with ``settings`` replaced, validated.

        Raises:
            TypeError: an unknown setting (the message lists the known ones) or a wrong type.
            ValueError: a bad value.
        """
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(settings) - set(names))
        if unknown:
            raise TypeError(f"unknown training setting(s) {unknown}; expected some of {names}")
        cfg = dataclasses.replace(base if base is not None else cls(), **settings)
        cfg.validate()
        return cfg


def net_arch_layers(spec: str) -> list[int] | None:
    """The hidden layer sizes of ``--net-arch`` (``"64,64"`` is ``[64, 64]``); None for ``""`` (SB3's default).

    Raises:
        ValueError: not a comma-separated list of positive integers.
    """
    if not spec.strip():
        return None
    try:
        layers = [int(s) for s in spec.split(",")]
    except ValueError:
        layers = []
    if not layers or any(k < 1 for k in layers):
        raise ValueError(f"--net-arch must be comma-separated positive layer sizes such as 64,64, got {spec!r}")
    return layers


def _choices(f: dataclasses.Field) -> tuple[str, ...] | None:
    choices = f.metadata.get("choices")
    return None if choices is None else tuple(choices())


def _field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings (the string right after each field) of a dataclass, from its source."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # pragma: no cover - source unavailable (frozen app)
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def build_parser(prog: str = "train.py") -> argparse.ArgumentParser:
    """argparse parser with one option per :class:`TrainConfig` field (help = the field's docstring).

    The ``--algo`` choices are the algorithms; ``--filter``'s help lists the registered filters
    (:func:`filter_choices`) at the time of the call (a spec ``NAME[key=value,...]`` is checked
    when the config is validated).
    """
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Train an SB3 operator on a SafeShare env, unfiltered or behind a safety filter. "
                    "Writes model.zip, config.json, training_metrics.csv and training_curves.png to --out.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    docs = _field_docs(TrainConfig)
    types = {"int": int, "float": float, "str": str}
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        helptext = docs.get(f.name, "").replace("``", "")  # plain text in --help, not RST
        choices = _choices(f)
        if f.name == "filter":
            helptext += f" Registered: {', '.join(filter_choices())}."
        if str(f.type) == "bool":
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=f.default,
                                help=helptext)
        else:
            parser.add_argument(flag, dest=f.name, type=types[str(f.type)], default=f.default, choices=choices,
                                help=helptext)
    return parser


def parse_args(argv: Sequence[str] | None = None, prog: str = "train.py") -> TrainConfig:
    """Parse the command line into a validated :class:`TrainConfig` (exit 2 with a message if bad)."""
    parser = build_parser(prog)
    ns = parser.parse_args(argv)
    cfg = TrainConfig(**vars(ns))
    try:
        cfg.validate()
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    return cfg
