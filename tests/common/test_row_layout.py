"""Rows are routed through the env's ``team_layout`` everywhere (``docs/design.md``, "Rows and teams").

:class:`PermutedRows` shows the rows of the library's env in a shuffled order (red drones before blue
ones, copies interleaved) and supplies the matching ``team_layout``. Acting, training statistics and
evaluation on it must give, drone for drone, what the same model gives on the copy-major env.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor

from sb3_marl_gnn import MADDPG, MAPPO, MADDPGv2, evaluate_teams, make_defence_vec_env
from sb3_marl_gnn.common import TeamLayout

SIZES = {"blue": 2, "red": 1}


class PermutedRows(VecEnvWrapper):
    """A VecEnv's rows in another order: row ``j`` of this env is row ``order[j]`` of ``venv``; its
    ``team_layout`` says where each team's drones are now."""

    def __init__(self, venv: Any, order: np.ndarray) -> None:
        super().__init__(venv)
        self.order = np.asarray(order, dtype=np.int64)
        self.inverse = np.argsort(self.order)  # inner row r is row inverse[r] here
        inner = venv.team_layout
        self.team_layout = TeamLayout(n_copies=inner.n_copies, team_sizes=dict(inner.team_sizes),
                                      rows={t: self.inverse[r] for t, r in inner.rows.items()})

    def _rows(self, x: Any) -> Any:
        return {k: v[self.order] for k, v in x.items()} if isinstance(x, dict) else x[self.order]

    def reset(self) -> Any:
        return self._rows(self.venv.reset())

    def step_async(self, actions: np.ndarray) -> None:
        inner = np.empty_like(actions)
        inner[self.order] = actions
        self.venv.step_async(inner)

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        return self._rows(obs), rewards[self.order], dones[self.order], [infos[i] for i in self.order]


def shuffled_order(n_copies: int, seed: int = 3) -> np.ndarray:
    """A row order that is not copy-major, with a red drone in row 0."""
    n_rows = n_copies * sum(SIZES.values())
    order = np.random.default_rng(seed).permutation(n_rows)
    red_row = SIZES["blue"]  # copy 0's red drone
    order[[0, int(np.flatnonzero(order == red_row)[0])]] = order[[int(np.flatnonzero(order == red_row)[0]), 0]]
    assert not np.array_equal(order, np.arange(n_rows))
    return order


def make_env(algo: type, n_envs: int = 2, seed: int = 0) -> Any:
    return make_defence_vec_env(n_envs=n_envs, n_blue=SIZES["blue"], n_red=SIZES["red"], seed=seed, max_cycles=5,
                                goal_conditioned=algo is MADDPGv2)


def small_kwargs(algo: type, env: Any) -> dict[str, Any]:
    # The MLP critic keeps these tests fast: the routing of rows does not depend on the critic.
    if algo is MAPPO:
        return {"n_steps": 4, "batch_size": 4, "n_epochs": 1,
                "policy_kwargs": {"net_arch": [16], "critic_kwargs": {"hidden": 8, "head_hidden": 8}}}
    starts = 6 if algo is MADDPGv2 else 3  # HER samples whole episodes
    return {"learning_starts": starts * env.num_envs, "batch_size": 8, "buffer_size": 200,
            "policy_kwargs": {"net_arch": [16], "critic_kwargs": {"hidden": 8, "action_hidden": 8,
                                                                  "head_hidden": 8}}}


def build(algo: type, env: Any, **kw: Any) -> Any:
    return algo("MlpCriticPolicy", env, seed=0, opponent="heuristic", **{**small_kwargs(algo, env), **kw})


ALGOS = pytest.mark.parametrize("algo", [MADDPG, MADDPGv2, MAPPO], ids=lambda a: a.__name__)


def test_layout_helpers_follow_any_row_assignment():
    order = shuffled_order(2)
    env = PermutedRows(make_env(MADDPG), order)
    layout = env.team_layout
    rows, drone = layout.team_rows("blue")
    assert rows.tolist() == layout.rows["blue"].reshape(-1).tolist() and drone.tolist() == [0, 1, 0, 1]
    row_drones = layout.row_drones()
    for team in SIZES:
        assert (row_drones[layout.rows[team]] == np.arange(SIZES[team])[None, :]).all()
    assert layout.game_rows().tolist() == layout.rows["blue"][:, 0].tolist()
    assert layout.team_rows("red")[0][0] != 2  # not copy-major: copy 0's red drone has moved


@ALGOS
@pytest.mark.parametrize("teams", [("blue",), ("blue", "red")], ids=["blue+heuristic", "both"])
def test_predict_gives_each_drone_the_copy_major_action(algo, teams):
    order = shuffled_order(3)
    inner = make_env(algo, n_envs=3)
    env = PermutedRows(inner, order)
    model = build(algo, env, learning_teams=teams)
    obs = env.reset()
    inner_obs = {k: v[env.inverse] for k, v in obs.items()} if isinstance(obs, dict) else obs[env.inverse]
    permuted = {}
    for deterministic in (True, False):
        np.random.seed(1)
        torch.manual_seed(1)
        permuted[deterministic] = model.predict(obs, deterministic=deterministic)[0]
    model.set_env(make_env(algo, n_envs=3))  # the same game, copy-major
    for deterministic in (True, False):
        np.random.seed(1)
        torch.manual_seed(1)
        copy_major = model.predict(inner_obs, deterministic=deterministic)[0]
        np.testing.assert_array_equal(permuted[deterministic], copy_major[order])
    # The heuristic's actions differ from a learning team's: a red row given blue's actions would show.
    red_rows = env.team_layout.rows["red"].reshape(-1)
    assert not np.allclose(permuted[True][red_rows], 0.0)


