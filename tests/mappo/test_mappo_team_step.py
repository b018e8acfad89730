"""MAPPO's minibatch evaluation for every learning team at once (sb3_marl_gnn/mappo/team_step.py): the same
update as one evaluation per team, and the per-team path where teams cannot run as one."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from test_host_syncs import count_reads

from sb3_marl_gnn import MAPPO, make_defence_vec_env


def _model(policy: str, n_blue: int = 2, n_red: int = 2, share: bool = True, **policy_kwargs):
    env = make_defence_vec_env(n_envs=4, n_blue=n_blue, n_red=n_red, seed=0, max_cycles=10)
    tiny = {"gnn_hidden": 8, "pool_hidden": 8, "head_hidden": 8} if policy == "GnnCriticPolicy" else {
        "hidden": 8, "head_hidden": 8}
    model = MAPPO(policy, env, learning_teams=["blue", "red"], n_steps=16, batch_size=32, seed=0, n_threads=1,
                  share_parameters=share, policy_kwargs={"net_arch": [16], "critic_kwargs": tiny, **policy_kwargs})
    model.learn(16 * 4 * 4 * 2)  # two rollouts and their updates: a rollout in the buffer
    return model


@pytest.mark.parametrize("policy,share,kwargs", [("GnnCriticPolicy", True, {}), ("MlpCriticPolicy", False, {}),
                                                 ("GnnCriticPolicy", True, {"actor": "entity"})])
def test_the_batched_update_is_the_per_team_update(policy, share, kwargs):
    """One update (5 epochs of 4 minibatches) from the same weights and rollout: parameters to 1e-5."""
    model = _model(policy, share=share, **kwargs)
    batched, per_team = copy.deepcopy(model), copy.deepcopy(model)
    batched.batch_teams, per_team.batch_teams = True, False
    for m in (batched, per_team):
        torch.manual_seed(1)
        np.random.seed(1)
        m.train()
    assert batched._team_stacks() is not None and per_team._team_stacks() is None
    before, a, b = model.policy.state_dict(), batched.policy.state_dict(), per_team.policy.state_dict()
    assert list(a) == list(before)
    assert not all(torch.equal(before[k], b[k]) for k in before), "nothing was trained"
    for name in before:
        if not b[name].is_floating_point() or not b[name].numel():
            continue
        scale = max(float(b[name].abs().max()), 1e-2)
        assert float((a[name] - b[name]).abs().max()) <= 1e-5 * scale, name
    for key, value in per_team._last_losses.items():
        assert batched._last_losses[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key


def test_teams_that_cannot_run_as_one_are_evaluated_one_at_a_time_and_the_update_reads_the_device_once():
    uneven = _model("GnnCriticPolicy", n_blue=1, n_red=2, actor="entity")  # size-free: one architecture, two sizes
    uneven.batch_teams = True
    assert uneven._team_stacks() is None
    uneven.train()
    model = _model("MlpCriticPolicy")
    assert model.batch_teams is None and model._team_stacks() is None  # CPU default: per team
    model.batch_teams = True
    with count_reads() as reads:
        model.train()
    assert reads == ["tolist"], reads
