"""The pass-through stages (law/stage.py, law/output_stage.py) and the lazy event log.

The stage only skips, in bulk, the periods the law passes: with it and without it the vector
env gives the same bits (observations, rewards, every info array, the intervention logs).
"""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import safeshare_env  # noqa: F401
from safeshare_env.law import stage as pass_stage
from safeshare_env.law.stage import PassStage


def _run(filt, stage: bool, steps: int, filter_kwargs=None, autoreset_mode="next_step", seed=3, N=48):
    kw = {} if filter_kwargs is None else {"filter_kwargs": filter_kwargs}
    venv = gym.make_vec("safeshare/Box-v0", num_envs=N, vectorization_mode="vector_entry_point", safety_filter=filt,
                        autoreset_mode=autoreset_mode, **kw)
    u = venv.unwrapped
    assert u._kernel.stage is not None
    if not stage:
        u._kernel.stage = None
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rec = []
    for _ in range(steps):
        a = np.clip(rng.normal(0.3, 0.8, size=(N, 2)), -1.2, 1.2)  # some clipped actions too
        obs, r, term, trunc, info = venv.step(a)
        rec.append((obs.copy(), r.copy(), term.copy(), trunc.copy(), copy.deepcopy(info)))
    logs = None if u.law is None else [[(e.t, e.kind, e.group, e.rows) for e in lg] for lg in u.law.log]
    return rec, logs, u


@pytest.mark.parametrize(
    "filt, filter_kwargs",
    [(None, None), ("state", None), ("state", {"release": "predictive"}), ("state", {"release": "dwell"}),
     ("output", None), ("output", {"release": "predictive"}), ("output", {"release": "dwell"})],
)
def test_stage_gives_the_same_bits(filt, filter_kwargs):
    a, la, _ = _run(filt, True, 230, filter_kwargs)  # through an autoreset (200-step episodes)
    b, lb, _ = _run(filt, False, 230, filter_kwargs)
    assert la == lb
    assert filt is None or any(la), "the run must engage the controller somewhere"
    for k, (x, y) in enumerate(zip(a, b)):
        for j in range(4):
            np.testing.assert_array_equal(x[j], y[j], err_msg=f"step {k}")
        assert x[4].keys() == y[4].keys()
        for key in x[4]:
            np.testing.assert_array_equal(x[4][key], y[4][key], err_msg=f"{key} at step {k}")


def test_stage_finishes_most_envs_and_leaves_the_engaged_ones():
    venv = gym.make_vec("safeshare/Box-v0", num_envs=64, vectorization_mode="vector_entry_point", safety_filter="state")
    u = venv.unwrapped
    venv.reset(seed=0)
    ks = u._kernel
    ks.IO[:, : u.n] = 0.0
    ks.IO[:, 2 * u.n] = 0.0
    X = u.state.copy()
    assert len(ks.stage.run(X, ks.all_envs)) == 0  # at rest inside the set: every env passes
    u.law.authority[:5] = 0  # the controller in authority: the full law decides
    X = u.state.copy()
    np.testing.assert_array_equal(ks.stage.run(X, ks.all_envs), np.arange(5))


def test_same_step_autoreset_gives_the_same_bits():
    a, la, _ = _run("state", True, 210, autoreset_mode="same_step", N=16)
    b, lb, _ = _run("state", False, 210, autoreset_mode="same_step", N=16)
    assert la == lb
    def same(x_info, y_info):
        assert set(x_info) == set(y_info)
        for key in x_info:
            if key == "final_info":  # the finished episodes' step (same-step autoreset)
                same(x_info[key], y_info[key])
            elif key == "final_obs":  # an object array: their last observation, None for the others
                m = x_info["_final_obs"]
                np.testing.assert_array_equal(np.stack(list(x_info[key][m])), np.stack(list(y_info[key][m])))
                assert all(o is None for o in (*x_info[key][~m], *y_info[key][~m]))
            else:
                np.testing.assert_array_equal(x_info[key], y_info[key], err_msg=key)

    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])
        same(x[4], y[4])


