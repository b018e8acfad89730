"""Scaled budgets (issue 36, item 3): a set-up that runs fewer games than the study's own budget says so
(``full_games``), and the report labels it wherever it names the set-up."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
import yaml
from test_study_report import _write_results

from sb3_marl_gnn.zoo.study import report as study_report
from sb3_marl_gnn.zoo.study import runner
from sb3_marl_gnn.zoo.study.spec import BUDGETS_FILE, load_study, quick_study, scaled_budgets

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _study(tmp_path: pathlib.Path, **setup_changes) -> pathlib.Path:
    data = yaml.safe_load((ROOT / "zoo_configs" / "studies" / "quick_study.yml").read_text(encoding="utf-8"))
    name = next(iter(data["setups"]))
    data["setups"][name].update(setup_changes)
    path = tmp_path / "study.yml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_full_games_marks_a_scaled_set_up_and_the_quick_study_drops_it(tmp_path):
    study = load_study(_study(tmp_path, games=2500, full_games=10000))
    name = next(iter(study.setups))
    assert scaled_budgets(study) == {name: {"games": 2500, "full_games": 10000}}
    assert scaled_budgets(quick_study(study)) == {}  # the smoke test is no scaled run of the study
    assert scaled_budgets(load_study(_study(tmp_path, games=2500, full_games=2500))) == {}  # not scaled


@pytest.mark.parametrize("value,message", [(100, "cannot be below its games"), ("many", "full_games")])
def test_a_full_budget_below_the_games_or_not_a_number_is_refused(tmp_path, value, message):
    with pytest.raises(ValueError, match=message):
        load_study(_study(tmp_path, games=2500, full_games=value))


def test_the_report_labels_scaled_set_ups_everywhere_it_names_them(tmp_path):
    _write_results(tmp_path / "results.csv", np.random.default_rng(0))
    plain = study_report.write_report(tmp_path, reps=50, seed=1, figures=False)
    assert "scaled" not in plain[0].read_text(encoding="utf-8")
    assert "budgets" not in json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))

    runner.write_budgets(tmp_path, {"3v3_maddpgv2": {"games": 2500, "full_games": 10000},
                                    "9v9_not_run": {"games": 1, "full_games": 2}})  # a set-up without rows
    # write_report reads budgets.json itself; few resamples and no figures keep this a labels test (49 s -> ~1 s)
    study_report.write_report(tmp_path, reps=50, seed=1, figures=False)
    text = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "**Scaled:** `3v3_maddpgv2` ran 2,500 of the study's 10,000 games per run" in text
    assert "9v9_not_run" not in text  # only the set-ups the report covers
    label = "3v3_maddpgv2 (recipe=true) [scaled: 2,500 of 10,000 games]"
    rows = [line for line in text.splitlines() if line.startswith("| 3v3_maddpgv2")]
    assert rows and all(line.startswith(f"| {label} |") for line in rows), rows  # results, P(improvement), CPU
    assert not any("scaled" in line for line in text.splitlines() if line.startswith("| 1v1_maddpg"))
    summary = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    assert summary["budgets"] == {"3v3_maddpgv2": {"games": 2500, "full_games": 10000}}

    runner.write_budgets(tmp_path, {})  # the study file dropped its scaled set-ups: so does the report
    study_report.write_report(tmp_path, reps=50, seed=1, figures=False)
    assert not (tmp_path / BUDGETS_FILE).exists()
    assert "scaled" not in (tmp_path / "report.md").read_text(encoding="utf-8")


def test_a_damaged_budgets_file_names_itself(tmp_path):
    _write_results(tmp_path / "results.csv", np.random.default_rng(0))
    (tmp_path / BUDGETS_FILE).write_text('{"3v3_maddpgv2": {"games": "lots"}}', encoding="utf-8")
    with pytest.raises(ValueError, match=r"budgets.json: expected"):
        study_report.write_report(tmp_path, reps=50, seed=1, figures=False)
