"""The ``hj`` filter (least restrictive, on the HJ viability kernel): value sign, safety, refusals, cache.

Default tests use coarse grids (a 1-D plant on 101 x 101 nodes, Reach-v0 on 15 x 15 x 13 x 13
over 1.5 s), solved once per session into a temporary cache; the default grid's campaign is
``slow``.
"""

from __future__ import annotations

import itertools
import os

import gymnasium as gym
import numpy as np
import pytest

from agents import make_operator
from safeshare_env.filters.hj import HJFilter
from safeshare_env.filters.hj_grid import CACHE_ENV, cache_dir, solve_kernel
from safeshare_env.sets import AdmissibleSet
from safeshare_env.system import LinearMechanicalSystem, zoh

COARSE_4D = {"shape": (15, 15, 13, 13), "horizon": 1.5}
DT = 0.005


@pytest.fixture(scope="session")
def hj_cache(tmp_path_factory):
    """A session cache directory (the user's cache is left alone)."""
    pytest.importorskip("hj_reachability")
    path = tmp_path_factory.mktemp("hj_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(path))
        yield path


def _plant_1d(G: float = 0.5, K: float = 0.2) -> tuple[LinearMechanicalSystem, AdmissibleSet]:
    return LinearMechanicalSystem([[1.0]], [[K]], [[G]]), AdmissibleSet([[1.0], [-1.0]], [-1.0, -1.0])


@pytest.fixture(scope="session")
def law_1d(hj_cache):
    system, aset = _plant_1d()
    return HJFilter(system, aset, DT, 1, u_max=1.0, shape=(101, 101), horizon=4.0)


def _brake_then_hold_safe(system: LinearMechanicalSystem, y: np.ndarray, u_max: float, seconds: float = 4.0) -> np.ndarray:
    """Brute force, 1-D: full brake ``u = -u_max sign(v0)`` (exact ZOH at ``DT``) until the speed
    crosses zero, then hold at rest with ``u = G p``; whether ``|p| <= 1`` all along (the best
    braking input: it minimises the excursion toward the wall it moves to)."""
    Ad, Bd = zoh(system.A, system.B, DT)
    x = y.copy()
    direction = np.sign(x[:, 1])
    braking = direction != 0
    ok = np.abs(x[:, 0]) <= 1.0
    for _ in range(int(seconds / DT)):
        u = np.where(braking, -u_max * direction, system.G[0, 0] * x[:, 0])
        nxt = x @ Ad.T + u[:, None] @ Bd.T
        stopped = braking & (np.sign(nxt[:, 1]) != direction)
        # the sample where the speed crosses zero: stop there (the hold then keeps p)
        x = np.where(stopped[:, None], np.stack([nxt[:, 0], np.zeros(len(x))], 1), nxt)
        braking &= ~stopped
        ok &= np.abs(x[:, 0]) <= 1.0
    assert np.all(np.abs(system.G[0, 0] * x[:, 0]) <= u_max)  # the hold is within the bound
    return ok


def test_value_sign_agrees_with_brute_force_braking(law_1d):
    system, _ = _plant_1d()
    rng = np.random.default_rng(0)
    y = np.column_stack([rng.uniform(-1.0, 1.0, 4000), rng.uniform(-law_1d.speed, law_1d.speed, 4000)])
    V = law_1d.values(y)
    safe = _brake_then_hold_safe(system, y, 1.0)
    sure = np.abs(V) >= law_1d.margin
    assert sure.mean() > 0.8  # the grid's uncertain band is a small part of the samples
    assert min(safe[sure].sum(), (~safe[sure]).sum()) > 200  # both signs are well represented
    disagree = (V[sure] >= 0) != safe[sure]
    assert disagree.sum() == 0, y[sure][disagree][:5]


def test_least_restrictive_passes_u_h_bit_for_bit_and_brakes_at_the_wall(law_1d):
    law_1d.reset(np.array([[0.0, 0.0]]))
    u_h = np.array([[0.3]])
    assert law_1d(0.0, np.array([[0.0, 0.0]]), u_h) is u_h
    assert law_1d.total_controller_inner_steps[0] == 0
    y = np.array([[0.8, 1.0]])  # fast toward the wall p = 1: the full brake, -u_max, is the best input
    u = law_1d(0.005, y, np.array([[1.0]]))
    assert u[0, 0] == -1.0 and law_1d.log[0][-1].kind == "engage"
    info = law_1d.step_info(y)
    assert info["intervened"][0] and info["authority"][0] == 0 and info["total_interventions"][0] == 1


def test_cache_round_trip_and_key(law_1d, hj_cache):
    system, aset = _plant_1d()
    again = HJFilter(system, aset, DT, 1, u_max=1.0, shape=(101, 101), horizon=4.0)
    assert again.value.meta["cached"] and cache_dir() == hj_cache
    np.testing.assert_array_equal(again.value.values, law_1d.value.values)
    assert len(list(hj_cache.glob("kernel-*.npz"))) >= 1
    assert str(hj_cache) not in os.path.abspath(__file__)  # never in the repository
    other = solve_kernel(system, aset, 0.5, shape=(21, 21), domain=law_1d.domain, speed=law_1d.speed, horizon=1.0)
    assert not other.meta["cached"] and other.meta["key"] != again.value.meta["key"]


def test_refuses_a_start_outside_the_kernel(law_1d):
    with pytest.raises(ValueError, match=r"outside the viability kernel: V = -"):
        law_1d.reset(np.array([[0.8, 1.0]]))  # needs 0.5 of braking, 0.2 left


def test_refuses_an_empty_kernel(hj_cache):
    system, aset = _plant_1d(G=-5.0, K=0.0)  # a spring pushing out: holding p = +-1 takes 5 > u_max
    aset = AdmissibleSet([[1.0], [-1.0]], [-1.5, 0.5])  # 0.5 <= p <= 1.5: it pushes out at |5 p| >= 2.5
    with pytest.raises(ValueError, match=r"kernel is empty on the grid: max V = .* u_max = 1"):
        HJFilter(system, aset, DT, 1, u_max=1.0, shape=(41, 41), horizon=2.0)


def test_refuses_n_above_two_and_unbounded_inputs():
    n3 = LinearMechanicalSystem(np.eye(3), np.zeros((3, 3)), np.zeros((3, 3)))
    box3 = AdmissibleSet(np.vstack([np.eye(3), -np.eye(3)]), -np.ones(6))
    with pytest.raises(ValueError, match=r"2n = 6; it solves n <= 2 .* got n = 3"):
        HJFilter(n3, box3, DT, 1, u_max=1.0)
    system, aset = _plant_1d()
    with pytest.raises(ValueError, match="needs a finite u_max"):
        HJFilter(system, aset, DT, 1, u_max=None)
    with pytest.raises(TypeError, match="unknown keyword"):
        gym.make("safeshare/Reach-v0", safety_filter="hj", filter_kwargs={"grid": 3})


@pytest.fixture(scope="session")
def reach_hj(hj_cache):
    return lambda: gym.make("safeshare/Reach-v0", safety_filter="hj", filter_kwargs=COARSE_4D, max_episode_steps=120)


@pytest.mark.parametrize("operator", ["wall_pusher", "reckless_reacher"])
def test_no_violating_inner_step_under_adversaries(reach_hj, operator):
    env = reach_hj()
    law = env.unwrapped.input_law
    assert law.u_max == 10.0 and law.value.kernel_share() > 0.1  # Reach-v0: the stick's full scale
    op = make_operator(operator, env)
    violations = steps = intervened = 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(op.predict(obs)[0])
            violations += info["inner_violations"]
            intervened += info["intervened"]
            steps += 1
            if not info["intervened"]:
                np.testing.assert_array_equal(info["u_s"], info["u_h"])
            done = terminated or truncated
    assert violations == 0
    assert 0 < intervened < steps


def test_negative_value_states_violate_under_every_braking_input(reach_hj):
    """Item 4, the negative sign on the 4-D grid: the states the kernel calls unsafe by more than the
    grid error (``V < -1.5`` cells; in a 4,000-state exploration the states a candidate below saves
    all had ``V > -1.3`` cells, on this grid and on the default one) leave the set the kernel is computed for, ``K`` = ``P_a``,
    the position box ``D`` and ``|p'|_inf <= w`` (hj_grid's docstring), within 3 s under every
    bounded input tried: the filter's own optimal input, full braking toward rest (a damped hold
    ``u = G p + K p' - c p'``, clipped, at three gains), and each vertex of the box held for 0.1, 0.2
    or 0.4 s before that hold."""
    env = reach_hj()
    law, aset, plant = env.unwrapped.input_law, env.unwrapped.set, env.unwrapped.system
    lo, hi = law.domain
    rng = np.random.default_rng(1)
    y = np.column_stack([rng.uniform(lo, hi, (2000, 2)), rng.uniform(-law.speed, law.speed, (2000, 2))])
    V = law.values(y)
    x0 = y[(V < -1.5 * law.margin) & (aset.margin(y[:, :2]) >= 0)]
    assert len(x0) > 150  # both the sample and the unsafe part of it are large
    Ad, Bd = zoh(plant.A, plant.B, DT)

    def in_K(x: np.ndarray) -> np.ndarray:
        p = x[:, :2]
        return (aset.margin(p) >= 0) & np.all((p >= lo) & (p <= hi), 1) & (np.abs(x[:, 2:]).max(1) <= law.speed)

    def stays(policy) -> np.ndarray:
        x, ok = x0.copy(), in_K(x0)
        for k in range(int(3.0 / DT)):
            x = x @ Ad.T + np.clip(policy(k, x), -law.u_max, law.u_max) @ Bd.T
            ok &= in_K(x)
        return ok

    def hold(x: np.ndarray, c: float) -> np.ndarray:
        return x[:, :2] @ plant.G.T + x[:, 2:] @ plant.K.T - c * x[:, 2:]

    policies = [lambda k, x: law.optimal_input(x), *(lambda k, x, c=c: hold(x, c) for c in (5.0, 20.0, 1e3))]
    for v in itertools.product((-1.0, 1.0), repeat=2):
        for ts in (0.1, 0.2, 0.4):
            corner = law.u_max * np.array(v)
            policies.append(lambda k, x, corner=corner, ts=ts: np.broadcast_to(corner, x.shape[:1] + (2,))
                            if k * DT < ts else hold(x, 20.0))
    saved = np.zeros(len(x0), bool)
    for policy in policies:
        saved |= stays(policy)
    assert not saved.any(), (x0[saved][:5], law.values(x0[saved][:5]) / law.margin)


def test_info_keys_are_the_other_filters(reach_hj):
    env, cbf = reach_hj(), gym.make("safeshare/Reach-v0", safety_filter="cbf", max_episode_steps=120)
    keys = []
    for e in (env, cbf):
        obs, info0 = e.reset(seed=0)
        _, _, _, _, info = e.step(np.ones(2, dtype=np.float32))
        keys.append((set(info0), set(info)))
    assert keys[0] == keys[1]


@pytest.mark.slow
@pytest.mark.parametrize("u_max", [5.0, 10.0])
@pytest.mark.parametrize("operator", ["wall_pusher", "reckless_reacher"])
def test_default_grid_campaign(u_max, operator):
    pytest.importorskip("hj_reachability")
    env = gym.make("safeshare/Reach-v0", safety_filter="hj", filter_kwargs={"u_max": u_max})
    op = make_operator(operator, env)
    violations = episodes = 0
    for seed in range(20):
        try:
            obs, _ = env.reset(seed=seed)
        except ValueError as exc:  # a start outside the kernel is refused, with the numbers
            assert "outside the viability kernel" in str(exc)
            continue
        episodes += 1
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(op.predict(obs)[0])
            violations += info["inner_violations"]
            done = terminated or truncated
    assert episodes >= 10 and violations == 0
