"""Slow learning checks (``pytest -m slow``): MADDPG actually learns the 1v1 game.

Budgets (timesteps are drone steps; 16 copies of 1v1 = 32 rows per VecEnv step, one gradient step per
VecEnv step, the study's defaults otherwise), measured on a 2-core CPU with one torch thread:
- blue against the scripted red: 80,000 timesteps (2,500 gradient steps), about 1 minute per seed; at least
  2 of seeds 0, 2, 1 (run in that order, stopping once two have gained 0.30 or two have not, which
  settles "two of three") must gain 0.30 and the mean gain of the seeds run be 0.30 or more;
- red against the scripted blue: 224,000 timesteps (7,000 gradient steps), about 3 minutes per seed, the
  same rule over seeds 0, 2, 1. Red first
  learns to leave the screen rather than be tagged, then (after ~100,000-160,000 timesteps) to take a
  detour past the interceptor (games of ~20 steps); over seeds 0, 1 and 2 its win rate passed 0.4 by 192,000
  and stayed at 0.6-0.94 from 224,000 to 320,000 timesteps (docs/maddpg.md, "Learning check").
"""

from __future__ import annotations

import pytest
import torch

from sb3_marl_gnn import MADDPG, evaluate_teams, make_defence_vec_env

pytestmark = pytest.mark.slow


def win_rate_gain(team: str, opponent: str, timesteps: int, seed: int) -> tuple[float, float]:
    torch.set_num_threads(1)
    env = make_defence_vec_env(n_envs=16, n_blue=1, n_red=1, seed=seed)
    model = MADDPG("GnnCriticPolicy", env, learning_teams=(team,), opponent=opponent, seed=seed)
    eval_env = make_defence_vec_env(n_envs=50, n_blue=1, n_red=1, seed=1000 + seed)
    before = evaluate_teams(model, eval_env, n_episodes=200)[team]["win_rate"]
    model.learn(timesteps)
    after = evaluate_teams(model, eval_env, n_episodes=200)[team]["win_rate"]
    return before, after


def most_seeds_gain(team: str, timesteps: int, seeds: tuple[int, int, int]) -> list[float]:
    """Gains of up to three seeds, in order, stopping once two have gained >= 0.30 or two have not: the claim
    is "most of three seeds learn", which a third run cannot change then (saves a run when the first two
    learn; the mean-gain rule is then the two runs' own). The seeds are ordered most-reliable first (below)."""
    gains: list[float] = []
    for seed in seeds:
        before, after = win_rate_gain(team, "heuristic", timesteps, seed=seed)
        gains.append(after - before)
        passed = sum(g >= 0.30 for g in gains)
        if passed >= 2 or len(gains) - passed >= 2:
            break
    return gains


def test_blue_learns_to_beat_scripted_red():
    # Over 3 seeds, not one: runs diverge chaotically with the CPU's float rounding, so one seed that learns
    # on one machine may not on another (seed 1 went 0.13 -> 0.87 on one CPU and 0.13 -> 0.12 on another,
    # where seeds 0 and 2 gained +0.74 and +0.77). The claim is that MADDPG learns, so most seeds must.
    gains = most_seeds_gain("blue", 80_000, seeds=(0, 2, 1))
    assert sum(g >= 0.30 for g in gains) >= 2 and sum(gains) / len(gains) >= 0.30, gains


def test_red_learns_to_beat_scripted_blue():
    # As for blue: on one CPU seeds 0, 1, 2 gained +0.775, +0.005 and +0.56 (seed 1 still fleeing).
    gains = most_seeds_gain("red", 224_000, seeds=(0, 2, 1))
    assert sum(g >= 0.30 for g in gains) >= 2 and sum(gains) / len(gains) >= 0.30, gains
