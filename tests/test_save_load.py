"""Safe save / load of every algorithm (shared, as sb3-contrib's ``test_save_load.py``; the entries are
in ``algo_cases.py``): round trips, continuing to learn, loading without an env, the game in the file,
and files that must be refused."""

from __future__ import annotations

import io
import json
import pathlib
import zipfile

import numpy as np
import pytest
import torch
from algo_cases import CASES, _one_thread, case_params, plain_obs, policy_params  # noqa: F401

from sb3_marl_gnn.common.persistence import load_vec_normalize
from sb3_marl_gnn.envs.heuristics import scripted_red


def _optimizer_states(model) -> list[dict]:
    names, _ = model._get_torch_save_params()
    return [model.get_parameters()[n]["state"] for n in names if n != "policy"]


@case_params
@policy_params
@pytest.mark.parametrize("share", [True, False])
def test_save_load_predict_and_continue(tmp_path, case, policy, share):
    model, env = case.model(policy, n_blue=2, n_red=2, share_parameters=share)
    model.learn(2 * case.round_steps * env.num_envs)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = case.cls.load(path, env=env)
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.num_timesteps == model.num_timesteps and loaded._n_updates == model._n_updates
    assert loaded.batch_size == model.batch_size and loaded.gamma == model.gamma
    for a, b in zip(_optimizer_states(model), _optimizer_states(loaded), strict=True):
        assert a.keys() == b.keys() and a  # the optimisers had taken steps
        torch.testing.assert_close(a[0]["exp_avg"], b[0]["exp_avg"])
    start = loaded.num_timesteps
    loaded.learn(case.round_steps * env.num_envs, reset_num_timesteps=False)
    assert loaded.num_timesteps == start + case.round_steps * env.num_envs
    no_env = case.cls.load(path)  # acting needs no env
    np.testing.assert_array_equal(no_env.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


@case_params
def test_load_without_env_then_set_env_with_other_copies_and_learn(tmp_path, case):
    model, env = case.model(n_envs=2)
    model.learn(case.round_steps * env.num_envs)
    model.save(tmp_path / "m")
    loaded = case.cls.load(tmp_path / "m")
    bigger = case.make_env(n_envs=3, n_blue=1, n_red=1, seed=1)
    loaded.set_env(bigger)
    loaded.learn(case.round_steps * bigger.num_envs, reset_num_timesteps=False)
    assert loaded.num_timesteps == model.num_timesteps + case.round_steps * bigger.num_envs
    with pytest.raises(ValueError, match="observation space"):
        loaded.set_env(case.make_env(n_envs=2, n_blue=1, n_red=1, n_landmarks=1))


@case_params
def test_model_file_holds_its_game(tmp_path, case):
    game = dict(n_landmarks=2, restricted_radius=0.3, intercept_radius=0.6)
    model, env = case.model("MlpCriticPolicy", learning_teams=("blue",), seed=4, game=game)
    model.save(tmp_path / "m")
    loaded = case.cls.load(tmp_path / "m")  # no env: the exact game is rebuilt from the file
    assert loaded._game() == env.config and loaded.seed == 4
    obs = env.reset()
    red = env.team_layout.rows["red"].reshape(-1)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0][red],
                               scripted_red(plain_obs(obs)[red], env.config))
    other = case.make_env(n_envs=2, n_blue=1, n_red=1, **{**game, "restricted_radius": 0.25})
    with pytest.raises(ValueError, match="restricted_radius"):
        case.cls.load(tmp_path / "m", env=other)
    with pytest.raises(ValueError, match="restricted_radius"):
        loaded.set_env(other)
    assert case.cls.load(tmp_path / "m", env=other, allow_other_game=True)._game() == other.config


@pytest.mark.parametrize("saver", CASES, ids=lambda c: c.name)
@pytest.mark.parametrize("loader", CASES, ids=lambda c: c.name)
def test_load_refuses_other_algorithms_and_other_teams(tmp_path, saver, loader):
    model, _ = saver.model("MlpCriticPolicy")
    model.save(tmp_path / "m")
    if saver is not loader:
        with pytest.raises(ValueError, match=f"load it with {saver.name}.load"):
            loader.cls.load(tmp_path / "m.zip")
    else:
        with pytest.raises(ValueError, match="trained with teams"):
            loader.cls.load(tmp_path / "m.zip", env=loader.make_env(n_envs=2, n_blue=2, n_red=1))


