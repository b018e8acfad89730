"""``zoo study``: study files, expansion, the evaluation protocol, the local and Ray executors, restarts.

The quick study (zoo_configs/studies/quick_study.yml: 1v1 MADDPG and MAPPO, both teams learning, both
critics, 2 seeds, 24 games per run) is run once with the local executor (module fixture); the Ray
executor, the two-node cluster with a worker killed, and a driver killed with SIGKILL then restarted
must give the same ``results.csv`` (all columns but ``cpu_seconds``, a measurement of the machine).
"""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest
import yaml

from sb3_marl_gnn.zoo.study.evaluation import eval_points, read_interim
from sb3_marl_gnn.zoo.study.results import COLUMNS, read_results
from sb3_marl_gnn.zoo.study.runner import prepare, run_one, run_study
from sb3_marl_gnn.zoo.study.spec import expand, load_study, parse_study, scaled_budgets

ROOT = pathlib.Path(__file__).resolve().parents[2]
QUICK = ROOT / "zoo_configs" / "studies" / "quick_study.yml"
SEED_STUDY = ROOT / "zoo_configs" / "studies" / "seed_study.yml"
CPU = COLUMNS.index("cpu_seconds")


def _without_cpu(path: pathlib.Path) -> list[str]:
    """The file's lines with the cpu_seconds field blanked (everything else must match byte for byte)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out = []
    for line in lines:
        fields = line.split(",")
        out.append(",".join(fields[:CPU] + [""] + fields[CPU + 1:]) if len(fields) == len(COLUMNS) else line)
    return out


def _study_file(tmp_path: pathlib.Path, name: str = "quick_study", **changes) -> pathlib.Path:
    data = yaml.safe_load(QUICK.read_text(encoding="utf-8"))
    data["name"] = name
    for key, value in changes.items():
        if key == "setups_only":
            data["setups"] = {k: v for k, v in data["setups"].items() if k in value}
        else:
            data[key] = value
    path = tmp_path / f"{name}.yml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


# ------------------------------------------------------------------ study files (fast)
def test_quick_study_expands_to_setups_x_critics_x_seeds(tmp_path):
    runs = expand(load_study(QUICK), tmp_path)
    assert len(runs) == 2 * 2 * 2
    ids = [r.run_id for r in runs]
    assert ids[0] == "1v1_maddpg/GnnCriticPolicy/default/seed_0"
    assert ids[-1] == "1v1_mappo/MlpCriticPolicy/default/seed_1"
    assert len(set(ids)) == len(ids)
    for r in runs:
        assert r.params["policy"] == r.critic and r.params["learning_teams"] == ["blue", "red"]
        assert r.run_dir == str((tmp_path / "studies" / "quick_study" / "runs" / r.run_id).resolve())
        assert r.variant == ""
    assert [r.seed for r in expand(load_study(QUICK), tmp_path, seeds=3)][:3] == [0, 1, 2]


def test_factors_cross_config_keys_and_named_bundles(tmp_path):
    study = parse_study({
        "name": "s", "seeds": [3, 5],
        "factors": {"critic": ["MlpCriticPolicy"], "learning_rate": [5e-4, 1e-3]},
        "setups": {"a": {"env": "Defence-1v1-v0", "algo": "maddpg", "games": 10,
                         "factors": {"settings": {"study": {}, "recipe": {"params": {"n_steps": 3},
                                                                          "env_kwargs": {"exit_penalty": 10.0}}}}}},
    }, tmp_path / "s.yml")
    runs = expand(study, tmp_path)
    assert len(runs) == 1 * 2 * 2 * 2
    variants = sorted({r.variant for r in runs})
    assert variants == ["learning_rate=0.0005;settings=recipe", "learning_rate=0.0005;settings=study",
                        "learning_rate=0.001;settings=recipe", "learning_rate=0.001;settings=study"]
    recipe = next(r for r in runs if r.variant == "learning_rate=0.001;settings=recipe" and r.seed == 5)
    assert recipe.params["n_steps"] == 3 and recipe.params["learning_rate"] == 1e-3
    assert recipe.env_kwargs == {"exit_penalty": 10.0}
    assert recipe.run_id == "a/MlpCriticPolicy/learning_rate=0.001;settings=recipe/seed_5"
    prepare(recipe)  # a valid zoo train run


def test_checkpoints_fall_on_the_games_budget_not_the_timestep_bound(tmp_path):
    # The timestep bound is a worst case (every game lasting max_cycles); checkpoints over it came late or
    # never for runs whose games end early, so a killed run trained again from its first step.
    study = parse_study({
        "name": "ck", "seeds": 1, "protocol": {"checkpoints": 4, "n_evaluations": 2, "eval_games": 4},
        "factors": {"critic": ["MlpCriticPolicy"]},
        "setups": {"a": {"env": "Defence-2v2-v0", "algo": "maddpg", "games": 1001}},
    }, tmp_path / "s.yml")
    argv, manager = prepare(expand(study, tmp_path)[0])
    assert argv[argv.index("--save-freq-games") + 1] == "251"  # ceil(1001 / 4)
    assert "--save-freq" not in argv and "--save-replay-buffer" in argv
    assert manager.save_freq_games() == 251


@pytest.mark.parametrize("change, message", [
    ({"setup": {}}, "did you mean 'setups'"),
    ({"setups": {"a": {"env": "Defence-1v1-v0", "algo": "maddpg", "game": 10}}}, "did you mean 'games'"),
    ({"setups": {"a": {"env": "Defence-1v1-v0", "algo": "madpg", "games": 10}}}, "unknown algorithm 'madpg'"),
    ({"setups": {"a": {"env": "Defence-1v1", "algo": "maddpg", "games": 10}}}, "unknown env id"),
    ({"setups": {"a": {"env": "Defence-1v1-v0", "algo": "maddpg", "games": 0}}}, "games must be an int >= 1"),
    ({"factors": {"critic": ["GnnCritic"]}}, "did you mean 'GnnCriticPolicy'"),
    ({"protocol": {"n_evaluation": 20}}, "did you mean 'n_evaluations'"),
    ({"seeds": "ten"}, "seeds must be a number of seeds"),
])
def test_bad_study_file_gives_a_clear_error(tmp_path, change, message):
    data = {"name": "s", "setups": {"a": {"env": "Defence-1v1-v0", "algo": "maddpg", "games": 10}}, **change}
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        load_study(path)


def test_bad_config_key_is_refused_before_any_run(tmp_path, capsys):
    from sb3_marl_gnn.zoo.cli import main

    data = {"name": "s", "setups": {"a": {"env": "Defence-1v1-v0", "algo": "maddpg", "games": 10,
                                          "params": {"learning_rat": 1e-3}}}}
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ValueError, match="did you mean 'learning_rate'"):
        run_study(path, tmp_path / "logs")
    assert not (tmp_path / "logs" / "studies" / "s" / "runs").exists()
    with pytest.raises(SystemExit) as exit_info:
        main(["study", str(path), "-f", str(tmp_path / "logs")], exit_on_error=True)
    assert exit_info.value.code == 2 and "learning_rat" in capsys.readouterr().err


def test_seed_study_holds_the_study_experiments(tmp_path):
    study = load_study(SEED_STUDY)
    runs = expand(study, tmp_path)
    setups = {r.setup: r for r in runs}
    assert {s: (r.algo, r.env_id, r.games) for s, r in setups.items()} == {
        "1v1_maddpg": ("maddpg", "Defence-1v1-v0", 5000), "1v1_maddpgv2": ("maddpgv2", "Defence-1v1-v0", 5000),
        "1v1_mappo": ("mappo", "Defence-1v1-v0", 5000), "2v2_maddpgv2": ("maddpgv2", "Defence-2v2-v0", 5000),
        "3v3_maddpgv2": ("maddpgv2", "Defence-3v3-v0", 2500),  # both scaled, of 10,000 games
        "3v3_maddpgv2_recipe": ("maddpgv2", "Defence-3v3-v0", 10000),
        "2v2_mappo": ("mappo", "Defence-2v2-v0", 10000), "3v3_mappo": ("mappo", "Defence-3v3-v0", 10000)}
    assert scaled_budgets(study) == {"2v2_maddpgv2": {"games": 5000, "full_games": 10000},
                                     "3v3_maddpgv2": {"games": 2500, "full_games": 10000}}
    assert {r.critic for r in runs} == {"GnnCriticPolicy", "MlpCriticPolicy"}
    assert all(r.params["learning_teams"] == ["blue", "red"] for r in runs)
    assert study.protocol.n_evaluations >= 20 and study.protocol.final_games == 1000
    assert study.protocol.absolute_factor == 10
    assert any("recipe" in r.variant for r in runs if r.setup == "3v3_maddpgv2_recipe")
    for r in {(r.setup, r.critic, r.variant): r for r in runs}.values():
        prepare(r)  # every set-up is a valid zoo train run


def test_setups_runs_a_part_of_the_study(tmp_path, capsys):
    """``--setups 1v1_*`` lists exactly the 1v1 runs, in the same folders as the whole study's."""
    from sb3_marl_gnn.zoo.cli import main

    logs = tmp_path / "logs"
    main(["study", str(SEED_STUDY), "--setups", "1v1_*", "--dry-run", "-f", str(logs)])
    listed = [line.split(":")[0] for line in capsys.readouterr().out.splitlines() if "[" in line]
    whole = expand(load_study(SEED_STUDY), logs)
    assert listed == [r.run_id for r in whole if r.setup.startswith("1v1_")]
    assert len(listed) == 3 * 2 * 10  # three algorithms x two critics x the protocol's 10 seeds
    main(["study", str(SEED_STUDY), "--setups", "3v3_*", "1v1_mappo", "--dry-run", "-f", str(logs)])
    listed = {line.split("/")[0] for line in capsys.readouterr().out.splitlines() if "[" in line}
    assert listed == {"3v3_maddpgv2", "3v3_maddpgv2_recipe", "3v3_mappo", "1v1_mappo"}
    with pytest.raises(ValueError, match="matches no set-up.*1v1_maddpg, 1v1_maddpgv2"):
        run_study(SEED_STUDY, log_folder=logs, setups=["4v4_*"], dry_run=True)


