"""The robust tube (issue 23): a declared disturbance and sensor noise, certified.

Inside the declaration: 0 violating inner steps and a worst margin of at least ``delta``, for
any operator, with the worst-case disturbance (toward the nearest face at every step); the
same plant without the declaration, or without the filter, leaves ``P_a``. A declaration the
tube cannot hold is refused with the largest admissible one. The campaign at scale is
``-m slow`` (``python evaluate.py campaign --robust``).
"""

from __future__ import annotations

import dataclasses


import gymnasium as gym
import numpy as np
import pytest

import agents
from evaluation.episodes import run_episode
from evaluation.robust_campaign import run_robust_campaign
from test_kernels import _compare, _run


def _drive(env: gym.Env, operator: str = "wall_pusher", seeds=range(2), steps: int = 200) -> tuple[int, float]:
    """``(violating inner steps, worst inner margin)`` over the seeds (:func:`run_episode`)."""
    op = agents.make_operator(operator, env, seed=0)
    eps = [run_episode(env, op, seed, max_steps=steps) for seed in seeds]
    return sum(e.violating_inner_steps for e in eps), min(e.min_margin for e in eps)


WALL = {"disturbance": 300.0, "disturbance_mode": "wall"}  # 300x Box-v0's stick, toward the nearest face


@pytest.mark.parametrize("operator", ["wall_pusher", "bang_bang"])
def test_a_declared_worst_case_disturbance_is_certified(operator):
    env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": 300.0}, **WALL)
    viol, worst = _drive(env, operator)
    assert viol == 0 and worst >= env.unwrapped.input_law.delta, worst


def test_the_same_disturbance_undeclared_leaves_the_set():
    """What makes the declared test mean something: the nominal brake holds the stopping point,
    and a persistent push moves it (about d / (m k_b) per second)."""
    assert _drive(gym.make("safeshare/Box-v0", safety_filter="state", **WALL), seeds=[0])[0] > 0
    assert _drive(gym.make("safeshare/Box-v0", **WALL), seeds=[0])[0] > 0


def test_declared_noise_and_disturbance_together_are_certified():
    env = gym.make("safeshare/Reach-v0", safety_filter="state",
                   filter_kwargs={"disturbance_bound": 20.0, "noise_bound": 0.01},
                   disturbance=20.0, disturbance_mode="wall", measurement_noise=0.01, noise="bounded")
    law = env.unwrapped.input_law
    assert law.tube.gap > 0.0 and law.tube.alpha > 0.0
    for op in ("wall_pusher", "bang_bang", "velocity_pusher"):
        viol, worst = _drive(env, op, seeds=[3])
        assert viol == 0 and worst >= law.delta, (op, worst)


def test_a_declaration_the_tube_cannot_hold_is_refused_with_the_largest_admissible_one():
    with pytest.raises(ValueError, match=r"does not fit the certified set.*largest admissible declaration") as exc:
        gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": 1e5})
    bound = float(str(exc.value).split("disturbance_bound <= ")[1].split(",")[0])
    assert 1e3 < bound < 1e5
    gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": 0.98 * bound})


def test_what_the_tube_does_not_cover_is_refused_by_name():
    with pytest.raises(ValueError, match=r"needs the certificate \(guard=True\)"):
        gym.make("safeshare/Obstacle-v0", safety_filter="output", filter_kwargs={"disturbance_bound": 1.0, "guard": False})
    with pytest.raises(ValueError, match="actuator bound only"):  # (output feedback: tests/test_output_model_error.py)
        gym.make("safeshare/Box-v0", safety_filter="output", filter_kwargs={"model_error": 0.01})
    with pytest.raises(ValueError, match="disturbance_bound"):
        gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": -1.0})


@pytest.mark.parametrize("u_max", [None, 200.0])
def test_the_compiled_tube_equals_the_numpy_reference(u_max):
    kw = dict(disturbance=30.0, disturbance_mode="wall", measurement_noise=0.004, noise="bounded", u_max=u_max)
    fk = {"disturbance_bound": 30.0, "noise_bound": 0.004}
    a = _run("safeshare/Box-v0", "state", "compiled", "bang_bang", seed=2, steps=100, law_kw=fk, **kw)
    b = _run("safeshare/Box-v0", "state", "numpy", "bang_bang", seed=2, steps=100, law_kw=fk, **kw)
    assert any(step[2]["intervened"] for step in a[0])
    _compare(a, b)


def test_without_a_declaration_the_law_is_unchanged():
    law = gym.make("safeshare/Box-v0", safety_filter="state").unwrapped.input_law
    assert law.tube is None and not law.cert.f0.any()
    np.testing.assert_array_equal(law.S, gym.make("safeshare/Box-v0").unwrapped.set.rows.S)


