"""Bounded inputs (issue 23): the filter knows the actuator's bound, every input it applies is
within it, its certificate is a bounded-input one, and off the model it recovers with a bounded
push toward the interior instead of a throw.

Before (907f225, ``../shared/redteam/actuator_saturation.py``): the brake ignored ``u_max``;
Box-v0 needed ``u_max >= 80`` (80x its stick) for 0 violations, Reach-v0 120, Obstacle-v0 500.
A state at rest 0.1 mm past Box-v0's floor got ``u_s = 3.2e4`` and left at 162 m/s
(``emergency_kick_unit.py``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import agents
from evaluation.episodes import run_episode
from reference.numpy_law import NumpySharedControlLaw, numpy_filters

#: (env, u_max): a few times the stick, far below what the unbounded brake needed (80, 120, 500)
CASES = [("safeshare/Box-v0", 10.0), ("safeshare/Reach-v0", 15.0), ("safeshare/Obstacle-v0", 40.0)]


def _campaign(env: gym.Env, operator: str, seeds=range(2), steps: int = 200) -> tuple[int, float, float]:
    """``(violating inner steps, worst inner margin, largest step-mean |u_s|)`` over the seeds
    (the project's episode loop, :func:`evaluation.episodes.run_episode`)."""
    op = agents.make_operator(operator, env, seed=0)
    eps = [run_episode(env, op, seed, max_steps=steps) for seed in seeds]
    return (sum(e.violating_inner_steps for e in eps), min(e.min_margin for e in eps),
            max(e.peak_input for e in eps))


@pytest.mark.parametrize("env_id, u_max", CASES)
@pytest.mark.parametrize("operator", ["wall_pusher", "bang_bang"])
def test_a_saturated_actuator_keeps_p_inside(env_id, u_max, operator):
    env = gym.make(env_id, safety_filter="state", u_max=u_max)
    law = env.unwrapped.input_law
    assert law.u_max == u_max, "the filter takes the env's actuator bound"
    viol, worst, peak = _campaign(env, operator)
    assert viol == 0
    assert worst >= law.delta, (worst, law.delta)
    assert peak <= u_max
    # the same campaign unfiltered, with the same actuator, leaves P_a (else it proves nothing)
    if operator == "wall_pusher":
        assert _campaign(gym.make(env_id, u_max=u_max), operator)[0] > 0


def test_every_inner_input_is_within_the_declared_bound(monkeypatch):
    """The oracle law, called at every inner period: each ``u_s`` within ``u_max`` (declared to
    the filter only: the plant itself is not saturated, so nothing clips behind the filter),
    with a stick stronger than the bound (``input_scale = 12``)."""
    seen = []
    call = NumpySharedControlLaw.__call__

    def record(self, t, y, u_h, reference=None):
        u = call(self, t, y, u_h, reference)
        seen.append(float(np.max(np.abs(u))))
        return u

    monkeypatch.setattr(NumpySharedControlLaw, "__call__", record)
    with numpy_filters():
        env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"u_max": 9.0},
                       input_scale=12.0)
    assert env.unwrapped.u_max is None
    viol, worst, _ = _campaign(env, "wall_pusher", seeds=[0], steps=120)
    assert viol == 0 and worst > 0.0
    assert len(seen) == 120 * env.unwrapped.n_inner
    assert max(seen) <= 9.0
    assert max(seen) > 8.9, "the wall pusher must drive the filter to its bound"


def test_a_start_the_bound_cannot_brake_is_refused_with_the_bound_it_needs():
    env = gym.make("safeshare/Box-v0", safety_filter="state", u_max=2.0)
    # at rest at (3, 3.9): the springs need |G p|_inf = 9.0 to hold it
    with pytest.raises(ValueError, match=r"bounded-input certified set.*more than u_max = 2.*use u_max >= 9"):
        env.reset(seed=0, options={"p0": [3.0, 3.9], "v0": [0.0, 0.0]})
    env.reset(seed=0, options={"p0": [0.5, 0.5], "v0": [0.0, 0.0]})  # |G p| = 1.2: certified


def test_a_bound_that_cannot_hold_any_state_is_refused_with_the_smallest_admissible_one():
    S = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    T = np.array([-11.0, 9.0, -11.0, 9.0])  # the square [9, 11]^2, far from the springs' rest
    with pytest.raises(ValueError, match=r"certified set is empty; use u_max >= 9\.0"):
        gym.make("safeshare/Box-v0", safety_filter="state", M=np.eye(2), K=np.eye(2), G=np.eye(2), S=S, T=T,
                 u_max=5.0)


