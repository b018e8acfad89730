r"""Graph Multiset Transformer pooling with GATv2 keys and values.

From `"Accurate Learning of Graph Representations with Graph Multiset Pooling"
<https://arxiv.org/abs/2102.11533>`_ (Baek et al., ICLR 2021), eqs. 2.9-2.12 of the study:

.. math::
    O_i &= \mathrm{softmax}\!\left(\frac{(\mathbf{Q}W_i^Q)\,\mathrm{GNN}_i^K(\mathbf{H},\mathbf{A})^{\top}}
           {\sqrt{d/h}}\right)\mathrm{GNN}_i^V(\mathbf{H},\mathbf{A}), \qquad
    \mathrm{GMH}(\mathbf{Q},\mathbf{H},\mathbf{A}) = [O_1\Vert\cdots\Vert O_h]\,W^O \\
    \mathbf{Z} &= \mathrm{LN}(\mathbf{S} + \mathrm{GMH}(\mathbf{S},\mathbf{H},\mathbf{A})), \qquad
    \mathrm{GMPool}_k(\mathbf{H},\mathbf{A}) = \mathrm{LN}(\mathbf{Z} + \mathrm{rFF}(\mathbf{Z})) \\
    \mathbf{Z} &= \mathrm{LN}(\mathbf{H} + \mathrm{MH}(\mathbf{H},\mathbf{H},\mathbf{H})), \qquad
    \mathrm{SelfAtt}(\mathbf{H}) = \mathrm{LN}(\mathbf{Z} + \mathrm{rFF}(\mathbf{Z})) \\
    \mathrm{Pooling}(\mathbf{H},\mathbf{A}) &=
    \mathrm{GMPool}_1(\mathrm{SelfAtt}(\mathrm{GMPool}_k(\mathbf{H}, \mathbf{A})), \mathbf{A}')

PyG's current ``aggr.GraphMultisetTransformer`` computes keys and values with linear layers; here
:math:`\mathrm{GNN}^K`, :math:`\mathrm{GNN}^V` are GATv2 layers over the team graph. As in the GMT
authors' code (``K, V = self.layer_k(K, edge_index), self.layer_v(K, edge_index)``, then split into
heads), there is one full-width GNN for the keys and one for the values (single-head GATv2, like the
message passing), and head :math:`i` uses their :math:`i`-th slice:
:math:`\mathrm{GNN}_i^K = \mathrm{GNN}^K[:, i\,d/h : (i+1)\,d/h]`. After ``GMPool_k`` the graph is
gone; :math:`\mathbf{A}' = \mathbf{I}`, and a GATv2 layer whose only edges are self-loops reduces to
its ``lin_l`` (softmax over one neighbour is 1), so ``SelfAtt`` and ``GMPool_1`` use linear keys and
values, as in the authors' code.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.nn._checks import check_node_features
from sb3_marl_gnn.nn.gatv2 import check_impl, make_gatv2_conv
from sb3_marl_gnn.nn.teams import TeamLayerNorm, TeamLinear, stackable, teams_of


def num_seeds(n_nodes: int, ratio: float) -> int:
    """``k = max(1, ceil(ratio * n_nodes))``, the number of seed vectors of ``GMPool_k``.

    A tolerance keeps float round-off (``0.1 * 30 = 3.0000000000000004``) from adding a seed.
    """
    check_int("n_nodes", n_nodes)
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"pool ratio must be in (0, 1], got {ratio!r}")
    return max(1, math.ceil(ratio * n_nodes - 1e-9))


class RowwiseFeedForward(nn.Module):
    r"""The row-wise feed-forward block rFF of the GMT/Set Transformer: :math:`\mathrm{ReLU}(XW + b)`.

    One layer, as in the GMT authors' implementation; applied to each row (seed) independently.

    Shapes:
        - **input:** :math:`(*, m, d)`
        - **output:** :math:`(*, m, d)`
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.lin = TeamLinear(dim, dim)

    def reset_parameters(self) -> None:
        self.lin.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        return torch.relu(self.lin(x))


class _ZeroGradFor(torch.autograd.Function):
    """Identity on ``out``; gives each of ``params`` an all-zero gradient.

    For a branch whose contribution is known to be exactly zero (the scores of a softmax over one
    key), skipped instead of computed: the parameters still get the zero gradient autograd would
    have produced.
    """

    @staticmethod
    def forward(ctx: Any, out: Tensor, *params: Tensor) -> Tensor:  # type: ignore[override]
        ctx.param_specs = [(p.shape, p.dtype, p.device) for p in params]
        return out.view_as(out)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:  # type: ignore[override]
        zeros = (torch.zeros(shape, dtype=dtype, device=device) for shape, dtype, device in ctx.param_specs)
        return (grad, *zeros)


