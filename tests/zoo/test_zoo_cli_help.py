"""The command line explains itself: the command list, help texts with defaults, each command's own flags,
--deterministic/--stochastic, --load-checkpoint N (nearest below), --load-last-checkpoint, -uuid, failed
runs (removed or marked), plot's warning about missing run ids, and a short progress display."""

from __future__ import annotations

import argparse
import json
import re

import numpy as np
import pytest
from zoo_args import FAST_TRAIN, SMALL_PARAMS

from sb3_marl_gnn.zoo.cli import COMMANDS, HelpFormatter, _runs, build_parser, main
from sb3_marl_gnn.zoo.enjoy import model_path
from sb3_marl_gnn.zoo.exp_manager import find_run, latest_run_id, run_folder, run_status

ENV = "Defence-1v1-v0"
TRAIN_ONLY = ["--eval-freq", "--save-freq", "--save-freq-games", "--save-replay-buffer", "--progress",
              "--log-interval", "--uuid", "--resume", "--exp-id", "--table-episodes", "--no-plot"]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_top_level_help_lists_every_command_with_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "commands:" in out and "usage: python -m sb3_marl_gnn.zoo [-h] COMMAND" in out
    for name in ("train", "tune", "enjoy", "record-video", "plot", "study"):
        assert re.search(rf"^\s+{re.escape(name)}\b", out, re.M), name
    assert "--n-timesteps" not in out  # not train's help
    assert set(COMMANDS) == set(_subparsers(build_parser()))


@pytest.mark.parametrize("command", ["train", "tune", "enjoy", "record-video", "plot", "study"])
def test_every_flag_has_help_and_shows_its_default(command):
    parser = _subparsers(build_parser())[command]
    assert isinstance(parser.formatter_class, type) and issubclass(parser.formatter_class, HelpFormatter)
    formatter = parser._get_formatter()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        assert action.help, f"{command} {action.option_strings or action.dest} has no help text"
        if action.option_strings:  # (a positional argument is required: no default)
            assert "(default: " in formatter._get_help_string(action), f"{command} {action.option_strings}"
    assert "(default: )" not in parser.format_help()


def test_tune_lists_only_its_flags_and_train_has_tuning_flags(capsys):
    parsers = _subparsers(build_parser())
    tune_help = parsers["tune"].format_help()
    listed = {o for a in parsers["tune"]._actions if a.help != argparse.SUPPRESS for o in a.option_strings}
    for flag in TRAIN_ONLY:
        assert flag not in listed and f"[{flag}" not in tune_help, flag
    for flag in ("--n-trials", "--storage", "--trial-id", "--n-evaluations", "-n N_TIMESTEPS", "-params"):
        assert flag in tune_help, flag
    train_help = parsers["train"].format_help()
    for flag in [*TRAIN_ONLY, "--n-trials", "--allow-other-game", "--eval-env-kwargs"]:
        assert flag in train_help, flag
    # scripts pass the train table/plot switches to tune too: accepted, not listed
    args = build_parser().parse_args(["tune", "--table-episodes", "0", "--no-plot"])
    assert args.table_episodes == 0 and args.no_plot
    with pytest.raises(SystemExit):
        build_parser().parse_args(["tune", "--save-freq", "10"])


def test_deterministic_and_stochastic():
    parse = build_parser().parse_args
    assert parse(["enjoy"]).deterministic is True
    assert parse(["enjoy", "--deterministic"]).deterministic is True
    assert parse(["enjoy", "--stochastic"]).deterministic is False
    assert parse(["record-video", "--stochastic"]).deterministic is False
    with pytest.raises(SystemExit):
        parse(["enjoy", "--stochastic", "--deterministic"])
    with pytest.raises(SystemExit):
        parse(["enjoy", "--load-best", "--load-last-checkpoint"])
    with pytest.raises(SystemExit):
        parse(["enjoy", "-n", "0"])


def _fake_run(base, name, steps=(), status=None):
    path = base / name
    (path / ENV).mkdir(parents=True)
    (path / f"{ENV}.zip").write_bytes(b"x")
    for s in steps:
        (path / f"rl_model_{s}_steps.zip").write_bytes(b"x")
    if status:
        (path / "status.json").write_text(json.dumps({"status": status}))
    return path


def _enjoy_args(folder, *extra):
    return build_parser().parse_args(["enjoy", "--algo", "maddpg", "--env", ENV, "-f", str(folder), *extra])


def test_load_checkpoint_takes_the_nearest_below_and_says_so(tmp_path, capsys):
    base = tmp_path / "maddpg"
    run = _fake_run(base, f"{ENV}_1", steps=(496, 992, 1488, 1984))
    assert model_path(_enjoy_args(tmp_path, "--load-checkpoint", "992"))[1] == run / "rl_model_992_steps.zip"
    assert capsys.readouterr().out == ""
    assert model_path(_enjoy_args(tmp_path, "--load-checkpoint", "2000"))[1] == run / "rl_model_1984_steps.zip"
    assert "nearest below, rl_model_1984_steps.zip" in capsys.readouterr().out
    assert model_path(_enjoy_args(tmp_path, "--load-last-checkpoint"))[1] == run / "rl_model_1984_steps.zip"
    with pytest.raises(ValueError, match="no checkpoint at or below 400 timesteps"):
        model_path(_enjoy_args(tmp_path, "--load-checkpoint", "400"))
    _fake_run(base, f"{ENV}_2")
    with pytest.raises(ValueError, match="--load-last-checkpoint: .* has no checkpoint"):
        model_path(_enjoy_args(tmp_path, "--load-last-checkpoint"))


