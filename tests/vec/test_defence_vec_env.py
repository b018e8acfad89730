"""The fast VecEnv: row contract, auto-reset, seeding, SB3 wrappers, equivalence with the ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0


def test_rows_are_copy_major_and_layout():
    env = make_defence_vec_env(n_envs=3, n_blue=2, n_red=3, seed=0)
    assert env.num_envs == 15
    lay = env.team_layout
    np.testing.assert_array_equal(lay.rows["blue"], [[0, 1], [5, 6], [10, 11]])
    np.testing.assert_array_equal(lay.rows["red"], [[2, 3, 4], [7, 8, 9], [12, 13, 14]])
    obs = env.reset()
    np.testing.assert_array_equal(obs.reshape(3, 5, -1), env.core.observations)


@pytest.mark.parametrize("n_blue,n_red,n_landmarks", [(3, 3, 0), (1, 3, 2), (2, 2, 1)])
def test_same_trajectories_as_parallel_envs(n_blue, n_red, n_landmarks):
    n_envs, seed = 4, 11
    kw = dict(n_blue=n_blue, n_red=n_red, n_landmarks=n_landmarks)
    venv = make_defence_vec_env(n_envs=n_envs, seed=seed, **kw)
    pes = [defence_v0.parallel_env(**kw) for _ in range(n_envs)]
    A = n_blue + n_red
    obs = venv.reset()
    pobs = [pe.reset(seed=seed + c)[0] for c, pe in enumerate(pes)]
    rng = np.random.default_rng(0)
    n_ended = 0
    for _ in range(120):
        for c, pe in enumerate(pes):
            np.testing.assert_array_equal(obs[c * A:(c + 1) * A], np.stack([pobs[c][a] for a in pe.possible_agents]))
        actions = rng.uniform(-1.5, 1.5, size=(venv.num_envs, 3)).astype(np.float32)
        obs, rew, dones, infos = venv.step(actions)
        for c, pe in enumerate(pes):
            po, pr, pt, _, pinf = pe.step({a: actions[c * A + i] for i, a in enumerate(pe.possible_agents)})
            np.testing.assert_array_equal(rew[c * A:(c + 1) * A], [pr[a] for a in pe.possible_agents])
            assert all(dones[c * A:(c + 1) * A] == pt["blue_0"])
            if pt["blue_0"]:
                n_ended += 1
                for i, a in enumerate(pe.possible_agents):
                    info = infos[c * A + i]
                    # terminal_observation is the true last observation, not the reset one
                    np.testing.assert_array_equal(info["terminal_observation"], po[a])
                    assert info["outcome"] == pinf[a]["outcome"]
                    assert info["is_success"] == pinf[a]["is_success"]
                    assert info["episode_team"] == pinf[a]["episode_team"]
                    assert info["TimeLimit.truncated"] is False
                po = pe.reset()[0]
            pobs[c] = po
    assert n_ended > 5


def test_seed_reproduces_and_copies_differ():
    def rollout(seed):
        env = make_defence_vec_env(n_envs=3, seed=seed)
        out = [env.reset()]
        rng = np.random.default_rng(5)
        for _ in range(40):
            out.append(env.step(rng.uniform(-1, 1, (env.num_envs, 3)))[0])
        return np.stack(out)

    a, b, c = rollout(7), rollout(7), rollout(8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    per_copy = a[0].reshape(3, 6, -1)
    assert not np.allclose(per_copy[0], per_copy[1])
    env = make_defence_vec_env(n_envs=2)
    env.seed(3)
    first = env.reset()
    env.seed(3)
    np.testing.assert_array_equal(env.reset(), first)


def test_no_nan_over_80000_game_steps_with_extreme_actions_and_stacked_drones():
    # 32 games x 2,500 steps: the 80,000 game steps of 8 x 10,000, in a quarter of the Python calls.
    env = VecCheckNan(make_defence_vec_env(n_envs=32, n_blue=3, n_red=3, n_landmarks=2, seed=0), raise_exception=True)
    base = env.venv
    base.set_options({"positions": np.zeros((6, 2)), "landmarks": np.zeros((2, 2))})  # all on one spot
    env.reset()
    base.set_options(None)
    rng = np.random.default_rng(0)
    for t in range(2_500):
        kind = t % 3
        if kind == 0:
            actions = rng.uniform(-1, 1, (env.num_envs, 3))
        elif kind == 1:
            actions = rng.choice([-1e6, 1e6], size=(env.num_envs, 3))
        else:
            actions = np.zeros((env.num_envs, 3))
        obs, rew, dones, infos = env.step(actions.astype(np.float32))
        if t % 125 == 0:  # stack drones again mid-run
            base.core.pos[:] = 0.25
    assert np.isfinite(obs).all()


def test_sb3_wrappers_and_episode_stats():
    env = VecNormalize(VecMonitor(make_defence_vec_env(n_envs=4, n_blue=2, n_red=2, seed=1)))
    env.reset()
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(200):
        _, _, dones, infos = env.step(rng.uniform(-1, 1, (env.num_envs, 3)))
        for i in np.flatnonzero(dones):
            seen += 1
            assert "episode" in infos[i]  # VecMonitor's episode record
            stats = infos[i]["episode_team"]
            assert set(stats) >= {"win", "exit", "collisions_opponents", "collisions_teammates", "length"}
            assert stats["length"] == infos[i]["episode"]["l"]
    assert seen > 0


def test_get_set_attr_env_method_render():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0)
    env.reset()
    assert env.get_attr("max_cycles") == [30] * env.num_envs
    assert env.get_attr("n_agents", indices=[0]) == [2]
    env.set_attr("custom_flag", 5)
    assert env.get_attr("custom_flag", indices=[1]) == [5]
    with pytest.raises(ValueError, match="game parameter"):
        env.set_attr("max_cycles", 3)
    assert env.env_method("state", indices=[0])[0].shape == (2, env.core.state_dim)
    assert env.env_is_wrapped(VecMonitor) == [False] * env.num_envs
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    assert len(env.get_images()) == env.num_envs


def test_bad_actions():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(4, 3\)"):
        env.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="n_envs"):
        make_defence_vec_env(n_envs=0)
    with pytest.raises(ValueError, match="valid parameters"):
        make_defence_vec_env(n_envs=1, speed=3)


def test_options_and_seed_apply_to_the_next_reset_only():
    env = make_defence_vec_env(n_envs=1, n_blue=1, n_red=1, seed=0)
    env.set_options({"positions": {"blue_0": (0.05, 0.05)}})
    env.reset()
    np.testing.assert_array_equal(env.core.pos[0, 0], (0.05, 0.05))
    env.reset()
    assert not np.allclose(env.core.pos[0, 0], (0.05, 0.05))


# -------------------------------------------------- actions of step and step_async
def _played(actions_for, n_steps=6):
    """Observations and rewards of ``n_steps`` steps of a seeded 2-copy 2v1 env driven by ``actions_for(t)``."""
    env = make_defence_vec_env(n_envs=2, n_blue=2, n_red=1, seed=3)
    env.reset()
    out = [env.step(actions_for(t))[:2] for t in range(n_steps)]
    return [np.concatenate([o, r[:, None]], axis=1) for o, r in out]


def _actions(t):
    return np.random.default_rng(t).uniform(-1, 1, (6, 3)).astype(np.float32)


@pytest.mark.parametrize("as_list", [
    lambda a: a.tolist(),                     # nested Python lists of floats
    lambda a: list(a),                        # a list of per-row arrays
    lambda a: [tuple(r) for r in a.tolist()],  # a list of tuples
    lambda a: a.astype(np.float64),
])
def test_step_takes_array_likes_of_the_right_shape_as_sb3_vec_envs_do(as_list):
    for ref, got in zip(_played(_actions), _played(lambda t: as_list(_actions(t)))):
        np.testing.assert_array_equal(ref, got)


def test_step_rejects_ragged_misshapen_and_non_real_lists_clearly_and_keeps_nothing_pending():
    env = make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(4, 3\).*ragged list"):
        env.step([[0.0, 0.0, 0.0]] * 3 + [[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"shape \(4, 3\).*got \(3, 3\)"):
        env.step([[0.0, 0.0, 0.0]] * 3)
    with pytest.raises(ValueError, match="numeric"):
        env.step([["a", "b", "c"]] * 4)
    with pytest.raises(TypeError, match="real numbers"):
        env.step([[0j, 0.0, 0.0]] * 4)
    with pytest.raises(ValueError, match="NaN"):
        env.step([[np.nan, 0.0, 0.0]] * 4)
    env.get_state()  # no refused action stays pending (this raised "between step_async() and step_wait()")
    with pytest.raises(RuntimeError, match="without step_async"):
        env.step_wait()
    assert np.isfinite(env.step([[0.0, 0.0, 0.0]] * 4)[0]).all()


def test_step_async_copies_the_actions_so_later_mutation_changes_nothing():
    env = make_defence_vec_env(n_envs=2, n_blue=2, n_red=1, seed=3)
    env.reset()
    got = []
    for t in range(6):
        a = _actions(t)
        env.step_async(a)
        a[:] = 1.0  # the caller reuses its buffer before step_wait()
        obs, rew, *_ = env.step_wait()
        got.append(np.concatenate([obs, rew[:, None]], axis=1))
    for ref, g in zip(_played(_actions), got):
        np.testing.assert_array_equal(ref, g)
