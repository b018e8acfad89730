"""SB3 callbacks of the zoo: one CSV row per finished game, and per-team evaluations during training.

See docs/zoo.md, "Run folder". Both read only public parts of the model and the VecEnv: the callback's
``locals`` (``rewards``, ``dones``, ``infos`` of the VecEnv step), ``team_layout`` and ``num_timesteps``.
Under ``VecNormalize`` the best model and each checkpoint get their statistics file beside them
(``.safetensors``, no pickle: :func:`~sb3_marl_gnn.common.io.persistence.save_vec_normalize`).

``train --resume`` (docs/checkpoints.md, "Zoo runs"): :class:`ZooCheckpointCallback` writes, with each
exact-resume checkpoint of the library, the state of the run's other callbacks (the CSV's length and
unfinished games' returns, the evaluation history and best score, the callbacks' step counters) as
``rl_model_zoo_state_<steps>_steps.json``; each callback's ``get_resume_state`` / ``set_resume_state``
saves and restores its part.
"""

from __future__ import annotations

import csv
import json
import pathlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_marl_gnn.checks import is_int
from sb3_marl_gnn.common.callbacks import CheckpointCallback, ProgressLineCallback  # noqa: F401  (the zoo's name)
from sb3_marl_gnn.common.io.persistence import default_vec_normalize_path, save_vec_normalize
from sb3_marl_gnn.common.io.save_util import atomic_write

#: Per-team columns of the game CSV (``<team>_<column>``), after ``t, timesteps, game, copy, outcome, length``.
TEAM_COLUMNS = ("win", "exit", "return", "tags", "collisions_opponents", "collisions_teammates")
#: Per-team metrics stored in ``evaluations.npz`` (``<team>_<metric>``, one row per evaluation).
EVAL_METRICS = ("win_rate", "exit_rate", "collisions_opponents", "episode_length")


