# A tiny study for the tests and a smoke test of the study command (docs/study.md): two 1v1 set-ups, both
# teams learning, both critics, 2 seeds, 24 games per run, 10-step games, small networks; seconds per run.
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/quick_study.yml --jobs 2 -f logs
name: quick_study
seeds: 2
protocol:
  n_evaluations: 3
  eval_games: 8
  final_games: 16
  absolute_factor: 2
  n_eval_envs: 4
  checkpoints: 3
factors:
  critic: [GnnCriticPolicy, MlpCriticPolicy]
setups:
  1v1_maddpg:
    env: Defence-1v1-v0
    algo: maddpg
    games: 24
    learning_teams: [blue, red]
    params:
      n_envs: 4
      learning_starts: 32
      batch_size: 16
      policy_kwargs: "dict(net_arch=[16])"
    env_kwargs: {max_cycles: 10}
  1v1_mappo:
    env: Defence-1v1-v0
    algo: mappo
    games: 24
    learning_teams: [blue, red]
    params:
      n_envs: 4
      n_steps: 16
      batch_size: 32
      policy_kwargs: "dict(net_arch=[16])"
    env_kwargs: {max_cycles: 10}
