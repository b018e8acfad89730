"""MADDPG's gradient step for every learning team at once (docs/design.md, "One step for all teams").

When the learning teams' networks have one architecture (equal team sizes, the same policy settings),
their actors, critics and target networks run as :class:`~sb3_marl_gnn.nn.teams.StackedNetwork`: the
teams' batches are concatenated, team by team, into one batch of ``T * B`` team transitions, and every
layer is one batched operation over the teams. The maths is the per-team step's
(:meth:`~sb3_marl_gnn.maddpg.algo.MADDPG._train_team`), term for term: each team's losses are computed on
its own rows, their sum is differentiated once (a team's parameters only reach its own loss, so each
gets exactly its own gradient), each network's gradients are clipped to its own norm, and each team's
optimisers step as before. Parameters agree with the per-team step to float32 rounding (the batched
matmuls sum in another order); ``tests/maddpg/test_team_step.py`` holds them to ``1e-5``.

Teams that differ (other sizes, a PyG critic, a critic module without the stacked layers) train one team
at a time through :meth:`~sb3_marl_gnn.maddpg.algo.MADDPG._train_team`, as does ``batch_teams = False``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch as th

from sb3_marl_gnn.common.optim import clip_grad_norms_grouped, polyak_update_all
from sb3_marl_gnn.nn.teams import StackedNetwork, same_architecture, supports_stacking

# The team policies (sb3_marl_gnn.maddpg.policies.TeamPolicy) and the model (a MADDPG) are typed Any here:
# the algorithm imports this module, so importing it back, even for types, would be an import circle.
TeamPolicy = Any

NETWORKS = ("actors", "actors_target", "critic", "critic_target", "critic_twin", "critic_twin_target")
"""The networks of a :class:`~sb3_marl_gnn.maddpg.policies.TeamPolicy` that the batched step stacks."""


def build_stacks(team_policies: Sequence[TeamPolicy], joint_gradient: bool) -> dict[str, StackedNetwork] | None:
    """The teams' networks as stacked networks, or ``None`` where they cannot run as one.

    They can when there are at least two teams, of one policy class and critic count, every network's
    layers take stacked parameters (:func:`~sb3_marl_gnn.nn.teams.supports_stacking`), the teams'
    networks are of one architecture, and (for the per-drone actor gradient) the critic has its own
    ``q_per_drone``, whose variants keep each team's rows together.
    """
    if len(team_policies) < 2:
        return None
    first = team_policies[0]
    if any(type(tp) is not type(first) or tp.n_critics != first.n_critics or tp.n_drones != first.n_drones
           for tp in team_policies):
        return None  # size-free networks can share an architecture across team sizes; their batches cannot
    if not joint_gradient and not hasattr(first.critic, "q_per_drone"):
        return None
    stacks = {}
    for name in NETWORKS:
        modules = [getattr(tp, name) for tp in team_policies]
        if modules[0] is None:
            continue
        if not all(supports_stacking(m) for m in modules) or not same_architecture(modules):
            return None
        stacks[name] = StackedNetwork(modules)
    return stacks


def _cat(parts: Sequence[th.Tensor]) -> th.Tensor:
    return th.cat(list(parts), dim=0)


def _hook_inputs(team_policies: Sequence[TeamPolicy], observations: Sequence[Any]) -> tuple[th.Tensor, th.Tensor,
                                                                                           tuple[th.Tensor, ...]]:
    """Each team's actor input, critic input and critic goal (its policy's hooks on its own batch),
    concatenated team by team: ``(T * B, n, D_actor)``, ``(T * B, n, D_critic)``, each goal ``(T * B, *)``."""
    actor_in = _cat([tp.actor_obs(obs) for tp, obs in zip(team_policies, observations)])
    critic_in = _cat([tp.critic_obs(obs) for tp, obs in zip(team_policies, observations)])
    goals = tuple(_cat(parts) for parts in zip(*[tp.critic_goal(obs) for tp, obs in zip(team_policies, observations)]))
    return actor_in, critic_in, goals


def train_teams_together(model: Any, stacks: dict[str, StackedNetwork], batches: Sequence[Any],
                         update_actor: bool = True) -> list[tuple[th.Tensor, th.Tensor | None]]:
    """One critic update of every learning team and (``update_actor``) one actor update and the soft target
    updates, as one batched step; the losses per team, as :meth:`MADDPG._train_team` returns them.

    Also sets ``model._step_q[team]`` and ``model._step_saturation[team]`` as the per-team step does.

    Shapes: each batch's observations ``(B, n, D)`` (or a dict of such), actions ``(B, n, 3)``, rewards and
    dones ``(B, 1)``; internally ``(T * B, ...)``, team by team.
    """
    teams = list(model.learning_teams)
    tps = [model.policy.teams[t] for t in teams]
    n_teams = len(tps)
    # Low-precision weights and activations (a measurement option, docs/benchmarks.md): every network runs in
    # ``dtype`` on float32 master parameters; losses, targets and the optimisers stay float32.
    dtype = model._stack_dtype

    def low(x: th.Tensor) -> th.Tensor:
        return x if dtype is None or not x.is_floating_point() else x.to(dtype)

    def per_team(x: th.Tensor) -> th.Tensor:  # (T * B, ...) -> (T, B * ...)
        return x.float().reshape(n_teams, -1)

    obs_a, obs_c, goals = (low(x) if isinstance(x, th.Tensor) else tuple(map(low, x))
                           for x in _hook_inputs(tps, [b.observations for b in batches]))
    next_a, next_c, next_goals = (low(x) if isinstance(x, th.Tensor) else tuple(map(low, x))
                                  for x in _hook_inputs(tps, [b.next_observations for b in batches]))
    actions = low(_cat([b.actions for b in batches]))
    rewards, dones = _cat([b.rewards for b in batches]), _cat([b.dones for b in batches])
    discount: Any = model.gamma if batches[0].discounts is None else _cat([b.discounts for b in batches])
    twin = "critic_twin" in stacks

    with th.no_grad():
        next_actions = stacks["actors_target"].bind(grad=False, dtype=dtype)(next_a)
        if model.target_policy_noise > 0:
            noise = (th.randn_like(next_actions) * model.target_policy_noise).clamp(
                -model.target_noise_clip, model.target_noise_clip)
            next_actions = (next_actions + noise).clamp(-1.0, 1.0)
        with model._critic_autocast():
            next_q = stacks["critic_target"].bind(grad=False, dtype=dtype)(next_c, next_actions, *next_goals)
            if twin:  # TD3's clipped double Q
                next_q = th.minimum(next_q, stacks["critic_twin_target"].bind(grad=False, dtype=dtype)(
                    next_c, next_actions, *next_goals))
        target_q = rewards + (1.0 - dones) * discount * next_q.float()

    with model._critic_autocast():
        q = stacks["critic"].bind(dtype=dtype)(obs_c, actions, *goals)
        q_twin = stacks["critic_twin"].bind(dtype=dtype)(obs_c, actions, *goals) if twin else None
    target = per_team(target_q)
    critic_losses = (per_team(q) - target).pow(2).mean(1)  # (T,): each team's mean squared TD error
    if q_twin is not None:
        critic_losses = critic_losses + (per_team(q_twin) - target).pow(2).mean(1)
    q_means = per_team(q.detach()).mean(1)
    for t, team in enumerate(teams):
        model._step_q[team] = q_means[t]
    for tp in tps:
        tp.critic_optimizer.zero_grad()
    critic_losses.sum().backward()  # a team's parameters reach only its own loss
    clip_grad_norms_grouped([tp.critic_parameters() for tp in tps], model.max_grad_norm)
    for tp in tps:
        tp.critic_optimizer.step()
    critic_losses = critic_losses.detach()
    if not update_actor:
        return [(critic_losses[t], None) for t in range(n_teams)]

    actors = stacks["actors"].bind(dtype=dtype)
    if model.actor_reg > 0:
        pre = actors.pre_activation(obs_a)
        own = th.tanh(pre)
    else:
        own = actors(obs_a)
    # The updated critic, as a constant: the gradients reach the actions only.
    critic = stacks["critic"].bind(grad=False, dtype=dtype)
    with model._critic_autocast():
        if model.actor_gradient == "joint":
            actor_losses = -per_team(critic(obs_c, own, *goals)).mean(1)
        else:
            q = critic.q_per_drone(obs_c, actions, own, *goals, critic_grad=False)  # (n, T * B, 1)
            actor_losses = -q.float().reshape(q.shape[0], n_teams, -1).mean(2).sum(0)
    if model.actor_reg > 0:
        actor_losses = actor_losses + model.actor_reg * per_team(pre.pow(2)).mean(1)
    saturation = per_team(own.detach().abs() > 0.99).mean(1)
    for t, team in enumerate(teams):
        model._step_saturation[team] = saturation[t]
    for tp in tps:
        tp.actor_optimizer.zero_grad()
    actor_losses.sum().backward()
    clip_grad_norms_grouped([tp.actors.parameters() for tp in tps], model.max_grad_norm)
    for tp in tps:
        tp.actor_optimizer.step()

    # Every target network of every team in one pass, each team in SB3's order (critic, twin, actors).
    pairs = [(net, target) for tp in tps for net, target in ((tp.critic, tp.critic_target),
                                                               (tp.critic_twin, tp.critic_twin_target),
                                                               (tp.actors, tp.actors_target)) if net is not None]
    polyak_update_all([(net.parameters(), target.parameters()) for net, target in pairs], model.tau)
    actor_losses = actor_losses.detach()
    return [(critic_losses[t], actor_losses[t]) for t in range(n_teams)]
