# Does Lowe et al.'s actor regulariser keep MADDPG's entity actor off tanh's flat ends? (docs/transfer.md,
# "Why MADDPG runs collapse"). The transfer study's MADDPG recipe (zoo_configs/maddpg_3v3_blue.yml's settings,
# entity actor, actor_reg 0) at 1v1, where 4 of 5 graph-critic runs and 2 of 5 MLP-critic runs learnt nothing
# in 10,000 games, every action value of their final models at the bounds; their win rate was frozen from
# the first evaluation on (1,000 games), so 1,500 games tell a collapsed run from one that learns. Crossed:
# actor_reg 0 (the transfer study's) and 1e-3 (zoo_configs/maddpg.yml's), both critics, 5 seeds: 20 runs.
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/actor_reg_1v1.yml -f logs
# Cost, measured (2026-12-25, 2-core AMD EPYC VM, one torch thread, beside two other training runs): 86-102
# training CPU s per graph-critic run, 39-51 per MLP-critic run; 23 CPU minutes for the 20.
name: actor_reg_1v1
description: does Lowe's actor_reg=1e-3 keep MADDPG's entity actor off the tanh bounds? 1v1, first 1,500 games
seeds: [0, 1, 2, 3, 4]
eval_sizes: [1v1]
protocol:
  n_evaluations: 3
  eval_games: 50
  final_games: 200
  absolute_factor: 4
  n_eval_envs: 20
  eval_seed: 1000000
  checkpoints: 1
factors:
  critic: [GnnCriticPolicy, MlpCriticPolicy]
  actor_reg: [0.0, 1.0e-3]
setups:
  maddpg_1v1:
    algo: maddpg
    games: 1500
    learning_teams: [blue]
    opponent: heuristic
    env: Defence-1v1-v0
    block:             # transfer_study.yml's MADDPG block (zoo_configs/maddpg_3v3_blue.yml's settings, entity actor)
      policy_kwargs: "dict(actor='entity')"
      n_envs: 16
      n_timesteps: 10000000
      learning_rate: 5.0e-4
      buffer_size: 100000
      n_steps: 3
      learning_starts: 1000
      batch_size: 128
      tau: 0.01
      gamma: 0.99
      train_freq: 1
      gradient_steps: -1
      updates_per_game_step: 0.25
      max_grad_norm: 1.0
      exploration_std: 1.0
      exploration_decay: 2.0e-4
      share_parameters: true
