"""The study report: ``results.csv`` -> ``report.md``, ``report.json``, ``marl_eval.json`` and figures (PNG + SVG).

``python -m sb3_marl_gnn.zoo.study.report STUDY_DIR`` (or :func:`write_report`) reads
``STUDY_DIR/results.csv`` (the tidy layout of docs/study.md, "Results files": one row per run x evaluation
x team x metric) and writes into ``STUDY_DIR``:

* ``report.md``: per set-up, critic and variant, and per evaluation (``final``: 1,000 games of the final
  policy; ``absolute``: the best interim policy on 10x the interim games) and opponent, the win rates,
  screen exits and collisions with opponents per drone of each team as IQM and mean over seeds with 95 %
  stratified-bootstrap intervals; the probability that the graph critic (``GnnCriticPolicy``) beats the
  MLP critic (``MlpCriticPolicy``) per set-up, with its interval; CPU seconds per run.
* ``report.json``: the same numbers at full precision (for tests and other tools).
* ``marl_eval.json``: the interim and absolute evaluations in marl-eval's raw-data layout
  (environment / task / algorithm / run / ``step_<i>`` with ``step_count`` / ``absolute_metrics``).
* ``figures/``: the study's bar charts (IQM with interval whiskers), sample-efficiency curves (IQM with
  interval bands against training games and against CPU seconds), the probability-of-improvement plot
  and the performance profiles.
* with ``transfer.csv`` (a study with ``eval_sizes``), the section "Transfer across team sizes"
  (:mod:`~sb3_marl_gnn.zoo.study.transfer_report`): per set-up group and critic, the train-size x
  eval-size matrix of blue's win rates, the from-scratch row, the untrained baseline, the normalised
  transfer score and the cross-play cells, with intervals, and ``figures/transfer_*`` heatmaps.

Every interval comes from :mod:`sb3_marl_gnn.zoo.intervals` (rliable), with one bootstrap seed, so the
report is reproducible. See docs/study.md, "Report and intervals".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import re
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any, TextIO

import numpy as np

from sb3_marl_gnn.common.io.save_util import atomic_write_text
from sb3_marl_gnn.zoo import intervals
from sb3_marl_gnn.zoo.study.results import (
    OPPONENTS,
    TEAMS,
    DamagedResults,
    Row,
    check_record,
    read_rows,
    record_path,
)
from sb3_marl_gnn.zoo.study.spec import read_budgets

METRICS = {"win_rate": "win rate", "exit_rate": "screen exits",
           "collisions_opponents": "collisions with opponents per drone"}
#: The figures' axis labels (short: they share a row).
SHORT_NAMES = {"win_rate": "win rate", "exit_rate": "screen exits", "collisions_opponents": "collisions per drone"}
GRAPH_CRITIC, MLP_CRITIC = "GnnCriticPolicy", "MlpCriticPolicy"
CRITIC_NAMES = {GRAPH_CRITIC: "graph critic", MLP_CRITIC: "MLP critic"}
#: marl-eval's environment name for the defence game.
MARL_EVAL_ENV = "defence"
#: The report's stages in the order :func:`write_report` runs them (a stage with nothing to do is skipped).
STAGES = ("intervals", "transfer", "figures", "files", "done")


# ----------------------------------------------------------------------------------------------------------------
# Progress and CPU time


@dataclasses.dataclass(frozen=True)
class ReportStep:
    """One progress event of :func:`write_report`: ``done`` of ``total`` items of ``stage`` (one of
    :data:`STAGES`), ``elapsed`` seconds after the report began. Each stage starts with ``done == 0``."""

    stage: str
    done: int
    total: int
    elapsed: float


#: What :func:`write_report` calls with each :class:`ReportStep`.
ProgressFn = Callable[[ReportStep], None]

_STAGE_NAMES = {"intervals": "bootstrap intervals", "transfer": "transfer intervals", "figures": "figures",
                "files": "report files", "done": "done"}


class ProgressPrinter:
    """Prints :func:`write_report`'s progress: a line when a stage starts and then at most one every
    ``every`` seconds, e.g. ``[report] figures 3/12, 1 min 40 s so far``, so that a report of many set-ups
    (minutes of bootstraps and drawing) is never silent for long.

    Args:
        stream: where the lines go (default ``sys.stdout`` at each call).
        every: seconds between two lines of one stage.
        prefix: the lines' first word.
        clock: the time source (a test's fake clock).
    """

    def __init__(self, stream: TextIO | None = None, every: float = 15.0, prefix: str = "[report]",
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.stream, self.every, self.prefix, self.clock = stream, every, prefix, clock
        self.last_stage: str | None = None
        self.last_time = -float("inf")

    def __call__(self, step: ReportStep) -> None:
        now = self.clock()
        if step.stage == self.last_stage and now - self.last_time < self.every:
            return
        self.last_stage, self.last_time = step.stage, now
        if step.stage == "done":
            text = f"{self.prefix} written in {format_duration(step.elapsed)}"
        else:
            text = (f"{self.prefix} {_STAGE_NAMES.get(step.stage, step.stage)} {step.done}/{step.total}, "
                    f"{format_duration(step.elapsed)} so far")
        print(text, file=self.stream if self.stream is not None else sys.stdout, flush=True)


class _Tracker:
    """Counts a report's items per stage and sends each step to a :data:`ProgressFn` (none: nothing)."""

    def __init__(self, progress: ProgressFn | None, started: float | None = None) -> None:
        self.progress = progress
        self.start = time.perf_counter() if started is None else started
        self.stage, self.done, self.total = "", 0, 0

    def begin(self, stage: str, total: int) -> None:
        self.stage, self.done, self.total = stage, 0, total
        self._send()

    def step(self) -> None:
        self.done += 1
        self._send()

    def _send(self) -> None:
        if self.progress is not None:
            self.progress(ReportStep(self.stage, self.done, self.total, time.perf_counter() - self.start))


def format_duration(seconds: float) -> str:
    """A wall or CPU time for people: ``0.4 s``, ``42 s``, ``3 min 20 s``, ``2.35 h`` (hours only from one hour
    on, so a short study does not read ``0.00 h``)."""
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        minutes, rest = divmod(int(round(seconds)), 60)
        return f"{minutes} min {rest} s" if rest else f"{minutes} min"
    return f"{seconds / 3600:.2f} h"


def format_cpu_time(seconds: float) -> str:
    """CPU time in the unit that fits: ``42 CPU seconds``, ``12.5 CPU minutes``, ``2.35 CPU-hours``.

    Raises:
        ValueError: for a negative or non-finite number of seconds.
    """
    if not (isinstance(seconds, (int, float)) and not isinstance(seconds, bool)) or not 0 <= seconds < float("inf"):
        raise ValueError(f"CPU time must be a finite number of seconds >= 0, got {seconds!r}")
    if seconds < 60:
        return f"{seconds:.1f} CPU seconds" if seconds < 10 else f"{seconds:.0f} CPU seconds"
    if seconds < 3600:
        return f"{seconds / 60:.1f} CPU minutes"
    return f"{seconds / 3600:.2f} CPU-hours"


def _seconds_cell(seconds: float) -> str:
    """A table cell of CPU seconds: whole seconds, with a decimal below 10 s (a tiny run is not ``0``)."""
    return f"{seconds:.1f}" if seconds < 10 else f"{seconds:,.0f}"


def read_results(path: str | pathlib.Path) -> list[Row]:
    """The rows of a study's ``results.csv`` (a study folder or the file).

    Raises:
        ValueError: the file is missing or empty, lacks a column, holds a value of the wrong type or an
            unknown kind / opponent / team / metric, or holds the same evaluation twice.
    """
    file = pathlib.Path(path)
    if file.is_dir():
        file = file / "results.csv"
    if not file.is_file():
        raise ValueError(f"{file} not found: the study report reads the results.csv that `zoo study` writes "
                         "in the study folder (logs/studies/<name>/results.csv)")
    if record_path(file).is_file():  # written by zoo study; files from elsewhere (docs/data) may have none
        try:
            check_record(file)
        except DamagedResults as err:
            raise ValueError(f"{err}; run the study command again to rewrite it from the runs' files") from None
    rows = read_rows(file)
    if not rows:
        raise ValueError(f"{file} holds no results yet: run the study first")
    return rows


# ----------------------------------------------------------------------------------------------------------------
# Aggregation


def _arm_label(arm: tuple[str, str, str]) -> str:
    setup, variant, critic = arm
    return " ".join(p for p in (setup, variant, CRITIC_NAMES.get(critic, critic)) if p)


#: The study's scaled set-ups while a report is rendered: ``{set-up: {"games", "full_games"}}`` (budgets.json).
_BUDGETS: dict[str, dict[str, int]] = {}


def _condition_label(setup: str, variant: str) -> str:
    label = f"{setup} ({variant})" if variant else setup
    budget = _BUDGETS.get(setup)
    if budget:  # a set-up run at fewer games than the study's own budget says so wherever it is named
        label += f" [scaled: {budget['games']:,} of {budget['full_games']:,} games]"
    return label


def _slug(text: str) -> str:
    """A file-name-safe form of a set-up / variant name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "default"


def _arms(rows: Sequence[Row]) -> list[tuple[str, str, str]]:
    """The arms in a stable order: set-up, variant, then the graph critic before the MLP critic."""
    order = {GRAPH_CRITIC: 0, MLP_CRITIC: 1}
    return sorted({r.arm for r in rows}, key=lambda a: (a[0], a[1], order.get(a[2], 2), a[2]))


def score_matrix(rows: Sequence[Row], arm: tuple[str, str, str], kind: str, opponent: str,
                 columns: Sequence[tuple[str, str]] | None = None,
                 ) -> tuple[np.ndarray, list[int], list[tuple[str, str]]]:
    """The ``(n_runs, n_columns)`` scores of one arm's ``final`` or ``absolute`` evaluations.

    Columns are ``(team, metric)`` pairs (default: every pair present, teams then metrics in
    :data:`TEAMS` / :data:`METRICS` order); only runs that have every column are kept (an unfinished run
    has no final rows yet).

    Returns:
        ``(scores, seeds, columns)``; ``seeds`` in increasing order, one per row of ``scores``.
    """
    cells: dict[int, dict[tuple[str, str], float]] = defaultdict(dict)
    for r in rows:
        if r.arm == arm and r.kind == kind and r.opponent == opponent:
            cells[r.seed][(r.team, r.metric)] = r.value
    if columns is None:
        present = {c for per_run in cells.values() for c in per_run}
        columns = [(t, m) for t in TEAMS for m in METRICS if (t, m) in present]
    seeds = sorted(s for s, per_run in cells.items() if all(c in per_run for c in columns))
    scores = np.array([[cells[s][c] for c in columns] for s in seeds], dtype=np.float64).reshape(len(seeds),
                                                                                               len(columns))
    return scores, seeds, list(columns)


def curve_tensor(rows: Sequence[Row], arm: tuple[str, str, str], opponent: str,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], list[tuple[str, str]]]:
    """One arm's interim evaluations as ``(n_runs, n_columns, n_points)``, with the x axes.

    Only runs that reached the arm's last evaluation index (with every column) are kept, so every point
    aggregates the same runs.

    Returns:
        ``(curves, games, cpu_seconds, seeds, columns)``: ``games`` and ``cpu_seconds`` are ``(n_points,)``
        means over the kept runs (every run of a set-up is evaluated at the same games; CPU time varies).
    """
    cells: dict[int, dict[tuple[int, str, str], float]] = defaultdict(dict)
    xs: dict[int, dict[int, tuple[int, float]]] = defaultdict(dict)
    for r in rows:
        if r.arm == arm and r.kind == "interim" and r.opponent == opponent:
            cells[r.seed][(r.eval_index, r.team, r.metric)] = r.value
            xs[r.seed][r.eval_index] = (r.games, r.cpu_seconds)
    if not cells:
        return np.zeros((0, 0, 0)), np.zeros(0), np.zeros(0), [], []
    n_points = 1 + max(i for per_run in cells.values() for i, _, _ in per_run)
    present = {(t, m) for per_run in cells.values() for _, t, m in per_run}
    columns = [(t, m) for t in TEAMS for m in METRICS if (t, m) in present]
    seeds = sorted(s for s, per_run in cells.items()
                   if all((i, t, m) in per_run for i in range(n_points) for t, m in columns))
    curves = np.array([[[cells[s][(i, t, m)] for i in range(n_points)] for t, m in columns] for s in seeds],
                      dtype=np.float64).reshape(len(seeds), len(columns), n_points)
    games = np.array([np.mean([xs[s][i][0] for s in seeds]) for i in range(n_points)]) if seeds else np.zeros(0)
    cpu = np.array([np.mean([xs[s][i][1] for s in seeds]) for i in range(n_points)]) if seeds else np.zeros(0)
    return curves, games, cpu, seeds, columns


def _run_costs(rows: Sequence[Row]) -> dict[tuple[str, str, str], dict[int, tuple[float, int, bool]]]:
    """Per arm and seed: ``(CPU seconds, training games, finished)`` (the latest row of the run)."""
    out: dict[tuple[str, str, str], dict[int, tuple[float, int, bool]]] = defaultdict(dict)
    for r in rows:
        cpu, games, done = out[r.arm].get(r.seed, (0.0, 0, False))
        out[r.arm][r.seed] = (max(cpu, r.cpu_seconds), max(games, r.games), done or r.kind == "final")
    return out


def aggregate(rows: Sequence[Row], reps: int = intervals.DEFAULT_REPS, seed: int = intervals.DEFAULT_SEED,
              confidence: float = intervals.CONFIDENCE, progress: ProgressFn | None = None,
              started: float | None = None) -> dict[str, Any]:
    """Every number of the report (JSON data): aggregates, probabilities of improvement, CPU costs.

    ``progress`` gets the ``intervals`` stage (:class:`ReportStep`): one step per (arm, kind, opponent) and
    per set-up and kind of the probability of improvement, each one bootstrap; its ``elapsed`` counts from
    ``started`` (a ``time.perf_counter()`` value; default: the call).

    Each aggregate is one :func:`sb3_marl_gnn.zoo.intervals.aggregate_estimates` call on the arm's
    :func:`score_matrix` for that kind and opponent (all columns at once), with ``seed``; each probability of
    improvement one :func:`~sb3_marl_gnn.zoo.intervals.probability_of_improvement` call on the two
    critics' win-rate matrices (one column per team, against the scripted opponent), with ``seed``.
    """
    out: dict[str, Any] = {"settings": {"reps": reps, "seed": seed, "confidence": confidence,
                                        "method": "rliable stratified bootstrap, percentile intervals"},
                           "studies": sorted({r.study for r in rows}), "aggregates": [],
                           "probability_of_improvement": [], "cpu": []}
    arms = _arms(rows)
    costs = _run_costs(rows)
    conditions = sorted({(a[0], a[1]) for a in arms})
    tracker = _Tracker(progress, started)
    tracker.begin("intervals", len(arms) * 2 * len(OPPONENTS) + len(conditions) * 2)

    def mean_cpu(arm: tuple[str, str, str]) -> float | None:
        done = [v[0] for v in costs.get(arm, {}).values() if v[2]]
        return float(np.mean(done)) if done else None

    for arm in arms:
        for kind in ("final", "absolute"):
            for opponent in OPPONENTS:
                scores, seeds, columns = score_matrix(rows, arm, kind, opponent)
                if seeds:
                    estimates = intervals.aggregate_estimates(scores, reps, confidence, seed)
                    for (team, metric), est in zip(columns, estimates):
                        out["aggregates"].append({
                            "setup": arm[0], "variant": arm[1], "critic": arm[2], "kind": kind,
                            "opponent": opponent, "team": team, "metric": metric, "n_runs": len(seeds),
                            "seeds": seeds, "iqm": est["iqm"].as_dict(), "mean": est["mean"].as_dict()})
                tracker.step()
    def poi(setup: str, variant: str, kind: str) -> dict[str, Any] | None:
        """The graph critic's probability of improvement over the MLP critic (None: a critic has no runs)."""
        graph, _, g_cols = score_matrix(rows, (setup, variant, GRAPH_CRITIC), kind, "heuristic")
        mlp, _, m_cols = score_matrix(rows, (setup, variant, MLP_CRITIC), kind, "heuristic")
        teams = [t for t in TEAMS if (t, "win_rate") in g_cols and (t, "win_rate") in m_cols]
        if not teams or len(graph) == 0 or len(mlp) == 0:
            return None
        cols = [(t, "win_rate") for t in teams]
        x = graph[:, [g_cols.index(c) for c in cols]]
        y = mlp[:, [m_cols.index(c) for c in cols]]
        est = intervals.probability_of_improvement(x, y, reps, confidence, seed)
        cpu_x, cpu_y = mean_cpu((setup, variant, GRAPH_CRITIC)), mean_cpu((setup, variant, MLP_CRITIC))
        return {"cpu_ratio": cpu_x / cpu_y if cpu_x is not None and cpu_y else None,
                "setup": setup, "variant": variant, "kind": kind, "metric": "win_rate", "opponent": "heuristic",
                "teams": teams, "x": GRAPH_CRITIC, "y": MLP_CRITIC, "n_runs_x": len(x), "n_runs_y": len(y),
                "poi": est.as_dict()}

    for setup, variant in conditions:
        for kind in ("final", "absolute"):
            entry = poi(setup, variant, kind)
            if entry is not None:
                out["probability_of_improvement"].append(entry)
            tracker.step()
    for arm, per_seed in sorted(costs.items(), key=lambda kv: arms.index(kv[0])):
        finished = [v for v in per_seed.values() if v[2]]
        cpu = [v[0] for v in finished]
        out["cpu"].append({"setup": arm[0], "variant": arm[1], "critic": arm[2], "runs": len(per_seed),
                           "finished": len(finished), "cpu_seconds_mean": float(np.mean(cpu)) if cpu else None,
                           "cpu_seconds_min": float(min(cpu)) if cpu else None,
                           "cpu_seconds_max": float(max(cpu)) if cpu else None,
                           "games_mean": float(np.mean([v[1] for v in finished])) if finished else None,
                           "cpu_seconds_total": float(sum(v[0] for v in per_seed.values()))})
    return out


# ----------------------------------------------------------------------------------------------------------------
# report.md


def _fmt(d: dict[str, float], digits: int = 3, n_runs: int = 2) -> str:
    if n_runs < 2:  # one run: no spread over seeds to make an interval of
        return f"{d['point']:.{digits}f}"
    return intervals.format_estimate(intervals.Estimate(d["point"], d["low"], d["high"]), digits)


def _seeds(n: int) -> str:
    return f"{n} seed" if n == 1 else f"{n} seeds"


#: The at-a-glance table's columns: (heading, opponent, team, metric).
GLANCE_COLUMNS = (("head to head: blue wins", "head_to_head", "blue", "win_rate"),
                  ("red wins", "head_to_head", "red", "win_rate"),
                  ("red exits", "head_to_head", "red", "exit_rate"),
                  ("collisions per drone", "head_to_head", "blue", "collisions_opponents"),
                  ("vs scripted: blue wins", "heuristic", "blue", "win_rate"),
                  ("red wins", "heuristic", "red", "win_rate"),
                  ("red exits", "heuristic", "red", "exit_rate"))


def _glance_lines(summary: dict[str, Any]) -> list[str]:
    """One row per arm of its final policies' main numbers (IQM [interval]); the tables below have the rest.

    A column no arm has (head to head in a study where one team learns) is left out; a cell an arm lacks is
    ``-``. Head to head, blue's collisions are red's (the same contacts), given per drone.
    """
    final = {(a["setup"], a["variant"], a["critic"], a["opponent"], a["team"], a["metric"]): a
             for a in summary["aggregates"] if a["kind"] == "final"}
    if not final:
        return []
    arms = list(dict.fromkeys((k[0], k[1], k[2]) for k in final))
    columns = [c for c in GLANCE_COLUMNS if any(arm + c[1:] in final for arm in arms)]
    if columns and columns[0][1] == "heuristic":  # no head-to-head column: name the opponent in the first
        columns[0] = ("vs scripted: " + columns[0][0].split(": ")[-1], *columns[0][1:])
    out = ["## At a glance: final policies", "",
           "IQM over seeds [interval] of each arm's final evaluation; the tables below give every team, metric "
           "and evaluation, with means.", "",
           "| set-up | critic | runs | " + " | ".join(c[0] for c in columns) + " |",
           "|---|---|---|" + "---|" * len(columns)]
    for arm in arms:
        cells, runs = [], 0
        for _, opponent, team, metric in columns:
            a = final.get(arm + (opponent, team, metric))
            runs = max(runs, a["n_runs"]) if a else runs
            cells.append(_fmt(a["iqm"], 2, a["n_runs"]) if a else "-")
        out.append(f"| {_condition_label(arm[0], arm[1])} | {CRITIC_NAMES.get(arm[2], arm[2])} | {runs} | "
                   + " | ".join(cells) + " |")
    return out + [""]


def render_markdown(summary: dict[str, Any], figures: Sequence[pathlib.Path] = (), root: pathlib.Path | None = None,
                    transfer_figures: Sequence[pathlib.Path] = ()) -> str:
    """``report.md``'s text from :func:`aggregate`'s summary (with its ``transfer`` section when it has one:
    :func:`~sb3_marl_gnn.zoo.study.transfer_report.render_transfer`, showing ``transfer_figures``)."""
    s = summary["settings"]
    pct = f"{100 * s['confidence']:g} %"
    _BUDGETS.clear()
    _BUDGETS.update(summary.get("budgets", {}))
    lines = [f"# Study report: {', '.join(summary['studies'])}", "",
             f"IQM (interquartile mean) and mean over seeds, each with its {pct} stratified-bootstrap interval "
             f"[low, high] (rliable, {s['reps']:,} resamples, seed {s['seed']}). `final`: the final policy's "
             "evaluation; `absolute`: the best interim policy re-evaluated on 10x the interim games. Collisions "
             "are with opponents, per drone per game. A set-up with one run has no interval. Written by "
             "`python -m sb3_marl_gnn.zoo.study.report`.", ""]
    for setup, budget in sorted(_BUDGETS.items()):
        lines.append(f"**Scaled:** `{setup}` ran {budget['games']:,} of the study's {budget['full_games']:,} games "
                     "per run (its full budget does not fit one sitting on this kind of machine).")
    if _BUDGETS:
        lines.append("")
    lines += _glance_lines(summary)
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for a in summary["aggregates"]:
        groups[(a["kind"], a["opponent"])].append(a)
    for kind in ("final", "absolute"):
        for opponent in OPPONENTS:
            entries = groups.get((kind, opponent))
            if not entries:
                continue
            vs = "the scripted opponent" if opponent == "heuristic" else "each other (head to head)"
            lines += [f"## {kind.capitalize()} evaluation, against {vs}", "",
                      "| set-up | critic | runs | team | " + " | ".join(
                          f"{name} IQM | {name} mean" for name in METRICS.values()) + " |",
                      "|---|---|---|---|" + "---|---|" * len(METRICS)]
            cell: dict[tuple[str, str, str, str], dict[str, dict[str, Any]]] = defaultdict(dict)
            for a in entries:
                cell[(a["setup"], a["variant"], a["critic"], a["team"])][a["metric"]] = a
            for (setup, variant, critic, team), by_metric in cell.items():
                n = next(iter(by_metric.values()))["n_runs"]
                values = " | ".join(f"{_fmt(by_metric[m]['iqm'], n_runs=n)} | {_fmt(by_metric[m]['mean'], n_runs=n)}"
                                    if m in by_metric else " | " for m in METRICS)
                lines.append(f"| {_condition_label(setup, variant)} | {CRITIC_NAMES.get(critic, critic)} | {n} "
                             f"| {team} | {values} |")
            lines.append("")
    if summary["probability_of_improvement"]:
        lines += ["## Probability of improvement of the graph critic over the MLP critic", "",
                  f"P(a graph-critic run's win rate > an MLP-critic run's), against the scripted opponent, "
                  f"averaged over the learning teams, with its {pct} interval; 0.5 is no difference. At equal "
                  "training games; the last column is the graph critic's cost: its runs' mean CPU seconds over "
                  "the MLP critic's.", "",
                  "| set-up | evaluation | teams | runs (graph / MLP) | P(graph > MLP) | CPU graph / MLP |",
                  "|---|---|---|---|---|---|"]
        for p in summary["probability_of_improvement"]:
            ratio = f"{p['cpu_ratio']:.2f}x" if p["cpu_ratio"] is not None else ""
            lines.append(f"| {_condition_label(p['setup'], p['variant'])} | {p['kind']} | {', '.join(p['teams'])} "
                         f"| {p['n_runs_x']} / {p['n_runs_y']} | {_fmt(p['poi'])} | {ratio} |")
        lines.append("")
    if summary["cpu"]:
        lines += ["## CPU time", "", "Process CPU seconds of each run's training (finished runs).", "",
                  "| set-up | critic | runs (finished) | games per run | CPU s per run (mean, min-max) |",
                  "|---|---|---|---|---|"]
        total = 0.0
        for c in summary["cpu"]:
            total += c["cpu_seconds_total"]
            per_run = (f"{_seconds_cell(c['cpu_seconds_mean'])} ({_seconds_cell(c['cpu_seconds_min'])}-"
                       f"{_seconds_cell(c['cpu_seconds_max'])})" if c["cpu_seconds_mean"] is not None else "")
            games = f"{c['games_mean']:,.0f}" if c["games_mean"] is not None else ""
            critic = CRITIC_NAMES.get(c["critic"], c["critic"])
            lines.append(f"| {_condition_label(c['setup'], c['variant'])} | {critic} "
                         f"| {c['runs']} ({c['finished']}) | {games} | {per_run} |")
        lines += ["", f"CPU time of the whole study so far: {format_cpu_time(total)}.", ""]
    if summary.get("transfer"):
        from sb3_marl_gnn.zoo.study.transfer_report import render_transfer

        lines += render_transfer(summary["transfer"], s["confidence"], transfer_figures, root)
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            if f.suffix == ".png":
                rel = f.relative_to(root) if root is not None else f
                lines.append(f"![{f.stem}]({rel.as_posix()})")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------------
# marl_eval.json


def marl_eval_data(rows: Sequence[Row]) -> dict[str, Any]:
    """The interim and absolute evaluations in marl-eval's raw-data layout.

    ``{"defence": {task: {algorithm: {run: {"step_<i>": {"step_count": games, metric: [value]}, ...,
    "absolute_metrics": {metric: [value]}}}}}}`` with task ``<env_id>_<setup>`` (lower case, as marl-eval
    looks names up), algorithm ``<algo>_<critic>`` (``_<variant>`` appended when there is one), run the seed,
    step ``i`` the interim evaluation's index and ``step_count`` the training games then; metrics
    ``<team>_<metric>`` against the scripted opponent and ``<team>_<metric>_head_to_head``. Each value is a
    one-element list (a rate over the evaluation's games, as marl-eval's README allows). The final
    1,000-game evaluation has no place in this layout: it is in results.csv and report.md.
    """
    data: dict[str, Any] = {MARL_EVAL_ENV: {}}
    runs: dict[tuple[str, str, str], dict[int, dict[str, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for r in sorted(rows, key=lambda r: (r.setup, r.variant, r.critic, r.seed, r.kind, r.eval_index)):
        if r.kind == "final":
            continue
        task = f"{r.env_id}_{r.setup}".lower()
        algorithm = f"{r.algo}_{r.critic}" + (f"_{r.variant}" if r.variant else "")
        metric = f"{r.team}_{r.metric}" + ("_head_to_head" if r.opponent == "head_to_head" else "")
        step = f"step_{r.eval_index}" if r.kind == "interim" else "absolute_metrics"
        entry = runs[(task, algorithm, str(r.seed))][r.eval_index if r.kind == "interim" else -1]
        if r.kind == "interim":
            entry.setdefault(step, {"step_count": r.games})
        entry.setdefault(step, {})[metric] = [r.value]
    for (task, algorithm, run), steps in runs.items():
        ordered: dict[str, Any] = {}
        for index in sorted(i for i in steps if i >= 0):  # step_0 .. step_K-1, then absolute_metrics last
            ordered.update(steps[index])
        if -1 in steps:
            ordered.update(steps[-1])
        data[MARL_EVAL_ENV].setdefault(task, {}).setdefault(algorithm, {})[run] = ordered
    return data


# ----------------------------------------------------------------------------------------------------------------
# Figures


def _style(critic: str) -> dict[str, Any]:
    return {"linestyle": "-" if critic == GRAPH_CRITIC else "--"}


def plot_bars(summary: dict[str, Any], out: pathlib.Path, kind: str, opponent: str) -> list[pathlib.Path]:
    """The study's bar charts (win rates, screen exits, collisions per team): IQM bars with interval whiskers."""
    from sb3_marl_gnn.zoo.plots import TEAM_COLOURS, load_pyplot, save_figure

    entries = [a for a in summary["aggregates"] if a["kind"] == kind and a["opponent"] == opponent]
    if not entries:
        return []
    plt = load_pyplot()
    conditions = sorted({(a["setup"], a["variant"]) for a in entries})
    series = sorted({(a["critic"], a["team"]) for a in entries},
                    key=lambda ct: (ct[0] != GRAPH_CRITIC, ct[0], TEAMS.index(ct[1])))
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.6 * len(METRICS), 3.6), squeeze=False)
    width = 0.8 / max(len(series), 1)
    for ax, (metric, name) in zip(axes[0], SHORT_NAMES.items()):
        for j, (critic, team) in enumerate(series):
            pts, lows, highs = [], [], []
            for setup, variant in conditions:
                hit = [a for a in entries if (a["setup"], a["variant"], a["critic"], a["team"], a["metric"])
                       == (setup, variant, critic, team, metric)]
                est = hit[0]["iqm"] if hit else {"point": np.nan, "low": np.nan, "high": np.nan}
                pts.append(est["point"])
                lows.append(est["point"] - est["low"])
                highs.append(est["high"] - est["point"])
            pos = np.arange(len(conditions)) + (j - (len(series) - 1) / 2) * width
            ax.bar(pos, pts, width, yerr=[lows, highs], capsize=3, color=TEAM_COLOURS.get(team),
                   alpha=1.0 if critic == GRAPH_CRITIC else 0.55, hatch="" if critic == GRAPH_CRITIC else "//",
                   edgecolor="black", linewidth=0.5, label=f"{team}, {CRITIC_NAMES.get(critic, critic)}")
        ax.set_xticks(np.arange(len(conditions)), [_condition_label(*c) for c in conditions], rotation=15)
        ax.set_ylabel(f"{name} (IQM)")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    pct = f"{100 * summary['settings']['confidence']:g} %"
    fig.suptitle(f"{kind} evaluation vs {opponent.replace('_', ' ')}: IQM over seeds, {pct} bootstrap intervals")
    return save_figure(fig, out)


def plot_curves(rows: Sequence[Row], setup: str, variant: str, opponent: str, out: pathlib.Path,
                reps: int, seed: int, confidence: float) -> list[pathlib.Path]:
    """Sample-efficiency curves of one set-up: IQM with interval bands, against training games (top row) and
    against CPU seconds (bottom row), one column per metric, one line per critic and team."""
    from sb3_marl_gnn.zoo.plots import TEAM_COLOURS, load_pyplot, save_figure

    arms = [a for a in _arms(rows) if a[0] == setup and a[1] == variant]
    data = {arm: curve_tensor(rows, arm, opponent) for arm in arms}
    data = {arm: d for arm, d in data.items() if d[3]}
    if not data:
        return []
    plt = load_pyplot()
    fig, axes = plt.subplots(2, len(METRICS), figsize=(4.4 * len(METRICS), 6.6), squeeze=False)
    for arm, (curves, games, cpu, seeds, columns) in data.items():
        point, low, high = intervals.curve_estimates(curves, "iqm", "bootstrap", reps, confidence, seed)
        for c, (team, metric) in enumerate(columns):
            col = list(METRICS).index(metric)
            for row, x in enumerate((games, cpu)):
                ax = axes[row][col]
                line, = ax.plot(x, point[c], color=TEAM_COLOURS.get(team), **_style(arm[2]),
                                label=f"{team}, {CRITIC_NAMES.get(arm[2], arm[2])} ({_seeds(len(seeds))})")
                ax.fill_between(x, low[c], high[c], color=line.get_color(), alpha=0.15)
    for col, name in enumerate(SHORT_NAMES.values()):
        for row, xlabel in enumerate(("training games", "training CPU seconds")):
            axes[row][col].set_xlabel(xlabel)
            axes[row][col].set_ylabel(f"{name} (IQM)")
            axes[row][col].grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    pct = f"{100 * confidence:g} %"
    fig.suptitle(f"{_condition_label(setup, variant)} vs {opponent.replace('_', ' ')}: IQM over seeds, "
                 f"{pct} bootstrap bands")
    return save_figure(fig, out)


def plot_poi(summary: dict[str, Any], out: pathlib.Path) -> list[pathlib.Path]:
    """The probability of improvement of the graph critic over the MLP critic per set-up, with intervals."""
    from sb3_marl_gnn.zoo.plots import load_pyplot, save_figure

    entries = summary["probability_of_improvement"]
    if not entries:
        return []
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 0.5 + 0.4 * len(entries)))
    labels = [f"{_condition_label(p['setup'], p['variant'])}, {p['kind']}" for p in entries]
    for i, p in enumerate(entries):
        est = p["poi"]
        colour = "#285adc" if p["kind"] == "final" else "#7a7a7a"
        ax.plot([est["low"], est["high"]], [i, i], color=colour, linewidth=6, alpha=0.5, solid_capstyle="butt")
        ax.plot([est["point"]], [i], "|", color="black", markersize=12)
    ax.axvline(0.5, color="black", linestyle=":", linewidth=1)
    ax.set_yticks(np.arange(len(entries)), labels)
    ax.set_xlim(0.0, 1.0)
    ax.invert_yaxis()
    ax.set_xlabel("P(graph critic > MLP critic), win rate vs the scripted opponent")
    ax.grid(axis="x", alpha=0.3)
    return save_figure(fig, out)


