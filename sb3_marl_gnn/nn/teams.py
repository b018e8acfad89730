r"""Every learning team's copy of one network, run as one network (docs/design.md, "One step for all teams").

Teams of equal shapes have networks of one architecture with their own weights. Run apart, each team's
step is the same few thousand small operations; run together, each layer is one batched operation over
the teams, so the step pays the per-operation cost once instead of once per team.

The team axis is folded into the batch: a stacked forward takes inputs whose leading dimension is
``T * B`` (team 0's ``B`` rows, then team 1's, ...) and parameters with a leading team axis ``T``
(``weight`` ``(T, out, in)`` where a team's is ``(out, in)``). Every layer that holds parameters reads
the team of a row from its block: a linear layer reshapes its input to ``(T, rows, in)`` and runs one
``baddbmm``,

.. math::
    Y_t = X_t W_t^{\top} + b_t, \qquad t = 1..T,

and an elementwise parameter (a bias, a LayerNorm scale, GATv2's attention vector) broadcasts over the
rows of its team. Every other operation of the networks already treats the leading dimension as a batch,
so the networks' code runs unchanged on the folded batch, provided no operation moves rows between the
team blocks (the per-drone variants of the actor loss keep the team outermost for that reason).

:class:`StackedNetwork` keeps one *shell* module per network kind and binds the teams' parameters into it
as ``torch.stack`` of the teams' tensors before each use: autograd carries the gradients back to each
team's own parameters, so the teams' modules, optimisers, ``state_dict`` keys and files stay as they are.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["StackedNetwork", "TeamLayerNorm", "TeamLinear", "same_architecture", "stackable", "supports_stacking",
           "team_add", "team_linear", "team_mul", "teams_of"]

_STACKABLE: set[type] = set()


def stackable(cls: type) -> type:
    """Class decorator: the layer's own parameters may be stacked team parameters (its forward handles
    them). :func:`supports_stacking` accepts a network whose every parameter-holding layer is one of these."""
    _STACKABLE.add(cls)
    return cls


def supports_stacking(module: nn.Module) -> bool:
    """Whether every layer of ``module`` that holds parameters of its own runs with stacked team parameters
    (a layer of another class would mix the teams' rows or fail). A ``ParameterList`` / ``ParameterDict`` holds
    its owner's parameters, so it counts as its owner."""
    modules = dict(module.named_modules())
    for name, sub in modules.items():
        if not any(p is not None for p in sub._parameters.values()):
            continue
        if isinstance(sub, (nn.ParameterList, nn.ParameterDict)):
            sub = modules[name.rpartition(".")[0]]
        if type(sub) not in _STACKABLE:
            return False
    return True


def teams_of(param: Tensor, dims: int) -> int | None:
    """The team count ``T`` of a stacked parameter (one more dimension than its ``dims``), else ``None``."""
    return param.shape[0] if param.dim() == dims + 1 else None


def team_linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.linear`` for one team's ``weight`` ``(out, in)``, or per team for a stacked ``(T, out, in)``.

    Shapes: ``x`` ``(*, in)`` (stacked: the leading rows ``T`` equal blocks, team by team), ``bias``
    ``(out,)`` or ``(T, out)`` -> ``(*, out)``.
    """
    if weight.dim() == 2:
        return F.linear(x, weight, bias)
    n_teams = weight.shape[0]
    rows = x.reshape(n_teams, -1, x.shape[-1])  # (T, rows, in)
    if bias is None:
        out = torch.bmm(rows, weight.transpose(1, 2))
    else:
        out = torch.baddbmm(bias.unsqueeze(1), rows, weight.transpose(1, 2))
    return out.reshape(*x.shape[:-1], weight.shape[1])


def _per_team(op: Any, x: Tensor, param: Tensor, dims: int) -> Tensor:
    """``op(x, param)`` for one team's ``param`` (``dims`` dimensions, broadcast over ``x``'s trailing ones), or per
    team for a stacked ``param`` ``(T, *shape)``, each team's over its block of ``x``'s leading rows."""
    if param.dim() == dims:
        return op(x, param)
    n_teams = param.shape[0]
    blocks = x.reshape(n_teams, -1, *x.shape[1:])  # (T, rows / T, ...)
    return op(blocks, param.reshape(n_teams, *([1] * (blocks.dim() - 1 - dims)), *param.shape[1:])).reshape(x.shape)


def team_add(x: Tensor, param: Tensor, dims: int) -> Tensor:
    """``x + param``, per team for a stacked ``param`` (:func:`_per_team`)."""
    return _per_team(torch.add, x, param, dims)


def team_mul(x: Tensor, param: Tensor, dims: int) -> Tensor:
    """``x * param``, per team for a stacked ``param`` (:func:`_per_team`)."""
    return _per_team(torch.mul, x, param, dims)


@stackable
class TeamLinear(nn.Linear):
    """``nn.Linear`` that also runs with stacked team parameters (:func:`team_linear`); the same module, the
    same ``state_dict`` keys and initialisation."""

    def forward(self, x: Tensor) -> Tensor:
        return team_linear(x, self.weight, self.bias)


@stackable
class TeamLayerNorm(nn.LayerNorm):
    """``nn.LayerNorm`` over the last dimension that also runs with stacked team parameters: the
    normalisation is the same for every row, the scale and shift are each team's."""

    def forward(self, x: Tensor) -> Tensor:
        if self.weight is None or self.weight.dim() == 1:
            return super().forward(x)
        out = F.layer_norm(x, self.normalized_shape, None, None, self.eps)
        return team_add(team_mul(out, self.weight, 1), self.bias, 1) if self.bias is not None else team_mul(
            out, self.weight, 1)