@pytest.mark.parametrize("u_max", [None, 30.0])
@pytest.mark.parametrize("floor_row", [1e-4, 0.0, -1e-3])
def test_a_state_off_the_certified_set_recovers_without_a_throw(floor_row, u_max):
    """At rest past Box-v0's floor ``p2 >= -0.5`` (or inside it, closer than ``delta``), stick
    idle: one period later the state moves inward, no faster than the recovery's rate, and its
    stopping point is near the floor, not at the ceiling (before: ``u_s = 3.2e4``, 162 m/s,
    stopping 13 mm short of the ceiling). Unbounded, the input is the recovery's at rest
    (docs/math.md#off-the-model-recovery-without-a-throw): the clamped barrier ``|z| / delta``, the
    rate driven to ``z`` at ``1 / delta`` and ``eta |z|``, ``|z| = ln(eps / delta)``, on unit mass,
    plus the springs' hold ``G p``."""
    env = gym.make("safeshare/Box-v0", safety_filter="state", u_max=u_max, dt=0.005)
    base = env.unwrapped
    law = base.input_law
    env.reset(seed=0, options={"p0": [1.0, 0.0], "v0": [0.0, 0.0]})
    base.state = np.array([1.0, -0.5 - floor_row, 0.0, 0.0])
    hold = np.abs(base.system.G @ base.state[:2]).max()
    recovery = (2.0 / law.delta + law.eta) * math.log(law.eps / law.delta) + hold
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    u_s = np.abs(info["u_s"]).max()
    p, v = base.state[:2], base.state[2:]
    stop = p + law.cert.D @ v
    assert u_s <= (u_max or recovery * (1.0 + 1e-6)), (u_s, recovery)
    settle = math.log(law.eps / law.delta) * (law.eta + 2 / law.delta) / (law.eta + 1 / law.delta)
    assert np.linalg.norm(v) <= settle  # the recovery's settled rate, 2.7 m/s (measured: 1.15 after one period)
    assert v[1] >= 0.0 and stop[1] < -0.4  # toward the interior, and no farther than needed


@pytest.mark.parametrize(
    "env_id, filt, axis, fk",
    [
        ("safeshare/Obstacle-v0", "state", {"model_mismatch": 0.1}, None),
        ("safeshare/Box-v0", "state", {"disturbance": 50.0}, None),
        ("safeshare/Reach-v0", "state", {"measurement_noise": 0.01}, None),
        ("safeshare/Obstacle-v0", "state", {"measurement_noise": 0.01}, None),
        ("safeshare/Reach-v0", "output", {"model_mismatch": 0.005}, {"initial_error_bound": 0.05}),
        ("safeshare/Box-v0", "output", {"model_mismatch": 0.005}, {"initial_error_bound": 0.05}),
        ("safeshare/Reach-v0", "output", {"measurement_noise": 1e-4}, {"initial_error_bound": 0.05}),
    ],
)
def test_off_the_model_the_filter_stays_bounded(env_id, filt, axis, fk):
    """``../shared/redteam/robustness_axes_kick.py``'s cases, undeclared to the filter (nothing is
    guaranteed there): no divergence, bounded speeds and inputs, and -- measured, kept as a
    regression -- at most a shallow violation (before: 685 m/s to 1e6 m/s, |u_s| up to 2.5e9, up
    to 60 violating inner steps 4.0 deep)."""
    viol, worst, speed, peak = 0, math.inf, 0.0, 0.0
    for seed in range(2):
        kw = dict(axis, mismatch_seed=seed) if "model_mismatch" in axis else axis
        env = gym.make(env_id, safety_filter=filt, filter_kwargs=fk, **kw)
        base = env.unwrapped
        for name in ("wall_pusher", "bang_bang"):
            op = agents.make_operator(name, env, seed=seed)
            obs, _ = env.reset(seed=seed)
            op.reset(seed=seed)
            while True:
                obs, _, term, trunc, info = env.step(op.predict(obs)[0])
                viol += info["inner_violations"]
                worst = min(worst, info["min_inner_margin"])
                speed = max(speed, float(np.linalg.norm(base.state[base.n :])))
                peak = max(peak, float(np.max(np.abs(info["u_s"]))))
                assert not info.get("diverged", False)
                if term or trunc:
                    break
    assert speed < 100.0 and peak < 2e3, (speed, peak)  # measured: up to 63 m/s and 880
    assert worst > -0.05, (viol, worst)  # shallow where it leaves at all (Obstacle-v0, 10% mismatch)