class GraphMultiheadAttention(nn.Module):
    r"""Multi-head attention of queries over the nodes of a graph (GMH, eq. 2.9; MH, eq. 2.8).

    With ``graph_kv=True`` the keys and values come from GATv2 layers over the complete graph of the
    nodes (GMH, `paper <https://arxiv.org/abs/2102.11533>`_); with ``graph_kv=False`` from linear
    layers (plain MH, used where the adjacency is the identity). Scores are scaled by
    :math:`1/\sqrt{d/h}` and normalised over the nodes.

    Args:
        query_channels: size of each query row.
        node_channels: size of each node feature vector (the key/value input).
        dim: attention width :math:`d` (all heads together) and output size.
        heads: number of heads :math:`h`; ``dim`` must be divisible by it.
        graph_kv: compute keys/values with GATv2 (GMH) instead of linear layers (MH).
        impl: GATv2 implementation, ``"dense"`` or ``"pyg"`` (only used with ``graph_kv``).

    Shapes:
        - **input:** queries :math:`(*, m, F_q)` (or :math:`(m, F_q)`, shared over the batch),
          nodes :math:`(*, n, F_{node})`
        - **output:** :math:`(*, m, d)`
    """

    def __init__(
        self,
        query_channels: int,
        node_channels: int,
        dim: int,
        heads: int,
        graph_kv: bool,
        impl: str = "dense",
    ) -> None:
        super().__init__()
        check_int("dim", dim)
        check_int("heads", heads)
        if dim % heads != 0:
            raise ValueError(f"attention dim ({dim}) must be divisible by heads ({heads})")
        self.node_channels = node_channels
        self.dim = dim
        self.heads = heads
        self.graph_kv = graph_kv
        self.fc_q = TeamLinear(query_channels, dim)
        self.layer_k: nn.Module
        self.layer_v: nn.Module
        if graph_kv:
            # As the GMT authors' code: one full-width GNN for the keys and one for the values (here
            # single-head GATv2 layers, like the message passing), split into the attention heads.
            self.layer_k = make_gatv2_conv(check_impl(impl), node_channels, dim, heads=1)
            self.layer_v = make_gatv2_conv(impl, node_channels, dim, heads=1)
        else:
            self.layer_k = TeamLinear(node_channels, dim)
            self.layer_v = TeamLinear(node_channels, dim)
        self.fc_o = TeamLinear(dim, dim)

    def reset_parameters(self) -> None:
        for module in (self.fc_q, self.layer_k, self.layer_v, self.fc_o):
            module.reset_parameters()

    def forward(self, query: Tensor, nodes: Tensor) -> Tensor:
        """Attend from ``query`` rows over ``nodes``; see the class ``Shapes:``."""
        check_node_features(nodes, self.node_channels, name="nodes")
        heads, head_dim = self.heads, self.dim // self.heads
        lead, n_nodes = nodes.shape[:-2], nodes.shape[-2]
        nodes = nodes.reshape(-1, n_nodes, self.node_channels)  # (B, n, F)
        n_batch, n_query = nodes.shape[0], query.shape[-2]
        if n_nodes == 1:
            # One key: the softmax is exactly 1, so every query gets the value, whatever the scores.
            # SelfAtt and GMPool_1 over k = 1 pooled rows (teams of n <= 4) and one-drone teams hit
            # this; skipping the queries and keys saves two linear layers and the score ops.
            out = self.fc_o(self.layer_v(nodes)).expand(n_batch, n_query, self.dim)
            # The skipped parameters keep the exactly-zero gradient that the full computation gives
            # them (not None), so optimisers and checks see the same thing as in the general case.
            out = _ZeroGradFor.apply(out, *self.fc_q.parameters(), *self.layer_k.parameters())
            return out.reshape(*lead, n_query, self.dim)
        q = self.fc_q(query) * (1.0 / math.sqrt(head_dim))  # (m, d) shared, or (*, m, d)
        k = self.layer_k(nodes)  # (B, n, d)
        v = self.layer_v(nodes)  # (B, n, d)
        # The sets are tiny (m, n <= a few rows) and the heads narrow, so a (B * h)-batched matmul of
        # (m, d/h) @ (d/h, n) matrices is a loop of tiny products in ATen; the scores are computed as
        # one plain matmul (shared queries) or one broadcast product (per-graph queries) instead.
        if q.dim() == 2:
            # Shared queries (the seeds): the heads' queries as a block-diagonal (d, h * m) matrix,
            # column (g, j) holding query j's head-g slice in rows of head g; one (B*n, d) matmul.
            eye = torch.eye(heads, dtype=q.dtype, device=q.device)
            q_block = q.reshape(n_query, heads, head_dim).permute(1, 2, 0).unsqueeze(2) * eye.reshape(
                heads, 1, heads, 1
            )
            score = torch.matmul(k, q_block.reshape(self.dim, heads * n_query))  # (B, n, h*m)
            score = score.reshape(n_batch, n_nodes, heads, n_query).permute(0, 3, 1, 2)  # (B, m, n, h)
        else:
            q = q.reshape(n_batch, n_query, 1, heads, head_dim)
            score = (q * k.reshape(n_batch, 1, n_nodes, heads, head_dim)).sum(-1)  # (B, m, n, h)
        alpha = torch.softmax(score, dim=-2)  # over the nodes
        out = (alpha.unsqueeze(-1) * v.reshape(n_batch, 1, n_nodes, heads, head_dim)).sum(-3)  # (B, m, h, d/h)
        return self.fc_o(out.reshape(*lead, n_query, self.dim))  # (*, m, d)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.heads}, graph_kv={self.graph_kv}"