class GameCSVCallback(BaseCallback):
    """Writes one CSV row per finished game (copy episode) to ``path``, as SB3's ``Monitor`` does per episode.

    The first line is a ``#`` JSON header (``t_start``, ``env_id``, ``teams``); then the columns ``t``
    (seconds since the start), ``timesteps``, ``game``, ``copy``, ``outcome``, ``length`` and per team
    ``<team>_win``, ``<team>_exit``, ``<team>_return`` (the team's undiscounted episode reward),
    ``<team>_tags``, ``<team>_collisions_opponents``, ``<team>_collisions_teammates`` (per drone).

    ``team_columns=("return",)`` (another game than the defence game, which has no outcomes, wins or tags):
    per team only ``<team>_return``; ``outcome`` is ``time_limit`` (the game was truncated) or ``terminated``,
    and ``length`` is counted here.

    Rows are flushed to the file at every VecEnv step that finished a game, so a killed run keeps
    every game it played up to its last step (not a 0-byte file). For ``train --resume``,
    :meth:`get_resume_state` gives the file's length at a checkpoint and the running returns of the
    unfinished games; :meth:`set_resume_state` (before ``learn``) cuts the file back to that length
    and goes on from there, so the resumed file equals an uninterrupted run's (but for the wall-clock
    column ``t``).

    Args:
        path: the CSV file (created; appended to when it exists, e.g. when a run continues).
        env_id: written into the header.
        team_columns: the per-team columns, :data:`TEAM_COLUMNS` or ``("return",)``.
        verbose: SB3 verbosity.

    Raises:
        ValueError: for other ``team_columns``.
    """

    def __init__(self, path: str | pathlib.Path, env_id: str = "", verbose: int = 0,
                 team_columns: tuple[str, ...] = TEAM_COLUMNS) -> None:
        super().__init__(verbose)
        if tuple(team_columns) not in (TEAM_COLUMNS, ("return",)):
            raise ValueError(f"team_columns must be {TEAM_COLUMNS} (the defence game) or ('return',), got "
                             f"{team_columns!r}")
        self.team_columns = tuple(team_columns)
        self.path = pathlib.Path(path)
        self.env_id = env_id
        self.n_games = 0
        self._file: Any = None
        self._size = 0  # bytes of the file after the last flush
        self._restored: dict[str, Any] | None = None

    def _on_training_start(self) -> None:
        layout = getattr(self.training_env, "team_layout", None)
        if layout is None:
            raise ValueError("GameCSVCallback needs a VecEnv with team_layout (make_defence_vec_env)")
        self._teams = list(layout.teams)
        # Rewards are shared within a team: the first drone's row of each copy carries the team's reward.
        self._first = {t: layout.rows[t][:, 0] for t in self._teams}
        self._returns = {t: np.zeros(layout.n_copies) for t in self._teams}
        self._lengths = np.zeros(layout.n_copies, dtype=np.int64)  # steps of each copy's game (returns-only rows)
        self._t0 = time.time()
        restored, self._restored = self._restored, None
        if restored is not None:
            if restored["teams"] != self._teams or any(len(v) != layout.n_copies for v in restored["returns"].values()):
                raise ValueError(f"the resume state of {self.path} is for teams {restored['teams']} with "
                                 f"{len(next(iter(restored['returns'].values()), []))} copies; this env has "
                                 f"{self._teams} with {layout.n_copies}")
            self._returns = {t: np.array(restored["returns"][t], dtype=np.float64) for t in self._teams}
            if "lengths" in restored:  # (states of earlier versions have none: their rows count no lengths)
                if len(restored["lengths"]) != layout.n_copies:
                    raise ValueError(f"the resume state of {self.path} has {len(restored['lengths'])} game lengths; "
                                     f"this env has {layout.n_copies} copies")
                self._lengths = np.array(restored["lengths"], dtype=np.int64)
            self.n_games = restored["n_games"]
            self._t0 -= restored["elapsed"]  # ``t`` goes on from the checkpoint's
            size = self.path.stat().st_size if self.path.exists() else 0
            if size < restored["size"]:
                raise ValueError(f"{self.path} has {size} bytes, fewer than the {restored['size']} of the checkpoint "
                                 "it resumes from: the file was cut or replaced; restore it to resume this run")
            with open(self.path, "r+b") as f:
                f.truncate(restored["size"])  # drop the games played after the checkpoint
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # closed at training end
        self._writer = csv.writer(self._file)
        if new:
            self._file.write("#" + json.dumps({"t_start": self._t0, "env_id": self.env_id, "teams": self._teams})
                             + "\n")
            self._writer.writerow(["t", "timesteps", "game", "copy", "outcome", "length"]
                                  + [f"{t}_{c}" for t in self._teams for c in self.team_columns])
        self._flush()

    def _on_step(self) -> bool:
        dones = np.asarray(self.locals["dones"])
        infos = self.locals["infos"]
        rewards = self.locals.get("rewards")
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            rewards = vec_normalize.get_original_reward()
        rewards = np.asarray(rewards, dtype=np.float64) if rewards is not None else None
        for team, rows in self._first.items():
            if rewards is not None:
                self._returns[team] += rewards[rows]
        first_team = self._teams[0]
        ended = np.flatnonzero(dones[self._first[first_team]])
        self._lengths += 1
        if self.team_columns != TEAM_COLUMNS:
            self._write_returns_rows(ended, infos, rewards)
            ended = np.zeros(0, dtype=np.int64)  # written
        for copy in ended.tolist():  # only the copies whose game just ended
            stats = {t: infos[int(self._first[t][copy])].get("episode_team") for t in self._teams}
            if any(s is None for s in stats.values()):
                continue
            row: list[Any] = [round(time.time() - self._t0, 3), self.num_timesteps, self.n_games, copy,
                              stats[first_team]["outcome"], stats[first_team]["length"]]
            for team in self._teams:
                s = stats[team]
                ret = self._returns[team][copy] if rewards is not None else float("nan")
                row += [int(s["win"]), int(s["exit"]), round(float(ret), 4), s["tags"],
                        round(float(s["collisions_opponents"]), 4), round(float(s["collisions_teammates"]), 4)]
            self._writer.writerow(row)
            self.n_games += 1
        self._end_games(ended)
        return True

    def _end_games(self, ended: np.ndarray) -> None:
        """Start the finished copies' sums afresh and flush their rows (per step with finished games: a killed
        run keeps its rows)."""
        for team in self._teams:
            self._returns[team][ended] = 0.0
        self._lengths[ended] = 0
        if len(ended):
            self._flush()

    def _write_returns_rows(self, ended: np.ndarray, infos: list[dict[str, Any]], rewards: np.ndarray | None) -> None:
        """The rows of another game's finished games (``team_columns=("return",)``): each team's return."""
        first_team = self._teams[0]
        for copy in ended.tolist():
            info = infos[int(self._first[first_team][copy])]
            outcome = "time_limit" if info.get("TimeLimit.truncated", False) else "terminated"
            row: list[Any] = [round(time.time() - self._t0, 3), self.num_timesteps, self.n_games, copy, outcome,
                              int(self._lengths[copy])]
            row += [round(float(self._returns[t][copy]), 4) if rewards is not None else float("nan")
                    for t in self._teams]
            self._writer.writerow(row)
            self.n_games += 1
        self._end_games(ended)

    def _flush(self) -> None:
        self._file.flush()
        self._size = self._file.tell()

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._flush()
            self._file.close()
            self._file = None

    def get_resume_state(self) -> dict[str, Any]:
        """The callback's state now (JSON data): file length, game count, unfinished games' returns."""
        if self._file is not None:
            self._flush()
        return {"size": self._size, "n_games": self.n_games, "elapsed": time.time() - self._t0,
                "teams": list(self._teams), "lengths": [int(x) for x in self._lengths],
                "returns": {t: [float(x) for x in v] for t, v in self._returns.items()}}

    def set_resume_state(self, state: Any, where: str = "resume state") -> None:
        """Go on from :meth:`get_resume_state`'s ``state`` at the next ``learn`` (validated here).

        Raises:
            ValueError: if ``state`` is malformed.
        """
        if not isinstance(state, dict) or not isinstance(state.get("teams"), list) \
                or not isinstance(state.get("returns"), dict) or set(state["returns"]) != set(state["teams"]):
            raise ValueError(f"{where}: games_csv must be a dict with teams and their returns")
        for key in ("size", "n_games"):
            if isinstance(state.get(key), bool) or not isinstance(state.get(key), int) or state[key] < 0:
                raise ValueError(f"{where}: games_csv.{key} must be a non-negative int, got {state.get(key)!r}")
        if not isinstance(state.get("elapsed"), (int, float)) or not np.isfinite(state["elapsed"]):
            raise ValueError(f"{where}: games_csv.elapsed must be a finite number")
        lengths = state.get("lengths", [])
        if not isinstance(lengths, list) or not all(is_int(v) and v >= 0 for v in lengths):
            raise ValueError(f"{where}: games_csv.lengths must be a list of non-negative ints")
        for team, values in state["returns"].items():
            if not isinstance(values, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                       and np.isfinite(v) for v in values):
                raise ValueError(f"{where}: games_csv.returns.{team} must be a list of finite numbers")
        self._restored = state


