# rl_zoo3 hyperparameters for the SafeShare envs (PPO), e.g.
#
#   python -m rl_zoo3.train --algo ppo --env safeshare/Box-v0 --gym-packages safeshare_env \
#       --conf-file hyperparams/ppo.yml --num-threads 1 --device cpu --seed 0 -f logs/ --progress
#
# Not tuned: SB3's PPO defaults, the same as `python train.py --algo ppo` (n_steps 2048, batch 64),
# so a zoo run and a train.py run of one seed differ only in the zoo's own wrappers (EvalCallback).
# `--num-threads 1`: this MLP is tiny, and with torch's default thread count PPO runs many times slower.
#
# env_kwargs: the env runs behind the `state` safety filter; any registered filter works
# (none/state/output/cbf/projection); `--env-kwargs safety_filter:"'cbf'"` on the command line
# replaces the whole env_kwargs dict.
#
# monitor_kwargs: Monitor copies these keys of the last step's info into each episode's record
# (monitor.csv and info["episode"]): total_cost is the episode's cost (steps with a violation,
# the sum of info["cost"]), total_violations its violating inner steps, total_interventions the
# filter's operator -> controller switches. Unfiltered (`--env-kwargs safety_filter:None`) the info
# has no total_interventions, so drop it too:
#   --hyperparams monitor_kwargs:"dict(info_keywords=('total_cost','total_violations'))"

safeshare/Box-v0:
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
  env_kwargs:
    safety_filter: state
  monitor_kwargs: "dict(info_keywords=('total_cost', 'total_violations', 'total_interventions'))"

safeshare/Obstacle-v0:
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
  env_kwargs:
    safety_filter: state
  monitor_kwargs: "dict(info_keywords=('total_cost', 'total_violations', 'total_interventions'))"
