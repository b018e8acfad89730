"""Every script in benchmarks/ runs in its --quick mode and prints a table whose values make sense.

The default suite runs one cheap script (``critic_throughput.py``: the dense and PyG graph critics and the
MLP critic, a few seconds); the ``slow`` suite runs every script, one process after another, so a broken
benchmark fails ``python -m pytest -m slow``. Each run has a time budget (``TIMEOUT_S``, scaled by the
environment variable ``SB3_MARL_GNN_TEST_TIME_FACTOR`` for a slow or busy machine), and a failed run
names the script, how it ended and the end of its output.

The checks read the printed markdown tables (``table``), not the sentences around them.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))
#: The start of each script's (first) table: its markdown header row.
TABLE_HEADER = {
    "blue_lead_sweep.py": "| blue `lead_steps` |",
    "cli_startup.py": "| command | tree |",
    "code_size.py": "| revision | file |",
    "critic_probe.py": "| gradient steps |",
    "critic_throughput.py": "| n | batch | model |",
    "cross_play.py": "| blue group | blue trained at |",
    "entity_actor.py": "| actor | CPU s per rollout (median) |",
    "env_throughput.py": "| config | n_envs | env-steps/s |",
    "learning_curve.py": "| timesteps |",
    "maddpg_options.py": "| option (actor_gradient, critic_dtype) |",
    "mappo_curves.py": "| timesteps | MAPPO | MADDPG |",
    "plot_curves.py": "| timesteps |",
    "pettingzoo_games.py": "| policy | mean episode return |",
    "scripted_outcomes.py": "| blue | red | size |",
    "train_step.py": "| set-up | critic | reference ms |",
    "transfer_matrix.py": "| group | trained at | runs |",
    "train_throughput.py": "| algorithm | env-steps/s |",
    "thread_defaults.py": "| setting |",
}
#: Seconds a --quick run may take before it is killed (times SB3_MARL_GNN_TEST_TIME_FACTOR). Each takes
#: under 30 s on one thread of a 2-core machine; the budget is for a loaded or much slower one.
DEFAULT_TIMEOUT_S = 900.0
TIMEOUT_S: dict[str, float] = {"learning_curve.py": 1800.0, "maddpg_options.py": 1800.0,
                               "thread_defaults.py": 1800.0, "train_throughput.py": 1800.0}
#: Characters of a failed run's output shown in the failure.
TAIL = 3000


def time_factor() -> float:
    text = os.environ.get("SB3_MARL_GNN_TEST_TIME_FACTOR", "1")
    try:
        factor = float(text)
    except ValueError:
        factor = math.nan
    if not (math.isfinite(factor) and factor > 0):
        raise ValueError(f"SB3_MARL_GNN_TEST_TIME_FACTOR must be a positive number, got {text!r}")
    return factor


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return "unknown signal"


def run_script(name: str, *args: str) -> str:
    """The output (stdout and stderr) of ``benchmarks/<name> <args>``; fails the test, naming the script,
    its exit status and its output's end, if it does not exit 0 within its budget."""
    timeout = TIMEOUT_S.get(name, DEFAULT_TIMEOUT_S) * time_factor()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    # A session of its own, so that a timeout kills the script's child processes too.
    proc = subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / name), *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
        status = None if proc.returncode == 0 else (
            f"killed by signal {-proc.returncode} ({_signal_name(-proc.returncode)})" if proc.returncode < 0
            else f"exited {proc.returncode}")
    except subprocess.TimeoutExpired:
        if hasattr(os, "killpg"):
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
        out, _ = proc.communicate()
        status = f"timed out after {timeout:g} s (SB3_MARL_GNN_TEST_TIME_FACTOR scales the budget)"
    if status is not None:
        pytest.fail(f"benchmarks/{' '.join((name, *args))}: {status}; the last {TAIL} characters of its output:\n"
                    f"{out[-TAIL:]}", pytrace=False)
    return out


def table(out: str, header: str) -> list[dict[str, str]]:
    """The rows of the first markdown table in ``out`` whose header row starts with ``header``: one dict per
    row after the separator, keyed by the header's cells (a table with no data row gives ``[]``)."""
    lines = out.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(header)]
    assert starts, f"no table with the header {header!r} in:\n{out[-TAIL:]}"
    start = starts[0]

    def cells(line: str) -> list[str]:
        return [cell.strip() for cell in line.strip().removeprefix("|").removesuffix("|").split("|")]

    keys = cells(lines[start])
    separator = lines[start + 1] if start + 1 < len(lines) else ""
    assert set(separator.replace("|", "").strip()) <= set("-: ") and "-" in separator, (
        f"the header {lines[start]!r} is not followed by a separator row:\n{out[-TAIL:]}")
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        values = cells(line)
        assert len(values) == len(keys), f"row {line!r} has {len(values)} cells, the header {len(keys)}"
        rows.append(dict(zip(keys, values)))
    return rows