@pytest.mark.parametrize("name", sorted(p.name for p in SEED_STUDY.parent.glob("*.yml") if p != SEED_STUDY))
def test_every_shipped_study_file_is_valid(name, tmp_path, capsys):
    """The other shipped study files (the quick study, the speed-up study) parse and every run's config is
    valid (a dry run checks each before listing it); the seed study has its own test above."""
    out = run_study(SEED_STUDY.parent / name, log_folder=tmp_path, dry_run=True)
    listed = [line for line in capsys.readouterr().out.splitlines() if line.endswith("[queued]")]
    assert len(listed) == len(out["runs"]) > 0


def test_eval_points_are_evenly_spaced_in_games():
    assert eval_points(5000, 20) == list(range(250, 5001, 250))
    assert eval_points(24, 3) == [8, 16, 24]
    assert eval_points(10, 3) == [4, 7, 10]


# ------------------------------------------------------------------ one run (fast: ~10 s)
def test_run_one_writes_the_protocol_rows(tmp_path):
    spec = next(r for r in expand(load_study(QUICK), tmp_path)
                if r.run_id == "1v1_maddpg/MlpCriticPolicy/default/seed_0")
    rows = run_one(spec)
    path = pathlib.Path(spec.run_dir) / "results.csv"
    assert path.read_text(encoding="utf-8").splitlines()[0] == ",".join(COLUMNS)
    assert read_results(path) == rows
    col = {c: i for i, c in enumerate(COLUMNS)}
    interim = [r for r in rows if r[col["kind"]] == "interim"]
    protocol = spec.protocol
    assert sorted({r[col["eval_index"]] for r in interim}) == list(range(protocol.n_evaluations))
    games = {r[col["eval_index"]]: r[col["games"]] for r in interim}
    assert all(games[k] >= p for k, p in enumerate(eval_points(spec.games, protocol.n_evaluations)))
    # The last interim point is the end of training: the final policy's.
    final = [r for r in rows if r[col["kind"]] == "final"]
    assert {(r[col["games"]], r[col["timesteps"]]) for r in final} == \
        {(games[protocol.n_evaluations - 1], interim[-1][col["timesteps"]])}
    assert all(games[k] < games[k + 1] for k in range(protocol.n_evaluations - 1)) or spec.games < 4 * 3
    assert {(r[col["team"]], r[col["opponent"]]) for r in rows} == {
        ("blue", "heuristic"), ("red", "heuristic"), ("blue", "head_to_head"), ("red", "head_to_head")}
    assert {r[col["metric"]] for r in rows} == {"win_rate", "exit_rate", "collisions_opponents"}
    n = {k: {r[col["n_episodes"]] for r in rows if r[col["kind"]] == k} for k in ("interim", "final", "absolute")}
    assert n == {"interim": {protocol.eval_games}, "final": {protocol.final_games},
                 "absolute": {protocol.absolute_factor * protocol.eval_games}}
    # The absolute metric re-evaluates each team's best interim policy (its games / timesteps).
    records = read_interim(pathlib.Path(spec.run_dir) / "interim.jsonl")
    for team in ("blue", "red"):
        best = max(records, key=lambda r: (r["results"][team]["heuristic"]["win_rate"], -r["eval_index"]))
        absolute = [r for r in rows if r[col["kind"]] == "absolute" and r[col["team"]] == team]
        assert {r[col["games"]] for r in absolute} == {best["games"]}
    # The zoo run folder is an ordinary zoo train run, and it finished.
    zoo_run = pathlib.Path(spec.run_dir) / "maddpg" / "Defence-1v1-v0_1"
    assert (zoo_run / "Defence-1v1-v0.zip").is_file() and (zoo_run / "Defence-1v1-v0" / "command.txt").is_file()
    # Again: a finished run is read back, not trained again.
    mtime = path.stat().st_mtime_ns
    assert run_one(spec) == rows and path.stat().st_mtime_ns == mtime


