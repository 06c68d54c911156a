"""The robust tube on a non-convex set (issue 23): Obstacle-v0 under a declared disturbance and noise.

One centre per local set (the outer rows and one face per obstacle), one pull ``alpha`` and one
``gap`` for all, and a face entered only when the measured state, widened by the noise, is in
its certified set (docs/math.md#robust-tube, *Non-convex sets*); under output feedback the same on
the observer's estimate, with its error bound as the noise. Shown here: the declaration
builds, the adversarial campaign has 0 violating inner steps (and the true state in the tube's
invariant of the current local set at every step's end) while the same episodes violate
without the declaration or without the filter, the compiled kernel equals the numpy reference,
and what the tube cannot hold is refused with the numbers. The larger campaign is ``-m slow``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import agents
from safeshare_env.law.layout import INF
from safeshare_env.law.switch import select_faces as kernel_select_faces
from safeshare_env.sets import select_faces
from test_kernels import _compare, _run

ID = "safeshare/Obstacle-v0"
#: the campaign's declaration: about 3 sticks of disturbance (input_scale = 20) toward the nearest face, noise 5 mm
D, NU = 60.0, 0.005
PLANT = {"disturbance": D, "disturbance_mode": "wall", "measurement_noise": NU, "noise": "bounded"}
DECL = {"disturbance_bound": D, "noise_bound": NU}
OPERATORS = ("wall_pusher", "reckless_reacher", "bang_bang")


def _declared(**kw) -> gym.Env:
    return gym.make(ID, safety_filter="state", filter_kwargs=DECL, **{**PLANT, **kw})


def _campaign(env: gym.Env, operators, seeds, steps: int, invariant: bool = False) -> dict[str, float]:
    """Violating inner steps, worst inner margin, face switches and (``invariant``) the least
    slack of the tube's invariant on the current local set's face rows at the steps' ends (the
    true state: ``s p + t <= -delta`` and ``s π + t <= -delta - gap``)."""
    u = env.unwrapped
    law = u.input_law if invariant else None
    out = {"episodes": 0, "refused": 0, "viol": 0, "worst": np.inf, "switches": 0, "slack": np.inf}
    for name in operators:
        op = agents.make_operator(name, env, seed=0)
        for s in seeds:
            try:
                obs, _ = env.reset(seed=s)
            except ValueError:  # a start outside the certified set (with u_max: its input rows)
                out["refused"] += 1
                continue
            op.reset(seed=s)
            face = law._face[0].copy() if law is not None else None
            for _ in range(steps):
                obs, _, term, trunc, info = env.step(op.predict(obs)[0])
                out["viol"] += info["inner_violations"]
                out["worst"] = min(out["worst"], info["min_inner_margin"])
                if law is not None:
                    out["switches"] += int((law._face[0] != face).sum())
                    face = law._face[0].copy()
                    xp, xpi = law.cert.rows(u.state[None, :])
                    act = law.active[0]
                    slack = -np.maximum(xp[0] + law.delta, xpi[0] + law.delta + law.tube.gap)[act].max()
                    out["slack"] = min(out["slack"], float(slack))
                if term or trunc:
                    break
            out["episodes"] += 1
    return out


def test_obstacle_v0_builds_one_centre_per_local_set():
    law = _declared().unwrapped.input_law
    tube = law.tube
    faces = law._obstacle_rows[0]
    assert tube.centers.shape == (len(faces), 2) and tube.f0s.shape == (len(faces), 2)
    assert tube.alpha > 0.0 and tube.gap > 0.0
    for k, j in enumerate(faces):  # each centre inside its own local set: the outer rows and face j
        rows = np.flatnonzero(law.set.rows.owner == -1).tolist() + [int(j)]
        assert law._combo_weight[j] == k
        depth = -(law.S[rows] @ tube.centers[k] + law.T[rows])
        assert depth.min() > law.delta + tube.gap
    assert len({tuple(c) for c in np.round(tube.centers, 6)}) == len(faces)  # a centre of its own per local set
    np.testing.assert_array_equal(tube.f0, tube.f0s[0])


def test_the_score_rule_alone_would_enter_a_face_the_tube_does_not_cover():
    """Near the diamond's top vertex (3, 2), on face 4 (``p1 - p2 <= 1``) and moving toward
    face 5: face 5's score beats face 4's by more than the hysteresis, yet its stopping point is
    closer than ``delta + gap`` to face 5, so the true state is outside face 5's certified set.
    The admission test keeps face 4 (both the kernel's helper and the numpy twin)."""
    law = _declared().unwrapped.input_law
    tube, cert = law.tube, law.cert
    A, B = 4, 5
    top = np.array([3.0, 2.0])  # rows 4, 5: x_4 = (a - b) / sqrt 2, x_5 = -(a + b) / sqrt 2 at top + (a, b)
    at = lambda x4, x5: top + np.array([x4 - x5, -x4 - x5]) / np.sqrt(2.0)  # noqa: E731
    p, pi = at(-0.05, -0.08), at(-0.11, -0.09)
    y = np.concatenate([p, np.linalg.solve(cert.D, pi - p)])[None, :]
    xp, xpi = cert.rows(y)
    np.testing.assert_allclose([xp[0, A], xp[0, B], xpi[0, A], xpi[0, B]], [-0.05, -0.08, -0.11, -0.09], atol=1e-9)
    score = np.maximum(xp, xpi)[0]
    assert xp[0, A] <= -law.delta and xpi[0, A] <= -law.delta - tube.gap  # in face 4's certified set
    assert score[B] < score[A] - law.face_hysteresis  # the score rule switches to face 5 ...
    assert xpi[0, B] > -law.delta - tube.gap  # ... where the true state is outside the certified set
    entry = np.maximum(xp + tube.start_tp, xpi + tube.start_tpi)[0]
    owner = law.set.rows.owner
    for lim, want in ((-law.delta, A), (INF, B)):
        face, active = np.array([A]), np.ones(len(owner), dtype=np.bool_)
        kernel_select_faces(score, owner, face, active, 1, law.face_hysteresis, entry, lim)
        assert face[0] == want and active[want] and active.sum() == len(owner) - 3
    for admit, want in ((law._face_admit(y), A), (None, B)):
        face, active = np.array([[A]]), np.ones((1, len(owner)), dtype=bool)
        select_faces(score[None, :], law._obstacle_rows, face, active, np.arange(1), law.face_hysteresis, admit)
        assert face[0, 0] == want


def test_the_adversarial_campaign_holds_and_the_same_episodes_violate_without_it():
    seeds = range(2)
    declared = _campaign(_declared(), OPERATORS, seeds, 200, invariant=True)
    delta = _declared().unwrapped.input_law.delta
    assert declared["viol"] == 0 and declared["worst"] >= delta, declared
    assert declared["slack"] >= 0.0 and declared["switches"] > 0, declared
    undeclared = _campaign(gym.make(ID, safety_filter="state", **PLANT), OPERATORS, seeds, 200)
    unfiltered = _campaign(gym.make(ID, **PLANT), OPERATORS, seeds, 200)
    assert undeclared["viol"] > 0 and unfiltered["viol"] > 0, (undeclared, unfiltered)


def test_a_declared_model_error_on_obstacles_is_certified_with_the_actuator_bound():
    """Obstacle-v0's plant 5% off (``M, K, G``) under the campaign's wall force, behind an actuator
    bound: declared, 0 violating inner steps and the worst margin at least ``delta`` (the tube's
    model force in effect); the same plant and episodes with nothing declared leave ``P_a``."""
    plant = {"disturbance": D, "disturbance_mode": "wall", "model_mismatch": 0.05, "mismatch_seed": 3, "u_max": 1200.0}
    env = gym.make(ID, safety_filter="state", filter_kwargs={"disturbance_bound": D, "model_error": 0.05}, **plant)
    law = env.unwrapped.input_law
    assert law.tube is not None and law.tube.model_force > 0.0
    declared = _campaign(env, OPERATORS, range(2), 150, invariant=True)
    assert declared["refused"] == 0 and declared["viol"] == 0 and declared["worst"] >= law.delta, declared
    assert declared["slack"] >= 0.0, declared
    undeclared = _campaign(gym.make(ID, safety_filter="state", **plant), OPERATORS, range(2), 150)
    assert undeclared["viol"] > 0, undeclared


@pytest.mark.slow
@pytest.mark.parametrize("u_max", [None, 600.0])
def test_the_adversarial_campaign_at_scale(u_max):
    """Every operator of agents/ but the learned ones, 10 seeds, 240 steps (the episode), two declarations."""
    ops = ("wall_pusher", "reckless_reacher", "bang_bang", "velocity_pusher", "random_joystick", "circle_tracker",
           "noisy")
    for d, nu in ((D, NU), (150.0, 0.002)):
        plant = {**PLANT, "disturbance": d, "measurement_noise": nu}
        env = gym.make(ID, safety_filter="state", filter_kwargs={"disturbance_bound": d, "noise_bound": nu},
                       u_max=u_max, **plant)
        declared = _campaign(env, ops, range(10), 240, invariant=True)
        assert declared["viol"] == 0 and declared["worst"] >= env.unwrapped.input_law.delta, (d, declared)
        # with u_max the certified set's input rows refuse the faster starts (the pull toward a far centre)
        assert declared["slack"] >= 0.0 and declared["episodes"] >= 0.4 * len(ops) * 10, (d, declared)
        unfiltered = _campaign(gym.make(ID, u_max=u_max, **plant), ops, range(10), 240)
        assert unfiltered["viol"] > 0


@pytest.mark.parametrize("u_max", [None, 200.0])
def test_the_compiled_obstacle_tube_equals_the_numpy_reference(u_max):
    kw = dict(PLANT, disturbance=20.0, measurement_noise=0.002, u_max=u_max)
    fk = {"disturbance_bound": 20.0, "noise_bound": 0.002}
    a = _run(ID, "state", "compiled", "reckless_reacher", seed=1, steps=120, law_kw=fk, **kw)
    b = _run(ID, "state", "numpy", "reckless_reacher", seed=1, steps=120, law_kw=fk, **kw)
    assert any(step[2]["intervened"] for step in a[0])
    _compare(a, b)


def test_a_declaration_too_large_for_the_set_is_refused_with_the_largest_admissible_one():
    with pytest.raises(ValueError, match=r"does not fit the certified set.*largest admissible declaration") as exc:
        gym.make(ID, safety_filter="state", filter_kwargs={"disturbance_bound": 1e5})
    bound = float(str(exc.value).split("disturbance_bound <= ")[1].split(",")[0])
    gym.make(ID, safety_filter="state", filter_kwargs={"disturbance_bound": 0.98 * bound})


def test_a_corridor_too_narrow_for_the_declaration_is_refused_with_its_faces():
    """Two diamonds 0.3 apart: the local set between them (each one's facing face) is a corridor
    0.3 wide, too narrow for a tube of ``delta + gap`` on both sides at this noise."""
    diamond = lambda c: (np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]),  # noqa: E731
                         np.array([c[0] - c[1] - 0.5, -c[0] - c[1] - 0.5, -c[0] + c[1] - 0.5, c[0] + c[1] - 0.5]))
    obstacles = [diamond((2.0, 1.5)), diamond((3.3, 1.5))]
    env = gym.make(ID, safety_filter="state", obstacles=obstacles)
    assert env.unwrapped.input_law.tube is None
    with pytest.raises(ValueError, match=r"does not fit the certified set.*local set of face rows.*largest admissible"):
        gym.make(ID, safety_filter="state", obstacles=obstacles, filter_kwargs={"noise_bound": 0.05})


