"""MAPPO's minibatch evaluation for every learning team at once (docs/design.md, "One step for all teams").

Where the learning teams have equal sizes and networks of one architecture, their actors and critics run
as :class:`~sb3_marl_gnn.nn.teams.StackedNetwork`: the teams' observations of a minibatch are concatenated,
team by team, into ``T * B`` team graphs, and each layer is one batched operation. What comes back is each
team's values, log-probabilities and entropies on its own rows, exactly what
:meth:`~sb3_marl_gnn.mappo.policies.MAPPOPolicy.evaluate_actions` gives per team, so the losses,
clipping and the optimiser step that follow are unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch as th

from sb3_marl_gnn.nn.teams import StackedNetwork, same_architecture, supports_stacking


def build_actor_critic_stacks(team_policies: Sequence[Any]) -> tuple[StackedNetwork, StackedNetwork] | None:
    """The teams' actors and critics (:class:`~sb3_marl_gnn.mappo.policies.TeamActorCritic`) stacked, or
    ``None`` where they cannot run as one: fewer than two teams, other team sizes, or networks of other
    architectures or with layers that do not take stacked parameters."""
    if len(team_policies) < 2 or len({tp.n_drones for tp in team_policies}) != 1:
        return None
    stacks = []
    for modules in ([tp.actors for tp in team_policies], [tp.critic for tp in team_policies]):
        if not all(supports_stacking(m) for m in modules) or not same_architecture(modules):
            return None
        stacks.append(StackedNetwork(modules))
    return stacks[0], stacks[1]


def evaluate_teams_together(stacks: tuple[StackedNetwork, StackedNetwork], observations: th.Tensor, actions: th.Tensor,
                            slices: Sequence[slice]) -> list[tuple[th.Tensor, th.Tensor, th.Tensor]]:
    """Each team's normalised values ``(B,)``, log-probabilities and entropies ``(B, n)``, from one batched pass.

    Args:
        stacks: :func:`build_actor_critic_stacks`'s actors and critics.
        observations: the minibatch's grouped observations ``(B, N, D)``, the learning teams' drones team by team.
        actions: their unclipped actions ``(B, N, A)``.
        slices: each team's drones in ``N``, in team order (all of one length ``n``).

    Returns:
        ``[(values, log_prob, entropy), ...]`` per team, as ``MAPPOPolicy.evaluate_actions`` returns them.
    """
    actors, critic = stacks[0].bind(), stacks[1].bind()
    obs = th.cat([observations[:, sl] for sl in slices])  # (T * B, n, D), team by team
    log_prob, entropy = actors.log_prob_entropy(obs, th.cat([actions[:, sl] for sl in slices]))
    values = critic(obs).squeeze(-1)  # (T * B,): TeamActorCritic.value
    n_batch = observations.shape[0]
    return [(values[k * n_batch:(k + 1) * n_batch], log_prob[k * n_batch:(k + 1) * n_batch],
             entropy[k * n_batch:(k + 1) * n_batch]) for k in range(len(slices))]
