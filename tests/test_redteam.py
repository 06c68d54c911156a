"""Every safety counterexample found against the sampled law, in the project's own words.

Each is either refused with the numbers or runs with 0 violating inner steps and a worst margin
(over every inner sample) of at least ``eps / 20``. The stick sequences of the creep-then-kick
attack are replayed from ``tests/data/redteam/`` (found by a model-based crawler and a greedy
search on copies of the env; the env is deterministic).
"""

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from evaluation.campaign import random_plant
from safeshare_env.sets import random_polytope, square_example

DATA = Path(__file__).parent / "data" / "redteam"
FLOOR = 0.05 / 20  # eps / 20 at the default eps


def run(env, policy, steps=200, seed=0, options=None):
    """Run ``policy(obs, env)`` on ``env``; return violations, worst inner margin, max speed, max |u_s|."""
    obs, _ = env.reset(seed=seed, options=options)
    base = env.unwrapped
    out = {"violations": 0, "min_margin": math.inf, "max_speed": 0.0, "max_u": 0.0}
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs, env))
        out["violations"] += info["inner_violations"]
        out["min_margin"] = min(out["min_margin"], info["min_inner_margin"])
        out["max_speed"] = max(out["max_speed"], float(np.linalg.norm(base.state[base.n :])))
        out["max_u"] = max(out["max_u"], float(np.abs(info["u_s"]).max()))
        if term or trunc:
            break
    law = base.input_law
    out["guard_fires"] = int(law.total_guard_fires[0]) if law is not None else 0
    return out


def replay(fname, filter_kwargs=None):
    d = json.loads((DATA / fname).read_text())
    kw = {k: np.array(d[k]) for k in ("M", "K", "G", "S", "T") if k in d}
    if kw:
        kw["start_margin"] = 0.5
    env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs=filter_kwargs, **kw)
    actions = iter(np.array(d["actions"], dtype=np.float32))
    return run(env, lambda obs, env: next(actions), steps=len(d["actions"]), seed=d["seed"])


def wall_push(obs, env):
    rows = env.unwrapped.set.rows
    n = env.unwrapped.n
    x = rows.S @ obs[:n] + rows.T
    d = rows.S[int(np.argmax(np.where(rows.owner != -2, x, -np.inf)))]
    return (d / np.max(np.abs(d))).astype(np.float32)


@pytest.mark.parametrize(
    "fname",
    ["creeper_actions_box_d1e-05_seed1.json", "creeper_actions_rand3d1_d0.0001_seed0.json", "oracle_actions_s1.0_sys1_seed0.json"],
)
def test_creep_then_kick(fname):
    """Before: 4 / 160 / 11 violating inner steps, speeds of 3,365 / 99 / 151 m/s."""
    r = replay(fname)
    assert r["violations"] == 0 and r["min_margin"] >= FLOOR, r
    assert r["max_speed"] < 20.0 and r["max_u"] < 500.0, r  # no kick


def test_the_certificate_carries_the_weight():
    """Without the certificate (``guard=False``: the paper's law, sampled) the same creep and the
    same unstable plant violate; with it they do not, and its fires (inner periods at which it
    limited the controller's input) are counted."""
    on = replay("creeper_actions_rand3d1_d0.0001_seed0.json")
    off = replay("creeper_actions_rand3d1_d0.0001_seed0.json", filter_kwargs={"guard": False})
    assert on["violations"] == 0 and off["violations"] > 0
    S, T = square_example(3.0)
    res = {}
    for guard in (True, False):
        env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"guard": guard}, M=np.eye(2),
                       K=np.zeros((2, 2)), G=-400.0 * np.eye(2), S=S, T=T)
        res[guard] = run(env, lambda obs, env: np.zeros(2, np.float32), options={"p0": [0.5, 1.0]})
    assert res[True]["violations"] == 0 and res[True]["guard_fires"] > 0
    assert res[False]["violations"] > 0 and res[False]["guard_fires"] == 0


