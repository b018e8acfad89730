"""Merging study folders' results.csv into one report (``report STUDY_DIR --merge A B``, zoo/study/merge.py).

The property that matters: a study's rows split over two folders and merged give the same report as the
whole file, and what would make the merged report wrong (a run twice, two studies, two budgets, a damaged
file) is refused before anything is written.
"""

from __future__ import annotations

import csv
import json
import pathlib

import numpy as np
import pytest
from test_study_report import SETUPS, _write_results

from sb3_marl_gnn.zoo.study import report as study_report
from sb3_marl_gnn.zoo.study.merge import MERGE_FILE, merge_results
from sb3_marl_gnn.zoo.study.results import write_results

REPS = 20
SEED = 3


def _rows(path: pathlib.Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        data = list(csv.reader(f))
    return data[0], data[1:]


def _write_part(folder: pathlib.Path, header: list[str], rows: list[list[str]], record: bool = True) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "results.csv", "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
    if record:  # the record the runner writes beside a study's results.csv (rewritten with typed rows)
        from sb3_marl_gnn.zoo.study.results import read_results

        write_results(folder / "results.csv", read_results(folder / "results.csv"))


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> pathlib.Path:
    folder = tmp_path_factory.mktemp("whole")
    _write_results(folder / "results.csv", np.random.default_rng(1), setups=SETUPS[:2])
    return folder


def _split(whole: pathlib.Path, tmp: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """The whole file's rows as two folders, by set-up (the first set-up in one, the rest in the other)."""
    header, rows = _rows(whole / "results.csv")
    col = header.index("setup")
    first = SETUPS[0][0]
    a, b = tmp / "part_a", tmp / "part_b"
    _write_part(a, header, [r for r in rows if r[col] == first])
    _write_part(b, header, [r for r in rows if r[col] != first], record=False)  # an older folder: no record
    return a, b


def test_merged_parts_report_as_the_whole(whole, tmp_path):
    a, b = _split(whole, tmp_path)
    out = tmp_path / "merged"
    summary = merge_results([a, b], out)
    assert summary["runs"] == 2 * 11 and summary["study"] == "synthetic"  # 2 set-ups x (6 + 5) seeds
    assert [s["runs"] for s in summary["sources"]] == [11, 11]
    assert json.loads((out / MERGE_FILE).read_text())["rows"] == summary["rows"]
    # Field for field the whole file (sorted the way the runner sorts it), so the report over the merge is the
    # whole study's report (the report of one file is reproducible: test_study_report.py).
    assert _rows(out / "results.csv") == _rows(whole / "results.csv")
    assert not (out / "budgets.json").exists()


def test_budgets_are_merged_and_a_conflict_is_refused(whole, tmp_path):
    a, b = _split(whole, tmp_path)
    other = SETUPS[1][0]
    (b / "budgets.json").write_text(json.dumps({other: {"games": 500, "full_games": 2000},
                                                "not_here": {"games": 1, "full_games": 2}}))
    out = tmp_path / "merged"
    merge_results([a, b], out)
    # Only the set-ups the merge holds; the report labels the scaled one.
    assert json.loads((out / "budgets.json").read_text()) == {other: {"games": 500, "full_games": 2000}}
    study_report.write_report(out, reps=REPS, seed=SEED, figures=False)
    assert "[scaled: 500 of 2,000 games]" in (out / "report.md").read_text()

    # The same set-up in two parts with two budgets: not one study's runs.
    header, rows = _rows(b / "results.csv")
    c = tmp_path / "part_c"
    col, run_col = header.index("setup"), header.index("run_id")
    _write_part(c, header, [r[:run_col] + [r[run_col] + "_x"] + r[run_col + 1:] for r in rows if r[col] == other])
    (c / "budgets.json").write_text(json.dumps({other: {"games": 900, "full_games": 2000}}))
    with pytest.raises(ValueError, match=r"has budget .* and .*budgets.json: these are not runs of one study"):
        merge_results([b, c], tmp_path / "merged_2")
    assert not (tmp_path / "merged_2").exists()


def test_a_run_in_two_sources_is_refused(whole, tmp_path):
    a, _ = _split(whole, tmp_path)
    twin = tmp_path / "twin"
    twin.mkdir()
    for name in ("results.csv", "results.json"):
        (twin / name).write_bytes((a / name).read_bytes())
    with pytest.raises(ValueError, match=r"run '1v1_maddpg/.*' is in both .*part_a.* and .*twin"):
        merge_results([a, twin], tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match="given twice"):
        merge_results([a, a / "results.csv"], tmp_path / "out")
    with pytest.raises(ValueError, match="at least two sources"):
        merge_results([a], tmp_path / "out")


def test_other_studies_and_damaged_files_are_refused(whole, tmp_path):
    a, b = _split(whole, tmp_path)
    header, rows = _rows(b / "results.csv")
    study_col = header.index("study")
    other = tmp_path / "other_study"
    _write_part(other, header, [["another"] + r[study_col + 1:] for r in rows])
    with pytest.raises(ValueError, match=r"different studies \('another' .*'synthetic'"):
        merge_results([a, other], tmp_path / "out")

    # A file edited after its record was written.
    text = (a / "results.csv").read_text().replace(",1000\n", ",999\n", 1)
    (a / "results.csv").write_text(text)
    with pytest.raises(ValueError, match="does not match its integrity record"):
        merge_results([a, b], tmp_path / "out")
    with pytest.raises(ValueError, match="no results.csv there"):
        merge_results([tmp_path / "nowhere", b], tmp_path / "out")
    (b / "transfer.csv").write_text("x\n")
    with pytest.raises(ValueError, match="transfer.csv .* does not merge"):
        merge_results([b, other], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_study_folder_is_never_overwritten(whole, tmp_path):
    a, b = _split(whole, tmp_path)
    before = (a / "results.csv").read_bytes()
    with pytest.raises(ValueError, match="one of the sources"):
        merge_results([a, b], a)
    own = tmp_path / "own"
    own.mkdir()
    (own / "results.csv").write_text("a study's own results\n")
    with pytest.raises(ValueError, match="holds a study's own results.csv"):
        merge_results([a, b], own)
    assert (own / "results.csv").read_text() == "a study's own results\n"
    assert (a / "results.csv").read_bytes() == before
    # An earlier merge's folder is the merge's own: merging again writes over it.
    out = tmp_path / "merged"
    merge_results([a, b], out)
    first = (out / "results.csv").read_bytes()
    merge_results([b, a], out)
    assert (out / "results.csv").read_bytes() == first


def test_the_report_command_merges(whole, tmp_path, capsys):
    a, b = _split(whole, tmp_path)
    out = tmp_path / "merged"
    assert study_report.main([str(out), "--merge", str(a), str(b), "--no-figures", "--reps", str(REPS)]) == 0
    captured = capsys.readouterr()
    assert "merged 22 runs" in captured.err and str(out / "report.md") in captured.out
    assert "1v1_maddpg" in (out / "report.md").read_text() and "2v2_maddpgv2" in (out / "report.md").read_text()
    with pytest.raises(SystemExit):
        study_report.main([str(tmp_path / "x"), "--merge", str(a), str(a / "results.csv"), "--quiet"])
    assert "given twice" in capsys.readouterr().err
