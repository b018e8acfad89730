"""The optimiser's bookkeeping of a training step in few passes: gradient clipping and Polyak updates over
all of a network's tensors at once (``torch._foreach_*``), and the logged values read back from the device
in one sync.

Each gives the same numbers as SB3's per-tensor loops (``clip_grad_norm_`` without ``foreach``,
``polyak_update``): the same operations in the same order, on lists instead of one tensor at a time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import torch as th

__all__ = ["clip_grad_norms", "clip_grad_norms_grouped", "means_in_one_sync", "polyak_update_all"]


def clip_grad_norms(parameters: Iterable[th.Tensor], max_norm: float) -> th.Tensor:
    """Clip the gradients of ``parameters`` to a total 2-norm of ``max_norm`` (``clip_grad_norm_`` with
    ``foreach=True``: one ``_foreach_norm`` and one ``_foreach_mul_`` instead of a loop per tensor).

    Returns:
        The total norm before clipping (a 0-dim tensor; reading it is the caller's sync).
    """
    return th.nn.utils.clip_grad_norm_(list(parameters), max_norm, foreach=True)


def clip_grad_norms_grouped(groups: Sequence[Iterable[th.Tensor]], max_norm: float) -> list[th.Tensor]:
    """:func:`clip_grad_norms` of each group of parameters (each network to its own total norm), with one
    ``_foreach_norm`` for every group's gradients.

    The same operations per group as ``clip_grad_norm_(foreach=True)`` (the per-tensor norms, their norm,
    the clamped factor, one ``_foreach_mul_``), so each group's gradients come out bit for bit the same.

    Returns:
        Each group's total norm before clipping (0-dim tensors; reading them is the caller's sync).
    """
    with_grad = [[p for p in group if p.grad is not None] for group in groups]
    grads = [p.grad for group in with_grad for p in group]
    norms = list(th._foreach_norm(grads, 2.0)) if grads else []
    totals, start = [], 0
    for group in with_grad:
        if not group:
            totals.append(th.tensor(0.0))
            continue
        own = norms[start:start + len(group)]
        start += len(group)
        total = th.linalg.vector_norm(th.stack(own), 2.0)
        th._foreach_mul_([p.grad for p in group], th.clamp(max_norm / (total + 1e-6), max=1.0))
        totals.append(total)
    return totals


def polyak_update_all(pairs: Iterable[tuple[Iterable[th.Tensor], Iterable[th.Tensor]]], tau: float) -> None:
    """``target <- (1 - tau) * target + tau * param`` for every (network, target network) pair at once.

    SB3's ``polyak_update`` order per tensor (scale the target, then add the scaled parameter) on all
    tensors together: two ``_foreach`` calls in total, the same values bit for bit.

    Args:
        pairs: ``(params, target_params)`` of each network (as ``net.parameters(), target.parameters()``).
        tau: the soft update coefficient.

    Raises:
        ValueError: if a network and its target differ in their number of tensors.
    """
    params: list[th.Tensor] = []
    targets: list[th.Tensor] = []
    for net, target in pairs:
        net, target = list(net), list(target)
        if len(net) != len(target):
            raise ValueError(f"a network has {len(net)} parameter tensors and its target {len(target)}")
        params += net
        targets += target
    if not params:
        return
    with th.no_grad():
        th._foreach_mul_(targets, 1 - tau)
        th._foreach_add_(targets, params, alpha=tau)


def means_in_one_sync(groups: dict[Any, list[Any]], skip_nan: set[Any] = frozenset()) -> dict[Any, float]:
    """The mean of each group of logged values (0-dim tensors or floats), read from the device at once.

    Args:
        groups: ``{key: values}``; a key whose list is empty is left out.
        skip_nan: the first items of tuple keys (or keys) whose groups average over their non-NaN values
            (a step that did not measure the value logs NaN) and are left out when all are NaN. Other
            groups take the plain mean (a NaN loss shows as NaN).

    Returns:
        ``{key: mean}`` as Python floats, in the order of ``groups``.
    """
    keys = [k for k, values in groups.items() if values]
    if not keys:
        return {}
    means = []
    for key in keys:
        values = th.stack([v.detach().double() if isinstance(v, th.Tensor) else th.tensor(float(v), dtype=th.float64)
                           for v in groups[key]])
        kind = key[0] if isinstance(key, tuple) else key
        means.append(values.nanmean() if kind in skip_nan else values.mean())
    out = {}
    for key, value in zip(keys, th.stack(means).tolist()):  # the one sync
        kind = key[0] if isinstance(key, tuple) else key
        if kind in skip_nan and math.isnan(value):
            continue
        out[key] = value
    return out