def num(cell: str) -> float:
    """The number a cell starts with: ``"1,710"``, ``"87%"``, ``"9 %"``, ``"1.55x / 1.46x"``, ``"0.10 ± 0.00"``,
    ``"0.00 (8 games, 0k)"`` and ``"0.20 *"`` give 1710, 87, 9, 1.55, 0.1, 0 and 0.2."""
    first = cell.split()[0] if cell.split() else cell
    value = float(first.replace(",", "").removesuffix("x").removesuffix("%"))
    assert math.isfinite(value), f"{cell!r} is not a finite number"
    return value


def column(rows: list[dict[str, str]], key: str) -> list[float]:
    return [num(row[key]) for row in rows]


def by_label(rows: list[dict[str, str]], key: str) -> dict[str, dict[str, str]]:
    return {row[key]: row for row in rows}


def between(values: list[float], low: float, high: float) -> bool:
    return bool(values) and all(low <= v <= high for v in values)


# ----------------------------------------------------------------------------------------- checks per script
# Each takes a script's --quick output and asserts on its table(s).


def check_blue_lead_sweep(out: str) -> None:
    rows = table(out, TABLE_HEADER["blue_lead_sweep.py"])
    assert column(rows, "blue `lead_steps`") == [0, 1, 2, 3], rows
    for key in ("scripted red win rate", "best feinting red win rate"):
        assert between(column(rows, key), 0, 1), rows
    for row in rows:  # the best feint's switch step and angle
        t_switch, angle = (float(v) for v in row["its switch step, angle"].split(","))
        assert t_switch >= 1 and 0 < angle < math.pi, row


def check_cli_startup(out: str) -> None:
    rows = table(out, TABLE_HEADER["cli_startup.py"])
    assert [(r["command"], r["tree"]) for r in rows] == [("zoo --help", "working tree"),
                                                         ("zoo train --help", "working tree")], rows
    for row in rows:
        low, high = (float(v) for v in row["CPU s (min-max)"].split("-"))
        assert 0 < low <= num(row["CPU s (median)"]) <= high and num(row["wall s (median)"]) > 0, row
        assert row["imports torch"] == "no", row  # the help path imports no torch (tests/zoo/test_zoo_startup.py)


def check_code_size(out: str) -> None:
    rows = table(out, TABLE_HEADER["code_size.py"])
    now = [r for r in rows if r["revision"] == "working tree"]
    assert now and now[-1]["file"] == "total", rows
    for key in ("lines", "code lines", "code tokens", "statements"):
        values = column(now, key)
        assert all(v > 0 for v in values) and values[-1] == sum(values[:-1]), (key, now)
    assert all(num(r["lines"]) >= num(r["code lines"]) for r in now), now


def check_critic_probe(out: str) -> None:
    rows = table(out, TABLE_HEADER["critic_probe.py"])
    steps = column(rows, "gradient steps")
    assert len(steps) >= 2 and steps[0] == 0 and steps == sorted(steps), rows
    column(rows, "mean Q")  # finite
    assert between(column(rows, "cos(dQ/da, to nearest red)"), -1, 1), rows


def check_critic_throughput(out: str) -> None:
    rows = table(out, TABLE_HEADER["critic_throughput.py"])
    assert {r["model"] for r in rows} == {"QCritic dense", "QCritic pyg", "MlpQCritic"}, rows
    # milliseconds to one decimal: the MLP's may print 0.0 on a fast machine, the graph critics' not
    assert all(v >= 0 for v in column(rows, "forward ms") + column(rows, "forward+backward ms")), rows
    graph = [r for r in rows if r["model"].startswith("QCritic")]
    assert all(v > 0 for v in column(graph, "forward+backward ms")), rows
    dense = [r for r in rows if r["model"] == "QCritic dense"]
    assert all(num(r["dense speed-up vs PyG (fwd / fwd+bwd)"]) > 0 for r in dense), rows
    training = table(out, "| batch | QCritic dense | MlpQCritic |")
    assert training and all(v > 0 for v in column(training, "QCritic dense") + column(training, "MlpQCritic"))
    actor = table(out, "| B | n variants by hand through forward | QCritic.q_per_drone |")
    assert actor and all(v > 0 for v in column(actor, "QCritic.q_per_drone")), actor


