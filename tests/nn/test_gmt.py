"""Graph Multiset Transformer pooling: seeds, shapes, invariance, GATv2 keys/values, both impls."""

from __future__ import annotations

import re

import pytest
import torch

from sb3_marl_gnn.nn import (
    DenseGATv2Conv,
    GMPool,
    GraphMultiheadAttention,
    GraphMultisetTransformer,
    PygGATv2Conv,
    SelfAtt,
    num_seeds,
)


@pytest.mark.parametrize(
    ("n", "ratio", "k"), [(1, 0.25, 1), (3, 0.25, 1), (4, 0.25, 1), (5, 0.25, 2), (8, 0.25, 2), (9, 0.25, 3),
                          (30, 0.1, 3), (8, 1.0, 8)]
)
def test_num_seeds(n: int, ratio: float, k: int) -> None:
    assert num_seeds(n, ratio) == k
    assert GraphMultisetTransformer(8, 8, heads=2, pool_ratio=ratio, n_nodes=n).pool_k.seeds.shape == (k, 8)


@pytest.mark.parametrize("ratio", [0.0, -0.5, 1.5])
def test_bad_ratio(ratio: float) -> None:
    with pytest.raises(ValueError, match=r"pool ratio must be in \(0, 1\]"):
        num_seeds(4, ratio)


def test_keys_and_values_come_from_gatv2() -> None:
    gmt = GraphMultisetTransformer(8, 16, heads=4, n_nodes=8, impl="dense")
    assert isinstance(gmt.pool_k.attn.layer_k, DenseGATv2Conv)
    assert isinstance(gmt.pool_k.attn.layer_v, DenseGATv2Conv)
    # as the GMT authors' code: one full-width GNN for K and one for V, split into the 4 heads
    for layer in (gmt.pool_k.attn.layer_k, gmt.pool_k.attn.layer_v):
        assert (layer.heads, layer.out_channels) == (1, 16)
    # after GMPool_k the adjacency is the identity: linear keys/values
    assert isinstance(gmt.self_att.attn.layer_k, torch.nn.Linear)
    assert isinstance(gmt.pool_1.attn.layer_k, torch.nn.Linear)
    assert isinstance(GraphMultisetTransformer(8, 16, n_nodes=8, impl="pyg").pool_k.attn.layer_v, PygGATv2Conv)


def test_keys_depend_on_the_graph_not_only_on_each_node() -> None:
    # GMH: the key of a node depends on its neighbours; a linear projection would not.
    attn = GraphMultiheadAttention(8, 8, 8, 2, graph_kv=True)
    h = torch.randn(1, 4, 8)
    h2 = h.clone()
    h2[0, 1:] = torch.randn(3, 8)  # change the other nodes only
    assert not torch.allclose(attn.layer_k(h)[0, 0], attn.layer_k(h2)[0, 0])


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_shapes(n: int, batch: tuple[int, ...]) -> None:
    gmt = GraphMultisetTransformer(8, 16, heads=4, n_nodes=n)
    assert gmt(torch.randn(*batch, n, 8)).shape == (*batch, 16)
    pool = GMPool(8, 16, num_seeds=3, heads=4, graph_kv=True)
    assert pool(torch.randn(*batch, n, 8)).shape == (*batch, 3, 16)
    assert SelfAtt(16, 4)(torch.randn(*batch, n, 16)).shape == (*batch, n, 16)


@pytest.mark.parametrize("impl", ["dense", "pyg"])
@pytest.mark.parametrize("n", [3, 8])  # k = 1 and k = 2 seeds
def test_pooled_vector_is_permutation_invariant(impl: str, n: int) -> None:
    gmt = GraphMultisetTransformer(8, 16, heads=4, n_nodes=n, impl=impl)
    x = torch.randn(5, n, 8)
    perm = torch.randperm(n)
    while torch.equal(perm, torch.arange(n)) and n > 1:
        perm = torch.randperm(n)
    torch.testing.assert_close(gmt(x[:, perm]), gmt(x), atol=1e-5, rtol=1e-5)
    # the pooled vector does depend on the node features, so invariance is not trivially true
    x_changed = x.clone()
    x_changed[:, 0] += 1.0
    assert not torch.allclose(gmt(x_changed), gmt(x), atol=1e-4)


