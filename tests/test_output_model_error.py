"""Output feedback under a declared model error (issue 23, item 5): certified.

``safety_filter="output"`` with ``filter_kwargs={"model_error": ε}`` (and ``u_max``): the model
error's equivalent force (``tube.model_force``, the same bound the state filter's tube uses)
drives the observer's error bound, which is the robust tube's noise, and the tube covers the force
too (docs/math.md#output-feedback-under-model-error). On Box-v0 and Reach-v0 with the env's own
``model_mismatch`` at the declared value: 0 violating inner steps and a worst inner margin of at
least ``delta``; the same episodes unfiltered leave ``P_a``.

Measured (the cases below, two episodes of 200 steps each): declared, 0 violations and worst margins 0.0136 to
0.77 (``delta = 0.0125``); unfiltered, 351 to 3,796 violating inner steps. The output filter
without the declaration did not violate on these episodes either (its recovery holds them), but
drops below its promised ``delta`` (worst 0.0121 at ``ε = 0.02`` on Box-v0, 0.0122 on Reach-v0):
without the declaration nothing is guaranteed.
"""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

from rollouts import drive, paired_campaign
from safeshare_env.filters.tube import certified_state_bounds
from safeshare_env.filters.uncertainty import estimation_error_bound, integral_norm

#: observer poles fast enough for the error bound to leave room (at the default -4 .. -5.5 the
#: bound is 0.83 per unit of force on p', and the declaration is refused)
POLES = [-800.0, -900.0, -1000.0, -1100.0]
U_MAX = 20.0  # the state filter's tube needs 12.7 at ε = 0.02 on these envs (its hold at the centre: 3.9)


def _declared(env_id: str, eps: float, u_max_: float = U_MAX, **kw) -> gym.Env:
    fk = {"model_error": eps, "initial_error_bound": 0.0, "observer_poles": POLES}
    return gym.make(env_id, safety_filter="output", filter_kwargs=fk, u_max=u_max_, **kw)


@pytest.mark.parametrize(
    "env_id, operator, eps",
    [
        ("safeshare/Box-v0", "wall_pusher", 0.01),
        ("safeshare/Reach-v0", "reckless_reacher", 0.01),
        ("safeshare/Box-v0", "wall_pusher", 0.02),
    ],
)
@pytest.mark.parametrize("mismatch_seed", [0, 1])
def test_a_declared_model_error_is_certified_under_output_feedback(env_id, operator, eps, mismatch_seed):
    kw = dict(model_mismatch=eps, mismatch_seed=mismatch_seed)  # every entry off by up to eps of itself
    env = _declared(env_id, eps, **kw)
    law = env.unwrapped.input_law
    assert law.measurement == "output" and law.tube is not None
    assert law.tube.model_force > 0.0 and law.tube.noise_bound > 0.0  # the force drives the observer's bound
    seeds = (mismatch_seed, mismatch_seed + 10)
    runs = [drive(env, operator, seed) for seed in seeds]
    viol, worst = sum(r.violations for r in runs), min(r.worst_margin for r in runs)
    speed = max(r.peak_speed for r in runs)
    assert viol == 0 and worst >= law.delta, (viol, worst)
    # the speed bound the force needs holds along the trajectory (it is implied by the certificate)
    _, v_bound = certified_state_bounds(law.cert, law.S, law.T, law.delta, law.tube.gap, law.tube.input_rows,
                                        law.u_max)
    assert speed <= v_bound, (speed, v_bound)
    # the same episodes unfiltered leave P_a (else the test proves nothing)
    unf = gym.make(env_id, u_max=U_MAX, **kw)
    assert sum(drive(unf, operator, seed).violations for seed in seeds) > 0


def test_the_observers_error_bound_covers_a_force_that_varies_within_a_period():
    """:func:`estimation_error_bound` with ``model_force``, per component: the observer on the
    model, the plant driven by a force of at most ``wv`` that flips sign within the periods."""
    import scipy.linalg

    from reference.numpy_law import observer_update
    from safeshare_env.filters.observer import LuenbergerObserver
    from safeshare_env.system import paper_system_16

    sysm = paper_system_16()
    h, wv, sub = 0.005, 2.0, 10
    ob = LuenbergerObserver(sysm, h, 1, poles=[-200.0, -220.0, -240.0, -260.0], e0_bound=0.0)
    bound = estimation_error_bound(ob, 0.0, 0.0, 0.0, model_force=wv, per_component=True)
    assert bound.shape == (4,) and bound[:2].max() < 0.01 * bound[2:].max()  # the position's is far smaller
    big = scipy.linalg.expm(np.block([[sysm.A, sysm.B], [np.zeros((2, 6))]]) * (h / sub))
    Ad_s, Bd_s = big[:4, :4], big[:4, 4:]
    rng = np.random.default_rng(0)
    worst = np.zeros(4)
    for trial in range(4):
        x = np.zeros(4)
        x[:2] = rng.uniform(-1, 1, 2)
        ob.reset(x[None, :2], 0)
        u = np.zeros(2)
        for k in range(400):
            for _ in range(sub):  # the force varies within the period
                d = wv * (np.sign(rng.normal(size=2)) if trial % 2 else np.ones(2) * np.sign(np.sin(k / 7)))
                x = Ad_s @ x + Bd_s @ (u + d)
            observer_update(ob, x[None, :2], u[None, :])
            worst = np.maximum(worst, np.abs(x - ob.x_hat[0]))
    assert (worst <= bound).all() and worst.max() > 0.05 * bound.max(), (worst, bound)
    # the integral term is what a varying force needs: at least the held force's |W B_d|
    assert (integral_norm(np.eye(4), sysm.A, sysm.B, h) >= np.abs(sysm.discretize(h)[1]).sum(axis=1)).all()