def check_env_throughput(out: str) -> None:
    rows = table(out, TABLE_HEADER["env_throughput.py"])
    configs = [r["config"] for r in rows]
    # the mpe2 reference is whichever simple_tag version is installed (v3 or v4)
    assert any(c.startswith("mpe2 simple_tag_v") for c in configs), configs
    assert {"defence vec 1v1", "defence vec 3v3", "defence parallel_env 3v3"} <= set(configs), configs
    for row in rows:
        steps, agent_steps = num(row["env-steps/s"]), num(row["agent-steps/s"])
        assert steps > 0 and agent_steps >= steps and num(row["ratio to mpe2 (same agents)"]) > 0, row


def check_learning_curve(out: str) -> None:
    rows = table(out, TABLE_HEADER["learning_curve.py"])
    assert rows and all(r["timesteps"].startswith("seed ") for r in rows), rows
    evals = [k for k in rows[0] if k.startswith("eval ")]
    assert evals and all(between(column(rows, k), 0, 1) for k in evals), rows


def check_maddpg_options(out: str) -> None:
    rows = by_label(table(out, TABLE_HEADER["maddpg_options.py"]), "option (actor_gradient, critic_dtype)")
    assert set(rows) == {"per_drone, float32", "joint, float32", "per_drone, bfloat16", "joint, bfloat16"}, rows
    assert all(num(r["env-steps/s"]) > 0 for r in rows.values()), rows
    assert num(rows["per_drone, float32"]["vs per_drone, float32"]) == 1, rows
    learning = table(out, "| option | untrained win rate |")
    assert learning, out[-TAIL:]
    for key in ("untrained win rate", "trained win rate"):
        assert between(column(learning, key), 0, 1), learning


def check_mappo_curves(out: str) -> None:
    rows = table(out, TABLE_HEADER["mappo_curves.py"])
    steps = column(rows, "timesteps")
    assert len(steps) >= 2 and steps[0] == 0 and steps == sorted(steps), rows
    assert between(column(rows, "MAPPO") + column(rows, "MADDPG"), 0, 1), rows


def check_plot_curves(out: str) -> None:
    rows = table(out, TABLE_HEADER["plot_curves.py"])
    assert [r["timesteps"] for r in rows] == ["group 0 (2 seeds)", "group 1 (2 seeds)"], rows
    points = [k for k in rows[0] if k not in ("timesteps", "final: games, seconds, win rate")]
    assert points and all(between(column(rows, k), 0, 1) for k in points), rows


def check_scripted_outcomes(out: str) -> None:
    rows = table(out, TABLE_HEADER["scripted_outcomes.py"])
    matchups = {(r["blue"], r["red"]) for r in rows}
    assert matchups == {("scripted", "scripted"), ("passive", "scripted"), ("scripted", "passive")}, rows
    outcomes = ("red_win", "blue_exit", "red_exit", "blue_win")
    for row in rows:
        fractions = [num(row[o]) for o in outcomes]
        # every episode ends in exactly one of the four outcomes (each cell is rounded to 3 decimals)
        assert between(fractions, 0, 1) and abs(sum(fractions) - 1) <= 0.0025, row
        assert num(row["mean length"]) >= 1 and num(row["mean tags"]) >= 0, row
    # a passive blue never tags, so the scripted red wins more often against it than against the scripted blue
    red_win = {(r["blue"], r["red"], r["size"]): num(r["red_win"]) for r in rows}
    for blue, red, size in red_win:
        if (blue, red) == ("scripted", "scripted"):
            assert red_win["passive", "scripted", size] > red_win[blue, red, size], rows


def check_thread_defaults(out: str) -> None:
    rows = by_label(table(out, TABLE_HEADER["thread_defaults.py"]), "setting")
    assert {"library default (n_threads=1)", "n_threads=1"} <= set(rows), rows
    # one decimal: a fast machine may print 0.0
    assert all(num(r["MADDPG (s)"]) >= 0 for r in rows.values()), rows


