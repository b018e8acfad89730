"""Safe save / load of MAPPO models, and the value-normalisation state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3.common.utils import LinearSchedule

from sb3_marl_gnn import MADDPG, make_defence_vec_env
from sb3_marl_gnn.mappo import MAPPO, ValueNorm

from .mappo_utils import small_model


@pytest.mark.parametrize("policy", ["GnnCriticPolicy", "MlpCriticPolicy"])
@pytest.mark.parametrize("share", [True, False])
def test_save_load_predict_and_continue(tmp_path, policy, share):
    model, env = small_model(policy, n_blue=2, n_red=2, share_parameters=share,
                             clip_range=LinearSchedule(0.3, 0.1, 1.0), ent_coef=0.02)
    model.learn(2 * 8 * env.num_envs)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = MAPPO.load(path, env=env)
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs)[0], loaded.predict(obs)[0])
    assert loaded.num_timesteps == model.num_timesteps and loaded.ent_coef == 0.02
    assert loaded.clip_range(0.5) == pytest.approx(model.clip_range(0.5)) == pytest.approx(0.2)
    for team in ("blue", "red"):
        a, b = model.policy.teams[team].value_norm, loaded.policy.teams[team].value_norm
        assert float(a.debiasing_term) > 0
        for name in ("running_mean", "running_mean_sq", "debiasing_term"):
            torch.testing.assert_close(getattr(a, name), getattr(b, name))
        with torch.no_grad():
            x = torch.as_tensor(model.rollout_buffer.observations[0][:, model.rollout_buffer.team_slices[team]])
            torch.testing.assert_close(model.policy.teams[team].value_raw(x), loaded.policy.teams[team].value_raw(x))
    a, b = model.policy.optimizer.state_dict()["state"], loaded.policy.optimizer.state_dict()["state"]
    assert a.keys() == b.keys()
    torch.testing.assert_close(a[0]["exp_avg"], b[0]["exp_avg"])
    start = loaded.num_timesteps
    loaded.learn(8 * env.num_envs, reset_num_timesteps=False)
    assert loaded.num_timesteps == start + 8 * env.num_envs
    no_env = MAPPO.load(path)  # acting needs no env
    np.testing.assert_array_equal(no_env.predict(obs)[0], model.predict(obs)[0])


def test_load_refuses_other_algorithms_and_other_teams(tmp_path):
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1)
    MADDPG("MlpCriticPolicy", env, policy_kwargs={"net_arch": [8], "critic_kwargs": {
        "hidden": 8, "action_hidden": 8, "head_hidden": 8}}).save(tmp_path / "maddpg")
    with pytest.raises(ValueError, match="load it with MADDPG.load"):
        MAPPO.load(tmp_path / "maddpg.zip")
    model, _ = small_model()
    model.save(tmp_path / "mappo")
    with pytest.raises(ValueError, match="trained with teams"):
        MAPPO.load(tmp_path / "mappo.zip", env=make_defence_vec_env(n_envs=2, n_blue=2, n_red=1))


def test_value_norm_statistics_and_round_trip():
    norm = ValueNorm(beta=0.0)  # beta 0: the statistics of the last batch
    x = torch.tensor([1.0, 3.0, 5.0, 7.0])
    mean, std = norm.mean_std()
    assert float(mean) == 0.0 and float(std) == 1.0  # identity before any update
    norm.update(x)
    mean, std = norm.mean_std()
    assert float(mean) == pytest.approx(4.0) and float(std) == pytest.approx(float(x.std(unbiased=False)))
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x)
    slow = ValueNorm(beta=0.9)
    for batch in (torch.full((3,), 2.0), torch.full((3,), 4.0)):
        slow.update(batch)
    # debiased EMA: (0.1 * 0.9 * 2 + 0.1 * 4) / (1 - 0.81)
    assert float(slow.mean_std()[0]) == pytest.approx((0.09 * 2 + 0.1 * 4) / 0.19)
    copy = ValueNorm(beta=0.9)
    copy.load_state_dict(slow.state_dict())
    torch.testing.assert_close(copy.normalize(x), slow.normalize(x))


def test_value_norm_state_that_does_not_fit_raises():
    model, env = small_model()
    params = model.get_parameters()
    missing = {k: v for k, v in params["policy"].items() if "value_norm" not in k}
    with pytest.raises(ValueError, match="normalize_value=False"):
        model.set_parameters({"policy": missing, "policy.optimizer": params["policy.optimizer"]})
    bad = dict(params["policy"])
    bad["teams.blue.value_norm.running_mean"] = torch.zeros(3)
    with pytest.raises(ValueError, match="must be one finite number"):
        model.set_parameters({"policy": bad, "policy.optimizer": params["policy.optimizer"]})
    # a model without value normalisation refuses weights that carry a value-normalisation state
    plain, _ = small_model(normalize_value=False)
    assert plain.policy.teams["blue"].value_norm is None
    with pytest.raises(ValueError, match="do not fit"):
        plain.set_parameters({"policy": params["policy"]}, exact_match=False)
