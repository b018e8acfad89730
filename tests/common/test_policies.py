"""The multi-team policy base (``common/policies.py``) shared by MADDPG, MADDPGv2 and MAPPO."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_marl_gnn.common import TeamLayout
from sb3_marl_gnn.common.policies import MultiTeamBasePolicy, default_optimizer_kwargs
from sb3_marl_gnn.maddpg.policies import MlpCriticPolicy as MADDPGMlpPolicy
from sb3_marl_gnn.maddpg.policies import MultiTeamPolicy
from sb3_marl_gnn.mappo.policies import MAPPOPolicy
from sb3_marl_gnn.mappo.policies import MlpCriticPolicy as MAPPOMlpPolicy

OBS = spaces.Box(-np.inf, np.inf, (6,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (3,), np.float32)
SIZES = {"blue": 2, "red": 1}
SMALL = {"net_arch": [8], "critic_kwargs": {"hidden": 8, "head_hidden": 8}}


def mlp_policy(cls: type, **kw) -> MultiTeamBasePolicy:
    kwargs = {**SMALL, **kw}
    if issubclass(cls, MultiTeamPolicy):
        kwargs["critic_kwargs"] = {**kwargs["critic_kwargs"], "action_hidden": 8}
    policy = cls(OBS, ACT, lambda _: 1e-3, SIZES, **kwargs)
    return policy


@pytest.mark.parametrize("cls", [MultiTeamPolicy, MAPPOPolicy], ids=lambda c: c.__name__)
def test_every_policy_is_the_one_base(cls):
    assert issubclass(cls, MultiTeamBasePolicy)
    for name in ("set_training_mode", "obs_to_tensor_rows", "team_actions", "_predict"):
        assert getattr(cls, name) is getattr(MultiTeamBasePolicy, name), name


def test_adam_is_fused_unless_the_user_chooses_and_mappo_adds_ppos_eps():
    assert default_optimizer_kwargs(th.optim.Adam, None) == {"fused": True}
    assert default_optimizer_kwargs(th.optim.AdamW, {"foreach": False}) == {"foreach": False}
    assert default_optimizer_kwargs(th.optim.SGD, {"momentum": 0.9}) == {"momentum": 0.9}
    user = {"lr": 1.0}
    default_optimizer_kwargs(th.optim.Adam, user, {"eps": 1e-5})
    assert user == {"lr": 1.0}  # the caller's dict is not changed
    assert mlp_policy(MADDPGMlpPolicy).optimizer_kwargs == {"fused": True}
    assert mlp_policy(MAPPOMlpPolicy).optimizer_kwargs == {"eps": 1e-5, "fused": True}
    assert mlp_policy(MAPPOMlpPolicy, optimizer_kwargs={"eps": 1e-8}).optimizer.defaults["eps"] == 1e-8


@pytest.mark.parametrize("cls", [MADDPGMlpPolicy, MAPPOMlpPolicy], ids=["MADDPG", "MAPPO"])
def test_predict_routes_rows_by_the_layout_and_checks_its_size(cls):
    policy = mlp_policy(cls, learning_teams=("red",))
    obs = th.randn(6, 6)
    copy_major = policy._predict(obs)
    assert th.equal(copy_major[[0, 1, 3, 4]], th.zeros(4, 3))  # blue does not learn: zeros
    order = th.tensor([2, 0, 1, 5, 3, 4])  # red first in each copy
    red_first = TeamLayout(2, SIZES, {"blue": np.array([[1, 2], [4, 5]]), "red": np.array([[0], [3]])})
    permuted = policy._predict(obs[order], layout=red_first)
    assert th.equal(permuted, copy_major[order])
    with pytest.raises(ValueError, match="layout has 6 rows, the observation 3"):
        policy._predict(obs[:3], layout=red_first)
    with pytest.raises(ValueError, match="whole games of 3 drones"):
        policy._predict(obs[:4])


@pytest.mark.parametrize("cls", [MADDPGMlpPolicy, MAPPOMlpPolicy], ids=["MADDPG", "MAPPO"])
def test_unknown_team_and_positional_extras_are_refused(cls):
    with pytest.raises(ValueError, match=r"learning_teams \['green'\] are not teams"):
        mlp_policy(cls, learning_teams=("green",))
    with pytest.raises(ValueError, match="flat Box observations"):
        cls(spaces.Dict({"a": OBS}), ACT, lambda _: 1e-3, SIZES, **SMALL)
    with pytest.raises(TypeError):  # a fifth positional argument would silently mean another option
        cls(OBS, ACT, lambda _: 1e-3, SIZES, ("blue",))
