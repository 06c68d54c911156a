"""TorchRL: ``safeshare_env.integrations.torchrl.make_env`` (skipped where TorchRL is not installed)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_without_torchrl_make_env_says_how_to_install_it():
    code = ("import sys; sys.modules['torchrl'] = None\n"
            "from safeshare_env.integrations.torchrl import make_env\n"
            "try:\n    make_env('safeshare/Box-v0')\nexcept ImportError as e:\n    print(e)\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "TorchRL is not installed: pip install torchrl"


def test_torchrl_rollout_carries_the_cost():
    """TorchRL's default_info_dict_reader(["cost", ...]) on a SafeShare env: the step's cost in
    ("next", "cost"), summing to the episode's total_cost (the wall pusher violates unfiltered)."""
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install torchrl)")
    import torch
    from tensordict.nn import TensorDictModule

    from safeshare_env.integrations.torchrl import make_env

    wall = torch.tensor([1.0, 0.6])
    push = TensorDictModule(lambda obs: wall.expand(*obs.shape[:-1], 2), in_keys=["observation"], out_keys=["action"])

    env = make_env("safeshare/Box-v0", info_keys=("cost", "total_cost", "intervened"), max_episode_steps=60)
    td = env.rollout(60, policy=push)
    cost, total = td["next", "cost"], td["next", "total_cost"]
    assert td.batch_size == torch.Size([60]) and cost.dtype == torch.float64
    assert cost.sum() > 0 and float(cost.sum()) == float(total[-1])
    filtered = make_env("safeshare/Box-state-v0", info_keys=("cost", "intervened"), max_episode_steps=60)
    td = filtered.rollout(60, policy=push)
    assert float(td["next", "cost"].sum()) == 0.0 and bool(td["next", "intervened"].any())
    with pytest.raises(ValueError, match=r"info key\(s\) \['nope'\] are not in safeshare/Box-v0's step info"):
        make_env("safeshare/Box-v0", info_keys=("nope",))