def test_a_normalized_run_evaluates_with_its_statistics(tmp_path):
    """normalize in a study: the evaluations play in a frozen VecNormalize, each snapshot keeps its statistics."""
    data = yaml.safe_load(QUICK.read_text(encoding="utf-8"))
    setup = data["setups"]["1v1_maddpg"]
    setup["params"]["normalize"] = True
    data["setups"] = {"1v1_maddpg": setup}
    data["seeds"] = 1
    data["factors"] = {"critic": ["MlpCriticPolicy"]}
    path = tmp_path / "normalized.yml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    (spec,) = expand(load_study(path), tmp_path)
    rows = run_one(spec)
    col = {c: i for i, c in enumerate(COLUMNS)}
    assert {r[col["kind"]] for r in rows} == {"interim", "final", "absolute"}
    records = read_interim(pathlib.Path(spec.run_dir) / "interim.jsonl")
    snapshots = [pathlib.Path(spec.run_dir) / r["snapshot"] for r in records if r["snapshot"]]
    assert snapshots, "the first interim evaluation is a best, so it has a snapshot"
    for snapshot in snapshots:
        stats = list(snapshot.parent.glob(snapshot.stem + "_vecnormalize.*"))
        assert len(stats) == 1, f"{snapshot} has no statistics beside it: {sorted(snapshot.parent.iterdir())}"
    # The statistics the evaluation used are the run's, not fresh ones: a model without them is refused.
    from sb3_marl_gnn.maddpg import MADDPG
    from sb3_marl_gnn.zoo.study.evaluation import final_and_absolute

    model = MADDPG.load(snapshots[0], device="cpu")
    with pytest.raises(ValueError, match="no statistics"):
        final_and_absolute(model, spec.run_dir, spec.protocol, game_env=_normalized_env())


