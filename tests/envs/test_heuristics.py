"""Scripted teams: red beats a passive blue, outcome rates of scripted vs scripted are measured."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0
from sb3_marl_gnn.envs.heuristics import feinting_red, passive, scripted_actions, scripted_blue, scripted_red


def play(blue, red, n_episodes, n_blue=3, n_red=3, seed=0):
    env = make_defence_vec_env(n_envs=50, n_blue=n_blue, n_red=n_red, seed=seed)
    obs, lay, cfg = env.reset(), env.team_layout, env.config
    b, r = lay.rows["blue"].reshape(-1), lay.rows["red"].reshape(-1)
    outcomes = Counter()
    while sum(outcomes.values()) < n_episodes:
        actions = np.zeros((env.num_envs, 3), dtype=np.float32)
        actions[b] = blue(obs[b], cfg)
        actions[r] = red(obs[r], cfg)
        obs, _, dones, infos = env.step(actions)
        for c in np.flatnonzero(dones[:: env.n_agents]):
            if sum(outcomes.values()) < n_episodes:
                outcomes[infos[c * env.n_agents]["outcome"]] += 1
    return outcomes


def test_scripted_red_beats_passive_blue_3v3():
    outcomes = play(passive, scripted_red, 200)
    # 79.7 +- 1.3 % over 1000 games since fair spawns (docs/benchmarks.md §2; 89.9 % before, when
    # overlapping passive blues covered less of the zone): 140 of 200 is 3 standard errors below.
    assert outcomes["red_win"] >= 140, outcomes


def test_scripted_blue_beats_passive_red():
    outcomes = play(scripted_blue, passive, 200)
    assert outcomes["blue_win"] >= 150 and outcomes["blue_exit"] == 0, outcomes


def test_scripted_blue_defends_better_than_passive():
    assert play(scripted_blue, scripted_red, 200)["red_win"] < play(passive, scripted_red, 200)["red_win"] - 40


def test_scripted_blue_stops_direct_runs_but_not_a_feint_1v1():
    # The default blue must be beatable, or a learning red has nothing to find (docs/game.md, section 8);
    # with a 3-step lead the same feint almost never gets through.
    assert play(scripted_blue, scripted_red, 200, n_blue=1, n_red=1)["red_win"] <= 10
    assert play(scripted_blue, feinting_red, 200, n_blue=1, n_red=1)["red_win"] >= 150

    def leading_blue(obs, cfg):
        return scripted_blue(obs, cfg, lead_steps=3.0)

    assert play(leading_blue, feinting_red, 200, n_blue=1, n_red=1)["red_win"] <= 20


def test_heuristics_shapes_and_single_observation():
    env = defence_v0.parallel_env(n_blue=2, n_red=3, n_landmarks=1)
    obs, _ = env.reset(seed=0)
    a = scripted_red(obs["red_0"], env.config)
    assert a.shape == (1, 3) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    batch = np.stack([obs[x] for x in env.agents])
    assert scripted_actions("blue", batch, env.config).shape == (5, 3)
    with pytest.raises(ValueError, match="unknown team"):
        scripted_actions("green", batch, env.config)
    with pytest.raises(ValueError, match="values"):
        scripted_blue(np.zeros((2, 7)), env.config)
