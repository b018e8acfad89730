# MAPPO hyperparameters, rl-baselines3-zoo's format; every key is checked against MAPPO's constructor (the
# tests skip while sb3_marl_gnn.MAPPO does not exist). Values are the study's (docs/design.md "Algorithms"): clipped surrogate
# (clip 0.2) and clipped value loss, GAE lambda 0.99, 5 epochs, entropy bonus, Huber value loss (delta 10)
# with value normalisation (the study's PopArt), advantage normalisation and death masking (Yu et al., 2022).
# Not measured yet: no block below has been trained to 1,000 evaluation games.
default: &default
  policy: GnnCriticPolicy
  n_envs: 16
  learning_rate: 5.0e-4
  n_steps: 128
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.99
  clip_range: 0.2
  clip_range_vf: 0.2
  normalize_advantage: true
  normalize_value: true
  value_loss: huber
  huber_delta: 10.0
  ent_coef: 0.01
  death_masking: true
  share_parameters: true

# Not measured yet. The study: 5,000 training episodes of 30 steps, both teams learning.
Defence-1v1-v0:
  <<: *default
  n_timesteps: 300000
  learning_teams: [blue, red]

# Not measured yet. The study: 10,000 training episodes.
Defence-2v2-v0:
  <<: *default
  n_envs: 8
  n_timesteps: 1200000
  learning_teams: [blue, red]

# Not measured yet. The study: 10,000 training episodes.
Defence-3v3-v0:
  <<: *default
  n_envs: 8
  n_timesteps: 1800000
  learning_teams: [blue, red]
