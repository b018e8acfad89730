r"""Size-free networks: a drone's observation read as entities (docs/design.md, "Size-free actors").

The game's flat observation of one drone (``envs.core.ObservationLayout``) is

.. math::

    o = [\,t \;\Vert\; \ell_1..\ell_L \;\Vert\; s \;\Vert\; u_1..u_{M-1} \;\Vert\; v_1..v_M\,] \;(\Vert\; x)

with the time :math:`t`, the landmark positions :math:`\ell`, the drone's own features :math:`s` (6),
:math:`M - 1` teammate slots :math:`u_j` and :math:`M` opponent slots :math:`v_j` (6 features each:
relative position, relative velocity, status, comm) and, for goal-conditioned actors, extra numbers
:math:`x` appended after it (the scaled goal). ``M = max(n_blue, n_red)``, so the width
``1 + 2L + 12 M (+ extra)`` tells ``M``: one network reads every team size. A slot is *present* when
any of its numbers is non-zero (an empty slot and a drone red's missing radar hides are all zeros).

:class:`EntityEncoder` embeds the ego part :math:`e = \phi_e([t \Vert \ell \Vert s \Vert x])` and every
slot :math:`h_j = \phi_u(u_j)` (teammates) or :math:`\phi_v(v_j)` (opponents), and pools each set by
multi-head attention with the ego embedding as the query (one query, the slots as keys and values):

.. math::

    \alpha_{jk} = \operatorname{softmax}_{j \in \text{present}}
        \frac{(W^q_k e)^\top (W^K_k h_j)}{\sqrt{d}}, \qquad
    p = W^o \big\Vert_k \sum_j \alpha_{jk} W^V_k h_j

(``k`` the head; a set with no present slot pools to zeros). The output :math:`[e \Vert p_u \Vert p_v]`
is invariant to the order of the teammate slots and of the opponent slots and defined for any number
of each. This is one GATv2-free choice of the ego graph's aggregation: the drone's ego graph is a
star whose only receiver is the drone, so one attention layer over it *is* attention pooling, and
dot-product attention batches as plain matrix products (docs/design.md argues the choice).

:class:`EntityActor` is the encoder and an MLP head; :class:`EntityCritic` puts an encoder in front of
a team critic so the critic's node features are size-free too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.nn.critics import no_param_grad
from sb3_marl_gnn.nn.mlp import MLP
from sb3_marl_gnn.nn.teams import TeamLinear

ACTORS: tuple[str, str] = ("mlp", "entity")
"""The actor kinds of ``policy_kwargs=dict(actor=...)``: the fixed-slot MLP (default) or the size-free one."""

MLP_ACTOR_HINT = ("make the env with the model's n_blue / n_red, or train the model with "
                  "policy_kwargs=dict(actor='entity'): the size-free actor plays any team size (docs/transfer.md)")
"""The fix named when a fixed-size (MLP-actor) model meets an env of other team sizes."""

SLOT_FEATURES = 6  # per teammate / opponent slot (envs.core.OTHER_FEATURES)
OWN_FEATURES = 6  # the drone's own features (envs.core.OWN_FEATURES)


def check_actor(actor: Any) -> str:
    """Return ``actor`` if it names an actor kind (``"mlp"`` or ``"entity"``), else raise ``ValueError``."""
    if actor not in ACTORS:
        raise ValueError(f"actor must be one of {ACTORS} (policy_kwargs=dict(actor='entity') for the size-free "
                         f"actor), got {actor!r}")
    return actor


def slots_of_width(width: int, n_landmarks: int, extra_dim: int = 0) -> int:
    """``M``, the opponent slots of an observation ``width`` numbers wide (``1 + 2L + 12 M + extra``).

    Raises:
        ValueError: if no ``M >= 1`` gives that width (an observation of another game).
    """
    body = width - extra_dim - 1 - 2 * n_landmarks
    per_slot = 2 * SLOT_FEATURES
    if body < per_slot or body % per_slot:
        raise ValueError(f"an observation of {width} numbers is not one of the game with {n_landmarks} landmarks"
                         f"{f' and {extra_dim} extra numbers' if extra_dim else ''} (1 + 2 * {n_landmarks} + "
                         f"12 * M{f' + {extra_dim}' if extra_dim else ''} for M >= 1 slots)")
    return body // per_slot


def split_entities(obs: Tensor, n_landmarks: int, extra_dim: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    """The ego features, teammate slots and opponent slots of observations.

    Args:
        obs: observations ``(*, 1 + 2L + 12M + extra)``.
        n_landmarks: ``L``.
        extra_dim: numbers appended after the observation (a goal), read as ego features.

    Returns:
        ``ego (*, 1 + 2L + 6 + extra)``, ``teammates (*, M - 1, 6)``, ``opponents (*, M, 6)``.
    """
    m = slots_of_width(obs.shape[-1], n_landmarks, extra_dim)
    own_stop = 1 + 2 * n_landmarks + OWN_FEATURES
    mates_stop = own_stop + SLOT_FEATURES * (m - 1)
    opp_stop = mates_stop + SLOT_FEATURES * m
    lead = obs.shape[:-1]
    ego = obs[..., :own_stop]
    if extra_dim:
        ego = torch.cat([ego, obs[..., opp_stop:]], dim=-1)
    mates = obs[..., own_stop:mates_stop].reshape(*lead, m - 1, SLOT_FEATURES)
    opponents = obs[..., mates_stop:opp_stop].reshape(*lead, m, SLOT_FEATURES)
    return ego, mates, opponents


class SetAttentionPool(nn.Module):
    r"""Multi-head attention of one query over a masked set: :math:`p = W^o \Vert_k \sum_j \alpha_{jk} W^V_k h_j`.

    The attention weights sum to one, so :math:`p` is a weighted mean: it does not tell how many entities
    are present. With ``count=True`` the output layer also reads :math:`\log(1 + c)`, ``c`` the number
    present, :math:`p = W^o [\Vert_k \sum_j \alpha_{jk} W^V_k h_j \,\Vert\, \log(1 + c)]`, so five
    attackers need not read like three.

    Args:
        dim: query, entity and output width.
        heads: attention heads (``dim`` must be divisible by it).
        count: give the output layer the (log) number of present entities too.

    Shapes:
        - **input:** query :math:`(N, F)`, entities :math:`(N, n, F)`, present :math:`(N, n)` bool
        - **output:** :math:`(N, F)`; zeros where no entity is present (also for ``n = 0``)
    """

    def __init__(self, dim: int, heads: int, count: bool = False) -> None:
        super().__init__()
        self.dim, self.heads = check_int("dim", dim), check_int("heads", heads)
        if dim % heads:
            raise ValueError(f"the entity width ({dim}) must be divisible by the attention heads ({heads})")
        if not isinstance(count, bool):
            raise TypeError(f"count must be True or False, got {count!r}")
        self.count = count
        self.q = TeamLinear(dim, dim)
        self.kv = TeamLinear(dim, 2 * dim)
        self.out = TeamLinear(dim + int(count), dim)

    def forward(self, query: Tensor, entities: Tensor, present: Tensor) -> Tensor:
        n_batch, n = entities.shape[:2]
        if n == 0:
            return query.new_zeros((n_batch, self.dim))
        heads, head_dim = self.heads, self.dim // self.heads
        q = self.q(query).reshape(n_batch, 1, heads, head_dim)
        k, v = self.kv(entities).reshape(n_batch, n, 2, heads, head_dim).unbind(2)
        score = (q * k).sum(-1) / math.sqrt(head_dim)  # (N, n, h)
        # A finite fill, not -inf: a set with nothing present must not turn into NaN (softmax of all
        # -inf), and the mask product afterwards makes such a set pool to exactly zero.
        score = score.masked_fill(~present.unsqueeze(-1), -1e4)
        alpha = torch.softmax(score, dim=1) * present.unsqueeze(-1)
        pooled = (alpha.unsqueeze(-1) * v).sum(1).reshape(n_batch, self.dim)  # (N, h, d) -> (N, F)
        if self.count:
            pooled = torch.cat([pooled, torch.log1p(present.sum(1, keepdim=True).to(pooled.dtype))], dim=-1)
        # Zero for a set with nothing present (not the output layer's bias): "no teammate in sight" reads
        # the same whatever the slot count.
        return self.out(pooled) * present.any(1, keepdim=True)


class EntityEncoder(nn.Module):
    r"""A drone's observation of any team size -> one vector :math:`[e \Vert p_u \Vert p_v]` (module docstring).

    Args:
        n_landmarks: landmarks of the game (``L``; fixed for a model, the team sizes are not).
        extra_dim: numbers appended after the observation (1 for a goal-conditioned actor's goal).
        embed_dim: width of every embedding (64).
        heads: attention heads of each pool (4).
        embed_layers: hidden layers of the ego and slot embeddings (1; their last layer is linear).
        count: the pools also read how many slots are present (:class:`SetAttentionPool`).

    Shapes:
        - **input:** :math:`(*, 1 + 2L + 12M + F_{extra})`, any :math:`M \geq 1`
        - **output:** :math:`(*, 3 F_{embed})` (``out_channels``)
    """

    def __init__(self, n_landmarks: int, extra_dim: int = 0, embed_dim: int = 64, heads: int = 4,
                 embed_layers: int = 1, count: bool = False) -> None:
        super().__init__()
        self.n_landmarks = check_int("n_landmarks", n_landmarks, minimum=0)
        self.extra_dim = check_int("extra_dim", extra_dim, minimum=0)
        self.embed_dim = check_int("embed_dim", embed_dim)
        hidden = [self.embed_dim] * check_int("embed_layers", embed_layers, minimum=0)
        ego_dim = 1 + 2 * self.n_landmarks + OWN_FEATURES + self.extra_dim
        self.ego = MLP(ego_dim, hidden, embed_dim)
        self.mate = MLP(SLOT_FEATURES, hidden, embed_dim)
        self.opponent = MLP(SLOT_FEATURES, hidden, embed_dim)
        self.mate_pool = SetAttentionPool(embed_dim, heads, count)
        self.opponent_pool = SetAttentionPool(embed_dim, heads, count)
        self.out_channels = 3 * embed_dim

    def forward(self, obs: Tensor) -> Tensor:
        ego, mates, opponents = split_entities(obs, self.n_landmarks, self.extra_dim)
        lead = obs.shape[:-1]
        e = self.ego(ego.reshape(-1, ego.shape[-1]))  # (N, F)
        parts = [e]
        for slots, embed, pool in ((mates, self.mate, self.mate_pool), (opponents, self.opponent, self.opponent_pool)):
            flat = slots.reshape(e.shape[0], slots.shape[-2], SLOT_FEATURES)
            present = (flat != 0).any(-1)
            parts.append(pool(e, embed(flat), present))
        return torch.cat(parts, dim=-1).reshape(*lead, self.out_channels)

    def extra_repr(self) -> str:
        count = ", count=True" if self.mate_pool.count else ""
        return f"n_landmarks={self.n_landmarks}, extra_dim={self.extra_dim}, embed_dim={self.embed_dim}{count}"


class EntityActor(nn.Module):
    """Deterministic size-free actor: :class:`EntityEncoder`, an MLP head (3 x 128), tanh output.

    Args:
        n_landmarks, extra_dim: what the encoder reads (see :class:`EntityEncoder`).
        action_dim: length of the action.
        net_arch: hidden sizes of the head.
        embed_dim, heads, count: the encoder's width, attention heads and count input.

    Shapes: ``(*, 1 + 2L + 12M + extra)`` -> ``(*, action_dim)`` in ``[-1, 1]``, any ``M >= 1``.
    """

    def __init__(self, n_landmarks: int, extra_dim: int, action_dim: int, net_arch: Sequence[int] = (128, 128, 128),
                 embed_dim: int = 64, heads: int = 4, count: bool = False) -> None:
        super().__init__()
        self.encoder = EntityEncoder(n_landmarks, extra_dim, embed_dim, heads, count=count)
        self.net = MLP(self.encoder.out_channels, list(net_arch), action_dim)

    def pre_activation(self, obs: Tensor) -> Tensor:
        """The outputs before the tanh, same shapes as :meth:`forward`."""
        return self.net(self.encoder(obs))

    def forward(self, obs: Tensor) -> Tensor:
        return torch.tanh(self.pre_activation(obs))


class EntityCritic(nn.Module):
    """A team critic whose node features are each drone's :class:`EntityEncoder` vector.

    ``critic`` is any critic of :mod:`sb3_marl_gnn.nn.critics` built with ``obs_dim =
    encoder.out_channels``; this module encodes the raw team observations ``(*, n, D)`` and passes the
    rest of the arguments through, so a graph critic built ``size_free`` reads teams of any size and
    observations of any slot count with one set of weights.

    Shapes: as the wrapped critic's, with ``obs`` ``(*, n, 1 + 2L + 12M)``.
    """

    def __init__(self, encoder: EntityEncoder, critic: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.critic = critic

    @property
    def size_free(self) -> bool:
        """Whether the wrapped critic reads any team size (a graph critic built ``size_free``)."""
        return bool(getattr(self.critic, "size_free", False))

    def forward(self, obs: Tensor, *args: Any) -> Tensor:
        return self.critic(self.encoder(obs), *args)

    def q_per_drone(self, obs: Tensor, actions: Tensor, own_actions: Tensor, goal: Tensor | None = None, *,
                    critic_grad: bool = False) -> Tensor:
        """The wrapped critic's ``q_per_drone`` on encoded observations (the encoder is part of the critic:
        with ``critic_grad=False`` its parameters take no gradient either)."""
        with no_param_grad(self.encoder, not critic_grad):
            nodes = self.encoder(obs)
        return self.critic.q_per_drone(nodes, actions, own_actions, goal, critic_grad=critic_grad)


def entity_critic(kind: str, entity: dict[str, int], build: Any) -> EntityCritic:
    """A team critic behind an :class:`EntityEncoder` of the raw observations.

    Args:
        kind: the critic kind of :func:`~sb3_marl_gnn.nn.make_critic`; the graph ones (``gnn_*``) are built
            ``size_free``, the MLP ones keep their team size (and so refuse another).
        entity: the policy's entity arguments (``n_landmarks``, ``embed_dim``, ``heads``; the critic's
            encoder reads no extra numbers: a goal enters the critic as its team goal).
        build: ``build(node_dim, extra_kwargs) -> critic``, the policy's own critic builder.

    Returns:
        The wrapped critic.
    """
    encoder = EntityEncoder(entity["n_landmarks"], 0, entity["embed_dim"], entity["heads"],
                            count=entity.get("count", False))
    extra = {"size_free": True} if kind.startswith("gnn") else {}
    return EntityCritic(encoder, build(encoder.out_channels, extra))
