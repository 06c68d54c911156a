"""Learned operators: load a saved stable-baselines3 model as an operator.

SB3 models already have ``predict(obs, state, episode_start, deterministic)``, so a loaded model
is an operator as it is. :func:`resolve_operator` gives one entry point for both kinds: a
registered scripted operator's name or the path of a saved model (``.zip``).
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

from .base import OPERATORS, make_operator

__all__ = ["SB3_ALGOS", "config_algo", "detect_algo", "load_operator", "operator_label", "resolve_operator"]

#: algorithms tried, in this order, when the zip does not say which one saved it
SB3_ALGOS = ("PPO", "SAC", "TD3", "A2C", "DDPG", "DQN")


def _algo_class(name: str) -> Any:
    import stable_baselines3 as sb3

    return getattr(sb3, name)


def detect_algo(path: str | os.PathLike) -> str | None:
    """Guess which SB3 algorithm saved the model zip at ``path`` from its ``data`` entry.

    Reads the hyperparameters stored with the model (no torch load): ``clip_range`` means PPO,
    ``target_policy_noise`` TD3 (DDPG with ``policy_delay == 1`` and zero noise), ``ent_coef``
    with a target entropy SAC, ``exploration_rate`` DQN, ``gae_lambda`` without clipping A2C.
    Returns None if the zip has no readable ``data``.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data").decode("utf-8"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    if not isinstance(data, dict):
        return None
    if "clip_range" in data:
        return "PPO"
    if "target_policy_noise" in data:
        ddpg = data.get("policy_delay") == 1 and data.get("target_policy_noise") == 0.0
        return "DDPG" if ddpg else "TD3"
    if "target_entropy" in data or "ent_coef" in data and "tau" in data:
        return "SAC"
    if "exploration_rate" in data or "exploration_final_eps" in data:
        return "DQN"
    if "gae_lambda" in data:
        return "A2C"
    return None


def config_algo(path: str | os.PathLike) -> str | None:
    """The algorithm ``train.py`` recorded for the model at ``path``: ``algo_class`` of the
    ``config.json`` beside it, or of the run directory for a checkpoint in ``RUN/checkpoints/``
    (None without one, or if it names no algorithm of :data:`SB3_ALGOS`)."""
    p = Path(path)
    candidates = [p.parent / "config.json"]
    if p.parent.name == "checkpoints":
        candidates.append(p.parent.parent / "config.json")
    for cfg in candidates:
        try:
            algo = json.loads(cfg.read_text()).get("algo_class")
        except (OSError, ValueError, AttributeError):
            continue
        if algo in SB3_ALGOS:
            return algo
    return None