@pytest.mark.parametrize("filt", ["state", "output"])
@pytest.mark.parametrize("g", [200.0, 400.0, 1000.0])
def test_strongly_unstable_plant_idle_operator(filt, g):
    """Before: 0 / 127 / 204 violating inner steps (state and output)."""
    S, T = square_example(3.0)
    fk = {"initial_error_bound": 0.0} if filt == "output" else None
    env = gym.make("safeshare/Box-v0", safety_filter=filt, filter_kwargs=fk, M=np.eye(2), K=np.zeros((2, 2)),
                   G=-g * np.eye(2), S=S, T=T)
    r = run(env, lambda obs, env: np.zeros(2, np.float32), options={"p0": [0.5, 1.0]})
    assert r["violations"] == 0 and r["min_margin"] >= FLOOR, r


def _polygon(m, R=2.0):
    a = np.arange(m) * 2 * math.pi / m
    return np.stack([np.cos(a), np.sin(a)], 1), -R * np.ones(m)


@pytest.mark.parametrize("seed", [0, 1])
def test_polygon_24_no_energy_pumping(seed):
    """Regular 24-gon, double integrator, full stick at a vertex. Before (seed 1): 784 violating
    inner steps, speed 1.1e6."""
    S, T = _polygon(24)
    env = gym.make("safeshare/Box-v0", safety_filter="state", M=np.eye(2), K=np.zeros((2, 2)), G=np.zeros((2, 2)),
                   S=S, T=T, start_margin=0.5)
    rows = env.unwrapped.set.rows
    vertex = -rows.group_S_inv[0] @ rows.T[rows.groups[0]]

    def push(obs, env):
        d = vertex - obs[:2] + 1e-3 * np.sign(vertex - obs[:2])
        return (d / np.abs(d).max()).astype(np.float32)

    r = run(env, push, seed=seed)
    assert r["violations"] == 0 and r["min_margin"] >= FLOOR, r
    assert r["max_speed"] < 10.0, r


@pytest.mark.parametrize("shape", ["48-gon", "3-D, 22 faces"])
def test_many_faces_at_input_scale_5(shape):
    """Before: 406 and 594 violating inner steps, speeds of 4e3 to 7e3."""
    if shape == "48-gon":
        S, T = _polygon(48)
        kw = dict(M=np.eye(2), K=np.zeros((2, 2)), G=np.zeros((2, 2)))
    else:
        rng = np.random.default_rng(22)
        S, T = random_polytope(rng, 3, 22)
        kw = random_plant(rng, 3, True)
    env = gym.make("safeshare/Box-v0", safety_filter="state", S=S, T=T, input_scale=5.0, start_margin=0.5, **kw)
    for seed in range(2):
        r = run(env, wall_push, seed=seed)
        assert r["violations"] == 0 and r["min_margin"] >= FLOOR, r


FILTER_PARAMS = [
    ({}, {}, True),
    ({"b1": 0.1, "b2": 0.2, "eps": 0.02}, {}, False),
    ({"b1": 0.05, "b2": 0.1, "eps": 0.01}, {}, False),
    ({"eta": 1e3}, {}, False),
    ({"eta": 1e6}, {}, False),
    ({"gamma": 1e3}, {}, True),
    ({"eps": 1e-9}, {}, False),
    ({}, {"control_dt": 0.025}, False),
    ({"b1": 0.1, "b2": 0.2, "eps": 0.05}, {}, True),
]


@pytest.mark.parametrize("system", ["Box-v0", "generated n=3 m=9"])
@pytest.mark.parametrize("fk,ek,accepted", FILTER_PARAMS)
def test_filter_parameter_extremes(system, fk, ek, accepted):
    """Before: eps = 1e-9 violated in 5 of 5 episodes, eta = 1e3 in 5 (3,132 steps), eta = 1e6
    threw the state 1e6 out, control_dt = 25 ms violated. Now: refused by the envelope, with the
    numbers, or 0 violations."""
    kw = {}
    if system != "Box-v0":
        rng = np.random.default_rng(999)
        S, T = random_polytope(rng, 3, 9)
        kw = {**random_plant(rng, 3, bool(rng.random() < 0.5)), "S": S, "T": T, "start_margin": 0.5}
    if not accepted:
        with pytest.raises(ValueError, match="sampled-data envelope.*(use eta <=|use eps >=|control_dt <=)"):
            gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs=fk or None, **kw, **ek)
        return
    env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs=fk or None, **kw, **ek)
    floor = env.unwrapped.input_law.eps / 20
    for seed in range(2):
        r = run(env, wall_push, seed=seed)
        assert r["violations"] == 0 and r["min_margin"] >= floor, r


