r"""GATv2 message passing over complete team graphs, in two interchangeable implementations.

A team is a complete graph: every drone is linked to every drone, itself included. Two layers compute
the same function with the same parameters:

- :class:`DenseGATv2Conv` works on dense ``(*batch, n_nodes, features)`` tensors with no
  ``edge_index``; every pairwise score is one broadcast add, and aggregation is one batched matmul.
  It is the default because the team graphs are small and complete.
- :class:`PygGATv2Conv` *is* a :class:`torch_geometric.nn.GATv2Conv` (``share_weights=False``), fed a
  complete-graph ``edge_index`` batched with node offsets. It is the reference the dense layer is
  tested against.

Both store ``lin_l.weight``, ``lin_l.bias``, ``lin_r.weight``, ``lin_r.bias``, ``att`` and ``bias``
with PyG's shapes, so a ``state_dict`` of one loads into the other.
"""

from __future__ import annotations

import math
import weakref
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn import GATv2Conv

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.nn._checks import check_node_features
from sb3_marl_gnn.nn.teams import TeamLinear, stackable, team_add, team_mul, teams_of

IMPLS: tuple[str, str] = ("dense", "pyg")


def check_impl(impl: str) -> str:
    """Return ``impl`` if it names an implementation (``"dense"`` or ``"pyg"``), else raise."""
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    return impl


def _glorot_(tensor: Tensor) -> None:
    # Same bound as torch_geometric.nn.inits.glorot (uses the last two dims), so both impls
    # draw from one distribution.
    bound = math.sqrt(6.0 / (tensor.size(-2) + tensor.size(-1)))
    with torch.no_grad():
        tensor.uniform_(-bound, bound)


@stackable
class _PygLikeLinear(TeamLinear):
    """``nn.Linear`` initialised like PyG's ``Linear(..., weight_initializer="glorot")`` (a
    :class:`~sb3_marl_gnn.nn.teams.TeamLinear`, so it also runs with stacked team parameters).

    Glorot-uniform weight and a bias uniform in ``±1/sqrt(in_features)``. Keeping PyG's init means the
    dense layer starts from the same distribution as the GATv2Conv it replaces.
    """

    def reset_parameters(self) -> None:
        _glorot_(self.weight)
        if self.bias is not None:
            bound = 1.0 / math.sqrt(self.in_features) if self.in_features > 0 else 0.0
            with torch.no_grad():
                self.bias.uniform_(-bound, bound)


class _PairWorkspace:
    """Reusable ``(B, n, n, H, C)`` pair tensors, one free list per shape, dtype and device.

    On CPU a fresh tensor of a few MB comes straight from the OS (glibc serves big blocks with
    ``mmap`` and returns them on ``free``), so every call page-faults it in again: reusing them took
    a graph-critic MADDPG gradient step (3v3, batch 128) from ~2,300 to 1,000-1,600 minor page faults
    (docs/benchmarks.md §4). A forward takes a tensor here and gives it back when its graph node is
    freed. Reuse is safe: a tensor is handed out again only after the graph that holds it has been
    freed (see :meth:`_PairScores.forward`), so a retained graph (``retain_graph=True``) still reads
    its own values. At most ``max_bytes`` are kept, so large batches do not pin memory.
    """

    max_free = 8  # tensors kept per shape: a critic forward holds 5 (3 message passing + GMT K, V)
    max_shapes = 8  # a few batch shapes in turn (rollout, critic loss, actor loss, target)
    max_bytes = 256 << 20  # kept in all; beyond it a returned tensor is simply freed

    def __init__(self) -> None:
        self._free: dict[tuple[Any, ...], list[Tensor]] = {}
        self._bytes = 0

    def take(self, shape: tuple[int, ...], like: Tensor) -> Tensor:
        """A tensor of ``shape`` (contents undefined) with ``like``'s dtype and device."""
        key = (shape, like.dtype, like.device)
        try:
            tensor = self._free[key].pop()
        except (KeyError, IndexError):  # none kept (also a lost race with another thread)
            return torch.empty(shape, dtype=like.dtype, device=like.device)
        self._bytes -= tensor.nbytes
        return tensor

    def give(self, tensor: Tensor) -> None:
        """Return ``tensor`` for reuse (the caller must not read it afterwards)."""
        if tensor.device.type != "cpu":  # the CUDA caching allocator already reuses blocks
            return
        key = (tuple(tensor.shape), tensor.dtype, tensor.device)
        free = self._free.get(key)
        if free is None:
            if len(self._free) >= self.max_shapes:
                self.clear()
            free = self._free[key] = []
        if len(free) < self.max_free and self._bytes + tensor.nbytes <= self.max_bytes:
            free.append(tensor)
            self._bytes += tensor.nbytes

    def clear(self) -> None:
        """Drop every kept tensor (frees their memory)."""
        self._free.clear()
        self._bytes = 0


