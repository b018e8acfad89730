"""Small, fast MADDPGv2 set-ups for tests."""

from __future__ import annotations

from sb3_marl_gnn import MADDPGv2, make_defence_vec_env

SMALL = {"net_arch": [32, 32], "critic_kwargs": {"gnn_hidden": 16, "pool_hidden": 16, "action_hidden": 16,
                                                 "head_hidden": 16}}
SMALL_MLP = {"net_arch": [32, 32], "critic_kwargs": {"hidden": 16, "action_hidden": 16, "head_hidden": 16}}


def goal_env(n_envs=2, n_blue=1, n_red=1, seed=0, max_cycles=10, **kw):
    return make_defence_vec_env(n_envs=n_envs, n_blue=n_blue, n_red=n_red, seed=seed, max_cycles=max_cycles,
                                goal_conditioned=True, **kw)


def small_model(policy="GnnCriticPolicy", n_envs=2, n_blue=1, n_red=1, seed=0, max_cycles=10, **kw):
    env = goal_env(n_envs, n_blue, n_red, seed, max_cycles)
    kwargs = dict(learning_starts=4 * env.num_envs, batch_size=16, buffer_size=500, seed=seed,
                  policy_kwargs=SMALL if policy == "GnnCriticPolicy" else SMALL_MLP)
    kwargs.update(kw)
    return MADDPGv2(policy, env, **kwargs), env