def _normalized_env():
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_marl_gnn.vec.defence_vec_env import make_defence_vec_env

    return VecNormalize(make_defence_vec_env(n_envs=2, seed=0, max_cycles=10))


# ------------------------------------------------------------------ whole studies (slow)
@pytest.fixture(scope="module")
def local_quick(tmp_path_factory):
    """The quick study with the local executor, 2 jobs (the reference results)."""
    folder = tmp_path_factory.mktemp("local")
    out = run_study(QUICK, folder, jobs=2, report=False)
    return out["results"]


@pytest.mark.slow
def test_local_quick_study(local_quick, reference):
    rows = read_results(local_quick)
    assert len({r[COLUMNS.index("run_id")] for r in rows}) == 8
    lines = local_quick.read_text(encoding="utf-8").splitlines()
    assert lines[0] == ",".join(COLUMNS)
    # The merged file is the runs' files, sorted; a rerun skips every finished run and writes the same file.
    text = local_quick.read_text(encoding="utf-8")
    out = run_study(QUICK, local_quick.parents[2], jobs=2, report=False)
    assert out["results"].read_text(encoding="utf-8") == text
    # A run's rows do not depend on the other runs of the study, nor on the jobs or order.
    assert _subset(_without_cpu(local_quick), "1v1_mappo", "MlpCriticPolicy") == \
        reference("1v1_mappo", "MlpCriticPolicy")


