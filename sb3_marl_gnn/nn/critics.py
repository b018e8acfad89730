r"""Centralised team critics of docs/design.md, "Models": graph critics (GATv2 + GMT) and feed-forward baselines.

=================  ==========================================================  =====================
class              computes                                                    used by
=================  ==========================================================  =====================
:class:`QCritic`   :math:`Q(\mathbf{x}, a_1..a_n[, g])` from the team graph     MADDPG, MADDPGv2
:class:`VCritic`   :math:`V(\mathbf{x}[, g])` from the team graph               MAPPO
:class:`MlpQCritic`  same as ``QCritic`` on the concatenated team observation  ``MlpCriticPolicy``
:class:`MlpVCritic`  same as ``VCritic`` on the concatenated team observation  ``MlpCriticPolicy``
=================  ==========================================================  =====================

Every critic takes team tensors ``obs (*batch, n_nodes, obs_dim)`` (drones in team order), for Q
critics ``actions (*batch, n_nodes, action_dim)``, and for goal-conditioned critics (``goal_dim > 0``,
MADDPGv2) the team's desired goal ``goal (*batch, goal_dim)``; it returns ``(*batch, 1)``.

Node features of the graph critics are ``[obs_i ‖ a_i ‖ g]``: the drone's observation, its action
(Q critics) and the team goal (goal-conditioned critics). The goal goes to every node rather than only
to the head, so that the attention itself can depend on the goal (UVFA conditions the whole value
function). An action is ``[force (force_dims) ‖ comm (comm_dims)]``; the Q critics also feed the joint
force actions and the joint comm actions, in team order, through their own MLPs.

Graph critics built ``size_free=True`` (what the size-free actors of :mod:`~sb3_marl_gnn.nn.entity`
use, behind an :class:`~sb3_marl_gnn.nn.entity.EntityCritic`) read teams of any size with one set of
weights: the joint-action MLPs become per-drone MLPs averaged over the team (a Deep Sets sum, which
no longer depends on the drones' order either) and the GMT keeps ``k = 1`` seed, the study's ``k`` at
every team size up to 4 (``ceil(0.25 n)``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.nn._checks import check_goal, check_same_batch, check_team_tensor
from sb3_marl_gnn.nn.gatv2 import GATv2Stack, check_impl
from sb3_marl_gnn.nn.gmt import GraphMultisetTransformer
from sb3_marl_gnn.nn.mlp import MLP
from sb3_marl_gnn.nn.teams import team_linear, teams_of


def _node_inputs(obs: Tensor, actions: Tensor | None, goal: Tensor | None) -> Tensor:
    """Per-node features ``[obs_i ‖ a_i ‖ g]``, shape ``(*batch, n, obs_dim [+ action_dim] [+ goal_dim])``."""
    parts = [obs]
    if actions is not None:
        parts.append(actions)
    if goal is not None:
        parts.append(goal.unsqueeze(-2).expand(*obs.shape[:-1], goal.shape[-1]))
    return torch.cat(parts, dim=-1) if len(parts) > 1 else obs


def _per_drone_actions(actions: Tensor, own_actions: Tensor) -> Tensor:
    """The n joint actions of the per-drone policy gradient: variant i takes drone i's row from
    ``own_actions`` and every other row from ``actions``.

    Shapes:
        - **input:** actions, own_actions :math:`(B, n, F_{act})`
        - **output:** :math:`(n, B, n, F_{act})`
    """
    n = actions.shape[-2]
    replace = torch.eye(n, dtype=torch.bool, device=actions.device)[:, None, :, None]  # (n, 1, n, 1)
    return torch.where(replace, own_actions.unsqueeze(0), actions.unsqueeze(0))


@contextmanager
def no_param_grad(module: nn.Module, enabled: bool) -> Iterator[None]:
    """Within the block the parameters of ``module`` do not require grad (restored afterwards)."""
    if not enabled:
        yield
        return
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class GraphEncoder(nn.Module):
    r"""Team graph -> one vector: :class:`~.gatv2.GATv2Stack` then
    :class:`~.gmt.GraphMultisetTransformer` (docs/design.md, "Models").

    Args:
        node_channels: node feature size.
        n_nodes: team size (sizes the GMT seeds).
        gnn_hidden, gnn_layers, gnn_heads: GATv2 width per node, depth, heads.
        pool_hidden, pool_heads, pool_ratio: GMT width (= output size), heads, :math:`k/n`.
        impl: ``"dense"`` or ``"pyg"`` graph layers.
        size_free: one GMT seed whatever ``n_nodes`` (weights that fit every team size).

    Shapes:
        - **input:** :math:`(*, n, F_{node})`
        - **output:** :math:`(*, F_{pool})`
    """

    def __init__(
        self,
        node_channels: int,
        n_nodes: int,
        gnn_hidden: int = 128,
        gnn_layers: int = 3,
        gnn_heads: int = 1,
        pool_hidden: int = 128,
        pool_heads: int = 4,
        pool_ratio: float = 0.25,
        impl: str = "dense",
        size_free: bool = False,
    ) -> None:
        super().__init__()
        self.gnn = GATv2Stack(node_channels, gnn_hidden, gnn_layers, heads=gnn_heads, impl=impl)
        # Size-free: the seed count may not depend on the team size (the weights must fit every size); one
        # node sizes the GMT for k = 1, the study's k for teams of up to 4.
        self.pool = GraphMultisetTransformer(
            gnn_hidden, pool_hidden, heads=pool_heads, pool_ratio=pool_ratio, n_nodes=1 if size_free else n_nodes,
            impl=impl,
        )
        self.out_channels = pool_hidden

    def reset_parameters(self) -> None:
        self.gnn.reset_parameters()
        self.pool.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        return self.pool(self.gnn(x))


class JointActionHead(nn.Module):
    r"""The Q head of docs/design.md, "Models": ``head([state ‖ MLP_f(forces) ‖ MLP_c(comms)]) -> 1``.

    The joint force actions (``n * force_dims`` values, drone by drone) and the joint comm actions
    (``n * comm_dims`` values) each go through their own MLP (2 layers of 64 in the study); the
    results are concatenated with the team's state vector and go through the head MLP (2 layers of
    128 in the study) to one output. With ``comm_dims = 0`` the comm branch is left out. With
    ``size_free`` each drone's force and comm action go through the MLPs on their own and the results
    are averaged over the drones, so the head takes teams of any size.

    Shapes:
        - **input:** state :math:`(N, F_{state})`, actions :math:`(N, n, F_{force} + F_{comm})`
        - **output:** :math:`(N, 1)`
    """

    def __init__(
        self,
        state_channels: int,
        n_nodes: int,
        force_dims: int = 2,
        comm_dims: int = 1,
        action_hidden: int = 64,
        action_layers: int = 2,
        head_hidden: int = 128,
        head_layers: int = 2,
        size_free: bool = False,
    ) -> None:
        super().__init__()
        self.force_dims = check_int("force_dims", force_dims)
        self.comm_dims = check_int("comm_dims", comm_dims, minimum=0)
        self.n_nodes = n_nodes
        self.size_free = bool(size_free)
        joint = 1 if self.size_free else n_nodes
        self.force_mlp = MLP(joint * force_dims, [action_hidden] * action_layers)
        self.comm_mlp = MLP(joint * comm_dims, [action_hidden] * action_layers) if comm_dims else None
        head_in = state_channels + action_hidden * (2 if comm_dims else 1)
        self.head = MLP(head_in, [head_hidden] * head_layers, out_channels=1)

    def reset_parameters(self) -> None:
        for module in (self.force_mlp, self.comm_mlp, self.head):
            if module is not None:
                module.reset_parameters()

    def forward(self, state: Tensor, actions: Tensor) -> Tensor:
        n_batch = actions.shape[0]
        forces, comms = actions[..., : self.force_dims], actions[..., self.force_dims :]
        if self.size_free:  # per drone, then the team's mean: (N, n, F) -> (N, hidden)
            parts = [state, self.force_mlp(forces).mean(-2)]
            if self.comm_mlp is not None:
                parts.append(self.comm_mlp(comms).mean(-2))
        else:
            parts = [state, self.force_mlp(forces.reshape(n_batch, -1))]
            if self.comm_mlp is not None:
                parts.append(self.comm_mlp(comms.reshape(n_batch, -1)))
        return self.head(torch.cat(parts, dim=-1))


def _check_action_layout(action_dim: int, force_dims: int, comm_dims: int) -> int:
    check_int("action_dim", action_dim)
    if action_dim != force_dims + comm_dims:
        raise ValueError(
            f"action_dim ({action_dim}) must equal force_dims + comm_dims ({force_dims} + {comm_dims}); "
            "an action is [force (force_dims) ‖ comm (comm_dims)]"
        )
    return action_dim


@dataclass(frozen=True)
class TeamShape:
    """What every critic is built for, checked once: the per-drone observation size ``obs_dim``, the team
    size ``n_nodes``, the team goal size ``goal_dim`` (0: not goal-conditioned) and, for Q critics, the
    per-drone action size ``action_dim = force_dims + comm_dims`` (None for value critics).

    Raises:
        ValueError: a size that is not a positive int (``goal_dim``: >= 0), a missing ``n_nodes``, or an
            ``action_dim`` other than ``force_dims + comm_dims``.
    """

    obs_dim: int
    n_nodes: int | None
    goal_dim: int = 0
    action_dim: int | None = None
    force_dims: int = 2
    comm_dims: int = 1

    def __post_init__(self) -> None:
        if self.n_nodes is None:
            raise ValueError("n_nodes (the number of drones in the team) is required, got None")
        object.__setattr__(self, "obs_dim", check_int("obs_dim", self.obs_dim))
        object.__setattr__(self, "n_nodes", check_int("n_nodes", self.n_nodes))
        object.__setattr__(self, "goal_dim", check_int("goal_dim", self.goal_dim, minimum=0))
        if self.action_dim is not None:
            object.__setattr__(self, "action_dim", _check_action_layout(self.action_dim, self.force_dims,
                                                                        self.comm_dims))


class _TeamCritic(nn.Module):
    """Input checks and batch flattening shared by the four critics, built for one :class:`TeamShape`."""

    obs_dim: int
    n_nodes: int
    goal_dim: int
    action_dim: int | None = None
    #: Reads teams of any size (graph critics built ``size_free=True``); else only ``n_nodes`` drones.
    size_free: bool = False

    def __init__(self, shape: TeamShape) -> None:
        super().__init__()
        self.shape = shape
        self.obs_dim, self.n_nodes, self.goal_dim = shape.obs_dim, shape.n_nodes, shape.goal_dim
        self.action_dim = shape.action_dim

    def _team_size(self, obs: Tensor) -> int:
        """The drones of ``obs`` ``(*, n, obs_dim)`` a size-free critic reads, else ``n_nodes``."""
        if self.size_free and isinstance(obs, Tensor) and obs.dim() >= 2 and obs.shape[-2] >= 1:
            return int(obs.shape[-2])
        return self.n_nodes

    def _validate(self, obs: Tensor, actions: Tensor | None, goal: Tensor | None) -> torch.Size:
        n = self._team_size(obs)
        batch = check_team_tensor(obs, "obs", n, self.obs_dim)
        if self.action_dim is not None:
            if actions is None:
                expected = tuple(batch) + (n, self.action_dim)
                raise ValueError(f"actions of shape {expected} are required, got None")
            check_same_batch(actions, "actions", batch, (n, self.action_dim), "obs")
        check_goal(goal, self.goal_dim, batch)
        return batch

    def _validate_per_drone(
        self, obs: Tensor, actions: Tensor, own_actions: Tensor, goal: Tensor | None
    ) -> torch.Size:
        batch = self._validate(obs, actions, goal)
        check_same_batch(own_actions, "own_actions", batch, (self._team_size(obs), self.action_dim or 0), "obs")
        return batch

    def q_per_drone(
        self,
        obs: Tensor,
        actions: Tensor,
        own_actions: Tensor,
        goal: Tensor | None = None,
        *,
        critic_grad: bool = False,
    ) -> Tensor:
        r"""The n Q values of the per-drone deterministic policy gradient (Lowe et al., 2017).

        Variant ``i`` is :math:`Q(\mathbf{x}, a_1, .., \mu_i(o_i), .., a_n)`: drone ``i``'s action is
        row ``i`` of ``own_actions`` (its actor's output), every other drone keeps its row of
        ``actions`` (the replayed ones). All n variants go through the critic as one batch; see
        docs/critics.md, "Per-drone Q values", for what is shared between them.

        Args:
            obs: team observations ``(*batch, n, obs_dim)``.
            actions: replayed team actions ``(*batch, n, action_dim)``.
            own_actions: the actors' actions ``(*batch, n, action_dim)`` (gradients flow to them).
            goal: the team goal ``(*batch, goal_dim)`` for a goal-conditioned critic, else ``None``.
            critic_grad: let the critic's own parameters take part in autograd. ``False``
                (default, what an actor loss wants) treats them as constants for this call, so a
                backward through the result reaches only ``own_actions`` (and ``obs``, ``goal``).

        Returns:
            Q values ``(n, *batch, 1)``; entry ``i`` is variant ``i``.

        Raises:
            ValueError: a shape differs from ``forward``'s, or ``own_actions`` from ``actions``.
        """
        batch = self._validate_per_drone(obs, actions, own_actions, goal)
        n = self._team_size(obs)
        flat_obs = obs.reshape(-1, n, self.obs_dim)
        flat_shape = (flat_obs.shape[0], n, own_actions.shape[-1])
        joint = _per_drone_actions(actions.reshape(flat_shape), own_actions.reshape(flat_shape))
        with no_param_grad(self, not critic_grad):
            rep_obs = flat_obs.unsqueeze(0).expand(n, *flat_obs.shape)
            rep_goal = None if goal is None else goal.reshape(1, -1, self.goal_dim).expand(n, -1, -1)
            q = self(rep_obs, joint, rep_goal)  # (n, B, 1)
        return q.reshape(n, *batch, 1)

    def reset_parameters(self) -> None:
        """Re-draw every parameter (reproducible under ``torch.manual_seed``)."""
        for child in self.children():
            child.reset_parameters()  # type: ignore[operator]

    def extra_repr(self) -> str:
        fields = [f"obs_dim={self.obs_dim}"]
        if self.action_dim is not None:
            fields.append(f"action_dim={self.action_dim}")
        fields += [f"n_nodes={'any' if self.size_free else self.n_nodes}", f"goal_dim={self.goal_dim}"]
        impl = getattr(self, "impl", None)
        if impl is not None:
            fields.append(f"impl={impl!r}")
        return ", ".join(fields)


class QCritic(_TeamCritic):
    r"""Centralised graph Q critic :math:`Q(\mathbf{x}, a_1, \dots, a_n)` for MADDPG (docs/design.md, "Models").

    Node :math:`i` of the team's complete graph has features :math:`[o_i \Vert a_i (\Vert g)]`;
    3 GATv2 layers (`GATv2 <https://arxiv.org/abs/2105.14491>`_) give node embeddings, the Graph
    Multiset Transformer (`GMT <https://arxiv.org/abs/2102.11533>`_) pools them into one vector, and
    :class:`JointActionHead` combines it with the joint force and comm actions into one value.
    With ``goal_dim > 0`` it is the goal-conditioned critic :math:`Q(\mathbf{x}, a, g)` of MADDPGv2.

    Args:
        obs_dim: per-drone observation size.
        action_dim: per-drone action size, ``force_dims + comm_dims`` (3).
        n_nodes: drones in the team (required; sizes the joint-action MLPs and the GMT seeds).
        goal_dim: team goal size; 0 = not goal-conditioned.
        gnn_hidden, gnn_layers, gnn_heads: GATv2 units per node (128), layers (3), heads (1).
        pool_hidden, pool_heads, pool_ratio: GMT hidden/output size (128), heads (4), ratio (0.25).
        action_hidden: width of the force and comm MLPs (64).
        head_hidden: width of the head MLP (128).
        impl: ``"dense"`` (default, batched tensors) or ``"pyg"`` (PyG GATv2Conv reference); the
            parameters are the same, so a ``state_dict`` loads into either.
        force_dims, comm_dims: action layout, ``action[..., :force_dims]`` are forces.
        action_layers, head_layers: depth of the action MLPs (2) and of the head (2).
        size_free: read teams of any size (module docstring); ``n_nodes`` is then only the size it was
            built at.

    Shapes:
        - **input:** obs :math:`(*, n, F_{obs})`, actions :math:`(*, n, F_{act})`,
          goal :math:`(*, F_{goal})` or ``None``
        - **output:** :math:`(*, 1)`
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int = 3,
        n_nodes: int | None = None,
        goal_dim: int = 0,
        gnn_hidden: int = 128,
        gnn_layers: int = 3,
        gnn_heads: int = 1,
        pool_hidden: int = 128,
        pool_heads: int = 4,
        pool_ratio: float = 0.25,
        action_hidden: int = 64,
        head_hidden: int = 128,
        impl: str = "dense",
        *,
        force_dims: int = 2,
        comm_dims: int = 1,
        action_layers: int = 2,
        head_layers: int = 2,
        size_free: bool = False,
    ) -> None:
        super().__init__(TeamShape(obs_dim, n_nodes, goal_dim, action_dim, force_dims, comm_dims))
        self.impl = check_impl(impl)
        self.size_free = bool(size_free)
        self.encoder = GraphEncoder(
            obs_dim + action_dim + goal_dim,
            self.n_nodes,
            gnn_hidden=gnn_hidden,
            gnn_layers=gnn_layers,
            gnn_heads=gnn_heads,
            pool_hidden=pool_hidden,
            pool_heads=pool_heads,
            pool_ratio=pool_ratio,
            impl=impl,
            size_free=self.size_free,
        )
        self.q_head = JointActionHead(
            pool_hidden,
            self.n_nodes,
            force_dims=force_dims,
            comm_dims=comm_dims,
            action_hidden=action_hidden,
            action_layers=action_layers,
            head_hidden=head_hidden,
            head_layers=head_layers,
            size_free=self.size_free,
        )

    def forward(self, obs: Tensor, actions: Tensor, goal: Tensor | None = None) -> Tensor:
        """Q values ``(*batch, 1)`` of team observations ``(*batch, n, obs_dim)`` and actions
        ``(*batch, n, action_dim)`` (and goals ``(*batch, goal_dim)`` when goal-conditioned)."""
        batch = self._validate(obs, actions, goal)
        n = self._team_size(obs)
        nodes = _node_inputs(obs, actions, goal).reshape(-1, n, self.encoder.gnn.in_channels)
        state = self.encoder(nodes)
        q = self.q_head(state, actions.reshape(-1, n, self.action_dim))
        return q.reshape(*batch, 1)

    def q_per_drone(
        self,
        obs: Tensor,
        actions: Tensor,
        own_actions: Tensor,
        goal: Tensor | None = None,
        *,
        critic_grad: bool = False,
    ) -> Tensor:
        r"""The n Q values of the per-drone deterministic policy gradient, sharing what the maths allows.

        Same contract as :meth:`_TeamCritic.q_per_drone` (variant ``i`` replaces drone ``i``'s
        action by ``own_actions[..., i, :]``; returns ``(n, *batch, 1)``; ``critic_grad=False``
        keeps the critic's parameters out of autograd). The n variants share every observation
        and all but one action, so with ``impl="dense"`` the first GATv2 layer's projections are
        split by input block, :math:`\Theta [o \Vert a \Vert g] = \Theta^o o + \Theta^a a +
        \Theta^g g`: the observation and goal parts are computed once per drone (not n times), the
        action part for the replayed and the own action of each drone, and each variant picks one
        of the two per drone. From the first attention on every node of a variant depends on the
        substituted action, so the rest runs on the ``n * B`` variant graphs as one batch
        (docs/critics.md, "Per-drone Q values"). ``impl="pyg"`` runs the n variants through
        :meth:`forward`.

        Args:
            obs, actions, own_actions, goal, critic_grad: as :meth:`_TeamCritic.q_per_drone`.

        Returns:
            Q values ``(n, *batch, 1)``.

        Raises:
            ValueError: a shape differs from ``forward``'s, or ``own_actions`` from ``actions``.
        """
        if self.impl != "dense":
            return super().q_per_drone(obs, actions, own_actions, goal, critic_grad=critic_grad)
        batch = self._validate_per_drone(obs, actions, own_actions, goal)
        n, n_obs, n_act = self._team_size(obs), self.obs_dim, self.action_dim
        flat_obs = obs.reshape(-1, n, n_obs)
        n_batch = flat_obs.shape[0]
        flat_act = actions.reshape(n_batch, n, n_act)
        flat_own = own_actions.reshape(n_batch, n, n_act)
        first = self.encoder.gnn.convs[0]
        # With stacked team parameters (nn/teams.py) the B samples are T blocks, team by team, and the
        # variants stay inside their team's block: every tensor below is ordered (T, n, B / T, ...).
        n_teams = teams_of(first.lin_l.weight, 2) or 1
        replace = torch.eye(n, dtype=torch.bool, device=obs.device)[None, :, None, :, None]  # (1, n, 1, n, 1)

        def variants(own: Tensor, replayed: Tensor) -> Tensor:
            """``(B, n, F)`` each -> ``(T, n, B / T, n, F)``: variant i takes drone i's row from ``own``."""
            return torch.where(replace, own.reshape(n_teams, 1, -1, *own.shape[1:]),
                               replayed.reshape(n_teams, 1, -1, *replayed.shape[1:]))

        with no_param_grad(self, not critic_grad):

            def project(lin: nn.Linear) -> Tensor:
                # Θ [o ‖ a ‖ g] + b for the n variants, shape (n * B, n, C).
                weight = lin.weight
                shared = team_linear(flat_obs, weight[..., :n_obs], lin.bias)  # (B, n, C), once per drone
                if goal is not None:
                    goal_part = team_linear(goal.reshape(n_batch, self.goal_dim), weight[..., n_obs + n_act :])
                    shared = shared + goal_part.unsqueeze(1)
                w_act = weight[..., n_obs : n_obs + n_act]
                act_part = variants(team_linear(flat_own, w_act), team_linear(flat_act, w_act))  # (T, n, B/T, n, C)
                shared = shared.reshape(n_teams, 1, -1, *shared.shape[1:])
                return (act_part + shared).reshape(n * n_batch, n, -1)

            h = first.attend(project(first.lin_l), project(first.lin_r))  # (n * B, n, C)
            state = self.encoder.pool(self.encoder.gnn.forward_after_first(h))  # (n * B, pool)
            joint = variants(flat_own, flat_act)  # (T, n, B / T, n, A)
            q = self.q_head(state, joint.reshape(n * n_batch, n, n_act))
        q = q.reshape(n_teams, n, -1).transpose(0, 1)  # (n, T, B / T): each team's variants, team by team
        return q.reshape(n, *batch, 1)


