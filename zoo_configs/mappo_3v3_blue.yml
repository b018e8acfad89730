# MAPPO in 3v3: blue learns against the scripted red, with each drone's opponent slots sorted by
# observed distance (the game option sort_opponents, off in the study; docs/game.md §2). The set-up that
# beats the scripted blue's own rate (docs/learning.md, finding 5). Use it with
#   python -m sb3_marl_gnn.zoo train --algo mappo -conf zoo_configs/mappo_3v3_blue.yml --env Defence-3v3-v0 -f logs
# Measured (seed 0, the zoo's 1,000 evaluation games, deterministic actions): blue's win rate against the
# scripted red 0.194 +- 0.013 before training -> 0.827 +- 0.012 after 1,966,080 timesteps (no screen exits);
# 360 s of wall time, one torch thread, on a 2-core machine running two other jobs. Over 3 seeds with
# benchmarks/learning_curve.py (200 games): 0.49 +- 0.03 at 10,000 games, 0.853 +- 0.006 at ~43,000.
Defence-3v3-v0:
  policy: GnnCriticPolicy
  n_envs: 32
  n_timesteps: 1966080         # 160 rollouts of 32 copies x 64 steps x 6 drones: ~34,000 games
  learning_rate: 5.0e-4
  n_steps: 64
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
  learning_teams: [blue]
  opponent: heuristic
  env_kwargs:
    sort_opponents: true
