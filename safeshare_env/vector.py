"""A native batched vector env: N SafeShare environments and their filter as one numpy computation.

``gym.make_vec("safeshare/Box-v0", num_envs=N, vectorization_mode="vector_entry_point",
safety_filter="state")`` returns :class:`SafeShareVectorEnv`. Every sub-env has the plant, the set
and the task of the single env; the filter is the same law object with ``num_envs = N`` (the
same array functions, no second copy of the math). Gymnasium's conventions, as its
``SyncVectorEnv`` has them: ``autoreset_mode`` a :class:`gymnasium.vector.AutoresetMode` or its
string, next-step autoreset by default; same-step autoreset (what SB3 needs, see
:func:`make_sb3_vec_env`) with the finished episodes' last observation and info in
``info["final_obs"]`` and ``info["final_info"]`` and the new episodes' reset info at the top
level; ``DISABLED``, where the caller resets ended envs with ``reset(options={"reset_mask": m})``;
per-env ``info`` arrays with their ``_key`` masks; seeds ``seed + i``. With the same seeds, the
vector env equals N single envs step for step: discrete outcomes exactly, continuous values up
to floating-point rounding (BLAS products round differently for different batch sizes).

``info`` has the single env's keys with the same types, batched: ``authority`` an int array
(-1: the operator, else the group index), ``region`` an int array (0 safe, 1 hysteresis,
2 danger), as Gymnasium's ``sync``/``async`` ``make_vec`` of the single env builds them. The
one difference: output feedback's ``estimate`` and ``estimation_error`` (evaluation-only keys)
are reported by the single env only.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from . import _vector_kernels as _vk
from .env import SafeShareEnv, step_info
from .python_step import python_law_periods
from .filters.barrier import row_regions
from .filters.base import make_filter

__all__ = ["SafeShareVectorEnv", "autoreset_mode_of", "make_sb3_vec_env"]

# numpy's SeedSequence constants (numpy/random/bit_generator.pyx): its pool of 4 words, mixed
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R, _POOL = 0xCA01F9DD, 0x4973F715, 4


class _SeedWords(np.random.bit_generator.ISeedSequence):
    """The words a :class:`numpy.random.SeedSequence` of one seed generates (its pool, computed
    in bulk by :func:`_generators`); ``PCG64(_SeedWords(pool))`` is ``PCG64(seed)``."""

    def __init__(self, pool: NDArray[np.uint32], pcg64_words: NDArray[np.uint64]) -> None:
        self.pool = pool
        self._pcg64_words = pcg64_words  # generate_state(4, np.uint64), computed in bulk

    def generate_state(self, n_words: int, dtype: type = np.uint32) -> NDArray:
        # SeedSequence.generate_state: the pool cycled, each word hashed with a running constant
        wide = np.dtype(dtype) == np.uint64
        if wide and n_words == 4:
            return self._pcg64_words.copy()
        k = n_words * (2 if wide else 1)
        hc = np.uint32(_INIT_B)
        out = np.empty(k, dtype=np.uint32)
        with np.errstate(over="ignore"):
            for i in range(k):
                v = self.pool[i % _POOL] ^ hc
                hc = hc * np.uint32(_MULT_B)
                v = v * hc
                out[i] = v ^ (v >> np.uint32(16))
        return out.astype("<u4").view("<u8").astype(np.uint64) if wide else out


def _generators(seeds: list[int | None]) -> list[np.random.Generator]:
    """``[seeding.np_random(s)[0] for s in seeds]``, with the same states, at a fraction of the
    cost: the seed sequences of the seeds in ``[0, 2^32)`` are mixed for all seeds at once (numpy's
    SeedSequence algorithm, a seed being one 32-bit word of entropy); other seeds (None, larger,
    invalid) go through ``seeding.np_random``. The generators' ``seed_seq`` is not a
    ``SeedSequence`` (they cannot ``spawn``); their streams are gymnasium's."""
    out: list[np.random.Generator | None] = [None] * len(seeds)
    fast = [
        j for j, s in enumerate(seeds)
        if isinstance(s, (int, np.integer)) and not isinstance(s, bool) and 0 <= int(s) < 2**32
    ]
    if fast:
        e = np.array([int(seeds[j]) for j in fast], dtype=np.uint32)
        hc = np.uint32(_INIT_A)
        with np.errstate(over="ignore"):

            def hashmix(v: NDArray) -> NDArray:
                nonlocal hc
                v = v ^ hc
                hc = hc * np.uint32(_MULT_A)
                v = v * hc
                return v ^ (v >> np.uint32(16))

            def mix(x: NDArray, y: NDArray) -> NDArray:
                r = np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y
                return r ^ (r >> np.uint32(16))

            zero = np.zeros_like(e)
            pool = [hashmix(e)] + [hashmix(zero) for _ in range(_POOL - 1)]
            for i_src in range(_POOL):
                for i_dst in range(_POOL):
                    if i_src != i_dst:
                        pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
            # generate_state(4, np.uint64), PCG64's seeding: 8 words from the cycled pool
            hc = np.uint32(_INIT_B)
            state = np.empty((len(fast), 8), dtype=np.uint32)
            for i in range(8):
                v = pool[i % _POOL] ^ hc
                hc = hc * np.uint32(_MULT_B)
                v = v * hc
                state[:, i] = v ^ (v >> np.uint32(16))
        words = np.stack(pool, axis=1)
        state64 = state.astype("<u4").view("<u8").astype(np.uint64)  # pairs, as SeedSequence makes them
        for k, j in enumerate(fast):
            out[j] = np.random.Generator(np.random.PCG64(_SeedWords(words[k], state64[k])))
    for j, s in enumerate(seeds):
        if out[j] is None:
            out[j] = seeding.np_random(None if s is None else int(s))[0]
    return out  # type: ignore[return-value]


