"""Slow learning checks (``pytest -m slow``): MADDPGv2 actually learns the 1v1 game.

Set-up of ``tests/maddpg/test_learning.py`` (16 copies, one gradient step per VecEnv step, the study's defaults:
HER with ``goal_distribution_v2`` and k = 4, the Elo curriculum, 100,000 team transitions of replay),
evaluated on 200 games of a goal-mode env without a goal sampler, i.e. on the true goals. Budgets and
the measured curves: docs/maddpgv2.md, "Learning check and curves".
"""

from __future__ import annotations

import pytest
import torch

from sb3_marl_gnn import MADDPGv2, evaluate_teams, make_defence_vec_env

pytestmark = pytest.mark.slow

BLUE_TIMESTEPS, BLUE_SEED = 80_000, 2
RED_TIMESTEPS, RED_SEED = 224_000, 0


def win_rate_gain(team: str, timesteps: int, seed: int) -> tuple[float, float]:
    torch.set_num_threads(1)
    env = make_defence_vec_env(n_envs=16, n_blue=1, n_red=1, seed=seed, goal_conditioned=True)
    model = MADDPGv2("GnnCriticPolicy", env, learning_teams=(team,), opponent="heuristic", seed=seed)
    eval_env = make_defence_vec_env(n_envs=50, n_blue=1, n_red=1, seed=1000 + seed, goal_conditioned=True)
    before = evaluate_teams(model, eval_env, n_episodes=200)[team]["win_rate"]
    model.learn(timesteps)
    after = evaluate_teams(model, eval_env, n_episodes=200)[team]["win_rate"]
    return before, after


def test_blue_learns_to_beat_scripted_red():
    before, after = win_rate_gain("blue", BLUE_TIMESTEPS, seed=BLUE_SEED)
    assert after >= before + 0.30, (before, after)


def test_red_learns_to_beat_scripted_blue():
    before, after = win_rate_gain("red", RED_TIMESTEPS, seed=RED_SEED)
    assert after >= before + 0.30, (before, after)
