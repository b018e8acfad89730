# Transfer across team sizes (docs/study.md, "Transfer across team sizes"; docs/transfer.md): do size-free
# (entity) actors trained at one size play others? MAPPO and MADDPG with policy_kwargs dict(actor='entity'),
# each with the graph critic (GnnCriticPolicy) and the MLP critic, blue learning against the scripted red,
# trained at 1v1, 2v2, 3v3, 4v4 and 5v5 with one budget and one config block per algorithm (so the 2v2 and
# 3v3 runs are the transferred ones and every size's runs are the from-scratch row at that size), 5 seeds.
# Every run's final and best policy, and an untrained policy of its set-up, is evaluated at each of
# eval_sizes against the scripted red; the report gives the train-size x eval-size matrix, the from-scratch
# row, the untrained baseline, the normalised transfer score and a heatmap per algorithm and critic.
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/transfer_study.yml -f logs            # the study
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/transfer_study.yml --quick -f logs    # smoke test
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/transfer_study.yml --setups 'mappo_*' -f logs
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/transfer_study.yml --setups 'maddpg_reg_*' -f logs
#
# Cost. MAPPO (estimated from the first 150-300 games' training CPU, 2026-12-23, times 3 for the longer games of
# a blue that has learnt): 0.010 s a game with the graph critic and 0.006 s with the MLP critic at 3v3,
# 0.026 / 0.014 s at 5v5: ~1,000 s per seed over the five sizes with the graph critic, ~600 s with the MLP
# critic, ~2 CPU-hours for MAPPO's 50 runs. MADDPG, measured (2026-12-24, 2-core AMD EPYC VM, one torch
# thread, two runs at a time): maddpg_3v3 with the MLP critic at the earlier budget of 2,000 games took 83-96
# training CPU seconds a run and ~2 minutes of wall time with its evaluations at all seven sizes, and
# learnt nothing (final win rates 0.00-0.19 at 3v3 against an untrained 0.07-0.12; the bundles are in
# docs/data/transfer/maddpg_3v3_2000_games/). Hence 10,000 games, where zoo_configs/maddpg_3v3_blue.yml
# passes 0.65. Measured at 10,000 games (2026-12-24, MLP critic): training CPU s per run 135-307 at 1v1,
# 329-622 at 2v2, 508-809 at 3v3, 631-1,222 at 4v4, 1,126-2,305 at 5v5, ~5.5 CPU-hours for the MLP critic's
# 25 runs; with the graph critic 604-667 at 1v1, 1,132-1,480 at 2v2, 1,404-1,630 at 3v3 (2.4-3.2x; 4.8
# CPU-hours for its 15 runs). maddpg_reg_* (2026-12-25, two such VMs) costs more, the games of a defending blue being
# longer: MLP critic 284-371 at 1v1, 633-748 at 2v2, 913-1,140 at 3v3, 1,212-1,896 at 4v4, 2,319-2,814 at 5v5;
# graph critic 503-589 at 1v1, 1,669-1,746 (two runs) at 2v2, 2,029-2,644 at 3v3, 3,291-4,124 at 4v4; ~30 CPU-hours for its 50 runs
# (the graph critic's 5v5 runs estimated at ~6,500 s each).
# Run it a set-up at a time with --results (bundles survive the machine).
name: transfer_study
description: entity actors trained at 1v1..5v5 (blue vs scripted red), evaluated at 1v1..5v5, 3v5 and 5v3
seeds: 5
eval_sizes: [1v1, 2v2, 3v3, 4v4, 5v5, 3v5, 5v3]
protocol:
  n_evaluations: 10      # interim evaluations (the best interim policy per run is among them)
  eval_games: 50
  final_games: 200       # the final and untrained policies' games at every size (seed eval_seed + 1,000,003)
  absolute_factor: 4     # the best interim policy on 200 fresh games at every size
  n_eval_envs: 20
  eval_seed: 1000000
  checkpoints: 4
factors:
  critic: [GnnCriticPolicy, MlpCriticPolicy]

# One inline block per algorithm, the same at every size (a zoo config file's blocks differ between env ids,
# so its set-ups would not count as one set-up at other sizes). n_timesteps is only a bound: the study's
# callback stops each run after its games.
templates:
  mappo: &mappo
    algo: mappo
    games: 5000
    learning_teams: [blue]
    opponent: heuristic
    block:             # zoo_configs/mappo_3v3_entity.yml's settings (mappo_3v3_blue.yml's, entity actor)
      policy_kwargs: "dict(actor='entity')"
      n_envs: 32
      n_timesteps: 10000000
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
  maddpg: &maddpg
    algo: maddpg
    games: 10000       # at 2,000 games MADDPG learnt nothing at 3v3 (measured, see the cost note above)
    learning_teams: [blue]
    opponent: heuristic
    block:             # zoo_configs/maddpg_3v3_blue.yml's settings (3-step returns, 0.25 updates per game step)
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

setups:
  mappo_1v1: {<<: *mappo, env: Defence-1v1-v0}
  mappo_2v2: {<<: *mappo, env: Defence-2v2-v0}
  mappo_3v3: {<<: *mappo, env: Defence-3v3-v0}
  mappo_4v4: {<<: *mappo, env: Defence-4v4-v0}
  mappo_5v5: {<<: *mappo, env: Defence-5v5-v0}
  maddpg_1v1: {<<: *maddpg, env: Defence-1v1-v0}
  maddpg_2v2: {<<: *maddpg, env: Defence-2v2-v0}
  maddpg_3v3: {<<: *maddpg, env: Defence-3v3-v0}
  maddpg_4v4: {<<: *maddpg, env: Defence-4v4-v0}
  maddpg_5v5: {<<: *maddpg, env: Defence-5v5-v0}
  # MADDPG with Lowe et al.'s actor regulariser (actor_reg 1e-3 on mean(pre_tanh ** 2), zoo_configs/maddpg.yml's):
  # without it 10 of 15 graph-critic and 5 of 25 MLP-critic runs above collapse onto the action bounds
  # (docs/transfer.md, "Why MADDPG runs collapse"; zoo_configs/studies/actor_reg_1v1.yml). Run ids
  # maddpg_reg_<size>/<critic>/actor_reg=0.001/seed_<s>; the report's group "maddpg, <critic>, actor_reg=0.001".
  maddpg_reg_1v1: {<<: *maddpg, env: Defence-1v1-v0, factors: {actor_reg: [1.0e-3]}}
  maddpg_reg_2v2: {<<: *maddpg, env: Defence-2v2-v0, factors: {actor_reg: [1.0e-3]}}
  maddpg_reg_3v3: {<<: *maddpg, env: Defence-3v3-v0, factors: {actor_reg: [1.0e-3]}}
  maddpg_reg_4v4: {<<: *maddpg, env: Defence-4v4-v0, factors: {actor_reg: [1.0e-3]}}
  maddpg_reg_5v5: {<<: *maddpg, env: Defence-5v5-v0, factors: {actor_reg: [1.0e-3]}}

# --quick: 40 games per run, 2 seeds, a tiny protocol (every size still evaluated): a smoke test of the
# whole study, tens of minutes on 2 cores.
quick:
  games: 40
  seeds: 2
  protocol: {n_evaluations: 2, eval_games: 8, final_games: 16, absolute_factor: 2, n_eval_envs: 4, checkpoints: 2}