_WORKSPACE = _PairWorkspace()


class _PairScores(torch.autograd.Function):
    r"""GATv2 scores of all node pairs, :math:`e_{ijh} = \mathbf{a}_h^{\top}\mathrm{LeakyReLU}(\Theta_r
    \mathbf{x}_i + \Theta_l \mathbf{x}_j)_h`, with a hand-written backward.

    The pairwise tensor ``(B, n, n, H, C)`` is the one large tensor of the layer; plain autograd walks
    it about ten times (broadcast add, LeakyReLU, scoring matmul; outer product with ``a``, LeakyReLU
    backward, the gradient of ``a``, two reductions for the two node sides). Here the forward writes
    it once (add, in-place LeakyReLU, one score matmul) into a reused workspace tensor
    (:class:`_PairWorkspace`), and the backward forms, in a second workspace tensor,
    :math:`W_{ijhc} = \partial e_{ijh} \cdot \mathrm{LeakyReLU}'(z_{ijhc})`, then reduces ``W`` over
    ``j`` (:math:`P`) and over ``i`` (:math:`Q`). Everything else follows from the node-sized
    :math:`P, Q` because :math:`z_{ij} = \mathbf{x}^r_i + \mathbf{x}^l_j`:

    .. math::
        \partial\mathbf{x}^r_i = \mathbf{a} \odot P_i, \quad
        \partial\mathbf{x}^l_j = \mathbf{a} \odot Q_j, \quad
        \partial\mathbf{a} = \textstyle\sum_i \mathbf{x}^r_i \odot P_i + \sum_j \mathbf{x}^l_j \odot Q_j

    (the last one since :math:`\mathrm{LeakyReLU}(z) = \mathrm{LeakyReLU}'(z)\,z`).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, x_l: Tensor, x_r: Tensor, att: Tensor, negative_slope: float
    ) -> Tensor:
        # x_l (B, n_j, H, C) neighbour side, x_r (B, n_i, H, C) target side, att (1, H, C), or
        # (T, 1, H, C) for stacked team parameters (nn/teams.py: the B graphs are T blocks, team by team).
        n_batch, n_nodes, heads, channels = x_l.shape
        pair = _WORKSPACE.take((n_batch, n_nodes, n_nodes, heads, channels), x_l)
        torch.add(x_r.unsqueeze(2), x_l.unsqueeze(1), out=pair)  # (B, n_i, n_j, H, C)
        F.leaky_relu_(pair, negative_slope)
        n_teams = teams_of(att, 3)
        if n_teams is not None:  # one batched matmul over the teams' blocks
            flat = pair.view(n_teams, -1, heads * channels)
            score = torch.bmm(flat, _block_diagonal(att).to(flat.dtype))  # (T, B/T*n*n, H)
        elif heads == 1:
            flat = pair.view(-1, heads * channels)
            score = torch.mv(flat, att.reshape(channels).to(flat.dtype))
        else:
            flat = pair.view(-1, heads * channels)
            score = torch.matmul(flat, _block_diagonal(att).to(flat.dtype))  # (B*n*n, H)
        ctx.negative_slope = negative_slope
        ctx.save_for_backward(x_l, x_r, att)
        # The pair tensor goes back to the workspace when this graph node dies: at once without
        # autograd (no_grad, inputs without grad), else when the graph is freed, so a retained graph
        # (retain_graph=True) keeps reading its own activation.
        ctx.pair = pair
        weakref.finalize(ctx, _WORKSPACE.give, pair)
        return score.reshape(n_batch, n_nodes, n_nodes, heads)

    @staticmethod
    def backward(ctx: Any, grad_score: Tensor) -> tuple[Tensor, Tensor, Tensor, None]:  # type: ignore[override]
        x_l, x_r, att = ctx.saved_tensors
        pair = ctx.pair
        # W = de * LeakyReLU'(z); LeakyReLU keeps the sign (slope > 0), so the saved activation tells
        # the branch. W goes to a second workspace tensor, handed back as soon as it is reduced.
        weighted = _WORKSPACE.take(tuple(pair.shape), pair)
        torch.ops.aten.leaky_relu_backward.grad_input(
            grad_score.unsqueeze(-1).expand_as(pair), pair, ctx.negative_slope, True, grad_input=weighted
        )
        # Low-precision tensors sum in float32: on a CPU a bfloat16 reduction over the pair tensor is 3-4x
        # slower than a float32 one, and float32 accumulation is also the more exact one.
        acc = torch.float32 if weighted.dtype in (torch.bfloat16, torch.float16) else weighted.dtype
        p_sum = weighted.sum(2, dtype=acc).to(weighted.dtype)  # (B, n_i, H, C): over the neighbours j
        q_sum = weighted.sum(1, dtype=acc).to(weighted.dtype)  # (B, n_j, H, C): over the targets i
        _WORKSPACE.give(weighted)
        n_teams = teams_of(att, 3)
        if n_teams is not None:  # each team's attention vector from its own block of graphs
            grad_att = ((x_r * p_sum).reshape(n_teams, -1, *att.shape[-2:]).sum(1)
                        + (x_l * q_sum).reshape(n_teams, -1, *att.shape[-2:]).sum(1)).unsqueeze(1)
            return team_mul(q_sum, att, 3), team_mul(p_sum, att, 3), grad_att, None
        grad_att = ((x_r * p_sum).sum((0, 1)) + (x_l * q_sum).sum((0, 1))).unsqueeze(0)
        return q_sum * att, p_sum * att, grad_att, None


def _block_diagonal(att: Tensor) -> Tensor:
    """``att (1, H, C)`` as a block-diagonal ``(H * C, H)`` matrix: column ``h`` holds head ``h``'s vector.

    Scoring every pair is then one plain matmul over the flattened ``(H * C)`` features. ATen runs
    the alternatives (an einsum over heads, or a broadcast batched matmul) as a permute copy or a loop
    of tiny per-matrix products.
    """
    heads, channels = att.shape[-2], att.shape[-1]
    eye = torch.eye(heads, dtype=att.dtype, device=att.device)
    lead = att.shape[:-3]  # (T,) for stacked team parameters (T, 1, H, C): one matrix per team
    return (att.reshape(*lead, heads, channels, 1) * eye.unsqueeze(1)).reshape(*lead, heads * channels, heads)


@stackable
class DenseGATv2Conv(nn.Module):
    r"""GATv2 layer on dense complete graphs (self-loops included), from `"How Attentive are Graph
    Attention Networks?" <https://arxiv.org/abs/2105.14491>`_ (Brody et al., 2022).

    For every node :math:`i` of a graph of :math:`n` nodes, with :math:`j` over all :math:`n` nodes:

    .. math::
        e_{ij} = \mathbf{a}^{\top}\mathrm{LeakyReLU}\left(\mathbf{\Theta}_{r}\mathbf{x}_i
                 + \mathbf{\Theta}_{l}\mathbf{x}_j\right), \qquad
        \alpha_{ij} = \mathrm{softmax}_j(e_{ij}), \qquad
        \mathbf{x}'_i = \sum_{j} \alpha_{ij}\,\mathbf{\Theta}_{l}\mathbf{x}_j + \mathbf{b}

    which is the study's eq. 2.6, :math:`\mathbf{a}^{\top}\mathrm{LeakyReLU}(\mathbf{W}[\mathbf{h}_u
    \Vert \mathbf{h}_v])` with :math:`\mathbf{W} = [\mathbf{\Theta}_r \Vert \mathbf{\Theta}_l]`: the
    attention vector comes *after* the non-linearity (dynamic attention). :math:`\Theta_l` is
    ``lin_l`` (source / neighbour side, also the message), :math:`\Theta_r` is ``lin_r`` (target side),
    exactly as :class:`torch_geometric.nn.GATv2Conv` with ``share_weights=False``; each head has its
    own :math:`\mathbf{a}`, and heads are concatenated (``concat=True``) or averaged.

    Args:
        in_channels: size of each input node feature vector.
        out_channels: size of each output per head.
        heads: number of attention heads.
        concat: concatenate the heads (output ``heads * out_channels``) or average them.
        negative_slope: LeakyReLU slope for negative inputs.
        bias: learn an additive output bias.

    Shapes:
        - **input:** node features :math:`(*, n, F_{in})`, any leading batch dims, :math:`n \geq 1`
        - **output:** node features :math:`(*, n, H \cdot F_{out})` (or :math:`(*, n, F_{out})` when
          ``concat=False``)
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        heads: int = 1,
        concat: bool = True,
        negative_slope: float = 0.2,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.in_channels = check_int("in_channels", in_channels)
        self.out_channels = check_int("out_channels", out_channels)
        self.heads = check_int("heads", heads)
        self.concat = concat
        self.negative_slope = negative_slope
        self.lin_l = _PygLikeLinear(in_channels, heads * out_channels, bias=bias)
        self.lin_r = _PygLikeLinear(in_channels, heads * out_channels, bias=bias)
        self.att = nn.Parameter(torch.empty(1, heads, out_channels))
        total_out = heads * out_channels if concat else out_channels
        if bias:
            self.bias = nn.Parameter(torch.empty(total_out))
        else:
            self.register_parameter("bias", None)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Re-draw all parameters (same order and distributions as PyG's GATv2Conv)."""
        self.lin_l.reset_parameters()
        self.lin_r.reset_parameters()
        _glorot_(self.att)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(self, x: Tensor) -> Tensor:
        """Run one round of attention over the complete graph of each batch entry.

        Args:
            x: node features, shape ``(*batch, n_nodes, in_channels)``.

        Returns:
            Node features, shape ``(*batch, n_nodes, heads * out_channels)`` (``out_channels`` when
            ``concat=False``).
        """
        check_node_features(x, self.in_channels)
        lead, n_nodes = x.shape[:-2], x.shape[-2]
        x = x.reshape(-1, n_nodes, self.in_channels)  # (B, n, F): one batch dim for bmm
        # Two plain linear layers: their outputs are contiguous, so x_l goes to the batched matmul
        # as it is. (One matmul with the stacked weights measured no faster: the saved call is paid
        # back by concatenating the weights and copying the x_l half out of the joint output.)
        out = self.attend(self.lin_l(x), self.lin_r(x))
        return out.reshape(*lead, n_nodes, out.shape[-1])

    def attend(self, x_l: Tensor, x_r: Tensor) -> Tensor:
        """The attention part of the layer, from the node projections ``Θ_l x`` and ``Θ_r x``.

        :meth:`forward` is ``attend(lin_l(x), lin_r(x))``. Callers that can form the projections
        more cheaply than by projecting every node's full feature vector (e.g.
        :meth:`~sb3_marl_gnn.nn.QCritic.q_per_drone`, whose graphs share every observation and
        differ in one action) call this directly (docs/critics.md, "Per-drone Q values").

        Args:
            x_l: neighbour-side projections (with ``lin_l``'s bias), ``(B, n, heads * out_channels)``.
            x_r: target-side projections (with ``lin_r``'s bias), same shape.

        Returns:
            Node features ``(B, n, heads * out_channels)`` (``out_channels`` when ``concat=False``).
        """
        heads, channels = self.heads, self.out_channels
        n_nodes = x_l.shape[-2]
        if self.negative_slope > 0 and not torch.compiler.is_compiling():
            # All n*n pair scores in one pass over the (B, n, n, H, C) tensor (see _PairScores).
            score = _PairScores.apply(
                x_l.unflatten(-1, (heads, channels)),
                x_r.unflatten(-1, (heads, channels)),
                self.att,
                self.negative_slope,
            )
        else:
            # Plain autograd ops: under torch.compile (which fuses them into one loop that never
            # writes the pair tensor; the workspace bookkeeping of _PairScores does not trace), and
            # for a zero slope (the fused backward reads the sign off the activation).
            pair = F.leaky_relu(x_r.unsqueeze(-2) + x_l.unsqueeze(-3), self.negative_slope)
            n_teams = teams_of(self.att, 3)
            if n_teams is not None:  # stacked team parameters: each block of graphs with its team's vector
                blocks = pair.reshape(n_teams, -1, heads * channels)
                score = torch.bmm(blocks, _block_diagonal(self.att)).reshape(*pair.shape[:-1], heads)
            else:
                score = torch.matmul(pair, _block_diagonal(self.att))  # (B, n_i, n_j, H)
        stacked_bias = self.bias is not None and self.bias.dim() == 2
        if heads == 1:
            # One head: softmax over the neighbours j (last axis), then one batched matmul
            # (B, n_i, n_j) @ (B, n_j, C) that also adds the bias.
            alpha = torch.softmax(score.squeeze(-1), dim=-1)
            if stacked_bias:
                return team_add(torch.bmm(alpha, x_l), self.bias, 1)
            if self.bias is not None:
                return torch.baddbmm(self.bias, alpha, x_l)
            return torch.bmm(alpha, x_l)
        alpha = torch.softmax(score, dim=-2)  # (B, n_i, n_j, H), normalised over the neighbours j
        out = torch.einsum("bijh,bjhc->bihc", alpha, x_l.unflatten(-1, (heads, channels)))
        out = out.flatten(-2) if self.concat else out.mean(dim=-2)
        if self.bias is not None:
            out = team_add(out, self.bias, 1)
        return out.reshape(-1, n_nodes, out.shape[-1])

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, heads={self.heads})"


def complete_graph_edge_index(
    n_nodes: int, n_graphs: int, device: torch.device | str | None = None
) -> Tensor:
    """``edge_index`` of ``n_graphs`` disjoint complete graphs of ``n_nodes`` nodes, self-loops included.

    Graph ``g`` owns nodes ``g * n_nodes ... (g + 1) * n_nodes - 1`` (the row-major flattening of a
    ``(n_graphs, n_nodes, F)`` tensor). Edges are grouped by target node.

    Shapes:
        - **output:** :math:`(2, n_{graphs} \\cdot n_{nodes}^2)`, row 0 = source, row 1 = target
    """
    check_int("n_nodes", n_nodes)
    check_int("n_graphs", n_graphs, minimum=0)
    local = torch.arange(n_nodes, device=device)
    src = local.repeat(n_nodes)  # for each target i: every source j
    dst = local.repeat_interleave(n_nodes)
    offset = (torch.arange(n_graphs, device=device) * n_nodes).unsqueeze(-1)
    return torch.stack([(src + offset).reshape(-1), (dst + offset).reshape(-1)])


class PygGATv2Conv(GATv2Conv):
    r"""Reference GATv2 layer: PyG's :class:`~torch_geometric.nn.GATv2Conv` on batched complete graphs.

    Same maths, parameters and ``Shapes:`` as :class:`DenseGATv2Conv` (`paper
    <https://arxiv.org/abs/2105.14491>`_); the ``(*batch, n, F)`` input is flattened to
    ``(batch * n, F)`` nodes and message passing runs over :func:`complete_graph_edge_index`.
    Self-loops are already in that ``edge_index``, so the conv is built with ``add_self_loops=False``
    (PyG would otherwise remove and re-add them on every call).

    Args:
        in_channels, out_channels, heads, concat, negative_slope, bias: as :class:`DenseGATv2Conv`.

    Shapes:
        - **input:** node features :math:`(*, n, F_{in})`, :math:`n \geq 1`
        - **output:** node features :math:`(*, n, H \cdot F_{out})` (or :math:`(*, n, F_{out})` when
          ``concat=False``)
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        heads: int = 1,
        concat: bool = True,
        negative_slope: float = 0.2,
        bias: bool = True,
    ) -> None:
        check_int("in_channels", in_channels)
        check_int("out_channels", out_channels)
        check_int("heads", heads)
        super().__init__(
            in_channels,
            out_channels,
            heads=heads,
            concat=concat,
            negative_slope=negative_slope,
            add_self_loops=False,
            bias=bias,
            share_weights=False,
        )
        # edge_index per (n_nodes, n_graphs, device); rebuilt only when the batch shape changes.
        self._edge_cache: dict[tuple[int, int, torch.device], Tensor] = {}

    def _edge_index(self, n_nodes: int, n_graphs: int, device: torch.device) -> Tensor:
        key = (n_nodes, n_graphs, device)
        edge_index = self._edge_cache.get(key)
        if edge_index is None:
            if len(self._edge_cache) >= 8:  # a few batch sizes (rollout, train) in turn; keep it small
                self._edge_cache.clear()
            edge_index = complete_graph_edge_index(n_nodes, n_graphs, device)
            self._edge_cache[key] = edge_index
        return edge_index

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]
        """Flatten the batch of graphs, run PyG's GATv2Conv, and restore the batch shape.

        Args:
            x: node features, shape ``(*batch, n_nodes, in_channels)``.

        Returns:
            Node features, shape ``(*batch, n_nodes, heads * out_channels)``.
        """
        check_node_features(x, self.in_channels)
        n_nodes = x.shape[-2]
        flat = x.reshape(-1, n_nodes, x.shape[-1])
        edge_index = self._edge_index(n_nodes, flat.shape[0], x.device)
        out = super().forward(flat.reshape(-1, x.shape[-1]), edge_index)
        return out.reshape(*x.shape[:-1], out.shape[-1])