def test_the_robust_campaign_prefix():
    """The campaign's first cases, state feedback only (``-m slow``: 10,000 episodes per arm)."""
    totals, cases, refused = run_robust_campaign(3, episodes_per_case=2, seed=0, max_steps=120,
                                                 measurements=("state",))
    assert len(cases) + refused == 3 and totals["declared"].episodes == 2 * len(cases) - totals["declared"].refused_starts
    assert all(c.measurement == "state" for c in cases)
    assert totals["declared"].violating_inner_steps == 0 and totals["declared"].worst_margin > 0.0
    assert totals["unfiltered"].violating_inner_steps > 0


def test_the_robust_campaign_draws_output_cases():
    """An output case of the default campaign (both feedback modes): case 4 of seed 0 is Box-v0
    under the output filter with all three declared (measured: w = 15.7, ν = 2.0e-5, ε = 0.0079,
    u_max = 165; declared 0 violating inner steps, worst margin 0.0183; unfiltered 2,196). The
    mode is drawn from its own stream: the plant and the disturbance are the state campaign's."""
    from evaluation.robust_campaign import RobustCampaign, _arm_env, run_robust_case, summary_lines

    case, tot = run_robust_case(0, 4, episodes_per_case=2, max_steps=120, arms=("declared", "unfiltered"))
    assert case.measurement == "output" and case.refused_declarations == 0
    assert case.disturbance_bound > 0.0 and case.noise_bound > 0.0 and case.model_error > 0.0
    env = _arm_env(case, "declared", 3.0)
    law = env.unwrapped.input_law
    assert law.measurement == "output" and law.tube is not None and law.tube.model_force > 0.0
    assert tot["declared"].episodes == 2 and tot["declared"].violating_inner_steps == 0
    assert tot["declared"].worst_margin >= law.delta
    assert tot["unfiltered"].violating_inner_steps > 0
    lines = summary_lines(RobustCampaign(tot, [case], []))
    assert any(line.startswith("| output | declared | 2 |") for line in lines), lines
    with pytest.raises(ValueError, match="measurements must be some of"):
        run_robust_campaign(1, measurements=("estimate",))


def test_the_robust_campaign_draws_obstacle_cases():
    """A state case on the non-convex set: case 13 of seed 1 is Obstacle-v0 with all three declared
    behind an actuator bound (drawn w = 3,950 halved twice to 987, ν = 2.9e-5, ε = 0.002; measured:
    declared 0 violating inner steps, worst margin 0.0181; undeclared 2,228, unfiltered 1,519).
    Which cases are Obstacle-v0 comes from its own stream: the other cases are unchanged."""
    from evaluation.robust_campaign import OBSTACLE_ID, RobustCampaign, robust_case, run_robust_case, summary_lines

    case, tot = run_robust_case(1, 13, episodes_per_case=2, max_steps=120, arms=("declared", "undeclared", "unfiltered"))
    assert case.env_id == OBSTACLE_ID and case.measurement == "state" and case.model_error > 0.0
    assert case.env_kwargs["u_max"] > 0.0 and case.refused_declarations < 3
    assert tot["declared"].episodes == 2 and tot["declared"].violating_inner_steps == 0
    assert tot["declared"].worst_margin > 0.0
    assert tot["undeclared"].violating_inner_steps > 0 and tot["unfiltered"].violating_inner_steps > 0
    lines = summary_lines(RobustCampaign(tot, [case], []))
    assert any(line.startswith("- of them on Obstacle-v0") for line in lines), lines
    only_declared = dataclasses.replace(case, totals={"declared": tot["declared"]})  # past --comparison-cases
    lines = summary_lines(RobustCampaign(tot, [only_declared], []))
    assert any("unfiltered 0 episodes" in line for line in lines), lines
    plain = robust_case(1, 13, obstacle_fraction=0.0)
    assert plain.env_id != OBSTACLE_ID
    assert robust_case(1, 12, obstacle_fraction=0.0).disturbance_bound == robust_case(1, 12).disturbance_bound