def _subset(lines: list[str], setup: str, critic: str) -> list[str]:
    return [lines[0]] + [line for line in lines[1:] if line.split(",")[1] == setup and line.split(",")[4] == critic]


_REFERENCES: dict[tuple[str, str], pathlib.Path] = {}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """``reference(setup, critic)``: that part of the quick study (2 seeds), uninterrupted, local executor."""

    def get(setup: str, critic: str) -> list[str]:
        if (setup, critic) not in _REFERENCES:
            folder = tmp_path_factory.mktemp("reference")
            study = _study_file(folder, setups_only=[setup], factors={"critic": [critic]})
            _REFERENCES[(setup, critic)] = run_study(study, folder / "logs", jobs=2, report=False)["results"]
        return _without_cpu(_REFERENCES[(setup, critic)])

    return get


def _checkpointed(run: pathlib.Path) -> bool:
    """The run has a complete exact checkpoint (its model file is written last, atomically) and an
    interim evaluation, and has not finished."""
    return not (run / "results.csv").is_file() and bool(read_interim(run / "interim.jsonl")) and \
        any(p.name.split("_")[2].isdigit() for p in run.glob("*/*/rl_model_*_steps.zip"))


@pytest.mark.slow
def test_driver_killed_and_restarted_gives_the_same_results(reference, tmp_path):
    """SIGKILL of the driver (and its pool) mid-run, then the same command: the same results.csv."""
    study = _study_file(tmp_path, setups_only=["1v1_maddpg"], factors={"critic": ["MlpCriticPolicy"]})
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "sb3_marl_gnn.zoo", "study", str(study), "--jobs", "1", "-f", str(logs), "--no-report"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    runs = logs / "studies" / "quick_study" / "runs" / "1v1_maddpg" / "MlpCriticPolicy" / "default"
    deadline = time.time() + 300
    # Kill once the second run has an exact checkpoint and an evaluation, before it finishes.
    while time.time() < deadline:
        if (runs / "seed_0" / "results.csv").is_file() and _checkpointed(runs / "seed_1"):
            break
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)
    else:
        pytest.fail("the study did not reach its second run's checkpoint in time")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    interrupted = not (runs / "seed_1" / "results.csv").is_file()
    assert not (logs / "studies" / "quick_study" / "results.csv").is_file()
    subprocess.run(cmd, env=env, check=True, timeout=600, capture_output=True)
    merged = logs / "studies" / "quick_study" / "results.csv"
    assert _without_cpu(merged) == reference("1v1_maddpg", "MlpCriticPolicy")
    if interrupted:
        log = (runs / "seed_1" / "run.log").read_text(encoding="utf-8")
        assert "--resume: continuing" in log  # it went on from its checkpoint


def _ray_or_skip() -> None:
    pytest.importorskip("ray")
    if shutil.which("ray") is None:
        pytest.skip("the ray command line is not installed")