def test_a_model_error_too_large_is_refused_with_the_numbers():
    with pytest.raises(ValueError, match=r"observer's error bound E = [\d.e+-]+, model_error = 0.03") as exc:
        _declared("safeshare/Box-v0", 0.03)
    msg = str(exc.value)
    assert re.search(r"equivalent force of at least \d", msg), msg
    # the force grows with u_max: the need at the refused bound's force (21.9) is a lower bound, and the
    # message gives the u_max at which the force it allows fits (measured: 22.14, the force 4.43)
    need = float(msg.split("smallest admissible u_max is ")[1].split(",")[0])
    at_own = float(msg.split(" at this one's force)")[0].rsplit("(", 1)[1])
    assert U_MAX < at_own < need, msg
    _declared("safeshare/Box-v0", 0.03, u_max_=need)  # accepted there
    with pytest.raises(ValueError, match="needs more input"):
        _declared("safeshare/Box-v0", 0.03, u_max_=0.5 * (at_own + need))  # refused between the two
    assert "per unit of the model error's equivalent force" in msg and "observer poles" in msg, msg


def test_at_the_default_poles_the_declaration_is_refused_with_the_observers_numbers():
    with pytest.raises(ValueError, match=r"observer's error bound E = [\d.e+-]+.*\[output feedback: E = ") as exc:
        gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"model_error": 0.005}, u_max=U_MAX)
    assert "observer poles [-5.5, -5.0, -4.5, -4.0]" in str(exc.value) and "model_error = 0.005" in str(exc.value)


def test_a_model_error_under_output_feedback_still_needs_an_actuator_bound():
    with pytest.raises(ValueError, match="actuator bound only"):
        gym.make("safeshare/Box-v0", safety_filter="output",
                 filter_kwargs={"model_error": 0.01, "observer_poles": POLES}, u_max=None)


def test_the_compiled_output_tube_under_model_error_equals_the_numpy_reference():
    from test_kernels import _compare, _run

    kw = dict(model_mismatch=0.01, mismatch_seed=1, u_max=U_MAX)
    fk = {"model_error": 0.01, "initial_error_bound": 0.0, "observer_poles": POLES}
    a = _run("safeshare/Box-v0", "output", "compiled", "wall_pusher", seed=2, steps=100, law_kw=fk, **kw)
    b = _run("safeshare/Box-v0", "output", "numpy", "wall_pusher", seed=2, steps=100, law_kw=fk, **kw)
    assert any(step[2]["intervened"] for step in a[0])
    _compare(a, b, tol=1e-6)  # as the output tube's noise case (tests/test_tube.py)


@pytest.mark.slow
def test_the_output_model_error_campaign():
    """Both envs, four operators, plants drawn within the declaration (``model_mismatch`` at and
    below it, six mismatch seeds): 0 violating inner steps and a worst margin of at least delta;
    the same episodes unfiltered violate. Measured: 96 episodes, 0 violating inner steps, worst
    margin 0.0147 (delta 0.0125); unfiltered 136,915 violating inner steps."""
    pairs = [(_declared(env_id, 0.02, model_mismatch=mm, mismatch_seed=ms),
              gym.make(env_id, u_max=U_MAX, model_mismatch=mm, mismatch_seed=ms), (ms, ms + 100))
             for env_id in ("safeshare/Box-v0", "safeshare/Reach-v0") for ms in range(6)
             for mm in [0.02 * (1.0 if ms % 2 == 0 else 0.5)]]
    total, worst, episodes, unfiltered, delta = paired_campaign(pairs)
    print(f"\n{episodes} episodes: {total} violating inner steps, worst margin {worst:.4f}; "
          f"unfiltered {unfiltered} violating inner steps")
    assert total == 0 and worst >= delta, (total, worst)
    assert unfiltered > 0