def test_the_robust_campaign_cli_with_output_cases(tmp_path):
    """``campaign --robust --measurement output``: the feedback mode in robust.md and robust.json
    (seed 22's first case: Box-v0 under the output filter); ``--comparison-cases 0``: the declared
    arm alone."""
    import json

    from evaluate import main

    out = tmp_path / "r"
    assert main(["campaign", "--robust", "--measurement", "output", "--seed", "22", "--episodes", "1",
                 "--episodes-per-case", "1", "--max-steps", "40", "--comparison-cases", "0", "--out", str(out),
                 "--quiet"]) == 0
    doc = json.loads((out / "robust.json").read_text())
    assert doc["comparison_cases"] == 0 and doc["by_feedback"]["output"]["unfiltered"]["episodes"] == 0
    assert doc["measurements"] == ["output"] and set(doc["by_feedback"]) == {"output"}
    assert doc["cases"] + doc["refused_cases"] == 1 and doc["declarations"][0][1] == "output"
    assert doc["by_feedback"]["output"]["declared"]["violating_inner_steps"] == 0
    assert "| output | declared |" in (out / "robust.md").read_text()
    with pytest.raises(SystemExit):
        main(["campaign", "--robust", "--measurement", "state,estimate", "--out", str(out)])


@pytest.mark.slow
def test_the_robust_campaign_at_scale():
    """10,000 declared episodes, about half of the cases under output feedback, a tenth on
    Obstacle-v0 (2 workers); the arms that must violate on the first 100 cases."""
    camp = run_robust_campaign(1250, episodes_per_case=8, seed=0, workers=2, arms=("declared", "undeclared", "unfiltered"),
                               comparison_cases=100)
    d, others = camp.totals["declared"], camp.totals
    assert d.episodes + d.refused_starts >= 9_000, d.episodes
    assert d.violating_inner_steps == 0 and d.worst_margin > 0.0, (d.failures[:5], d.worst_margin)
    assert any(c.env_id == "safeshare/Obstacle-v0" and c.measurement == "output" for c in camp.cases)
    assert others["undeclared"].violating_inner_steps > 0
    assert others["unfiltered"].violating_inner_steps > 0


@pytest.mark.parametrize("operator", ["wall_pusher", "bang_bang"])
def test_the_tube_with_an_actuator_bound_is_certified_and_bounded(operator):
    """A declared disturbance and noise with ``u_max``: the robust backup's inputs along its own
    stop are bounded by its four corners (tube.py, *Bounded inputs*)."""
    env = gym.make("safeshare/Reach-v0", safety_filter="state",
                   filter_kwargs={"disturbance_bound": 10.0, "noise_bound": 0.002},
                   disturbance=10.0, disturbance_mode="wall", measurement_noise=0.002, noise="bounded", u_max=80.0)
    law = env.unwrapped.input_law
    viol, worst = _drive(env, operator, seeds=[0, 1])
    assert viol == 0 and worst >= law.delta


def test_the_corners_add_up_to_the_input_now():
    """``u_rb = (U_0 + U_1) + (U_0 + U_2) - U_0``, ``U_0 = F_p c`` (the hold at the centre)."""
    env = gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": 5.0}, u_max=60.0)
    cert, tube = env.unwrapped.input_law.cert, env.unwrapped.input_law.tube
    n = 2
    y = np.random.default_rng(0).normal(size=(5, 2 * n))
    now, c10, c01 = (y @ cert.Wr[k * n : (k + 1) * n].T + cert.w0[k * n : (k + 1) * n] for k in range(3))
    np.testing.assert_allclose(now, y @ tube.F_r.T + tube.f0, atol=1e-9)
    u0 = c10 + c01 - now
    np.testing.assert_allclose(u0, np.broadcast_to(u0[0], u0.shape), atol=1e-9)  # a constant


def test_an_actuator_too_weak_for_the_declaration_is_refused_with_the_smallest_admissible_bound():
    with pytest.raises(ValueError, match=r"needs more input than u_max = 10.*smallest admissible u_max is (\d+\.?\d*)") as exc:
        gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": 5.0}, u_max=10.0)
    need = float(str(exc.value).split("smallest admissible u_max is ")[1].split(" ")[0])
    gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"disturbance_bound": 5.0}, u_max=1.01 * need)


@pytest.mark.parametrize("mismatch_seed", [0, 1])
def test_a_declared_model_error_is_certified(mismatch_seed):
    """``model_error`` (the env's ``model_mismatch``, with ``u_max``): its equivalent force joins
    the declaration, with the speed bound the tube's input rows give."""
    env = gym.make("safeshare/Reach-v0", safety_filter="state",
                   filter_kwargs={"model_error": 0.02, "disturbance_bound": 5.0}, model_mismatch=0.02,
                   mismatch_seed=mismatch_seed, u_max=100.0, disturbance=5.0, disturbance_mode="wall")
    law = env.unwrapped.input_law
    assert law.tube.model_force > 0.0
    for op in ("wall_pusher", "bang_bang"):
        viol, worst = _drive(env, op, seeds=[mismatch_seed])
        assert viol == 0 and worst >= law.delta, (op, worst)


