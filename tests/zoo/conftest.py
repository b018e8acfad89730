"""Zoo tests: single-threaded, small networks and short games so each run takes seconds."""

from __future__ import annotations

import pytest
import torch

#: -params items that shrink the networks and the warm-up (the configs' other values stay).
SMALL_PARAMS = [
    'policy_kwargs:dict(net_arch=[16], critic_kwargs=dict(gnn_hidden=8, pool_hidden=8, action_hidden=8, '
    'head_hidden=8))',
    "learning_starts:64", "batch_size:16",
]
#: Common fast train flags: few timesteps, 10-step games, tiny evaluations.
FAST_TRAIN = ["--env-kwargs", "max_cycles:10", "--eval-episodes", "8", "--n-eval-envs", "4",
              "--table-episodes", "0", "--verbose", "0", "--no-plot"]


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)