@pytest.mark.parametrize("seed", [1, 0])
def test_an_undeclared_force_beyond_the_law_is_not_a_throw_on_obstacles(seed):
    """Robust campaign seed 2, case 5, told nothing: Obstacle-v0 under a push of 60 sticks toward
    the nearest face, no actuator bound. The force drives the state out of ``P_a`` (nothing is
    guaranteed there); the recovery keeps the speed at what the force itself makes and the input
    at what holds it. Before: the group {top row, diamond face} coupled the top row's recovery,
    and the reference's rates times ``rho = 1000`` on the far face, into a run along ``x``:
    speed 2.27e4, ``|u_s|`` 1.5e4 sticks (seed 1)."""
    env = gym.make("safeshare/Obstacle-v0", safety_filter="state", disturbance=1192.4, disturbance_mode="wall")
    stick = float(env.unwrapped.input_scale)
    ep = run_episode(env, agents.make_operator("wall_pusher", env, seed=seed), seed)
    assert ep.violating_inner_steps > 0 and not ep.diverged  # the force wins, and nothing diverges
    # the plant's own speed under 60 sticks before the filter acts is 281 (seed 0); measured 72 / 281
    assert ep.peak_speed < 300.0, ep.peak_speed
    assert ep.peak_input / stick < 200.0, ep.peak_input / stick  # measured 90 / 140 (the force: 60)


def test_an_input_beyond_the_bound_is_never_passed_even_when_the_brake_exceeds_it():
    """Off the certified set the brake itself can exceed ``u_max``; a row the brake leaves
    outside accepts an input that moves it no farther out (recovery), but the applied input is a
    hard bound: ``θ = 0`` and the brake saturated, not an operator input above the bound."""
    from reference import kernels

    law = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"u_max": 20.0}).unwrapped.input_law
    cert = law.cert
    y = np.array([[1.0, 1.0, 0.0, -5.0]])  # falling at 5 m/s: the brake needs |F y| of about 200
    u_b = y @ cert.F.T
    assert np.abs(u_b).max() > 20.0
    u_nom = 0.5 * u_b  # between the bound and the brake, on the brake's side
    theta, u, _ = kernels.limit(cert, y, u_nom, np.ones((1, len(cert.S)), dtype=bool))
    assert theta[0] == 0.0
    assert np.abs(u).max() <= 20.0


def test_the_paper_law_without_the_certificate_also_keeps_the_bound():
    env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"u_max": 0.5, "guard": False})
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.ones(2, np.float32))
        assert np.abs(info["u_s"]).max() <= 0.5


def _output_brake_need(env_id: str, u_max: float, seeds=range(6), steps: int = 80) -> tuple[float, int, float, int]:
    """Output feedback with ``u_max``, starts moving at up to the declared initial error
    (``|v(0)| <= 0.99 e_0``, the observer starting at ``v̂ = 0``), ``wall_pusher``: ``(largest
    brake need of the estimate minus u_max at a step's end, violating inner steps, worst inner
    margin, refused starts)``."""
    env = gym.make(env_id, safety_filter="output", u_max=u_max, filter_kwargs={"initial_error_bound": 0.05})
    cert = env.unwrapped.input_law.cert
    over, viol, worst, refused = -math.inf, 0, math.inf, 0
    for seed in seeds:
        v0 = np.random.default_rng(seed).uniform(-0.0495, 0.0495, size=env.unwrapped.n)
        try:
            obs, _ = env.reset(seed=seed, options={"v0": v0})
        except ValueError:
            refused += 1
            continue
        op = agents.make_operator("wall_pusher", env, seed=seed)
        op.reset(seed=seed)
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(op.predict(obs)[0])
            over = max(over, float(cert.input_need(np.asarray(info["estimate"])[None])[0]) - u_max)
            viol += info["inner_violations"]
            worst = min(worst, info["min_inner_margin"])
            assert np.abs(info["u_s"]).max() <= u_max
            if term or trunc:
                break
    return over, viol, worst, refused


@pytest.mark.parametrize("env_id, u_max", [("safeshare/Box-v0", 10.0), ("safeshare/Reach-v0", 8.0)])
def test_output_feedback_keeps_the_brake_of_its_estimate_within_the_bound(env_id, u_max, monkeypatch):
    """The output filter brakes from its estimate, whose next value is the prediction plus the
    observer's correction ``(A_d - Φ) e_k``; with the budget of the corrected estimate
    (``OutputFeedbackLaw._setup_input_budget``) the estimate's brake stays within ``u_max`` at
    every step, so the bounded-input induction holds under output feedback too. Without the
    budget the same campaign takes the estimate's brake beyond the bound (measured: by 0.018),
    where the proof no longer applies."""
    over, viol, worst, refused = _output_brake_need(env_id, u_max)
    assert refused < 6
    assert over <= 0.0, over
    assert viol == 0 and worst >= 0.01, (viol, worst)

    from safeshare_env.filters.output_feedback import OutputFeedbackLaw

    def no_budget(self, q):
        self._w_budget = self._w_jump = np.zeros(3 * self.n)

    monkeypatch.setattr(OutputFeedbackLaw, "_setup_input_budget", no_budget)
    assert _output_brake_need(env_id, u_max)[0] > 1e-3
