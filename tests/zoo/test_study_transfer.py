"""``eval_sizes``: every run evaluated at other team sizes, the transfer file and its record, and the report's
train-size x eval-size matrix, transfer score and cross-play cells (docs/study.md, "Transfer across team sizes").

A tiny study (MAPPO with entity actors trained at 1v1, blue only, and at 2v2, both teams; 2 seeds; plus one
MLP-actor run) goes through the runner once (module fixture, ~45 s on 2 cores); the report's numbers are
recomputed here from ``transfer.csv`` with rliable directly, not through the report's code.
"""

from __future__ import annotations

import ast
import csv
import json
import pathlib
import re
import runpy
import textwrap
from collections import defaultdict

import numpy as np
import pytest
import yaml

from sb3_marl_gnn.zoo.study import transfer_report
from sb3_marl_gnn.zoo.study.results import DamagedResults, ForeignResults, record_path, spec_digest
from sb3_marl_gnn.zoo.study.runner import run_study
from sb3_marl_gnn.zoo.study.spec import expand, load_study, parse_study
from sb3_marl_gnn.zoo.study.transfer import (
    TRANSFER_COLUMNS,
    read_transfer,
    transfer_digest,
    transfer_row,
    write_transfer,
)

REPS = 200
SEED = 3
SIZES = ["1v1", "2v2", "3v3"]
ENTITY = {"algo": "mappo", "games": 12, "env_kwargs": {"max_cycles": 10},
          "params": {"n_envs": 4, "n_steps": 16, "batch_size": 32,
                     "policy_kwargs": "dict(net_arch=[16], actor='entity')"}}


def _study_data() -> dict:
    return {
        "name": "transfer_quick", "seeds": 2, "eval_sizes": SIZES,
        "protocol": {"n_evaluations": 2, "eval_games": 8, "final_games": 12, "absolute_factor": 1, "n_eval_envs": 4,
                     "checkpoints": 2},
        "factors": {"critic": ["MlpCriticPolicy"]},
        "setups": {
            "1v1_entity": {**ENTITY, "env": "Defence-1v1-v0", "learning_teams": ["blue"]},
            # Both teams learn at 2v2: its red is the cross-play partner of the 1v1 runs' blue at 2v2.
            "2v2_entity": {**ENTITY, "env": "Defence-2v2-v0", "learning_teams": ["blue", "red"]},
            "1v1_mlp_actor": {**ENTITY, "env": "Defence-1v1-v0", "learning_teams": ["blue"], "seeds": 1,
                              "params": {**ENTITY["params"], "policy_kwargs": "dict(net_arch=[16])"}},
        }}


def _write(tmp_path: pathlib.Path, data: dict, name: str = "study.yml") -> pathlib.Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


# ------------------------------------------------------------------ the study file (fast)
@pytest.mark.parametrize("sizes, message", [
    ("1v1", "eval_sizes must be a non-empty list of team sizes"),
    ([], "eval_sizes must be a non-empty list of team sizes"),
    (["3x3"], r"eval_sizes\[0\]: '3x3' is not a team size; write <N>v<M>"),
    (["0v1"], r"eval_sizes\[0\]: '0v1' is not a team size"),
    (["1v1", "9v1"], r"eval_sizes\[1\]: '9v1' has a team of more than 8 drones"),
    (["2v12"], "has a team of more than 8 drones"),
    ([3], r"eval_sizes\[0\]: 3 is not a team size"),
    (["1v1", "2v2", "1v1"], "eval_sizes lists '1v1' twice"),
])
def test_bad_eval_sizes_are_refused_naming_the_file_and_key(tmp_path, sizes, message):
    data = {"name": "s", "eval_sizes": sizes, "setups": {"a": {"env": "Defence-1v1-v0", "algo": "mappo", "games": 4}}}
    path = _write(tmp_path, data, "bad.yml")
    with pytest.raises(ValueError, match=message) as info:
        load_study(path)
    assert f"{path}.eval_sizes" in str(info.value)
    # A set-up's own list is checked the same way, and named by its key.
    data = {"name": "s", "setups": {"a": {"env": "Defence-1v1-v0", "algo": "mappo", "games": 4, "eval_sizes": sizes}}}
    with pytest.raises(ValueError, match=message) as info:
        load_study(_write(tmp_path, data, "bad_setup.yml"))
    assert "setups.a.eval_sizes" in str(info.value)


