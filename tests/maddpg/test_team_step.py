"""Every learning team in one batched step (sb3_marl_gnn/maddpg/team_step.py, nn/teams.py): stacked networks
compute each team's outputs and gradients, the batched step trains every team as the per-team step does, and
teams that cannot be stacked fall back to one step per team."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from test_host_syncs import count_reads

from sb3_marl_gnn import MADDPG, MADDPGv2, make_defence_vec_env
from sb3_marl_gnn.common.policies import map_obs
from sb3_marl_gnn.maddpg.policies import TeamActors
from sb3_marl_gnn.nn import make_critic
from sb3_marl_gnn.nn.entity import EntityEncoder, entity_critic
from sb3_marl_gnn.nn.teams import StackedNetwork, supports_stacking

TINY_GNN = {"gnn_hidden": 8, "pool_hidden": 8, "action_hidden": 8, "head_hidden": 8}
TINY_MLP = {"hidden": 8, "action_hidden": 8, "head_hidden": 8}


def _critics(kind: str, n: int, goal: bool, **kwargs):
    tiny = TINY_GNN if kind.startswith("gnn") else TINY_MLP
    return [make_critic(kind, obs_dim=13, action_dim=3, n_nodes=n, goal_dim=int(goal), **tiny, **kwargs)
            for _ in range(2)]


@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.parametrize("kind,goal,extra", [("gnn_q", False, {}), ("gnn_q", True, {"gnn_heads": 2}),
                                             ("mlp_q", False, {}), ("mlp_q", True, {})])
def test_a_stacked_critic_gives_each_team_its_own_values_and_gradients(kind, goal, extra, n):
    torch.manual_seed(0)
    critics = _critics(kind, n, goal, **extra)
    obs = [torch.randn(4, n, 13) for _ in critics]
    act = [torch.randn(4, n, 3) for _ in critics]
    own = [torch.randn(4, n, 3) for _ in critics]
    goals = [(torch.randn(4, 1),) if goal else () for _ in critics]
    joined_goal = (torch.cat([g[0] for g in goals]),) if goal else ()
    stacked = StackedNetwork(critics)

    out = stacked.bind()(torch.cat(obs), torch.cat(act), *joined_goal)  # (2 * 4, 1)
    out.square().sum().backward()
    stacked_grads = [[p.grad.clone() for p in c.parameters()] for c in critics]
    for c in critics:
        c.zero_grad()
    ref = [c(o, a, *g) for c, o, a, g in zip(critics, obs, act, goals)]
    sum(r.square().sum() for r in ref).backward()
    torch.testing.assert_close(out, torch.cat(ref), rtol=1e-5, atol=1e-6)
    for c, grads in zip(critics, stacked_grads):
        for p, g in zip(c.parameters(), grads):
            torch.testing.assert_close(g, p.grad, rtol=1e-4, atol=1e-6)

    q = stacked.bind(grad=False).q_per_drone(torch.cat(obs), torch.cat(act), torch.cat(own), *joined_goal)
    ref_q = torch.cat([c.q_per_drone(o, a, w, *g) for c, o, a, w, g in zip(critics, obs, act, own, goals)], dim=1)
    assert q.shape == (n, 8, 1)
    torch.testing.assert_close(q, ref_q, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("share", [True, False])
def test_stacked_actors_and_entity_networks_match_each_team(share):
    torch.manual_seed(1)
    actors = [TeamActors(3, 13, 3, share_parameters=share, net_arch=(8,)) for _ in range(2)]
    entity = {"n_landmarks": 0, "extra_dim": 0, "embed_dim": 8, "heads": 2}
    entity_actors = [TeamActors(3, 25, 3, share_parameters=True, net_arch=(8,), entity=entity) for _ in range(2)]
    for nets, width in ((actors, 13), (entity_actors, 25)):
        obs = [torch.randn(4, 3, width) for _ in nets]
        out = StackedNetwork(nets).bind()(torch.cat(obs))
        torch.testing.assert_close(out, torch.cat([a(o) for a, o in zip(nets, obs)]), rtol=1e-5, atol=1e-6)
    critics = [entity_critic("gnn_q", entity, lambda dim, extra: make_critic(
        "gnn_q", obs_dim=dim, action_dim=3, n_nodes=3, **TINY_GNN, **extra)) for _ in range(2)]
    obs, act = [torch.randn(4, 3, 25) for _ in critics], [torch.randn(4, 3, 3) for _ in critics]
    out = StackedNetwork(critics).bind()(torch.cat(obs), torch.cat(act))
    torch.testing.assert_close(out, torch.cat([c(o, a) for c, o, a in zip(critics, obs, act)]), rtol=1e-5, atol=1e-6)
    assert supports_stacking(EntityEncoder(0, 0, 8, 2))


def test_networks_that_cannot_be_stacked_are_refused():
    pyg = make_critic("gnn_q", obs_dim=13, action_dim=3, n_nodes=3, impl="pyg", **TINY_GNN)
    assert not supports_stacking(pyg)
    with pytest.raises(ValueError, match="differ in architecture"):
        StackedNetwork([*_critics("mlp_q", 2, False)[:1], *_critics("mlp_q", 3, False)[:1]])


def _model(cls, policy: str, n_blue: int = 2, n_red: int = 2, **kwargs):
    env = make_defence_vec_env(n_envs=4, n_blue=n_blue, n_red=n_red, seed=0, max_cycles=10,
                               goal_conditioned=cls is MADDPGv2)
    policy_kwargs = {"net_arch": [16], "critic_kwargs": TINY_GNN if policy == "GnnCriticPolicy" else TINY_MLP,
                     **kwargs.pop("policy_kwargs", {})}
    model = cls(policy, env, learning_teams=["blue", "red"], batch_size=16, seed=0, learning_starts=10_000_000,
                n_threads=1, policy_kwargs=policy_kwargs, **kwargs)
    model.learn(4 * 10 * (n_blue + n_red) * 3)  # collect only (learning_starts): three games per copy
    return model


def _in_float64(model) -> None:
    """The model's networks and its replay samples in float64, where the two steps' summation orders
    differ by ~1e-16 instead of float32's ~1e-7, which training amplifies (see the test below)."""
    model.policy.double()
    sample = model.replay_buffer.sample

    def sample64(batch_size, env=None):
        def conv(x):
            return x.double() if isinstance(x, torch.Tensor) and x.is_floating_point() else x
        return {team: s._replace(observations=map_obs(conv, s.observations), actions=conv(s.actions),
                                 next_observations=map_obs(conv, s.next_observations), rewards=conv(s.rewards),
                                 dones=conv(s.dones), discounts=conv(s.discounts))
                for team, s in sample(batch_size, env).items()}

    model.replay_buffer.sample = sample64