@stackable
class GMPool(nn.Module):
    r"""Graph multiset pooling ``GMPool_k`` (eq. 2.10): ``k`` learned seeds attend over the nodes.

    :math:`\mathbf{Z} = \mathrm{LN}(\mathbf{S} + \mathrm{GMH}(\mathbf{S}, \mathbf{H}, \mathbf{A}))`,
    :math:`\mathrm{GMPool}_k = \mathrm{LN}(\mathbf{Z} + \mathrm{rFF}(\mathbf{Z}))`, with
    :math:`\mathbf{S} \in \mathbb{R}^{k \times d}` a parameter (`paper
    <https://arxiv.org/abs/2102.11533>`_). The output does not depend on the order of the nodes.

    Args:
        node_channels: size of each node feature vector.
        dim: seed / attention / output width :math:`d`.
        num_seeds: :math:`k`.
        heads: attention heads.
        graph_kv: GATv2 keys and values (GMH) or linear ones (MH, for an identity adjacency).
        impl: GATv2 implementation, ``"dense"`` or ``"pyg"``.

    Shapes:
        - **input:** :math:`(*, n, F_{node})`
        - **output:** :math:`(*, k, d)`
    """

    def __init__(
        self,
        node_channels: int,
        dim: int,
        num_seeds: int,
        heads: int,
        graph_kv: bool,
        impl: str = "dense",
    ) -> None:
        super().__init__()
        self.num_seeds = check_int("num_seeds", num_seeds)
        self.seeds = nn.Parameter(torch.empty(num_seeds, dim))
        self.attn = GraphMultiheadAttention(dim, node_channels, dim, heads, graph_kv=graph_kv, impl=impl)
        self.norm0 = TeamLayerNorm(dim)
        self.rff = RowwiseFeedForward(dim)
        self.norm1 = TeamLayerNorm(dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.xavier_uniform_(self.seeds)  # as the GMT authors' PMA seeds
        for module in (self.attn, self.norm0, self.rff, self.norm1):
            module.reset_parameters()

    def forward(self, nodes: Tensor) -> Tensor:
        """Pool ``(*batch, n, F_node)`` nodes into ``(*batch, k, dim)`` seeds."""
        seeds = self.seeds
        n_teams = teams_of(seeds, 2)
        if n_teams is not None:
            # Stacked team parameters (nn/teams.py): each graph's queries are its team's seeds, so the
            # shared-query path (one seed matrix for the whole batch) becomes the per-graph one.
            graphs = nodes.reshape(-1, *nodes.shape[-2:]).shape[0]
            seeds = seeds.unsqueeze(1).expand(n_teams, graphs // n_teams, *seeds.shape[1:])
            seeds = seeds.reshape(*nodes.shape[:-2], *self.seeds.shape[1:])
        z = self.norm0(seeds + self.attn(seeds, nodes))  # (shared) seeds broadcast over the batch
        return self.norm1(z + self.rff(z))


class SelfAtt(nn.Module):
    r"""Self-attention block ``SelfAtt`` of the GMT (eq. 2.11) over a set of rows.

    :math:`\mathbf{Z} = \mathrm{LN}(\mathbf{H} + \mathrm{MH}(\mathbf{H}, \mathbf{H}, \mathbf{H}))`,
    :math:`\mathrm{SelfAtt}(\mathbf{H}) = \mathrm{LN}(\mathbf{Z} + \mathrm{rFF}(\mathbf{Z}))`
    (`paper <https://arxiv.org/abs/2102.11533>`_). Permutation-equivariant in the rows.

    Shapes:
        - **input:** :math:`(*, m, d)`
        - **output:** :math:`(*, m, d)`
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.attn = GraphMultiheadAttention(dim, dim, dim, heads, graph_kv=False)
        self.norm0 = TeamLayerNorm(dim)
        self.rff = RowwiseFeedForward(dim)
        self.norm1 = TeamLayerNorm(dim)

    def reset_parameters(self) -> None:
        for module in (self.attn, self.norm0, self.rff, self.norm1):
            module.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        z = self.norm0(x + self.attn(x, x))
        return self.norm1(z + self.rff(z))


class GraphMultisetTransformer(nn.Module):
    r"""GMT readout (eq. 2.12): ``GMPool_1(SelfAtt(GMPool_k(H, A)), I)``, one vector per graph.

    `"Accurate Learning of Graph Representations with Graph Multiset Pooling"
    <https://arxiv.org/abs/2102.11533>`_, with GATv2 keys/values in ``GMPool_k`` (GMH) and linear
    keys/values after it (the coarsened adjacency :math:`\mathbf{A}'` is the identity).

    The number of seeds ``k = max(1, ceil(pool_ratio * n_nodes))`` is fixed when the module is
    built, from the team size ``n_nodes``, so the seed parameter has a fixed shape and a
    ``state_dict`` always fits. ``forward`` accepts graphs of any size ``n >= 1`` (``k`` seeds
    attend over however many nodes there are), but the pooling only has the paper's ratio for
    ``n_nodes``-node graphs; the critics reject other team sizes.

    Args:
        in_channels: node embedding size (the GATv2 stack's output).
        hidden_channels: seed / attention / output width (128 in the study).
        heads: attention heads (4 in the study).
        pool_ratio: :math:`k / n` (0.25 in the study).
        n_nodes: team size used to size the seeds.
        impl: GATv2 implementation of the keys/values, ``"dense"`` or ``"pyg"``.

    Shapes:
        - **input:** node embeddings :math:`(*, n, F_{in})`, :math:`n \geq 1`
        - **output:** graph vectors :math:`(*, F_{hidden})`
    """

    def __init__(
        self,
        in_channels: int,
        hidden_channels: int = 128,
        heads: int = 4,
        pool_ratio: float = 0.25,
        n_nodes: int = 1,
        impl: str = "dense",
    ) -> None:
        super().__init__()
        self.in_channels = check_int("in_channels", in_channels)
        self.hidden_channels = check_int("hidden_channels", hidden_channels)
        self.heads = check_int("heads", heads)
        self.pool_ratio = pool_ratio
        self.n_nodes = check_int("n_nodes", n_nodes)
        self.num_seeds = num_seeds(n_nodes, pool_ratio)
        self.impl = check_impl(impl)
        self.pool_k = GMPool(in_channels, hidden_channels, self.num_seeds, heads, graph_kv=True, impl=impl)
        self.self_att = SelfAtt(hidden_channels, heads)
        self.pool_1 = GMPool(hidden_channels, hidden_channels, 1, heads, graph_kv=False)

    def reset_parameters(self) -> None:
        for module in (self.pool_k, self.self_att, self.pool_1):
            module.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        """Node embeddings ``(*batch, n, in_channels)`` -> graph vectors ``(*batch, hidden_channels)``."""
        check_node_features(x, self.in_channels)
        return self.pool_1(self.self_att(self.pool_k(x))).squeeze(-2)

    def extra_repr(self) -> str:
        return (
            f"in_channels={self.in_channels}, hidden_channels={self.hidden_channels}, heads={self.heads}, "
            f"pool_ratio={self.pool_ratio}, n_nodes={self.n_nodes}, num_seeds={self.num_seeds}, "
            f"impl={self.impl!r}"
        )