def test_a_misspelt_eval_sizes_key_names_the_right_one(tmp_path):
    data = {"name": "s", "eval_size": ["1v1"], "setups": {"a": {"env": "Defence-1v1-v0", "algo": "mappo", "games": 4}}}
    with pytest.raises(ValueError, match="did you mean 'eval_sizes'"):
        load_study(_write(tmp_path, data))


def test_eval_sizes_add_evaluations_not_other_runs(tmp_path):
    """Runs with eval_sizes are the same runs (same digests: a finished study gaining sizes is only evaluated);
    each is evaluated at its own size too; set-ups equal up to their sizes share a key, others do not."""
    data = _study_data()
    with_sizes = expand(parse_study(data, tmp_path / "s.yml"), tmp_path)
    without = expand(parse_study({k: v for k, v in data.items() if k != "eval_sizes"}, tmp_path / "s.yml"), tmp_path)
    assert [spec_digest(a) for a in with_sizes] == [spec_digest(b) for b in without]
    assert all(s.eval_sizes == () and s.setup_key == "" for s in without)
    by_setup = {s.setup: s for s in with_sizes}
    assert by_setup["1v1_entity"].eval_sizes == tuple(SIZES)
    assert by_setup["1v1_entity"].setup_key == by_setup["2v2_entity"].setup_key  # learning_teams do not count
    assert by_setup["1v1_mlp_actor"].setup_key != by_setup["1v1_entity"].setup_key
    data["setups"]["5v5_entity"] = {**ENTITY, "env": "Defence-5v5-v0"}
    five = next(s for s in expand(parse_study(data, tmp_path / "s.yml"), tmp_path) if s.setup == "5v5_entity")
    assert five.eval_sizes == (*SIZES, "5v5")
    assert transfer_digest(five) != transfer_digest(by_setup["1v1_entity"])


def test_shipped_transfer_study_is_the_documented_design(tmp_path):
    study = load_study(pathlib.Path(__file__).resolve().parents[2] / "zoo_configs" / "studies" /
                       "transfer_study.yml")
    runs = expand(study, tmp_path)
    assert study.eval_sizes == ("1v1", "2v2", "3v3", "4v4", "5v5", "3v5", "5v3")
    assert {r.algo for r in runs} == {"mappo", "maddpg"} and {r.critic for r in runs} == {"GnnCriticPolicy",
                                                                                         "MlpCriticPolicy"}
    assert min(len({r.seed for r in runs if r.setup == s}) for s in study.setups) >= 5
    # MAPPO: one group; MADDPG: the recipe and its actor_reg=1e-3 variant (the maddpg_reg_* set-ups), each a
    # group of its own over all five sizes with one budget, the variant differing only in actor_reg.
    groups = {(r.algo, r.variant) for r in runs}
    assert groups == {("mappo", ""), ("maddpg", ""), ("maddpg", "actor_reg=0.001")}
    for algo, variant in groups:
        mine = [r for r in runs if r.algo == algo and r.variant == variant]
        assert {r.env_id for r in mine} == {f"Defence-{n}v{n}-v0" for n in range(1, 6)}
        assert len({r.setup_key for r in mine}) == 1 and len({r.games for r in mine}) == 1  # one group, one budget
        assert all(r.params.get("actor_reg", 0.0) == (1e-3 if variant else 0.0) for r in mine)
        assert all("actor='entity'" in str(r.params.get("policy_kwargs", "")) or
                   "entity" in json.dumps(study.setups[r.setup].get("block", {})) for r in mine)
        assert all(r.params["learning_teams"] == ["blue"] for r in mine)


def _run_doc_snippet(marker: str, tmp_path, monkeypatch, capsys) -> str:
    """Run the one ```python block of docs/transfer.md that contains ``marker`` (from the repository root, as its
    paths are relative to it) and return what it printed."""
    root = pathlib.Path(__file__).resolve().parents[2]
    doc = (root / "docs" / "transfer.md").read_text(encoding="utf-8")
    blocks = [b for b in doc.split("```python")[1:] if marker in b]
    assert len(blocks) == 1, f"docs/transfer.md should show the snippet with {marker!r} once"
    code = textwrap.dedent(blocks[0].split("```")[0])
    monkeypatch.chdir(root)
    ast.parse(code)  # a syntax error names the doc, not runpy's temporary file
    script = tmp_path / "snippet.py"
    script.write_text(code, encoding="utf-8")
    runpy.run_path(str(script), run_name="__main__")
    return capsys.readouterr().out


