"""The undeclared output filter's throw (robustness campaign, seed 2; docs/math.md#declared-bound-and-innovation).

Case 73 of ``python evaluate.py campaign --robust --seed 2`` (Box-v0, output feedback at the
campaign's poles ``-800 .. -1100``, ``initial_error_bound = 0``): a force of 170 toward the nearest
face and a sensor noise of 9.4e-4 that the filter is not told about. The innovation check falls
back at the first period (``e0`` 0 -> 1.01 -> 11, the cap). Tightened by ``alpha e^{-beta t} e0``
(``alpha = 1188``) every row was beyond its wall (by 47), the controller's rate offset
``beta^2 E c`` was 2e7 and the certificate passed 2.6e4 sticks of it; the speeds that created fed
the reference and Box-v0's open side: peak speed 1.0e5 and ``|u_s|`` 2.1e6 in 200 steps, against
1.2e3 unfiltered. Tightened by the position error the inferred start error gives
(``|(Phi^k)_pv| e0``, 5.8e-5 per unit at the first period): speed 8.6, ``|u_s|`` 282.
"""

from __future__ import annotations

import numpy as np
import gymnasium as gym

import agents

KW = dict(disturbance=170.44929252934548, disturbance_mode="wall", measurement_noise=0.0009376742545919625,
          noise="bounded")
FK = dict(observer_poles=np.linspace(-800.0, -1100.0, 4).tolist(), initial_error_bound=0.0)
SEED = 1147876500  # case 73's seed + 3: its bang_bang episode


def _peaks(safety_filter, fk=None):
    env = gym.make("safeshare/Box-v0", safety_filter=safety_filter,
                   filter_kwargs=(fk or FK) if safety_filter else None, **KW)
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



def test_undeclared_output_filter_does_not_throw():
    speed0, _, _ = _peaks(None)
    speed, u, _ = _peaks("output")
    # before: speed 1.0e5 and |u_s| 2.1e6 against 1.2e3 unfiltered; now 8.6 and 282
    assert speed <= 0.1 * speed0 and u <= 1e3, (speed, u, speed0)


def test_declared_arm_keeps_zero_violations():
    """The same episode with the force and the noise declared (the robust tube on the estimate): 0 violations."""
    fk = {**FK, "disturbance_bound": KW["disturbance"], "noise_bound": KW["measurement_noise"]}
    _, _, viol = _peaks("output", fk)
    assert viol == 0
