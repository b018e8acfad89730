"""Result bundles (``zoo study --results DIR``) and shards (``--shard K/N``): docs/study.md, "Several machines
without Ray".

Fast: the runs' rows come from a stand-in executor (as in test_study_failures.py), so bundles, shards and
``--report-only`` are checked in seconds: a study run in two shards on two ``-f`` folders with one bundle folder,
then ``--report-only`` on a third, gives the merged results and report of the study run in one folder; a run with
a bundle is skipped without its run folder; damaged, foreign, misplaced and duplicated bundles are refused naming
the file. Slow: the same round trip with real training (the quick study), where only ``cpu_seconds`` may differ.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys

import pytest
import yaml

from sb3_marl_gnn.zoo.cli import main
from sb3_marl_gnn.zoo.study import bundles
from sb3_marl_gnn.zoo.study import runner as study_runner
from sb3_marl_gnn.zoo.study.evaluation import result_rows
from sb3_marl_gnn.zoo.study.results import COLUMNS, format_rows
from sb3_marl_gnn.zoo.study.runner import parse_shard, run_study, select_shard, shard_of
from sb3_marl_gnn.zoo.study.spec import expand, load_study

ROOT = pathlib.Path(__file__).resolve().parents[2]
QUICK = ROOT / "zoo_configs" / "studies" / "quick_study.yml"
SEED_STUDY = ROOT / "zoo_configs" / "studies" / "seed_study.yml"
CPU = COLUMNS.index("cpu_seconds")


# ------------------------------------------------------------------ a stand-in executor (fast)
def _rows(spec) -> list[list]:
    """Rows that differ between runs (a rate from the seed and set-up), as a worker would return them."""
    rate = 0.1 + 0.05 * spec.seed + (0.2 if spec.critic == "GnnCriticPolicy" else 0.0) + 0.01 * len(spec.setup)
    metrics = {"win_rate": rate, "exit_rate": 0.1, "collisions_opponents": 0.5, "n_episodes": 8}
    results = {t: {"heuristic": dict(metrics), "head_to_head": dict(metrics)} for t in ("blue", "red")}
    records = [{"eval_index": i, "games": 8 * (i + 1), "timesteps": 80 * (i + 1), "cpu_seconds": 1.5 * i,
                "results": results} for i in range(3)]
    final = {"eval_index": -1, "games": 24, "timesteps": 240, "cpu_seconds": 4.5, "results": results}
    absolute = {t: {"games": 16, "timesteps": 160, "cpu_seconds": 3.0, "results": {t: results[t]}}
                for t in ("blue", "red")}
    return result_rows(spec, records, final, absolute)


class _Handle:
    def __init__(self, spec) -> None:
        self.spec = spec


class _FakeExecutor:
    """Trains nothing: each run's rows come back at once, as an executor's would."""

    name, jobs = "fake", 2
    submitted: list[str] = []

    def submit(self, spec):
        _FakeExecutor.submitted.append(spec.run_id)
        return _Handle(spec)

    def wait(self, handles, timeout):
        return list(handles), 0

    def result(self, handle):
        return _rows(handle.spec)

    def close(self):
        pass


def _small_report(folder, out):
    """The report without figures and with few resamples (the figures are the slow test's)."""
    from sb3_marl_gnn.zoo.study.report import write_report

    return write_report(folder, reps=200, seed=0, figures=False)


@pytest.fixture
def fake(monkeypatch):
    """Runs come back from :class:`_FakeExecutor`; ``fake()`` is the list of runs handed to it since."""
    monkeypatch.setattr(study_runner, "make_executor", lambda *a, **k: _FakeExecutor())
    monkeypatch.setattr(study_runner, "preflight", lambda runs, out: None)
    monkeypatch.setattr(study_runner, "_report", _small_report)
    _FakeExecutor.submitted = []

    def submitted() -> list[str]:
        out, _FakeExecutor.submitted = list(_FakeExecutor.submitted), []
        return out

    return submitted


def _study_file(tmp_path: pathlib.Path, name: str = "quick_study", **changes) -> pathlib.Path:
    data = yaml.safe_load(QUICK.read_text(encoding="utf-8"))
    data["name"] = name
    for key, value in changes.items():
        if key == "games":
            for setup in data["setups"].values():
                setup["games"] = value
        else:
            data[key] = value
    path = tmp_path / f"{name}_{len(changes)}.yml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def _study_dir(logs: pathlib.Path, name: str = "quick_study") -> pathlib.Path:
    return logs / "studies" / name


def _bundle(results: pathlib.Path, run_id: str = "1v1_maddpg/GnnCriticPolicy/default/seed_0") -> pathlib.Path:
    return results / f"{run_id}.json"


@pytest.fixture
def bundled(fake, tmp_path):
    """The quick study run whole (stand-in rows) on ``-f whole`` with ``--results bundles``."""
    results = tmp_path / "bundles"
    out = run_study(QUICK, tmp_path / "whole", results_dir=results)
    assert len(fake()) == 8
    return out, results


# ------------------------------------------------------------------ shards (fast)
@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_shards_are_disjoint_and_cover_the_study(n, tmp_path):
    runs = expand(load_study(SEED_STUDY), tmp_path)
    parts = [select_shard(runs, (k, n)) for k in range(1, n + 1)]
    ids = [[r.run_id for r in part] for part in parts]
    assert sorted(i for part in ids for i in part) == sorted(r.run_id for r in runs)  # every run, once
    assert sum(len(part) for part in ids) == len(runs) == 98
    for part in ids:  # in the study's order
        assert part == [r.run_id for r in runs if r.run_id in set(part)]
    if n > 1:
        assert all(0 < len(part) < len(runs) for part in ids), [len(p) for p in ids]  # 98 runs: none empty


def test_a_runs_shard_depends_on_its_run_id_only(tmp_path):
    """The same shard in a study of other runs, and in another interpreter (another hash seed)."""
    runs = expand(load_study(SEED_STUDY), tmp_path)
    subset = [r for r in runs if r.setup == "2v2_maddpgv2"]
    for n in (2, 3, 7):
        assert {r.run_id for r in select_shard(subset, (1, n))} == \
            {r.run_id for r in select_shard(runs, (1, n)) if r.setup == "2v2_maddpgv2"}
    ids = [r.run_id for r in runs[:20]]
    code = ("import json, sys; from sb3_marl_gnn.zoo.study.runner import shard_of; "
            "print(json.dumps([shard_of(i, 3) for i in json.loads(sys.argv[1])]))")
    for hash_seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        done = subprocess.run([sys.executable, "-c", code, json.dumps(ids)], env=env, capture_output=True,
                              text=True, check=True, timeout=120)
        assert json.loads(done.stdout) == [shard_of(i, 3) for i in ids]
    assert {shard_of(i, 3) for i in ids} == {1, 2, 3}


@pytest.mark.parametrize("value", ["0/2", "3/2", "2", "a/b", "1/0", "-1/2", "1/2/3", ""])
def test_a_bad_shard_is_refused(value, tmp_path, capsys):
    with pytest.raises(ValueError, match="--shard"):
        parse_shard(value)
    with pytest.raises(SystemExit) as info:
        main(["study", str(QUICK), "--shard", value, "--dry-run", "-f", str(tmp_path)], exit_on_error=True)
    assert info.value.code == 2 and "--shard" in capsys.readouterr().err
    assert not (tmp_path / "studies").exists()  # refused before anything was written


def test_dry_run_lists_a_shards_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(study_runner, "preflight", lambda runs, out: None)
    runs = expand(load_study(QUICK), tmp_path)
    listed = []
    for k in (1, 2):
        main(["study", str(QUICK), "--shard", f"{k}/2", "--dry-run", "-f", str(tmp_path)])
        lines = capsys.readouterr().out.splitlines()
        assert lines[0].startswith(f"[study quick_study] shard {k}/2: ")
        listed.append([line.split(":")[0] for line in lines[1:]])
        assert listed[-1] == [r.run_id for r in runs if shard_of(r.run_id, 2) == k]
    assert sorted(listed[0] + listed[1]) == sorted(r.run_id for r in runs)


# ------------------------------------------------------------------ bundles (fast)
def test_two_shards_on_two_machines_then_report_only_is_the_whole_study(fake, tmp_path):
    """Shard 1/2 on ``-f a`` and 2/2 on ``-f b``, one bundle folder; ``--report-only`` on ``-f c``: the merged
    results and report of the study run whole on ``-f whole``."""
    whole = run_study(QUICK, tmp_path / "whole")
    assert len(fake()) == 8
    results = tmp_path / "bundles"
    first = run_study(QUICK, tmp_path / "a", results_dir=results, shard="1/2")
    ran_first = fake()
    second = run_study(QUICK, tmp_path / "b", results_dir=results, shard=(2, 2))
    ran_second = fake()
    assert ran_first == [r.run_id for r in first["runs"]] and ran_second == [r.run_id for r in second["runs"]]
    assert sorted(ran_first + ran_second) == sorted(r.run_id for r in whole["runs"])
    assert not set(ran_first) & set(ran_second) and ran_first and ran_second
    assert len(bundles.bundle_files(results)) == 8
    out = run_study(QUICK, tmp_path / "c", results_dir=results, report_only=True)
    assert fake() == [] and not (_study_dir(tmp_path / "c") / "runs").exists()  # nothing trained, no run folder
    assert out["results"].read_bytes() == whole["results"].read_bytes()
    for name in ("report.json", "report.md", "marl_eval.json"):
        assert (_study_dir(tmp_path / "c") / name).read_bytes() == (_study_dir(tmp_path / "whole") / name).read_bytes()


def test_a_run_with_a_bundle_is_skipped_without_its_run_folder(bundled, fake, tmp_path):
    whole, results = bundled
    again = run_study(QUICK, tmp_path / "elsewhere", results_dir=results)
    assert fake() == []  # every run had its bundle: nothing handed to the executor
    assert again["results"].read_bytes() == whole["results"].read_bytes()
    # A run whose bundle is removed is run again, and its bundle comes back the same.
    path = _bundle(results)
    text = path.read_text(encoding="utf-8")
    path.unlink()
    run_study(QUICK, tmp_path / "elsewhere", results_dir=results)
    assert fake() == ["1v1_maddpg/GnnCriticPolicy/default/seed_0"]
    assert path.read_text(encoding="utf-8") == text


def test_report_only_from_bundles_equals_the_report_from_run_folders(bundled, fake, tmp_path):
    whole, results = bundled
    study = _study_dir(tmp_path / "whole")
    out = run_study(QUICK, tmp_path / "report", results_dir=results, report_only=True)
    assert fake() == []
    assert len(out["bundles"]) == 8
    for name in ("results.csv", "results.json", "report.json", "report.md"):
        assert (out["study_dir"] / name).read_bytes() == (study / name).read_bytes(), name
    # A part of the bundles: the report of those runs, and a note of the others.
    shutil.rmtree(results / "1v1_mappo")
    part = run_study(QUICK, tmp_path / "part", results_dir=results, report_only=True, report=False)
    assert {r.split(",")[1] for r in part["results"].read_text(encoding="utf-8").splitlines()[1:]} == {"1v1_maddpg"}


def test_every_finished_run_keeps_a_bundle_in_its_folder(bundled):
    whole, results = bundled
    for spec in whole["runs"]:
        own = pathlib.Path(spec.run_dir) / bundles.RUN_FILE
        assert own.read_bytes() == _bundle(results, spec.run_id).read_bytes()
        data = json.loads(own.read_text(encoding="utf-8"))
        assert data["run_id"] == spec.run_id and data["study"] == "quick_study"
        assert data["results"]["record"]["rows"] == len(_rows(spec))
        assert data["results"]["csv"] == format_rows(_rows(spec))
        assert data["cpu_seconds"] == 4.5 and data["evaluations"]["final"]["blue"]["games"] == 24
        assert set(data["evaluations"]["absolute"]) == {"blue", "red"}
        assert own.stat().st_size < 100_000


def test_report_only_needs_a_bundle_folder(fake, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["study", str(QUICK), "--report-only", "-f", str(tmp_path)], exit_on_error=True)
    assert info.value.code == 2 and "--results" in capsys.readouterr().err
    with pytest.raises(ValueError, match="none of the 8 runs has a bundle in"):
        run_study(QUICK, tmp_path, results_dir=tmp_path / "empty", report_only=True)


def _refused(results: pathlib.Path, tmp_path: pathlib.Path, *match: str, study: pathlib.Path = QUICK,
             capsys=None) -> str:
    """Run the study with ``--results``: it must be refused with every ``match`` in the message, nothing run."""
    logs = tmp_path / "after"
    with pytest.raises(ValueError) as info:
        run_study(study, logs, results_dir=results)
    message = str(info.value)
    assert "refused; nothing was trained or changed" in message
    for part in match:
        assert part in message, message
    assert not (logs / "studies").exists()
    return message


@pytest.mark.parametrize("damage", ["a value edited", "cut", "not UTF-8", "too large", "another kind of JSON",
                                    "a newer format"])
def test_a_damaged_bundle_is_refused_naming_it(damage, bundled, fake, tmp_path, capsys):
    _, results = bundled
    path = _bundle(results)
    text = path.read_text(encoding="utf-8")
    expected = {"a value edited": "does not match its checksum", "cut": "not JSON", "not UTF-8": "not UTF-8",
                "too large": "more than the 1000000", "another kind of JSON": "not a study run bundle",
                "a newer format": "a bundle of format 2"}[damage]
    if damage == "a value edited":
        data = json.loads(text)
        data["results"]["csv"] = data["results"]["csv"].replace(",win_rate,", ",exit_rate,", 1)
        path.write_text(json.dumps(data), encoding="utf-8")
    elif damage == "cut":
        path.write_text(text[: len(text) // 2], encoding="utf-8")
    elif damage == "not UTF-8":
        path.write_bytes(b"\xff\xfe" + text.encode("utf-8"))
    elif damage == "too large":
        path.write_text(text[:-2] + " " * bundles.MAX_BUNDLE_BYTES + "}\n", encoding="utf-8")
    elif damage == "another kind of JSON":
        path.write_text(json.dumps({"report": [1, 2, 3]}), encoding="utf-8")
    else:
        data = json.loads(text)
        data["format"] = 2
        path.write_text(json.dumps(data), encoding="utf-8")
    _refused(results, tmp_path, str(path), expected)
    assert fake() == []
    # Through the command line: one line, exit status 2.
    with pytest.raises(SystemExit) as info:
        main(["study", str(QUICK), "--results", str(results), "-f", str(tmp_path / "cli")], exit_on_error=True)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1 and str(path) in err


def test_a_bundle_edited_with_a_fresh_checksum_is_still_checked(bundled, fake, tmp_path):
    """The checksum is recomputed over an edit: the rows' own record (and the evaluations) still refuse it."""
    _, results = bundled
    path = _bundle(results)
    data = json.loads(path.read_text(encoding="utf-8"))
    data["results"]["csv"] = data["results"]["csv"].replace(",win_rate,0.", ",win_rate,9.", 1)
    data["sha256"] = bundles._checksum(data)
    path.write_text(json.dumps(data), encoding="utf-8")
    _refused(results, tmp_path, str(path), "does not match its integrity record")


def test_a_bundle_of_another_study_is_refused(bundled, fake, tmp_path):
    _, results = bundled
    other = _study_file(tmp_path, name="other_study")
    message = _refused(results, tmp_path, "a bundle of study 'quick_study', not of 'other_study'", study=other)
    assert message.startswith("8 bundle(s)") and str(_bundle(results)) in message  # every one, the first named


def test_a_bundle_of_another_budget_or_config_is_refused(bundled, fake, tmp_path):
    _, results = bundled
    budget = _study_file(tmp_path, games=48)
    _refused(results, tmp_path, str(_bundle(results)), "another version of run", "games 24 (the study's: 48)",
             study=budget)
    protocol = _study_file(tmp_path, protocol={"n_evaluations": 3, "eval_games": 16, "final_games": 16,
                                               "absolute_factor": 2, "n_eval_envs": 4, "checkpoints": 3})
    _refused(results, tmp_path, "another version of run", "protocol", study=protocol)


def test_a_bundle_of_a_run_the_study_does_not_have_is_refused(bundled, fake, tmp_path):
    _, results = bundled
    one_seed = _study_file(tmp_path, seeds=1)
    _refused(results, tmp_path, str(_bundle(results, "1v1_maddpg/GnnCriticPolicy/default/seed_1")),
             "which study 'quick_study' does not have", study=one_seed)


def test_a_duplicated_or_misplaced_bundle_is_refused(bundled, fake, tmp_path):
    _, results = bundled
    path = _bundle(results)
    copy = path.with_name("seed_0 (copy).json")
    shutil.copy(path, copy)
    _refused(results, tmp_path, "2 bundles of run '1v1_maddpg/GnnCriticPolicy/default/seed_0'", str(path), str(copy))
    path.unlink()
    _refused(results, tmp_path, str(copy), f"whose bundle is {path}")
    # Hidden files (an interrupted atomic write's temporary file, the lock) are not bundles.
    copy.rename(path)
    (path.parent / f".{path.name}.123.abc.tmp").write_text("{", encoding="utf-8")
    run_study(QUICK, tmp_path / "ok", results_dir=results, report=False)
    assert fake() == []


def test_a_bundle_cannot_run_code_when_read(bundled, tmp_path):
    """A bundle is JSON read with json.loads: a pickle or a YAML tag in its place is only refused data."""
    _, results = bundled
    path = _bundle(results)
    marker = tmp_path / "ran"
    path.write_bytes(b"cos\nsystem\n(S'touch " + str(marker).encode() + b"'\ntR.")
    with pytest.raises(bundles.DamagedBundle, match="not JSON"):
        bundles.read_bundle(path)
    path.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n", encoding="utf-8")
    with pytest.raises(bundles.DamagedBundle, match="not JSON"):
        bundles.read_bundle(path)
    assert not marker.exists()


# ------------------------------------------------------------------ real runs (slow)
def _without_cpu(value):
    """``report.json`` without its machine-dependent numbers (CPU seconds and the CPU ratio)."""
    if isinstance(value, dict):
        return {k: _without_cpu(v) for k, v in value.items() if not k.startswith("cpu")}
    if isinstance(value, list):
        return [_without_cpu(v) for v in value]
    return value


def _csv_without_cpu(path: pathlib.Path) -> list[str]:
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        fields = line.split(",")
        out.append(",".join(fields[:CPU] + [""] + fields[CPU + 1:]))
    return out


@pytest.mark.slow
def test_real_study_in_two_shards_then_report_only_is_the_study_in_one_folder(tmp_path):
    """The quick study trained whole in one folder, and in two shards on two -f folders with one bundle folder
    then ``--report-only`` on a third: the same results (but cpu_seconds) and the same report.json (but its CPU
    numbers)."""
    whole = run_study(QUICK, tmp_path / "whole", jobs=2)
    results = tmp_path / "bundles"
    run_study(QUICK, tmp_path / "a", jobs=2, results_dir=results, shard="1/2", report=False)
    run_study(QUICK, tmp_path / "b", jobs=2, results_dir=results, shard="2/2", report=False)
    out = run_study(QUICK, tmp_path / "c", results_dir=results, report_only=True)
    assert not (out["study_dir"] / "runs").exists()
    assert _csv_without_cpu(out["results"]) == _csv_without_cpu(whole["results"])
    mine = json.loads((out["study_dir"] / "report.json").read_text(encoding="utf-8"))
    theirs = json.loads((whole["study_dir"] / "report.json").read_text(encoding="utf-8"))
    assert _without_cpu(mine) == _without_cpu(theirs)
    assert mine["cpu"] and all(c["cpu_seconds_mean"] > 0 for c in mine["cpu"])
    assert (out["study_dir"] / "figures").is_dir()
    # A bundle: the run's rows, its interim evaluations, its config without this machine's paths, small.
    protocol = load_study(QUICK).protocol
    for path in bundles.bundle_files(results):
        text = path.read_text(encoding="utf-8")
        data = json.loads(text)
        assert len(data["interim"]) == protocol.n_evaluations
        assert data["config"] and str(tmp_path) not in text and bundles.RUN_DIR_MARK in text
        assert data["version"] and data["cpu_seconds"] > 0 and len(text) < 100_000
    # The bundles alone carry the study: a new machine (another -f) runs nothing.
    again = run_study(QUICK, tmp_path / "d", jobs=2, results_dir=results, report=False)
    assert not (again["study_dir"] / "runs").exists()
    assert again["results"].read_bytes() == out["results"].read_bytes()
