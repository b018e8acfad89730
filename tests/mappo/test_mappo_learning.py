"""Slow learning checks (``pytest -m slow``): MAPPO's blue learns to beat the scripted red in 1v1 and in 3v3.

Budget: 32 copies of 1v1 (64 rows per VecEnv step), n_steps 64 (4,096 drone steps per rollout),
the study's defaults otherwise; 36,864 timesteps (9 rollouts), about 20 s on a shared 2-core CPU with one
torch thread. Measured win rates over 200 evaluation games (docs/mappo.md, "Learning check"):
seeds 0, 1, 2 went from 0.11, 0.10, 0.11 (untrained) to 0.985, 0.98, 0.975 at 36,864 timesteps
(0.995, 1.0, 1.0 at 49,152).

In 3v3 with sorted opponent slots (docs/learning.md, finding 5), seed 0, 786,432 timesteps (~14,700 games):
blue 0.245 -> 0.735 over the 200 games, the figures of benchmarks/learning_curve.py's seed-0 curve; about
75 s of training on a core of its own (the whole test took 2 min 45 s on the shared 2-core CPU).
"""

from __future__ import annotations

import pytest
import torch

from sb3_marl_gnn import evaluate_teams, make_defence_vec_env
from sb3_marl_gnn.mappo import MAPPO

pytestmark = pytest.mark.slow
TIMESTEPS_3V3 = 786_432  # 64 rollouts of 32 copies x 64 steps x 6 drones: about 14,700 games of 3v3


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


def test_blue_learns_to_beat_scripted_red_in_3v3_with_sorted_opponents():
    # docs/learning.md, finding 5: with each drone's opponent slots sorted by distance, MAPPO's blue
    # passes the scripted blue's own rate in 3v3. Seed 0, the set-up of learning_curve.py --algo mappo.
    torch.set_num_threads(1)
    seed, game = 0, {"n_blue": 3, "n_red": 3, "sort_opponents": True}
    env = make_defence_vec_env(n_envs=32, seed=seed, **game)
    model = MAPPO("GnnCriticPolicy", env, n_steps=64, learning_teams=("blue",), opponent="heuristic", seed=seed)
    eval_env = make_defence_vec_env(n_envs=50, seed=1000 + seed, **game)

    def win_rate() -> float:
        eval_env.seed(1000 + seed)  # the same 200 games before and after
        return evaluate_teams(model, eval_env, n_episodes=200)["blue"]["win_rate"]

    before = win_rate()
    model.learn(TIMESTEPS_3V3)
    after = win_rate()
    assert after >= before + 0.30, (before, after)
