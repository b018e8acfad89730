"""benchmarks/learning_curve.py's curve(): JSON lines per evaluation and an exact resume from its checkpoint."""

from __future__ import annotations

import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = {"learning_starts": 64, "batch_size": 32, "gradient_steps": -1}


def _module():
    spec = importlib.util.spec_from_file_location("learning_curve", ROOT / "benchmarks" / "learning_curve.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_curve_writes_rows_and_resumes_from_its_checkpoint(tmp_path):
    curve = _module().curve
    common = dict(team="blue", opponent="heuristic", seed=3, chunk=320, policy="MlpCriticPolicy", n_eval=20,
                  n_envs=4, env_kwargs={"blue_pursuit_shaping": 1.0})
    straight = curve(chunks=2, out=tmp_path / "straight.jsonl", **common, **TINY)
    first = curve(chunks=1, out=tmp_path / "split.jsonl", checkpoint_dir=tmp_path / "ckpt", **common, **TINY)
    resumed = curve(chunks=2, out=tmp_path / "split.jsonl", checkpoint_dir=tmp_path / "ckpt", **common, **TINY)
    assert len(straight) == 3 and resumed[:2] == first and resumed == straight
    rows = [json.loads(line) for line in (tmp_path / "split.jsonl").read_text().splitlines()]
    assert [r["timesteps"] for r in rows] == [0, 320, 640]
    assert rows[-1]["games"] > 0 and rows[-1]["train_cpu_s"] > 0 and rows[-1]["q_mean"] is not None
    assert rows[-1]["env_kwargs"] == {"blue_pursuit_shaping": 1.0}


def test_mappo_curve_counts_games_and_resumes_exactly(tmp_path):
    curve = _module().curve
    common = dict(team="blue", opponent="heuristic", seed=1, chunk=256, policy="MlpCriticPolicy", n_eval=20,
                  n_envs=4, algo="mappo", n_steps=32, batch_size=32)
    straight = curve(chunks=2, out=tmp_path / "straight.jsonl", **common)
    curve(chunks=1, checkpoint_dir=tmp_path / "ckpt", out=tmp_path / "split.jsonl", **common)
    resumed = curve(chunks=2, checkpoint_dir=tmp_path / "ckpt", out=tmp_path / "split.jsonl", **common)
    assert resumed == straight
    rows = [json.loads(line) for line in (tmp_path / "straight.jsonl").read_text().splitlines()]
    # 4 copies x 2 drones x 32 steps per rollout: chunks of 256 timesteps are one rollout each.
    assert [r["timesteps"] for r in rows] == [0, 256, 512]
    # MAPPO counts finished games as MADDPG does: 1v1 games last at most 30 steps, so 128 copy-steps
    # per chunk hold at least 4 games and at most 128.
    assert 4 <= rows[1]["games"] <= 128 and rows[2]["games"] > rows[1]["games"]
    split = [json.loads(line) for line in (tmp_path / "split.jsonl").read_text().splitlines()]
    assert [r["games"] for r in split] == [r["games"] for r in rows]


def test_both_teams_curve_evaluates_each_team_against_the_scripted_other_and_resumes(tmp_path):
    curve = _module().curve
    common = dict(team="both", opponent="heuristic", seed=2, chunk=320, policy="MlpCriticPolicy", n_eval=20,
                  n_envs=4, n_blue=2, n_red=2)
    straight = curve(chunks=2, out=tmp_path / "straight.jsonl", **common, **TINY)
    curve(chunks=1, out=tmp_path / "split.jsonl", checkpoint_dir=tmp_path / "ckpt", **common, **TINY)
    resumed = curve(chunks=2, out=tmp_path / "split.jsonl", checkpoint_dir=tmp_path / "ckpt", **common, **TINY)
    assert resumed == straight
    rows = [json.loads(line) for line in (tmp_path / "split.jsonl").read_text().splitlines()]
    # One row per team per evaluation, both teams at the same timesteps.
    assert [(r["team"], r["timesteps"]) for r in rows] == [(t, n) for n in (0, 320, 640) for t in ("blue", "red")]
    for blue, red in zip(rows[::2], rows[1::2]):
        assert blue["learning_teams"] == red["learning_teams"] == "both"
        # The curve's value is the mean of the two rates against the scripted opponents (the tuner's objective).
        assert resumed[rows.index(blue) // 2] == pytest.approx((blue["win_rate"] + red["win_rate"]) / 2)
        # Head-to-head, a team's wins and the other's cannot exceed all the games.
        assert 0.0 <= blue["h2h_win_rate"] + red["h2h_win_rate"] <= 1.0
    # After training both teams have their own saturation and critic values logged.
    assert rows[-1]["q_mean"] is not None and rows[-2]["q_mean"] is not None


def test_plot_curves_table_cuts_the_grid_at_x_max_and_blanks_unreached_points():
    spec = importlib.util.spec_from_file_location("plot_curves", ROOT / "benchmarks" / "plot_curves.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rows = [{"seed": 0, "games": g, "win_rate": g / 100, "train_s": 1.0} for g in (0, 50, 100)]
    groups = {"a": {0: rows}, "b": {0: rows[:2]}}  # b stops at 50 games
    text = module.table(groups, "games", n_points=3, hi=80.0)
    lines = text.splitlines()
    assert lines[0].startswith("| games | 0 | 40 | 80 |")
    assert lines[2].startswith("| a (1 seeds) | 0.00 ± 0.00 | 0.40 ± 0.00 | 0.80 ± 0.00 |")
    assert lines[3].startswith("| b (1 seeds) | 0.00 ± 0.00 | 0.40 ± 0.00 |  |")
    for bad in (["--x-max", "games"], ["--x-max", "foo=3"], ["--x-max", "games=-1"], ["--points", "1"]):
        with pytest.raises(SystemExit) as exit_:
            module.main([*bad, "--quick"])
        assert exit_.value.code == 2, bad  # argparse's usage error
