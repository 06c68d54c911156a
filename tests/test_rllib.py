"""RLlib: ``safeshare_env.integrations.rllib.register()`` and the README's recipe.

Without Ray the adapter's own behaviour is tested (the creator, the messages); with
``ray[rllib]`` installed, the registration in Tune's registry and (``-m slow``) a PPO iteration
whose env runner is another process.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from safeshare_env.filters import FILTERS
from safeshare_env.integrations import rllib as ss_rllib

ROOT = Path(__file__).resolve().parents[1]


def test_the_creator_makes_the_id_with_env_config():
    env = ss_rllib.make_env("safeshare/Box-v0", {"safety_filter": "cbf", "max_episode_steps": 7})
    env.reset(seed=0)
    for _ in range(7):
        *_, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert truncated and "total_interventions" in info  # behind the filter, cut at 7 steps
    assert ss_rllib.safeshare_ids() == sorted(k for k in gym.registry if k.startswith("safeshare/"))
    assert len(ss_rllib.safeshare_ids()) == 3 * (1 + len(FILTERS))  # each env bare and behind each filter
    with pytest.raises(ValueError, match=r"'CartPole-v1' is not a SafeShare id; expected one of \['safeshare/"):
        ss_rllib.make_env("CartPole-v1")
    with pytest.raises(TypeError, match="env_config must be a mapping"):
        ss_rllib.make_env("safeshare/Box-v0", ["state"])


def test_without_ray_register_says_how_to_install_it_and_the_import_does_not_need_it():
    code = ("import sys; sys.modules['ray'] = None\n"
            "import safeshare_env.integrations.rllib as r\n"
            "assert 'ray' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
            "try:\n    r.register()\nexcept ImportError as e:\n    print(e)\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == 'RLlib is not installed: pip install "ray[rllib]"'


def test_register_puts_every_id_in_tunes_registry():
    pytest.importorskip("ray.rllib", reason='ray[rllib] is not installed (pip install "ray[rllib]")')
    from ray.tune.registry import ENV_CREATOR, _global_registry

    assert ss_rllib.register() == ss_rllib.safeshare_ids()
    creator = _global_registry.get(ENV_CREATOR, "safeshare/Box-state-v0")
    env = creator({"max_episode_steps": 5})
    assert env.spec.id == "safeshare/Box-state-v0"
    with pytest.raises(ValueError, match="not SafeShare ids: \\['Pendulum-v1'\\]"):
        ss_rllib.register(["Pendulum-v1"])


@pytest.mark.slow
def test_rllib_ppo_trains_with_a_remote_env_runner():
    """The README's recipe: one PPO iteration, the env made in an env runner (another process)."""
    pytest.importorskip("ray.rllib", reason='ray[rllib] is not installed (pip install "ray[rllib]")')
    import tempfile

    short = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's socket paths must stay under 108 bytes
    code = f"""
import ray
from ray.rllib.algorithms.ppo import PPOConfig
import safeshare_env.integrations.rllib as ss_rllib

ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir={short!r})
ss_rllib.register()
config = (PPOConfig().environment("safeshare/Box-state-v0", env_config={{"max_episode_steps": 50}})
          .env_runners(num_env_runners=1, rollout_fragment_length=100)
          .training(train_batch_size=200, minibatch_size=50, num_epochs=1))
algo = config.build_algo() if hasattr(config, "build_algo") else config.build()
result = algo.train()
print("RETURN", result["env_runners"]["episode_return_mean"], "STEPS", result["env_runners"]["num_env_steps_sampled_lifetime"])
algo.stop()
ray.shutdown()
"""
    try:
        res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    finally:
        import shutil

        shutil.rmtree(short, ignore_errors=True)
    assert res.returncode == 0, res.stderr[-4000:]
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("RETURN"))
    _, ret, _, steps = line.split()
    assert np.isfinite(float(ret)) and float(steps) >= 200