def test_self_att_is_permutation_equivariant() -> None:
    block = SelfAtt(16, 4)
    x = torch.randn(3, 5, 16)
    perm = torch.tensor([4, 2, 0, 1, 3])
    torch.testing.assert_close(block(x[:, perm]), block(x)[:, perm], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_dense_equals_pyg(n: int) -> None:
    dense = GraphMultisetTransformer(8, 16, heads=4, n_nodes=n, impl="dense")
    pyg = GraphMultisetTransformer(8, 16, heads=4, n_nodes=n, impl="pyg")
    pyg.load_state_dict(dense.state_dict())
    x = torch.randn(6, n, 8, requires_grad=True)
    out_d, out_p = dense(x), pyg(x)
    torch.testing.assert_close(out_d, out_p, atol=1e-5, rtol=1e-5)
    w = torch.randn_like(out_d)
    g_d = torch.autograd.grad((out_d * w).sum(), [x, *dense.parameters()])
    g_p = torch.autograd.grad((out_p * w).sum(), [x, *pyg.parameters()])
    for a, b in zip(g_d, g_p):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_layer_norm_output_and_finite_on_degenerate_input() -> None:
    gmt = GraphMultisetTransformer(8, 16, heads=4, n_nodes=4)
    for x in (torch.zeros(2, 4, 8), torch.ones(2, 4, 8), torch.full((2, 4, 8), 1e4)):
        out = gmt(x)
        assert torch.isfinite(out).all()
    # the last op is a LayerNorm with its initial affine (1, 0): rows have mean 0 and variance 1
    out = gmt(torch.randn(3, 4, 8))
    torch.testing.assert_close(out.mean(-1), torch.zeros(3), atol=1e-5, rtol=0)


def test_reset_parameters_and_repr() -> None:
    gmt = GraphMultisetTransformer(8, 16, heads=4, n_nodes=8)
    seeds = gmt.pool_k.seeds.detach().clone()
    torch.manual_seed(5)
    gmt.reset_parameters()
    first = {k: v.clone() for k, v in gmt.state_dict().items()}
    assert not torch.equal(seeds, first["pool_k.seeds"])
    torch.manual_seed(5)
    gmt.reset_parameters()
    assert all(torch.equal(v, first[k]) for k, v in gmt.state_dict().items())
    # The repr shows the pooling sizes and that every graph layer (the keys' and values') maps the 8 input
    # features to 16 (none 16 -> 16).
    text = repr(gmt)
    assert re.search(r"\bnum_seeds\s*=\s*2\b", text) and re.search(r"\bn_nodes\s*=\s*8\b", text)
    assert set(re.findall(r"DenseGATv2Conv\(\s*(\d+),\s*(\d+)", text)) == {("8", "16")}, text


def test_bad_input() -> None:
    gmt = GraphMultisetTransformer(8, 16, heads=4, n_nodes=3)
    with pytest.raises(ValueError, match=r"\(\*batch, n_nodes, 8\).*\(2, 3, 5\)"):
        gmt(torch.randn(2, 3, 5))
    with pytest.raises(ValueError, match="at least one node"):
        gmt(torch.randn(2, 0, 8))
    with pytest.raises(ValueError, match="divisible by heads"):
        GraphMultisetTransformer(8, 18, heads=4, n_nodes=3)


@pytest.mark.parametrize("shared_query", [True, False])
def test_single_key_shortcut_equals_the_full_attention(shared_query: bool) -> None:
    # With one key the softmax is 1: the block skips queries and keys. Same output as the full
    # formula, and the skipped parameters still get their (exactly zero) gradient, not None.
    attn = GraphMultiheadAttention(16, 8, 16, 4, graph_kv=True)
    nodes = torch.randn(5, 1, 8)
    query = torch.randn(3, 16) if shared_query else torch.randn(5, 3, 16)
    out = attn(query, nodes)
    q = attn.fc_q(query).unflatten(-1, (4, 4)).transpose(-2, -3)
    k = attn.layer_k(nodes).unflatten(-1, (4, 4)).transpose(-2, -3)
    v = attn.layer_v(nodes).unflatten(-1, (4, 4)).transpose(-2, -3)
    full = torch.softmax(q @ k.transpose(-1, -2) / 2.0, dim=-1) @ v
    expected = attn.fc_o(full.transpose(-2, -3).flatten(-2))
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=1e-6)
    (out * torch.randn_like(out)).sum().backward()
    for name, param in attn.named_parameters():
        assert param.grad is not None, name
        if name.startswith(("fc_q.", "layer_k.")):
            assert torch.count_nonzero(param.grad) == 0, name
        elif name.startswith(("fc_o.", "layer_v.lin_l.")):  # (a one-node GATv2 ignores att, lin_r)
            assert torch.count_nonzero(param.grad) > 0, name


@pytest.mark.parametrize(("m", "n", "shared_query"), [(1, 3, True), (2, 8, True), (2, 2, False), (3, 5, False)])
def test_attention_matches_the_per_head_formula(m: int, n: int, shared_query: bool) -> None:
    # GMH / MH of eq. 2.9: per head softmax(Q_i K_i^T / sqrt(d/h)) V_i, heads concatenated, then W^O.
    attn = GraphMultiheadAttention(16, 8, 16, 4, graph_kv=True)
    nodes = torch.randn(6, n, 8)
    query = torch.randn(m, 16) if shared_query else torch.randn(6, m, 16)
    q = attn.fc_q(query).unflatten(-1, (4, 4)).transpose(-2, -3)
    k = attn.layer_k(nodes).unflatten(-1, (4, 4)).transpose(-2, -3)
    v = attn.layer_v(nodes).unflatten(-1, (4, 4)).transpose(-2, -3)
    heads = torch.softmax(q @ k.transpose(-1, -2) / 2.0, dim=-1) @ v
    expected = attn.fc_o(heads.transpose(-2, -3).flatten(-2))
    torch.testing.assert_close(attn(query, nodes), expected, atol=1e-5, rtol=1e-5)
