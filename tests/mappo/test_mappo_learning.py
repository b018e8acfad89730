"""Slow learning check (``pytest -m slow``): MAPPO's blue learns to beat the scripted red in 1v1.

Budget: 32 copies of 1v1 (64 rows per VecEnv step), n_steps 64 (4,096 drone steps per rollout),
the study's defaults otherwise; 36,864 timesteps (9 rollouts), about 20 s on a shared 2-core CPU with one
torch thread. Measured win rates over 200 evaluation games (docs/mappo.md, "Learning check"):
seeds 0, 1, 2 went from 0.11, 0.10, 0.11 (untrained) to 0.985, 0.98, 0.975 at 36,864 timesteps
(0.995, 1.0, 1.0 at 49,152).
"""

from __future__ import annotations

import pytest
import torch

from sb3_marl_gnn import evaluate_teams, make_defence_vec_env
from sb3_marl_gnn.mappo import MAPPO

pytestmark = pytest.mark.slow


def test_blue_learns_to_beat_scripted_red():
    torch.set_num_threads(1)
    seed = 1
    env = make_defence_vec_env(n_envs=32, n_blue=1, n_red=1, seed=seed)
    model = MAPPO("GnnCriticPolicy", env, n_steps=64, learning_teams=("blue",), opponent="heuristic", seed=seed)
    eval_env = make_defence_vec_env(n_envs=50, n_blue=1, n_red=1, seed=1000 + seed)
    before = evaluate_teams(model, eval_env, n_episodes=200)["blue"]["win_rate"]
    model.learn(36_864)
    after = evaluate_teams(model, eval_env, n_episodes=200)["blue"]["win_rate"]
    assert after >= before + 0.30, (before, after)
