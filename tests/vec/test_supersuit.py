"""SuperSuit-built VecEnvs adapted to the library's contract agree with make_defence_vec_env."""

from __future__ import annotations

import numpy as np
import pytest
import supersuit as ss
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0
from sb3_marl_gnn.vec import from_supersuit


def supersuit_env(n_envs, **kw):
    venv = ss.pettingzoo_env_to_vec_env_v1(defence_v0.parallel_env(**kw))
    return from_supersuit(ss.concat_vec_envs_v1(venv, n_envs, num_cpus=0, base_class="stable_baselines3"))


def test_supersuit_and_fast_env_agree():
    kw = dict(n_blue=2, n_red=1, max_cycles=12)
    ss_env = supersuit_env(3, **kw)
    fast = make_defence_vec_env(n_envs=3, **kw)
    for env in (ss_env, fast):
        env.seed(21)
    assert ss_env.num_envs == fast.num_envs == 9
    for team in ("blue", "red"):
        np.testing.assert_array_equal(ss_env.team_layout.rows[team], fast.team_layout.rows[team])
    o1, o2 = ss_env.reset(), fast.reset()
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(60):
        a = rng.uniform(-1, 1, (9, 3)).astype(np.float32)
        o1, r1, d1, i1 = ss_env.step(a)
        o2, r2, d2, i2 = fast.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for row in np.flatnonzero(d1):
            ended += 1
            assert i1[row]["TimeLimit.truncated"] is False
            np.testing.assert_array_equal(i1[row]["terminal_observation"], i2[row]["terminal_observation"])
            assert i1[row]["outcome"] == i2[row]["outcome"]
    assert ended > 0


def test_from_supersuit_rejects_other_envs():
    with pytest.raises(TypeError, match="make_defence_vec_env"):
        from_supersuit(DummyVecEnv([lambda: __import__("gymnasium").make("CartPole-v1")]))


def test_adapter_step_async_copies_the_actions():
    kw = dict(n_blue=1, n_red=1, max_cycles=12)
    envs = [supersuit_env(2, **kw) for _ in range(2)]
    for env in envs:
        env.seed(5)
        env.reset()
    for t in range(4):
        a = np.random.default_rng(t).uniform(-1, 1, (4, 3)).astype(np.float32)
        ref = envs[0].step(a.copy())
        envs[1].step_async(a)
        a[:] = -1.0  # changed before step_wait(): must not be what is played
        got = envs[1].step_wait()
        np.testing.assert_array_equal(ref[0], got[0])
        np.testing.assert_array_equal(ref[1], got[1])