def load_operator(path: str | os.PathLike, env: Any = None, device: str = "cpu") -> Any:
    """Load the SB3 model saved at ``path`` (a ``.zip``) and return it as an operator.

    The algorithm is the one ``train.py`` recorded in the run's ``config.json``
    (:func:`config_algo`), else the one read from the zip (:func:`detect_algo`); the model is
    loaded with that algorithm alone, so an error (a model trained on another env: its spaces do
    not match ``env``) is reported once. Only when neither says is each of :data:`SB3_ALGOS`
    tried in turn.

    Args:
        path: the model zip written by ``model.save`` (``train.py`` writes ``DIR/model.zip``).
        env: optional env to attach (checked against the model's spaces by SB3).
        device: torch device (``"cpu"`` by default).

    Raises:
        TypeError: ``path`` is not a str or path.
        ValueError: the file does not exist or no SB3 algorithm can load it.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike to a model .zip, got {type(path).__name__}")
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"path {str(p)!r} is not an existing file (expected a saved SB3 model .zip)")
    from_config = config_algo(p)
    algo = from_config or detect_algo(p)
    if algo is not None:
        try:
            return _algo_class(algo).load(p, env=env, device=device)
        except Exception as exc:  # noqa: BLE001 - SB3 raises ValueError, KeyError, RuntimeError ...
            where = "its config.json says" if from_config else "the zip's hyperparameters say"
            raise ValueError(f"could not load {str(p)!r} as an SB3 {algo} model ({where} {algo}): "
                             f"{type(exc).__name__}: {exc}") from exc
    errors: list[str] = []
    for name in SB3_ALGOS:
        try:
            return _algo_class(name).load(p, env=env, device=device)
        except Exception as exc:  # noqa: BLE001 - try the next algorithm, report all at the end
            errors.append(f"{name}: {type(exc).__name__}: {exc}")
    raise ValueError(f"could not load {str(p)!r} as an SB3 model; tried " + "; ".join(errors))


def resolve_operator(name_or_path: str | os.PathLike, env: Any, seed: int | None = None, **kwargs: Any) -> Any:
    """An operator from a registered name (scripted), a recorded drive or the path of a saved SB3 model.

    Args:
        name_or_path: a name in :data:`agents.OPERATORS` (built with :func:`make_operator`), a
            recorded drive ``minari:<dataset id>`` (:class:`agents.replay.ReplayOperator`), the
            behaviour clone of one ``bc:<dataset id>`` (:class:`agents.clone.ClonedOperator`) or an
            existing file ending in ``.zip`` (loaded with :func:`load_operator`).
        env: the env the operator drives.
        seed: seed of a scripted operator (ignored for a learned one).
        **kwargs: further arguments of the scripted operator's factory.

    Raises:
        TypeError: ``name_or_path`` is not a str or path.
        ValueError: it is neither a registered name nor an existing ``.zip``.
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(
            f"name_or_path must be an operator name or a model .zip path, got {type(name_or_path).__name__}"
        )
    key = os.fspath(name_or_path)
    if isinstance(name_or_path, str) and key in OPERATORS:
        return make_operator(key, env, seed=seed, **kwargs)
    if isinstance(name_or_path, str) and key.startswith("minari:"):  # a recorded drive (agents.replay)
        from .replay import ReplayOperator

        if kwargs:
            raise ValueError(f"operator kwargs {sorted(kwargs)} apply to scripted operators, not to a recorded drive")
        return ReplayOperator(env, key[len("minari:"):], seed=seed)
    if isinstance(name_or_path, str) and key.startswith("bc:"):  # a behaviour clone of a drive (agents.clone)
        from .clone import ClonedOperator

        if kwargs:
            raise ValueError(f"operator kwargs {sorted(kwargs)} apply to scripted operators, not to a behaviour clone")
        return ClonedOperator(env, key[len("bc:"):], seed=seed)
    p = Path(key)
    if p.suffix == ".zip" and p.is_file():
        if kwargs:
            raise ValueError(f"operator kwargs {sorted(kwargs)} apply to scripted operators, not to a saved model")
        return load_operator(p, env=env)
    hint = "the file does not exist" if p.suffix == ".zip" else "not a registered name nor a .zip path"
    raise ValueError(
        f"name_or_path {key!r}: {hint}; expected a registered operator ({sorted(OPERATORS)}), "
        "a recorded drive minari:<dataset id>, its behaviour clone bc:<dataset id>, "
        "or an existing SB3 model file ending in .zip"
    )


def operator_label(name_or_path: str | os.PathLike) -> str:
    """The short name of an operator in reports and tables.

    A registered name is its own label. A saved model is named after its run: ``train.py`` writes
    ``RUN_DIR/model.zip``, so ``runs/ppo_box_state/model.zip`` is ``ppo_box_state``; a checkpoint
    ``runs/ppo_box_state/checkpoints/model_2048_steps.zip`` is ``ppo_box_state/model_2048_steps``;
    any other file is its name without ``.zip`` (``/tmp/ppo.zip`` is ``ppo``).

    Raises:
        TypeError: ``name_or_path`` is not a str or path.
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(
            f"name_or_path must be an operator name or a model .zip path, got {type(name_or_path).__name__}"
        )
    key = os.fspath(name_or_path)
    if not key.endswith(".zip") or (isinstance(name_or_path, str) and key in OPERATORS):
        return key
    p = Path(key)
    parent = p.parent if p.parent.name else Path(os.path.abspath(key)).parent  # "model.zip": the cwd's name
    if p.stem == "model" and parent.name:
        return parent.name
    if parent.name == "checkpoints" and parent.parent.name:
        return f"{parent.parent.name}/{p.stem}"
    return p.stem