def test_latest_skips_failed_runs_and_uuid_runs_count(tmp_path, capsys):
    base = tmp_path / "maddpg"
    good = _fake_run(base, f"{ENV}_1", status="finished")
    bad = _fake_run(base, f"{ENV}_2", status="failed")
    assert run_status(bad)["status"] == "failed"
    assert run_folder(tmp_path, "maddpg", ENV) == bad  # --resume's latest: every run
    assert run_folder(tmp_path, "maddpg", ENV, skip_failed=True) == good
    assert model_path(_enjoy_args(tmp_path))[0] == good
    assert "skipping the failed" in capsys.readouterr().out
    uid = _fake_run(base, f"{ENV}_3_12345678-abcd-4abc-8abc-123456789abc")
    assert latest_run_id(base, ENV) == 3 and find_run(base, ENV, 3) == uid
    assert model_path(_enjoy_args(tmp_path))[0] == uid


def test_plot_warns_about_run_ids_it_did_not_find(tmp_path):
    base = tmp_path / "maddpg"
    _fake_run(base, f"{ENV}_1")
    _fake_run(base, f"{ENV}_3")
    args = build_parser().parse_args(["plot", "-f", str(tmp_path), "--algo", "maddpg", "--env", ENV,
                                      "--exp-ids", "1", "2", "3", "4"])
    with pytest.warns(UserWarning, match=r"has no run 2, 4 "):
        groups = _runs(args)
    assert [p.name for p in groups[f"maddpg {ENV}"]] == [f"{ENV}_1", f"{ENV}_3"]


def test_failed_train_leaves_no_empty_run_folder(tmp_path):
    """Whether the bad key is caught before the folder is made or after, no empty run folder stays."""
    with pytest.raises(ValueError, match="max_cycle"):
        main(["train", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "--env-kwargs", "max_cycle:10"])
    assert not list(tmp_path.glob(f"maddpg/{ENV}_*"))


def test_failed_train_with_output_is_marked_failed(tmp_path, monkeypatch):
    """A run that raised after writing a model keeps its files and is marked failed (enjoy skips it)."""
    from sb3_marl_gnn.zoo import exp_manager

    def broken(self, path):
        (path / "best_model.zip").write_bytes(b"x")  # something worth keeping
        raise ValueError("broken on purpose")

    monkeypatch.setattr(exp_manager.ExperimentManager, "_train", broken)
    with pytest.raises(ValueError, match="broken on purpose"):
        main(["train", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path)])
    run = tmp_path / "maddpg" / f"{ENV}_1"
    status = run_status(run)
    assert status["status"] == "failed" and "broken on purpose" in status["error"]
    assert (run / "best_model.zip").is_file()


def test_train_prints_a_short_progress_display(tmp_path, capsys):
    """--verbose 1: a line per evaluation / tenth with the interim win rate and the time left, no SB3 tables;
    --save-freq's default writes four checkpoints; --eval-env-kwargs, -uuid and --log-interval are taken."""
    summary = main(["train", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "-n", "320", "--eval-freq",
                    "160", *FAST_TRAIN, "--verbose", "1", "--eval-env-kwargs", "max_cycles:4", "-uuid",
                    "--log-interval", "1", "-params", *SMALL_PARAMS, "n_envs:4"])
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("[")]
    assert 5 <= len(lines) <= 14, out
    assert "| time/" not in out and "Using cpu device" not in out
    assert re.search(r"100%\s+320/320 steps \| eval blue \d\.\d\d \(best \d\.\d\d\) \|", lines[-1]), lines[-1]
    assert re.search(r"elapsed, ~\d+:\d\d left", lines[0])
    path = summary["path"]
    assert re.fullmatch(rf"{ENV}_1_[0-9a-f-]{{36}}", path.name)
    assert len(list(path.glob("rl_model_*_steps.zip"))) == 4
    evaluations = np.load(path / "evaluations.npz")
    assert evaluations["blue_episode_length"].max() <= 4  # the evaluation env's max_cycles


def test_trained_agent_on_another_game_needs_allow_other_game(tmp_path):
    common = ["train", "--algo", "maddpg", "--env", ENV, "-f", str(tmp_path), "-n", "96", "--eval-freq", "-1",
              "--save-freq", "-1", "--table-episodes", "0", "--no-plot", "--verbose", "0"]
    first = main([*common, "--env-kwargs", "max_cycles:10", "-params", *SMALL_PARAMS, "n_envs:2"])
    model = str(first["path"] / f"{ENV}.zip")
    with pytest.raises(ValueError, match="allow_other_game|differs"):
        main([*common, "-i", model, "--env-kwargs", "max_cycles:12", "-params", "n_envs:2"])
    assert latest_run_id(tmp_path / "maddpg", ENV) == 1  # the failed run's folder is gone
    second = main([*common, "-i", model, "--env-kwargs", "max_cycles:12", "--allow-other-game", "-params",
                   "n_envs:2"])
    assert second["model"].num_timesteps == 192
