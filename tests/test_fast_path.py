"""The fast single-env path (whole steps under u_h at once) equals the plain inner-step loop.

Discrete outcomes exactly; continuous values up to floating-point rounding (the fast path
takes all inner states from one stacked product, the plain path iterates ``Ad x + Bd u``).
The option is for laws stepped in Python per inner period: the law here is the numpy oracle of
the shared-control law (``tests/reference/numpy_law.py``; the compiled law ignores the option).
"""

import gymnasium as gym
import numpy as np
import pytest

import agents
from reference.numpy_law import numpy_filters


@pytest.mark.parametrize(
    "env_id, operator",
    [
        ("safeshare/Box-v0", "wall_pusher"),
        ("safeshare/Box-v0", "bang_bang"),
        ("safeshare/Box-v0", "goal_reacher"),
        ("safeshare/Obstacle-v0", "circle_tracker"),
        ("safeshare/Obstacle-v0", "random_joystick"),
    ],
)
def test_fast_path_equals_plain_path(env_id, operator):
    runs = {}
    for fast in (False, True):
        with numpy_filters():
            env = gym.make(env_id, safety_filter="state", fast_path=fast)
        assert not env.unwrapped.input_law.compiled
        op = agents.make_operator(operator, env, seed=11)
        out = []
        for ep in range(2):  # across a reset
            obs, _ = env.reset(seed=11 + ep)
            op.reset(seed=11 + ep)
            for _ in range(200):
                obs, r, term, trunc, info = env.step(op.predict(obs)[0])
                out.append((obs, r, info["u_s"], info["inner_violations"], info["intervened"], info["authority"]))
                if term or trunc:
                    break
        runs[fast] = (out, env.unwrapped.input_law.log[0])
    plain, fast = runs[False], runs[True]
    assert len(plain[0]) == len(fast[0])
    for k, (a, b) in enumerate(zip(plain[0], fast[0])):
        np.testing.assert_allclose(a[0], b[0], rtol=1e-4, atol=1e-4, err_msg=f"obs at step {k}")
        assert a[1] == pytest.approx(b[1], rel=1e-4, abs=1e-4) and a[3:] == b[3:], f"step {k}"
        np.testing.assert_allclose(a[2], b[2], rtol=1e-4, atol=1e-4, err_msg=f"u_s at step {k}")
    # the same interventions at the same times
    assert [(e.kind, e.group, e.rows) for e in plain[1]] == [(e.kind, e.group, e.rows) for e in fast[1]]
    np.testing.assert_allclose([e.t for e in plain[1]], [e.t for e in fast[1]])
    assert any(x[4] for x in plain[0]) or operator == "goal_reacher"
