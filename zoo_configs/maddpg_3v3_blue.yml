# MADDPG in 3v3: blue learns against the scripted red, with 3-step returns (n_steps 3), a 100,000-transition
# replay buffer, four gradient steps per VecEnv step of 16 copies (gradient_steps -1 with updates_per_game_step
# 0.25: a quarter of the study's ratio) and each drone's opponent slots sorted by observed distance (the game
# option sort_opponents, off in the study; docs/game.md §2). The best MADDPG set-up found: it passes 0.65 wins
# within 10,000 games (docs/learning.md, finding 7). Use it with
#   python -m sb3_marl_gnn.zoo train --algo maddpg -conf zoo_configs/maddpg_3v3_blue.yml --env Defence-3v3-v0 -f logs
# Measured (seed 0, the zoo's 1,000 evaluation games, deterministic actions): blue's win rate against the
# scripted red 0.077 +- 0.008 before training -> 0.640 +- 0.015 after 600,000 timesteps (10,548 games; the
# scripted blue wins 0.731 +- 0.014 of the same games); no screen exits; 663 s of wall time, one torch
# thread, on a 2-core machine running three other jobs. Over 3 seeds with benchmarks/learning_curve.py
# (200 games): 0.66 +- 0.05 at 10,000 games, every seed above 0.65 at some point before 10,000.
# The graph critic reaches the target in this recipe with a learning rate of 1e-3 (-params
# policy:GnnCriticPolicy learning_rate:1e-3): 0.67 +- 0.06 at 9,600 games over 3 seeds with learning_curve.py,
# at ~4x the CPU (docs/learning.md, finding 7); not yet measured with the zoo.
Defence-3v3-v0:
  policy: MlpCriticPolicy
  n_envs: 16
  n_timesteps: 600000          # ~10,000 games of 3v3
  learning_rate: 5.0e-4
  buffer_size: 100000
  n_steps: 3
  learning_starts: 1000
  batch_size: 128
  tau: 0.01
  gamma: 0.99
  train_freq: 1
  gradient_steps: -1           # updates_per_game_step per game copy stepped
  updates_per_game_step: 0.25
  max_grad_norm: 1.0
  exploration_std: 1.0
  exploration_decay: 2.0e-4
  share_parameters: true
  learning_teams: [blue]
  opponent: heuristic
  env_kwargs:
    sort_opponents: true
