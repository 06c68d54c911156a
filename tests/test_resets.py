"""Vectorised resets (issue 11): every env's generator makes the single env's draws, exactly.

Three checks:

- the single env's starts, goals and generator states equal numbers recorded from the code
  before the batched resets (``tests/data/reset_golden.json``: Box-v0, Reach-v0, Obstacle-v0, with
  and without reset options, three resets per seed);
- the batched draws equal a straightforward reference (the one-env loops of that code, kept
  below) on sets, margins and tasks chosen to take the rare branches: blocks with no accepted
  candidate, near-wall goals that fail all 100 tries, obstacles, ``n = 3``;
- the vector env equals N single envs draw for draw: starts, goals and the generators' states
  after ``reset(seed=...)``, after autoresets and with reset options.
"""

import json
import pathlib
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding

from safeshare_env import SafeShareEnv
from safeshare_env.sets import AdmissibleSet, box_17, random_polytope, set_18
from safeshare_env.tasks import CircleTracking, GoalReaching

GOLDEN = pathlib.Path(__file__).parent / "data" / "reset_golden.json"


# -- the reference: the one-env draws as they were before the batched resets ----------------------
def ref_sample_interior(A: AdmissibleSet, rng, margin, low, high, max_tries=10_000):
    for _ in range(max_tries // 100):
        cand = rng.uniform(low, high, size=(100, A.n))
        ok = np.flatnonzero(A.margin(cand) >= margin)
        if ok.size:
            return cand[ok[0]]
    raise ValueError("no point")


def ref_draw_goal(task: GoalReaching, rng):
    lo, hi = task.goal_region
    goal = ref_sample_interior(task.set, rng, task.goal_margin, lo, hi)
    if rng.random() < task.near_wall_prob:
        rows = task.set.outer
        j = int(rng.integers(rows.m))
        s, t = rows.S[j], rows.T[j]
        for _ in range(100):
            base = ref_sample_interior(task.set, rng, task.goal_margin, lo, hi)
            cand = base - (s @ base + t) * s - rng.uniform(task.goal_margin, task.near_wall_band) * s
            if np.all(cand >= lo) and np.all(cand <= hi) and task.set.margin(cand) >= task.goal_margin:
                return cand
    return goal


def ref_reset(env: SafeShareEnv, rng, options: dict[str, Any]):
    """``(p0, v0, goal)`` of one env's reset, the code before the batched resets."""
    n = env.n
    if "p0" in options:
        p0, v0 = np.asarray(options["p0"], dtype=np.float64), np.zeros(n)
    elif isinstance(env.task, CircleTracking):
        pd, vd, _ = env.task.reference(0.0)
        sn = env.task.start_noise
        p0, v0 = pd + rng.uniform(-sn, sn, size=2), vd
    else:
        lo, hi = env.start_region
        p0, v0 = ref_sample_interior(env.set, rng, env.start_margin, lo, hi), np.zeros(n)
    if "v0" in options:
        v0 = np.asarray(options["v0"], dtype=np.float64)
    goal = None
    if isinstance(env.task, GoalReaching):
        goal = np.asarray(options["goal"], dtype=np.float64) if "goal" in options else ref_draw_goal(env.task, rng)
    return p0, v0, goal


def _hex(a) -> list[str]:
    return [float(x).hex() for x in np.ravel(a)]


def _state(rng: np.random.Generator) -> list:
    st = rng.bit_generator.state
    return [str(st["state"]["state"]), str(st["state"]["inc"]), int(st["has_uint32"]), int(st["uinteger"])]


# -- the single env against the recorded numbers ----------------------------------------------------
def test_single_env_resets_equal_the_recorded_draws():
    golden = json.loads(GOLDEN.read_text())
    assert len(golden) == 15
    for key, case in golden.items():
        env_id, _ = key.split("|")
        env = gym.make(env_id).unwrapped
        for seed, chain in enumerate(case["seeds"]):
            for k, rec in enumerate(chain):  # a seeded reset, then two more on the same stream
                env.reset(seed=seed if k == 0 else None, options=case["options"])
                goal = env.goal
                got = {
                    "p0": _hex(env.state[: env.n]),
                    "v0": _hex(env.state[env.n :]),
                    "goal": None if goal is None else _hex(goal),
                    "rng": _state(env.np_random),
                }
                assert got == rec, (key, seed, k)


# -- the batched draws against the reference --------------------------------------------------------
def _envs() -> dict[str, SafeShareEnv]:
    S, T, obs = set_18()
    S3, T3 = random_polytope(np.random.default_rng(7), 3, 6)
    return {
        "box": gym.make("safeshare/Box-v0").unwrapped,
        "obstacle": gym.make("safeshare/Obstacle-v0").unwrapped,
        # ~1% of candidates accepted: a third of the blocks hold none (the carried draws)
        "rare": SafeShareEnv(
            start_region=(np.array([-10.0, -10.0]), np.array([10.0, 10.0])),
            start_margin=2.0,
            task=GoalReaching(goal_region=(np.array([-10.0, -10.0]), np.array([10.0, 10.0])), goal_margin=2.0,
                              near_wall_band=2.3, near_wall_prob=0.7),
        ),
        # near-wall goals outside the goal box: every one of the 100 tries fails
        "fallback": SafeShareEnv(task=GoalReaching(goal_region=(np.array([0.0, 0.0]), np.array([0.5, 0.5])),
                                                   near_wall_prob=1.0)),
        # a non-convex set, goals around the obstacle
        "set18": SafeShareEnv(S=S, T=T, obstacles=obs, start_region=(np.array([1.5, 0.5]), np.array([4.5, 3.0])),
                              start_margin=0.2, task=GoalReaching(near_wall_prob=0.8)),
        # n = 3, slanted faces (near-wall goals: s @ base not exact)
        "poly3": SafeShareEnv(M=np.eye(3), K=np.zeros((3, 3)), G=np.eye(3), S=S3, T=T3, start_margin=0.2,
                              task=GoalReaching(near_wall_prob=0.9, near_wall_band=0.5)),
    }


OPTIONS = [{}, {"p0": None}, {"v0": None}, {"goal": None}, {"p0": None, "v0": None, "goal": None}]


def _options(env: SafeShareEnv, template: dict) -> dict:
    n = env.n
    out = {}
    if "p0" in template:
        lo, hi = env.start_region
        out["p0"] = env.set.sample_interior(np.random.default_rng(99), 0.0, lo, hi).tolist()
    if "v0" in template:
        out["v0"] = [0.1 * (k + 1) for k in range(n)]
    if "goal" in template and isinstance(env.task, GoalReaching):
        out["goal"] = env.task.goal_region[0].tolist()
    return out


@pytest.mark.parametrize("name", ["box", "obstacle", "rare", "fallback", "set18", "poly3"])
@pytest.mark.parametrize("opt", range(len(OPTIONS)))
def test_batched_draws_equal_the_reference(name, opt):
    env = _envs()[name]
    options = _options(env, OPTIONS[opt])
    N = 40
    rngs = [np.random.default_rng(1000 + i) for i in range(N)]
    refs = [np.random.default_rng(1000 + i) for i in range(N)]
    for _ in range(2):  # two resets on the same streams
        p0, v0, goals = env.draw_episodes(rngs, options)
        for i in range(N):
            rp, rv, rg = ref_reset(env, refs[i], options)
            np.testing.assert_array_equal(p0[i], rp)
            np.testing.assert_array_equal(v0[i], rv)
            if rg is None:
                assert goals is None
            else:
                np.testing.assert_array_equal(goals[i], rg)
            assert rngs[i].bit_generator.state == refs[i].bit_generator.state, (name, i)
    # and the one-env calls are the batched ones with N = 1
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    p0, v0 = env.draw_start(r1, options)
    rp, rv, _ = ref_reset(env, r2, {k: v for k, v in options.items() if k != "goal"} | {"goal": [0.0] * env.n})
    np.testing.assert_array_equal(p0, rp)
    np.testing.assert_array_equal(v0, rv)
    assert r1.bit_generator.state == r2.bit_generator.state


def test_undecided_candidates_take_the_single_env_call(monkeypatch):
    """With an infinite rounding bound every screened candidate is undecided: the exact
    per-env calls (the whole block, the near-wall point's margin) decide, with the same draws."""
    monkeypatch.setattr(AdmissibleSet, "_tolerance_of", lambda self, lo, hi: np.inf)
    for name in ("box", "set18", "poly3"):
        env = _envs()[name]
        rngs = [np.random.default_rng(i) for i in range(30)]
        refs = [np.random.default_rng(i) for i in range(30)]
        p0, _, goals = env.draw_episodes(rngs, {})
        for i in range(30):
            rp, _, rg = ref_reset(env, refs[i], {})
            np.testing.assert_array_equal(p0[i], rp)
            np.testing.assert_array_equal(goals[i], rg)
            assert rngs[i].bit_generator.state == refs[i].bit_generator.state


def test_candidates_at_the_margin_are_decided_as_margin_decides():
    A = AdmissibleSet(*box_17())
    lo, hi = np.array([-1.0, -0.5]), np.array([3.0, 4.0])
    U = np.random.default_rng(3).random((6, 200))
    cand = lo + (hi - lo) * U.reshape(6, 100, 2)
    for i in range(6):
        for k in (0, 3, 50):  # thresholds exactly at a candidate's margin
            t = float(A.margin(cand[i, k : k + 2])[0])
            first, points = A._first_inside(U, lo, hi - lo, t, A._box(lo, hi)[2])
            for j in range(6):
                ok = np.flatnonzero(A.margin(cand[j]) >= t)
                assert first[j] == (ok[0] if ok.size else -1)
                if ok.size:  # the candidate itself, formed as numpy forms it (the same bits)
                    assert points[j].tobytes() == cand[j, ok[0]].tobytes()


def test_margin_bounds_hold():
    rng = np.random.default_rng(0)
    S, T, obs = set_18()
    sets = [AdmissibleSet(*box_17()), AdmissibleSet(S, T, obs)]
    sets += [AdmissibleSet(*random_polytope(rng, n, m)) for n, m in ((3, 5), (4, 7), (2, 6))]
    for A in sets:
        lo, hi = -5.0 * np.ones(A.n), 5.0 * np.ones(A.n)
        p = rng.uniform(lo, hi, size=(2000, 8, A.n))
        m, tol = A.margin_bounds(p, lo, hi)
        assert 0.0 < tol < 1e-12
        assert np.max(np.abs(m - A.margin(p))) <= tol


def test_sampler_errors_and_head_shape():
    A = AdmissibleSet(*box_17())
    with pytest.raises(ValueError, match="found no start point with margin >= 9"):
        A.sample_interior(np.random.default_rng(0), 9.0, np.array([-1.0, -0.5]), np.array([3.0, 4.0]))
    with pytest.raises(ValueError, match="head must be"):
        A.sample_interior_batch([np.random.default_rng(0)], 0.1, head=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="must be finite"):
        A.sample_interior_batch([np.random.default_rng(0)], 0.1, np.array([-np.inf, 0.0]), np.array([1.0, 1.0]))


# -- the vector env against N single envs -----------------------------------------------------------
@pytest.mark.parametrize("env_id", ["safeshare/Box-v0", "safeshare/Reach-v0", "safeshare/Obstacle-v0"])
def test_vector_resets_equal_single_envs_draw_for_draw(env_id):
    N = 16
    venv = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", safety_filter="state")
    u = venv.unwrapped
    singles = [gym.make(env_id).unwrapped for _ in range(N)]

    def same(opts=None):
        for i, e in enumerate(singles):
            np.testing.assert_array_equal(u.state[i], e.state)
            if hasattr(e.task, "goal"):
                np.testing.assert_array_equal(u.goals[i], e.goal)
            assert u._rngs[i].bit_generator.state == e.np_random.bit_generator.state, i

    venv.reset(seed=3)
    for i, e in enumerate(singles):
        e.reset(seed=3 + i)
    same()
    for _ in range(3):  # autoresets of all and of some envs
        idx = np.array([0, 2, 5, 11, 15]) if _ % 2 else np.arange(N)
        u._reset_envs(idx)
        for i in idx:
            singles[i].reset()
        same()
    opts = {"v0": [0.2, -0.1]}
    venv.reset(options=opts)
    for e in singles:
        e.reset(options=opts)
    same()
    seeds = [int(s) for s in np.random.default_rng(1).integers(0, 2**31, size=N)]
    venv.reset(seed=seeds)
    for e, s in zip(singles, seeds):
        e.reset(seed=s)
    same()


def test_vector_reset_keeps_the_option_errors():
    venv = gym.make_vec("safeshare/Box-v0", num_envs=3, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="outside P_a"):
        venv.reset(seed=0, options={"p0": [-2.0, 0.0]})
    with pytest.raises(ValueError, match="unknown reset option"):
        venv.reset(seed=0, options={"q0": [0.0, 0.0]})
    with pytest.raises(ValueError, match=r"options\['goal'\] must be a finite"):
        venv.reset(seed=0, options={"goal": [np.nan, 0.0]})
    obs, _ = venv.reset(seed=0, options={"p0": [0.5, 1.0], "goal": [1.0, 2.0]})
    np.testing.assert_array_equal(obs[:, [0, 1, 4, 5]], np.tile(np.float32([0.5, 1.0, 1.0, 2.0]), (3, 1)))


def test_generators_from_seeds_equal_gymnasiums():
    from safeshare_env.vector import _generators

    seeds = [0, 1, 7, 12345, 2**31 - 1, 2**40 + 3, None]
    for s, rng in zip(seeds[:-1], _generators(seeds[:-1])):
        ref = seeding.np_random(s)[0]
        assert rng.bit_generator.state == ref.bit_generator.state
        np.testing.assert_array_equal(rng.random(5), ref.random(5))
    assert len(_generators([None, None])) == 2


def test_stacked_dot_products_round_as_one_env_dot():
    """The near-wall goal's ``s @ base``, batched as ``(N, 1, n) @ (N, n, 1)``, is numpy's dot of
    each pair (a plain sum of products is not: BLAS rounds differently)."""
    rng = np.random.default_rng(0)
    for n in (2, 3, 6):
        b, s = rng.normal(size=(3000, n)), rng.normal(size=(3000, n))
        d = (b[:, None, :] @ s[:, :, None])[:, 0, 0]
        np.testing.assert_array_equal(d, [s[i] @ b[i] for i in range(len(b))])
