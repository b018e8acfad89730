# MAPPO in 3v3: red learns against the scripted blue, with sorted opponent slots, an extra exit penalty
# (fleeing the screen costs more than losing on time, docs/game.md §1) and red's potential-based approach
# shaping (outcomes unchanged); the study's rewards otherwise. Without the exit penalty MAPPO's red leaves
# the screen in every game within 200k timesteps (docs/learning.md, finding 5). Use it with
#   python -m sb3_marl_gnn.zoo train --algo mappo -conf zoo_configs/mappo_3v3_red.yml --env Defence-3v3-v0 -f logs
# Measured (seed 0, the zoo's 1,000 evaluation games, deterministic actions): red's win rate against the
# scripted blue 0.000 +- 0.000 before training -> 0.589 +- 0.016 after 2,555,904 timesteps (no screen exits);
# 592 s of wall time, one torch thread, on a 2-core machine running two other jobs. Seeds differ a lot
# (docs/learning.md, finding 5). With -params "learning_teams:['blue', 'red']" (both teams learning, seed 0,
# the same timesteps, 580 s): blue against the scripted red 0.194 -> 0.767 +- 0.013, red against the scripted
# blue 0.000 -> 0.267 +- 0.014 (exits 0.026), neither team collapsing.
Defence-3v3-v0:
  policy: GnnCriticPolicy
  n_envs: 32
  n_timesteps: 2555904         # 208 rollouts of 32 copies x 64 steps x 6 drones: ~38,000 games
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
  learning_teams: [red]
  opponent: heuristic
  env_kwargs:
    sort_opponents: true
    exit_penalty: 10.0
    red_approach_shaping: 1.0
