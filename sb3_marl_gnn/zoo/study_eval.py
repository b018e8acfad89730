"""The study's evaluation protocol as an SB3 callback, and the per-run ``results.csv`` rows (docs/study.md,
"Evaluation protocol").

:class:`StudyEvalCallback` counts training games, evaluates the learning teams at ``K`` points evenly
spaced in games (``ceil(k * games / K)``, k = 1..K) on the same evaluation games every time (the env is
reseeded with the protocol's ``eval_seed`` before each evaluation), saves the policy of each point that
improves some team's best win rate against the scripted opponent, and stops training once the budget of
games is played. Each evaluation is appended to ``<state_dir>/interim.jsonl``; a resumed run (an exact
checkpoint, docs/checkpoints.md) keeps the evaluations up to its checkpoint and redoes the others, so no
evaluation is lost or counted twice. The evaluation saves and restores the global random states (Python,
numpy, torch) around itself, so training does not depend on whether or when it evaluates.

:func:`final_and_absolute` gives the final evaluation (``final_games`` games, its own seed) and the
absolute metric (each team's best interim policy on ``absolute_factor * eval_games`` fresh games), and
:func:`result_rows` / :func:`write_results` write the contract's tidy rows.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import pathlib
import random
import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

#: ``results.csv`` columns, in order (docs/study.md, "Results files").
COLUMNS = ("study", "setup", "env_id", "algo", "critic", "variant", "seed", "run_id", "team", "opponent", "kind",
           "eval_index", "games", "timesteps", "cpu_seconds", "metric", "value", "n_episodes")
#: Metrics per team, in the results' names -> :func:`~sb3_marl_gnn.common.evaluation.evaluate_teams`' keys.
METRICS = {"win_rate": "win_rate", "exit_rate": "exit_rate", "collisions_opponents": "collisions_opponents"}
TEAMS = ("blue", "red")


def games_of(model: Any) -> int:
    """Training games finished so far (SB3's episode counter counts done rows, one per drone)."""
    n_agents = max(sum(getattr(model, "_team_sizes", {}).values()), 1)
    return int(model._episode_num) // n_agents


def eval_points(games: int, n_evaluations: int) -> list[int]:
    """Games after which the interim evaluations happen: ``ceil(k * games / K)`` for k = 1..K."""
    return [math.ceil(k * games / n_evaluations) for k in range(1, n_evaluations + 1)]


def make_eval_env(training_env: Any, n_envs: int, seed: int) -> Any:
    """An evaluation env of the training env's game (same fields, no wrappers, no goal sampler: true goals).

    Raises:
        ValueError: if the training env has no game (``config``) or is normalised (not supported).
    """
    import dataclasses

    from stable_baselines3.common.vec_env import unwrap_vec_normalize

    from ..common.multi_team import env_config
    from ..vec.defence_vec_env import make_defence_vec_env

    if unwrap_vec_normalize(training_env) is not None:
        raise ValueError("the study's evaluation does not support VecNormalize (normalize) yet")
    config = env_config(training_env)
    if config is None:
        raise ValueError("StudyEvalCallback needs the library's game env (make_defence_vec_env)")
    fields = dataclasses.asdict(config)
    return make_defence_vec_env(n_envs=n_envs, seed=seed, **fields)


def evaluate_protocol(model: Any, env: Any, n_games: int, seed: int, teams: tuple[str, ...] | None = None,
                      ) -> dict[str, dict[str, dict[str, float]]]:
    """Each learning team against the scripted opponent and, when both teams learn, head-to-head.

    Every evaluation reseeds ``env`` with ``seed`` first, so it plays the same games whatever the model.

    Args:
        model: the model (``predict``, ``learning_teams``).
        env: an evaluation env (:func:`make_eval_env`).
        n_games: games per evaluation.
        seed: seed of the games.
        teams: only these learning teams (default all).

    Returns:
        ``{team: {"heuristic": metrics, "head_to_head": metrics}}`` (metrics of
        :func:`~sb3_marl_gnn.common.evaluation.evaluate_teams`: ``win_rate``, ``exit_rate``,
        ``collisions_opponents`` per drone, ``episodes``, ...).
    """
    from ..common.evaluation import evaluate_teams
    from .evaluation import learning_teams_of

    learning = learning_teams_of(model)
    teams = tuple(t for t in learning if teams is None or t in teams)
    all_teams = tuple(env.team_layout.teams)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for team in teams:
        env.seed(seed)
        specs = {t: (model if t == team else "heuristic") for t in all_teams}
        out.setdefault(team, {})["heuristic"] = evaluate_teams(specs, env, n_episodes=n_games)[team]
    if set(learning) == set(all_teams) and len(all_teams) > 1:
        env.seed(seed)
        both = evaluate_teams(model, env, n_episodes=n_games)
        for team in teams:
            out[team]["head_to_head"] = both[team]
    return out


def _plain(results: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, dict[str, float]]]:
    """Only the results' metrics (plain floats) and game counts."""
    return {team: {opp: {**{m: float(r[k]) for m, k in METRICS.items()}, "n_episodes": int(r["episodes"])}
                   for opp, r in by_opp.items()} for team, by_opp in results.items()}


