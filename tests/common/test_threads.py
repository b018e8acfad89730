"""``n_threads``: the algorithms train and act at their own torch thread count and give the caller's back."""

from __future__ import annotations

import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_marl_gnn import MADDPG, MAPPO, make_defence_vec_env
from sb3_marl_gnn.common.threads import check_n_threads, torch_threads


class _RecordThreads(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.seen: set[int] = set()

    def _on_step(self) -> bool:
        self.seen.add(th.get_num_threads())
        return True


@pytest.fixture
def two_threads():
    before = th.get_num_threads()
    th.set_num_threads(2)
    yield
    th.set_num_threads(before)


@pytest.mark.parametrize("cls, extra", [(MADDPG, {"learning_starts": 16, "batch_size": 8, "buffer_size": 200}),
                                        (MAPPO, {"n_steps": 8, "batch_size": 16})])
def test_learn_runs_at_the_models_thread_count_and_restores_the_callers(two_threads, cls, extra):
    env = make_defence_vec_env(n_envs=2, seed=0)
    model = cls("MlpCriticPolicy", env, seed=0, **extra)
    assert model.n_threads == 1  # the default: these networks are fastest on one thread
    cb = _RecordThreads()
    model.learn(48, callback=cb)
    assert cb.seen == {1}
    assert th.get_num_threads() == 2
    obs = env.reset()
    model.predict(obs, deterministic=True)
    assert th.get_num_threads() == 2


def test_n_threads_none_leaves_torchs_setting(two_threads):
    env = make_defence_vec_env(n_envs=2, seed=0)
    model = MADDPG("MlpCriticPolicy", env, seed=0, learning_starts=16, batch_size=8, buffer_size=200, n_threads=None)
    cb = _RecordThreads()
    model.learn(32, callback=cb)
    assert cb.seen == {2}


def test_n_threads_is_not_saved_and_load_takes_it(tmp_path):
    env = make_defence_vec_env(n_envs=2, seed=0)
    model = MADDPG("MlpCriticPolicy", env, seed=0, buffer_size=200, n_threads=2)
    path = model.save(tmp_path / "m")
    assert MADDPG.load(path, env=env).n_threads == 1  # machine-specific, like device
    assert MADDPG.load(path, env=env, n_threads=3).n_threads == 3


@pytest.mark.parametrize("bad, err", [(0, ValueError), (-1, ValueError), (True, TypeError), (1.5, TypeError),
                                      ("2", TypeError)])
def test_bad_n_threads_is_refused(bad, err):
    with pytest.raises(err, match="n_threads"):
        check_n_threads(bad)
    with pytest.raises(err, match="n_threads"):
        MADDPG("MlpCriticPolicy", make_defence_vec_env(n_envs=1), n_threads=bad)


def test_torch_threads_restores_after_an_error(two_threads):
    with pytest.raises(RuntimeError), torch_threads(1):
        assert th.get_num_threads() == 1
        raise RuntimeError("boom")
    assert th.get_num_threads() == 2
