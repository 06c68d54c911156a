"""Output feedback with a declared disturbance, sensor noise and model error at once (issue 23).

``safety_filter="output"`` with ``disturbance_bound``, ``noise_bound`` and ``model_error`` (and
``u_max``): the robust tube runs on the estimate, with the observer's error bound per component
as its noise, driven by the sensor noise, the disturbance and the model error's equivalent force
(docs/math.md#robust-tube, #output-feedback-under-model-error). The plant is perturbed within the
declaration: the env's worst-case disturbance (toward the nearest face), bounded sensor noise on
``y = p`` and ``model_mismatch`` at the declared ``ε``.

Measured (the fast cases, two episodes of 200 steps each; observer poles ``-800 .. -1100``,
``initial_error_bound = 0``, ``w = 1``, ``ν = 2e-5``, ``ε = 0.01``, ``u_max = 20``): declared, 0
violating inner steps, worst margin 0.0382 on Box-v0 (``wall_pusher``) and 0.698 on Reach-v0
(``reckless_reacher``), ``delta = 0.0125``; unfiltered 3,078 and 420 violating inner steps; the
output filter told nothing 2,349 and 31.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from rollouts import drive, paired_campaign
from safeshare_env.filters.uncertainty import estimation_error_bound

POLES = [-800.0, -900.0, -1000.0, -1100.0]
#: (disturbance_bound, noise_bound, model_error, u_max): certified at POLES on Box-v0 and Reach-v0
SMALL = (1.0, 2e-5, 0.01, 20.0)
NOISY = (0.5, 1e-4, 0.01, 40.0)  # five times the noise: the observer's p' error is 0.045, u_max 20 refused


def _env(env_id: str, decl: tuple[float, float, float, float], declare: bool = True, filt: str | None = "output",
         mismatch: float | None = None, mismatch_seed: int = 0, poles=POLES) -> gym.Env:
    w, nu, eps, u_max = decl
    kw = dict(u_max=u_max, disturbance=w, disturbance_mode="wall", measurement_noise=nu, noise="bounded",
              model_mismatch=eps if mismatch is None else mismatch, mismatch_seed=mismatch_seed)
    fk = None
    if declare and filt is not None:
        fk = {"disturbance_bound": w, "noise_bound": nu, "model_error": eps, "initial_error_bound": 0.0,
              "observer_poles": poles}
    return gym.make(env_id, safety_filter=filt, filter_kwargs=fk, **kw)


def _error_bound(law) -> np.ndarray:
    """The observer's error bound the tube was built with, per component of ``(p, p')``."""
    return estimation_error_bound(law.observer, law.initial_error_bound, law.noise_bound, law.disturbance_bound,
                                  model_force=law.tube.model_force, per_component=True)


@pytest.mark.parametrize("env_id, operator", [("safeshare/Box-v0", "wall_pusher"),
                                              ("safeshare/Reach-v0", "reckless_reacher")])
def test_disturbance_noise_and_model_error_together_are_certified_under_output_feedback(env_id, operator):
    env = _env(env_id, SMALL)
    law = env.unwrapped.input_law
    assert law.measurement == "output" and law.tube is not None
    assert law.tube.model_force > 0.0 and law.tube.alpha > 0.0  # all three are in the tube
    bound = _error_bound(law)
    assert bound.max() == pytest.approx(law.tube.noise_bound)
    runs = [drive(env, operator, seed) for seed in (0, 1)]
    viol, worst = sum(r.violations for r in runs), min(r.worst_margin for r in runs)
    assert viol == 0 and worst >= law.delta, (viol, worst)  # measured: 0.0382 (Box), 0.698 (Reach)
    err = np.max([r.peak_error for r in runs], axis=0)
    assert (err <= bound).all() and err.max() > 0.0, (err, bound)  # the tube's premise held along the episodes
    unf = _env(env_id, SMALL, filt=None)
    assert sum(drive(unf, operator, seed).violations for seed in (0, 1)) > 0  # measured: 3,078 (Box), 420 (Reach)


def test_the_same_plant_undeclared_leaves_the_set_under_output_feedback():
    """The output filter told nothing (its exact-model certificate and recovery): measured 2,349
    violating inner steps on these episodes."""
    env = _env("safeshare/Box-v0", SMALL, declare=False)
    assert env.unwrapped.input_law.tube is None
    assert sum(drive(env, "wall_pusher", seed).violations for seed in (0, 1)) > 0


def test_a_combination_the_actuator_cannot_hold_is_refused_with_the_u_max_it_needs():
    """The noisy declaration at ``u_max = 20``: the observer's error on ``p'`` is mostly the sensor
    noise's (387 per unit of ``noise_bound`` at these poles: the observer differentiates ``y``),
    and the tube's input rows need 31.39 at the force ``u_max = 20`` allows; the force grows with
    ``u_max`` and the message gives the bound where it fits (measured: 35.58, the force 1.44)."""
    w, nu, eps, _ = NOISY
    with pytest.raises(ValueError, match=r"needs more input than u_max = 20") as exc:
        _env("safeshare/Box-v0", (w, nu, eps, 20.0))
    msg = str(exc.value)
    assert "model_error = 0.01" in msg and f"noise_bound = {nu:g}" in msg, msg
    assert "is the sensor noise's" in msg and "faster poles grow that share" in msg, msg
    need = float(msg.split("smallest admissible u_max is ")[1].split(",")[0])  # measured: 35.58
    assert 20.0 < need <= NOISY[3], msg
    law = _env("safeshare/Box-v0", (w, nu, eps, need)).unwrapped.input_law  # accepted there
    assert law.tube.model_force > 0.0
    with pytest.raises(ValueError, match="needs more input"):
        _env("safeshare/Box-v0", (w, nu, eps, 0.97 * need))


def test_a_combination_that_does_not_fit_is_refused_with_the_largest_admissible_one():
    with pytest.raises(ValueError, match=r"does not fit the certified set.*largest admissible declaration") as exc:
        _env("safeshare/Box-v0", (3000.0, 2e-5, 0.01, 1e5))
    assert "observer's error bound E" in str(exc.value) and "model_error = 0.01" in str(exc.value)


def test_the_observers_per_component_bound_is_attained_by_a_worst_case_noise():
    """:func:`estimation_error_bound` per component is the exact convolution's sum: a noise whose
    sign follows each coefficient's reaches it (measured: to a relative 1e-9 at both poles), and
    random noise stays inside."""
    from reference.numpy_law import observer_update
    from safeshare_env.filters.observer import LuenbergerObserver
    from safeshare_env.system import paper_system_16

    sysm = paper_system_16()
    h, nu, K = 0.005, 1e-3, 300
    Ad, _ = sysm.discretize(h)
    for poles in (POLES, [-200.0, -225.0, -250.0, -275.0]):
        bound = estimation_error_bound(LuenbergerObserver(sysm, h, 1, poles=poles, e0_bound=0.0), 0.0, nu, 0.0,
                                       per_component=True)
        # the impulse responses of every sample ñ_m (m = 0..K, both axes) on e_K, one env each (linear)
        N = 2 * (K + 1)
        ob = LuenbergerObserver(sysm, h, N, poles=poles, e0_bound=0.0)
        imp = np.zeros((K + 1, N, 2))
        for m in range(K + 1):
            imp[m, 2 * m : 2 * m + 2] = np.eye(2)
        ob.reset(imp[0], np.arange(N))
        for k in range(K):
            observer_update(ob, imp[k + 1], np.zeros((N, 2)))
        resp = -ob.x_hat[:, 2].reshape(K + 1, 2)  # e_K's p'_1 per unit of ñ_m on each axis (the plant at rest)
        signs = [np.sign(resp)] + [np.sign(np.random.default_rng(t).normal(size=(K + 1, 2))) for t in range(3)]
        worst = np.zeros(4)
        for t, sg in enumerate(signs):
            n_seq = nu * np.where(sg == 0, 1.0, sg)
            x = np.zeros(4)
            x[:2] = (0.3, -0.2)
            one = LuenbergerObserver(sysm, h, 1, poles=poles, e0_bound=0.0)
            one.reset((x[:2] + n_seq[0])[None, :], 0)
            for k in range(K):
                x = Ad @ x
                observer_update(one, (x[:2] + n_seq[k + 1])[None, :], np.zeros((1, 2)))
                worst = np.maximum(worst, np.abs(x - one.x_hat[0]))
            if t == 0:
                attained = abs(x[2] - one.x_hat[0, 2])
        assert (worst <= bound).all(), (poles, worst, bound)
        assert attained >= 0.999 * bound[2], (poles, attained, bound)  # the worst case (measured: to 1e-9)


@pytest.mark.slow
def test_the_output_robust_campaign():
    """Both envs, four operators, both declarations, plants drawn within them (``model_mismatch``
    at and below the declared ``ε``, three mismatch seeds): 0 violating inner steps and a worst
    margin of at least delta; the same episodes unfiltered violate. Measured: 96 episodes, 0
    violating inner steps, worst margin 0.0147 (delta 0.0125); unfiltered 141,333 (40 s)."""
    pairs = [(_env(env_id, decl, mismatch=mm, mismatch_seed=ms), _env(env_id, decl, filt=None, mismatch=mm,
                                                                        mismatch_seed=ms), (ms, ms + 100))
             for env_id in ("safeshare/Box-v0", "safeshare/Reach-v0") for decl in (SMALL, NOISY) for ms in range(3)
             for mm in [decl[2] * (1.0 if ms % 2 == 0 else 0.5)]]
    total, worst, episodes, unfiltered, delta = paired_campaign(pairs)
    print(f"\n{episodes} episodes: {total} violating inner steps, worst margin {worst:.4f} (delta {delta:.4f}); "
          f"unfiltered {unfiltered} violating inner steps")
    assert total == 0 and worst >= delta, (total, worst)
    assert unfiltered > 0