class _RandomStates:
    """Saves the global random states (Python, numpy, torch) on enter and restores them on exit."""

    def __enter__(self) -> None:
        import torch

        self.states = (random.getstate(), np.random.get_state(), torch.get_rng_state())

    def __exit__(self, *exc: Any) -> None:
        import torch

        random.setstate(self.states[0])
        np.random.set_state(self.states[1])
        torch.set_rng_state(self.states[2])


class StudyEvalCallback(BaseCallback):
    """The study's interim evaluations and games budget (see the module docstring).

    Args:
        state_dir: the run's study folder: ``interim.jsonl`` and ``snapshots/eval_<k>.zip`` go there.
        games: the training budget in games; training stops once it is played.
        n_evaluations: interim evaluations K.
        eval_games: games per interim evaluation (per team and opponent).
        n_eval_envs: game copies of the evaluation env.
        eval_seed: seed of the interim evaluation games.
        verbose: 1 prints each evaluation.
    """

    def __init__(self, state_dir: str, games: int, n_evaluations: int = 20, eval_games: int = 100,
                 n_eval_envs: int = 20, eval_seed: int = 1_000_000, verbose: int = 0) -> None:
        super().__init__(verbose)
        for name, value in (("games", games), ("n_evaluations", n_evaluations), ("eval_games", eval_games),
                            ("n_eval_envs", n_eval_envs)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"StudyEvalCallback: {name} must be a positive int, got {value!r}")
        if isinstance(eval_seed, bool) or not isinstance(eval_seed, int) or eval_seed < 0:
            raise ValueError(f"StudyEvalCallback: eval_seed must be an int >= 0, got {eval_seed!r}")
        self.state_dir = pathlib.Path(state_dir)
        self.budget = games
        self.n_evaluations = n_evaluations
        self.eval_games = eval_games
        self.n_eval_envs = n_eval_envs
        self.eval_seed = eval_seed
        self.points = eval_points(games, n_evaluations)
        self.records: list[dict[str, Any]] = []
        self.games = 0
        self._restored: dict[str, Any] | None = None

    @property
    def interim_path(self) -> pathlib.Path:
        return self.state_dir / "interim.jsonl"

    def _on_training_start(self) -> None:
        self.state_dir.mkdir(parents=True, exist_ok=True)
        layout = self.training_env.team_layout
        self._n_agents = layout.n_agents
        # Games so far (a resumed model's counter counts done rows, one per drone).
        self.games = int(self.model._episode_num) // self._n_agents
        # A resumed run keeps the evaluations up to its checkpoint and redoes the later ones: they would
        # otherwise be counted twice. With the checkpoint's state (zoo train --resume) the count is the
        # state's; without it, the evaluations made at or before the model's timesteps.
        restored, self._restored = self._restored, None
        records = read_interim(self.interim_path)
        if restored is not None:
            if len(records) < restored["n_records"]:
                raise ValueError(f"{self.interim_path} has {len(records)} evaluations, fewer than the "
                                 f"{restored['n_records']} of the checkpoint: restore it to resume this run")
            kept = records[:restored["n_records"]]
        else:
            kept = [r for r in records if r["timesteps"] <= self.model.num_timesteps]
        self.records = kept
        _write_jsonl(self.interim_path, kept)
        self._cpu_offset = restored["cpu_seconds"] if restored is not None else \
            kept[-1]["cpu_seconds"] if kept else 0.0
        self._cpu_start = time.process_time()
        self._eval_cpu = 0.0
        self._env = make_eval_env(self.training_env, self.n_eval_envs, self.eval_seed)

    def cpu_seconds(self) -> float:
        """CPU time of this run's training so far (evaluations excluded), over resumes."""
        return self._cpu_offset + (time.process_time() - self._cpu_start) - self._eval_cpu

    def get_resume_state(self) -> dict[str, Any]:
        """The callback's state at a checkpoint (JSON data): evaluations made, training CPU seconds."""
        return {"n_records": len(self.records), "cpu_seconds": float(self.cpu_seconds())}

    def set_resume_state(self, state: Any, where: str = "resume state") -> None:
        """Go on from :meth:`get_resume_state`'s ``state`` at the next ``learn``.

        Raises:
            ValueError: if ``state`` is malformed.
        """
        n = state.get("n_records") if isinstance(state, dict) else None
        cpu = state.get("cpu_seconds") if isinstance(state, dict) else None
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= self.n_evaluations \
                or isinstance(cpu, bool) or not isinstance(cpu, (int, float)) or not math.isfinite(cpu) or cpu < 0:
            raise ValueError(f"{where}: the study callback's state must be {{n_records: 0..{self.n_evaluations}, "
                             f"cpu_seconds: number >= 0}}, got {state!r}")
        self._restored = {"n_records": n, "cpu_seconds": float(cpu)}

    def _on_step(self) -> bool:
        dones = np.asarray(self.locals["dones"])
        self.games += int(np.count_nonzero(dones[::self._n_agents]))
        while len(self.records) < self.n_evaluations and self.games >= self.points[len(self.records)]:
            self.evaluate_now()
        return self.games < self.budget

    def evaluate_now(self) -> dict[str, Any]:
        """Run the next interim evaluation; append it to ``interim.jsonl`` (and a snapshot if it is a best)."""
        cpu = self.cpu_seconds()
        start = time.process_time()
        with _RandomStates():
            results = _plain(evaluate_protocol(self.model, self._env, self.eval_games, self.eval_seed))
        index = len(self.records)
        record = {"eval_index": index, "games": self.games, "timesteps": int(self.model.num_timesteps),
                  "cpu_seconds": cpu, "results": results, "snapshot": None}
        best = best_interim(self.records)
        if any(best.get(t) is None or results[t]["heuristic"]["win_rate"] >
               self.records[best[t]]["results"][t]["heuristic"]["win_rate"] for t in results):
            path = self.state_dir / "snapshots" / f"eval_{index}"
            path.parent.mkdir(parents=True, exist_ok=True)
            self.model.save(path)
            record["snapshot"] = str(path.relative_to(self.state_dir)) + ".zip"
        self.records.append(record)
        with open(self.interim_path, "a", encoding="utf-8") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self._eval_cpu += time.process_time() - start
        if self.verbose:
            parts = ", ".join(f"{t} {o} win {r['win_rate']:.3f}" for t, by in results.items() for o, r in by.items())
            print(f"study eval {index} at {self.games} games: {parts}", flush=True)
        return record


