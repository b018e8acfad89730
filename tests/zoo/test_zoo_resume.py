"""``zoo train --resume``: a run killed with SIGKILL and resumed equals the uninterrupted run (docs/checkpoints.md,
"Zoo runs"); the library's ``resume()`` reads a zoo checkpoint; ``-i`` loads the buffer beside the model and
warns; ``-n 0`` / ``-n -5`` are refused."""

from __future__ import annotations

import csv
import io
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
import safetensors.numpy
import torch
from safetensors import safe_open
from zoo_args import FAST_TRAIN, SMALL_PARAMS

from sb3_marl_gnn import MADDPG, make_defence_vec_env
from sb3_marl_gnn.zoo.cli import main
from sb3_marl_gnn.zoo.exp_manager import run_status

ENV = "Defence-1v1-v0"
#: 480 timesteps of 4 copies x 2 drones, a checkpoint and an evaluation every 160: the kill lands after
#: the first checkpoint (training rounds from timestep 64 on) with two still to come.
TRAIN = ["train", "--algo", "maddpg", "--env", ENV, "-n", "480", "--eval-freq", "160", "--save-freq", "160",
         *FAST_TRAIN, "-params", *SMALL_PARAMS, "n_envs:4"]


def run_path(folder: pathlib.Path, n: int = 1) -> pathlib.Path:
    return folder / "maddpg" / f"{ENV}_{n}"


def csv_rows(path: pathlib.Path) -> list[list[str]]:
    """games.csv without the header line's start time and the wall-clock column ``t``."""
    lines = path.read_text().splitlines()
    return [row[1:] for row in csv.reader(lines[1:])]


def weights(path: pathlib.Path) -> dict[str, torch.Tensor]:
    return MADDPG.load(path).policy.state_dict()


def assert_same_run(a: pathlib.Path, b: pathlib.Path) -> None:
    for name in (f"{ENV}.zip", "best_model.zip"):
        wa, wb = weights(a / name), weights(b / name)
        assert wa.keys() == wb.keys()
        for key in wa:
            assert torch.equal(wa[key], wb[key]), (name, key)
    assert csv_rows(a / "games.csv") == csv_rows(b / "games.csv")
    with np.load(a / "evaluations.npz") as ea, np.load(b / "evaluations.npz") as eb:
        assert sorted(ea.files) == sorted(eb.files)
        for key in ea.files:
            assert ea[key].dtype == eb[key].dtype and np.array_equal(ea[key], eb[key]), key
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())


def no_temporaries(path: pathlib.Path) -> bool:
    return not [p for p in path.rglob("*") if p.name.endswith(".tmp")]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """The uninterrupted run."""
    folder = tmp_path_factory.mktemp("straight")
    main([*TRAIN, "-f", str(folder)])
    return run_path(folder)


