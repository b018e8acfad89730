"""Every shipped config block builds its model and trains a few hundred timesteps."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
from conftest import algo_class_or_skip

from sb3_marl_gnn.zoo import hyperparams as hp
from sb3_marl_gnn.zoo.registry import make_env

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "zoo_configs"
CASES = [(algo, cls, env_id) for algo, cls in (("maddpg", "MADDPG"), ("maddpgv2", "MADDPGv2"), ("mappo", "MAPPO"))
         for env_id in ("Defence-1v1-v0", "Defence-2v2-v0", "Defence-3v3-v0")]
#: Extra config files (used with -conf): (file, algorithm, class, env id).
EXTRA = [("learning_3v3.yml", "maddpg", "MADDPG", "Defence-3v3-v0"),
         ("maddpg_3v3_blue.yml", "maddpg", "MADDPG", "Defence-3v3-v0"),
         ("maddpg_3v3_red.yml", "maddpg", "MADDPG", "Defence-3v3-v0"),
         ("mappo_3v3_blue.yml", "mappo", "MAPPO", "Defence-3v3-v0"),
         ("mappo_3v3_red.yml", "mappo", "MAPPO", "Defence-3v3-v0")]
#: Only what makes a few hundred timesteps include gradient steps; the networks are the config's.
FAST = {"maddpg": {"learning_starts": 48, "batch_size": 32}, "maddpgv2": {"learning_starts": 48, "batch_size": 32},
        "mappo": {"n_steps": 16, "batch_size": 16}}


@pytest.mark.parametrize("file, algo, cls_name, env_id", [(f"{a}.yml", a, c, e) for a, c, e in CASES] + EXTRA)
def test_config_trains(file, algo, cls_name, env_id):
    cls = algo_class_or_skip(cls_name)
    block = hp.prepare_block(hp.block_for_env(hp.load_config_file(CONFIGS / file), env_id), cls)
    kwargs = {**hp.algorithm_kwargs(block), **FAST[algo]}
    policy = kwargs.pop("policy")
    env = make_env(env_id, n_envs=2, seed=0, **{**(block.get("env_kwargs") or {}), "max_cycles": 10})
    model = cls(policy, env, seed=0, **kwargs)
    before = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    model.learn(300)
    assert model.num_timesteps >= 300
    changed = [k for k, v in model.policy.state_dict().items() if not np.array_equal(v.numpy(), before[k].numpy())]
    assert changed, "no weight changed: the config trained no gradient step"