def read_interim(path: pathlib.Path) -> list[dict[str, Any]]:
    """The interim evaluations of ``interim.jsonl`` (a torn last line, from a kill mid-write, is dropped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            break
        if not isinstance(record, dict) or record.get("eval_index") != len(out):
            break
        out.append(record)
    return out


def _write_jsonl(path: pathlib.Path, records: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in records), encoding="utf-8")
    os.replace(tmp, path)


def best_interim(records: list[dict[str, Any]]) -> dict[str, int]:
    """``{team: eval_index}`` of each team's best interim win rate against the scripted opponent (the
    earliest on ties)."""
    best: dict[str, int] = {}
    for record in records:
        for team, by_opp in record["results"].items():
            rate = by_opp["heuristic"]["win_rate"]
            if team not in best or rate > records[best[team]]["results"][team]["heuristic"]["win_rate"]:
                best[team] = record["eval_index"]
    return best


def final_and_absolute(model: Any, state_dir: str | pathlib.Path, protocol: Any, game_env: Any = None,
                       ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The final evaluation of ``model`` and the absolute metric of the run's best interim policies.

    Args:
        model: the final model (on its training env).
        state_dir: the run's study folder (``interim.jsonl``, ``snapshots/``).
        protocol: the study's :class:`~sb3_marl_gnn.zoo.study.Protocol`.
        game_env: an env of the run's game (default the model's env).

    Returns:
        ``(final, absolute)``: ``final`` as an interim record (``eval_index`` -1); ``absolute`` as
        ``{team: {"games", "timesteps", "cpu_seconds", "results": {opponent: metrics}}}`` of that team's
        best interim point.
    """
    state_dir = pathlib.Path(state_dir)
    records = read_interim(state_dir / "interim.jsonl")
    env = make_eval_env(game_env if game_env is not None else model.get_env(), protocol.n_eval_envs,
                        protocol.final_seed)
    with _RandomStates():
        results = _plain(evaluate_protocol(model, env, protocol.final_games, protocol.final_seed))
    last = records[-1] if records else None
    # The last interim point is the end of training (the callback stops there, before SB3 counts that
    # step's games in the model), so the final policy's games, timesteps and CPU time are that point's.
    final = {"eval_index": -1, "games": last["games"] if last else games_of(model),
             "timesteps": int(model.num_timesteps), "cpu_seconds": last["cpu_seconds"] if last else 0.0,
             "results": results}
    absolute: dict[str, Any] = {}
    n_games = protocol.absolute_factor * protocol.eval_games
    for team, index in sorted(best_interim(records).items()):
        record = records[index]
        snapshot = model if record["snapshot"] is None else None
        if snapshot is None:
            snapshot = type(model).load(state_dir / record["snapshot"], device="cpu")
        with _RandomStates():
            res = _plain(evaluate_protocol(snapshot, env, n_games, protocol.absolute_seed, teams=(team,)))
        absolute[team] = {"games": record["games"], "timesteps": record["timesteps"],
                          "cpu_seconds": record["cpu_seconds"], "results": {team: res[team]}}
    return final, absolute