@pytest.mark.parametrize("cls,policy,kwargs", [
    (MADDPG, "GnnCriticPolicy", {}),
    (MADDPG, "MlpCriticPolicy", {"actor_reg": 1e-3}),
    (MADDPGv2, "GnnCriticPolicy", {"policy_kwargs": {"n_critics": 2}, "policy_delay": 2}),
    (MADDPGv2, "MlpCriticPolicy", {"actor_gradient": "joint"}),
    (MADDPG, "GnnCriticPolicy", {"policy_kwargs": {"actor": "entity"}}),
])
def test_the_batched_step_trains_every_team_as_the_per_team_step(cls, policy, kwargs):
    """30 gradient steps from the same weights and batches (enough for ``policy_delay=2`` to update the actors
    15 times and the targets to move every step): parameters within 1e-5 of each tensor's scale.

    In float64: in float32 the graph critic's own training turns a one-ulp change of one weight into
    ~2.5e-5 after 100 steps (docs/benchmarks.md), so no two summation orders stay within 1e-5 there."""
    model = _model(cls, policy, **copy.deepcopy(kwargs))
    batched, per_team = copy.deepcopy(model), copy.deepcopy(model)
    batched.batch_teams, per_team.batch_teams = True, False
    for m in (batched, per_team):
        _in_float64(m)
        torch.manual_seed(1)
        np.random.seed(1)
        m.train(gradient_steps=30, batch_size=m.batch_size)
    assert batched._team_stacks() is not None and per_team._team_stacks() is None
    before = model.policy.state_dict()
    after_a, after_b = batched.policy.state_dict(), per_team.policy.state_dict()
    assert list(after_a) == list(before), "the batched step changed the policy's state_dict keys"
    assert not all(torch.equal(before[k], after_b[k].float()) for k in before), "nothing was trained"
    for name in before:
        scale = max(float(after_b[name].abs().max()), 1e-2) if after_b[name].numel() else 1.0
        diff = float((after_a[name] - after_b[name]).abs().max()) if after_b[name].numel() else 0.0
        assert diff <= 1e-5 * scale, f"{name}: batched and per-team steps differ by {diff:.2e} (scale {scale:.2e})"
    for key, value in per_team._last_losses.items():
        assert batched._last_losses[key] == pytest.approx(value, rel=1e-6, abs=1e-9), key


