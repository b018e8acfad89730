"""MAPPO learns without errors in every set-up, and behaves as SB3 users expect."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from sb3_marl_gnn import MADDPG, evaluate_teams, make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0
from sb3_marl_gnn.envs.heuristics import scripted_red
from sb3_marl_gnn.mappo import MAPPO

from .mappo_utils import small_model


@pytest.mark.parametrize("policy", ["GnnCriticPolicy", "MlpCriticPolicy"])
@pytest.mark.parametrize("share", [True, False])
@pytest.mark.parametrize("n_blue,n_red,teams", [(1, 1, ("blue", "red")), (3, 3, ("blue", "red")),
                                                (2, 3, ("red",)), (2, 2, ("blue",))])
def test_learn_updates_every_learning_team(policy, share, n_blue, n_red, teams):
    model, env = small_model(policy, n_blue=n_blue, n_red=n_red, share_parameters=share, learning_teams=teams)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(2 * 8 * env.num_envs)
    assert model.num_timesteps == 2 * 8 * env.num_envs
    keys = ("policy_gradient_loss", "value_loss", "entropy_loss", "approx_kl", "clip_fraction", "explained_variance")
    assert set(model._last_losses) == {f"{t}/{k}" for t in teams for k in keys}
    assert all(np.isfinite(v) for v in model._last_losses.values())
    after = model.policy.state_dict()
    assert set(model.policy.teams) == set(teams)
    for team in teams:
        for part in ("actors", "critic"):
            prefix = f"teams.{team}.{part}."
            changed = [k for k in after if k.startswith(prefix) and not torch.equal(before[k], after[k])]
            assert changed, f"{team}'s {part} were not updated"
        assert float(model.policy.teams[team].value_norm.debiasing_term) > 0  # value statistics were updated
        actors = model.policy.teams[team].actors
        assert actors.n_actors == (1 if share else {"blue": n_blue, "red": n_red}[team])


def test_frozen_team_is_driven_by_heuristic():
    model, env = small_model(learning_teams=("blue",), n_blue=2, n_red=2)
    obs = env.reset()
    actions, _ = model.predict(obs)
    red_rows = env.team_layout.rows["red"].reshape(-1)
    np.testing.assert_allclose(actions[red_rows], scripted_red(obs[red_rows], env.config), atol=1e-6)
    # ... and during rollouts: the actions the env receives for red are the scripted ones
    seen = {}

    class Spy(BaseCallback):
        def _on_step(self) -> bool:
            seen.setdefault("pairs", []).append((self.locals["raw"].copy(), self.locals["env_actions"].copy()))
            return True

    model.learn(8 * env.num_envs, callback=Spy())
    raw, acts = seen["pairs"][3]
    np.testing.assert_allclose(acts[red_rows], scripted_red(raw[red_rows], env.config), atol=1e-6)
    assert np.abs(acts).max() <= 1.0


def test_opponent_saved_mappo_or_maddpg_model(tmp_path):
    red_mappo, env = small_model(learning_teams=("red",))
    red_mappo.learn(8 * env.num_envs)
    red_mappo.save(tmp_path / "red_mappo")
    env2 = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0, max_cycles=10)
    red_maddpg = MADDPG("MlpCriticPolicy", env2, learning_teams=("red",), learning_starts=0,
                        policy_kwargs={"net_arch": [16], "critic_kwargs": {"hidden": 8, "action_hidden": 8,
                                                                           "head_hidden": 8}})
    red_maddpg.save(tmp_path / "red_maddpg")
    obs = env.reset()
    red_rows = env.team_layout.rows["red"].reshape(-1)
    for path, trained in ((tmp_path / "red_mappo.zip", red_mappo), (tmp_path / "red_maddpg.zip", red_maddpg)):
        model, _ = small_model(learning_teams=("blue",), opponent=str(path))
        np.testing.assert_allclose(model.predict(obs)[0][red_rows], trained.predict(obs)[0][red_rows], atol=1e-6)
        by_object, _ = small_model(learning_teams=("blue",), opponent=trained)
        np.testing.assert_allclose(by_object.predict(obs)[0][red_rows], trained.predict(obs)[0][red_rows], atol=1e-6)
    # MAPPO's policy offers the driver interface, so a MAPPO model can drive MADDPG's opponent team
    blue_maddpg = MADDPG("MlpCriticPolicy", env2, learning_teams=("blue",), opponent=red_mappo,
                         policy_kwargs={"net_arch": [16], "critic_kwargs": {"hidden": 8, "action_hidden": 8,
                                                                            "head_hidden": 8}})
    np.testing.assert_allclose(blue_maddpg.predict(obs)[0][red_rows], red_mappo.predict(obs)[0][red_rows], atol=1e-6)
    with pytest.raises(ValueError, match="neither 'heuristic', 'passive' nor an existing model file"):
        small_model(learning_teams=("blue",), opponent=str(tmp_path / "nothing.zip"))


def test_same_seed_same_actions_and_losses():
    def run():
        model, env = small_model(n_blue=2, n_red=2, seed=3, share_parameters=False)
        model.learn(2 * 8 * env.num_envs)
        return model.predict(env.reset())[0], dict(model._last_losses)

    (a1, l1), (a2, l2) = run(), run()
    np.testing.assert_array_equal(a1, a2)
    assert l1 == l2


def test_predict_pettingzoo_dict_rows_and_stochastic():
    model, env = small_model(n_blue=2, n_red=1, share_parameters=False)
    pe = defence_v0.parallel_env(n_blue=2, n_red=1, max_cycles=10)
    obs, _ = pe.reset(seed=0)
    actions, state = model.predict(obs)
    assert state is None and set(actions) == set(pe.possible_agents)
    rows = np.stack([obs[a] for a in pe.possible_agents])
    np.testing.assert_allclose(np.stack([actions[a] for a in pe.possible_agents]), model.predict(rows)[0])
    # deterministic actions are the clipped means; stochastic ones differ and stay inside the box
    mean = model.policy.teams["blue"].actors.mean(torch.as_tensor(rows[None, :2])).detach().numpy()[0]
    np.testing.assert_allclose(model.predict(rows)[0][:2], np.clip(mean, -1, 1), atol=1e-6)
    noisy = model.predict(rows, deterministic=False)[0]
    assert not np.allclose(noisy, model.predict(rows)[0]) and np.abs(noisy).max() <= 1.0
    # per-drone actors on single rows (arbitrary drone indices) agree with whole-team rows
    team_rows = torch.as_tensor(rows[:2])
    np.testing.assert_allclose(
        model.policy.team_actions("blue", team_rows[[1]], torch.tensor([1])).numpy(),
        model.predict(rows)[0][[1]], atol=1e-6)
    with pytest.raises(ValueError, match="missing"):
        model.predict({"blue_0": obs["blue_0"]})
    with pytest.raises(ValueError, match="VecEnv rows of shape"):
        model.predict(rows[:2])


def test_callbacks_logger_and_team_statistics(tmp_path):
    model, env = small_model(learning_teams=("blue",), max_cycles=5)
    calls = {"step": 0, "rollout_end": 0}

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            calls["step"] += 1
            return True

        def _on_rollout_end(self) -> None:
            calls["rollout_end"] += 1

    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(3 * 8 * env.num_envs, callback=Count(), progress_bar=True)
    assert calls == {"step": 24, "rollout_end": 3}
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("train/blue/clip_fraction", "train/blue/explained_variance", "train/blue/value_loss",
                "blue/win_rate", "blue/exit_rate", "red/win_rate"):
        assert key in header
    stats = model.team_statistics()
    # 5-step games, 2 copies, 24 steps: at least 8 finished games per team, outcomes zero-sum per game
    assert stats["blue"]["episodes"] >= 8
    assert stats["blue"]["win_rate"] + stats["red"]["win_rate"] <= 1.0 + 1e-9


def test_callback_can_stop_training():
    model, env = small_model()

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 3

    model.learn(10 * 8 * env.num_envs, callback=Stop())
    assert model.num_timesteps == 3 * env.num_envs


def test_evaluate_teams_with_model_equals_per_team_specs():
    model, env = small_model(learning_teams=("blue",))
    model.learn(8 * env.num_envs)
    eval_env = make_defence_vec_env(n_envs=4, n_blue=1, n_red=1, seed=7, max_cycles=10)
    a = evaluate_teams(model, eval_env, n_episodes=12)
    eval_env = make_defence_vec_env(n_envs=4, n_blue=1, n_red=1, seed=7, max_cycles=10)
    b = evaluate_teams({"blue": model, "red": "heuristic"}, eval_env, n_episodes=12)
    assert a == b and a["blue"]["episodes"] == 12


def test_truncated_episode_bootstraps_with_terminal_value():
    model, env = small_model(n_blue=1, n_red=1, n_envs=2)
    obs = env.reset()
    terminal = obs + 0.25
    infos = [{} for _ in range(env.num_envs)]
    for row in (2, 3):  # copy 1 hit a time limit
        infos[row] = {"TimeLimit.truncated": True, "terminal_observation": terminal[row]}
    out = model._truncation_values(obs, np.array([False, True]), infos)
    with torch.no_grad():
        expected = model.policy.predict_values(torch.as_tensor(terminal[2:4][None])).numpy()[0]
    np.testing.assert_allclose(out[1], model.gamma * expected, rtol=1e-6)
    np.testing.assert_array_equal(out[0], 0.0)
    infos[2]["TimeLimit.truncated"] = False  # a real termination is not bootstrapped
    assert model._truncation_values(obs, np.array([False, True]), infos) is None


class _DiscreteActions(VecEnvWrapper):
    def __init__(self, venv):
        super().__init__(venv, action_space=spaces.Discrete(3))
        self.team_layout = venv.team_layout

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        return self.venv.step_wait()


def test_bad_input_raises_value_error_with_fix():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0)
    with pytest.raises(ValueError, match="team_layout"):
        MAPPO("GnnCriticPolicy", DummyVecEnv([lambda: __import__("gymnasium").make("Pendulum-v1")]))
    with pytest.raises(ValueError, match="Box action space"):
        MAPPO("GnnCriticPolicy", _DiscreteActions(env))
    with pytest.raises(ValueError, match=r"n_steps \* n_copies = 8 \* 2 = 16 .*smaller than one minibatch"):
        MAPPO("GnnCriticPolicy", env, n_steps=8, batch_size=32)
    with pytest.raises(ValueError, match="unknown policy"):
        MAPPO("MlpPolicy", env)
    with pytest.raises(ValueError, match="learning_teams"):
        MAPPO("GnnCriticPolicy", env, learning_teams=("green",))
    with pytest.raises(ValueError, match="value_loss"):
        MAPPO("GnnCriticPolicy", env, value_loss="l1")
    model, _ = small_model()
    with pytest.raises(ValueError, match="teams"):
        model.set_env(make_defence_vec_env(n_envs=2, n_blue=2, n_red=1))
    goal_env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, goal_conditioned=True)
    with pytest.raises(ValueError, match="flat Box observations"):
        MAPPO("GnnCriticPolicy", goal_env)


def test_set_env_with_other_copies_rebuilds_the_buffer():
    model, env = small_model(n_envs=2)
    bigger = make_defence_vec_env(n_envs=5, n_blue=1, n_red=1, seed=1, max_cycles=10)
    model.set_env(bigger)
    assert model.rollout_buffer.n_copies == 5
    model.learn(8 * bigger.num_envs)
    assert model.num_timesteps == 8 * bigger.num_envs