def test_sigkill_then_resume_equals_straight_run(straight, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-m", "sb3_marl_gnn.zoo", *TRAIN, "-f", str(tmp_path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    killed = run_path(tmp_path)
    deadline = time.monotonic() + 120
    try:
        while not (killed / "rl_model_160_steps.zip").exists():
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no checkpoint after 120 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not (killed / f"{ENV}.zip").exists()
    status = run_status(killed)
    assert status["status"] == "interrupted" and status["checkpoint"] >= 160
    assert len(csv_rows(killed / "games.csv")) > 0  # flushed per game: not the 0-byte file of a killed run
    # What a kill in the middle of a save leaves: a temporary file of the dead process, and a checkpoint's
    # buffer whose model file was never written.
    (killed / f".rl_model_replay_buffer_960_steps.safetensors.{proc.pid}.0123456789ab.tmp").write_bytes(b"partial")
    shutil.copy(killed / "rl_model_replay_buffer_160_steps.safetensors",
                killed / "rl_model_replay_buffer_960_steps.safetensors")

    summary = main(["train", "--resume", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "--verbose", "0",
                    "--no-plot"])
    assert summary["resumed_from"].name == f"rl_model_{status['checkpoint']}_steps.zip"
    assert_same_run(straight, killed)
    assert no_temporaries(killed)
    assert run_status(killed)["status"] == "finished"
    # A finished run is not trained again.
    again = main(["train", "--resume", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "--verbose", "0"])
    assert again["skipped"] and again["model"].num_timesteps == 480


@pytest.mark.slow
def test_resume_without_checkpoint_trains_again_from_the_start(straight, tmp_path):
    # A run killed before its first checkpoint: its outputs so far go, and it trains again from step 0.
    copy = run_path(tmp_path)
    shutil.copytree(straight, copy)
    for path in copy.glob("rl_model_*"):
        path.unlink()
    (copy / f"{ENV}.zip").unlink()
    (copy / "status.json").unlink()
    with open(copy / "games.csv", "a") as f:
        f.write("half a row")
    main(["train", "--resume", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "--verbose", "0",
          "--no-plot"])
    assert_same_run(straight, copy)


def test_checkpoints_every_n_games_and_resume_from_one_exactly(tmp_path):
    # --save-freq-games 12: a checkpoint at the first clean point after the finished games (all 4 copies
    # together) pass each multiple of 12, whatever the games' lengths; a run stopped after the first and
    # resumed counts its games as the uninterrupted run, so it writes the same later checkpoints.
    base = ["train", "--algo", "maddpg", "--env", ENV, "-n", "480", "--eval-freq", "160", "--save-freq-games", "12",
            *FAST_TRAIN, "-params", *SMALL_PARAMS, "n_envs:4"]
    main([*base, "-f", str(tmp_path / "a")])
    straight = run_path(tmp_path / "a")
    checkpoints = sorted(straight.glob("rl_model_[0-9]*_steps.zip"), key=lambda p: int(p.name.split("_")[2]))
    assert len(checkpoints) >= 2, [p.name for p in straight.iterdir()]  # 60 VecEnv steps of 10-step games
    for k, path in enumerate(checkpoints, start=1):
        games = MADDPG.load(path)._episode_num // 2  # done rows, one per drone
        assert games // 12 == k, (path.name, games)  # each multiple passed gets one checkpoint, soon after
    stopped = run_path(tmp_path / "b")
    shutil.copytree(straight, stopped)
    for path in stopped.glob("rl_model_*"):
        if f"_{checkpoints[0].name.split('_')[2]}_" not in path.name:
            path.unlink()
    (stopped / f"{ENV}.zip").unlink()
    (stopped / "status.json").unlink()
    summary = main(["train", "--resume", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path / "b"),
                    "--verbose", "0", "--no-plot"])
    assert summary["resumed_from"].name == checkpoints[0].name
    assert_same_run(straight, stopped)


def test_save_freq_games_below_zero_is_refused(tmp_path):
    with pytest.raises(ValueError, match="--save-freq-games must be a number of games >= 1"):
        main(["train", "--algo", "maddpg", "--env", ENV, "-n", "64", "--save-freq-games", "-3", *FAST_TRAIN,
              "-params", *SMALL_PARAMS, "-f", str(tmp_path)])


def test_library_resume_finds_a_zoo_checkpoint_buffer(straight):
    checkpoint = straight / "rl_model_160_steps.zip"
    assert (straight / "rl_model_replay_buffer_160_steps.safetensors").is_file()
    model = MADDPG.resume(checkpoint, make_defence_vec_env(n_envs=4, n_blue=1, n_red=1, max_cycles=10, seed=0))
    assert model.num_timesteps == 160
    assert model.replay_buffer.size() > 0


def test_resume_refuses_other_flags(straight):
    with pytest.raises(ValueError, match="n_timesteps=999"):
        main(["train", "--resume", "--algo", "maddpg", "--env", ENV, "-f", str(straight.parent.parent), "-n", "999"])


