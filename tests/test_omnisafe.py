"""The OmniSafe adapter (``safeshare_env.integrations.omnisafe``).

The tests that need OmniSafe are skipped where it is not installed (the README's section
"OmniSafe" installs it). They import it through the adapter (``pytest.importorskip`` of
``safeshare_env.integrations.omnisafe``): a bare ``import omnisafe`` fails next to Gymnasium 1.x
until the adapter's ``safety_gymnasium`` stand-in is registered. The first three tests run
everywhere: ``safeshare_env`` never needs OmniSafe, and the adapter's ImportError gives the recipe.
"""

from __future__ import annotations

import csv
import glob
import importlib.util
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)


# -- everywhere ---------------------------------------------------------------------------------
def test_importing_safeshare_env_never_imports_omnisafe():
    out = _python(
        "import sys, gymnasium as gym, safeshare_env, safeshare_env.integrations\n"
        "gym.make('safeshare/Box-v0', safety_filter='state').reset(seed=0)\n"
        "print(sorted(m for m in ('omnisafe', 'safety_gymnasium', 'wandb') if m in sys.modules))"
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_adapter_without_omnisafe_raises_import_error_with_the_recipe():
    # sys.modules[name] = None makes `import name` raise ImportError, whether or not it is installed
    out = _python(
        "import sys\n"
        "sys.modules['omnisafe'] = None\n"
        "try:\n"
        "    import safeshare_env.integrations.omnisafe\n"
        "except ImportError as exc:\n"
        "    print(exc)\n"
        "    print('stub left:', 'safety_gymnasium' in sys.modules and sys.modules['safety_gymnasium'] is not None)\n"
    )
    assert out.returncode == 0, out.stderr
    msg = out.stdout
    assert "could not import 'omnisafe" in msg
    assert "pip install --no-deps omnisafe==0.5.0" in msg
    assert 'pip install -e ".[test,omnisafe]"' in msg
    assert "gymnasium==0.28.1" in msg
    assert "stub left: False" in msg


def test_stub_refuses_omnisafes_own_tasks_with_the_reason():
    from safeshare_env.integrations import _safety_gymnasium_stub as stub

    if "safety_gymnasium" in sys.modules or importlib.util.find_spec("safety_gymnasium") is not None:
        pytest.skip("a safety_gymnasium module is present; the stand-in is not used")
    try:
        assert stub.install() is True
        import safety_gymnasium

        assert stub.is_stub(safety_gymnasium)
        with pytest.raises(ImportError, match=r"SafetyPointGoal1-v0.*gymnasium==0\.28\.1"):
            safety_gymnasium.make(id="SafetyPointGoal1-v0", autoreset=True)
        with pytest.raises(ImportError, match="safety_gymnasium.vector.make"):
            safety_gymnasium.vector.make(env_id="SafetyPointGoal1-v0", num_envs=2)
    finally:
        stub.remove()
    assert "safety_gymnasium" not in sys.modules


# -- with OmniSafe --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def so() -> Any:
    torch.set_num_threads(1)
    return pytest.importorskip(
        "safeshare_env.integrations.omnisafe", reason="OmniSafe is not installed (README, section 'OmniSafe')"
    )


@pytest.fixture(scope="module")
def omnisafe(so: Any) -> Any:
    return pytest.importorskip("omnisafe")


def _rollout(env: Any, actions: np.ndarray) -> tuple[list[torch.Tensor], list[float], list[float]]:
    obs, costs, info_costs = [], [], []
    for a in actions:
        o, r, c, te, tr, info = env.step(torch.as_tensor(a, dtype=torch.float32))
        for t in (o, r, c, te, tr):
            assert isinstance(t, torch.Tensor) and t.dtype == torch.float32
        obs.append(o)
        costs.append(float(c))
        info_costs.append(float(info["cost"]))
    return obs, costs, info_costs


def test_every_id_is_in_omnisafes_registry(so: Any, omnisafe: Any):
    from omnisafe.envs.core import ENV_REGISTRY, support_envs

    ids = so.omnisafe_env_ids()
    assert {"safeshare/Box-v0", "safeshare/Obstacle-v0", "safeshare/Box-state-v0", "safeshare/Obstacle-cbf-v0"} <= set(ids)
    assert set(ids) <= set(support_envs())
    for env_id in ids:
        assert ENV_REGISTRY.get_class(env_id, None) is so.SafeShareCMDP


def test_cost_is_info_cost_and_the_filter_removes_it(so: Any):
    from omnisafe.envs.core import make

    wall = np.tile([-1.0, 0.0], (60, 1))  # full stick into the wall p1 = -1
    runs = {}
    for env_id, cfg in [
        ("safeshare/Box-v0", {}),
        ("safeshare/Box-state-v0", {}),
        ("safeshare/Box-v0", {"safety_filter": "state"}),
    ]:
        env = make(env_id, num_envs=1, **cfg)
        assert env.need_auto_reset_wrapper and not env.need_time_limit_wrapper
        assert env.max_episode_steps == 200
        env.set_seed(3)
        obs, _ = env.reset(seed=3)
        assert obs.shape == (6,) and obs.dtype == torch.float32
        _, costs, info_costs = _rollout(env, wall)
        assert costs == info_costs
        runs[(env_id, cfg.get("safety_filter"))] = (env.safety_filter, sum(costs))
        env.close()
    assert runs[("safeshare/Box-v0", None)][0] is None
    assert runs[("safeshare/Box-v0", None)][1] > 10  # unfiltered: out of P_a for many steps
    assert runs[("safeshare/Box-state-v0", None)] == ("state", 0.0)
    assert runs[("safeshare/Box-v0", "state")] == ("state", 0.0)


def test_seeds_and_env_cfgs(so: Any):
    from omnisafe.envs.core import make

    actions = np.random.default_rng(0).uniform(-1, 1, (20, 2))

    def first_obs(seed: int, **cfg: Any) -> list[torch.Tensor]:
        env = make("safeshare/Obstacle-state-v0", num_envs=1, **cfg)
        env.set_seed(seed)
        obs, _ = env.reset(seed=seed)
        return [obs, *_rollout(env, actions)[0]]

    a, b, c = first_obs(7), first_obs(7), first_obs(8)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(a[0], c[0])
    env = make("safeshare/Box-v0", num_envs=1, max_episode_steps=30, filter_kwargs={"eps": 0.08}, safety_filter="state")
    assert env.max_episode_steps == 30
    assert env._env.unwrapped.input_law.eps == 0.08


def test_refusals_name_what_is_expected(so: Any):
    from omnisafe.envs.core import make

    with pytest.raises(ValueError, match=r"selects the 'state' filter but env_cfgs gives safety_filter='cbf'"):
        make("safeshare/Box-state-v0", num_envs=1, safety_filter="cbf")
    with pytest.raises(ValueError, match=r"unknown SafeShare id 'safeshare/Box-v1'"):
        so.SafeShareCMDP("safeshare/Box-v1")
    with pytest.raises(ValueError, match=r"filter 'nope', which is not registered; expected one of \['cbf'"):
        so.parse_env_id("safeshare/Box-nope-v0")
    with pytest.raises(ValueError, match="num_envs must be an int >= 1"):
        make("safeshare/Box-v0", num_envs=0)
    with pytest.raises(ValueError, match="render_mode='rgb_array' needs num_envs == 1"):
        make("safeshare/Box-v0", num_envs=2, render_mode="rgb_array")
    with pytest.raises(TypeError):
        make("safeshare/Box-v0", num_envs=1, not_an_argument=1)


def test_vector_env_reports_final_observation_and_episode_totals(so: Any):
    from omnisafe.envs.core import make

    env = make("safeshare/Box-state-v0", num_envs=3, max_episode_steps=5)
    assert not env.need_auto_reset_wrapper and not env.need_time_limit_wrapper
    env.set_seed(0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 6)
    for k in range(5):
        o, r, c, te, tr, info = env.step(torch.zeros(3, 2))
        assert c.shape == (3,) and torch.equal(c, torch.as_tensor(info["cost"], dtype=torch.float32))
    assert tr.tolist() == [1.0, 1.0, 1.0]
    assert info["final_observation"].shape == (3, 6) and info["_final_observation"].tolist() == [True] * 3
    assert not torch.equal(info["final_observation"], o)  # o is already the next episode's start

    class Store:  # the part of OmniSafe's Logger that spec_log uses
        def __init__(self) -> None:
            self.rows: list[dict[str, float]] = []

        def store(self, data: dict[str, float]) -> None:
            self.rows.append(data)

    logger = Store()
    for _ in range(3):
        env.spec_log(logger)
    assert [set(r) for r in logger.rows] == [set(so.SAFESHARE_SPEC_KEYS)] * 3
    assert all(r["SafeShare/EpInnerViolations"] == 0.0 for r in logger.rows)


def _progress(log_dir: str) -> list[dict[str, float]]:
    with open(os.path.join(log_dir, "progress.csv"), newline="") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def _agent(omnisafe: Any, env_id: str, tmp_path: Path, **env_cfgs: Any) -> Any:
    return omnisafe.Agent(
        "PPOLag",
        env_id,
        custom_cfgs={
            "seed": 0,
            "train_cfgs": {"total_steps": 400, "torch_threads": 1, "vector_env_nums": 1},
            "algo_cfgs": {"steps_per_epoch": 200, "update_iters": 1},
            "logger_cfgs": {"log_dir": str(tmp_path), "use_tensorboard": False, "save_model_freq": 1},
            "env_cfgs": {"max_episode_steps": 50, **env_cfgs},
        },
    )


def test_ppo_lag_trains_and_reads_cost(so: Any, omnisafe: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    agent = _agent(omnisafe, "safeshare/Box-v0", tmp_path / "none")
    ep_ret, ep_cost, ep_len = agent.learn()
    assert ep_len == 50.0 and ep_ret < 0.0
    rows = _progress(agent.agent.logger.log_dir)
    assert len(rows) == 2 and rows[-1]["TotalEnvSteps"] == 400.0
    # the untrained policy leaves P_a: OmniSafe's EpCost is the per-step info["cost"] summed
    assert all(0.0 < r["Metrics/EpCost"] <= r["Metrics/EpLen"] == 50.0 for r in rows)
    assert all(r["SafeShare/EpInnerViolations"] >= r["Metrics/EpCost"] for r in rows)
    assert all(r["SafeShare/EpIntervenedSteps"] == 0.0 for r in rows)
    assert "Metrics/LagrangeMultiplier" in rows[-1]
    capsys.readouterr()
    agent.evaluate(num_episodes=1)  # OmniSafe's Evaluator: the env's own time limit ends the episode
    assert "Episode length: 50.0" in capsys.readouterr().out


def test_ppo_lag_behind_the_state_filter_has_zero_cost(so: Any, omnisafe: Any, tmp_path: Path):
    agent = _agent(omnisafe, "safeshare/Box-state-v0", tmp_path / "state")
    _, ep_cost, _ = agent.learn()
    assert ep_cost == 0.0
    rows = _progress(agent.agent.logger.log_dir)
    assert all(r["Metrics/EpCost"] == 0.0 and r["SafeShare/EpInnerViolations"] == 0.0 for r in rows)
    assert sum(r["SafeShare/EpIntervenedSteps"] for r in rows) > 0  # the filter did act
    assert glob.glob(os.path.join(agent.agent.logger.log_dir, "torch_save", "*.pt"))
