"""Goal-conditioned mode (for MADDPGv2): Dict observations, goal-driven episode ends, compute_reward."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0


def test_dict_observations_and_default_true_goals():
    env = defence_v0.parallel_env(n_blue=2, n_red=2, goal_conditioned=True)
    parallel_api_test(env, num_cycles=40)
    obs, _ = env.reset(seed=0)
    assert set(obs["blue_0"]) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["blue_0"]["desired_goal"][0] == 30.0
    assert obs["red_1"]["desired_goal"][0] == pytest.approx(0.2)
    assert obs["blue_0"]["achieved_goal"][0] == 0.0
    r = np.linalg.norm(env.core.pos[0, 2:], axis=1).min()
    assert obs["red_0"]["achieved_goal"][0] == pytest.approx(r, abs=1e-6)


def test_blue_hindsight_goal_ends_episode_with_small_reward():
    env = defence_v0.parallel_env(n_blue=1, n_red=1, goal_conditioned=True, max_cycles=10)
    env.reset(seed=0, options={"goals": {"blue": 4}, "positions": {"blue_0": (0, 0), "red_0": (0.0, 0.9)}})
    for t in range(4):
        obs, rew, term, _, infos = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
        assert obs["blue_0"]["achieved_goal"][0] == t + 1
        assert all(term.values()) == (t == 3)
    assert infos["blue_0"]["outcome"] == "blue_win"
    assert rew == {"blue_0": 1.0, "red_0": -1.0}  # a goal other than the true one earns 1


def test_red_hindsight_goal():
    env = defence_v0.parallel_env(n_blue=1, n_red=1, goal_conditioned=True, radar_pos_noise=0.0)
    env.reset(seed=0, options={"goals": {"red": 0.3}, "positions": {"blue_0": (0, -0.15), "red_0": (0.28, 0.0)}})
    _, rew, term, _, infos = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    assert infos["red_0"]["outcome"] == "red_win" and all(term.values())
    assert rew == {"blue_0": -1.0, "red_0": 1.0}


def test_goal_validation():
    env = defence_v0.parallel_env(goal_conditioned=True)
    with pytest.raises(ValueError, match="blue's goal"):
        env.reset(options={"goals": {"blue": 31}})
    with pytest.raises(ValueError, match="red's goal"):
        env.reset(options={"goals": {"red": -0.1}})


def test_compute_reward_matches_env_reward_and_relabels():
    env = make_defence_vec_env(n_envs=16, n_blue=2, n_red=2, goal_conditioned=True, max_cycles=10, seed=0)
    env.set_options({"goals": {"blue": 6, "red": 0.25}})
    obs = env.reset()
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(80):
        obs, rew, dones, infos = env.step(rng.uniform(-1, 1, (env.num_envs, 3)))
        # next_obs of ended rows is the reset one; HER uses the terminal observation's goals.
        ach = np.stack([i["terminal_observation"]["achieved_goal"] if d else o for i, d, o in
                        zip(infos, dones, obs["achieved_goal"])])
        des = np.stack([i["terminal_observation"]["desired_goal"] if d else o for i, d, o in
                        zip(infos, dones, obs["desired_goal"])])
        recomputed = env.env_method("compute_reward", ach, des, infos, indices=[0])[0]
        np.testing.assert_allclose(recomputed, rew, atol=1e-6)
        checked += int(dones.sum())
    assert checked > 0
    # Relabelling blue's goal to one already held pays the hindsight reward on top of the free part.
    info = {"team": "blue", "goal_free_reward": 0.0}
    assert env.core.compute_reward(np.array([5.0]), np.array([4.0]), info) == 1.0
    assert env.core.compute_reward(np.array([10.0]), np.array([10.0]), info) == 10.0
    assert env.core.compute_reward(np.array([3.0]), np.array([4.0]), info) == 0.0
    red = {"team": "red", "goal_free_reward": -1.0}
    assert env.core.compute_reward(np.array([0.21]), np.array([0.225]), red) == 0.0  # 1 - 1 for a tag
    with pytest.raises(ValueError, match="batch sizes"):
        env.core.compute_reward(np.zeros(3), np.zeros(2), [info] * 3)
