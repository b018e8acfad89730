# MADDPG in 3v3: red learns against the scripted blue, with the recipe of zoo_configs/maddpg_3v3_blue.yml
# (3-step returns, a 100,000-transition buffer, four gradient steps per VecEnv step of 16 copies, sorted
# opponent slots), Lowe et al.'s actor_reg 1e-3, and MAPPO red's game options against the exit trap: an
# extra exit penalty of 10 and potential-based approach shaping (both off in the study; docs/game.md,
# docs/learning.md "Red against the scripted blue" and finding 7). Use it with
#   python -m sb3_marl_gnn.zoo train --algo maddpg -conf zoo_configs/maddpg_3v3_red.yml --env Defence-3v3-v0 -f logs
# Measured (seed 0, the zoo's 1,000 evaluation games, deterministic actions): red's win rate against the
# scripted blue 0.000 before training (screen exits 0.306) -> 0.310 +- 0.015 after 720,000 timesteps
# (11,890 games; the scripted red wins 0.269 +- 0.014 of the same games), screen exits 0.015; 853 s of wall
# time, one torch thread, on a 2-core machine running three other jobs. Over 3 seeds with
# benchmarks/learning_curve.py (200 games): 0.25 +- 0.02 at 10,000 games, 0.31 +- 0.02 at ~12,200: the red
# target (0.30 within 10,000 games) is missed by ~1,000-2,000 games.
# batch_size 256 was measured too (docs/learning.md, "Red's last 0.05"): 0.27 +- 0.06 at 10,000 games over 5
# seeds, 1.4x the CPU, and 0.248 +- 0.014 on the zoo's 1,000 games at 600,000 timesteps (seed 0); not adopted.
Defence-3v3-v0:
  policy: MlpCriticPolicy
  n_envs: 16
  n_timesteps: 720000          # ~12,000 games of 3v3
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
  actor_reg: 1.0e-3
  share_parameters: true
  learning_teams: [red]
  opponent: heuristic
  env_kwargs:
    sort_opponents: true
    exit_penalty: 10.0
    red_approach_shaping: 1.0