def _rewrite(src: pathlib.Path, dst: pathlib.Path, member: str, content: bytes | None) -> None:
    """Copy a zip, replacing (or, with ``None``, dropping) one member."""
    with zipfile.ZipFile(src) as a, zipfile.ZipFile(dst, "w") as b:
        for item in a.infolist():
            if item.filename == member:
                if content is not None:
                    b.writestr(item, content)
            else:
                b.writestr(item, a.read(item.filename))


@case_params
def test_crafted_pickle_payload_is_refused(tmp_path, case):
    model, env = case.model()
    good = tmp_path / "good.zip"
    model.save(good)
    target = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (pathlib.Path.touch, (target,))

    buf = io.BytesIO()
    torch.save({"x": Evil()}, buf)
    _rewrite(good, tmp_path / "evil.zip", "policy.pth", buf.getvalue())
    with pytest.raises(ValueError, match="allow_pickle"):
        case.cls.load(tmp_path / "evil.zip", env=env)
    with pytest.raises(ValueError):
        model.set_parameters(str(tmp_path / "evil.zip"))
    assert not target.exists()


@case_params
def test_corrupt_newer_and_mismatched_files(tmp_path, case):
    model, _ = case.model()
    path = tmp_path / "m.zip"
    model.save(path)
    raw = path.read_bytes()
    (tmp_path / "cut.zip").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError):
        case.cls.load(tmp_path / "cut.zip")
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(ValueError):
        case.cls.load(tmp_path / "text.zip")
    _rewrite(path, tmp_path / "nopolicy.zip", "policy.pth", None)
    with pytest.raises(ValueError, match="policy"):
        case.cls.load(tmp_path / "nopolicy.zip")
    data = json.loads(zipfile.ZipFile(path).read("data"))
    _rewrite(path, tmp_path / "new.zip", "data", json.dumps({**data, "format_version": 99}).encode())
    with pytest.raises(ValueError, match="newer"):
        case.cls.load(tmp_path / "new.zip")
    with pytest.raises(ValueError, match="n_blue"):
        case.cls.load(path, env=case.make_env(n_envs=2, n_blue=2, n_red=1))
    with pytest.raises(ValueError, match="observation space"):
        case.cls.load(path, env=case.make_env(n_envs=2, n_blue=1, n_red=1, n_landmarks=2))
    wide, _ = case.model(policy_kwargs={"net_arch": [8]})
    with pytest.raises(ValueError, match="do not fit"):
        wide.set_parameters(str(path))


@case_params
def test_save_is_atomic(tmp_path, monkeypatch, case):
    model, env = case.model()
    path = tmp_path / "m.zip"
    model.save(path)
    before = path.read_bytes()
    model.learn(case.round_steps * env.num_envs)
    import sb3_marl_gnn.common.save_util as su

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(su.zipfile.ZipFile, "writestr", boom)
    with pytest.raises(OSError):
        model.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert case.cls.load(path).num_timesteps == 0


# ---------------------------------------------------------------- files of the format-1 writer
# Written by sb3_marl_gnn at commit daeb92c (before persistence was split) with tests/data/format_v1/
# make_files.py.txt (tiny networks, a few updates); committed, never regenerated, so a change of the file
# format that breaks them fails here.
FORMAT_V1 = pathlib.Path(__file__).resolve().parent / "data" / "format_v1"


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_format_v1_model_loads_and_acts_as_saved(case):
    name = case.name.lower()
    obs_file = FORMAT_V1 / f"{name}_obs.npz"
    obs = dict(np.load(obs_file, allow_pickle=False)) if obs_file.exists() else np.load(FORMAT_V1 / f"{name}_obs.npy")
    model = case.cls.load(FORMAT_V1 / f"{name}.zip")
    assert model.num_timesteps > 0 and model._n_updates > 0
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], np.load(FORMAT_V1 / f"{name}_action.npy"))
    env = case.make_env(n_envs=1)
    with_env = case.cls.load(FORMAT_V1 / f"{name}.zip", env=env, force_reset=False)
    with_env.learn(case.round_steps, reset_num_timesteps=False)


def test_format_v1_replay_buffer_and_vec_normalize_load():
    case = CASES[0]
    model = case.cls.load(FORMAT_V1 / "maddpg.zip", env=case.make_env(n_envs=1))
    model.load_replay_buffer(FORMAT_V1 / "maddpg_buffer.npz")
    assert model.replay_buffer.size() > 0
    venv = load_vec_normalize(FORMAT_V1 / "vecnormalize.npz", case.make_env(n_envs=1))
    assert venv.obs_rms.count > 1
