# MADDPG hyperparameters, rl-baselines3-zoo's format: env id (or default) -> constructor arguments plus
# the zoo's keys (n_envs, n_timesteps, env_kwargs, normalize, callback, vec_env_wrapper). Read with
# yaml.safe_load; every key is checked against MADDPG's constructor. Values are the study's (docs/design.md "Algorithms":
# lr 5e-4, tau 0.01, gamma 0.99, batch 128, replay 10,000 team transitions, grad-norm clip 1,
# exploration std 1 decaying by 2e-4 per episode). Timesteps are drone steps (one VecEnv row step).
default: &default
  policy: GnnCriticPolicy
  n_envs: 16
  learning_rate: 5.0e-4
  buffer_size: 10000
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

# The zoo's main job (python -m sb3_marl_gnn.zoo train): blue learns against the scripted red.
# Measured (seed 0, 1,000 evaluation games each, deterministic actions): blue's win rate against the
# scripted red 0.133 +- 0.011 before training -> 0.768 +- 0.013 after 80,000 timesteps (red wins the rest,
# no screen exits); reproduced exactly by a second run: 2.0 min wall, 75 s of CPU time, one torch thread,
# on a 2-core machine shared with other jobs (load average ~4).
#   OMP_NUM_THREADS=1 python -m sb3_marl_gnn.zoo train --algo maddpg --env Defence-1v1-v0 -f logs
# Evaluations during that run (100 games each): 0.47, 0.60, 0.84, 0.71 at 20k, 40k, 60k, 80k timesteps.
Defence-1v1-v0:
  <<: *default
  n_timesteps: 80000
  learning_teams: [blue]
  opponent: heuristic

# The study's set-up: both teams learn (10,000 training episodes), with the study's update ratio (one
# gradient step per game step: gradient_steps -1, updates_per_game_step 1.0), its exploration noise
# (1.0 on force, 0.5 on comm) and Lowe et al.'s actor_reg 1e-3. In 3v3 against the scripted red these
# settings make the critic diverge (docs/learning.md, finding 1); zoo_configs/learning_3v3.yml holds the
# guarded settings measured there, zoo_configs/maddpg_3v3_blue.yml the set-up that learns 3v3.
# Measured so far (a partial run, seed 0, 1,000 evaluation games each, 2026-12-15): after 180,000
# timesteps (2,631 games, a quarter of the block's 10,000; 3,600 s of CPU on one thread) blue wins 0.09
# against the scripted red (0.065 untrained), red wins 0.05 against the scripted blue (0.00; screen exits
# 0.13), and head to head red wins 0.53, blue 0.28 (0.89 / 0.00 untrained); action saturation 0.35-0.38,
# mean Q 6-7.5 (docs/data/zoo_blocks/maddpg_2v2_both_partial.jsonl). It goes on from its checkpoint with:
#   python benchmarks/learning_curve.py --algo maddpg --team both --n-blue 2 --n-red 2 --n-envs 8 \
#     --chunk 60000 --chunks 10 --n-eval 1000 --seeds 0 --kwargs gradient_steps:-1 updates_per_game_step:1.0 \
#     "exploration_std:(1.0, 0.5)" actor_reg:1e-3 --out M2v2both.jsonl --checkpoint-dir ckpt_M2v2both
Defence-2v2-v0:
  <<: *default
  gradient_steps: -1
  updates_per_game_step: 1.0
  exploration_std: [1.0, 0.5]
  actor_reg: 1.0e-3
  n_envs: 8
  n_timesteps: 600000
  learning_teams: [blue, red]

# The study's set-up: both teams learn (10,000 training episodes), with the study's update ratio (one
# gradient step per game step: gradient_steps -1, updates_per_game_step 1.0), its exploration noise
# (1.0 on force, 0.5 on comm) and Lowe et al.'s actor_reg 1e-3. Not measured as a both-teams run. In
# 3v3 against the scripted red these settings make the critic diverge (docs/learning.md, finding 1);
# zoo_configs/learning_3v3.yml holds the guarded settings measured there.
Defence-3v3-v0:
  <<: *default
  gradient_steps: -1
  updates_per_game_step: 1.0
  exploration_std: [1.0, 0.5]
  actor_reg: 1.0e-3
  n_envs: 8
  n_timesteps: 1800000
  learning_teams: [blue, red]
