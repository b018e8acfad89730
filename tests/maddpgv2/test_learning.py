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
# Red first learns to flee the screen (an exit costs what a loss costs but avoids the tag penalties) and
# leaves that trap only with Lowe et al.'s actor regulariser: with actor_reg=1e-3, seed 0, red's win rate
# is 0.0 up to 224k timesteps, then 0.29, 0.54, 0.31, 0.68, 0.67, 0.77 at 256k ... 416k (docs/maddpgv2.md);
# without it, 0.0 at 224k.
RED_TIMESTEPS, RED_SEED, RED_KWARGS = 384_000, 0, {"actor_reg": 1e-3}


def win_rate_gain(team: str, timesteps: int, seed: int, **kwargs) -> tuple[float, float]:
    torch.set_num_threads(1)
    env = make_defence_vec_env(n_envs=16, n_blue=1, n_red=1, seed=seed, goal_conditioned=True)
    model = MADDPGv2("GnnCriticPolicy", env, learning_teams=(team,), opponent="heuristic", seed=seed, **kwargs)
    eval_env = make_defence_vec_env(n_envs=50, n_blue=1, n_red=1, seed=1000 + seed, goal_conditioned=True)
    before = evaluate_teams(model, eval_env, n_episodes=200)[team]["win_rate"]
    model.learn(timesteps)
    after = evaluate_teams(model, eval_env, n_episodes=200)[team]["win_rate"]
    return before, after


def test_blue_learns_to_beat_scripted_red():
    before, after = win_rate_gain("blue", BLUE_TIMESTEPS, seed=BLUE_SEED)
    assert after >= before + 0.30, (before, after)


def test_red_learns_to_beat_scripted_blue():
    before, after = win_rate_gain("red", RED_TIMESTEPS, seed=RED_SEED, **RED_KWARGS)
    assert after >= before + 0.30, (before, after)
