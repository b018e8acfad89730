"""Safe save / load of MADDPG models and of the team replay buffer."""

from __future__ import annotations

import io
import pathlib
import zipfile

import numpy as np
import pytest
import torch
from maddpg_utils import small_model

from sb3_marl_gnn import MADDPG, make_defence_vec_env


@pytest.mark.parametrize("policy", ["GnnCriticPolicy", "MlpCriticPolicy"])
@pytest.mark.parametrize("share", [True, False])
def test_save_load_predict_and_continue(tmp_path, policy, share):
    model, env = small_model(policy, n_blue=2, n_red=2, share_parameters=share)
    model.learn(10 * env.num_envs)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = MADDPG.load(path, env=env)
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.num_timesteps == model.num_timesteps
    assert loaded.batch_size == model.batch_size and loaded.tau == model.tau
    for team in ("blue", "red"):
        a = model.policy.teams[team].critic_optimizer.state_dict()["state"]
        b = loaded.policy.teams[team].critic_optimizer.state_dict()["state"]
        assert a.keys() == b.keys()
        torch.testing.assert_close(a[0]["exp_avg"], b[0]["exp_avg"])
    start = loaded.num_timesteps
    loaded.learn(4 * env.num_envs, reset_num_timesteps=False)
    assert loaded.num_timesteps == start + 4 * env.num_envs
    no_env = MADDPG.load(path)  # acting needs no env
    np.testing.assert_array_equal(no_env.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_replay_buffer_round_trip(tmp_path):
    model, env = small_model(n_blue=1, n_red=2)
    model.learn(10 * env.num_envs)
    model.save_replay_buffer(tmp_path / "buffer")
    other, _ = small_model(n_blue=1, n_red=2)
    other.load_replay_buffer(next(tmp_path.glob("buffer*")))
    for name in ("observations", "actions", "rewards", "dones"):
        a, b = getattr(model.replay_buffer, name), getattr(other.replay_buffer, name)
        np.testing.assert_array_equal(a[: model.replay_buffer.pos], b[: other.replay_buffer.pos])
    assert other.replay_buffer.pos == model.replay_buffer.pos


def _craft_zip(path: pathlib.Path, payload_target: pathlib.Path, good: pathlib.Path) -> None:
    """A model zip whose policy weights are a pickle that would create ``payload_target``."""

    class Evil:
        def __reduce__(self):
            return (pathlib.Path.touch, (payload_target,))

    buf = io.BytesIO()
    torch.save({"x": Evil()}, buf)
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = buf.getvalue() if item.filename == "policy.pth" else src.read(item.filename)
            dst.writestr(item, data)


def test_crafted_pickle_payload_is_refused(tmp_path):
    model, env = small_model()
    good = tmp_path / "good.zip"
    model.save(good)
    evil, target = tmp_path / "evil.zip", tmp_path / "pwned"
    _craft_zip(evil, target, good)
    with pytest.raises(ValueError, match="allow_pickle"):
        MADDPG.load(evil, env=env)
    assert not target.exists()
    with pytest.raises(ValueError):
        model.set_parameters(str(evil))
    assert not target.exists()


def test_corrupt_files_and_mismatched_envs(tmp_path):
    model, env = small_model(n_blue=1, n_red=1)
    path = tmp_path / "m.zip"
    model.save(path)
    raw = path.read_bytes()
    (tmp_path / "cut.zip").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError):
        MADDPG.load(tmp_path / "cut.zip")
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(ValueError):
        MADDPG.load(tmp_path / "text.zip")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp_path / "nopolicy.zip", "w") as dst:
        for item in src.infolist():
            if item.filename != "policy.pth":
                dst.writestr(item, src.read(item.filename))
    with pytest.raises(ValueError, match="policy"):
        MADDPG.load(tmp_path / "nopolicy.zip")
    with pytest.raises(ValueError, match="n_blue"):
        MADDPG.load(path, env=make_defence_vec_env(n_envs=2, n_blue=2, n_red=1))
    with pytest.raises(ValueError, match="observation space"):
        MADDPG.load(path, env=make_defence_vec_env(n_envs=2, n_blue=1, n_red=1, n_landmarks=2))
    wide, _ = small_model(n_blue=1, n_red=1, policy_kwargs={"net_arch": [8]})
    with pytest.raises(ValueError, match="do not fit"):
        wide.set_parameters(str(path))


def test_save_is_atomic(tmp_path, monkeypatch):
    model, env = small_model()
    path = tmp_path / "m.zip"
    model.save(path)
    before = path.read_bytes()
    model.learn(6 * env.num_envs)
    import sb3_marl_gnn.common.save_util as su

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(su.zipfile.ZipFile, "writestr", boom)
    with pytest.raises(OSError):
        model.save(path)
    assert path.read_bytes() == before
    MADDPG.load(path)