def test_teams_that_cannot_run_as_one_train_one_at_a_time():
    uneven = _model(MADDPG, "MlpCriticPolicy", n_blue=1, n_red=2)
    uneven.batch_teams = True
    assert uneven._team_stacks() is None  # other team sizes: other networks
    uneven.train(gradient_steps=2, batch_size=16)  # and it trains, one team at a time
    assert {"blue/critic_loss", "red/critic_loss"} <= set(uneven._last_losses)
    size_free = _model(MADDPG, "GnnCriticPolicy", n_blue=1, n_red=2, policy_kwargs={"actor": "entity"})
    size_free.batch_teams = True  # one architecture for both teams, but batches of other team sizes
    assert size_free._team_stacks() is None
    size_free.train(gradient_steps=2, batch_size=16)

    class OwnStep(MADDPG):
        def _train_team(self, team, batch, update_actor=True):
            return super()._train_team(team, batch, update_actor)

    model = _model(MADDPG, "MlpCriticPolicy")
    own = OwnStep("MlpCriticPolicy", model.env, learning_teams=["blue", "red"], learning_starts=0, n_threads=1)
    own.batch_teams = True
    assert own._team_stacks() is None  # a subclass's own per-team step is kept


def test_the_default_batches_teams_on_cuda_only_and_reads_the_device_once():
    model = _model(MADDPG, "GnnCriticPolicy")
    assert model.batch_teams is None and model._team_stacks() is None  # CPU: the per-team step
    model.batch_teams = True
    stacks = model._team_stacks()
    assert stacks is not None and model._team_stacks() is stacks  # built once per set of team policies
    with count_reads() as reads:
        model.train(gradient_steps=3, batch_size=16)
    assert reads == ["tolist"], f"the batched step read the device {len(reads)} times: {reads}"


def test_a_model_trained_batched_saves_and_loads_as_before(tmp_path):
    model = _model(MADDPG, "GnnCriticPolicy")
    model.batch_teams = True
    model.train(gradient_steps=2, batch_size=16)
    twin = copy.deepcopy(model)  # the stacks' bound tensors are no graph leaves: copied as their modules
    assert twin._stacks_cache[0][0] is twin.policy.teams["blue"]
    twin.train(gradient_steps=1, batch_size=16)
    model.save(tmp_path / "m.zip")
    loaded = MADDPG.load(tmp_path / "m.zip", env=model.env)
    for name, value in model.policy.state_dict().items():
        assert torch.equal(value, loaded.policy.state_dict()[name]), name
    loaded.replay_buffer = model.replay_buffer
    loaded.set_logger(model.logger)
    loaded.batch_teams = True
    loaded.train(gradient_steps=1, batch_size=16)  # the loaded policy gets its own stacks
    assert loaded._stacks_cache[0][0] is loaded.policy.teams["blue"]
