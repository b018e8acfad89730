# MAPPO with size-free (entity) actors, both teams learning in the default game (docs/transfer.md, "Head to
# head against learnt reds"): the settings of zoo_configs/mappo_3v3_entity.yml (32 copies x 64 steps, 80
# rollouts at every size: the same number of game steps), but blue and red both learn, against each other.
# The reds of the 5v5 runs are the from-scratch attackers that the transferred 3v3 blues meet head to head:
#   python -m sb3_marl_gnn.zoo train --algo mappo -conf zoo_configs/mappo_entity_both.yml --env Defence-5v5-v0 -f logs
#   python benchmarks/cross_play.py --size 5v5 --red logs --blue "both teams=logs" --exclude-partners
default: &both
  policy: GnnCriticPolicy
  policy_kwargs: "dict(actor='entity')"
  n_envs: 32
  n_timesteps: 983040          # 80 rollouts of 32 copies x 64 steps x 6 drones at 3v3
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
  learning_teams: [blue, red]
# n_timesteps counts drone steps, hence one block per size (80 rollouts each).
Defence-3v3-v0: {<<: *both, n_timesteps: 983040}
Defence-4v4-v0: {<<: *both, n_timesteps: 1310720}
Defence-5v5-v0: {<<: *both, n_timesteps: 1638400}