def check_train_throughput(out: str) -> None:
    rows = by_label(table(out, TABLE_HEADER["train_throughput.py"]), "algorithm")
    td3, gnn, mlp = "SB3 TD3, MlpPolicy 3x128 (shared by all drones)", "MADDPG, GnnCriticPolicy", \
        "MADDPG, MlpCriticPolicy"
    assert set(rows) == {td3, gnn, mlp}, rows
    for row in rows.values():
        assert num(row["env-steps/s"]) > 0 and num(row["compute-bound ceiling, env-steps/s"]) > 0, row
        assert 0 <= num(row["% of ceiling"]) <= 100, row
    assert num(rows[td3]["vs TD3"]) == 1 and num(rows[mlp]["vs MADDPG-MLP"]) == 1, rows
    # the work count: the graph critic does more matmul work per gradient step than the MLP critic
    flops = {k: num(r["GFLOP per gradient step"]) for k, r in rows.items()}
    assert flops[gnn] > 2 * flops[mlp] > 0, flops


def check_train_step(out: str) -> None:
    # the script exits non-zero when a step's parameters differ from today's per-team step's
    rows = by_label(table(out, TABLE_HEADER["train_step.py"]), "critic")
    assert set(rows) == {"MlpCriticPolicy", "GnnCriticPolicy"}, rows
    for row in rows.values():
        ref, per_team, batched = (num(row[k]) for k in ("reference ms", "per-team ms", "batched ms"))
        assert ref > 0 and per_team > 0 and batched > 0, row
        assert num(row["batched / per-team"]) == pytest.approx(per_team / batched, rel=0.05), row
        assert num(row["bf16 / per-team"]) == pytest.approx(per_team / num(row["batched bf16 ms"]), rel=0.05), row
        calls = [num(x) for x in row["aten calls (per-team / batched)"].split("/")]
        assert calls[0] > calls[1] > 0, row  # the batched step runs each layer once for both teams
        assert num(row["MFLOP per step"]) > 0 and num(row["floor ms"]) >= 0, row
    assert num(rows["GnnCriticPolicy"]["MFLOP per step"]) > num(rows["MlpCriticPolicy"]["MFLOP per step"]), rows
    mappo = by_label(table(out, "| set-up | critic | per-team ms per minibatch |"), "critic")
    assert set(mappo) == {"MlpCriticPolicy", "GnnCriticPolicy"}, mappo
    for row in mappo.values():
        per_team, batched = num(row["per-team ms per minibatch"]), num(row["batched ms"])
        assert per_team > 0 and batched > 0, row
        assert num(row["batched / per-team"]) == pytest.approx(per_team / batched, rel=0.05), row
        calls = [num(x) for x in row["aten calls (per-team / batched)"].split("/")]
        assert calls[0] > calls[1] > 0, row


def check_entity_actor(out: str) -> None:
    rows = by_label(table(out, TABLE_HEADER["entity_actor.py"]), "actor")
    assert set(rows) == {"mlp", "entity", "entity-32"}, rows
    for row in rows.values():
        assert num(row["CPU ms per 1,000 drone steps"]) > 0 and num(row["CPU ms per game"]) > 0, row
    assert num(rows["mlp"]["vs mlp"]) == 1 and num(rows["entity"]["vs mlp"]) > 0, rows
    moved = table(out, "| move | first (s) |")
    assert len(moved) == 1 and num(moved[0]["first (s)"]) > 0, moved


def check_transfer_matrix(out: str) -> None:
    rows = table(out, TABLE_HEADER["transfer_matrix.py"])
    labels = [(row["group"], row["trained at"]) for row in rows]
    assert ("tiny entity", "1v1") in labels and ("tiny entity", "2v2") in labels, labels
    assert any(group.startswith("untrained") for group, _ in labels), labels
    for row in rows:  # every cell an IQM in [0, 1] with its interval around it
        for size in ("1v1", "2v2", "3v3"):
            point, low, high = (float(x) for x in row[size].replace("[", "").replace("]", "").replace(",", "").split())
            assert 0 <= low <= point <= high <= 1, row


def check_cross_play(out: str) -> None:
    rows = table(out, TABLE_HEADER["cross_play.py"])
    labels = [(row["blue group"], row["blue trained at"]) for row in rows]
    assert labels == [("tiny entity", "1v1"), ("tiny entity", "2v2"), ("untrained", "-")], labels
    for row in rows:  # an IQM in [0, 1] with its interval around it; red's IQM in [0, 1]
        point, low, high = (float(x) for x in row["blue win rate"].replace("[", "").replace("]", "").replace(
            ",", "").split())
        assert 0 <= low <= point <= high <= 1 and 0 <= num(row["red win rate (IQM)"]) <= 1, row
    poi = by_label(rows, "blue trained at")
    assert poi["2v2"]["P(blue run beats a from-scratch blue run)"] == "-", rows  # the from-scratch row itself
    assert 0 <= num(poi["1v1"]["P(blue run beats a from-scratch blue run)"]) <= 1, rows


