"""GATv2 layers: dense vs PyG equality, shapes, permutation equivariance, batching, init, errors."""

from __future__ import annotations

import re

import pytest
import torch
from torch_geometric.nn import GATv2Conv

from sb3_marl_gnn.nn import (
    DenseGATv2Conv,
    GATv2Stack,
    PygGATv2Conv,
    complete_graph_edge_index,
    make_gatv2_conv,
)

BATCH_SHAPES = [(), (1,), (4,), (2, 3)]
SIZES = [1, 2, 3, 5, 8]


def _pair(in_channels: int = 6, out_channels: int = 5, heads: int = 1) -> tuple[DenseGATv2Conv, PygGATv2Conv]:
    dense = DenseGATv2Conv(in_channels, out_channels, heads=heads)
    pyg = PygGATv2Conv(in_channels, out_channels, heads=heads)
    pyg.load_state_dict(dense.state_dict())
    return dense, pyg


def test_parameters_match_pyg_gatv2conv() -> None:
    dense = DenseGATv2Conv(7, 4, heads=3)
    reference = GATv2Conv(7, 4, heads=3, share_weights=False)
    shapes = {k: v.shape for k, v in dense.state_dict().items()}
    assert shapes == {k: v.shape for k, v in reference.state_dict().items()}
    assert set(shapes) == {"lin_l.weight", "lin_l.bias", "lin_r.weight", "lin_r.bias", "att", "bias"}


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_shapes(n: int, batch: tuple[int, ...]) -> None:
    x = torch.randn(*batch, n, 6)
    for heads in (1, 2):
        for impl in ("dense", "pyg"):
            out = make_gatv2_conv(impl, 6, 5, heads=heads)(x)
            assert out.shape == (*batch, n, 5 * heads)
    assert DenseGATv2Conv(6, 5, heads=2, concat=False)(x).shape == (*batch, n, 5)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("heads", [1, 3])
def test_dense_equals_pyg_forward_and_backward(n: int, heads: int) -> None:
    dense, pyg = _pair(heads=heads)
    x = torch.randn(4, n, 6, requires_grad=True)
    out_d, out_p = dense(x), pyg(x)
    torch.testing.assert_close(out_d, out_p, atol=1e-5, rtol=1e-5)
    weight = torch.randn_like(out_d)  # a non-trivial loss so every gradient path is exercised
    grads_d = torch.autograd.grad((out_d * weight).sum(), [x, *dense.parameters()])
    grads_p = torch.autograd.grad((out_p * weight).sum(), [x, *pyg.parameters()])
    names = ["x"] + [name for name, _ in dense.named_parameters()]
    assert names[1:] == [name for name, _ in pyg.named_parameters()]
    for name, g_d, g_p in zip(names, grads_d, grads_p):
        torch.testing.assert_close(g_d, g_p, atol=1e-5, rtol=1e-5, msg=f"gradient of {name}")


def test_matches_stock_gatv2conv_with_self_loops_added() -> None:
    # Independent reference: stock GATv2Conv adds the self-loops itself, one graph at a time.
    dense = DenseGATv2Conv(6, 5, heads=2)
    stock = GATv2Conv(6, 5, heads=2, share_weights=False, add_self_loops=True)
    stock.load_state_dict(dense.state_dict())
    n = 4
    src, dst = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    keep = src != dst
    edge_index = torch.stack([src[keep], dst[keep]])
    x = torch.randn(3, n, 6)
    expected = torch.stack([stock(x[b], edge_index) for b in range(3)])
    torch.testing.assert_close(dense(x), expected, atol=1e-5, rtol=1e-5)


def test_dynamic_attention_differs_from_linear_mean() -> None:
    # The attention must actually weight neighbours: with non-trivial att the output differs from the
    # uniform average of lin_l(x) (which is what a broken softmax or a zero att would give).
    dense = DenseGATv2Conv(6, 5)
    with torch.no_grad():
        dense.att.mul_(20.0)
    x = torch.randn(2, 4, 6)
    uniform = dense.lin_l(x).mean(dim=-2, keepdim=True) + dense.bias
    assert not torch.allclose(dense(x), uniform.expand(-1, 4, -1), atol=1e-3)


def test_complete_graph_edge_index() -> None:
    edge_index = complete_graph_edge_index(3, 2)
    assert edge_index.shape == (2, 2 * 9)
    pairs = {tuple(e) for e in edge_index.t().tolist()}
    expected = {(s + 3 * g, d + 3 * g) for g in range(2) for s in range(3) for d in range(3)}
    assert pairs == expected  # self-loops included, no edge between graphs
    assert complete_graph_edge_index(1, 4).tolist() == [[0, 1, 2, 3], [0, 1, 2, 3]]