@pytest.mark.slow
def test_ray_executor_gives_the_same_results(reference, tmp_path):
    _ray_or_skip()
    study = _study_file(tmp_path, setups_only=["1v1_mappo"], factors={"critic": ["GnnCriticPolicy"]})
    out = run_study(study, tmp_path / "logs", jobs=2, executor="ray", report=False, results_dir=tmp_path / "bundles")
    assert _without_cpu(out["results"]) == reference("1v1_mappo", "GnnCriticPolicy")
    # Each Ray task hands its bundle back with its rows (its run folder may be on another machine).
    written = sorted(p.relative_to(tmp_path / "bundles").as_posix() for p in (tmp_path / "bundles").rglob("*.json"))
    assert written == sorted(f"{r.run_id}.json" for r in out["runs"]), written


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_node_ray_cluster_with_a_killed_worker(reference, tmp_path):
    """A head and a second node on loopback, one CPU each; one run's worker is killed mid-run; the task is
    retried, resumes from the run's checkpoint, and the study's results are the same."""
    _ray_or_skip()
    port = _free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAY_USAGE_STATS_ENABLED": "0"}
    ray = shutil.which("ray")
    common = ["--num-cpus=1", "--disable-usage-stats"]
    try:
        subprocess.run([ray, "start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1",
                        "--include-dashboard=false", *common], env=env, check=True, timeout=120, capture_output=True)
        subprocess.run([ray, "start", f"--address=127.0.0.1:{port}", "--node-ip-address=127.0.0.1", *common],
                       env=env, check=True, timeout=120, capture_output=True)
        study = _study_file(tmp_path, setups_only=["1v1_maddpg"], factors={"critic": ["GnnCriticPolicy"]})
        logs = tmp_path / "logs"
        cmd = [sys.executable, "-m", "sb3_marl_gnn.zoo", "study", str(study), "--executor", "ray", "--address",
               f"127.0.0.1:{port}", "-f", str(logs), "--no-report"]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        runs = logs / "studies" / "quick_study" / "runs" / "1v1_maddpg" / "GnnCriticPolicy" / "default"
        killed = None
        deadline = time.time() + 300
        while killed is None and time.time() < deadline and proc.poll() is None:
            for run in sorted(runs.glob("seed_*")):
                pid_file = run / ".worker_pid"
                if pid_file.is_file() and _checkpointed(run):
                    killed = int(pid_file.read_text().strip())
                    os.kill(killed, signal.SIGKILL)
                    break
            time.sleep(0.05)
        output, _ = proc.communicate(timeout=600)
        assert proc.returncode == 0, output.decode()
        assert killed is not None, "no run was caught mid-run"
        merged = logs / "studies" / "quick_study" / "results.csv"
        assert _without_cpu(merged) == reference("1v1_maddpg", "GnnCriticPolicy")
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, timeout=120, capture_output=True)


@pytest.mark.slow
def test_killed_local_worker_costs_only_its_run(reference, tmp_path):
    """Two runs at once on the local executor; one worker is killed with SIGKILL mid-run: that run starts
    again from its checkpoint, the other is untouched, and the study's results are an undisturbed one's."""
    study = _study_file(tmp_path, setups_only=["1v1_maddpg"], factors={"critic": ["MlpCriticPolicy"]})
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "sb3_marl_gnn.zoo", "study", str(study), "--jobs", "2", "-f", str(logs),
           "--no-report"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    runs = logs / "studies" / "quick_study" / "runs" / "1v1_maddpg" / "MlpCriticPolicy" / "default"
    killed = None
    deadline = time.time() + 300
    while killed is None and time.time() < deadline and proc.poll() is None:
        for run in sorted(runs.glob("seed_*")):
            if (run / ".worker_pid").is_file() and _checkpointed(run):
                killed = int((run / ".worker_pid").read_text().strip())
                os.kill(killed, signal.SIGKILL)
                break
        time.sleep(0.05)
    output, _ = proc.communicate(timeout=600)
    text = output.decode()
    assert proc.returncode == 0, text
    assert killed is not None, "no run was caught mid-run"
    assert "its worker died (killed by signal 9)" in text and "failed" not in text, text
    assert _without_cpu(logs / "studies" / "quick_study" / "results.csv") == \
        reference("1v1_maddpg", "MlpCriticPolicy")


@pytest.mark.slow
def test_cut_results_of_a_finished_run_are_redone_the_same(local_quick):
    """A finished run's results.csv cut inside its last value: the next command moves it aside, recomputes
    the run's rows from its files (final model, best snapshots) and writes the same merged file."""
    study_dir = local_quick.parent
    before = _without_cpu(local_quick)
    run_file = study_dir / "runs" / "1v1_maddpg" / "GnnCriticPolicy" / "default" / "seed_1" / "results.csv"
    run_text = run_file.read_text(encoding="utf-8")
    run_file.write_text(run_text[:-3], encoding="utf-8")
    out = run_study(QUICK, study_dir.parents[1], jobs=1, report=False)
    assert _without_cpu(out["results"]) == before
    assert run_file.read_text(encoding="utf-8") == run_text  # cpu_seconds too: they come from the run's files
    assert (run_file.parent / "results.csv.damaged").read_text(encoding="utf-8") == run_text[:-3]
