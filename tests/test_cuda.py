"""``device="cuda"`` for every algorithm: learn, predict, save and load on a GPU.

Skipped where no GPU is present; the CPU run of the same tests is ``tests/test_run.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from algo_cases import case_params, policy_params

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine")


@case_params
@policy_params
def test_learn_predict_save_load_on_cuda(tmp_path, case, policy):
    model, env = case.model(policy, device="cuda")
    model.learn(2 * case.round_steps * env.num_envs)
    params = next(model.policy.parameters())
    assert params.device.type == "cuda"
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert isinstance(actions, np.ndarray) and actions.shape == (env.num_envs, 3)
    model.save(tmp_path / "m")
    loaded = case.cls.load(tmp_path / "m", env=env, device="cuda")
    assert next(loaded.policy.parameters()).device.type == "cuda"
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, atol=1e-5)
    on_cpu = case.cls.load(tmp_path / "m", env=env, device="cpu")
    np.testing.assert_allclose(on_cpu.predict(obs, deterministic=True)[0], actions, atol=1e-4)


@case_params
@policy_params
def test_the_batched_step_of_both_teams_is_the_cuda_default_and_trains_as_the_per_team_step(case, policy):
    """On a GPU ``batch_teams=None`` stacks the teams (docs/design.md, "One step for all teams"); one training
    call from the same state gives the per-team step's parameters to float32 rounding."""
    import copy

    model, env = case.model(policy, n_blue=2, n_red=2, learning_teams=("blue", "red"), device="cuda")
    model.learn(2 * case.round_steps * env.num_envs)
    assert model._team_stacks() is not None
    per_team = copy.deepcopy(model)
    per_team.batch_teams = False
    for m in (model, per_team):
        torch.manual_seed(1)
        np.random.seed(1)
        if hasattr(m, "replay_buffer"):
            m.train(gradient_steps=2, batch_size=m.batch_size)
        else:
            m.train()
    a, b = model.policy.state_dict(), per_team.policy.state_dict()
    for name in a:
        if a[name].is_floating_point() and a[name].numel():
            scale = max(float(b[name].abs().max()), 1e-2)
            assert float((a[name] - b[name]).abs().max()) <= 1e-3 * scale, name  # float32: see test_team_step
