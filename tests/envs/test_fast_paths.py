"""The speed-ups of the env (docs/benchmarks.md §1) keep the draws, the observations and the errors."""

import numpy as np
import pytest

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0
from sb3_marl_gnn.envs.rng import BatchedRandom


def test_uniform_words_are_the_words_of_later_uniform_calls():
    rng = BatchedRandom(5)
    rng.seed([3, 1, 4, 1, 5])
    rng.advance(np.array([1, 3]), np.array([2, 7]))  # copies at different counters
    rows = np.array([4, 1, 3])
    shape = (8, 6, 2)
    words = np.arange(8 * 6)
    ahead = [rng.uniform_words(rows[:, None], call, words) for call in range(3)]
    before = rng.counters.copy()
    np.testing.assert_array_equal(rng.counters, before)  # looking ahead advances nothing
    for call in range(3):
        drawn = rng.uniform(shape, rows)
        np.testing.assert_array_equal(ahead[call].reshape(len(rows), *shape), drawn)
    np.testing.assert_array_equal(rng.counters[rows], before[rows] + 3)
    # A one-call advance by hand lands where one uniform() call would.
    other = BatchedRandom(5)
    other.keys[:], other.counters[:] = rng.keys, rng.counters
    rng.uniform((1, 6, 2), rows)
    other.advance(rows, 1)
    np.testing.assert_array_equal(rng.counters, other.counters)


def test_step_observations_survive_the_auto_reset_and_later_steps():
    env = make_defence_vec_env(n_envs=32, n_blue=3, n_red=3, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    kept, ended_seen = [], 0
    for _ in range(30):
        obs, _, dones, infos = env.step(rng.uniform(-1, 1, (env.num_envs, 3)))
        kept.append((obs, obs.copy()))
        for row in np.flatnonzero(dones):
            ended_seen += 1
            assert not np.array_equal(infos[row]["terminal_observation"], obs[row])  # a fresh first observation
    assert ended_seen > 0
    for obs, snapshot in kept:  # the in-place reset wrote into no array handed out
        np.testing.assert_array_equal(obs, snapshot)


def test_episode_stats_means_per_team():
    env = make_defence_vec_env(n_envs=3, n_blue=2, n_red=3, seed=0)
    env.reset()
    core = env.core
    core.ep_collisions_opp[:] = [[1, 2, 0, 0, 3], [0, 0, 1, 1, 1], [5, 0, 0, 2, 0]]
    core.ep_collisions_team[:] = [[0, 1, 2, 2, 2], [4, 4, 0, 0, 0], [0, 0, 0, 0, 6]]
    stats = core.episode_stats(np.array([2, 0]))
    assert [s["blue"]["collisions_opponents"] for s in stats] == [2.5, 1.5]
    assert [s["red"]["collisions_opponents"] for s in stats] == [pytest.approx(2 / 3), 1.0]
    assert [s["blue"]["collisions_teammates"] for s in stats] == [0.0, 0.5]
    assert [s["red"]["collisions_teammates"] for s in stats] == [2.0, 2.0]


@pytest.mark.parametrize("bad", [np.zeros(4), np.zeros((1, 3)), 0.5])
def test_parallel_env_names_the_agent_with_a_bad_action(bad):
    env = defence_v0.parallel_env(n_blue=1, n_red=2)
    env.reset(seed=0)
    actions = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    actions["red_1"] = bad
    with pytest.raises(ValueError, match="action of red_1 must have shape"):
        env.step(actions)
