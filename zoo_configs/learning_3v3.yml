# MADDPG in 3v3, one team learning against the scripted opponent, with the guards against critic
# divergence of docs/learning.md (TD3's clipped double Q and target policy smoothing, actor_reg 1e-2,
# exploration 0.3) and blue's potential-based pursuit shaping (off in the study; outcomes unchanged).
# The best set-up found so far; it does NOT reach the 0.65 target (docs/learning.md). Use it with
#   python -m sb3_marl_gnn.zoo train --algo maddpg -conf zoo_configs/learning_3v3.yml --env Defence-3v3-v0 -f logs
# Measured (docs/learning.md, 3 seeds, 200 evaluation games each, deterministic): blue 0.12 +- 0.07 before
# training -> 0.195 +- 0.004 after 540,000 timesteps (~10,800 games); screen exits <= 0.01; the critic stays
# bounded (mean Q -6.3 to -4.8). ~1,500 s of CPU per seed on one thread.
Defence-3v3-v0:
  policy: MlpCriticPolicy
  n_envs: 16
  n_timesteps: 540000          # ~10,000 games of 3v3 (a game is ~9 steps of 6 drone rows)
  learning_rate: 5.0e-4
  buffer_size: 10000
  learning_starts: 1000
  batch_size: 128
  tau: 0.01
  gamma: 0.99
  train_freq: 1
  gradient_steps: -1           # the study's ratio: one gradient step per game step
  updates_per_game_step: 1.0
  max_grad_norm: 1.0
  exploration_std: 0.3
  exploration_decay: 2.0e-4
  actor_reg: 1.0e-2
  target_policy_noise: 0.2
  policy_kwargs: "dict(n_critics=2)"
  share_parameters: true
  learning_teams: [blue]
  opponent: heuristic
  env_kwargs:
    blue_pursuit_shaping: 1.0
