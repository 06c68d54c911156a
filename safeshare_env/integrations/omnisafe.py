"""OmniSafe adapter: the SafeShare envs as an OmniSafe ``CMDP``, so PPO-Lag, CPO, ... train on them.

Usage (in a venv set up as the README's section "OmniSafe" says)::

    import safeshare_env.integrations.omnisafe   # registers the ids below with OmniSafe
    import omnisafe

    agent = omnisafe.Agent("PPOLag", "safeshare/Box-v0",
                           custom_cfgs={"train_cfgs": {"total_steps": 20_000, "torch_threads": 1}})
    agent.learn()

Ids: ``safeshare/Box-v0`` and ``safeshare/Obstacle-v0`` (unfiltered) and, for every filter
registered when this module is imported, ``safeshare/Box-<filter>-v0`` and
``safeshare/Obstacle-<filter>-v0`` (``state``, ``output``, ``cbf``, ``projection``): the same env
behind that safety filter, for tools that take only an id (the names of Gymnasium's filtered ids,
``safeshare_env.registration.filtered_id``). The base ids also take
``custom_cfgs={"env_cfgs": {"safety_filter": "state", "filter_kwargs": {...}}}``, and any other
``env_cfgs`` key is passed to ``gym.make`` (``M, K, G, S, T, input_scale, model_mismatch, ...``);
an id's filter and an ``env_cfgs`` filter that disagree are refused.

What OmniSafe gets: torch ``float32`` tensors for ``obs, reward, cost, terminated, truncated``;
``cost = info["cost"]`` (1.0 if the plant left ``P_a`` at any inner step, safety-gymnasium's
convention); the env's ``info`` unchanged. The time limit is the env's own: Gymnasium's
``TimeLimit`` at ``max_episode_steps`` (200 for Box, 240 for Obstacle, or the ``max_episode_steps``
env cfg) sets ``truncated``, so ``need_time_limit_wrapper`` is False. (OmniSafe's ``TimeLimit``
replaces ``truncated`` by its own count, and its ``Evaluator``, Saute, model-based and offline
adapters build it with a fixed ``time_limit=1000``, Safety-Gymnasium's episode: evaluation
episodes would run 1,000 steps instead of 200.) With one env (OmniSafe's default) the env is
``gym.make(id, ...)`` and ``need_auto_reset_wrapper`` is True: OmniSafe's ``AutoReset`` resets
it on ``terminated or truncated`` and keeps ``info["final_observation"]``. With
``train_cfgs.vector_env_nums > 1`` it is the native batched vector env
(``gym.make_vec(..., vectorization_mode="vector_entry_point", autoreset_mode="same_step")``), which
resets itself (``need_auto_reset_wrapper`` False) and reports ``info["final_observation"]`` with
its mask ``info["_final_observation"]``, as OmniSafe's vector path expects. ``set_seed(seed)`` resets with ``seed`` (env ``i`` of a vector env gets
``seed + i``). Per finished episode it logs ``SafeShare/EpIntervenedSteps`` (steps in which the
filter held authority; 0 unfiltered) and ``SafeShare/EpInnerViolations`` (violating inner steps)
next to OmniSafe's ``Metrics/EpRet`` and ``Metrics/EpCost``.

OmniSafe 0.5.0 imports ``safety_gymnasium`` at import time, and that package cannot be installed
next to Gymnasium 1.x (it pins ``gymnasium==0.28.1``); this module therefore registers a stand-in
(:mod:`safeshare_env.integrations._safety_gymnasium_stub`) unless a real one is importable, before
it imports OmniSafe. Import this module before (or instead of) ``import omnisafe``.
"""

from __future__ import annotations

import re
from collections import deque
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ..filters.base import FILTERS
from ..registration import BASE_IDS, filtered_id
from . import _safety_gymnasium_stub

__all__ = ["INSTALL_RECIPE", "SAFESHARE_SPEC_KEYS", "SafeShareCMDP", "omnisafe_env_ids", "parse_env_id"]