def resume_copy(straight, tmp_path):
    """A copy of the straight run, made interrupted (no final model, no finished marker)."""
    copy = run_path(tmp_path)
    shutil.copytree(straight, copy)
    (copy / f"{ENV}.zip").unlink()
    (copy / "status.json").unlink()
    return copy


RESUME = ["train", "--resume", "--algo", "maddpg", "--env", ENV, "--verbose", "0", "--no-plot"]


def as_format1(copy: pathlib.Path, steps: int) -> None:
    """Turn the checkpoint at ``steps`` of a run folder into what the format-1 writer wrote: the training
    state's arrays as tensors in ``training_state.pth`` (unsigned types bit-cast, dtypes listed in ``data``,
    ``format_version`` 1), the buffer as an ``.npz`` under the ``.npz`` name, the statistics likewise."""
    model = copy / f"rl_model_{steps}_steps.zip"
    with zipfile.ZipFile(model) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    arrays = safetensors.numpy.load(members.pop("training_state.safetensors"))
    data["format_version"] = 1
    data["training_state"]["arrays"] = {name: a.dtype.str for name, a in arrays.items()}
    signed = {np.dtype(np.uint16): np.int16, np.dtype(np.uint32): np.int32, np.dtype(np.uint64): np.int64}
    raw = io.BytesIO()
    torch.save({name: torch.from_numpy(a.view(signed.get(a.dtype, a.dtype)).copy()) for name, a in arrays.items()},
               raw)
    members["training_state.pth"], members["data"] = raw.getvalue(), json.dumps(data).encode()
    with zipfile.ZipFile(model, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    buffer = copy / f"rl_model_replay_buffer_{steps}_steps.safetensors"
    with safe_open(str(buffer), framework="numpy") as f:
        meta = {**json.loads(f.metadata()["sb3_marl_gnn"]), "version": 1}
        stored = {name: f.get_tensor(name) for name in f.keys()}
    np.savez(buffer.with_suffix(".npz"), **stored, __metadata__=np.array(json.dumps(meta)))
    buffer.unlink()


def test_a_run_folder_of_format1_resumes_exactly(straight, tmp_path):
    # Its last checkpoint is at 160 and of format 1 (.pth training state, .npz buffer): --resume continues
    # from it and ends where the straight run ended; the files it writes take the new names.
    copy = resume_copy(straight, tmp_path)
    for path in [*copy.glob("rl_model_*_320_steps.*"), *copy.glob("rl_model_*_480_steps.*")]:
        path.unlink()
    as_format1(copy, 160)
    summary = main([*RESUME, "-f", str(tmp_path)])
    assert summary["resumed_from"].name == "rl_model_160_steps.zip"
    for name in (f"{ENV}.zip", "rl_model_480_steps.zip"):
        wa, wb = weights(straight / name), weights(copy / name)
        assert all(torch.equal(wa[key], wb[key]) for key in wa), name
    assert csv_rows(straight / "games.csv") == csv_rows(copy / "games.csv")
    assert (copy / "rl_model_replay_buffer_160_steps.npz").is_file()
    assert (copy / "rl_model_replay_buffer_480_steps.safetensors").is_file()


def test_resume_refuses_a_changed_config(straight, tmp_path):
    copy = resume_copy(straight, tmp_path)
    config = copy / ENV / "config.yml"
    config.write_text(config.read_text().replace("batch_size: 16", "batch_size: 32"))
    with pytest.raises(ValueError, match=r"changed since the run started: \['batch_size'\]"):
        main([*RESUME, "-f", str(tmp_path)])


def test_resume_refuses_checkpoints_it_cannot_continue_and_keeps_them(straight, tmp_path):
    copy = resume_copy(straight, tmp_path)
    for path in copy.glob("rl_model_zoo_state_*"):
        path.unlink()  # as an older zoo version's checkpoints: no run state
    before = sorted(p.name for p in copy.iterdir())
    with pytest.raises(ValueError, match="without the run state or replay buffer"):
        main([*RESUME, "-f", str(tmp_path)])
    assert sorted(p.name for p in copy.iterdir()) == before  # nothing removed


def test_a_run_in_training_is_not_resumed_twice(straight, tmp_path):
    from sb3_marl_gnn.zoo.exp_manager import run_lock

    copy = resume_copy(straight, tmp_path)
    with run_lock(copy):  # as the process training it holds it
        assert run_status(copy)["status"] == "running"
        with pytest.raises(ValueError, match="another process is training the run"):
            main([*RESUME, "-f", str(tmp_path)])
    assert run_status(copy) == {"status": "interrupted", "checkpoint": 480}


def test_trained_agent_loads_the_buffer_beside_it_and_warns(straight, tmp_path):
    base = ["train", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "-n", "16", "--eval-freq", "-1",
            *FAST_TRAIN, "-params", *SMALL_PARAMS, "n_envs:4"]
    with pytest.warns(UserWarning, match=r"replay buffer beside it \(rl_model_replay_buffer_160_steps.safetensors\)"
                                         r".*NOT the exact continuation.*--resume"):
        summary = main([*base, "-i", str(straight / "rl_model_160_steps.zip")])
    assert summary["model"].replay_buffer.size() > 16  # the checkpoint's transitions, then 16 timesteps more
    alone = tmp_path / "alone.zip"
    shutil.copy(straight / "rl_model_160_steps.zip", alone)
    with pytest.warns(UserWarning, match="EMPTY replay buffer"):
        main([*base, "-i", str(alone)])


@pytest.mark.parametrize("n", ["0", "-5"])
def test_n_timesteps_below_one_exits_2(tmp_path, capsys, n):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "-n", n], exit_on_error=True)
    assert exit_info.value.code == 2
    assert "-n/--n-timesteps must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "maddpg").exists()  # refused before anything was written


