"""Every script in benchmarks/ runs in its --quick mode and prints its table (a broken benchmark fails CI)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))
# A line every script's table has: its markdown header row.
TABLE_HEADER = {
    "blue_lead_sweep.py": "| blue `lead_steps` |",
    "code_size.py": "| revision | file |",
    "critic_probe.py": "| gradient steps |",
    "critic_throughput.py": "| n | batch | model |",
    "env_throughput.py": "| config | n_envs | env-steps/s |",
    "learning_curve.py": "| timesteps |",
    "maddpg_options.py": "| option (actor_gradient, critic_dtype) |",
    "mappo_curves.py": "| timesteps | MAPPO | MADDPG |",
    "plot_curves.py": "| timesteps |",
    "scripted_outcomes.py": "| blue | red | size |",
    "train_throughput.py": "| algorithm | env-steps/s |",
    "thread_defaults.py": "| setting |",
}


@pytest.fixture(scope="module")
def runs() -> dict[str, subprocess.CompletedProcess]:
    """All scripts at once, each in its own process (their imports dominate; two cores overlap them)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    procs = {name: subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / name), "--quick"], cwd=ROOT,
                                    env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for name in SCRIPTS}
    out = {}
    for name, proc in procs.items():
        try:
            stdout, _ = proc.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, _ = proc.communicate()
        out[name] = subprocess.CompletedProcess(proc.args, proc.returncode, stdout)
    return out


def test_every_script_has_a_table_check():
    assert set(SCRIPTS) == set(TABLE_HEADER), "add the new benchmark script's table header to TABLE_HEADER"


@pytest.mark.parametrize("name", SCRIPTS)
def test_quick_mode_runs_and_prints_its_table(runs, name):
    run = runs[name]
    assert run.returncode == 0, f"{name} --quick exited {run.returncode}:\n{run.stdout[-3000:]}"
    lines = run.stdout.splitlines()
    header = [i for i, line in enumerate(lines) if line.startswith(TABLE_HEADER[name])]
    assert header, f"{name} --quick printed no table:\n{run.stdout[-3000:]}"
    # a header, its separator row and at least one data row
    body = [line for line in lines[header[0] + 2:] if line.startswith("|")]
    assert lines[header[0] + 1].startswith("|") and body, run.stdout[-3000:]


def test_env_throughput_measures_the_installed_simple_tag(runs):
    # mpe2 1.2 renamed simple_tag_v3 to simple_tag_v4; the script takes whichever is installed
    assert "| mpe2 simple_tag_v" in runs["env_throughput.py"].stdout


def test_train_throughput_measures_mappo_beside_sb3_ppo():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    script = str(ROOT / "benchmarks" / "train_throughput.py")
    run = subprocess.run([sys.executable, script, "--algo", "mappo", "--quick"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    rows = {line.split("|")[1].strip() for line in run.stdout.splitlines() if line.startswith("| ")}
    assert {"MAPPO, graph value", "MAPPO, MLP value", "SB3 PPO, rows"} <= rows, run.stdout
    assert "Target: MAPPO-GNN >= 0.5x SB3 PPO in the same run:" in run.stdout
    # the work count: the graph value does more matmul work per env-step than SB3 PPO's MLP value
    mflop = {line.split("|")[1].strip(): float(line.split("|")[5]) for line in run.stdout.splitlines()
             if line.startswith("| ") and "env-steps/s" not in line}
    assert mflop["MAPPO, graph value"] > 2 * mflop["SB3 PPO, rows"] > 0, run.stdout
    assert "At equal efficiency (same share of the ceiling) MAPPO-GNN would run at" in run.stdout