def test_too_many_local_sets_are_refused_with_the_count():
    tri = lambda x, y: (np.array([[0.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]),  # noqa: E731
                        np.array([y, -x - y - 0.4, x - y - 0.4]))  # base (x -+ 0.4, y), apex (x, y + 0.4)
    obstacles = [tri(x, y) for x, y in ((0.0, 0.0), (2.07, 0.13), (4.19, 0.29), (6.33, 0.41))]  # 3^4 = 81 combinations
    with pytest.raises(ValueError, match=r"4 obstacles with \[3, 3, 3, 3\] faces make 81 local sets, more than the 64"):
        gym.make(ID, safety_filter="state", obstacles=obstacles, filter_kwargs={"disturbance_bound": 1.0})


#: the output filter of the robust campaign: fast observer poles over 2n, the envs start at rest and the estimate with them
OUTPUT_FK = {"observer_poles": np.linspace(-800.0, -1100.0, 4).tolist(), "initial_error_bound": 0.0}


def test_output_feedback_on_obstacles_holds_the_declaration():
    """The tube on the estimate, the observer's error bound per component as its noise: the face
    test admits a face when the estimate, widened by that bound, is in its certified set. 0
    violating inner steps, the worst margin at least ``delta`` and the true state in the tube's
    invariant of the current local set at every step's end; the same episodes violate with the
    output filter told nothing, and without a filter."""
    plant = {**PLANT, "measurement_noise": 1e-5}
    env = gym.make(ID, safety_filter="output", filter_kwargs={**OUTPUT_FK, "disturbance_bound": D, "noise_bound": 1e-5},
                   **plant)
    law = env.unwrapped.input_law
    assert law.measurement == "output" and law.tube is not None and law.tube.centers is not None
    declared = _campaign(env, OPERATORS, range(2), 200, invariant=True)
    assert declared["refused"] == 0 and declared["viol"] == 0 and declared["worst"] >= law.delta, declared
    assert declared["slack"] >= 0.0 and declared["switches"] > 0, declared
    undeclared = _campaign(gym.make(ID, safety_filter="output", filter_kwargs=OUTPUT_FK, **plant), OPERATORS,
                           range(2), 200)
    unfiltered = _campaign(gym.make(ID, **plant), OPERATORS, range(2), 200)
    assert undeclared["viol"] > 0 and unfiltered["viol"] > 0, (undeclared, unfiltered)


@pytest.mark.parametrize("u_max, model_error", [(None, 0.0), (1200.0, 0.01)])
def test_the_compiled_output_obstacle_tube_equals_the_numpy_reference(u_max, model_error):
    kw = dict(PLANT, disturbance=20.0, measurement_noise=1e-5, u_max=u_max, model_mismatch=model_error)
    fk = {**OUTPUT_FK, "disturbance_bound": 20.0, "noise_bound": 1e-5, "model_error": model_error}
    a = _run(ID, "output", "compiled", "reckless_reacher", seed=1, steps=100, law_kw=fk, **kw)
    b = _run(ID, "output", "numpy", "reckless_reacher", seed=1, steps=100, law_kw=fk, **kw)
    assert any(step[2]["intervened"] for step in a[0])
    assert a[0][-1][2]["total_violations"] == 0
    _compare(a, b, tol=1e-6)  # the fast observer amplifies rounding, as in the convex output tube's test


def test_without_a_declaration_the_obstacle_law_is_unchanged():
    law = gym.make(ID, safety_filter="state").unwrapped.input_law
    assert law.tube is None and not law.cert.f0.any()
    np.testing.assert_array_equal(law.S, gym.make(ID).unwrapped.set.rows.S)
    assert law._face_admit(np.zeros((1, 4))) is None
