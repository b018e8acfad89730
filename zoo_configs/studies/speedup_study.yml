# The local executor's speed-up (docs/study.md, "Measured"): four short 1v1 runs (MADDPG and MAPPO, both
# teams learning, both critics, 300 games each) with the seed study's protocol cut to 2 interim evaluations,
# timed with 1 job and with 2 (the driver's "finished in" line):
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/speedup_study.yml --jobs 1 --no-report -f logs_j1
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/speedup_study.yml --jobs 2 --no-report -f logs_j2
name: speedup
seeds: 1
protocol:
  n_evaluations: 2
  eval_games: 100
  final_games: 1000
  absolute_factor: 10
  n_eval_envs: 20
  eval_seed: 1000000
  checkpoints: 2
factors:
  critic: [GnnCriticPolicy, MlpCriticPolicy]
setups:
  1v1_maddpg:
    env: Defence-1v1-v0
    algo: maddpg
    games: 300
    learning_teams: [blue, red]
  1v1_mappo:
    env: Defence-1v1-v0
    algo: mappo
    games: 300
    learning_teams: [blue, red]
