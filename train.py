"""Train a stable-baselines3 operator on a SafeShare env, unfiltered or behind a safety filter.

    python train.py --env safeshare/Box-v0 --algo ppo --filter state --timesteps 100000 --seed 0 --out runs/ppo_state

``--filter`` takes ``none``, any registered filter (``state``, ``output``, ``cbf``,
``projection``) or a spec with keyword arguments, ``--filter "state[release=predictive]"``, as
``evaluate.py`` does; ``--filter-kwargs '{"eps": 0.05}'`` adds keywords as a JSON object.
Writes to ``--out``:

- ``model.zip``: the final model (loads back with ``agents.load_operator``/``resolve_operator``);
- ``config.json``: every setting, the algorithm's hyperparameters, package versions, the seed,
  the summary;
- ``training_metrics.csv``: one row per finished training episode: return, length, the
  episode's cost (steps with a violation) and violating inner steps, the filter's
  interventions, and the running totals over training (``cumulative_cost`` counts every
  violating step seen while training, including episodes not yet finished);
- ``training_curves.png``: episode return, cost and interventions against timesteps;
- ``progress.csv`` (and TensorBoard events if ``tensorboard`` is installed): SB3's logger,
  with ``safety/cumulative_cost``, ``safety/interventions`` and ``rollout/ep_return``;
- ``checkpoints/``: periodic checkpoints (and the replay buffer of SAC/TD3), plus one at the end.

``--normalize-reward`` scales the rewards the algorithm learns from by a running std of the return
(observations untouched: the saved model acts on raw observations, as every operator does);
``--net-arch 64,64`` sets the hidden layers (the zoo's SAC models use it to stay small).

``--resume`` loads the latest checkpoint of ``--out/checkpoints`` (and its replay buffer) and
trains ``--timesteps`` *more* steps, keeping the step counter (``reset_num_timesteps=False``).
The same ``--seed`` gives the same run (actions, returns) on the same machine. It ends with a
short summary (steps, time, steps/s, the last episodes' mean return and cost, where files went).

The logic is :mod:`safeshare_env.training` (``train(...)`` from Python); this is its command line.
"""

from __future__ import annotations

import sys

from safeshare_env.training import TrainConfig, main, package_versions, train

__all__ = ["TrainConfig", "main", "package_versions", "train"]

if __name__ == "__main__":
    sys.exit(main())