class VCritic(_TeamCritic):
    r"""Centralised graph value critic :math:`V(\mathbf{x})` for MAPPO (docs/design.md, "Models").

    Node features are the drones' observations (plus the team goal when ``goal_dim > 0``); GATv2
    (`paper <https://arxiv.org/abs/2105.14491>`_) and GMT (`paper <https://arxiv.org/abs/2102.11533>`_)
    give one vector per team, and an MLP (``head_layers`` of ``head_hidden``) maps it to one value.

    Args:
        obs_dim, n_nodes, goal_dim, gnn_*, pool_*, head_hidden, impl: as :class:`QCritic`.
        head_layers: hidden layers of the value MLP (2).
        size_free: read teams of any size (one GMT seed, see the module docstring).

    Shapes:
        - **input:** obs :math:`(*, n, F_{obs})`, goal :math:`(*, F_{goal})` or ``None``
        - **output:** :math:`(*, 1)`
    """

    def __init__(
        self,
        obs_dim: int,
        n_nodes: int,
        goal_dim: int = 0,
        gnn_hidden: int = 128,
        gnn_layers: int = 3,
        gnn_heads: int = 1,
        pool_hidden: int = 128,
        pool_heads: int = 4,
        pool_ratio: float = 0.25,
        head_hidden: int = 128,
        impl: str = "dense",
        *,
        head_layers: int = 2,
        size_free: bool = False,
    ) -> None:
        super().__init__(TeamShape(obs_dim, n_nodes, goal_dim))
        self.impl = check_impl(impl)
        self.size_free = bool(size_free)
        self.encoder = GraphEncoder(
            obs_dim + goal_dim,
            self.n_nodes,
            gnn_hidden=gnn_hidden,
            gnn_layers=gnn_layers,
            gnn_heads=gnn_heads,
            pool_hidden=pool_hidden,
            pool_heads=pool_heads,
            pool_ratio=pool_ratio,
            impl=impl,
            size_free=self.size_free,
        )
        self.v_head = MLP(pool_hidden, [head_hidden] * head_layers, out_channels=1)

    def forward(self, obs: Tensor, goal: Tensor | None = None) -> Tensor:
        """Values ``(*batch, 1)`` of team observations ``(*batch, n, obs_dim)`` (and goals)."""
        batch = self._validate(obs, None, goal)
        nodes = _node_inputs(obs, None, goal).reshape(-1, self._team_size(obs), self.encoder.gnn.in_channels)
        return self.v_head(self.encoder(nodes)).reshape(*batch, 1)