def plot_profiles(rows: Sequence[Row], out: pathlib.Path, reps: int, seed: int, confidence: float,
                  kind: str = "final") -> list[pathlib.Path]:
    """Performance profiles: per set-up, the fraction of runs (teams pooled) whose win rate against the
    scripted opponent exceeds each threshold, per critic, with bootstrap bands."""
    from sb3_marl_gnn.zoo.plots import load_pyplot, save_figure

    conditions = sorted({(r.setup, r.variant) for r in rows})
    taus = np.linspace(0.0, 1.0, 41)
    panels = []
    for setup, variant in conditions:
        curves = {}
        for arm in (a for a in _arms(rows) if a[:2] == (setup, variant)):
            scores, seeds, columns = score_matrix(rows, arm, kind, "heuristic")
            cols = [i for i, (_, m) in enumerate(columns) if m == "win_rate"]
            if seeds and cols:
                curves[arm[2]] = (intervals.performance_profile(scores[:, cols], taus, reps, confidence, seed),
                                  len(seeds))
        if curves:
            panels.append(((setup, variant), curves))
    if not panels:
        return []
    plt = load_pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.8 * len(panels), 3.4), squeeze=False)
    for ax, ((setup, variant), curves) in zip(axes[0], panels):
        for critic, ((profile, low, high), n) in curves.items():
            line, = ax.plot(taus, profile, **_style(critic), label=f"{CRITIC_NAMES.get(critic, critic)} ({_seeds(n)})")
            ax.fill_between(taus, low, high, color=line.get_color(), alpha=0.15)
        ax.set_title(_condition_label(setup, variant), fontsize=9)
        ax.set_xlabel(f"win rate threshold ({kind})")
        ax.set_ylabel("fraction of runs above")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return save_figure(fig, out)