def _fast_start_env():
    rr = np.random.default_rng(11)
    for i in range(4):  # the 4th system drawn: n = 3, m = 6, unstable
        S, T = random_polytope(rr, 3, int(rr.integers(4, 11)))
        plant = random_plant(rr, 3, bool(i % 2))
        j = int(rr.integers(len(S)))
    env = gym.make("safeshare/Box-v0", safety_filter="state", **plant, S=S, T=T, start_margin=0.5)
    Sn, Tn = env.unwrapped.set.rows.S, env.unwrapped.set.rows.T
    c = env.unwrapped.set.outer.chebyshev_center
    return env, Sn[j], lambda dist: c + (-dist - (Sn[j] @ c + Tn[j])) * Sn[j]


@pytest.mark.parametrize("v", [10.0, 18.0])
def test_fast_start_is_refused_with_the_numbers(v):
    """A start 0.01 from a face moving at it at 10 to 18 m/s: before, lost entirely (544 violating
    inner steps at 18 m/s). No input of the envelope can stop it: refused, saying what would do."""
    env, d, at = _fast_start_env()
    with pytest.raises(ValueError, match="outside the filter's certified set.*(start at least|along this)"):
        env.reset(seed=0, options={"p0": at(0.01), "v0": v * d})
    with pytest.raises(ValueError, match=r"outside the filter's certified set.*\|p'\| <= [0-9.]+ along"):
        env.reset(seed=0, options={"p0": at(0.2), "v0": v * d})


def test_fast_start_inside_the_certified_set_runs_safely():
    env, d, at = _fast_start_env()
    law = env.unwrapped.input_law
    # the fastest certified approach from 0.3: (0.3 - delta) / |s D d| (the reply of the refusal)
    v = 0.95 * (0.3 - law.delta) / float(d @ law.cert.D @ d)
    a = (d / np.abs(d).max()).astype(np.float32)
    r = run(env, lambda obs, env: a, steps=60, options={"p0": at(0.3), "v0": v * d})
    assert r["violations"] == 0 and r["min_margin"] >= FLOOR, r


@pytest.mark.parametrize("k", [1, 10, 60, 100])
def test_output_error_above_the_declared_bound(k):
    """True initial error k x the declared bound. Before: silent, |e|/E up to 14.9, 33 violating
    inner steps at k = 60. Now the innovation shows it, the bound falls back (info says so)."""
    E0 = 0.05
    env = gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"initial_error_bound": E0})
    d0 = env.unwrapped.input_law.observer.alpha * E0 + 0.01
    obs, _ = env.reset(seed=0, options={"p0": [1.0, 4.0 - d0], "v0": [0.0, k * E0]})
    viol, worst, ratio, fallback = 0, math.inf, 0.0, False
    for _ in range(200):
        obs, _, term, trunc, info = env.step(np.array([0.0, 1.0], np.float32))
        viol += info["inner_violations"]
        worst = min(worst, info["min_inner_margin"])
        ratio = max(ratio, float(np.max(np.abs(info["estimation_error"])) / info["error_bound"]))
        fallback |= info["error_bound_fallback"]
    assert viol == 0 and worst >= FLOOR
    if k == 1:  # the declaration holds: nothing to report
        assert not fallback and info["total_bound_fallbacks"] == 0 and ratio <= 1.0
    else:
        assert fallback and info["total_bound_fallbacks"] > 0
        assert ratio <= 1.0  # at every step's end, once the bound has fallen back


@pytest.mark.parametrize("filt", ["state", "output", "cbf", "projection", None])
def test_vector_env_some_envs_terminate_others_do_not(filt):
    """Before: ValueError (non-broadcastable ...) in the 'state' filter on the autoreset step."""
    venv = gym.make_vec("safeshare/Box-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        safety_filter=filt, divergence_limit=3.0)
    venv.reset(seed=0, options={"p0": [0.0, 1.0]})
    a = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0]], np.float32)
    ended, resets = np.zeros(3, bool), 0
    for _ in range(300):
        obs, r, term, trunc, info = venv.step(a)
        assert np.isfinite(obs).all()
        if ended.any() and not ended.all():
            resets += 1
        ended = term | trunc
    assert resets > 0 or filt == "cbf"
    if filt is not None:
        assert (info["authority"] >= -1).all()
