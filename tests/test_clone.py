"""``bc:<dataset id>``: the behaviour clone of a drive recorded by play.py (agents.clone). A drive is
recorded headless as in tests/test_play.py; the fit is deterministic, cached (and fitted again
when the drive changes), imitates the drive on its own observations and from its own starts,
and drives evaluate.py under none and state; bad input is refused with a clear message."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

pytest.importorskip("torch")
from test_play import _script, datasets, pygame  # noqa: E402,F401  (the Minari path fixture and the event hook)

import gymnasium as gym  # noqa: E402

import play  # noqa: E402
from agents import resolve_operator  # noqa: E402
from agents.clone import CACHE_ENV, CloneConfig, ClonedOperator, cache_dir, fit_clone, training_pairs  # noqa: E402
from agents.replay import cached_drive  # noqa: E402
from evaluation.episodes import run_episode  # noqa: E402

DRIVE = "safeshare/Box/bc-v0"
FAST = CloneConfig(epochs=50)  # where only determinism or the cache is checked


@pytest.fixture(scope="module")
def bc_cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("bc_cache")
    old = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = str(path)
    yield path
    if old is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = old


@pytest.fixture(scope="module")
def drive(datasets, bc_cache):
    """4 s on Box-v0 unfiltered, seeds 3 and 4: right, up, left, a restart, down, right; 80 steps."""
    K = pygame
    events = {
        0: [(K.KEYDOWN, {"key": K.K_RIGHT})],
        12: [(K.KEYUP, {"key": K.K_RIGHT}), (K.KEYDOWN, {"key": K.K_UP})],
        25: [(K.KEYUP, {"key": K.K_UP}), (K.KEYDOWN, {"key": K.K_LEFT})],
        40: [(K.KEYUP, {"key": K.K_LEFT}), (K.KEYDOWN, {"key": K.K_r})],
        41: [(K.KEYDOWN, {"key": K.K_DOWN})],
        55: [(K.KEYUP, {"key": K.K_DOWN}), (K.KEYDOWN, {"key": K.K_RIGHT})],
    }
    cfg = play.PlayConfig(env="Box-v0", filter="none", record="bc", seconds=4.0, seed=3, realtime=False)
    play.run(cfg, _script(events), out=lambda line: None)
    d = cached_drive(DRIVE)
    assert d.seeds == [3, 4] and sum(len(a) for a in d.actions) == 80
    return d


def test_the_fit_is_deterministic_for_a_seed(drive):
    a = fit_clone(DRIVE, FAST, cache=False)
    b = fit_clone(DRIVE, FAST, cache=False)
    c = fit_clone(DRIVE, dataclasses.replace(FAST, seed=1), cache=False)
    assert not a.cached and a.samples == 80 and a.env_id == "safeshare/Box-v0"
    for wa, wb in zip(a.weights + a.biases, b.weights + b.biases):
        np.testing.assert_array_equal(wa, wb)
    assert not np.array_equal(a.weights[0], c.weights[0])
    assert list(cache_dir().iterdir()) == []  # cache=False writes nothing


def test_the_cache_is_hit_then_refitted_when_the_drive_changes(drive, bc_cache):
    assert cache_dir() == bc_cache
    first = fit_clone(DRIVE, FAST)
    again = fit_clone(DRIVE, FAST)
    assert not first.cached and again.cached and len(list(bc_cache.glob("*.pt"))) == 1
    for wa, wb in zip(first.weights + first.biases, again.weights + again.biases):
        np.testing.assert_array_equal(wa, wb)
    assert again.train_rmse == first.train_rmse and again.fit_seconds == first.fit_seconds
    before = set(bc_cache.glob("*.pt"))
    changed = dataclasses.replace(drive, actions=[np.flip(a, axis=1).copy() for a in drive.actions])
    refit = fit_clone(DRIVE, FAST, drive=changed)  # the same id recorded again with other actions
    (path,) = set(bc_cache.glob("*.pt")) - before
    assert not refit.cached and not np.array_equal(refit.weights[-1], first.weights[-1])
    assert fit_clone(DRIVE, FAST, drive=changed).cached
    path.write_bytes(b"not a torch file")  # a damaged entry is fitted again and rewritten, not an error
    assert not fit_clone(DRIVE, FAST, drive=changed).cached and fit_clone(DRIVE, FAST, drive=changed).cached


def test_the_clone_imitates_the_drive(drive):
    clone = fit_clone(DRIVE)  # the defaults, as bc: uses them
    obs, acts = training_pairs(drive)
    err = clone(obs) - acts
    rmse = float(np.sqrt(np.mean(err ** 2)))
    baseline = float(np.sqrt(np.mean((acts - acts.mean(axis=0)) ** 2)))  # the best constant stick
    assert baseline > 0.5  # the drive moves the stick: there is something to learn
    assert rmse < 0.03 and np.max(np.abs(err)) < 0.15, (rmse, np.max(np.abs(err)))  # measured: 0.015, 0.06
    assert abs(rmse - clone.train_rmse) < 1e-6
    # closed loop from the recorded starts: the clone's own path stays on the person's (measured: 0.003)
    env = gym.make("safeshare/Box-v0")
    op = resolve_operator(f"bc:{DRIVE}", env)
    assert isinstance(op, ClonedOperator)
    for k, seed in enumerate(drive.seeds):
        ep = run_episode(env, op, seed, max_steps=len(drive.actions[k]), trace=True)
        gap = np.max(np.abs(np.array(ep.trace.positions) - drive.observations[k][:, :2]))
        assert gap < 0.02, (seed, gap)


def test_evaluate_runs_the_clone_under_none_and_state(drive, tmp_path):
    import evaluate

    out = tmp_path / "bc"
    rc = evaluate.main(["--env", "Box-v0", "--operator", f"bc:{DRIVE}", "--filters", "none,state", "--episodes", "1",
                        "--workers", "1", "--no-figures", "--quiet", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "metrics.json").read_text())
    recs = {r["filter"]: r for r in (doc["records"] if isinstance(doc, dict) else doc)}
    assert sorted(recs) == ["none", "state"]
    assert all(r["operator"] == f"bc:{DRIVE}" and r["episodes"] == 1 for r in recs.values())
    # from a start it was not recorded on, the clone drives into a wall unfiltered (measured over seeds 0
    # and 1: 2772 inner periods outside P_a); under state, none
    assert recs["none"]["violating_inner_steps"] > 0 and recs["state"]["violating_inner_steps"] == 0
    assert f"bc:{DRIVE}" in (out / "report.md").read_text()


def test_bad_input_is_refused_clearly(drive, capsys):
    env = gym.make("safeshare/Box-v0")
    with pytest.raises(ValueError, match="no Minari dataset 'safeshare/Box/nope-v0'"):
        resolve_operator("bc:safeshare/Box/nope-v0", env)
    with pytest.raises(ValueError, match=r"operator kwargs \['gain'\] apply to scripted operators"):
        resolve_operator(f"bc:{DRIVE}", env, gain=2.0)
    with pytest.raises(ValueError, match="bc: needs a dataset id"):
        resolve_operator("bc:", env)
    with pytest.raises(ValueError, match="recorded on safeshare/Box-v0; its clone cannot drive safeshare/Reach-v0"):
        resolve_operator(f"bc:{DRIVE}", gym.make("safeshare/Reach-v0"))
    with pytest.raises(TypeError, match="dataset_id must be a str"):
        fit_clone(3)
    with pytest.raises(ValueError, match="drive is 'safeshare/Box/bc-v0', not 'other'"):
        fit_clone("other", drive=drive)
    with pytest.raises(ValueError, match="has no step to learn from"):
        fit_clone(DRIVE, drive=dataclasses.replace(drive, actions=[], observations=[]))
    for bad, kind, match in (({"epochs": 0}, ValueError, "epochs must be >= 1"),
                             ({"hidden": (64, 0)}, ValueError, "hidden must be a non-empty tuple"),
                             ({"hidden": [64]}, ValueError, "hidden must be a non-empty tuple"),
                             ({"lr": -1.0}, ValueError, "lr must be a positive number"),
                             ({"seed": 1.5}, TypeError, "seed must be an int")):
        with pytest.raises(kind, match=match):
            CloneConfig(**bad)
    import evaluate

    with pytest.raises(SystemExit):
        evaluate.main(["--env", "Box-v0", "--operator", "bc:safeshare/Box/nope-v0", "--filters", "none",
                       "--episodes", "1", "--workers", "1", "--quiet"])
    assert "no Minari dataset 'safeshare/Box/nope-v0'" in capsys.readouterr().err