def test_far_bounds_hold():
    """Every row of ``p`` and of the stopping point stays within the bound over a step."""
    env = gym.make("safeshare/Box-v0", safety_filter="state").unwrapped
    law = env.input_law
    Ad, Bd, K, S, SD = law._Ad, law._Bd, env.n_inner, law.S, law.cert.SD
    beta, gamma = PassStage.far_bounds(Ad, Bd, K, S, SD)
    rng = np.random.default_rng(0)
    n = env.n
    for _ in range(200):
        x0 = rng.normal(0, 3, 2 * n)
        u = rng.uniform(-1, 1, n) * env.input_scale
        z = np.abs(np.concatenate([x0, u]))
        x = x0.copy()
        rows0, pis0 = S @ x0[:n], S @ x0[:n] + SD @ x0[n:]
        for k in range(K + 1):
            if k:
                x = Ad @ x + Bd @ u
            rows, pis = S @ x[:n], S @ x[:n] + SD @ x[n:]
            assert np.all(rows - rows0 <= beta @ z + 1e-12)
            if k:
                assert np.all(pis - pis0 <= gamma @ z + 1e-12)


def test_stage_is_not_used_where_it_does_not_apply():
    from safeshare_env.law.compiled import VECTOR_STAGE_MIN_ENVS

    N = VECTOR_STAGE_MIN_ENVS
    for kw in ({"safety_filter": "output", "u_max": 3.0}, {"safety_filter": "state", "u_max": 3.0}):
        venv = gym.make_vec("safeshare/Box-v0", num_envs=N, vectorization_mode="vector_entry_point", **kw)
        assert venv.unwrapped._kernel.stage is None
    venv = gym.make_vec("safeshare/Obstacle-v0", num_envs=N, vectorization_mode="vector_entry_point", safety_filter="state")
    assert venv.unwrapped._kernel.stage is None
    # fewer envs than the stage repays its compile for: the full kernel alone
    for filt in ("state", "output", None):
        venv = gym.make_vec("safeshare/Box-v0", num_envs=N - 1, vectorization_mode="vector_entry_point",
                            safety_filter=filt)
        assert venv.unwrapped._kernel.stage is None
        venv = gym.make_vec("safeshare/Box-v0", num_envs=N, vectorization_mode="vector_entry_point", safety_filter=filt)
        assert venv.unwrapped._kernel.stage is not None


def test_single_env_stage_only_for_sets_of_few_rows():
    """The single env compiles its stage only up to SINGLE_STAGE_MAX_ROWS rows (a set of many
    faces would pay more to compile it than it saves); past that it keeps the full kernel, and
    a filtered box of 16 faces stays inside."""
    from safeshare_env.law.compiled import SINGLE_STAGE_MAX_ROWS

    assert gym.make("safeshare/Box-v0", safety_filter="state").unwrapped._kernel.single_stage is not None
    k = SINGLE_STAGE_MAX_ROWS + 4
    ang = 2 * np.pi * np.arange(k) / k
    S, T = np.stack([np.cos(ang), np.sin(ang)], axis=1), -2.0 * np.ones(k)  # a regular k-gon around 0
    for filt in (None, "state", "output"):
        env = gym.make("safeshare/Box-v0", safety_filter=filt, S=S, T=T)
        assert env.unwrapped._kernel.single_stage is None
        if filt == "state":
            env.reset(seed=0)
            for _ in range(100):
                *_, info = env.step(np.array([1.0, 0.3], dtype=np.float32))
                assert info["inner_violations"] == 0


def test_single_env_stage_runs_from_the_first_step(monkeypatch):
    """The configuration alone chooses the single env's path: its stage runs from the first step
    of a process (no turn-on after N steps), whether its kernel is compiled yet or not."""
    monkeypatch.setattr(pass_stage, "_KERNELS", {})  # a fresh stage kernel (compiled or loaded on first use)
    calls = [0]
    env = gym.make("safeshare/Box-v0", safety_filter="state")
    st = env.unwrapped._kernel.single_stage
    run_all = st.run_all

    def run(X):
        calls[0] += 1
        return run_all(X)

    st.run_all = run
    env.reset(seed=0)
    hold = np.zeros(2, dtype=np.float32)
    for k in range(1, 4):
        env.step(hold)
        assert calls[0] == k


