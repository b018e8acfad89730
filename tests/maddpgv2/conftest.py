"""MADDPGv2 tests run single-threaded, as a user's laptop run would."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