class MlpQCritic(_TeamCritic):
    r"""Feed-forward ablation of :class:`QCritic`: no graph, same action branches and head.

    The GATv2 + GMT encoder is replaced by an MLP (``layers`` of ``hidden``, 3 x 128 by default, like
    the 3 GATv2 layers of 128) on the concatenated team input
    :math:`[o_1 \Vert a_1 \Vert \cdots \Vert o_n \Vert a_n (\Vert g)]`; its output takes the place of
    the pooled graph vector in :class:`JointActionHead`. Unlike the graph critic it depends on the
    order of the drones.

    Args:
        obs_dim, action_dim, n_nodes, goal_dim, action_hidden, head_hidden, force_dims, comm_dims,
        action_layers, head_layers: as :class:`QCritic`.
        hidden, layers: width and depth of the team-input MLP.

    Shapes:
        - **input:** obs :math:`(*, n, F_{obs})`, actions :math:`(*, n, F_{act})`,
          goal :math:`(*, F_{goal})` or ``None``
        - **output:** :math:`(*, 1)`
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int = 3,
        n_nodes: int | None = None,
        goal_dim: int = 0,
        hidden: int = 128,
        layers: int = 3,
        action_hidden: int = 64,
        head_hidden: int = 128,
        *,
        force_dims: int = 2,
        comm_dims: int = 1,
        action_layers: int = 2,
        head_layers: int = 2,
    ) -> None:
        super().__init__(TeamShape(obs_dim, n_nodes, goal_dim, action_dim, force_dims, comm_dims))
        in_channels = self.n_nodes * (obs_dim + action_dim) + goal_dim
        self.encoder = MLP(in_channels, [hidden] * check_int("layers", layers))
        self.q_head = JointActionHead(
            hidden,
            self.n_nodes,
            force_dims=force_dims,
            comm_dims=comm_dims,
            action_hidden=action_hidden,
            action_layers=action_layers,
            head_hidden=head_hidden,
            head_layers=head_layers,
        )

    def forward(self, obs: Tensor, actions: Tensor, goal: Tensor | None = None) -> Tensor:
        """Q values ``(*batch, 1)``; same inputs as :meth:`QCritic.forward`."""
        batch = self._validate(obs, actions, goal)
        flat_actions = actions.reshape(-1, self.n_nodes, self.action_dim)
        parts = [torch.cat([obs, actions], dim=-1).reshape(flat_actions.shape[0], -1)]
        if goal is not None:
            parts.append(goal.reshape(-1, self.goal_dim))
        state = self.encoder(torch.cat(parts, dim=-1))
        return self.q_head(state, flat_actions).reshape(*batch, 1)

    def q_per_drone(
        self,
        obs: Tensor,
        actions: Tensor,
        own_actions: Tensor,
        goal: Tensor | None = None,
        *,
        critic_grad: bool = False,
    ) -> Tensor:
        r"""The n Q values of the per-drone deterministic policy gradient, the first layer computed once.

        Same contract as :meth:`_TeamCritic.q_per_drone`. The n variants' team inputs differ in one
        drone's action only, so the encoder's first layer is split by input block,
        :math:`W x_i + b = (W x + b) + W^{a_i} (\mu_i(o_i) - a_i)`: the replayed input's product once per
        sample, and per variant only the product of its drone's action columns with the change of that
        action (``action_dim`` columns instead of the whole input). The other layers and the action head
        run on the ``n * B`` variants as one batch.

        Args:
            obs, actions, own_actions, goal, critic_grad: as :meth:`_TeamCritic.q_per_drone`.

        Returns:
            Q values ``(n, *batch, 1)``.
        """
        batch = self._validate_per_drone(obs, actions, own_actions, goal)
        n, n_obs, n_act = self.n_nodes, self.obs_dim, self.action_dim
        flat_act = actions.reshape(-1, n, n_act)
        n_batch = flat_act.shape[0]
        flat_own = own_actions.reshape(n_batch, n, n_act)
        first, rest = self.encoder.net[0], self.encoder.net[1:]
        n_teams = teams_of(first.weight, 2)
        with no_param_grad(self, not critic_grad):
            parts = [torch.cat([obs.reshape(n_batch, n, n_obs), flat_act], dim=-1).reshape(n_batch, -1)]
            if goal is not None:
                parts.append(goal.reshape(n_batch, self.goal_dim))
            base = first(torch.cat(parts, dim=-1))  # (B, H)
            if n_teams is None:
                # The action columns of drone i's block of the first layer's weight, (H, n, action_dim).
                w_act = first.weight[:, : n * (n_obs + n_act)].reshape(-1, n, n_obs + n_act)[:, :, n_obs:]
                delta = torch.einsum("bik,hik->ibh", flat_own - flat_act, w_act)  # (n, B, H)
                state = rest(base.unsqueeze(0) + delta).reshape(n * n_batch, -1)
                joint = _per_drone_actions(flat_act, flat_own).reshape(n * n_batch, n, n_act)
                return self.q_head(state, joint).reshape(n, *batch, 1)
            # Stacked team parameters (nn/teams.py): the B samples are T blocks, team by team, and every
            # tensor below is ordered (T, n, B / T, ...) so that the variants stay in their team's block.
            w_act = first.weight[..., : n * (n_obs + n_act)].reshape(n_teams, -1, n, n_obs + n_act)[..., n_obs:]
            change = (flat_own - flat_act).reshape(n_teams, -1, n, n_act)
            delta = torch.einsum("tbik,thik->tibh", change, w_act)  # (T, n, B / T, H)
            state = rest(base.reshape(n_teams, 1, -1, base.shape[-1]) + delta).reshape(n * n_batch, -1)
            replace = torch.eye(n, dtype=torch.bool, device=obs.device)[None, :, None, :, None]
            joint = torch.where(replace, flat_own.reshape(n_teams, 1, -1, n, n_act),
                                flat_act.reshape(n_teams, 1, -1, n, n_act))  # (T, n, B / T, n, A)
            q = self.q_head(state, joint.reshape(n * n_batch, n, n_act))  # (n * B, 1)
        return q.reshape(n_teams, n, -1).transpose(0, 1).reshape(n, *batch, 1)


class MlpVCritic(_TeamCritic):
    r"""Feed-forward ablation of :class:`VCritic`: an MLP on :math:`[o_1 \Vert \cdots \Vert o_n (\Vert g)]`.

    Args:
        obs_dim, n_nodes, goal_dim, head_hidden, head_layers: as :class:`VCritic`.
        hidden, layers: width and depth of the team-input MLP (3 x 128).

    Shapes:
        - **input:** obs :math:`(*, n, F_{obs})`, goal :math:`(*, F_{goal})` or ``None``
        - **output:** :math:`(*, 1)`
    """

    def __init__(
        self,
        obs_dim: int,
        n_nodes: int,
        goal_dim: int = 0,
        hidden: int = 128,
        layers: int = 3,
        head_hidden: int = 128,
        *,
        head_layers: int = 2,
    ) -> None:
        super().__init__(TeamShape(obs_dim, n_nodes, goal_dim))
        self.encoder = MLP(self.n_nodes * obs_dim + goal_dim, [hidden] * check_int("layers", layers))
        self.v_head = MLP(hidden, [head_hidden] * head_layers, out_channels=1)

    def forward(self, obs: Tensor, goal: Tensor | None = None) -> Tensor:
        """Values ``(*batch, 1)``; same inputs as :meth:`VCritic.forward`."""
        batch = self._validate(obs, None, goal)
        parts = [obs.reshape(-1, self.n_nodes * self.obs_dim)]
        if goal is not None:
            parts.append(goal.reshape(-1, self.goal_dim))
        return self.v_head(self.encoder(torch.cat(parts, dim=-1))).reshape(*batch, 1)


CRITICS: dict[str, type[_TeamCritic]] = {
    "gnn_q": QCritic,
    "gnn_v": VCritic,
    "mlp_q": MlpQCritic,
    "mlp_v": MlpVCritic,
}


def make_critic(kind: str, **kwargs: Any) -> _TeamCritic:
    """Build a critic by name: ``"gnn_q"``, ``"gnn_v"``, ``"mlp_q"`` or ``"mlp_v"``.

    ``kwargs`` go to the class's constructor (see :data:`CRITICS`), e.g.
    ``make_critic("gnn_q", obs_dim=37, n_nodes=3, impl="dense")``.
    """
    if kind not in CRITICS:
        raise ValueError(f"unknown critic kind {kind!r}; expected one of {sorted(CRITICS)}")
    return CRITICS[kind](**kwargs)