def _slots(module: nn.Module) -> list[tuple[nn.Module, str, str]]:
    """``(submodule, attribute, qualified name)`` of every parameter of ``module``, shared ones once."""
    seen: dict[int, str] = {}
    slots = []
    for prefix, sub in module.named_modules(remove_duplicate=False):
        for name, param in sub._parameters.items():
            if param is None:
                continue
            qualified = f"{prefix}.{name}" if prefix else name
            slots.append((sub, name, seen.setdefault(id(param), qualified)))
    return slots


def same_architecture(modules: Sequence[nn.Module]) -> bool:
    """Whether ``modules`` are of one class tree with parameters of the same names and shapes (what a
    :class:`StackedNetwork` needs)."""
    first = modules[0]
    shape = [(name, type(sub), tuple(p.shape)) for name, sub in first.named_modules()
             for p in sub._parameters.values() if p is not None]
    for other in modules[1:]:
        if [(name, type(sub), tuple(p.shape)) for name, sub in other.named_modules()
                for p in sub._parameters.values() if p is not None] != shape:
            return False
    return True


class StackedNetwork:
    """The teams' modules of one network kind (the same architecture), run as one (module docstring).

    Args:
        modules: each team's module, in team order; every parameter-holding layer must support stacked
            parameters (:class:`TeamLinear`, :class:`TeamLayerNorm`, the library's GATv2 and GMT layers).

    ``bind(grad)`` returns the shell with the teams' parameters stacked into it: with ``grad`` the stacks
    are differentiable (the gradient reaches each team's parameters), without it they are detached (a
    target network, or a critic the actor loss must not train). Bind again after an optimiser step: a
    stack is a copy.
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        if not modules:
            raise ValueError("a stacked network needs at least one team's module")
        if not same_architecture(modules):
            raise ValueError("the teams' networks differ in architecture or parameter shapes; they cannot "
                             "be stacked (train them one team at a time)")
        self.modules = list(modules)
        self.shell = copy.deepcopy(modules[0])
        self.shell.requires_grad_(False)
        slots = _slots(self.shell)
        params = [dict(m.named_parameters(remove_duplicate=False)) for m in modules]
        self._slots = [(sub, name) for sub, name, _ in slots]
        names = [qualified for _, _, qualified in slots]
        unique = list(dict.fromkeys(names))
        self._sources = [[p[name] for p in params] for name in unique]  # per unique parameter: the teams'
        self._index = [unique.index(name) for name in names]

    @property
    def n_teams(self) -> int:
        return len(self.modules)

    # Copied or pickled (a deep copy of a model that holds its stacks) as the teams' modules alone: the shell's
    # bound stacks are not graph leaves, which torch refuses to copy; a new shell is built from the copies.
    def __getstate__(self) -> dict[str, list[nn.Module]]:
        return {"modules": self.modules}

    def __setstate__(self, state: dict[str, list[nn.Module]]) -> None:
        self.__init__(state["modules"])

    def bind(self, grad: bool = True, dtype: torch.dtype | None = None) -> nn.Module:
        """The shell with the teams' current parameters stacked in (see the class docstring), cast to
        ``dtype`` if given: low-precision weights whose gradients reach the float32 parameters as float32
        (the parameters stay the master copies the optimisers update)."""
        with contextlib.nullcontext() if grad else torch.no_grad():
            stacks = [torch.stack(tensors) for tensors in self._sources]
            if dtype is not None:
                stacks = [stack.to(dtype) for stack in stacks]
        for (sub, name), index in zip(self._slots, self._index):
            # Written into the dict directly: a stack is not an nn.Parameter (it is not a leaf), and
            # attribute access reads _parameters, so every layer sees it as its weight.
            sub._parameters[name] = stacks[index]
        return self.shell