@ALGOS
def test_agent_dict_is_read_in_agent_order_whatever_the_env_layout(algo):
    order = shuffled_order(1)
    env = PermutedRows(make_env(algo, n_envs=1), order)
    model = build(algo, env, learning_teams=("blue",))
    obs = env.reset()
    agents = [f"{t}_{i}" for t, n in SIZES.items() for i in range(n)]
    if isinstance(obs, dict):
        per_agent = {a: {k: v[env.inverse[i]] for k, v in obs.items()} for i, a in enumerate(agents)}
    else:
        per_agent = {a: obs[env.inverse[i]] for i, a in enumerate(agents)}
    by_agent, _ = model.predict(per_agent, deterministic=True)
    rows, _ = model.predict(obs, deterministic=True)
    for i, agent in enumerate(agents):
        np.testing.assert_array_equal(by_agent[agent], rows[env.inverse[i]])


@ALGOS
def test_training_and_statistics_are_the_copy_major_ones(algo, tmp_path):
    steps = 12  # two games per copy, several training rounds
    runs = {}
    # VecMonitor inside: SB3's wrappers refuse to look up an attribute (team_layout) that two levels define.
    for name, wrap in (("copy_major", lambda e: e), ("permuted", lambda e: PermutedRows(e, shuffled_order(2)))):
        env = wrap(VecMonitor(make_env(algo)))
        model = build(algo, env)
        model.set_logger(configure(str(tmp_path / name), ["csv"]))
        model.learn(steps * env.num_envs, log_interval=1)
        runs[name] = model
    a, b = runs["copy_major"], runs["permuted"]
    assert a.team_statistics() == b.team_statistics() and a.team_statistics()["blue"]["episodes"] > 0
    for key, value in a.policy.state_dict().items():
        torch.testing.assert_close(b.policy.state_dict()[key], value, rtol=0, atol=0, msg=key)
    if algo is MADDPGv2:  # the curriculum scored the same games
        assert a.curriculum.n_games == b.curriculum.n_games > 0 and a.curriculum.elo == b.curriculum.elo
        assert a.curriculum_state == b.curriculum_state


@pytest.mark.parametrize("algo", [MADDPG, MAPPO], ids=lambda a: a.__name__)
def test_logs_one_win_rate_and_one_return_per_team(algo, tmp_path):
    import csv

    env = VecMonitor(make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0, max_cycles=5))
    model = build(algo, env)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(12 * env.num_envs, log_interval=1)
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    header = set(rows[0])
    assert {"rollout/blue/success_rate", "rollout/red/success_rate", "rollout/blue/ep_rew_mean",
            "rollout/red/ep_rew_mean", "rollout/ep_len_mean"} <= header
    assert not header & {"rollout/ep_rew_mean", "blue/win_rate", "red/win_rate", "rollout/success_rate"}
    last = rows[-1]
    blue, red = float(last["rollout/blue/ep_rew_mean"]), float(last["rollout/red/ep_rew_mean"])
    # 1v1 without shaping is zero-sum: the teams' returns are opposite, and not both zero.
    assert blue == pytest.approx(-red) and blue != 0.0
    assert float(last["rollout/ep_len_mean"]) <= 5
    if algo is MAPPO:  # SB3's PPO keys, the value loss over both teams
        assert {"train/loss", "train/value_loss"} <= header
        train = [r for r in rows if r["train/value_loss"]][-1]
        assert float(train["train/value_loss"]) == pytest.approx(
            (float(train["train/blue/value_loss"]) + float(train["train/red/value_loss"])) / 2, rel=1e-5)


@pytest.mark.parametrize("algo", [MADDPG, MAPPO], ids=lambda a: a.__name__)
def test_evaluate_teams_reads_the_eval_env_layout(algo):
    train = PermutedRows(make_env(algo), shuffled_order(2))
    model = build(algo, train, learning_teams=("blue",))
    results = {}
    for name, wrap in (("copy_major", lambda e: e), ("permuted", lambda e: PermutedRows(e, shuffled_order(3, seed=5)))):
        by_model = evaluate_teams(model, wrap(make_env(algo, n_envs=3, seed=7)), n_episodes=6)
        by_spec = evaluate_teams({"blue": model, "red": "heuristic"}, wrap(make_env(algo, n_envs=3, seed=7)),
                                 n_episodes=6)
        assert by_model == by_spec
        results[name] = by_model
    assert results["copy_major"] == results["permuted"]
    assert results["copy_major"]["blue"]["episodes"] == 6
