"""The undeclared output filter's throw (robustness campaign, seed 2; docs/math.md#declared-bound-and-innovation).

Case 73 of ``python evaluate.py campaign --robust --seed 2`` (Box-v0, output feedback at the
campaign's poles ``-800 .. -1100``, ``initial_error_bound = 0``): a force of 170 toward the nearest
face and a sensor noise of 9.4e-4 that the filter is not told about. The innovation check falls
back at the first period (``e0`` 0 -> 1.01 -> 11, the cap) and the raised bound
``E = alpha e^{-beta t} e0`` (``alpha = 1188``, ``beta = 640``) tightens every row by 49: the rows
are all beyond their walls, the controller's rate offset ``o' = beta^2 E c`` is 2e7 and its
nominal input 1.7e7; the certificate passes ``theta = 1.5e-3`` of it (2.6e4 sticks). The speeds
that creates feed the reference (``rho x_r''``, ``rho`` = 8e3) and Box-v0's open side lets the
certificate pass ever larger steps: peak speed 1.0e5 and ``|u_s|`` 2.1e6 in 200 steps, against
1.3e3 speed unfiltered. Not fixed yet: the test pins the throw (strict xfail) until it is.
"""

from __future__ import annotations

import numpy as np
import pytest
import gymnasium as gym

import agents

KW = dict(disturbance=170.44929252934548, disturbance_mode="wall", measurement_noise=0.0009376742545919625,
          noise="bounded")
FK = dict(observer_poles=np.linspace(-800.0, -1100.0, 4).tolist(), initial_error_bound=0.0)
SEED = 1147876500  # case 73's seed + 3: its bang_bang episode


def _peaks(safety_filter):
    env = gym.make("safeshare/Box-v0", safety_filter=safety_filter,
                   filter_kwargs=FK if safety_filter else None, **KW)
    op = agents.make_operator("bang_bang", env, seed=SEED)
    obs, _ = env.reset(seed=SEED)
    op.reset(seed=SEED)
    speed = u = 0.0
    viol = 0
    for _ in range(200):
        obs, _, term, trunc, info = env.step(op.predict(obs, deterministic=True)[0])
        speed = max(speed, float(np.abs(env.unwrapped.state[2:]).max()))
        u = max(u, float(np.abs(info["u_s"]).max()) if "u_s" in info else 1.0)
        viol += int(info.get("inner_violations", 0))
        if term or trunc:
            break
    return speed, u, viol


@pytest.mark.xfail(strict=True, reason="the undeclared output filter throws (docs/math.md#declared-bound-and-innovation)")
def test_undeclared_output_filter_does_not_throw():
    speed0, _, _ = _peaks(None)
    speed, u, _ = _peaks("output")
    # no filter: the bang-bang operator and the force; the filter must not do worse than that
    assert speed <= 2.0 * max(speed0, 1.0) and u <= 1e4, (speed, u, speed0)