@pytest.mark.parametrize("impl", ["dense", "pyg"])
def test_permutation_equivariant(impl: str) -> None:
    stack = GATv2Stack(6, 8, num_layers=3, heads=2, impl=impl)
    x = torch.randn(3, 5, 6)
    perm = torch.randperm(5)
    torch.testing.assert_close(stack(x[:, perm]), stack(x)[:, perm], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("impl", ["dense", "pyg"])
def test_graphs_in_a_batch_are_independent(impl: str) -> None:
    stack = GATv2Stack(6, 8, num_layers=2, impl=impl)
    x = torch.randn(5, 3, 6)
    alone = stack(x[2:3])
    x_other = x.clone()
    x_other[[0, 1, 3, 4]] = torch.randn(4, 3, 6) * 10
    torch.testing.assert_close(stack(x_other)[2:3], alone, atol=1e-5, rtol=1e-5)
    # and the batch does change the other graphs' outputs, so the check above can fail
    assert not torch.allclose(stack(x_other)[0], stack(x)[0])


def test_stack_state_dict_loads_across_impls() -> None:
    dense = GATv2Stack(6, 8, num_layers=3)
    pyg = GATv2Stack(6, 8, num_layers=3, impl="pyg")
    pyg.load_state_dict(dense.state_dict())  # strict: names and shapes must match
    x = torch.randn(4, 3, 6)
    torch.testing.assert_close(dense(x), pyg(x), atol=1e-5, rtol=1e-5)


def test_same_seed_gives_same_init_in_both_impls() -> None:
    torch.manual_seed(3)
    dense = GATv2Stack(6, 8, impl="dense")
    torch.manual_seed(3)
    pyg = GATv2Stack(6, 8, impl="pyg")
    for (name, a), b in zip(dense.state_dict().items(), pyg.state_dict().values()):
        assert torch.equal(a, b), name


@pytest.mark.parametrize("impl", ["dense", "pyg"])
def test_reset_parameters(impl: str) -> None:
    conv = make_gatv2_conv(impl, 6, 5, heads=2)
    before = {k: v.clone() for k, v in conv.state_dict().items()}
    torch.manual_seed(1)
    conv.reset_parameters()
    after = {k: v.clone() for k, v in conv.state_dict().items()}
    for key in ("lin_l.weight", "lin_r.weight", "att", "lin_l.bias"):
        assert not torch.equal(before[key], after[key]), key
    assert torch.count_nonzero(after["bias"]) == 0  # output bias starts at zero, as in PyG
    torch.manual_seed(1)
    conv.reset_parameters()
    for key, value in conv.state_dict().items():
        assert torch.equal(value, after[key]), key


def test_repr_shows_the_configuration() -> None:
    # What matters: the class, the input and output widths (in that order) and the heads; not the spacing.
    for conv, heads in ((DenseGATv2Conv(6, 5, heads=2), 2), (PygGATv2Conv(6, 5), 1)):
        text = repr(conv)
        assert re.fullmatch(rf"{type(conv).__name__}\(\s*6,\s*5\b.*\)", text, re.S), text
        assert re.search(rf"\bheads\s*=\s*{heads}\b", text), text
    stack = repr(GATv2Stack(6, 8, impl="pyg"))
    assert re.search(r"\bimpl\s*=\s*'pyg'", stack) and "PygGATv2Conv" in stack and "DenseGATv2Conv" not in stack


@pytest.mark.parametrize("impl", ["dense", "pyg"])
def test_bad_input_raises_value_error_with_shapes(impl: str) -> None:
    conv = make_gatv2_conv(impl, 6, 5)
    with pytest.raises(ValueError, match=r"\(\*batch, n_nodes, 6\).*\(2, 3, 7\)"):
        conv(torch.randn(2, 3, 7))
    with pytest.raises(ValueError, match=r"at least one node.*\(2, 0, 6\)"):
        conv(torch.randn(2, 0, 6))
    with pytest.raises(ValueError, match=r"got shape \(6,\)"):
        conv(torch.randn(6))


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError, match="impl must be one of"):
        make_gatv2_conv("sparse", 6, 5)
    with pytest.raises(ValueError, match="divisible by heads"):
        GATv2Stack(6, 10, heads=3)
    with pytest.raises(ValueError, match="out_channels must be an int >= 1"):
        DenseGATv2Conv(6, 0)


@pytest.mark.parametrize("heads", [1, 3])
def test_pair_scores_backward_passes_gradcheck(heads: int) -> None:
    # The hand-written backward of the pairwise scores against finite differences (float64).
    from sb3_marl_gnn.nn.gatv2 import _PairScores

    x_l = torch.randn(2, 4, heads, 3, dtype=torch.float64, requires_grad=True)
    x_r = torch.randn(2, 4, heads, 3, dtype=torch.float64, requires_grad=True)
    att = torch.randn(1, heads, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b, c: _PairScores.apply(a, b, c, 0.2), (x_l, x_r, att))


@pytest.mark.parametrize("heads", [1, 2])
def test_dense_equals_pyg_with_zero_slope(heads: int) -> None:
    # negative_slope = 0 (plain ReLU) takes the unfused path; still PyG's maths.
    dense = DenseGATv2Conv(6, 5, heads=heads, negative_slope=0.0)
    pyg = PygGATv2Conv(6, 5, heads=heads, negative_slope=0.0)
    pyg.load_state_dict(dense.state_dict())
    x = torch.randn(3, 4, 6, requires_grad=True)
    torch.testing.assert_close(dense(x), pyg(x), atol=1e-5, rtol=1e-5)
    g_d = torch.autograd.grad(dense(x).square().sum(), [x, *dense.parameters()])
    g_p = torch.autograd.grad(pyg(x).square().sum(), [x, *pyg.parameters()])
    for a, b in zip(g_d, g_p):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
