"""The study report: a synthetic results.csv (contract layout) -> report.md, report.json, marl_eval.json, figures.

The intervals the report gives are recomputed here directly with rliable from the CSV (not through the
report's code), and must agree to floating-point precision.
"""

from __future__ import annotations

import csv
import io
import json
import pathlib

import numpy as np
import pytest

from sb3_marl_gnn.zoo.study import report as study_report
from sb3_marl_gnn.zoo.study.report import GRAPH_CRITIC, MLP_CRITIC
from sb3_marl_gnn.zoo.study.results import COLUMNS

REPS = 300
SEED = 7
K = 5  # interim evaluations per run
#: (setup, env_id, algo, variant, both teams learn, graph critic's win-rate mean, MLP critic's)
SETUPS = [("1v1_maddpg", "Defence-1v1-v0", "maddpg", "", True, 0.75, 0.35),
          ("2v2_maddpgv2", "Defence-2v2-v0", "maddpgv2", "", True, 0.5, 0.5),
          ("3v3_maddpgv2", "Defence-3v3-v0", "maddpgv2", "recipe=true", False, 0.6, 0.4)]
SEEDS = {GRAPH_CRITIC: list(range(6)), MLP_CRITIC: list(range(5))}


def _write_results(path: pathlib.Path, rng: np.random.Generator, drop: str | None = None,
                   setups: list[tuple] = SETUPS) -> None:
    """A results.csv in the contract's layout and order: known win-rate distributions per set-up and critic."""
    rows = []
    for setup, env_id, algo, variant, both, graph_mean, mlp_mean in setups:
        teams = ["blue", "red"] if both else ["blue"]
        opponents = ["heuristic", "head_to_head"] if both else ["heuristic"]
        for critic, seeds in SEEDS.items():
            level = graph_mean if critic == GRAPH_CRITIC else mlp_mean
            for seed in seeds:
                run_id = f"{setup}/{critic}/{variant or 'default'}/seed_{seed}"
                cpu_per_game = 0.02 * (2.0 if critic == GRAPH_CRITIC else 1.0) * (1 + 0.1 * rng.random())
                evals = [("interim", i, 100 * (i + 1), 20) for i in range(K)]
                evals += [("final", -1, 100 * K, 1000), ("absolute", -1, 100 * K, 200)]
                for kind, index, games, n in evals:
                    progress = games / (100 * K)
                    for team in teams:
                        for opponent in opponents:
                            values = {"win_rate": float(np.clip(level * progress + 0.08 * rng.standard_normal(), 0, 1)),
                                      "exit_rate": float(np.clip(0.3 * (1 - progress) + 0.05 * rng.random(), 0, 1)),
                                      "collisions_opponents": float(0.1 * rng.random())}
                            for metric, value in values.items():
                                rows.append({"study": "synthetic", "setup": setup, "env_id": env_id, "algo": algo,
                                             "critic": critic, "variant": variant, "seed": seed, "run_id": run_id,
                                             "team": team, "opponent": opponent, "kind": kind, "eval_index": index,
                                             "games": games, "timesteps": games * 30,
                                             "cpu_seconds": repr(cpu_per_game * games), "metric": metric,
                                             "value": repr(value), "n_episodes": n})
    rows.sort(key=lambda r: (r["setup"], r["critic"], r["variant"], r["seed"], r["kind"], r["eval_index"],
                             r["team"], r["opponent"], r["metric"]))
    columns = [c for c in COLUMNS if c != drop]
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> tuple[pathlib.Path, list[pathlib.Path]]:
    """Three set-ups' report without figures (drawing is the slow part: :func:`test_report_files_and_figures`)."""
    folder = tmp_path_factory.mktemp("study")
    _write_results(folder / "results.csv", np.random.default_rng(0))
    return folder, study_report.write_report(folder, reps=REPS, seed=SEED, figures=False)