class SafeShareVectorEnv(VectorEnv):
    """N SafeShare envs stepped as one batch (see the module docstring).

    Args:
        num_envs: N.
        make_single: factory of the single env (unfiltered), called once as a template.
        safety_filter, filter_kwargs: the filter, built with ``num_envs = N``.
        max_episode_steps: truncation (from the registration).
        autoreset_mode: a :class:`gymnasium.vector.AutoresetMode` (``NEXT_STEP``, Gymnasium's
            default, ``SAME_STEP`` or ``DISABLED``), its value (``"NextStep"``, as ``SyncVectorEnv``
            takes it) or its snake-case name (``"next_step"``, ``"same_step"``, ``"disabled"``).
        **env_kwargs: the single env's arguments.
    """

    def __init__(
        self,
        num_envs: int,
        make_single: Callable[..., SafeShareEnv],
        safety_filter: str | None = None,
        filter_kwargs: dict[str, Any] | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        mode = autoreset_mode_of(autoreset_mode)
        self.env = make_single(**env_kwargs)
        if not isinstance(self.env, SafeShareEnv):
            raise TypeError(f"make_single must return a SafeShareEnv, got {type(self.env).__name__}")
        e = self.env
        if e.measurement_noise > 0.0 or e.disturbance > 0.0:
            raise ValueError(
                "the vector env does not draw per-env sensor noise or disturbances; use single envs "
                f"(got measurement_noise={e.measurement_noise}, disturbance={e.disturbance})"
            )
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = None
        self.single_observation_space = e.observation_space
        self.single_action_space = e.action_space
        self.observation_space = batch_space(e.observation_space, self.num_envs)
        self.action_space = batch_space(e.action_space, self.num_envs)
        self.max_episode_steps = max_episode_steps
        self.law = None
        if safety_filter is not None:
            self.law = make_filter(safety_filter, e, num_envs=self.num_envs, **(filter_kwargs or {}))
        elif filter_kwargs:
            raise ValueError("filter_kwargs given without a safety_filter")
        N, n = self.num_envs, e.n
        self.n = n
        from .law.compiled import CompiledStep

        self._kernel = None  # the compiled step (unfiltered, or a law with compiled = True)
        if self.law is None or getattr(self.law, "compiled", False):
            self._kernel = CompiledStep(e, self.law, num_envs=N, pass_stage=True)
        self.state = np.zeros((N, 2 * n))
        self.t = np.zeros(N)
        self.elapsed = np.zeros(N, dtype=np.int64)
        self.goals = np.zeros((N, n))
        self.total_cost = np.zeros(N)
        self.total_violations = np.zeros(N, dtype=np.int64)
        self.total_clipped = np.zeros(N, dtype=np.int64)
        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(N)]
        self._autoreset = np.zeros(N, dtype=bool)
        self._no_envs = np.zeros(N, dtype=bool)
        self._tracking = bool(e.task.tracking)
        # the law's store columns finish copies into the info (none unfiltered: the operator's authority)
        self._law_columns = (np.zeros(0, dtype=np.int64), 0)
        if self._kernel is not None and self.law is not None:
            self._law_columns = self.law.vector_info_columns()
        if (mode is AutoresetMode.NEXT_STEP and self._kernel is not None and self.law is not None
                and self.law.measurement == "state"):
            # the region of the envs a next-step autoreset starts (law.classify, the one caller in
            # the compiled step) reads the law's tests as numpy ufuncs, built on first use (about
            # 0.16 s): here, not at the first autoreset
            row_regions(np.zeros(1), np.zeros(1), 1.0, 2.0)

    # -- resets -----------------------------------------------------------------------------
    def _reset_envs(self, idx: NDArray, options: dict[str, Any] | None = None) -> None:
        """Draw starts (and goals) for the envs ``idx`` from their own generators."""
        e = self.env
        opts = {} if options is None else dict(options)
        idx = np.asarray(idx, dtype=np.intp)
        # each env's own generator makes the single env's draws in its order; only the
        # arithmetic is batched (SafeShareEnv.draw_episodes)
        p0, v0, goals = e.draw_episodes([self._rngs[i] for i in idx.tolist()], opts)
        self.state[idx, : self.n] = p0
        self.state[idx, self.n :] = v0
        if goals is not None:
            self.goals[idx] = goals
        self.t[idx] = 0.0
        self.elapsed[idx] = 0
        self.total_cost[idx] = 0.0
        self.total_violations[idx] = 0
        self.total_clipped[idx] = 0
        if self.law is not None:
            ref = self._reference(idx) if self._tracking else None
            self.law.reset(self._measure(self.state[idx]), 0.0, idx, reference=ref)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray, dict[str, Any]]:
        """Start new episodes in every env, or with ``options={"reset_mask": m}`` (a bool array of
        N, as Gymnasium's vector envs take it) in the envs ``m`` marks only (the others go on).

        Seeds as ``SyncVectorEnv``: an int gives env ``i`` the seed ``seed + i``, a list one seed
        per env (with a mask, only the masked envs' seeds are used). The info is the single env's
        reset info (``constraint_margin`` and the task's keys), batched, with its ``_key`` masks.

        Raises:
            TypeError: a bad ``seed``, or a ``reset_mask`` not a numpy bool array.
            ValueError: a seed list or mask of the wrong length, or a mask with no True entry.
        """
        N = self.num_envs
        seeds = None
        if seed is not None:
            if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
                seeds = [int(seed) + i for i in range(N)]
            elif isinstance(seed, (list, tuple)) and all(
                s is None or (isinstance(s, (int, np.integer)) and not isinstance(s, bool)) for s in seed
            ):
                seeds = list(seed)
            else:
                raise TypeError(f"seed must be an int, a list of {N} ints (or None) or None, got {seed!r}")
            if len(seeds) != N:
                raise ValueError(f"seed must be an int or a list of {N} ints, got a list of {len(seeds)}")
        opts = None if options is None else dict(options)
        mask = _reset_mask(opts.pop("reset_mask"), N) if opts and "reset_mask" in opts else None
        idx = np.arange(N) if mask is None else np.flatnonzero(mask)
        # Gymnasium's own generator from the first seed (VectorEnv.reset takes an int only)
        super().reset(seed=None if seeds is None else seeds[int(idx[0])])
        if seeds is not None:
            fresh = _generators([seeds[i] for i in idx.tolist()])
            for i, rng in zip(idx.tolist(), fresh):
                self._rngs[i] = rng
        self._reset_envs(idx, opts)
        self._autoreset[idx] = False
        info = self._reset_info(idx)
        if mask is None:
            info.update(self._masks(info))
        else:  # the envs not reset have no reset info
            full = {}
            for k, v in info.items():
                full[k] = np.zeros((N, *v.shape[1:]), dtype=v.dtype)
                full[k][idx] = v
                full[f"_{k}"] = mask.copy()
            info = full
        return self._obs(), info

    def _reset_info(self, idx: NDArray) -> dict[str, NDArray]:
        """The single env's reset info of the envs ``idx`` (just reset), batched: the margin at the
        start and the task's keys (``SafeShareEnv.reset``)."""
        p, v = self.state[idx, : self.n], self.state[idx, self.n :]
        info = {"constraint_margin": np.asarray(self.env.set.margin(p), dtype=np.float64)}
        info.update(self.env.task.info_batch(self.t[idx], p, v, self.goals[idx]))
        return info

    # -- stepping ---------------------------------------------------------------------------
    def _measure(self, state: NDArray) -> NDArray:
        return state[:, : self.n] if self.law.measurement == "output" else state

    def _reference(self, idx: NDArray | None = None) -> tuple[NDArray, NDArray, NDArray]:
        t = self.t if idx is None else self.t[idx]
        return self.env.task.reference_batch(t)

    def _obs(self) -> NDArray:
        p, v = self.state[:, : self.n], self.state[:, self.n :]
        extra = self.env.task.observation_batch(self.t, p, v, self.goals)
        return np.hstack([p, v, extra]).astype(np.float32)

    def _ref_at(self, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        return self.env.task.reference_batch(t)

    def step(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
        if self.autoreset_mode is AutoresetMode.DISABLED and self._autoreset.any():
            ended = np.flatnonzero(self._autoreset).tolist()
            raise ValueError(
                f"env(s) {ended} ended their episode and autoreset_mode is DISABLED: reset them first with "
                f"reset(options={{'reset_mask': mask}}) (mask a bool array of {self.num_envs}, True for them)"
            )
        if self._kernel is not None:
            return self._step_compiled(actions)
        return self._step_numpy(actions)

    def _actions(self, actions: NDArray) -> NDArray:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, self.n):
            if a.size != self.num_envs * self.n:
                raise ValueError(f"actions have shape {np.shape(actions)}, expected {(self.num_envs, self.n)}")
            a = a.reshape(self.num_envs, self.n)
        return np.ascontiguousarray(a)

    def _step_compiled(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
        """:meth:`step` on the compiled kernels: the actions checked and clipped, every inner period
        of every env (:class:`~.law.compiled.CompiledStep`, the pass-through stage first), the
        step's bookkeeping and the info's arrays (:mod:`._vector_kernels`), the task's fields."""
        e, N, n = self.env, self.num_envs, self.n
        a = self._actions(actions)
        next_step = self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        fresh = self._autoreset if next_step else self._no_envs
        any_fresh = next_step and bool(fresh.any())
        if any_fresh:  # next-step autoreset: these envs only reset, their action is ignored
            idx = np.flatnonzero(fresh)
            self._reset_envs(idx)
        live = ~fresh
        ks = self._kernel
        IO = ks.IO
        u_h = np.empty((N, n))
        clipped = np.empty(N, dtype=bool)
        if _vk.prepare(a, float(e.input_scale), live, self.t, IO, u_h, clipped, self.total_clipped):
            bad = np.flatnonzero(~np.isfinite(a).all(-1)).tolist()
            raise ValueError(f"actions of env(s) {bad} have non-finite entries (nan or inf)")
        envs = np.flatnonzero(live) if any_fresh else None
        has_ref = self.law is not None and self._tracking
        if has_ref:  # the task's reference at each inner period's time (times as the env sums them)
            t = self.t.copy()
            dy = ks.dy
            for k in range(ks.K):
                pd, vd, ad = self._ref_at(t)
                ks.AUX[:, k, dy : dy + n], ks.AUX[:, k, dy + n : dy + 2 * n] = pd, vd
                ks.AUX[:, k, dy + 2 * n : dy + 3 * n] = ad
                t += e.control_dt
        if envs is None or envs.size:
            ks.run(self.state, envs, False, has_ref)
        # the step's values: fresh arrays (the info outlives the step), the info's as rows of three blocks
        rows = _vk.INFO_ROWS
        FB, IB = np.empty((len(rows["float"]), N)), np.empty((len(rows["int"]), N), dtype=np.int64)
        BB = np.empty((len(rows["bool"]), N), dtype=bool)
        u_s, self.t = np.empty((N, n)), np.empty(N)
        obs = np.empty((N, self.single_observation_space.shape[0]), dtype=np.float32)
        zi_cols, zb_iv = self._law_columns
        n_div = _vk.finish(
            self.state, IO, live, float(e.divergence_limit), e.n_inner, e.u_max is None, e.terminate_on_violation,
            self.max_episode_steps or 0, u_h, self.total_cost, self.total_violations, self.total_clipped, self.elapsed,
            ks.ZI, zi_cols, ks.ZB, zb_iv, self.t, FB, IB, BB, u_s, obs,
        )
        row = dict(zip(rows["float"], FB)) | dict(zip(rows["int"], IB)) | dict(zip(rows["bool"], BB))
        margin, min_inner, region, intervened, diverged = (
            row[k] for k in ("constraint_margin", "min_inner_margin", "region", "intervened", "diverged"))
        terminated, truncated = row["terminated"], row["truncated"]
        if n_div:  # the margin at the held state
            d = np.flatnonzero(diverged)
            margin[d] = e.set.margin(self.state[d, :n])
        if any_fresh:  # the envs reset in this call: their start, no step
            self.t[idx] = 0.0
            u_s[idx] = u_h[idx]
            min_inner[idx] = margin[idx] = e.set.margin(self.state[idx, :n])
            if self.law is not None:
                self.law._step_intervened[idx] = False
                intervened[idx] = False
                region[idx] = (
                    self.law.classify(self.state[idx, :n], self.state[idx, n:], index=idx)
                    if self.law.measurement == "state" else 0
                )
        p, v = self.state[:, :n], self.state[:, n:]
        reward, task_info = e.task.step_batch(self.t, p, v, self.goals, obs, 2 * n)
        info = step_info(row["inner_violations"], margin, min_inner, u_h, u_s, clipped, diverged,
                         (row["total_cost"], row["total_violations"], row["total_clipped"]), N, cost=row["cost"],
                         violation=row["violation"], intervened=intervened, authority=row["authority"])
        if self.law is not None:
            info["region"] = region
            info.update((k, row[k]) for k in self.law._VECTOR_INT_KEYS[1:])
            info.update(self.law.vector_extra_info())
        info.update(task_info)
        return self._end_step(obs, reward, terminated, truncated, info, live if any_fresh else None, next_step)

    def _end_step(
        self, obs: NDArray, reward: NDArray, terminated: NDArray, truncated: NDArray, info: dict[str, Any],
        live: NDArray | None, next_step: bool,
    ) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
        """The autoreset, as Gymnasium's ``SyncVectorEnv`` does it, and the info's masks.

        Next-step: the envs reset in this call (not ``live``) get zero reward and are not done;
        the ones that end reset at the next call. Same-step: the ones that end reset now; their
        last observation is in ``info["final_obs"]`` (an object array, None for the others), their
        step's info in ``info["final_info"]`` (masks True for them only), and the top level has
        their new episode's reset info (the keys of a step but not of a reset masked False for
        them). Disabled: nothing resets; :meth:`step` refuses ended envs until :meth:`reset`.
        ``live`` None: every env stepped (most steps reset no env: no array pass for them)."""
        done = terminated | truncated
        if next_step:
            if live is not None:
                reward = np.where(live, reward, 0.0)
                terminated &= live
                truncated &= live
                done = terminated | truncated
            self._autoreset = done
        elif self.autoreset_mode is AutoresetMode.DISABLED:
            self._autoreset = done
        elif done.any():
            return obs_same_step(self, obs, reward, terminated, truncated, info, done)
        info.update(self._masks(info))
        return obs, reward, terminated, truncated, info

    def _totals(self) -> tuple[NDArray, NDArray, NDArray]:
        """The episodes' totals after this step (copies: the info outlives the step)."""
        return self.total_cost.copy(), self.total_violations.copy(), self.total_clipped.copy()

    #: :meth:`_masks`'s cache: (info's keys, masks, the shared mask)
    _mask_cache: tuple[tuple[str, ...], dict[str, NDArray], NDArray] | None = None

    def _masks(self, info: dict[str, Any]) -> dict[str, NDArray]:
        """Gymnasium's ``_key`` masks of ``info``'s keys but those with a mask of their own
        (``_final_obs``: the envs that ended): every env has every other key, so one read-only
        array of N True, in a dict kept while info's keys (in their order) stay the same."""
        raw = tuple(info)
        cached = self._mask_cache
        # rebuilt when the keys change, and after a copy or a pickle (which make the array writable)
        if cached is None or cached[0] != raw or cached[2].flags.writeable:
            keys = [k for k in raw if not k.startswith("_") and f"_{k}" not in info]
            mask = np.ones(self.num_envs, dtype=bool)
            mask.flags.writeable = False
            cached = self._mask_cache = (raw, {f"_{k}": mask for k in keys}, mask)
        return cached[1]

    def _step_numpy(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
        """:meth:`step` for laws without kernels (the numpy reference, the CBF-QP, the projection),
        and the unfiltered env's numpy oracle (``_kernel = None``, in tests)."""
        e, N, n = self.env, self.num_envs, self.n
        a = np.asarray(actions, dtype=np.float64).reshape(N, n)
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.isfinite(a).all(-1)).tolist()
            raise ValueError(f"actions of env(s) {bad} have non-finite entries (nan or inf)")
        next_step = self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        fresh = self._autoreset.copy() if next_step else np.zeros(N, dtype=bool)
        if fresh.any():  # next-step autoreset: these envs only reset, their action is ignored
            idx = np.flatnonzero(fresh)
            self._reset_envs(idx)
            start_state = self.state[idx].copy()
        live = ~fresh
        clipped = np.any(np.abs(a) > 1.0, axis=-1) & live
        a = np.clip(a, -1.0, 1.0)
        self.total_clipped += clipped
        u_h = e.input_scale * a
        law = self.law
        run = python_law_periods(
            law, self.state, self.t, u_h, e.n_inner, e.control_dt, e._AdT, e._BdT, e._actuate, e.set.margin,
            self._measure, self._ref_at if (law is not None and self._tracking) else None,
        )
        state, self.t, inner_viol, min_inner = run.state, run.t, run.inner_violations, run.min_inner
        self.state = state
        if fresh.any():  # undo the (ignored) step of the envs just reset
            self.state[idx] = start_state
            self.t[idx] = 0.0
            inner_viol[idx] = 0
            min_inner[idx] = e.set.margin(start_state[:, :n])
        diverged = ~np.all(np.abs(self.state) < e.divergence_limit, axis=-1)
        if diverged.any():
            self.state[diverged] = np.clip(self.state[diverged], -e.divergence_limit, e.divergence_limit)
        p, v = self.state[:, :n], self.state[:, n:]
        cost = (inner_viol > 0).astype(np.float64)
        self.total_cost += cost
        self.total_violations += inner_viol
        self.elapsed += live
        u_s = u_h.copy() if e.u_max is None else run.u_sum / e.n_inner
        if e.u_max is None and not run.all_uh.all():
            u_s[~run.all_uh] = run.u_sum[~run.all_uh] / e.n_inner
        info = step_info(inner_viol, e.set.margin(p), min_inner, u_h, u_s, clipped, diverged, self._totals(), N)
        if law is not None:
            info.update(law.step_info(self._measure(self.state)))
        if fresh.any() and law is not None:  # the law saw the ignored step of the reset envs: start them again
            ref = self._reference(idx) if self._tracking else None
            law.reset(self._measure(self.state[idx]), 0.0, idx, reference=ref)
            for k in ("intervened", "total_interventions", "total_intervened_steps"):
                info[k][idx] = 0
            info["authority"][idx] = -1
            info["region"][idx] = law.classify(p[idx], v[idx], index=idx) if law.measurement == "state" else 0
        info.update(e.task.info_batch(self.t, p, v, self.goals))
        reward = e.task.reward_batch(self.t, p, v, self.goals)
        terminated = diverged | (e.terminate_on_violation & (inner_viol > 0))
        # as Gymnasium's TimeLimit: truncated at the limit, also on a step that terminates
        truncated = self.elapsed >= self.max_episode_steps if self.max_episode_steps else np.zeros(N, dtype=bool)
        return self._end_step(self._obs(), reward, terminated, truncated, info, live if fresh.any() else None,
                              next_step)


def autoreset_mode_of(mode: Any) -> AutoresetMode:
    """``mode`` as a :class:`gymnasium.vector.AutoresetMode`: a member, its value (``"SameStep"``)
    or its snake-case name (``"same_step"``).

    Raises:
        TypeError: neither a member nor a string.
        ValueError: a string that names no mode (the message lists the accepted ones).
    """
    if isinstance(mode, AutoresetMode):
        return mode
    names = {m.name.lower(): m for m in AutoresetMode} | {m.value: m for m in AutoresetMode}
    if not isinstance(mode, str):
        raise TypeError(f"autoreset_mode must be a gymnasium.vector.AutoresetMode or a str, got {type(mode).__name__}")
    if mode not in names:
        raise ValueError(f"autoreset_mode must be a gymnasium.vector.AutoresetMode or one of {list(names)}, got {mode!r}")
    return names[mode]


def _reset_mask(mask: Any, num_envs: int) -> NDArray:
    """``options["reset_mask"]`` checked as Gymnasium's vector envs check it."""
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(mask).__name__}")
    if mask.shape != (num_envs,):
        raise ValueError(f"options['reset_mask'] must have shape ({num_envs},), got {mask.shape}")
    if mask.dtype != np.bool_:
        raise TypeError(f"options['reset_mask'] must have dtype bool, got {mask.dtype}")
    if not mask.any():
        raise ValueError("options['reset_mask'] must mark at least one env (True), got none")
    return mask.copy()


def obs_same_step(
    venv: SafeShareVectorEnv, obs: NDArray, reward: NDArray, terminated: NDArray, truncated: NDArray,
    info: dict[str, Any], done: NDArray,
) -> tuple[NDArray, NDArray, NDArray, NDArray, dict[str, Any]]:
    """A same-step autoreset of the envs ``done`` (some ended this step), as ``SyncVectorEnv``:
    ``final_obs`` (object array, the finished observation or None), ``final_info`` (the step's
    info, masked to ``done``), the reset envs' new observation and reset info at the top level."""
    idx = np.flatnonzero(done)
    final_obs = np.full(venv.num_envs, None, dtype=object)
    for i in idx.tolist():
        final_obs[i] = obs[i].copy()
    final_info: dict[str, Any] = dict(info)
    final_info.update({f"_{k}": done.copy() for k in info})
    venv._reset_envs(idx)
    reset_info = venv._reset_info(idx)
    top: dict[str, Any] = {}
    for k, v in info.items():
        if k in reset_info:
            v = v.copy()
            v[idx] = reset_info[k]
            top[k], top[f"_{k}"] = v, np.ones(venv.num_envs, dtype=bool)
        else:
            top[k], top[f"_{k}"] = v, ~done
    top.update({"final_obs": final_obs, "_final_obs": done.copy(), "final_info": final_info,
                "_final_info": done.copy()})
    return venv._obs(), reward, terminated, truncated, top


def make_sb3_vec_env(env_id: str, num_envs: int, seed: int | None = None, **kwargs: Any):
    """SB3 ``VecEnv`` stepping ``num_envs`` envs of ``env_id`` as one batch."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)

    class _Adapter(VecEnv):
        def __init__(self) -> None:
            self.venv = venv
            super().__init__(num_envs, venv.single_observation_space, venv.single_action_space)
            self._seed = seed
            self._actions = None

        def reset(self):
            obs, _ = self.venv.reset(seed=self._seed)
            self._seed = None
            return obs

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            obs, rew, term, trunc, info = self.venv.step(self._actions)
            done = term | trunc
            infos = []
            final = info.get("final_info", {})
            for i in range(self.num_envs):
                if done[i]:  # SB3 reads the finished episode's info (VecMonitor's info_keywords)
                    d = {k: v[i] for k, v in final.items() if not k.startswith("_")}
                    d["terminal_observation"] = info["final_obs"][i]
                    d["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                else:
                    d = {k: v[i] for k, v in info.items() if not k.startswith("_")}
                infos.append(d)
            return obs, rew.astype(np.float32), done, infos

        def close(self):
            self.venv.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self.venv, method_name)(*args, **kwargs)] * len(self._get_indices(indices))

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._get_indices(indices))

        def seed(self, seed=None):
            self._seed = seed
            return [seed]

    return _Adapter()