#: the commands that install OmniSafe next to Gymnasium 1.x (see the README's section "OmniSafe")
INSTALL_RECIPE = """\
python3 -m venv .venv-omnisafe && . .venv-omnisafe/bin/activate
pip install torch==2.13.0                  # the CPU build first
pip install -e ".[test,omnisafe]"          # SafeShare and OmniSafe's runtime dependencies
pip install --no-deps omnisafe==0.5.0      # OmniSafe itself, without safety-gymnasium
(`pip install omnisafe` cannot work: every safety-gymnasium release, which OmniSafe requires, pins
gymnasium==0.28.1 (0.2.0: 0.26.3), and SafeShare needs gymnasium>=1.0.)"""

_stub_installed = _safety_gymnasium_stub.install()
try:
    import torch
    from omnisafe.envs.core import CMDP, env_register
    from omnisafe.typing import DEVICE_CPU
except ImportError as exc:  # OmniSafe, or one of its import-time dependencies, is missing
    if _stub_installed:
        _safety_gymnasium_stub.remove()
    # a missing module stays a ModuleNotFoundError (what pytest.importorskip skips on)
    error = ModuleNotFoundError if isinstance(exc, ModuleNotFoundError) else ImportError
    raise error(
        f"safeshare_env.integrations.omnisafe needs OmniSafe and its runtime dependencies "
        f"(could not import {exc.name!r}: {exc}). Install them with:\n{INSTALL_RECIPE}",
        name=exc.name,
    ) from exc

#: ``safeshare/<Env>-<name>-v0`` (for the error of a filter name that is not registered)
_ID_PATTERN = re.compile(r"^safeshare/(?P<env>[A-Za-z]+)(?:-(?P<filter>[A-Za-z0-9_]+))?-v0$")

#: the keys this env adds to OmniSafe's logger (one value per finished episode)
SAFESHARE_SPEC_KEYS = ("SafeShare/EpIntervenedSteps", "SafeShare/EpInnerViolations")


def _id_table() -> dict[str, tuple[str, str | None]]:
    """``{id: (base id, filter or None)}``: the base ids, then each behind every registered filter
    (the names of Gymnasium's filtered ids, :func:`safeshare_env.registration.filtered_id`)."""
    table: dict[str, tuple[str, str | None]] = {base: (base, None) for base in BASE_IDS}
    for name in sorted(FILTERS):
        for base in BASE_IDS:
            try:
                table[filtered_id(base, name)] = (base, name)
            except ValueError:  # a filter whose name cannot appear in an id: base id + safety_filter
                continue
    return table


def omnisafe_env_ids() -> list[str]:
    """The ids registered with OmniSafe: both envs unfiltered, then behind every registered filter."""
    return list(_id_table())


def parse_env_id(env_id: str) -> tuple[str, str | None]:
    """Split an OmniSafe id into the Gymnasium base id and the filter it names.

    ``"safeshare/Box-state-v0"`` -> ``("safeshare/Box-v0", "state")``; ``"safeshare/Box-v0"`` ->
    ``("safeshare/Box-v0", None)``.

    Raises:
        ValueError: ``env_id`` is not one of :func:`omnisafe_env_ids` (naming the filter if the id
            names one that is not registered).
    """
    table = _id_table()
    if isinstance(env_id, str) and env_id in table:
        return table[env_id]
    match = _ID_PATTERN.match(env_id) if isinstance(env_id, str) else None
    if match is not None and match["filter"] is not None and f"safeshare/{match['env']}-v0" in BASE_IDS:
        raise ValueError(
            f"{env_id!r} names the filter {match['filter']!r}, which is not registered; expected one of {sorted(FILTERS)}"
        )
    raise ValueError(
        f"unknown SafeShare id {env_id!r}; expected 'safeshare/<Box|Obstacle>[-<filter>]-v0', one of {list(table)}"
    )


def _as_tensor(x: Any, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device)


