"""Shared fixtures for the graph-layer and critic tests: small sizes, so the suite stays fast.

Exposed as fixtures (not importable constants) because ``tests/`` has no packages, so a plain
``from conftest import ...`` could pick up another folder's conftest.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


@pytest.fixture
def small_gnn() -> dict[str, int]:
    """Graph-critic widths small enough for a quick CPU run, still multi-head in the pooling."""
    return dict(gnn_hidden=16, gnn_layers=2, pool_hidden=16, pool_heads=4, head_hidden=16)


@pytest.fixture
def small_q(small_gnn: dict[str, int]) -> dict[str, int]:
    """``small_gnn`` plus a small action-MLP width, for Q critics."""
    return dict(small_gnn, action_hidden=8)


@pytest.fixture
def game_obs_dim() -> Callable[[int], int]:
    """Observation size of the defence game for n-v-n: time, landmarks, self, mates, opponents."""
    return lambda n: 1 + 6 + 6 * (n - 1) + 6 * n