def check_pettingzoo_games(out: str) -> None:
    rows = table(out, TABLE_HEADER["pettingzoo_games.py"])
    assert [r["policy"] for r in rows] == ["random", "GnnCriticPolicy", "MlpCriticPolicy"], rows
    # simple_spread's rewards are negative distances and collision penalties, over 25 steps
    assert between(column(rows, "mean episode return"), -500, 0), rows
    for row in rows:
        assert len(row["per seed"].split(",")) == 2, row  # --quick: 2 seeds


CHECKS: dict[str, Callable[[str], None]] = {
    "blue_lead_sweep.py": check_blue_lead_sweep,
    "cli_startup.py": check_cli_startup,
    "code_size.py": check_code_size,
    "critic_probe.py": check_critic_probe,
    "critic_throughput.py": check_critic_throughput,
    "cross_play.py": check_cross_play,
    "entity_actor.py": check_entity_actor,
    "env_throughput.py": check_env_throughput,
    "learning_curve.py": check_learning_curve,
    "maddpg_options.py": check_maddpg_options,
    "mappo_curves.py": check_mappo_curves,
    "plot_curves.py": check_plot_curves,
    "scripted_outcomes.py": check_scripted_outcomes,
    "thread_defaults.py": check_thread_defaults,
    "train_step.py": check_train_step,
    "train_throughput.py": check_train_throughput,
    "pettingzoo_games.py": check_pettingzoo_games,
    "transfer_matrix.py": check_transfer_matrix,
}


# ------------------------------------------------------------------------------------------------------ tests


def test_every_script_has_a_table_check():
    assert set(SCRIPTS) == set(TABLE_HEADER), "add the new benchmark script's table header to TABLE_HEADER"
    assert set(SCRIPTS) == set(CHECKS), "add a check of the new benchmark script's table to CHECKS"


def test_table_reads_a_markdown_table():
    out = "note\n| a | b c |\n|---|---:|\n| x | 1,710 |\n| y | 9 % |\n\n| a | z |\n|---|---|\n| w | 0 |\n"
    rows = table(out, "| a |")
    assert rows == [{"a": "x", "b c": "1,710"}, {"a": "y", "b c": "9 %"}]
    assert column(rows, "b c") == [1710, 9]
    assert [num(c) for c in ("1.55x / 1.46x", "0.10 ± 0.00", "0.00 (8 games, 0k)", "0.20 *", "87%")] == [
        1.55, 0.1, 0, 0.2, 87]
    with pytest.raises(AssertionError, match="no table"):
        table(out, "| missing |")
    with pytest.raises(AssertionError, match="finite"):
        num("nan")


def test_critic_throughput_quick():
    """The default suite's one benchmark run: the cheapest script that builds and times the library's critics."""
    check_critic_throughput(run_script("critic_throughput.py", "--quick"))


@pytest.mark.slow
@pytest.mark.parametrize("name", SCRIPTS)
def test_quick_mode_runs_and_prints_its_table(name):
    CHECKS[name](run_script(name, "--quick"))


@pytest.mark.slow
def test_train_throughput_measures_mappo_beside_sb3_ppo():
    rows = by_label(table(run_script("train_throughput.py", "--algo", "mappo", "--quick"),
                          TABLE_HEADER["train_throughput.py"]), "algorithm")
    graph, mlp, ppo = "MAPPO, graph value", "MAPPO, MLP value", "SB3 PPO, rows"
    assert {graph, mlp, ppo} <= set(rows), rows
    for row in rows.values():
        assert num(row["env-steps/s"]) > 0 and num(row["compute-bound ceiling, env-steps/s"]) > 0, row
        assert 0 < num(row["share of time in train"]) <= 100 and 0 <= num(row["% of ceiling"]) <= 100, row
    assert num(rows[ppo]["x SB3 PPO"]) == 1, rows
    # the work count: the graph value does more matmul work per env-step than SB3 PPO's MLP value
    mflop = {k: num(r["MFLOP per env-step"]) for k, r in rows.items()}
    assert mflop[graph] > 2 * mflop[ppo] > 0, mflop
