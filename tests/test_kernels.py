"""The compiled kernels equal the numpy reference law (issue 11; the oracle in
``tests/reference/numpy_law.py``, issue 22): discrete outcomes identical,
continuous values to rounding, in the single env and the vector env, for both feedback modes,
on convex and non-convex sets, tracking and free driving, and under the robustness axes.

Tolerance: states and estimates to 1e-8 (absolute and relative) over two episodes, the input ``u_s`` to 1e-7 relative.
The kernels do scalar math in order; numpy's BLAS products and SIMD ``exp``/``log`` round
differently by an ulp, and the barrier's closed loop near a wall (``u ~ log(x)/x``) amplifies such
differences about tenfold per engagement: measured 1e-13 after the first engagement, 3e-9 after
the sixth (wall_pusher on Box-v0). The numpy law shows the same spread against itself at another
batch size. Every decision (authority, region, events, counts) is identical.
"""

from __future__ import annotations

import contextlib

import gymnasium as gym
import numpy as np
import pytest

import agents
from reference.numpy_law import make_numpy_filter, numpy_filters
from safeshare_env import SafeShareEnv
from safeshare_env.filters import make_filter

DISCRETE = ("authority", "region", "intervened", "inner_violations", "total_interventions",
            "total_intervened_steps", "total_guard_fires", "error_bound_fallback", "total_bound_fallbacks", "cost")
CONTINUOUS = ("u_s", "constraint_margin", "min_inner_margin", "error_bound", "estimate", "estimation_error")


def _run(env_id: str, filt: str, law: str, operator: str, seed: int, steps: int, law_kw=None, **env_kw):
    """Run ``filt`` as the compiled law (``law="compiled"``) or the numpy oracle (``"numpy"``)."""
    with numpy_filters() if law == "numpy" else contextlib.nullcontext():
        env = gym.make(env_id, safety_filter=filt, filter_kwargs=law_kw, **env_kw)
    assert env.unwrapped.input_law.compiled == (law == "compiled")
    op = agents.make_operator(operator, env, seed=seed)
    out = []
    for ep in range(2):  # across a reset
        obs, _ = env.reset(seed=seed + ep)
        op.reset(seed=seed + ep)
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(op.predict(obs)[0])
            out.append((obs.copy(), r, info, env.unwrapped.state.copy()))
            if term or trunc:
                break
    law = env.unwrapped.input_law
    return out, law.log[0], law


def _compare(a, b, tol: float = 1e-8):
    (ra, log_a, law_a), (rb, log_b, law_b) = a, b
    assert len(ra) == len(rb)
    for k, ((oa, rwa, ia, sa), (ob, rwb, ib, sb)) in enumerate(zip(ra, rb)):
        assert set(ia) == set(ib), k
        for key in DISCRETE:
            if key in ia:
                assert ia[key] == ib[key], (k, key, ia[key], ib[key])
                assert type(ia[key]) is type(ib[key]), (key, type(ia[key]), type(ib[key]))
        for key in CONTINUOUS:  # inputs near a wall amplify rounding (the barrier term): relative there
            if key in ia:
                rtol = 10 * tol if key == "u_s" else tol
                np.testing.assert_allclose(ia[key], ib[key], rtol=rtol, atol=tol, err_msg=f"{key} at step {k}")
        np.testing.assert_allclose(sa, sb, rtol=tol, atol=tol, err_msg=f"state at step {k}")
        assert abs(rwa - rwb) <= tol
    assert [(e.kind, e.group, e.rows) for e in log_a] == [(e.kind, e.group, e.rows) for e in log_b]
    np.testing.assert_allclose([e.t for e in log_a], [e.t for e in log_b], rtol=0, atol=1e-12)
    for name in ("total_controller_inner_steps", "total_emergencies"):
        assert int(getattr(law_a, name)[0]) == int(getattr(law_b, name)[0]), name


@pytest.mark.parametrize("filt", ["state", "output"])
@pytest.mark.parametrize(
    "env_id, operator",
    [
        ("safeshare/Box-v0", "wall_pusher"),
        ("safeshare/Box-v0", "bang_bang"),
        ("safeshare/Obstacle-v0", "circle_tracker"),
        ("safeshare/Obstacle-v0", "random_joystick"),
    ],
)
def test_kernel_equals_numpy_reference(filt, env_id, operator):
    a = _run(env_id, filt, "compiled", operator, seed=5, steps=120)
    b = _run(env_id, filt, "numpy", operator, seed=5, steps=120)
    assert any(step[2]["intervened"] for step in a[0]), "the campaign must engage the controller"
    _compare(a, b)


