# rl_zoo3 hyperparameters for the SafeShare envs (PPO), one entry per registered id, e.g.
#
#   python -m rl_zoo3.train --algo ppo --env safeshare/Box-state-v0 --gym-packages safeshare_env \
#       --conf-file hyperparams/ppo.yml --num-threads 1 --device cpu --seed 0 -f logs/ --progress
#
# Not tuned: SB3's PPO defaults, the same as `python train.py --algo ppo` (n_steps 2048, batch 64),
# so a zoo run and a train.py run of one seed differ only in the zoo's own wrappers (EvalCallback).
# `--num-threads 1`: this MLP is tiny, and with torch's default thread count PPO runs many times slower.
#
# The filter comes with the id (safeshare/<Env>-<filter>-v0), not with env_kwargs: rl_zoo3 (2.9.2)
# builds its evaluation env without the file's env_kwargs, so a filter given there would train
# behind the filter and evaluate without it (and Monitor would miss total_interventions). A
# filtered id puts the training and the evaluation env behind the same filter. Its parameters may
# still go in env_kwargs, e.g. `--env-kwargs filter_kwargs:"dict(eps=0.05)"`, which rl_zoo3 passes
# to the evaluation env too (a command-line --env-kwargs is used for both).
#
# monitor_kwargs: Monitor copies these keys of the last step's info into each episode's record
# (monitor.csv and info["episode"]): total_cost is the episode's cost (steps with a violation,
# the sum of info["cost"]), total_violations its violating inner steps, total_interventions the
# filter's operator -> controller switches (filtered ids only: the unfiltered info has none).

# unfiltered
safeshare/Box-v0: &ppo
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  monitor_kwargs: "dict(info_keywords=('total_cost', 'total_violations'))"

safeshare/Reach-v0: *ppo
safeshare/Obstacle-v0: *ppo

# behind a filter: the same settings, and the filter's interventions in monitor.csv
safeshare/Box-state-v0: &ppo_filtered
  <<: *ppo
  monitor_kwargs: "dict(info_keywords=('total_cost', 'total_violations', 'total_interventions'))"
safeshare/Box-output-v0: *ppo_filtered
safeshare/Box-cbf-v0: *ppo_filtered
safeshare/Box-projection-v0: *ppo_filtered
safeshare/Box-hj-v0: *ppo_filtered  # needs the .[hj] extra
safeshare/Reach-state-v0: *ppo_filtered
safeshare/Reach-output-v0: *ppo_filtered
safeshare/Reach-cbf-v0: *ppo_filtered
safeshare/Reach-projection-v0: *ppo_filtered
safeshare/Reach-hj-v0: *ppo_filtered  # needs the .[hj] extra
safeshare/Obstacle-state-v0: *ppo_filtered
safeshare/Obstacle-output-v0: *ppo_filtered
safeshare/Obstacle-cbf-v0: *ppo_filtered
safeshare/Obstacle-projection-v0: *ppo_filtered
safeshare/Obstacle-hj-v0: *ppo_filtered  # needs the .[hj] extra
