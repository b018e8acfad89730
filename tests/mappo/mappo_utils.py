"""Small, fast MAPPO set-ups for tests."""

from __future__ import annotations

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.mappo import MAPPO

SMALL = {"net_arch": [32, 32], "critic_kwargs": {"gnn_hidden": 16, "pool_hidden": 16, "head_hidden": 16}}
SMALL_MLP = {"net_arch": [32, 32], "critic_kwargs": {"hidden": 16, "head_hidden": 16}}


def small_model(policy="GnnCriticPolicy", n_envs=2, n_blue=1, n_red=1, seed=0, max_cycles=10, **kw):
    env = make_defence_vec_env(n_envs=n_envs, n_blue=n_blue, n_red=n_red, seed=seed, max_cycles=max_cycles)
    kwargs = dict(n_steps=8, batch_size=8, n_epochs=2, seed=seed,
                  policy_kwargs=SMALL if policy == "GnnCriticPolicy" else SMALL_MLP)
    kwargs.update(kw)
    return MAPPO(policy, env, **kwargs), env