@pytest.mark.parametrize("filt", ["state", "output"])
def test_kernel_equals_numpy_under_robustness_axes(filt):
    kw = dict(model_mismatch=0.2, measurement_noise=0.002, noise="bounded", u_max=8.0, disturbance=0.3,
              input_scale=3.0)
    a = _run("safeshare/Box-v0", filt, "compiled", "wall_pusher", seed=3, steps=100, **kw)
    b = _run("safeshare/Box-v0", filt, "numpy", "wall_pusher", seed=3, steps=100, **kw)
    # a stress regime (sensor noise under output feedback: the bound falls back, the estimate's
    # speed reaches 30): the same decisions, continuous values to 1e-6 (measured 1.3e-6 absolute
    # on a speed estimate of 30.6, i.e. 4e-8 relative)
    _compare(a, b, tol=1e-8 if filt == "state" else 1e-6)


@pytest.mark.parametrize("filt", ["state", "output"])
def test_kernel_equals_numpy_in_three_dimensions(filt):
    """A 3-DOF plant in a random polytope, driven hard (the n = 3 rows and groups of the kernels)."""
    rng = np.random.default_rng(2)
    n = 3
    S = np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(2, n))])
    T = -np.concatenate([np.full(2 * n, 1.0), [1.5, 1.5]])
    M = np.diag([1.0, 2.0, 0.5])
    K = 0.3 * np.eye(n)
    G = np.array([[1.0, 0.2, 0.0], [0.1, 0.5, 0.0], [0.0, 0.3, -0.4]])

    def run(law):
        env = SafeShareEnv(M, K, G, S, T, input_scale=4.0, start_region=(-0.3 * np.ones(n), 0.3 * np.ones(n)))
        env.set_input_law((make_filter if law == "compiled" else make_numpy_filter)(filt, env))
        env.reset(seed=1)
        op_rng = np.random.default_rng(1)
        out = []
        for _ in range(150):
            a = np.sign(op_rng.normal(size=n)).astype(np.float32)
            obs, r, term, trunc, info = env.step(a)
            out.append((obs, r, info, env.state.copy()))
        return out, env.input_law.log[0], env.input_law

    a, b = run("compiled"), run("numpy")
    assert a[1], "the law must have intervened"
    _compare(a, b)


@pytest.mark.parametrize("filt", ["state", "output", None])
@pytest.mark.parametrize("env_id", ["safeshare/Box-v0", "safeshare/Obstacle-v0"])
def test_vector_kernel_equals_numpy(filt, env_id):
    outs = {}
    for law in ("compiled", "numpy"):
        with numpy_filters() if law == "numpy" else contextlib.nullcontext():
            venv = gym.make_vec(env_id, num_envs=6, vectorization_mode="vector_entry_point", safety_filter=filt)
        if filt is None and law == "numpy":
            venv.unwrapped._kernel = None  # the numpy inner loop, the kernels' oracle when unfiltered
        venv.reset(seed=7)
        rng = np.random.default_rng(7)
        rec = []
        for _ in range(230):  # through an autoreset (200-step episodes)
            a = np.clip(rng.normal(0.8, 0.6, size=(6, 2)), -1, 1)
            obs, r, term, trunc, info = venv.step(a)
            rec.append((obs.copy(), r.copy(), term | trunc, {k: np.array(v, copy=True) for k, v in info.items()}))
        vlaw = venv.unwrapped.law
        assert vlaw is None or vlaw.compiled == (law == "compiled")
        outs[law] = rec, ([] if vlaw is None else [[(e.kind, e.group, e.rows) for e in lg] for lg in vlaw.log])
    (ra, la), (rb, lb) = outs["compiled"], outs["numpy"]
    assert la == lb
    assert filt is None or any(lg for lg in la)
    done_before = np.zeros(6, dtype=bool)
    for k, ((oa, rwa, da, ia), (ob, rwb, db, ib)) in enumerate(zip(ra, rb)):
        np.testing.assert_array_equal(da, db)
        for key in DISCRETE:
            if key in ia:
                np.testing.assert_array_equal(ia[key], ib[key], err_msg=f"{key} at {k}")
        stepped = ~done_before  # an env reset in this call (next-step autoreset) ignores its action
        done_before = da
        if k >= 120:  # decisions over the whole run; values over the first 120 steps: the chattering
            continue  # tracker on Obstacle-v0 amplifies rounding tenfold per engagement (docstring)
        np.testing.assert_allclose(oa, ob, rtol=1e-6, atol=1e-6, err_msg=f"obs at {k}")
        np.testing.assert_allclose(rwa, rwb, rtol=1e-8, atol=1e-8, err_msg=f"reward at {k}")
        np.testing.assert_allclose(ia["u_s"][stepped], ib["u_s"][stepped], rtol=1e-6, atol=1e-8, err_msg=f"u_s at {k}")
        for key in ("constraint_margin", "min_inner_margin"):
            np.testing.assert_allclose(ia[key], ib[key], rtol=1e-8, atol=1e-8, err_msg=f"{key} at {k}")


