"""DefenceVecEnv.get_state / set_state (exact continuation) and the per-copy goal sampler."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from sb3_marl_gnn import make_defence_vec_env


def actions(env, k):
    return np.random.default_rng(100 + k).uniform(-1, 1, (env.num_envs, 3)).astype(np.float32)


def play(env, start, n):
    out = []
    for k in range(start, start + n):
        obs, rew, dones, infos = env.step(actions(env, k))
        out.append((obs, rew, dones, [i.get("outcome") for i in infos],
                    [i.get("episode_team") for i in infos]))
    return out


def assert_same(a, b):
    for (oa, ra, da, ia, ea), (ob, rb, db, ib, eb) in zip(a, b):
        if isinstance(oa, dict):
            for key in oa:
                np.testing.assert_array_equal(oa[key], ob[key])
        else:
            np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        assert ia == ib and ea == eb


def roundtrip(state):
    """Through np.savez + json, without pickle, as a checkpoint would store it."""
    buf = io.BytesIO()
    np.savez(buf, **state["arrays"])
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(json.dumps({k: v for k, v in state.items() if k != "arrays"}))
    return {**meta, "arrays": arrays}


@pytest.mark.parametrize("kw", [dict(n_blue=3, n_red=3, n_landmarks=2), dict(n_blue=2, n_red=1, goal_conditioned=True)])
def test_set_state_of_get_state_continues_bit_identically(kw):
    k, m = 23, 40
    straight = make_defence_vec_env(n_envs=5, seed=3, max_cycles=10, **kw)
    straight.reset()
    play(straight, 0, k)
    expected = play(straight, k, m)

    first = make_defence_vec_env(n_envs=5, seed=3, max_cycles=10, **kw)
    first.reset()
    play(first, 0, k)
    state = roundtrip(first.get_state())
    fresh = make_defence_vec_env(n_envs=5, max_cycles=10, **kw)  # unseeded, never reset
    fresh.set_state(state)
    assert_same(play(fresh, k, m), expected)


def test_state_keeps_pending_seeds_and_options():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1)
    env.seed(9)
    env.set_options({"positions": {"blue_0": np.array([0.05, 0.0])}})
    fresh = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1)
    fresh.set_state(roundtrip(env.get_state()))
    np.testing.assert_array_equal(fresh.reset(), env.reset())
    np.testing.assert_array_equal(fresh.core.pos[:, 0], [[0.05, 0.0]] * 2)


def test_set_state_validates_before_changing_anything():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0)
    env.reset()
    good = env.get_state()
    other = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=1)
    other.reset()
    before = other.get_state()
    bad_shape = {**good, "arrays": {**good["arrays"], "pos": np.zeros((3, 2, 2))}}
    bad_dtype = {**good, "arrays": {**good["arrays"], "t": good["arrays"]["t"].astype(np.float32)}}
    missing = {**good, "arrays": {k: v for k, v in good["arrays"].items() if k != "vel"}}
    for state, match in [(bad_shape, "'pos'"), (bad_dtype, "'t'"), (missing, "missing \\['vel'\\]"),
                         ({**good, "format": 99}, "format"), ({**good, "n_copies": 3}, "copies")]:
        with pytest.raises(ValueError, match=match):
            other.set_state(state)
    with pytest.raises(ValueError, match=r"fields \['max_cycles'\] differ"):
        make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, max_cycles=9).set_state(good)
    after = other.get_state()
    for key in before["arrays"]:
        np.testing.assert_array_equal(before["arrays"][key], after["arrays"][key])


# ---------------------------------------------------------------- goal sampler
def goal_env(**kw):
    return make_defence_vec_env(n_envs=4, n_blue=1, n_red=1, goal_conditioned=True, max_cycles=10, seed=0, **kw)


def test_goal_sampler_gives_each_copy_its_goals_from_its_own_auto_reset():
    env = goal_env()
    calls = []

    def sampler(copies):
        calls.append(copies.copy())
        n = len(calls)  # a different goal pair on every call, so each episode's source is visible
        return np.stack([np.full(len(copies), float(min(n + 3, 10))), 0.2 + 0.01 * copies], axis=1)

    env.set_goal_sampler(sampler)
    obs = env.reset()
    np.testing.assert_array_equal(calls[0], np.arange(4))
    np.testing.assert_allclose(env.desired_goals, [[4, 0.2], [4, 0.21], [4, 0.22], [4, 0.23]])
    np.testing.assert_allclose(obs["desired_goal"][:, 0], [4, 0.2, 4, 0.21, 4, 0.22, 4, 0.23], rtol=1e-6)
    n_ended = 0
    for _ in range(40):
        before = env.desired_goals
        obs, _, dones, infos = env.step(np.zeros((8, 3)))
        ended = np.flatnonzero(dones[::2])
        if len(ended):
            n_ended += len(ended)
            np.testing.assert_array_equal(calls[-1], ended)
            for c in ended:
                # the infos say which goals the finished episode played; the copy now plays new ones
                assert infos[2 * c]["episode_goals"] == {"blue": before[c, 0], "red": before[c, 1]}
                assert infos[2 * c + 1]["episode_goals"] == infos[2 * c]["episode_goals"]
                assert env.desired_goals[c, 0] == min(len(calls) + 3, 10)
            # copies that did not end keep their goals
            keep = np.setdiff1d(np.arange(4), ended)
            np.testing.assert_array_equal(env.desired_goals[keep], before[keep])
            np.testing.assert_allclose(obs["desired_goal"][2 * ended, 0], env.desired_goals[ended, 0])
    assert n_ended >= 4
    env.set_goal_sampler(None)
    env.reset()
    np.testing.assert_allclose(env.desired_goals, [[10, 0.2]] * 4)


def test_goal_sampler_ends_episodes_at_the_sampled_goal():
    env = goal_env()
    env.set_goal_sampler(lambda copies: np.tile([3.0, 0.2], (len(copies), 1)))
    env.reset()
    lengths = []
    for _ in range(12):
        _, _, dones, infos = env.step(np.zeros((8, 3)))
        lengths += [infos[i]["episode_team"]["length"] for i in np.flatnonzero(dones[::2]) * 2]
    assert lengths and max(lengths) <= 3  # blue holds out 3 steps (passive red cannot get in before)


def test_goal_sampler_bad_input():
    with pytest.raises(ValueError, match="goal_conditioned=True"):
        make_defence_vec_env(n_envs=1).set_goal_sampler(lambda c: np.zeros((len(c), 2)))
    env = goal_env()
    with pytest.raises(TypeError, match="callable"):
        env.set_goal_sampler(5)
    env.set_goal_sampler(lambda c: np.zeros((len(c), 3)))
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        env.reset()
    env.set_goal_sampler(lambda c: np.tile([11.0, 0.2], (len(c), 1)))
    with pytest.raises(ValueError, match="goal sampler returned bad goals: blue's goal"):
        env.reset()
    env.set_goal_sampler(lambda c: np.tile([5.0, 1.5], (len(c), 1)))
    with pytest.raises(ValueError, match="red's goal"):
        env.reset()
    assert env.goal_lists == {"blue": (4, 6, 8, 10), "red": (0.3, 0.275, 0.25, 0.225, 0.2)}