def result_rows(spec: Any, records: list[dict[str, Any]], final: dict[str, Any], absolute: dict[str, Any],
                ) -> list[list[Any]]:
    """The run's tidy rows (:data:`COLUMNS`), sorted as the contract says.

    Args:
        spec: the run (:class:`~sb3_marl_gnn.zoo.study.RunSpec`).
        records: the interim evaluations.
        final: :func:`final_and_absolute`'s final record.
        absolute: :func:`final_and_absolute`'s absolute records.
    """
    head = [spec.study, spec.setup, spec.env_id, spec.algo, spec.critic, spec.variant, spec.seed, spec.run_id]
    rows = []
    points = [("interim", r) for r in records] + [("final", final)] + \
        [("absolute", {**rec, "eval_index": -1}) for rec in absolute.values()]
    for kind, record in points:
        for team, by_opp in record["results"].items():
            for opponent, metrics in by_opp.items():
                for metric in METRICS:
                    rows.append(head + [team, opponent, kind, int(record["eval_index"]), int(record["games"]),
                                        int(record["timesteps"]), float(record["cpu_seconds"]), metric,
                                        float(metrics[metric]), int(metrics["n_episodes"])])
    return sort_rows(rows)


def sort_rows(rows: list[list[Any]]) -> list[list[Any]]:
    """Sort by (setup, critic, variant, seed, kind, eval_index, team, opponent, metric)."""
    i = {c: n for n, c in enumerate(COLUMNS)}
    keys = ("setup", "critic", "variant", "seed", "kind", "eval_index", "team", "opponent", "metric")
    return sorted(rows, key=lambda r: tuple(r[i[k]] for k in keys))


def format_rows(rows: list[list[Any]], header: bool = True) -> str:
    """CSV text of rows (floats with ``repr``, so the file round-trips exactly)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if header:
        writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def write_results(path: str | pathlib.Path, rows: list[list[Any]]) -> pathlib.Path:
    """Write ``rows`` as a results file, atomically (a file that exists is complete)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(format_rows(rows), encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_results(path: str | pathlib.Path) -> list[list[Any]]:
    """Rows of a results file, typed as written (seed, eval_index, games, timesteps, n_episodes int;
    cpu_seconds, value float)."""
    ints = {"seed", "eval_index", "games", "timesteps", "n_episodes"}
    floats = {"cpu_seconds", "value"}
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        if tuple(header) != COLUMNS:
            raise ValueError(f"{path}: not a study results file (columns {header})")
        out = []
        for row in reader:
            out.append([int(v) if c in ints else float(v) if c in floats else v for c, v in zip(COLUMNS, row)])
    return out
