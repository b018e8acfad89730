# The seed study (issue 26, docs/study.md): which of MADDPG, MADDPGv2 and MAPPO learns the defence game at
# 1v1, 2v2 and 3v3 with both teams learning, and what the graph critic (GATv2 + GMT) brings over an MLP
# critic on the same runs. Every run is a zoo train run of the algorithm's config block (zoo_configs/
# <algo>.yml) with the overrides below; budgets are training games (the study's 30-step games: max_cycles
# 30, the game's default), counted by the study's callback, which stops training after that many games.
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/seed_study.yml --jobs 2 -f logs
#   python -m sb3_marl_gnn.zoo study zoo_configs/studies/seed_study.yml --quick -f logs     # smoke test
name: seed_study
description: the study's experiments x {graph, MLP} critic, both teams learning
# 1v1 runs are cheap: the protocol's 10 seeds; 2v2 / 3v3 take their own 3 (or --seeds N for all).
seeds: 10
protocol:
  n_evaluations: 20      # evenly spaced in games (every 250 games of 5,000; every 500 of 10,000)
  eval_games: 100        # per team and opponent, the same games (seed eval_seed) at every point and run
  final_games: 1000
  absolute_factor: 10    # best interim policy per team on 1,000 fresh games
  n_eval_envs: 20
  eval_seed: 1000000
  checkpoints: 10        # exact-resume checkpoints per run (each a model + replay buffer file)
factors:
  critic: [GnnCriticPolicy, MlpCriticPolicy]

# The study's settings for 2v2 / 3v3 (docs/learning.md: one-step targets, one gradient step per game step,
# 8 copies, exploration std decaying to 0.5, unsorted opponent slots, no exit penalty, no approach shaping),
# over maddpgv2.yml's both-teams blocks, which hold finding 7's recipe.
templates:
  study_settings: &study_settings
    params:
      n_steps: 1
      n_envs: 8
      gradient_steps: -1
      updates_per_game_step: 1.0
      exploration_std: "(1.0, 0.5)"
    env_kwargs:
      sort_opponents: false
      exit_penalty: 0.0
      red_approach_shaping: 0.0

setups:
  1v1_maddpg:
    env: Defence-1v1-v0
    algo: maddpg
    games: 5000
    learning_teams: [blue, red]
  1v1_maddpgv2:
    env: Defence-1v1-v0
    algo: maddpgv2
    games: 5000
    learning_teams: [blue, red]
  1v1_mappo:
    env: Defence-1v1-v0
    algo: mappo
    games: 5000
    learning_teams: [blue, red]
  # 2v2 and 3v3 at the study's settings do not fit one sitting of ~2.5 hours on one core (one gradient step per
  # game step: a quarter of a 2v2 graph-critic run took 3,600 CPU s for 2,631 games, docs/study.md "Budgets"). They
  # run 5,000 (2v2) and 2,500 (3v3) of the study's 10,000 games, the same for both critics and every seed, and the
  # report labels them "scaled" (full_games). The recipe's 0.25 updates per game step fit its full budget.
  # Measured per run here (2026-12-24, training CPU s, graph / MLP critic): 2v2 5,443-6,450 / 838-1,000; 3v3
  # 2,687-3,009 / 626-672; 3v3 recipe 3,442-4,090 / 894-939 (3 seeds each).
  2v2_maddpgv2:
    env: Defence-2v2-v0
    algo: maddpgv2
    games: 5000
    full_games: 10000
    seeds: 3
    learning_teams: [blue, red]
    factors:
      settings:
        study: *study_settings
  3v3_maddpgv2:
    env: Defence-3v3-v0
    algo: maddpgv2
    games: 2500
    full_games: 10000
    seeds: 3
    learning_teams: [blue, red]
    factors:
      settings:
        study: *study_settings
  # settings=recipe: maddpgv2.yml's 3v3 both-teams block as it is (finding 7: 3-step returns, 4 gradient steps
  # per VecEnv step of 16 copies, sorted opponent slots, actor_reg 1e-3, exit penalty 10, red approach shaping),
  # the settings that learn best today.
  3v3_maddpgv2_recipe:
    env: Defence-3v3-v0
    algo: maddpgv2
    games: 10000
    seeds: 3
    learning_teams: [blue, red]
    factors:
      settings:
        recipe: {}

  # Beyond the seed (issue 36): MAPPO, the strongest and cheapest 1v1 learner here, at 2v2 and 3v3 with
  # mappo.yml's blocks for those sizes (both teams learning), 5 seeds.
  2v2_mappo:
    env: Defence-2v2-v0
    algo: mappo
    games: 10000
    seeds: 5
    learning_teams: [blue, red]
  3v3_mappo:
    env: Defence-3v3-v0
    algo: mappo
    games: 10000
    seeds: 5
    learning_teams: [blue, red]

# --quick: every set-up at 40 games, 1 seed, a tiny protocol (minutes in all on 2 cores).
quick:
  games: 40
  seeds: 1
  protocol: {n_evaluations: 2, eval_games: 8, final_games: 16, absolute_factor: 2, n_eval_envs: 4, checkpoints: 2}
