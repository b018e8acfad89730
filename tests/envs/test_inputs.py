"""Resets and inputs fail cleanly: validate everything, then mutate (core, ParallelEnv, VecEnv)."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import DefenceConfig, DefenceCore, defence_v0
from sb3_marl_gnn.envs.rng import BatchedRandom

BAD_OPTIONS = [
    ({"positions": {"blue_0": (1e39, 0.0)}}, "world box"),
    ({"positions": {"blue_0": (np.nan, 0.0)}}, "finite"),
    ({"velocities": {"red_0": (5.0, 0.0)}}, "max_speed"),
    ({"positions": np.zeros((5, 2))}, "shape"),
    ({"landmarks": np.zeros((3, 2))}, "landmarks"),
    ({"active": {"red_0": "no"}}, "booleans"),
    ({"positions": {"nobody": (0.0, 0.0)}}, "unknown agent"),
    ({"goals": {"blue": 5}}, "goal mode"),
    # the first key is valid: a failure in a later key must not leave the first applied
    ({"positions": {"blue_0": (0.1, 0.1)}, "velocities": {"blue_0": ("a", 0)}}, "real numbers"),
]


def snapshot(core):
    return [a.copy() for a in (core.pos, core.vel, core.active, core.landmarks, core.t, core.goals,
                               core.rng.keys, core.rng.counters, core.observations)]


@pytest.mark.parametrize("options,match", BAD_OPTIONS)
def test_failed_parallel_reset_changes_nothing_and_next_reset_works(options, match):
    env = defence_v0.parallel_env(n_blue=2, n_red=2, n_landmarks=2)
    env.reset(seed=3)
    env.step({a: np.full(3, 0.5, dtype=np.float32) for a in env.agents})
    before = snapshot(env.core)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=99, options=options)
    for a, b in zip(before, snapshot(env.core)):
        np.testing.assert_array_equal(a, b)
    # the episode goes on as if the bad call never happened
    obs, *_ = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    assert all(np.isfinite(o).all() for o in obs.values())
    obs, _ = env.reset()
    assert env.core.t[0] == 0 and all(np.isfinite(o).all() for o in obs.values())


@pytest.mark.parametrize("options,match", BAD_OPTIONS[:3])
def test_vec_options_apply_once_and_are_cleared_when_they_fail(options, match):
    env = make_defence_vec_env(n_envs=3, n_blue=2, n_red=2, n_landmarks=2)
    env.seed(5)
    env.set_options(options)
    with pytest.raises(ValueError, match=match):
        env.reset()
    first = env.reset()  # the bad options are gone; the pending seeds were kept for this reset
    assert np.isfinite(first).all()
    np.testing.assert_array_equal(first, make_defence_vec_env(n_envs=3, n_blue=2, n_red=2, n_landmarks=2,
                                                              seed=5).reset())


def test_step_before_reset_is_an_error():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((4, 3)))
    pe = defence_v0.parallel_env(n_blue=1, n_red=1)
    with pytest.raises(RuntimeError, match="reset"):
        pe.step({a: np.zeros(3) for a in pe.possible_agents})
    core = DefenceCore(DefenceConfig(n_blue=1, n_red=1), n_envs=2)
    core.reset(np.array([0]))
    with pytest.raises(RuntimeError, match=r"copies \[1\]"):
        core.step(np.zeros((2, 2, 3)))
    core.reset(np.array([1]))
    assert np.isfinite(core.step(np.zeros((2, 2, 3)))[0]).all()


def test_goals_option_outside_goal_mode_and_seed_types():
    env = defence_v0.parallel_env(n_blue=1, n_red=1)
    with pytest.raises(ValueError, match="goal_conditioned=True"):
        env.reset(seed=0, options={"goals": {"red": 0.3}})
    with pytest.raises(ValueError, match="seed must be an int"):
        env.reset(seed=1.5)
    venv = make_defence_vec_env(n_envs=1, n_blue=1, n_red=1)
    with pytest.raises(ValueError, match="seed must be an int"):
        venv.seed("3")
    with pytest.raises(ValueError, match="options must be a dict"):
        venv.set_options("positions")
    with pytest.raises(ValueError, match="one seed per reset copy"):
        DefenceCore(DefenceConfig(), 2).reset(seeds=[1])


@pytest.mark.parametrize("value", ["False", 0, 1, None])
def test_config_booleans_must_be_booleans(value):
    with pytest.raises(TypeError, match="goal_conditioned must be a bool"):
        DefenceConfig(goal_conditioned=value)
    with pytest.raises(TypeError, match="goal_conditioned must be a bool"):
        make_defence_vec_env(n_envs=1, goal_conditioned=value)


def test_large_noise_blocks_are_chunked_and_small_ones_unchanged():
    rng = BatchedRandom(2)
    rng.seed([1, 2])
    small = rng.normal((6, 100))
    rng.seed([1, 2])
    np.testing.assert_array_equal(rng.normal((6, 100)), small)  # a pure function of (seed, counter)
    big = rng.normal((6, 600 * 600))  # larger than a quarter of the noise table
    assert big.shape == (2, 6, 360_000) and np.isfinite(big).all()
    assert abs(big.std() - 1.0) < 0.01 and not np.allclose(big[0], big[1])