def test_a_model_error_without_an_actuator_bound_is_refused():
    with pytest.raises(ValueError, match="actuator bound only"):
        gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"model_error": 0.01})
    with pytest.raises(ValueError, match="model_error"):
        gym.make("safeshare/Box-v0", safety_filter="state", filter_kwargs={"model_error": -0.01}, u_max=50.0)


def test_the_integral_norm_bounds_the_integral():
    import scipy.linalg

    from safeshare_env.filters.uncertainty import integral_norm
    from safeshare_env.system import paper_system_16

    sysm = paper_system_16()
    h = 0.005
    H = np.random.default_rng(1).normal(size=(6, 4))
    bound = integral_norm(H, sysm.A, sysm.B, h)
    s = (np.arange(2000) + 0.5) * h / 2000  # a fine midpoint rule of the same integral
    fine = sum(np.abs(H @ scipy.linalg.expm(sysm.A * t) @ sysm.B).sum(axis=1) for t in s) * h / 2000
    assert (bound >= fine).all() and (bound <= 1.1 * fine).all(), (bound, fine)


# -- output feedback: the tube on the estimate, with the observer's error bound as its noise -------
P_FAST = [-40.0, -45.0, -50.0, -55.0]


def test_the_observers_error_bound_holds_under_the_declaration():
    """:func:`estimation_error_bound` against the observer driven by bounded disturbances and
    noise that flip sign at random (and a constant push): the true error stays inside."""
    from reference.numpy_law import observer_update
    from safeshare_env.filters.observer import LuenbergerObserver
    from safeshare_env.filters.uncertainty import estimation_error_bound
    from safeshare_env.system import paper_system_16

    sysm = paper_system_16()
    h, w, nu, e0 = 0.005, 2.0, 1e-3, 0.01
    ob = LuenbergerObserver(sysm, h, 1, poles=P_FAST, e0_bound=e0)
    bound = estimation_error_bound(ob, e0, nu, w)
    Ad, Bd = sysm.discretize(h)
    rng = np.random.default_rng(0)
    worst = 0.0
    for trial in range(6):
        x = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-e0, e0, 2)])
        n0 = rng.uniform(-nu, nu, 2)
        ob.reset((x[:2] + n0)[None, :], 0)
        u = np.zeros(2)
        for k in range(600):
            d = w * (np.sign(rng.normal(size=2)) if trial % 2 else np.ones(2))
            x = Ad @ x + Bd @ (u + d)
            y = x[:2] + rng.uniform(-nu, nu, 2) * (1.0 if trial % 3 else np.sign(rng.normal()))
            observer_update(ob, y[None, :], u[None, :])
            worst = max(worst, float(np.max(np.abs(x - ob.x_hat[0]))))
    assert 0.0 < worst <= bound, (worst, bound)


def test_the_output_filter_with_a_declared_noise_is_certified():
    env = gym.make("safeshare/Reach-v0", safety_filter="output",
                   filter_kwargs={"noise_bound": 1e-4, "initial_error_bound": 0.01},
                   measurement_noise=1e-4, noise="bounded")
    law = env.unwrapped.input_law
    assert law.tube is not None and law.tube.noise_bound > 1e-4  # the observer's error bound, not the sensor's
    for op in ("wall_pusher", "bang_bang"):
        viol, worst = _drive(env, op, seeds=[0])
        assert viol == 0 and worst >= law.delta, (op, worst)


def test_the_output_filter_with_a_declared_disturbance_is_certified():
    env = gym.make("safeshare/Box-v0", safety_filter="output",
                   filter_kwargs={"disturbance_bound": 0.5, "initial_error_bound": 0.01, "observer_poles": P_FAST},
                   disturbance=0.5, disturbance_mode="wall")
    viol, worst = _drive(env, "wall_pusher", seeds=[0, 1])
    assert viol == 0 and worst >= env.unwrapped.input_law.delta


def test_the_compiled_output_tube_equals_the_numpy_reference():
    kw = dict(measurement_noise=1e-4, noise="bounded")
    fk = {"noise_bound": 1e-4, "initial_error_bound": 0.01}
    a = _run("safeshare/Reach-v0", "output", "compiled", "bang_bang", seed=2, steps=100, law_kw=fk, **kw)
    b = _run("safeshare/Reach-v0", "output", "numpy", "bang_bang", seed=2, steps=100, law_kw=fk, **kw)
    assert any(step[2]["intervened"] for step in a[0])
    _compare(a, b, tol=1e-6)  # as the robustness axes' output case (test_kernels)