def test_lazy_log_prunes_ended_episodes(monkeypatch):
    """Kernel events are kept raw until the log is read; the ones of ended episodes are dropped
    (a bounded memory when the log is never read), and the log equals the eager one."""
    from safeshare_env.filters.shared_control import SharedControlLaw

    eager, le, _ = _run("state", True, 230, N=16)
    monkeypatch.setattr(SharedControlLaw, "_MAX_PENDING", 4)
    venv_rec, ll, u = _run("state", True, 230, N=16)
    assert ll == le
    assert len(u.law._pending_events) == 0  # read above: nothing pending
    # never read: the pending batches stay few
    venv = gym.make_vec("safeshare/Box-v0", num_envs=16, vectorization_mode="vector_entry_point", safety_filter="state")
    venv.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(450):
        venv.step(rng.uniform(-1, 1, (16, 2)))
    assert len(venv.unwrapped.law._pending_events) <= 5


@pytest.mark.parametrize("filt", ["output", "state", None])
@pytest.mark.parametrize("env_id", ["safeshare/Box-v0", "safeshare/Reach-v0"])
def test_single_env_stage_gives_the_same_bits(env_id, filt):
    """The single env tries its pass-through stage first: the same bits as the full kernels
    (every info key, output feedback's estimate and its error included), events and all."""
    recs = []
    for use in (True, False):
        env = gym.make(env_id, safety_filter=filt)
        u = env.unwrapped
        assert u._kernel.single_stage is not None
        if not use:
            u._kernel.single_stage = None
        env.reset(seed=5)
        rng = np.random.default_rng(5)
        rec, logs = [], []
        for _ in range(420):  # through a reset (200-step episodes)
            obs, r, term, trunc, info = env.step(np.clip(rng.normal(-0.6, 0.7, 2), -1, 1))  # toward p1 = -1
            rec.append((obs.copy(), r, {k: np.array(v, copy=True) for k, v in info.items()}))
            if term or trunc:
                if filt is not None:
                    logs.append([(e.t, e.kind, e.group, e.rows) for e in u.input_law.log[0]])
                env.reset()
        recs.append((rec, logs))
    (a, la), (b, lb) = recs
    assert la == lb
    assert filt is None or any(la), "the run must engage the controller"
    for k, (x, y) in enumerate(zip(a, b)):
        np.testing.assert_array_equal(x[0], y[0], err_msg=f"obs at {k}")
        assert x[1] == y[1]
        assert x[2].keys() == y[2].keys()
        for key in x[2]:
            np.testing.assert_array_equal(x[2][key], y[2][key], err_msg=f"{key} at {k}")


@pytest.mark.parametrize("use_stage", [True, False])
@pytest.mark.parametrize("filt", ["output", "state"])
def test_single_env_info_is_the_law_state_the_kernels_copied(filt, use_stage):
    """The single env reads the law's info of a step from the step's ``IO`` row, where the kernel
    that finished the step (the pass-through stage or the full kernel) copied it: the values the
    law's packed state holds after the step (authority, the step's flag, the totals; under output
    feedback the error bound, its fallback, the estimate and its error), on the stage's steps and
    on the full kernel's, through engagements and a reset."""
    env = gym.make("safeshare/Box-v0", safety_filter=filt)
    u = env.unwrapped
    law = u.input_law
    if not use_stage:
        u._kernel.single_stage = None
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    engaged = 0
    for _ in range(420):
        *_, term, trunc, info = env.step(np.clip(rng.normal(-0.6, 0.7, 2), -1, 1))
        packed = {
            "authority": int(law.authority[0]), "intervened": bool(law._step_intervened[0]),
            "total_interventions": int(law.total_interventions[0]),
            "total_intervened_steps": int(law.total_intervened_steps[0]),
            "total_guard_fires": int(law.total_guard_fires[0]),
        }
        if filt == "output":  # the observer's info, and the estimate's error against the last sample's state
            packed.update(error_bound=float(law._E[0]), error_bound_fallback=bool(law._step_fallback[0]),
                          total_bound_fallbacks=int(law.total_bound_fallbacks[0]))
            np.testing.assert_array_equal(info["estimate"], law.estimate()[0])
            law_state = u._kernel.IO[0, u._kernel.io["law_state"]]
            np.testing.assert_array_equal(info["estimation_error"], law_state - law.estimate()[0])
        assert {k: info[k] for k in packed} == packed
        assert all(type(info[k]) is type(v) for k, v in packed.items())
        engaged += info["authority"] >= 0
        if term or trunc:
            env.reset()
    assert engaged > 0 and info["total_interventions"] >= 0