@env_register
class SafeShareCMDP(CMDP):
    """A SafeShare env (optionally behind a safety filter) as an OmniSafe ``CMDP``.

    Built by OmniSafe's registry (``omnisafe.envs.make(env_id, num_envs=..., device=..., **env_cfgs)``),
    not by hand; see the module docstring for the ids and what is returned.

    Args:
        env_id: one of :func:`omnisafe_env_ids`.
        num_envs: 1 (a single env, truncated by Gymnasium's ``TimeLimit`` and reset by OmniSafe's
            ``AutoReset``) or more (the native batched vector env, which truncates and resets itself).
        device: the torch device of the returned tensors.
        safety_filter: a registered filter name (``"state"``, ...) for a base id, or None; for a
            filtered id it may only repeat the id's filter.
        filter_kwargs: the filter's parameters (``{"eps": 0.05, ...}``).
        max_episode_steps: the time limit, default the registration's (Box 200, Obstacle 240).
        render_mode: ``"rgb_array"`` or None (single env only).
        camera_name, camera_id, width, height: passed by OmniSafe's ``Evaluator`` for MuJoCo
            cameras; SafeShare's picture has its own size, so they are accepted and not used.
        **env_kwargs: any other ``gym.make`` argument of the env (``M, K, G, S, T, input_scale,
            model_mismatch, ...``); a misspelt one raises ``TypeError``.

    Raises:
        ValueError: an unknown id or filter, an id's filter contradicted by ``safety_filter``, a
            non-positive ``num_envs``, or ``render_mode`` with ``num_envs > 1``.
    """

    need_auto_reset_wrapper: bool = True
    need_time_limit_wrapper: bool = False  # the env truncates itself (see the module docstring)
    _support_envs: ClassVar[list[str]] = omnisafe_env_ids()

    def __init__(
        self,
        env_id: str,
        num_envs: int = 1,
        device: torch.device | str = DEVICE_CPU,
        *,
        safety_filter: str | None = None,
        filter_kwargs: dict[str, Any] | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        camera_name: str | None = None,
        camera_id: int | None = None,
        width: int | None = None,
        height: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        base_id, id_filter = parse_env_id(env_id)
        super().__init__(env_id)
        if id_filter is not None and safety_filter is not None and safety_filter != id_filter:
            raise ValueError(
                f"{env_id!r} selects the {id_filter!r} filter but env_cfgs gives safety_filter={safety_filter!r}; "
                f"use the base id {base_id!r} with safety_filter, or the filtered id alone"
            )
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.safety_filter: str | None = id_filter if id_filter is not None else safety_filter
        self._num_envs = int(num_envs)
        self._device = torch.device(device)
        kwargs: dict[str, Any] = dict(env_kwargs, safety_filter=self.safety_filter, filter_kwargs=filter_kwargs)
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        self._env: gym.Env | gym.vector.VectorEnv
        if self._num_envs == 1:
            self._env = gym.make(base_id, render_mode=render_mode, **kwargs)
            self.need_auto_reset_wrapper = True
            self._action_space = self._env.action_space
            self._observation_space = self._env.observation_space
            self._max_episode_steps: int | None = self._env.spec.max_episode_steps if self._env.spec else None
        else:
            if render_mode is not None:
                raise ValueError(f"render_mode={render_mode!r} needs num_envs == 1 (the vector env does not render)")
            self._env = gym.make_vec(
                base_id,
                num_envs=self._num_envs,
                vectorization_mode="vector_entry_point",
                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
                **kwargs,
            )
            self.need_auto_reset_wrapper = False
            self._action_space = self._env.single_action_space
            self._observation_space = self._env.single_observation_space
            self._max_episode_steps = getattr(self._env.unwrapped, "max_episode_steps", None)
        self._metadata = dict(self._env.metadata)
        # per-episode SafeShare totals of the finished episodes, in the order OmniSafe logs them
        self._finished: deque[dict[str, float]] = deque(maxlen=max(1024, 4 * self._num_envs))
        self.env_spec_log: dict[str, float] = {key: 0.0 for key in SAFESHARE_SPEC_KEYS}

    # -- the CMDP interface -------------------------------------------------------------------
    @property
    def max_episode_steps(self) -> int | None:
        """The time limit (steps of ``dt``) of an episode."""
        return self._max_episode_steps

    def step(
        self, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Step with ``action`` (a tensor of shape ``(n,)``, or ``(num_envs, n)``).

        Returns:
            ``obs, reward, cost, terminated, truncated`` as float32 tensors on the device (scalars,
            or of leading size ``num_envs``) and the env's ``info``; ``cost`` is ``info["cost"]``.
            Vector env: ``info["final_observation"]`` (a tensor, ``(num_envs, obs_dim)``) and its
            bool mask ``info["_final_observation"]`` when some env finished in this step.
        """
        act = action.detach().cpu().numpy() if isinstance(action, torch.Tensor) else np.asarray(action)
        obs, reward, terminated, truncated, info = self._env.step(act)
        if "cost" not in info:
            raise KeyError(f"the env's info has no 'cost' key (keys: {sorted(info)}); SafeShare envs always report it")
        done = np.logical_or(terminated, truncated)
        cost = info["cost"]
        if self._num_envs == 1:
            if done:
                self._finished.append(self._episode_totals(info, None))
        else:
            # same-step autoreset (Gymnasium's convention): an ended env's step is in info["final_info"],
            # its last observation in info["final_obs"] (an object array, None for the others)
            final = info.get("final_info", info)
            for i in np.flatnonzero(done):
                self._finished.append(self._episode_totals(final, int(i)))
            if "final_obs" in info:
                ended = np.asarray(info["_final_obs"], dtype=bool)
                last = np.array(obs, copy=True)
                last[ended] = np.stack(list(info["final_obs"][ended]))
                info["final_observation"] = _as_tensor(last, self._device)
                info["_final_observation"] = torch.as_tensor(ended, device=self._device)
                cost = np.where(ended, final["cost"], cost)
        obs_t, reward_t, cost_t, terminated_t, truncated_t = (
            _as_tensor(x, self._device) for x in (obs, reward, cost, terminated, truncated)
        )
        return obs_t, reward_t, cost_t, terminated_t, truncated_t, info

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Reset (all envs); ``seed`` seeds env ``i`` with ``seed + i``; returns the observation tensor and ``info``."""
        obs, info = self._env.reset(seed=seed, options=options)
        return _as_tensor(obs, self._device), info

    def set_seed(self, seed: int) -> None:
        """Seed the env(s) and the action space (OmniSafe calls this once, before training)."""
        self.reset(seed=seed)
        self._env.action_space.seed(seed)

    def render(self) -> Any:
        """The env's ``rgb_array`` picture (single env made with ``render_mode="rgb_array"``)."""
        if self._num_envs != 1:
            raise RuntimeError("render() needs num_envs == 1 (the vector env does not render)")
        return self._env.render()

    def close(self) -> None:
        """Close the env."""
        self._env.close()

    # -- SafeShare's episode metrics in OmniSafe's logger --------------------------------------
    def spec_log(self, logger: Any) -> None:
        """Store one finished episode's ``SAFESHARE_SPEC_KEYS`` in OmniSafe's ``logger``.

        OmniSafe calls it once per finished episode (after its ``AutoReset`` has reset the env),
        in the order in which the episodes finished; it registers the keys from
        :attr:`env_spec_log`.
        """
        if self._finished:
            self.env_spec_log = self._finished.popleft()
        logger.store(dict(self.env_spec_log))

    def _episode_totals(self, info: dict[str, Any], i: int | None) -> dict[str, float]:
        def total(key: str) -> float:
            value = info.get(key, 0)
            return float(value if i is None or np.ndim(value) == 0 else value[i])

        return {
            "SafeShare/EpIntervenedSteps": total("total_intervened_steps"),
            "SafeShare/EpInnerViolations": total("total_violations"),
        }