def test_transfer_md_critic_comparison_snippet_reproduces_the_report(tmp_path, monkeypatch, capsys):
    """docs/transfer.md's pandas snippet (P(graph > MLP) per evaluation size, from the committed transfer.csv) runs as
    shown, and at the training size it gives the report's own probability-of-improvement row."""
    root = pathlib.Path(__file__).resolve().parents[2]
    out = _run_doc_snippet("probability_of_improvement(graph, mlp)", tmp_path, monkeypatch, capsys)
    printed = dict(line.split(" ", 1) for line in out.strip().splitlines())
    assert set(printed) == {"1v1", "2v2", "3v3", "4v4", "5v5", "3v5", "5v3"}
    report = (root / "docs" / "data" / "transfer_study_report" / "report.md").read_text(encoding="utf-8")
    row = next(line for line in report.splitlines() if line.startswith("| maddpg_reg_3v3 (actor_reg=0.001) | final |"))
    point, low, high = (float(x) for x in re.findall(r"[\d.]+", row.split("|")[5]))
    shown = [float(x) for x in re.findall(r"=([\d.]+)", printed["3v3"])]
    assert shown == pytest.approx([point, low, high], abs=5e-4), (printed["3v3"], row)


def test_transfer_md_stand_in_score_snippet_reproduces_the_reports_mlp_cells(tmp_path, monkeypatch, capsys):
    """docs/transfer.md's snippet that scores the graph critic's 3v3 blue against the MLP critic's from-scratch runs
    runs as shown, and its MLP-critic lines are the report's own normalised transfer scores (its check)."""
    root = pathlib.Path(__file__).resolve().parents[2]
    out = _run_doc_snippet("transfer_score(values(", tmp_path, monkeypatch, capsys)
    printed = {tuple(line.split()[:2]): line.split()[2:] for line in out.strip().splitlines()}
    assert set(printed) == {(size, critic) for size in ("4v4", "5v5") for critic in ("GnnCriticPolicy",
                                                                                      "MlpCriticPolicy")}
    report = (root / "docs" / "data" / "transfer_study_report" / "report.md").read_text(encoding="utf-8")
    section = report.split("### maddpg, MLP critic, actor_reg=0.001\n", 1)[1].split("\n### ", 1)[0]
    table = section.split("Normalised transfer score, final policy", 1)[1]
    row = next(line for line in table.splitlines() if line.startswith("| 3v3 | maddpg_reg_3v3 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    for size, cell in zip(("4v4", "5v5"), cells[5:7]):
        shown = [float(x) for x in re.findall(r"-?[\d.]+", cell)]
        point, low, high = printed[(size, "MlpCriticPolicy")]
        expected = [float(point)] + ([float(low), float(high)] if low != "None" else [])
        assert shown == pytest.approx(expected, abs=5e-3), (size, cell, printed[(size, "MlpCriticPolicy")])


def test_transfer_md_actor_reg_tables_are_the_reports():
    """docs/transfer.md's `actor_reg=1e-3` section copies its tables from the committed report: every matrix or
    score row there is a row of report.md, and every per-seed cell is transfer.csv's final blue win rate, so a
    rebuilt report that the docs did not follow fails here."""
    root = pathlib.Path(__file__).resolve().parents[2]
    doc = (root / "docs" / "transfer.md").read_text(encoding="utf-8")
    section = doc.split("**`actor_reg=1e-3` over 10,000 games, both critics**", 1)[1].split("**Still to run**", 1)[0]
    data = root / "docs" / "data" / "transfer_study_report"
    report_rows = set((data / "report.md").read_text(encoding="utf-8").splitlines())
    copied = [ln for ln in section.splitlines() if re.match(r"\| \d+v\d+ \| maddpg_reg_\d+v\d+ \|", ln)]
    assert len(copied) >= 10, "the section should show the report's matrices and score table"
    for line in copied:
        assert line in report_rows, f"docs/transfer.md row not in report.md (rebuild the docs' tables): {line}"
    final = {}
    with open(data / "transfer.csv", newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            if (r["kind"], r["metric"], r["team"], r["variant"]) == ("final", "win_rate", "blue", "actor_reg=0.001"):
                final[(r["critic"], r["train_size"], int(r["seed"]), r["eval_size"])] = float(r["value"])
    sizes = ["1v1", "2v2", "3v3", "4v4", "5v5", "3v5", "5v3"]
    checked = 0
    captions = {"GnnCriticPolicy": "Per seed, the graph critic", "MlpCriticPolicy": "Per seed, the MLP critic"}
    for critic, caption in captions.items():
        lines = section.split(caption, 1)[1].split("\n\n", 2)[1].splitlines()
        for line in lines:
            cells = [c.strip().strip("*") for c in line.strip("|").split("|")]
            if not re.fullmatch(r"\d+v\d+", cells[0]) or not cells[1].isdigit():
                continue
            for size, shown in zip(sizes, cells[2:]):
                value = final[(critic, cells[0], int(cells[1]), size)]
                assert float(shown) == pytest.approx(value, abs=0.005 + 1e-9), (critic, line, size, value)
                checked += 1
    assert checked >= 7 * 30, checked


def test_actor_reg_study_runs_the_transfer_studys_maddpg_recipe(tmp_path):
    """zoo_configs/studies/actor_reg_1v1.yml stands for the transfer study's MADDPG runs (docs/transfer.md, "Why
    MADDPG runs collapse"): its block must stay the transfer study's, with actor_reg the only thing crossed."""
    studies = pathlib.Path(__file__).resolve().parents[2] / "zoo_configs" / "studies"
    transfer, probe = load_study(studies / "transfer_study.yml"), load_study(studies / "actor_reg_1v1.yml")
    assert probe.setups["maddpg_1v1"]["block"] == transfer.setups["maddpg_1v1"]["block"]
    assert {k: v for k, v in probe.factors.items() if k != "critic"} == {"actor_reg": [0.0, 1e-3]}
    runs = expand(probe, tmp_path)
    assert {(r.critic, r.params["actor_reg"]) for r in runs} == {(c, a) for c in ("GnnCriticPolicy", "MlpCriticPolicy")
                                                                  for a in (0.0, 1e-3)}
    assert all(r.env_id == "Defence-1v1-v0" and r.params["learning_teams"] == ["blue"] for r in runs)


# ------------------------------------------------------------------ the transfer file (fast)
class _Spec:
    """The fields of a run that a transfer row reads."""

    study, setup, env_id, algo, critic, variant, seed = "s", "1v1_x", "Defence-1v1-v0", "mappo", "MlpCriticPolicy", \
        "", 0
    run_id, setup_key, eval_sizes = "1v1_x/MlpCriticPolicy/default/seed_0", "abc", ("1v1", "2v2")


def test_transfer_file_round_trip_and_refusals(tmp_path):
    spec = _Spec()
    rows = [transfer_row(spec, "1v1", "blue", "heuristic", "final", 8, 80, "win_rate", 0.25, 16),
            transfer_row(spec, "2v2", "blue", "heuristic", "final", 8, 80, "win_rate", None, 0, "MLP actor")]
    path = tmp_path / "transfer.csv"
    digest = "d" * 64
    write_transfer(path, rows, spec, digest=digest)
    assert read_transfer(path, verify=True, spec=spec, digest=digest) == rows
    assert path.read_text(encoding="utf-8").splitlines()[0] == ",".join(TRANSFER_COLUMNS)
    with pytest.raises(ForeignResults):
        read_transfer(path, verify=True, spec=spec, digest="e" * 64)
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace("0.25", "0.5"), encoding="utf-8")
    with pytest.raises(DamagedResults, match="does not match its integrity record"):
        read_transfer(path, verify=True, spec=spec, digest=digest)
    for bad, message in [(text.replace(",final,", ",finale,", 1), r"transfer.csv:2: kind 'finale' is not one of"),
                         (text.replace(",ok,", ",skipped,"), "transfer.csv:2: a skipped row has no value"),
                         (text.replace(",0.25,", ",,"), "transfer.csv:2: an ok row without a value"),
                         (text.replace("2v2", "2x2"), "transfer.csv:3: eval_size '2x2' is not <N>v<M>")]:
        path.write_text(bad, encoding="utf-8")
        with pytest.raises(ValueError, match=message):
            read_transfer(path)


def test_transfer_score_and_its_interval_are_rliables():
    from rliable import library, metrics

    z, u, f = [0.5, 0.7, 0.6, 0.65], [0.1, 0.2, 0.15], [0.8, 0.9, 0.85, 0.7, 0.95]
    out = transfer_report.transfer_score(z, u, f, REPS, SEED, 0.95)
    iqm = [metrics.aggregate_iqm(np.array(x)) for x in (z, u, f)]
    assert out["point"] == pytest.approx((iqm[0] - iqm[1]) / (iqm[2] - iqm[1]))
    assert out["n_runs"] == [4, 3, 5] and out["undefined_resamples"] == 0

    def score(a, b, c):
        return np.array([(metrics.aggregate_iqm(a[:, 0]) - metrics.aggregate_iqm(b[:, 0])) /
                         (metrics.aggregate_iqm(c[:, 0]) - metrics.aggregate_iqm(b[:, 0]))])

    np.random.seed(SEED)
    _, interval = library.get_interval_estimates({"s": [np.array(x).reshape(-1, 1) for x in (z, u, f)]}, score,
                                                 reps=REPS)
    assert (out["low"], out["high"]) == pytest.approx(tuple(np.asarray(interval["s"]).ravel()))
    level = transfer_report.transfer_score([0.5, 0.6], [0.2, 0.2], [0.2, 0.2], REPS, SEED, 0.95)
    assert "no gain to normalise by" in level["reason"]


# ------------------------------------------------------------------ the study through the runner
@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The tiny transfer study, run once (2 jobs), and its report without figures."""
    folder = tmp_path_factory.mktemp("transfer")
    from sb3_marl_gnn.zoo.study.report import write_report

    out = run_study(_write(folder, _study_data()), folder / "logs", jobs=2, report=False)

    write_report(out["study_dir"], reps=REPS, seed=SEED, figures=False)
    return out


def _csv(path: pathlib.Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _matrix(rows: list[dict], setup: str, kind: str, opponent: str = "heuristic"):
    """(n_seeds, n_sizes) blue win rates of one set-up straight from the CSV: the sizes it has values at, the
    seeds that have all of them."""
    cells: dict[int, dict[str, float]] = defaultdict(dict)
    for r in rows:
        if (r["setup"], r["kind"], r["opponent"], r["team"], r["metric"], r["status"]) == \
                (setup, kind, opponent, "blue", "win_rate", "ok"):
            cells[int(r["seed"])][r["eval_size"]] = float(r["value"])
    sizes = [s for s in SIZES if any(s in c for c in cells.values())]
    seeds = sorted(s for s, c in cells.items() if all(size in c for size in sizes))
    return np.array([[cells[s][size] for size in sizes] for s in seeds]).reshape(len(seeds), len(sizes)), seeds, sizes


def test_every_run_is_evaluated_at_every_size_and_the_mlp_actor_is_skipped(study):
    assert study["failed"] == []
    rows = _csv(study["transfer"])
    runs = {r["run_id"] for r in rows}
    assert len(runs) == 5
    for run_id in runs:
        mine = [r for r in rows if r["run_id"] == run_id and r["opponent"] == "heuristic"]
        assert {(r["kind"], r["eval_size"]) for r in mine} >= {(k, s) for k in ("final", "absolute", "untrained")
                                                              for s in SIZES}
    mlp = [r for r in rows if r["setup"] == "1v1_mlp_actor"]
    skipped = {(r["kind"], r["eval_size"]) for r in mlp if r["status"] == "skipped"}
    assert skipped == {(k, s) for k in ("final", "absolute", "untrained") for s in ("2v2", "3v3")}
    assert all("MLP actor" in r["detail"] and r["value"] == "" for r in mlp if r["status"] == "skipped")
    assert all(r["status"] == "ok" for r in mlp if r["eval_size"] == "1v1")
    assert all(r["status"] == "ok" for r in rows if r["setup"] != "1v1_mlp_actor")
    # Each run's file and the merged one carry their integrity records.
    for spec in study["runs"]:
        assert read_transfer(pathlib.Path(spec.run_dir) / "transfer.csv", verify=True, spec=spec)
    assert json.loads(record_path(study["transfer"]).read_text())["rows"] == len(rows)


def test_own_size_cells_are_the_protocols_final_and_absolute_evaluations(study):
    results = {(r["run_id"], r["kind"], r["team"], r["metric"]): r["value"]
               for r in _csv(study["results"]) if r["opponent"] == "heuristic"}
    own = [r for r in _csv(study["transfer"]) if r["eval_size"] == r["train_size"] and r["opponent"] == "heuristic"
           and r["kind"] != "untrained"]
    assert own and all(results[(r["run_id"], r["kind"], r["team"], r["metric"])] == r["value"] for r in own)


def test_report_matrix_is_recomputed_from_the_csv(study):
    from rliable import library, metrics

    rows = _csv(study["transfer"])
    summary = json.loads((study["study_dir"] / "report.json").read_text())
    groups = {(g["algo"], g["critic"], tuple(s["setup"] for s in g["setups"])): g for g in summary["transfer"]}
    entity = groups[("mappo", "MlpCriticPolicy", ("1v1_entity", "2v2_entity"))]
    assert entity["eval_sizes"] == SIZES and entity["from_scratch"] == {"1v1": "1v1_entity", "2v2": "2v2_entity",
                                                                        "3v3": None}
    for setup in ("1v1_entity", "2v2_entity"):
        for kind in ("final", "absolute", "untrained"):
            scores, seeds, sizes = _matrix(rows, setup, kind)
            assert seeds == [0, 1] and sizes == SIZES
            np.random.seed(SEED)
            point, interval = library.get_interval_estimates(
                {"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s[:, j]) for j in range(s.shape[1])]),
                reps=REPS)
            cells = entity["matrix"][kind][setup]
            for j, size in enumerate(sizes):
                assert cells[size]["seeds"] == seeds
                assert cells[size]["iqm"]["point"] == pytest.approx(point["x"][j], abs=1e-12)
                assert (cells[size]["iqm"]["low"], cells[size]["iqm"]["high"]) == pytest.approx(
                    (interval["x"][0][j], interval["x"][1][j]), abs=1e-12)
    # The MLP actor's set-up: its own size only, the rest skipped with the model's reason.
    mlp = groups[("mappo", "MlpCriticPolicy", ("1v1_mlp_actor",))]
    cells = mlp["matrix"]["final"]["1v1_mlp_actor"]
    assert set(cells) == set(SIZES) and cells["1v1"]["n_runs"] == 1
    assert "MLP actor" in cells["2v2"]["skipped"] and "MLP actor" in cells["3v3"]["skipped"]
    assert mlp["scores"]["final"]["1v1_mlp_actor"]["2v2"]["reason"].startswith("skipped: ")


def test_report_score_and_cross_play_are_recomputed_from_the_csv(study):
    from rliable import metrics

    rows = _csv(study["transfer"])
    summary = json.loads((study["study_dir"] / "report.json").read_text())
    entity = next(g for g in summary["transfer"] if g["from_scratch"].get("2v2") == "2v2_entity")

    def values(setup, kind, size, opponent="heuristic"):
        return [float(r["value"]) for r in sorted(rows, key=lambda r: int(r["seed"]))
                if (r["setup"], r["kind"], r["eval_size"], r["opponent"], r["team"], r["metric"], r["status"]) ==
                (setup, kind, size, opponent, "blue", "win_rate", "ok")]

    for kind in ("final", "absolute"):
        z, u, f = values("1v1_entity", kind, "2v2"), values("1v1_entity", "untrained", "2v2"), \
            values("2v2_entity", kind, "2v2")
        iqm = [metrics.aggregate_iqm(np.array(x)) for x in (z, u, f)]
        cell = entity["scores"][kind]["1v1_entity"]["2v2"]
        if abs(iqm[2] - iqm[1]) > 1e-9:
            assert cell["point"] == pytest.approx((iqm[0] - iqm[1]) / (iqm[2] - iqm[1]))
            assert cell == transfer_report.transfer_score(z, u, f, REPS, SEED, 0.95)
        else:
            assert "no gain to normalise by" in cell["reason"]
        assert entity["scores"][kind]["1v1_entity"]["1v1"]["reason"].startswith("own size")
        assert "no from-scratch runs" in entity["scores"][kind]["2v2_entity"]["3v3"]["reason"]
    # Cross-play: the 1v1 blue against the 2v2 run's red (same seed), which trained; not the other way round.
    cross = [r for r in rows if r["opponent"] == "cross_play"]
    assert {(r["setup"], r["eval_size"], r["detail"]) for r in cross} == {
        ("1v1_entity", "2v2", f"2v2_entity/MlpCriticPolicy/default/seed_{s}") for s in (0, 1)}
    assert {r["seed"] for r in cross if r["detail"].endswith(f"seed_{r['seed']}")} == {"0", "1"}
    cell = entity["cross_play"]["1v1_entity"]["2v2"]
    assert cell["iqm"]["point"] == pytest.approx(metrics.aggregate_iqm(np.array(values("1v1_entity", "final", "2v2",
                                                                                        "cross_play"))))
    assert "trained blue only" in entity["cross_play"]["2v2_entity"]["1v1"]["reason"]
    assert "no set-up of this group is trained at 3v3" in entity["cross_play"]["1v1_entity"]["3v3"]["reason"]
    text = (study["study_dir"] / "report.md").read_text(encoding="utf-8")
    assert "## Transfer across team sizes" in text and "Normalised transfer score" in text and "Cross-play" in text


def test_transfer_heatmap_png_and_svg(study, tmp_path):
    summary = json.loads((study["study_dir"] / "report.json").read_text())
    group = summary["transfer"][0]
    paths = transfer_report.plot_transfer(group, tmp_path / transfer_report.figure_name(group), 0.95)
    assert [p.suffix for p in paths] == [".png", ".svg"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and b"<svg" in paths[1].read_bytes()[:400]
    values, labels, texts = transfer_report.heatmap_values(group, "final")
    assert values.shape == (len(group["setups"]) + 1, len(SIZES)) and labels[-1] == "from scratch"


def test_report_refuses_a_damaged_merged_transfer_file(study, tmp_path):
    from sb3_marl_gnn.zoo.study.report import write_report

    for name in ("results.csv", "results.json", "transfer.csv", "transfer.json"):
        (tmp_path / name).write_bytes((study["study_dir"] / name).read_bytes())
    text = (tmp_path / "transfer.csv").read_text(encoding="utf-8")
    (tmp_path / "transfer.csv").write_text(text[:-20], encoding="utf-8")
    with pytest.raises(ValueError, match="transfer.csv: the file does not match its integrity record"):
        write_report(tmp_path, reps=REPS, figures=False)


@pytest.mark.slow
def test_a_damaged_run_transfer_file_is_evaluated_again_without_training(study, capsys):
    """A run's transfer.csv cut: the next command moves it aside and evaluates the run's saved policies
    again (no training: its results.csv stays as it was), giving the same merged file."""
    spec = next(s for s in study["runs"] if s.setup == "2v2_entity" and s.seed == 1)
    run_file = pathlib.Path(spec.run_dir) / "transfer.csv"
    run_dir = pathlib.Path(spec.run_dir)
    before, results = run_file.read_text(encoding="utf-8"), (run_dir / "results.csv").read_text(encoding="utf-8")
    merged = study["transfer"].read_text(encoding="utf-8")
    run_file.write_text(before[:-5], encoding="utf-8")
    again = run_study(_write(study["study_dir"].parents[2], _study_data()), study["study_dir"].parents[1], jobs=1,
                      report=False)
    assert "moved aside to transfer.csv.damaged" in capsys.readouterr().out
    assert run_file.read_text(encoding="utf-8") == before
    assert again["transfer"].read_text(encoding="utf-8") == merged
    assert (run_dir / "results.csv").read_text(encoding="utf-8") == results
    # Not trained again: one zoo run folder, one training command in the run's log.
    assert len(list((run_dir / "mappo").glob("Defence-2v2-v0_*"))) == 1
    log = (run_dir / "run.log").read_text(encoding="utf-8")
    assert sum(line.startswith("zoo train") for line in log.splitlines()) == 1 and log.count("transfer evaluation") == 2