# ----------------------------------------------------------------------------------------------------------------
# Entry points


def write_report(study_dir: str | pathlib.Path, reps: int = intervals.DEFAULT_REPS,
                 seed: int = intervals.DEFAULT_SEED, confidence: float = intervals.CONFIDENCE,
                 figures: bool = True, progress: ProgressFn | None = None) -> list[pathlib.Path]:
    """Read ``<study_dir>/results.csv``; write ``report.md``, ``report.json``, ``marl_eval.json`` and figures.

    Args:
        study_dir: the study folder (``logs/studies/<name>``).
        reps: bootstrap resamples per interval.
        seed: the bootstraps' seed (the same inputs and seed give the same report).
        confidence: interval coverage.
        figures: also draw the figures (PNG and SVG under ``<study_dir>/figures``).
        progress: called with a :class:`ReportStep` as each stage of :data:`STAGES` starts and after each of its
            items (bootstraps, transfer groups, figures, files), last with stage ``done``;
            :class:`ProgressPrinter` prints them. None: silent.

    Returns:
        The written files.

    Raises:
        ValueError: for a missing or malformed results.csv (see :func:`read_results`).
    """
    from sb3_marl_gnn.zoo.study import transfer_report

    started = time.perf_counter()
    tracker = _Tracker(progress, started)
    root = pathlib.Path(study_dir)
    rows = read_results(root)
    summary = aggregate(rows, reps, seed, confidence, progress, started)
    present = {r.setup for r in rows}
    budgets = {setup: b for setup, b in read_budgets(root).items() if setup in present}
    if budgets:  # only then: a study without scaled set-ups keeps its report.json byte for byte
        summary["budgets"] = budgets
    transfer_rows = transfer_report.read_transfer_file(root)
    if transfer_rows:  # only then: a study without eval_sizes keeps its report.json byte for byte
        summary["transfer"] = transfer_report.aggregate_transfer(
            transfer_rows, reps, seed, confidence,
            on_group=lambda total: tracker.begin("transfer", total) if total is not None else tracker.step())
    written: list[pathlib.Path] = []
    figs: list[pathlib.Path] = []
    transfer_figs: list[pathlib.Path] = []
    if figures:
        # Each figure a thunk, so that the stage knows its total before the first (slow) one is drawn.
        fig_dir = root / "figures"
        transfer_jobs = [(lambda g=group: transfer_report.plot_transfer(
            g, root / "figures" / transfer_report.figure_name(g), confidence)) for group in summary.get("transfer", [])]
        jobs: list[Callable[[], list[pathlib.Path]]] = []
        for kind in ("final", "absolute"):
            for opponent in OPPONENTS:
                jobs.append(lambda k=kind, o=opponent: plot_bars(summary, fig_dir / f"bars_{k}_{o}", k, o))
        for setup, variant in sorted({(r.setup, r.variant) for r in rows}):
            for opponent in OPPONENTS:
                name = f"curves_{_slug(setup)}" + (f"_{_slug(variant)}" if variant else "") + f"_{opponent}"
                jobs.append(lambda s=setup, v=variant, o=opponent, n=name:
                            plot_curves(rows, s, v, o, fig_dir / n, reps, seed, confidence))
        jobs.append(lambda: plot_poi(summary, fig_dir / "probability_of_improvement"))
        jobs.append(lambda: plot_profiles(rows, fig_dir / "performance_profiles", reps, seed, confidence))
        tracker.begin("figures", len(transfer_jobs) + len(jobs))
        for job in transfer_jobs:
            transfer_figs += job()
            tracker.step()
        for job in jobs:
            figs += job()
            tracker.step()
    tracker.begin("files", 3)
    # Atomic: under a full disk or a kill, the previous complete report stays, never a half-written one.
    report = atomic_write_text(root / "report.md", render_markdown(summary, figs, root, transfer_figs))
    tracker.step()
    atomic_write_text(root / "report.json", json.dumps(summary, indent=1) + "\n")
    tracker.step()
    atomic_write_text(root / "marl_eval.json", json.dumps(marl_eval_data(rows), indent=1) + "\n")
    tracker.step()
    tracker.begin("done", 0)
    written += [report, root / "report.json", root / "marl_eval.json", *figs, *transfer_figs]
    return written


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_marl_gnn.zoo.study.report STUDY_DIR [--reps N] [--seed S] [--no-figures] [--merge SOURCE
    ...]``."""
    parser = argparse.ArgumentParser(prog="python -m sb3_marl_gnn.zoo.study.report",
                                     description="Write a study's report.md, marl_eval.json and figures from "
                                                 "its results.csv.")
    parser.add_argument("study_dir", type=pathlib.Path, help="the study folder (holds results.csv)")
    parser.add_argument("--reps", type=int, default=intervals.DEFAULT_REPS, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=intervals.DEFAULT_SEED, help="the bootstraps' seed")
    parser.add_argument("--no-figures", action="store_true", help="tables and JSON only")
    parser.add_argument("--quiet", action="store_true", help="no progress lines (they go to stderr)")
    parser.add_argument("--merge", nargs="+", type=pathlib.Path, metavar="SOURCE",
                        help="first merge these study folders' (or files') results.csv into STUDY_DIR/results.csv "
                             "(checked: one study, each run once, the same budgets), then report on the merge")
    args = parser.parse_args(argv)
    # Progress on stderr: stdout lists the written files, for scripts to read.
    progress = None if args.quiet else ProgressPrinter(sys.stderr)
    try:
        if args.merge:
            from sb3_marl_gnn.zoo.study.merge import merge_results

            merged = merge_results(args.merge, args.study_dir)
            if not args.quiet:
                print(f"merged {merged['runs']} runs ({merged['rows']} rows) of study {merged['study']!r} from "
                      f"{len(merged['sources'])} sources into {args.study_dir}", file=sys.stderr)
        written = write_report(args.study_dir, args.reps, args.seed, figures=not args.no_figures, progress=progress)
    except ValueError as err:
        parser.error(str(err))
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
