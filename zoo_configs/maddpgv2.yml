# MADDPGv2 hyperparameters (MADDPG + goal-conditioned actors/critics + multi-agent HER), rl-baselines3-zoo's
# format; every key is checked against MADDPGv2's constructor (the tests skip while sb3_marl_gnn.MADDPGv2
# does not exist). Values are the study's (docs/design.md "Algorithms"): MADDPG's, with a replay memory of 100,000 team
# transitions; the study's HER set-up is goal_distribution_v2 with k = 4 additional goals for both teams,
# which is MultiAgentHerReplayBuffer's default (n_sampled_goal=4, goal_selection_strategy=goal_distribution_v2).
# Not measured yet: no block below has been trained to 1,000 evaluation games.
default: &default
  policy: GnnCriticPolicy
  n_envs: 16
  learning_rate: 5.0e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 128
  tau: 0.01
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  max_grad_norm: 1.0
  exploration_std: 1.0
  exploration_decay: 2.0e-4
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
