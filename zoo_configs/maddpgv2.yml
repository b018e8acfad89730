# MADDPGv2 hyperparameters (MADDPG + goal-conditioned actors/critics + multi-agent HER), rl-baselines3-zoo's
# format; every key is checked against MADDPGv2's constructor (the tests skip while sb3_marl_gnn.MADDPGv2
# does not exist). Values are the study's (docs/design.md "Algorithms"): MADDPG's, with a replay memory of 100,000 team
# transitions; the study's HER set-up is goal_distribution_v2 with k = 4 additional goals for both teams,
# set explicitly below, as are the Elo curriculum's numbers. MADDPGv2 plays the goal-conditioned game
# (env_kwargs goal_conditioned: true); evaluation always plays the true goals.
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
  n_sampled_goal: 4
  goal_selection_strategy: goal_distribution_v2
  her_teams: [blue, red]
  curriculum: elo
  elo_start: 1000
  elo_k: 32
  elo_d: 400
  env_kwargs:
    goal_conditioned: true

# The zoo's main job (python -m sb3_marl_gnn.zoo train): blue learns against the scripted red.
# Lowe et al.'s actor regulariser (actor_reg 1e-3) keeps the actor off tanh's flat ends; without it the same
# run saturates (train/blue/action_saturation 0.75) and ends lower (0.099 -> 0.46 at 80k, 0.946 at 120k).
# Measured over seeds 0-4 with the main job's command (1,000 evaluation games each, deterministic actions, true
# goals; one torch thread; 2-core AMD EPYC, 2026-12-21): blue's win rate against the scripted red 0.10-0.13
# before training -> 0.890, 0.866, 0.993, 0.898, 0.897 after 80,000 timesteps (no screen exits), ~170 s of CPU
# per run. Results move between CPU models at the same seed (other matmul kernels, other float rounding):
# seed 0 gave 0.973 on an Intel Xeon. docs/zoo.md has the table and the reason.
#   OMP_NUM_THREADS=1 python -m sb3_marl_gnn.zoo train --algo maddpgv2 --env Defence-1v1-v0 -f logs
Defence-1v1-v0:
  <<: *default
  n_timesteps: 80000
  learning_teams: [blue]
  opponent: heuristic
  actor_reg: 1.0e-3


# Both teams learn, ~10,000 games, with finding 7's recipe (docs/learning.md; the same as maddpg.yml's
# both-teams blocks): MLP critics, 3-step returns (relabelled samples sum their new goal's rewards), four
# gradient steps per VecEnv step of 16 copies (gradient_steps -1, updates_per_game_step 0.25), sorted
# opponent slots, actor_reg 1e-3, and red's way out of the exit trap (an extra exit penalty of 10 and
# approach shaping). Measured (seed 0, the zoo's 1,000 evaluation games per team, true goals, 2026-12-21):
# blue against the scripted red 0.059 +- 0.007 -> 0.622 +- 0.015 (no exits); red against the scripted blue
# 0.000 -> 0.239 +- 0.013, screen exits 0.193 -> 0.097 after 700,032 timesteps (11,200 games); 1,217 s
# of wall time, one torch thread, 2-core machine running two other jobs. Evaluations during the run
# (100 games; blue / red wins): 0.40 / 0.11, 0.46 / 0.13, 0.45 / 0.29, 0.57 / 0.42, 0.67 / 0.25 at
# 140k ... 700k timesteps; red's exits at most 0.17, action saturation 0.31-0.64 (blue) and 0.19-0.55
# (red): no team collapsing (docs/data/zoo_blocks/maddpgv2_2v2_both_evaluations.npz,
# docs/img/zoo_maddpgv2_2v2_both.png):
#   python -m sb3_marl_gnn.zoo train --algo maddpgv2 --env Defence-2v2-v0 -f logs --eval-freq 140000
# The study's own settings (graph critic, one-step targets, one gradient step per game step) are:
# -params policy:GnnCriticPolicy n_steps:1 n_envs:8 updates_per_game_step:1.0 "exploration_std:(1.0, 0.5)"
# --env-kwargs sort_opponents:False exit_penalty:0 red_approach_shaping:0 (unmeasured as a both-teams run;
# hours of CPU here).
Defence-2v2-v0: &both_teams
  <<: *default
  policy: MlpCriticPolicy
  n_timesteps: 700000
  n_steps: 3
  gradient_steps: -1
  updates_per_game_step: 0.25
  actor_reg: 1.0e-3
  learning_teams: [blue, red]
  env_kwargs:
    goal_conditioned: true
    sort_opponents: true
    exit_penalty: 10.0
    red_approach_shaping: 1.0

# The same recipe in 3v3 (~10,000 games). Measured (seed 0, the zoo's 1,000 evaluation games per team, true
# goals, 2026-12-21): blue against the scripted red 0.097 +- 0.009 -> 0.474 +- 0.016 (no exits); red against
# the scripted blue 0.000 -> 0.255 +- 0.014, screen exits 0.137 -> 0.048 after 1,000,032 timesteps (10,920
# games); 1,392 s of wall time, one torch thread, 2-core machine running two other jobs. Evaluations during
# the run (100 games; blue / red wins): 0.13 / 0.05, 0.28 / 0.11, 0.47 / 0.15, 0.45 / 0.32, 0.46 / 0.21 at
# 200k ... 1M timesteps; red's exits at most 0.10, action saturation 0.17-0.50 (blue) and 0.23-0.70
# (red): no team collapsing (docs/data/zoo_blocks/maddpgv2_3v3_both_evaluations.npz,
# docs/img/zoo_maddpgv2_3v3_both.png):
#   python -m sb3_marl_gnn.zoo train --algo maddpgv2 --env Defence-3v3-v0 -f logs --eval-freq 200000
Defence-3v3-v0:
  <<: *both_teams
  n_timesteps: 1000000