@pytest.mark.parametrize("filt", ["output", "state", None])
def test_single_env_entry_points_and_copies_give_the_same_bits(filt):
    """The single env enters its kernels (and its pass-through stage) through their compiled
    entry points after the first call: the same bits as through the dispatchers at every step. A
    pickled and a deep-copied env (the entry points are not copied but rebuilt) step as the
    original."""
    envs = [gym.make("safeshare/Box-v0", safety_filter=filt) for _ in range(2)]
    for env in envs:
        env.reset(seed=7)
    ks = [env.unwrapped._kernel for env in envs]
    stages = [k.single_stage for k in ks]
    assert stages[0] is not None  # Box-v0: convex, no actuator limit, the law's own model
    passed = [0]
    if stages[1] is not None:  # the dispatcher's side: no entry point kept, counting the passes
        run_all = stages[1].run_all

        def dispatched(X):
            stages[1]._entry = None
            left = run_all(X)
            passed[0] += left == 0
            return left

        stages[1].run_all = dispatched
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1, 1, (400, 2)).astype(np.float32)
    recs: list[list] = [[], [], [], []]
    for k, a in enumerate(actions):
        if k == 150:  # copies of the entry-point side, mid-episode
            envs += [pickle.loads(pickle.dumps(envs[0])), copy.deepcopy(envs[0])]
        ks[1]._entry = None  # the dispatcher's side
        for env, rec in zip(envs, recs):
            obs, r, term, trunc, info = env.step(a)
            rec.append((obs, r, term, {key: np.array(v, copy=True) for key, v in info.items()}))
            if term or trunc:
                env.reset()
    if filt is not None:  # the full kernel ran for the steps the stage left (unfiltered: none)
        assert ks[0]._entry is not None and ks[0]._entry is not ks[0]._step  # its compiled entry point
    assert stages[0]._entry is not None and stages[0]._entry is not stages[0].kernel
    assert passed[0] > 100, "the stage must finish most steps"
    ref = recs[0]
    for j, rec in enumerate(recs[1:], 1):
        first = 0 if j == 1 else 150
        for k, (x, y) in enumerate(zip(ref[first:], rec), first):
            np.testing.assert_array_equal(x[0], y[0], err_msg=f"env {j}, obs at {k}")
            assert x[1:3] == y[1:3], f"env {j}, reward/terminated at {k}"
            assert x[3].keys() == y[3].keys()
            for key in x[3]:
                np.testing.assert_array_equal(x[3][key], y[3][key], err_msg=f"env {j}, {key} at {k}")


def test_entry_points_are_found_per_kind_of_arguments():
    """A compiled entry point is kept per dispatcher and kind of arguments (dtype, dimensions,
    layout, flags): arguments of another kind get their own overload's, never a neighbour's."""
    from numba import njit

    from safeshare_env.law.entry import entry_point

    @njit
    def first_twice(a):
        return a[0] * 2

    args = {"float C": np.ones(3), "int C": np.arange(1, 4), "float strided": np.ones((3, 2))[:, 0]}
    for a in args.values():
        first_twice(a)
    entries = {k: entry_point(first_twice, (a,)) for k, a in args.items()}
    assert len({id(e) for e in entries.values()}) == 3
    assert entry_point(first_twice, (np.zeros(5),)) is entries["float C"]  # the same kind: found once
    ro = np.ones(3)
    ro.flags.writeable = False
    first_twice(ro)
    assert entry_point(first_twice, (ro,)) is not entries["float C"]  # a read-only array is another type
    assert [entries[k](a) for k, a in args.items()] == [2.0, 2, 2.0]
