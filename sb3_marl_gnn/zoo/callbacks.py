"""SB3 callbacks of the zoo: one CSV row per finished game, and per-team evaluations during training.

See docs/zoo.md, "Run folder". Both read only public parts of the model and the VecEnv: the callback's
``locals`` (``rewards``, ``dones``, ``infos`` of the VecEnv step), ``team_layout`` and ``num_timesteps``.
Under ``VecNormalize`` the best model and each checkpoint get their statistics file beside them
(``.npz``, no pickle: :func:`~sb3_marl_gnn.common.persistence.save_vec_normalize`).
"""

from __future__ import annotations

import csv
import json
import pathlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from ..common.persistence import default_vec_normalize_path, save_vec_normalize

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

    Args:
        path: the CSV file (created; appended to when it exists, e.g. when a run continues).
        env_id: written into the header.
        verbose: SB3 verbosity.
    """

    def __init__(self, path: str | pathlib.Path, env_id: str = "", verbose: int = 0) -> None:
        super().__init__(verbose)
        self.path = pathlib.Path(path)
        self.env_id = env_id
        self.n_games = 0
        self._file: Any = None

    def _on_training_start(self) -> None:
        layout = getattr(self.training_env, "team_layout", None)
        if layout is None:
            raise ValueError("GameCSVCallback needs a VecEnv with team_layout (make_defence_vec_env)")
        self._teams = list(layout.teams)
        # Rewards are shared within a team: the first drone's row of each copy carries the team's reward.
        self._first = {t: layout.rows[t][:, 0] for t in self._teams}
        self._returns = {t: np.zeros(layout.n_copies) for t in self._teams}
        self._t0 = time.time()
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # closed at training end
        self._writer = csv.writer(self._file)
        if new:
            self._file.write("#" + json.dumps({"t_start": self._t0, "env_id": self.env_id, "teams": self._teams})
                             + "\n")
            self._writer.writerow(["t", "timesteps", "game", "copy", "outcome", "length"]
                                  + [f"{t}_{c}" for t in self._teams for c in TEAM_COLUMNS])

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
        for team in self._teams:
            self._returns[team][ended] = 0.0
        return True

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class TeamEvalCallback(BaseCallback):
    """Evaluates the learning teams every ``eval_freq`` timesteps; saves ``evaluations.npz`` and the best model.

    Under ``VecNormalize`` the best model's statistics go to ``best_model_vecnormalize.npz`` beside it.

    ``evaluate`` (see :func:`sb3_marl_gnn.zoo.evaluation.evaluate_vs_scripted`) returns ``{team: metrics}``
    for each learning team; the *score* is the mean of their win rates. ``evaluations.npz`` holds
    ``timesteps (n_evals,)``, ``teams``, ``score (n_evals,)`` and per team ``<team>_<metric>`` and
    ``<team>_<metric>_se`` ``(n_evals,)`` for the metrics of :data:`EVAL_METRICS`.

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
        if isinstance(eval_freq, bool) or not isinstance(eval_freq, int) or eval_freq < 1:
            raise ValueError(f"eval_freq must be a positive int of timesteps, got {eval_freq!r}")
        self.evaluate = evaluate
        self.eval_freq = eval_freq
        self.log_path = pathlib.Path(log_path) if log_path is not None else None
        self.best_model_save_path = pathlib.Path(best_model_save_path) if best_model_save_path else None
        self.report = report
        self.best_score = -np.inf
        self.last_score = float("nan")
        self.pruned = False
        self.history: list[tuple[int, dict[str, dict[str, float]]]] = []
        self._next = eval_freq

    def _on_training_start(self) -> None:
        self._next = self.num_timesteps + self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next:
            return True
        self._next += self.eval_freq * max(1, (self.num_timesteps - self._next) // self.eval_freq + 1)
        return self.run_evaluation()

    def run_evaluation(self) -> bool:
        """Evaluate now; returns False when ``report`` asks to stop."""
        results = self.evaluate(self.model)
        self.history.append((self.num_timesteps, results))
        score = float(np.mean([r["win_rate"] for r in results.values()]))
        self.last_score = score
        for team, r in results.items():
            for metric in EVAL_METRICS:
                self.logger.record(f"eval/{team}_{metric}", r[metric])
        self.logger.record("eval/score", score)
        if self.verbose:
            parts = ", ".join(f"{t} win {r['win_rate']:.3f}" for t, r in results.items())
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
            "score": np.array([np.mean([r[t]["win_rate"] for t in teams]) for _, r in self.history]),
        }
        for team in teams:
            for metric in EVAL_METRICS:
                data[f"{team}_{metric}"] = np.array([r[team][metric] for _, r in self.history])
                data[f"{team}_{metric}_se"] = np.array([r[team][f"{metric}_se"] for _, r in self.history])
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **data)


class SafeCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` (``rl_model_<steps>_steps.zip``) whose VecNormalize statistics are saved
    without pickle: ``rl_model_vecnormalize_<steps>_steps.npz`` (SB3 would pickle ``.pkl``).

    Args:
        save_freq: VecEnv steps between checkpoints (as SB3's).
        save_path: the folder.
        name_prefix: file name prefix (``rl_model``).
        save_replay_buffer: also save the replay buffer (as SB3's).
        verbose: SB3 verbosity.
    """

    def __init__(self, save_freq: int, save_path: str, name_prefix: str = "rl_model", save_replay_buffer: bool = False,
                 verbose: int = 0) -> None:
        super().__init__(save_freq, save_path, name_prefix, save_replay_buffer=save_replay_buffer,
                         save_vecnormalize=False, verbose=verbose)

    def _on_step(self) -> bool:
        result = super()._on_step()
        vec_normalize = self.model.get_vec_normalize_env()
        if self.n_calls % self.save_freq == 0 and vec_normalize is not None:
            save_vec_normalize(vec_normalize, self._checkpoint_path("vecnormalize_", extension="npz"))
        return result