def _csv_matrix(folder: pathlib.Path, setup: str, critic: str, kind: str, opponent: str,
                columns: list[tuple[str, str]]) -> np.ndarray:
    """The (n_runs, n_columns) scores read straight from the CSV (not through the report's code)."""
    cells: dict[int, dict[tuple[str, str], float]] = {}
    with open(folder / "results.csv", newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            if (r["setup"], r["critic"], r["kind"], r["opponent"]) == (setup, critic, kind, opponent):
                cells.setdefault(int(r["seed"]), {})[(r["team"], r["metric"])] = float(r["value"])
    return np.array([[cells[s][c] for c in columns] for s in sorted(cells)])


def test_report_tables(study):
    folder, written = study
    assert [p.name for p in written] == ["report.md", "report.json", "marl_eval.json"]
    report = (folder / "report.md").read_text()
    assert "## Final evaluation, against the scripted opponent" in report
    assert "## Absolute evaluation, against each other (head to head)" in report
    assert "## Probability of improvement of the graph critic over the MLP critic" in report
    assert "| 3v3_maddpgv2 (recipe=true) | graph critic | 6 | blue |" in report
    assert "| 1v1_maddpg | MLP critic | 5 (5) | 500 |" in report  # CPU table: runs (finished), games per run


def test_at_a_glance_table(study):
    """One row per arm of the final policies' IQMs, each the cell of report.json's aggregate it names."""
    folder, _ = study
    report = (folder / "report.md").read_text()
    summary = json.loads((folder / "report.json").read_text())
    section = report.split("## At a glance: final policies")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == 6  # 3 set-ups x 2 critics
    final = {(a["setup"], a["critic"], a["opponent"], a["team"], a["metric"]): a
             for a in summary["aggregates"] if a["kind"] == "final"}
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        setup = cells[0].split(" ")[0]
        critic = GRAPH_CRITIC if cells[1] == "graph critic" else MLP_CRITIC
        assert int(cells[2]) == len(SEEDS[critic])
        for value, (_, opponent, team, metric) in zip(cells[3:], study_report.GLANCE_COLUMNS):
            a = final.get((setup, critic, opponent, team, metric))
            if a is None:  # blue alone learns in 3v3_maddpgv2 here: no head to head, no red
                assert value == "-" and setup == "3v3_maddpgv2"
            else:
                iqm = a["iqm"]
                assert value == f"{iqm['point']:.2f} [{iqm['low']:.2f}, {iqm['high']:.2f}]"


def test_at_a_glance_without_head_to_head(tmp_path):
    """A study where only blue learns: the table has its scripted-opponent columns only."""
    _write_results(tmp_path / "results.csv", np.random.default_rng(2), setups=SETUPS[2:])
    study_report.write_report(tmp_path, reps=20, seed=SEED, figures=False)
    section = (tmp_path / "report.md").read_text().split("## At a glance: final policies")[1].split("\n## ")[0]
    assert "| set-up | critic | runs | vs scripted: blue wins |\n" in section
    assert "head to head" not in section


def _check_figure(paths: list[pathlib.Path]) -> None:
    assert [p.suffix for p in paths] == [".png", ".svg"]
    png, svg = paths
    assert png.stat().st_size > 2000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert svg.stat().st_size > 2000 and b"<svg" in svg.read_bytes()[:2000]


def test_figures(study, tmp_path):
    # One figure of each kind (drawing is the slow part; test_report_writes_every_figure draws them all).
    folder, _ = study
    rows = study_report.read_results(folder)
    summary = json.loads((folder / "report.json").read_text())
    _check_figure(study_report.plot_bars(summary, tmp_path / "bars", "final", "heuristic"))
    _check_figure(study_report.plot_curves(rows, "1v1_maddpg", "", "head_to_head", tmp_path / "curves", 50, SEED, 0.95))
    _check_figure(study_report.plot_poi(summary, tmp_path / "poi"))
    _check_figure(study_report.plot_profiles(rows, tmp_path / "profiles", 50, SEED, 0.95))
    # No head-to-head curves for a set-up where one team learns.
    assert study_report.plot_curves(rows, "3v3_maddpgv2", "recipe=true", "head_to_head", tmp_path / "none", 50,
                                    SEED, 0.95) == []


@pytest.mark.slow
def test_report_writes_every_figure(tmp_path):
    _write_results(tmp_path / "results.csv", np.random.default_rng(2), setups=[SETUPS[0], SETUPS[2]])
    written = study_report.write_report(tmp_path, reps=50, seed=SEED)
    for stem in ("bars_final_heuristic", "bars_absolute_heuristic", "bars_final_head_to_head",
                 "bars_absolute_head_to_head", "curves_1v1_maddpg_heuristic", "curves_1v1_maddpg_head_to_head",
                 "curves_3v3_maddpgv2_recipe_true_heuristic", "probability_of_improvement", "performance_profiles"):
        paths = [tmp_path / "figures" / f"{stem}{suffix}" for suffix in (".png", ".svg")]
        assert all(p in written for p in paths), stem
        _check_figure(paths)
    assert not (tmp_path / "figures" / "curves_3v3_maddpgv2_recipe_true_head_to_head.png").exists()
    report = (tmp_path / "report.md").read_text()
    assert "![probability_of_improvement](figures/probability_of_improvement.png)" in report


def test_report_intervals_agree_with_rliable(study):
    from rliable import library, metrics

    folder, _ = study
    summary = json.loads((folder / "report.json").read_text())
    assert summary["settings"]["reps"] == REPS and summary["settings"]["seed"] == SEED
    columns = [(t, m) for t in ("blue", "red") for m in ("win_rate", "exit_rate", "collisions_opponents")]
    scores = _csv_matrix(folder, "1v1_maddpg", MLP_CRITIC, "final", "heuristic", columns)
    assert scores.shape == (5, 6)
    np.random.seed(SEED)
    point, ci = library.get_interval_estimates(
        {"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s[:, j]) for j in range(s.shape[1])]), reps=REPS)
    np.random.seed(SEED)
    mean_point, mean_ci = library.get_interval_estimates(
        {"x": scores}, lambda s: np.array([metrics.aggregate_mean(s[:, j:j + 1]) for j in range(s.shape[1])]),
        reps=REPS)
    got = {(a["team"], a["metric"]): a for a in summary["aggregates"]
           if (a["setup"], a["critic"], a["kind"], a["opponent"]) == ("1v1_maddpg", MLP_CRITIC, "final", "heuristic")}
    for j, col in enumerate(columns):
        a = got[col]
        assert a["n_runs"] == 5 and a["seeds"] == list(range(5))
        np.testing.assert_allclose([a["iqm"]["point"], a["iqm"]["low"], a["iqm"]["high"]],
                                   [point["x"][j], ci["x"][0][j], ci["x"][1][j]], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([a["mean"]["point"], a["mean"]["low"], a["mean"]["high"]],
                                   [mean_point["x"][j], mean_ci["x"][0][j], mean_ci["x"][1][j]], rtol=1e-12, atol=1e-12)
        assert a["iqm"]["low"] <= a["iqm"]["point"] <= a["iqm"]["high"]
    # The probability of improvement, per set-up, recomputed.
    wins = [("blue", "win_rate"), ("red", "win_rate")]
    x = _csv_matrix(folder, "1v1_maddpg", GRAPH_CRITIC, "final", "heuristic", wins)
    y = _csv_matrix(folder, "1v1_maddpg", MLP_CRITIC, "final", "heuristic", wins)
    np.random.seed(SEED)
    p_point, p_ci = library.get_interval_estimates(
        {"p": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=REPS)
    poi = {(p["setup"], p["kind"]): p for p in summary["probability_of_improvement"]}
    got_poi = poi[("1v1_maddpg", "final")]
    assert got_poi["teams"] == ["blue", "red"] and (got_poi["n_runs_x"], got_poi["n_runs_y"]) == (6, 5)
    np.testing.assert_allclose([got_poi["poi"]["point"], got_poi["poi"]["low"], got_poi["poi"]["high"]],
                               [float(p_point["p"][0]), p_ci["p"][0][0], p_ci["p"][1][0]], rtol=1e-12)
    # Known distributions: the graph critic is clearly better at 1v1 and 3v3, no different at 2v2.
    assert got_poi["poi"]["point"] > 0.9 and got_poi["poi"]["low"] > 0.5
    assert poi[("3v3_maddpgv2", "final")]["poi"]["low"] > 0.5
    assert poi[("2v2_maddpgv2", "final")]["poi"]["low"] < 0.5 < poi[("2v2_maddpgv2", "final")]["poi"]["high"]
    # CPU seconds per run: the synthetic graph critic costs twice the MLP critic's.
    cpu = {(c["setup"], c["critic"]): c for c in summary["cpu"]}
    ratio = cpu[("1v1_maddpg", GRAPH_CRITIC)]["cpu_seconds_mean"] / cpu[("1v1_maddpg", MLP_CRITIC)]["cpu_seconds_mean"]
    assert 1.7 < ratio < 2.3 and cpu[("1v1_maddpg", GRAPH_CRITIC)]["finished"] == 6
    assert got_poi["cpu_ratio"] == pytest.approx(ratio)


def test_report_is_reproducible(study, tmp_path):
    folder, _ = study
    (tmp_path / "results.csv").write_bytes((folder / "results.csv").read_bytes())
    study_report.write_report(tmp_path, reps=REPS, seed=SEED, figures=False)
    assert (tmp_path / "report.json").read_text() == (folder / "report.json").read_text()
    assert (tmp_path / "marl_eval.json").read_text() == (folder / "marl_eval.json").read_text()


def test_marl_eval_json_layout(study):
    folder, _ = study
    data = json.loads((folder / "marl_eval.json").read_text())
    assert list(data) == ["defence"]
    tasks = data["defence"]
    assert set(tasks) == {"defence-1v1-v0_1v1_maddpg", "defence-2v2-v0_2v2_maddpgv2", "defence-3v3-v0_3v3_maddpgv2"}
    algorithms = tasks["defence-1v1-v0_1v1_maddpg"]
    assert set(algorithms) == {"maddpg_GnnCriticPolicy", "maddpg_MlpCriticPolicy"}
    assert set(tasks["defence-3v3-v0_3v3_maddpgv2"]) == {"maddpgv2_GnnCriticPolicy_recipe=true",
                                                        "maddpgv2_MlpCriticPolicy_recipe=true"}
    runs = algorithms["maddpg_MlpCriticPolicy"]
    assert list(runs) == [str(s) for s in SEEDS[MLP_CRITIC]]
    steps = runs["0"]
    # marl-eval reads the interim steps in order and the absolute metrics as the last key.
    assert list(steps) == [f"step_{i}" for i in range(K)] + ["absolute_metrics"]
    metrics = {f"{t}_{m}{o}" for t in ("blue", "red") for m in ("win_rate", "exit_rate", "collisions_opponents")
               for o in ("", "_head_to_head")}
    for i in range(K):
        assert steps[f"step_{i}"]["step_count"] == 100 * (i + 1)
        assert set(steps[f"step_{i}"]) == metrics | {"step_count"}
        assert all(isinstance(v, list) and len(v) == 1 for k, v in steps[f"step_{i}"].items() if k != "step_count")
    assert set(steps["absolute_metrics"]) == metrics
    # The values are the CSV's interim rows.
    with open(folder / "results.csv", newline="", encoding="utf-8") as f:
        row = next(r for r in csv.DictReader(f) if r["setup"] == "1v1_maddpg" and r["critic"] == MLP_CRITIC
                   and r["seed"] == "0" and r["kind"] == "interim" and r["eval_index"] == "2" and r["team"] == "red"
                   and r["opponent"] == "head_to_head" and r["metric"] == "exit_rate")
    assert steps["step_2"]["red_exit_rate_head_to_head"] == [float(row["value"])]


def test_missing_column_and_bad_values(tmp_path):
    _write_results(tmp_path / "results.csv", np.random.default_rng(1), drop="cpu_seconds")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['cpu_seconds'\]"):
        study_report.write_report(tmp_path, reps=REPS)
    with pytest.raises(ValueError, match="not found"):
        study_report.write_report(tmp_path / "nowhere")
    text = (tmp_path / "results.csv").read_text().splitlines()
    header = ",".join(COLUMNS)
    good = ("s,1v1,Defence-1v1-v0,maddpg,GnnCriticPolicy,,0,1v1/GnnCriticPolicy/default/seed_0,blue,heuristic,final,"
            "-1,100,3000,1.5,win_rate,0.5,1000")
    del text
    (tmp_path / "results.csv").write_text(f"{header}\n{good}\n{good}\n")
    with pytest.raises(ValueError, match="appears twice"):
        study_report.read_results(tmp_path)
    (tmp_path / "results.csv").write_text(f"{header}\n{good.replace('final', 'finale')}\n")
    with pytest.raises(ValueError, match=r"results.csv:2: kind 'finale' is not one of"):
        study_report.read_results(tmp_path)
    (tmp_path / "results.csv").write_text(f"{header}\n{good.replace(',0.5,', ',half,')}\n")
    with pytest.raises(ValueError, match="results.csv:2"):
        study_report.read_results(tmp_path)
    (tmp_path / "results.csv").write_text(f"{header}\n")
    with pytest.raises(ValueError, match="no results yet"):
        study_report.read_results(tmp_path)


def test_main_writes_report(study, tmp_path, capsys):
    folder, _ = study
    (tmp_path / "results.csv").write_bytes((folder / "results.csv").read_bytes())
    assert study_report.main([str(tmp_path), "--reps", "50", "--no-figures"]) == 0
    assert (tmp_path / "report.md").is_file() and "report.md" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        study_report.main([str(tmp_path / "missing")])


def test_a_study_in_progress(study, tmp_path):
    # Only interim rows yet, and one run short of the others: the report still writes, counting what is there.
    folder, _ = study
    with open(folder / "results.csv", newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if r["kind"] == "interim" and not (r["seed"] == "0" and r["eval_index"] == "4")]
    with open(tmp_path / "results.csv", "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(COLUMNS))
        writer.writeheader()
        writer.writerows(rows)
    study_report.write_report(tmp_path, reps=50, figures=False)
    summary = json.loads((tmp_path / "report.json").read_text())
    assert summary["aggregates"] == [] and summary["probability_of_improvement"] == []
    assert all(c["finished"] == 0 for c in summary["cpu"])
    parsed = study_report.read_results(tmp_path)
    curves, games, _, seeds, _ = study_report.curve_tensor(parsed, ("1v1_maddpg", "", GRAPH_CRITIC), "heuristic")
    assert seeds == [1, 2, 3, 4, 5] and curves.shape == (5, 6, K) and games.tolist() == [100, 200, 300, 400, 500]


def _stages(steps: list[study_report.ReportStep]) -> list[str]:
    """The stages in the order they were reported (each once)."""
    return [s.stage for i, s in enumerate(steps) if i == 0 or steps[i - 1].stage != s.stage]


def test_report_reports_its_stages_in_order(study, tmp_path):
    folder, _ = study
    (tmp_path / "results.csv").write_bytes((folder / "results.csv").read_bytes())
    steps: list[study_report.ReportStep] = []
    study_report.write_report(tmp_path, reps=REPS, seed=SEED, figures=False, progress=steps.append)
    assert _stages(steps) == ["intervals", "files", "done"]
    n_arms = sum(len(SEEDS) for _ in SETUPS)  # each set-up has both critics
    for stage in ("intervals", "files"):
        seen = [s for s in steps if s.stage == stage]
        # 0, 1, ..., total: one step per item (intervals: per arm x kind x opponent, per set-up x kind for the
        # probability of improvement)
        assert [s.done for s in seen] == list(range(seen[0].total + 1)), stage
    assert next(s.total for s in steps if s.stage == "intervals") == n_arms * 2 * 2 + len(SETUPS) * 2
    assert next(s.total for s in steps if s.stage == "files") == 3
    elapsed = [s.elapsed for s in steps]
    assert elapsed == sorted(elapsed) and elapsed[0] >= 0
    # reporting the progress does not change the report
    assert (tmp_path / "report.json").read_bytes() == (folder / "report.json").read_bytes()


@pytest.mark.slow
def test_report_with_figures_reports_each_figure(tmp_path):
    _write_results(tmp_path / "results.csv", np.random.default_rng(2), setups=[SETUPS[0]])
    steps: list[study_report.ReportStep] = []
    study_report.write_report(tmp_path, reps=50, seed=SEED, progress=steps.append)
    assert _stages(steps) == ["intervals", "figures", "files", "done"]
    figures = [s for s in steps if s.stage == "figures"]
    # bars: 2 kinds x 2 opponents; curves: 1 set-up x 2 opponents; the probability of improvement; the profiles
    assert figures[0].total == 4 + 2 + 1 + 1 and [s.done for s in figures] == list(range(9))


def test_progress_printer_prints_each_stage_and_then_at_most_every_few_seconds():
    clock = iter([0.0, 1.0, 2.0, 20.0, 21.0, 22.0, 40.0])
    out = io.StringIO()
    printer = study_report.ProgressPrinter(out, every=15.0, prefix="[x]", clock=lambda: next(clock))
    R = study_report.ReportStep
    for step in [R("intervals", 0, 4, 0.0), R("intervals", 1, 4, 1.0), R("intervals", 2, 4, 2.0),
                 R("intervals", 3, 4, 20.0), R("figures", 0, 2, 21.0), R("figures", 1, 2, 22.0),
                 R("done", 0, 0, 130.0)]:
        printer(step)
    lines = out.getvalue().splitlines()
    # the stage starts, the step 15 s after the last line, and the end; not the steps in between
    assert [line.split()[1] for line in lines] == ["bootstrap", "bootstrap", "figures", "written"], lines
    assert "0/4" in lines[0] and "3/4" in lines[1] and "0/2" in lines[2]
    assert "20 s so far" in lines[1] and lines[3] == "[x] written in 2 min 10 s"


def test_runner_passes_its_output_to_the_report(tmp_path, monkeypatch):
    from sb3_marl_gnn.zoo.study import runner

    calls = []
    monkeypatch.setattr(study_report, "write_report", lambda folder, progress: calls.append((folder, progress)))
    out = io.StringIO()
    runner._report(tmp_path / "my_study", out)
    (folder, progress), = calls
    progress(study_report.ReportStep("intervals", 0, 7, 0.0))
    assert out.getvalue().startswith("[study my_study] report: bootstrap intervals 0/7")


@pytest.mark.parametrize("seconds,text", [(0, "0.0 CPU seconds"), (4.26, "4.3 CPU seconds"),
                                          (42.4, "42 CPU seconds"), (59.4, "59 CPU seconds"),
                                          (750, "12.5 CPU minutes"), (3599, "60.0 CPU minutes"),
                                          (3600, "1.00 CPU-hours"), (8460, "2.35 CPU-hours")])
def test_cpu_time_is_in_seconds_or_minutes_below_an_hour(seconds, text):
    assert study_report.format_cpu_time(seconds) == text


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "3", None, True])
def test_cpu_time_refuses_what_is_not_a_duration(bad):
    with pytest.raises(ValueError, match="finite number of seconds"):
        study_report.format_cpu_time(bad)


@pytest.mark.parametrize("seconds,text", [(0.44, "0.4 s"), (42, "42 s"), (60, "1 min"), (200, "3 min 20 s"),
                                          (7200, "2.00 h")])
def test_durations_read_naturally(seconds, text):
    assert study_report.format_duration(seconds) == text


def test_a_small_study_reports_cpu_time_below_an_hour_in_minutes(study):
    folder, _ = study
    report = (folder / "report.md").read_text()
    total = sum(c["cpu_seconds_total"] for c in json.loads((folder / "report.json").read_text())["cpu"])
    assert 60 <= total < 3600  # the synthetic study: minutes
    assert f"CPU time of the whole study so far: {total / 60:.1f} CPU minutes." in report
    assert "CPU-hours" not in report