def test_vector_reset_takes_a_list_of_seeds():
    venv = gym.make_vec("safeshare/Box-v0", num_envs=3, vectorization_mode="vector_entry_point", safety_filter="state")
    obs_list, _ = venv.reset(seed=[4, 9, 2])
    obs_int, _ = venv.reset(seed=4)
    singles = [gym.make("safeshare/Box-v0", safety_filter="state").reset(seed=s)[0] for s in (4, 9, 2)]
    np.testing.assert_array_equal(obs_list, np.stack(singles))
    np.testing.assert_array_equal(obs_int[0], singles[0])
    with pytest.raises(ValueError, match="list of 3"):
        venv.reset(seed=[1, 2])
    with pytest.raises(TypeError, match="seed must be"):
        venv.reset(seed="7")


@pytest.mark.parametrize("filt,kw", [("state", None), ("state", {"release": "predictive"}), ("output", None)])
def test_sized_kernel_gives_the_generic_kernels_bits(filt, kw):
    """The full kernel compiled for Box-v0's sizes (``n``, ``R``, ``n_obs`` as constants,
    :func:`~safeshare_env.law.step.sized_step_envs`) and the generic one (the sizes read at run
    time) give the same bits: 24 envs pushed into the walls and driven at random through an
    autoreset, every observation, reward and info array, the law's stores and the logs."""
    from safeshare_env.law.compiled import SIZED_KERNELS
    from safeshare_env.law.step import sized_step_envs, step_envs

    N = 24
    venvs = [gym.make_vec("safeshare/Box-v0", num_envs=N, vectorization_mode="vector_entry_point",
                          safety_filter=filt, filter_kwargs=kw) for _ in range(2)]
    ks = [v.unwrapped._kernel for v in venvs]
    assert ks[0]._sizes in SIZED_KERNELS and ks[0]._step is sized_step_envs(*ks[0]._sizes)
    left = [0]
    sized = ks[0]._step

    def counted(*args):  # the envs the pass-through stage leaves to the full kernel
        left[0] += len(args[16])
        return sized(*args)

    ks[0]._step, ks[1]._step = counted, step_envs
    rng = np.random.default_rng(5)
    for v in venvs:
        v.reset(seed=11)
    for k in range(230):
        push = np.array([-1.0, 0.6]) if (k // 40) % 2 == 0 else np.zeros(2)
        a = np.clip(push + rng.normal(0.0, 0.7, (N, 2)), -1.0, 1.0).astype(np.float32)
        (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = (v.step(a) for v in venvs)
        for x, y in ((oa, ob), (ra, rb), (ta, tb), (ua, ub)):
            np.testing.assert_array_equal(x, y, err_msg=f"step {k}")
        assert ia.keys() == ib.keys()
        for key in ia:
            np.testing.assert_array_equal(ia[key], ib[key], err_msg=f"{key} at step {k}")
    for store in ("ZF", "ZI", "ZB", "ZO", "IO"):
        np.testing.assert_array_equal(getattr(ks[0], store), getattr(ks[1], store), err_msg=store)
    logs = [[[(e.t, e.kind, e.group, e.rows) for e in lg] for lg in v.unwrapped.law.log] for v in venvs]
    assert logs[0] == logs[1] and any(logs[0])
    assert left[0] > 10 * N, "the full kernel must have stepped many envs"