def make_gatv2_conv(
    impl: str,
    in_channels: int,
    out_channels: int,
    heads: int = 1,
    concat: bool = True,
    negative_slope: float = 0.2,
    bias: bool = True,
) -> DenseGATv2Conv | PygGATv2Conv:
    """Build a GATv2 layer of the given implementation (``"dense"`` or ``"pyg"``)."""
    cls = DenseGATv2Conv if check_impl(impl) == "dense" else PygGATv2Conv
    return cls(
        in_channels, out_channels, heads=heads, concat=concat, negative_slope=negative_slope, bias=bias
    )


class GATv2Stack(nn.Module):
    r"""``num_layers`` GATv2 layers over each team's complete graph, ReLU between layers.

    The study's critic uses 3 layers, 1 head, 128 units per node. The activation goes *between* layers
    (not after the last), as PyG's ``BasicGNN`` models do, so the node embeddings handed to the pooling
    are not clipped at zero. With ``heads > 1`` the heads are concatenated, so ``hidden_channels`` is
    the total width per node and must be divisible by ``heads``.

    Args:
        in_channels: node feature size.
        hidden_channels: output size per node of every layer (all heads together).
        num_layers: number of message-passing rounds.
        heads: attention heads per layer.
        negative_slope: LeakyReLU slope inside the attention scores.
        impl: ``"dense"`` (:class:`DenseGATv2Conv`, default) or ``"pyg"`` (:class:`PygGATv2Conv`).

    Shapes:
        - **input:** :math:`(*, n, F_{in})`
        - **output:** :math:`(*, n, F_{hidden})`
    """

    def __init__(
        self,
        in_channels: int,
        hidden_channels: int = 128,
        num_layers: int = 3,
        heads: int = 1,
        negative_slope: float = 0.2,
        impl: str = "dense",
    ) -> None:
        super().__init__()
        check_int("in_channels", in_channels)
        check_int("hidden_channels", hidden_channels)
        check_int("num_layers", num_layers)
        check_int("heads", heads)
        if hidden_channels % heads != 0:
            raise ValueError(
                f"hidden_channels ({hidden_channels}) must be divisible by heads ({heads}): heads are "
                "concatenated into hidden_channels units per node"
            )
        self.in_channels = in_channels
        self.hidden_channels = hidden_channels
        self.num_layers = num_layers
        self.heads = heads
        self.impl = check_impl(impl)
        sizes = [in_channels] + [hidden_channels] * num_layers
        per_head = hidden_channels // heads
        self.convs = nn.ModuleList(
            make_gatv2_conv(impl, sizes[i], per_head, heads=heads, negative_slope=negative_slope)
            for i in range(num_layers)
        )

    def reset_parameters(self) -> None:
        """Re-draw the parameters of every layer."""
        for conv in self.convs:
            conv.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        """Node features ``(*batch, n, in_channels)`` -> node embeddings ``(*batch, n, hidden_channels)``."""
        check_node_features(x, self.in_channels)
        return self.forward_after_first(self.convs[0](x))

    def forward_after_first(self, h: Tensor) -> Tensor:
        """The stack from the output of its first layer on (used where that layer is run apart).

        Args:
            h: the first layer's output, ``(*batch, n, hidden_channels)``, before its ReLU.

        Returns:
            Node embeddings ``(*batch, n, hidden_channels)``.
        """
        for conv in self.convs[1:]:
            h = conv(torch.relu(h))
        return h

    def extra_repr(self) -> str:
        return f"impl={self.impl!r}"
