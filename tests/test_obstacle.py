"""safeshare/Obstacle-v0: system (16), the non-convex set (18), circle tracking (Section V-B)."""

import gymnasium as gym
import numpy as np
import pytest

from safeshare_env.sets import AdmissibleSet, set_18


def _tracker(env, obs, kp=25.0, kd=10.0):
    """Feed-forward plus PD(25, 10) on the reference in the observation (the paper's human)."""
    base = env.unwrapped
    p, v, pd, vd = obs[:2], obs[2:4], obs[4:6], obs[6:8]
    _, _, ad = base.task.reference(base.t)
    u = base.system.input_for(pd.astype(float), vd.astype(float), ad) + kp * (pd - p) + kd * (vd - v)
    return np.clip(u / base.input_scale, -1, 1).astype(np.float32)


def _bang_bang(rng):
    a = rng.choice([-1.0, 1.0], 2)

    def op(env, obs, k):
        nonlocal a
        if k % 10 == 0:
            a = rng.choice([-1.0, 1.0], 2)
        return a.astype(np.float32)

    return op


def _run(filt, operator, seed):
    env = gym.make("safeshare/Obstacle-v0", safety_filter=filt)
    obs, _ = env.reset(seed=seed)
    viol = iv = k = 0
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(operator(env, obs, k))
        viol += info["inner_violations"]
        iv += info["intervened"]
        k += 1
        done = term or trunc
    return viol, iv


def test_observation_holds_the_reference():
    env = gym.make("safeshare/Obstacle-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8,)
    pd, vd, _ = env.unwrapped.task.reference(0.0)
    np.testing.assert_allclose(obs[4:6], pd, rtol=1e-6)
    np.testing.assert_allclose(obs[6:8], vd, rtol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_circle_tracker_filtered_zero_unfiltered_violates(seed):
    op = lambda env, obs, k: _tracker(env, obs)  # noqa: E731
    viol_f, iv_f = _run("state", op, seed)
    viol_u, _ = _run(None, op, seed)
    assert viol_f == 0 and iv_f > 0
    assert viol_u > 0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_bang_bang_filtered_zero_unfiltered_violates(seed):
    viol_f, _ = _run("state", _bang_bang(np.random.default_rng(seed)), seed)
    viol_u, _ = _run(None, _bang_bang(np.random.default_rng(seed)), seed)
    assert viol_f == 0
    assert viol_u > 0


def test_face_selection_has_hysteresis():
    """At the diamond's lower vertex the local face switches once, not back and forth."""
    env = gym.make("safeshare/Obstacle-v0", safety_filter="state")
    env.reset(seed=0)
    law = env.unwrapped.input_law
    S, T = law.S, law.T
    faces = []
    for p1 in np.linspace(2.0, 4.0, 201):
        p = np.array([[p1, 0.8 + 1e-3 * np.sin(40 * p1)]])  # wobble below the vertex (3, 1)
        law._select_faces(p @ S.T + T, np.arange(1), law.face_hysteresis)
        faces.append(int(law._face[0, 0]))
    assert len(set(faces)) == 2
    assert sum(a != b for a, b in zip(faces, faces[1:])) == 1


def test_set_18_groups_use_one_face_per_obstacle():
    A = AdmissibleSet(*set_18())
    for g in A.rows.groups:
        owners = A.rows.owner[g]
        assert (owners >= 0).sum() <= 1