class TeamEvalCallback(BaseCallback):
    """Evaluates the learning teams every ``eval_freq`` timesteps; saves ``evaluations.npz`` and the best model.

    Under ``VecNormalize`` the best model's statistics go to ``best_model_vecnormalize.safetensors`` beside it.

    ``evaluate`` (see :func:`sb3_marl_gnn.zoo.evaluation.evaluate_vs_scripted`) returns ``{team: metrics}``
    for each learning team; the *score* is the mean of their win rates. ``evaluations.npz`` holds
    ``timesteps (n_evals,)``, ``teams``, ``score (n_evals,)`` and per team ``<team>_<metric>`` and
    ``<team>_<metric>_se`` ``(n_evals,)`` for the metrics of :data:`EVAL_METRICS`. An ``evaluate`` with the
    attributes ``score_metric`` and ``metrics`` (the zoo's evaluation of another game:
    :func:`~sb3_marl_gnn.zoo.evaluation.evaluate_game_returns`, ``"return"``) scores and stores those instead
    (``_se`` where the result has one).

    Args:
        evaluate: ``model -> {team: evaluate_teams metrics}``.
        eval_freq: timesteps between evaluations (converted to VecEnv steps: one step is ``num_envs`` timesteps).
        log_path: folder of ``evaluations.npz`` (None: not written).
        best_model_save_path: folder of ``best_model.zip`` (None: not saved).
        report: called as ``report(score, eval_index)`` after each evaluation; returning True stops
            training (Optuna pruning).
        verbose: 1 prints each evaluation.
    """

    def __init__(self, evaluate: Callable[[Any], dict[str, dict[str, float]]], eval_freq: int,
                 log_path: str | pathlib.Path | None = None, best_model_save_path: str | pathlib.Path | None = None,
                 report: Callable[[float, int], bool] | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        if not is_int(eval_freq) or eval_freq < 1:
            raise ValueError(f"eval_freq must be a positive int of timesteps, got {eval_freq!r}")
        self.evaluate = evaluate
        self.score_metric: str = getattr(evaluate, "score_metric", "win_rate")
        self.metrics: tuple[str, ...] = tuple(getattr(evaluate, "metrics", EVAL_METRICS))
        self.eval_freq = eval_freq
        self.log_path = pathlib.Path(log_path) if log_path is not None else None
        self.best_model_save_path = pathlib.Path(best_model_save_path) if best_model_save_path else None
        self.report = report
        self.best_score = -np.inf
        self.last_score = float("nan")
        self.pruned = False
        self.history: list[tuple[int, dict[str, dict[str, float]]]] = []
        self._next = eval_freq
        self._restored_next: int | None = None

    @classmethod
    def of_env(cls, eval_env: Any, eval_freq: int, n_eval_episodes: int = 100,
               log_path: str | pathlib.Path | None = None, best_model_save_path: str | pathlib.Path | None = None,
               seed: int = 0, verbose: int = 0) -> TeamEvalCallback:
        """SB3's ``EvalCallback(eval_env, n_eval_episodes=..., eval_freq=..., best_model_save_path=...)`` for
        multi-team models: each learning team plays ``n_eval_episodes`` games on ``eval_env`` against the
        scripted opponent (the zoo's evaluation), the same games at every evaluation, and the best model is
        the one with the highest mean win rate of the learning teams.

        Args:
            eval_env: a VecEnv of the model's game with ``team_layout`` (e.g. ``make_defence_vec_env``).
            eval_freq: timesteps between evaluations (SB3's ``EvalCallback`` counts VecEnv steps instead).
            n_eval_episodes: games per learning team and evaluation.
            seed: seed of the evaluation games (``eval_env.seed(seed)`` before each evaluation).
            log_path, best_model_save_path, verbose: as the class's arguments.

        Returns:
            The callback, for ``model.learn(..., callback=...)``.
        """
        from sb3_marl_gnn.zoo.evaluation import evaluate_vs_scripted

        def evaluate(model: Any) -> dict[str, dict[str, float]]:
            eval_env.seed(seed)  # the same games at every evaluation, so the scores compare like with like
            full = evaluate_vs_scripted(model, eval_env, n_eval_episodes, opponent=model.opponent)
            return {team: r[team] for team, r in full.items()}

        return cls(evaluate, eval_freq, log_path=log_path, best_model_save_path=best_model_save_path,
                   verbose=verbose)

    def _on_training_start(self) -> None:
        if self._restored_next is not None:  # a resumed run keeps the uninterrupted run's schedule
            self._next, self._restored_next = self._restored_next, None
        else:
            self._next = self.num_timesteps + self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next:
            return True
        self._next += self.eval_freq * max(1, (self.num_timesteps - self._next) // self.eval_freq + 1)
        return self.run_evaluation()

    def run_evaluation(self) -> bool:
        """Evaluate now; returns False when ``report`` asks to stop."""
        # Plain Python numbers: a resumed run's history (read back from JSON) and an uninterrupted
        # run's then give the same evaluations.npz, dtypes included.
        results = {team: {k: v.item() if isinstance(v, np.generic) else v for k, v in r.items()}
                   for team, r in self.evaluate(self.model).items()}
        self.history.append((self.num_timesteps, results))
        score = float(np.mean([r[self.score_metric] for r in results.values()]))
        self.last_score = score
        for team, r in results.items():
            for metric in self.metrics:
                self.logger.record(f"eval/{team}_{metric}", r[metric])
        self.logger.record("eval/score", score)
        if self.verbose:
            what = "win" if self.score_metric == "win_rate" else self.score_metric
            parts = ", ".join(f"{t} {what} {r[self.score_metric]:.3f}" for t, r in results.items())
            print(f"eval at {self.num_timesteps} timesteps: {parts}")
        if self.log_path is not None:
            self.save_npz(self.log_path / "evaluations.npz")
        if score > self.best_score:
            self.best_score = score
            if self.best_model_save_path is not None:
                self.model.save(self.best_model_save_path / "best_model")
                vec_normalize = self.model.get_vec_normalize_env()
                if vec_normalize is not None:
                    path = default_vec_normalize_path(self.best_model_save_path / "best_model.zip")
                    save_vec_normalize(vec_normalize, path)
        if self.report is not None and self.report(score, len(self.history) - 1):
            self.pruned = True
            return False
        return True

    def save_npz(self, path: pathlib.Path) -> None:
        """Write the history as ``evaluations.npz`` (keys: see the class docstring)."""
        teams = list(self.history[0][1]) if self.history else []
        data: dict[str, Any] = {
            "timesteps": np.array([t for t, _ in self.history], dtype=np.int64),
            "teams": np.array(teams),
            "score": np.array([np.mean([r[t][self.score_metric] for t in teams]) for _, r in self.history]),
        }
        for team in teams:
            for metric in self.metrics:
                data[f"{team}_{metric}"] = np.array([r[team][metric] for _, r in self.history])
                if all(f"{metric}_se" in r[team] for _, r in self.history):
                    data[f"{team}_{metric}_se"] = np.array([r[team][f"{metric}_se"] for _, r in self.history])
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: np.savez(f, **data))  # a killed run keeps the previous file whole

    def get_resume_state(self) -> dict[str, Any]:
        """The callback's state now (JSON data): the history, the best score and the next evaluation's step."""
        return {"history": [[t, r] for t, r in self.history], "best_score": float(self.best_score),
                "next": int(self._next)}

    def set_resume_state(self, state: Any, where: str = "resume state") -> None:
        """Go on from :meth:`get_resume_state`'s ``state`` (validated; ``evaluations.npz`` is rewritten
        from it at the next evaluation, or by :meth:`save_npz`).

        Raises:
            ValueError: if ``state`` is malformed.
        """
        if not isinstance(state, dict) or not isinstance(state.get("history"), list):
            raise ValueError(f"{where}: evaluations must be a dict with a history list")
        history = []
        for item in state["history"]:
            ok = isinstance(item, list) and len(item) == 2 and isinstance(item[0], int) and isinstance(item[1], dict)
            ok = ok and all(isinstance(r, dict) and all(isinstance(v, (int, float)) for v in r.values())
                            for r in item[1].values())
            if not ok:
                raise ValueError(f"{where}: every evaluation must be [timesteps, {{team: {{metric: number}}}}]")
            history.append((item[0], item[1]))
        if not isinstance(state.get("best_score"), (int, float)) or isinstance(state.get("next"), bool) \
                or not isinstance(state.get("next"), int):
            raise ValueError(f"{where}: evaluations needs a numeric best_score and an int next")
        self.history = history
        self.best_score = float(state["best_score"])
        self.last_score = float(np.mean([r[self.score_metric] for r in history[-1][1].values()])) if history \
            else float("nan")
        self._restored_next = state["next"]


def rows_per_game(model: Any) -> int:
    """Done rows one finished game adds to SB3's episode counter (one per drone of the model's teams)."""
    return max(sum(getattr(model, "_team_sizes", {}).values()), 1)


def games_of(model: Any) -> int:
    """Training games finished so far (SB3's episode counter counts done rows, one per drone)."""
    return int(model._episode_num) // rows_per_game(model)


class ZooCheckpointCallback(CheckpointCallback):
    """The library's exact-resume checkpoint (:class:`sb3_marl_gnn.common.callbacks.CheckpointCallback`)
    with the zoo's run state and VecNormalize statistics beside it.

    Files of a checkpoint at ``<steps>`` (rl-zoo's names, so ``Algo.resume`` finds the buffer):
    ``rl_model_replay_buffer_<steps>_steps.safetensors`` (algorithms with a replay buffer),
    ``rl_model_vecnormalize_<steps>_steps.safetensors`` (under ``normalize``, for ``enjoy``),
    ``rl_model_zoo_state_<steps>_steps.json`` (the state of ``stateful`` callbacks and this one's step
    counter) and, written last, ``rl_model_<steps>_steps.zip``: every file is written atomically, and a
    model file on disk means its checkpoint is complete.

    With ``every_games``, a checkpoint is due each time the finished games (all copies of the env
    together) pass a multiple of ``every_games``, instead of every ``save_freq`` steps: a budget in games
    (the study's) then gets its checkpoints evenly over the games actually played, where a step cadence
    derived from a worst-case timestep bound would write them late or not at all when games end early.
    Games are counted from done rows (one per drone) from the model's episode counter at the start of
    ``learn``, so a resumed run counts, and checkpoints, as the uninterrupted one.

    Args:
        save_freq: VecEnv steps between checkpoints (ignored with ``every_games``).
        save_path: the folder.
        stateful: ``{name: callback}`` whose ``get_resume_state()`` goes into the state file.
        run_state: called at each checkpoint; its JSON data goes into the state file under ``run``.
        name_prefix: file name prefix (``rl_model``).
        verbose: 1 prints each path written.
        every_games: finished games between checkpoints (None: by ``save_freq``).

    Raises:
        ValueError: if ``every_games`` is given and not a positive int.
    """

    def __init__(self, save_freq: int, save_path: str | pathlib.Path, stateful: dict[str, Any] | None = None,
                 run_state: Callable[[], dict[str, Any]] | None = None, name_prefix: str = "rl_model",
                 verbose: int = 0, every_games: int | None = None) -> None:
        super().__init__(save_freq, save_path, name_prefix, save_replay_buffer=True, verbose=verbose)
        if every_games is not None and (not is_int(every_games) or every_games < 1):
            raise ValueError(f"every_games must be a positive int (finished games between checkpoints) or None, "
                             f"got {every_games!r}")
        self.stateful = dict(stateful or {})
        self.run_state = run_state
        self.every_games = every_games
        self._restored_calls: int | None = None
        self._done_rows = 0
        self._rows_per_game = 1
        self._next_games = 0

    def _on_training_start(self) -> None:
        if self._restored_calls is not None:  # count VecEnv steps as the uninterrupted run does
            self.n_calls, self._restored_calls = self._restored_calls, None
        if self.every_games is not None:
            # The episode counter counts done rows (one per drone); at a checkpoint (a clean point of the
            # learn loop) it holds every game finished so far, so a resumed run starts from the same count.
            self._rows_per_game = rows_per_game(self.model)
            self._done_rows = int(self.model._episode_num)
            self._next_games = (games_of(self.model) // self.every_games + 1) * self.every_games

    def _on_step(self) -> bool:
        if self.every_games is None:
            return super()._on_step()
        self._done_rows += int(np.count_nonzero(np.asarray(self.locals["dones"])))
        games = self._done_rows // self._rows_per_game
        if games >= self._next_games:
            self._pending = True  # written at the next clean point of the learn loop, as the step cadence
            self._next_games = (games // self.every_games + 1) * self.every_games
        return True

    def set_resume_state(self, state: Any, where: str = "resume state") -> None:
        """Go on counting from a state file's ``checkpoint`` entry (``{"n_calls": int}``)."""
        if not isinstance(state, dict) or isinstance(state.get("n_calls"), bool) \
                or not isinstance(state.get("n_calls"), int) or state["n_calls"] < 0:
            raise ValueError(f"{where}: checkpoint.n_calls must be a non-negative int")
        self._restored_calls = state["n_calls"]

    def _write_companions(self, model_path: pathlib.Path, steps: int) -> None:
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            save_vec_normalize(vec_normalize, default_vec_normalize_path(model_path))
        state = {"format": ZOO_STATE_FORMAT, "version": ZOO_STATE_VERSION, "timesteps": int(steps),
                 "callbacks": {name: cb.get_resume_state() for name, cb in self.stateful.items()},
                 "checkpoint": {"n_calls": int(self.n_calls)},
                 "run": self.run_state() if self.run_state is not None else {}}
        text = json.dumps(state, indent=1).encode("utf-8")
        atomic_write(zoo_state_path(model_path), lambda f: f.write(text))


#: ``format`` / ``version`` of a zoo checkpoint's state file.
ZOO_STATE_FORMAT = "sb3_marl_gnn.zoo_checkpoint"
ZOO_STATE_VERSION = 1


def zoo_state_path(model_path: str | pathlib.Path) -> pathlib.Path:
    """``rl_model_<steps>_steps.zip`` -> ``rl_model_zoo_state_<steps>_steps.json`` (same folder)."""
    path = pathlib.Path(model_path)
    name = path.name[:-4] if path.name.endswith(".zip") else path.name
    prefix, _, steps = name.rpartition("_steps")[0].rpartition("_")
    return path.with_name(f"{prefix}_zoo_state_{steps}_steps.json")


#: Backward-compatible name of the zoo's checkpoint callback.
SafeCheckpointCallback = ZooCheckpointCallback
