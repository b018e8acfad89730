"""MADDPG learns without errors in every set-up, and behaves as SB3 users expect."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from maddpg_utils import small_model
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_marl_gnn import MADDPG, evaluate_teams, make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0
from sb3_marl_gnn.envs.heuristics import scripted_blue


@pytest.mark.parametrize("policy", ["GnnCriticPolicy", "MlpCriticPolicy"])
@pytest.mark.parametrize("share", [True, False])
@pytest.mark.parametrize("n_blue,n_red,teams", [(1, 1, ("blue", "red")), (3, 3, ("blue", "red")),
                                                (2, 5, ("red",)), (3, 3, ("blue",))])
def test_learn_runs_with_finite_losses(policy, share, n_blue, n_red, teams):
    model, env = small_model(policy, n_blue=n_blue, n_red=n_red, share_parameters=share, learning_teams=teams)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(12 * env.num_envs)
    assert model.num_timesteps == 12 * env.num_envs
    assert set(model._last_losses) == {f"{t}/{k}" for t in teams for k in ("critic_loss", "actor_loss")}
    assert all(np.isfinite(v) for v in model._last_losses.values())
    after = model.policy.state_dict()
    for team in teams:
        changed = [k for k in after if k.startswith(f"teams.{team}.actors.") and not torch.equal(before[k], after[k])]
        assert changed, f"{team}'s actors were not updated"
    n_actors = 1 if share else {"blue": n_blue, "red": n_red}[teams[0]]
    assert len(model.policy.teams[teams[0]].actors.actors) == n_actors
    assert set(model.policy.teams) == set(teams)


def test_frozen_team_is_driven_by_heuristic():
    model, env = small_model(learning_teams=("blue",))
    obs = env.reset()
    actions, _ = model.predict(obs)
    from sb3_marl_gnn.envs.heuristics import scripted_red

    red_rows = env.team_layout.rows["red"].reshape(-1)
    np.testing.assert_allclose(actions[red_rows], scripted_red(obs[red_rows], env.config), atol=1e-6)


def test_frozen_team_driven_by_saved_model(tmp_path):
    trained, env = small_model(learning_teams=("red",))
    trained.learn(8 * env.num_envs)
    trained.save(tmp_path / "red_model")
    model, env = small_model(learning_teams=("blue",), opponent=str(tmp_path / "red_model.zip"))
    obs = env.reset()
    red_rows = env.team_layout.rows["red"].reshape(-1)
    expected = trained.predict(obs, deterministic=True)[0][red_rows]
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0][red_rows], expected, atol=1e-6)
    model2, _ = small_model(learning_teams=("blue",), opponent=trained)
    np.testing.assert_allclose(model2.predict(obs, deterministic=True)[0][red_rows], expected, atol=1e-6)
    model.learn(6 * env.num_envs)


def test_same_seed_same_actions_and_losses():
    def run():
        model, env = small_model(n_blue=2, n_red=2, seed=3)
        model.learn(10 * env.num_envs)
        return model.predict(env.reset(), deterministic=True)[0], dict(model._last_losses)

    (a1, l1), (a2, l2) = run(), run()
    np.testing.assert_array_equal(a1, a2)
    assert l1 == l2


def test_predict_pettingzoo_dict_and_rows():
    model, env = small_model(n_blue=2, n_red=1)
    pe = defence_v0.parallel_env(n_blue=2, n_red=1, max_cycles=10)
    obs, _ = pe.reset(seed=0)
    actions, state = model.predict(obs, deterministic=True)
    assert state is None and set(actions) == set(pe.possible_agents)
    rows = np.stack([obs[a] for a in pe.possible_agents])
    np.testing.assert_allclose(np.stack([actions[a] for a in pe.possible_agents]),
                               model.predict(rows, deterministic=True)[0])
    pe.step(actions)
    with pytest.raises(ValueError, match="rows of shape"):
        model.predict(rows[0])
    noisy = model.predict(rows)[0]  # SB3's default deterministic=False: exploration noise
    assert not np.allclose(noisy, model.predict(rows, deterministic=True)[0]) and np.all(np.abs(noisy) <= 1)


def test_callbacks_logger_progress_bar(tmp_path):
    model, env = small_model(n_blue=1, n_red=1, verbose=0)
    model.set_logger(configure(str(tmp_path / "log"), ["csv", "tensorboard"]))
    calls = []

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            calls.append(self.num_timesteps)
            return True

    eval_env = make_defence_vec_env(n_envs=1, n_blue=1, n_red=1, seed=9, max_cycles=10)
    callbacks = [Count(), CheckpointCallback(save_freq=10, save_path=str(tmp_path / "ckpt")),
                 EvalCallback(eval_env, n_eval_episodes=2, eval_freq=10, verbose=0)]
    model.learn(40 * env.num_envs, callback=callbacks, progress_bar=True, log_interval=1)
    assert len(calls) == 40
    assert list((tmp_path / "ckpt").glob("*.zip"))
    header = (tmp_path / "log" / "progress.csv").read_text().splitlines()[0]
    assert "blue/win_rate" in header and "train/red/critic_loss" in header
    assert list((tmp_path / "log").glob("events.out.tfevents*"))


def test_get_set_parameters_and_set_env():
    model, env = small_model()
    other, _ = small_model(seed=5)
    obs = env.reset()
    assert not np.allclose(model.predict(obs, deterministic=True)[0], other.predict(obs, deterministic=True)[0])
    other.set_parameters(model.get_parameters())
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], other.predict(obs, deterministic=True)[0])
    model.set_env(make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, max_cycles=10))
    with pytest.raises(ValueError, match="teams"):
        model.set_env(make_defence_vec_env(n_envs=2, n_blue=2, n_red=1, max_cycles=10))


def test_bad_input_errors():
    env = make_defence_vec_env(n_envs=1, n_blue=1, n_red=1)
    with pytest.raises(ValueError, match="offers"):
        MADDPG("CnnPolicy", env)
    with pytest.raises(ValueError, match="do not exist"):
        MADDPG("GnnCriticPolicy", env, learning_teams=("green",))
    with pytest.raises(ValueError, match="make_defence_vec_env"):
        MADDPG("GnnCriticPolicy", DummyVecEnv([lambda: __import__("gymnasium").make("Pendulum-v1")]))
    with pytest.raises(ValueError, match="opponent"):
        MADDPG("GnnCriticPolicy", env, learning_teams=("blue",), opponent="nobody")
    with pytest.raises(ValueError, match="batch_size"):
        MADDPG("GnnCriticPolicy", env, batch_size=0)


def test_evaluate_teams_scripted_and_model():
    env = make_defence_vec_env(n_envs=10, n_blue=1, n_red=1, seed=0)
    res = evaluate_teams({"blue": "heuristic", "red": "heuristic"}, env, n_episodes=100)
    assert res["blue"]["episodes"] == 100
    assert res["blue"]["win_rate"] > 0.8 and res["red"]["win_rate"] < 0.2
    assert res["blue"]["win_rate"] + res["red"]["win_rate"] + res["blue"]["exit_rate"] + res["red"]["exit_rate"] \
        == pytest.approx(1.0)
    assert 0 < res["blue"]["win_rate_se"] < 0.05
    passive = evaluate_teams({"blue": "passive", "red": "heuristic"}, env, n_episodes=100)
    assert passive["red"]["win_rate"] > res["red"]["win_rate"]
    model, _ = small_model(n_envs=10, n_blue=1, n_red=1, learning_teams=("blue",))
    res = evaluate_teams(model, env, n_episodes=20)
    assert res["red"]["episodes"] == 20
    with pytest.raises(ValueError, match="team_layout"):
        evaluate_teams(model, DummyVecEnv([lambda: __import__("gymnasium").make("Pendulum-v1")]))


def test_predict_on_other_env_sizes_keeps_training_layout():
    model, env = small_model(n_envs=2, learning_teams=("blue",))
    evaluate_teams(model, make_defence_vec_env(n_envs=5, n_blue=1, n_red=1, max_cycles=10), n_episodes=5)
    model.learn(8 * env.num_envs)  # would index rows of the 5-copy layout if predict had replaced it
    assert model.num_timesteps == 8 * env.num_envs


def test_passive_opponent():
    model, env = small_model(learning_teams=("red",), opponent="passive")
    obs = env.reset()
    blue_rows = env.team_layout.rows["blue"].reshape(-1)
    actions = model.predict(obs, deterministic=True)[0][blue_rows]
    assert (actions[:, :2] == 0).all() and (actions[:, 2] == -1).all()


def test_custom_opponent_object_drives_its_team(tmp_path):
    class LeadingBlue:  # the docs' example: any object with act(obs, drone)
        def __init__(self):
            self.calls = 0

        def act(self, obs, drone):
            self.calls += 1
            return scripted_blue(obs, env.config, lead_steps=3.0)

    opponent = LeadingBlue()
    model, env = small_model(learning_teams=("red",), opponent=opponent)
    obs = env.reset()
    blue_rows = env.team_layout.rows["blue"].reshape(-1)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0][blue_rows],
                                  scripted_blue(obs[blue_rows], env.config, lead_steps=3.0))
    model.learn(8 * env.num_envs)
    assert opponent.calls > 8
    model.save(tmp_path / "m")  # the object is not stored, so load asks for the opponent again
    loaded = type(model).load(tmp_path / "m", env=env, opponent=opponent)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0][blue_rows],
                                  model.predict(obs, deterministic=True)[0][blue_rows])