@pytest.mark.slow
@pytest.mark.parametrize("algo, params", [
    ("maddpgv2", [*SMALL_PARAMS, "n_envs:4"]),
    ("mappo", ["policy_kwargs:dict(net_arch=[16])", "n_envs:4", "n_steps:20", "batch_size:40"]),
    ("maddpg", [*SMALL_PARAMS, "n_envs:4", "normalize:true"]),
])
def test_resume_is_exact_for_every_algorithm(tmp_path, algo, params):
    # A stop after the first checkpoint, as a kill leaves it: the later checkpoints, the final model and the
    # finished marker are gone, games.csv and evaluations.npz hold rows written after the checkpoint.
    base = ["train", "--algo", algo, "--env", ENV, "-n", "480", "--eval-freq", "160", "--save-freq", "160",
            *FAST_TRAIN, "-params", *params]
    main([*base, "-f", str(tmp_path / "a")])
    straight = tmp_path / "a" / algo / f"{ENV}_1"
    stopped = tmp_path / "b" / algo / f"{ENV}_1"
    shutil.copytree(straight, stopped)
    for path in stopped.glob("rl_model_*"):
        if "_160_" not in path.name:
            path.unlink()
    (stopped / f"{ENV}.zip").unlink()
    (stopped / "status.json").unlink()
    summary = main(["train", "--resume", "--algo", algo, "--env", ENV, "-f", str(tmp_path / "b"), "--verbose", "0",
                    "--no-plot"])
    assert summary["resumed_from"].name == "rl_model_160_steps.zip"
    cls = type(summary["model"])
    for name in (f"{ENV}.zip", "best_model.zip"):
        wa, wb = cls.load(straight / name).policy.state_dict(), cls.load(stopped / name).policy.state_dict()
        assert all(torch.equal(wa[k], wb[k]) for k in wa), name
    assert csv_rows(straight / "games.csv") == csv_rows(stopped / "games.csv")
    with np.load(straight / "evaluations.npz") as ea, np.load(stopped / "evaluations.npz") as eb:
        assert all(np.array_equal(ea[k], eb[k]) for k in ea.files)
    assert sorted(p.name for p in straight.iterdir()) == sorted(p.name for p in stopped.iterdir())
