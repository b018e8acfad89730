"""One report over parts of a study that were finished apart: ``results.csv`` files merged into one folder.

Bundles (:mod:`~sb3_marl_gnn.zoo.study.bundles`) are how a study crosses machines today; a study folder written
before them, or by another ``-f``, holds only its ``results.csv`` (and ``budgets.json``). :func:`merge_results`
puts such folders' rows into one results file, checked, so that ``python -m sb3_marl_gnn.zoo.study.report OUT
--merge A B`` writes one report (every table, interval and figure) over all of them: for example the seed
study's 1v1 folder (60 runs, results.csv only) beside the report of its 2v2 / 3v3 bundles.

What is refused (a :class:`ValueError` naming the file): a source that is not a results file or whose
integrity record (``results.json``, where there is one) does not match it; sources of different studies; a
run in two sources (merge each run once); two sources that give one set-up different budgets; a source with
a ``transfer.csv`` (its matrix is not merged: build such a report with ``zoo study --results``); and an
output folder that is a source or holds a study's own results (a merge never overwrites a run's data: only
a folder this function wrote before, which holds ``merged.json``, is written over).
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from collections.abc import Sequence
from typing import Any

from sb3_marl_gnn.zoo.study.results import COLUMNS, read_rows, record_path, sort_rows, write_results
from sb3_marl_gnn.zoo.study.spec import BUDGETS_FILE, read_budgets, write_budgets
from sb3_marl_gnn.zoo.study.transfer import FILE_NAME as TRANSFER_FILE

#: The provenance file a merge writes beside its results.csv (sources, their checksums and row counts).
MERGE_FILE = "merged.json"
MERGE_FORMAT = 1
RESULTS_FILE = "results.csv"


def _results_file(source: pathlib.Path) -> pathlib.Path:
    """A source's results file: the folder's ``results.csv``, or the file itself."""
    path = source / RESULTS_FILE if source.is_dir() else source
    if not path.is_file():
        raise ValueError(f"{source}: no {RESULTS_FILE} there; give a study folder (it holds {RESULTS_FILE}) or "
                         "the file itself")
    return path


def merge_results(sources: Sequence[str | pathlib.Path], out: str | pathlib.Path) -> dict[str, Any]:
    """Merge the results files of ``sources`` into ``<out>/results.csv`` (with its integrity record), their
    scaled budgets into ``<out>/budgets.json`` and the provenance into ``<out>/merged.json``.

    Args:
        sources: study folders (each holds ``results.csv``, maybe ``results.json`` and ``budgets.json``) or
            results files; at least two.
        out: the folder to write (made if missing). It must not be a source, and if it holds a
            ``results.csv`` it must be an earlier merge's (``merged.json`` beside it).

    Returns:
        The provenance written to ``merged.json``: ``{"format", "study", "sources": [{"path", "sha256", "rows",
        "runs"}], "rows", "runs"}``.

    Raises:
        ValueError: see the module docstring; nothing is written then.
    """
    out = pathlib.Path(out)
    if len(sources) < 2:
        raise ValueError(f"--merge needs at least two sources (got {len(sources)}); with one, run the report on "
                         "that folder itself")
    paths = [_results_file(pathlib.Path(s)) for s in sources]
    resolved = [p.resolve() for p in paths]
    if len(set(resolved)) != len(resolved):
        raise ValueError(f"the same results file is given twice among {[str(p) for p in paths]}")
    out_results = (out / RESULTS_FILE).resolve()
    if out_results in resolved:
        raise ValueError(f"{out}: the output folder is one of the sources; write the merge to a new folder")
    if (out / RESULTS_FILE).exists() and not (out / MERGE_FILE).is_file():
        raise ValueError(f"{out} holds a study's own {RESULTS_FILE} (no {MERGE_FILE}: not a merge); write the merge "
                         "to a new folder, so that no run's results are overwritten")

    rows: list[list[Any]] = []
    owner: dict[str, pathlib.Path] = {}  # run id -> the source that holds it
    budgets: dict[str, dict[str, int]] = {}
    budget_owner: dict[str, pathlib.Path] = {}
    studies: dict[str, pathlib.Path] = {}
    provenance: list[dict[str, Any]] = []
    for path in paths:
        folder = path.parent
        if (folder / TRANSFER_FILE).is_file():
            raise ValueError(f"{folder} holds {TRANSFER_FILE} (a study with eval_sizes), whose matrix --merge does "
                             "not merge; build that report with `zoo study STUDY.yml --results DIR --report-only`")
        # A file with a record must match it; an older one without is read as is.
        source_rows = read_rows(path, verify=record_path(path).is_file())
        if not source_rows:
            raise ValueError(f"{path}: no rows to merge")
        for study in {r.study for r in source_rows}:
            studies.setdefault(study, path)
        if len(studies) > 1:
            names = ", ".join(f"{s!r} ({p})" for s, p in sorted(studies.items()))
            raise ValueError(f"the sources are of different studies ({names}); merge the parts of one study")
        runs = sorted({r.run_id for r in source_rows})
        for run in runs:
            if run in owner:
                raise ValueError(f"run {run!r} is in both {owner[run]} and {path}; merge each run once (drop it "
                                 "from one of them, or merge other folders)")
            owner[run] = path
        if path.name == RESULTS_FILE:
            present = {r.setup for r in source_rows}
            for setup, budget in read_budgets(folder).items():
                if setup not in present:
                    continue
                if setup in budgets and budgets[setup] != budget:
                    raise ValueError(f"set-up {setup!r} has budget {budgets[setup]} in {budget_owner[setup]} and "
                                     f"{budget} in {folder / BUDGETS_FILE}: these are not runs of one study")
                budgets[setup], budget_owner[setup] = budget, folder / BUDGETS_FILE
        data = path.read_bytes()
        provenance.append({"path": str(path), "sha256": hashlib.sha256(data).hexdigest(), "rows": len(source_rows),
                           "runs": len(runs)})
        rows += [[getattr(r, c) for c in COLUMNS] for r in source_rows]

    out.mkdir(parents=True, exist_ok=True)
    write_results(out / RESULTS_FILE, sort_rows(rows))
    write_budgets(out, budgets)
    # Imported here: save_util pulls in SB3 and torch, which the report's command line does not need first.
    from sb3_marl_gnn.common.io.save_util import atomic_write_text

    summary = {"format": MERGE_FORMAT, "study": next(iter(studies)), "sources": provenance, "rows": len(rows),
               "runs": len(owner)}
    atomic_write_text(out / MERGE_FILE, json.dumps(summary, indent=1) + "\n")
    return summary
