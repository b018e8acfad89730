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

With ``eval_sizes`` (docs/study.md, "Transfer across team sizes"), :func:`transfer_evaluation` plays the same
policies (and :func:`untrained_model`'s) at other team sizes on the protocol's games, and
:func:`crossplay_evaluation` a transferred blue against a from-scratch run's red; their rows are
:mod:`~sb3_marl_gnn.zoo.study.transfer`'s.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import random
import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_marl_gnn.checks import is_int, is_number
from sb3_marl_gnn.common.io.save_util import atomic_write_text
from sb3_marl_gnn.zoo.callbacks import games_of
from sb3_marl_gnn.zoo.study.results import sort_rows

#: Metrics per team, in the results' names -> :func:`~sb3_marl_gnn.common.evaluation.evaluate_teams`' keys.
METRICS = {"win_rate": "win_rate", "exit_rate": "exit_rate", "collisions_opponents": "collisions_opponents"}


def eval_points(games: int, n_evaluations: int) -> list[int]:
    """Games after which the interim evaluations happen: ``ceil(k * games / K)`` for k = 1..K."""
    return [math.ceil(k * games / n_evaluations) for k in range(1, n_evaluations + 1)]


def make_eval_env(training_env: Any, n_envs: int, seed: int) -> Any:
    """An evaluation env of the training env's game (same fields, no other wrappers, no goal sampler: true
    goals). A normalised training env gives a frozen ``VecNormalize`` (``training=False``, no reward
    normalisation) with its settings; its statistics are set before each evaluation
    (:func:`~sb3_marl_gnn.zoo.evaluation.sync_normalization`, or a snapshot's file).

    Raises:
        ValueError: if the training env has no game (``config``).
    """
    import dataclasses

    from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_normalize

    from sb3_marl_gnn.common.multi_team import env_config
    from sb3_marl_gnn.vec.defence_vec_env import make_defence_vec_env

    config = env_config(training_env)
    if config is None:
        raise ValueError("StudyEvalCallback needs the library's game env (make_defence_vec_env)")
    env = make_defence_vec_env(n_envs=n_envs, seed=seed, **dataclasses.asdict(config))
    source = unwrap_vec_normalize(training_env)
    if source is None:
        return env
    return VecNormalize(env, training=False, norm_obs=source.norm_obs, norm_reward=False, clip_obs=source.clip_obs,
                        gamma=source.gamma, epsilon=source.epsilon, norm_obs_keys=source.norm_obs_keys)


def evaluate_protocol(model: Any, env: Any, n_games: int, seed: int, teams: tuple[str, ...] | None = None,
                      ) -> dict[str, dict[str, dict[str, float]]]:
    """Each learning team against the scripted opponent and, when both teams learn, head-to-head.

    Every evaluation reseeds ``env`` with ``seed`` first, so it plays the same games whatever the model.
    Under ``VecNormalize`` the model reads the normalised rows and the scripted teams the raw game
    (:func:`~sb3_marl_gnn.zoo.evaluation.against_scripted`); ``env`` must hold the model's statistics.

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
    from sb3_marl_gnn.common.evaluation import evaluate_teams
    from sb3_marl_gnn.zoo.evaluation import against_scripted, learning_teams_of

    learning = learning_teams_of(model)
    teams = tuple(t for t in learning if teams is None or t in teams)
    all_teams = tuple(env.team_layout.teams)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for team in teams:
        env.seed(seed)
        out.setdefault(team, {})["heuristic"] = against_scripted(model, env, team, n_games)[team]
    if set(learning) == set(all_teams) and len(all_teams) > 1:
        env.seed(seed)
        both = evaluate_teams(model, env, n_episodes=n_games)
        for team in teams:
            out[team]["head_to_head"] = both[team]
    return out


def _synced(model: Any, env: Any) -> Any:
    """``env`` with the model's current statistics when it is normalised (the model's own env's)."""
    from sb3_marl_gnn.zoo.evaluation import sync_normalization

    sync_normalization(model, env)
    return env


def _snapshot_env(env: Any, stats: pathlib.Path) -> Any:
    """The evaluation env for a snapshot: under ``VecNormalize``, the snapshot's own statistics file."""
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_marl_gnn.common.io.vec_normalize import load_vec_normalize

    if not isinstance(env, VecNormalize):
        return env
    return load_vec_normalize(stats, env.venv, training=False, norm_reward=False)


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
            if not is_int(value) or value < 1:
                raise ValueError(f"StudyEvalCallback: {name} must be a positive int, got {value!r}")
        if not is_int(eval_seed) or eval_seed < 0:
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
        if not is_int(n) or not 0 <= n <= self.n_evaluations \
                or not is_number(cpu) or not math.isfinite(cpu) or cpu < 0:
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
            results = _plain(evaluate_protocol(self.model, _synced(self.model, self._env), self.eval_games,
                                               self.eval_seed))
        index = len(self.records)
        record = {"eval_index": index, "games": self.games, "timesteps": int(self.model.num_timesteps),
                  "cpu_seconds": cpu, "results": results, "snapshot": None}
        best = best_interim(self.records)
        if any(best.get(t) is None or results[t]["heuristic"]["win_rate"] >
               self.records[best[t]]["results"][t]["heuristic"]["win_rate"] for t in results):
            path = self.state_dir / "snapshots" / f"eval_{index}"
            path.parent.mkdir(parents=True, exist_ok=True)
            self.model.save(path)
            _save_stats(self.model, path.with_name(path.name + ".zip"))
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


def _stats_path(snapshot: pathlib.Path, existing: bool = False) -> pathlib.Path:
    """Where a snapshot's statistics are written, or (``existing``) the file to read: the new name, or the
    format-1 ``.npz`` of a snapshot written before."""
    from sb3_marl_gnn.common.io.vec_normalize import default_vec_normalize_path, find_vec_normalize_path

    return find_vec_normalize_path(snapshot) if existing else default_vec_normalize_path(snapshot)


def _save_stats(model: Any, snapshot: pathlib.Path) -> None:
    """Beside a snapshot of a normalised model, its statistics (the absolute evaluation reads them)."""
    vec_normalize = model.get_vec_normalize_env()
    if vec_normalize is not None:
        from sb3_marl_gnn.common.io.vec_normalize import save_vec_normalize

        save_vec_normalize(vec_normalize, _stats_path(snapshot))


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
    atomic_write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records))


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
        protocol: the study's :class:`~sb3_marl_gnn.zoo.study.spec.Protocol`.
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
        results = _plain(evaluate_protocol(model, _synced(model, env), protocol.final_games, protocol.final_seed))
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
        if record["snapshot"] is None:
            snapshot, snapshot_env = model, _synced(model, env)
        else:
            snapshot = type(model).load(state_dir / record["snapshot"], device="cpu")
            snapshot_env = _snapshot_env(env, _stats_path(state_dir / record["snapshot"], existing=True))
        with _RandomStates():
            res = _plain(evaluate_protocol(snapshot, snapshot_env, n_games, protocol.absolute_seed, teams=(team,)))
        absolute[team] = {"games": record["games"], "timesteps": record["timesteps"],
                          "cpu_seconds": record["cpu_seconds"], "results": {team: res[team]}}
    return final, absolute


def result_rows(spec: Any, records: list[dict[str, Any]], final: dict[str, Any], absolute: dict[str, Any],
                ) -> list[list[Any]]:
    """The run's tidy rows (:data:`COLUMNS`), sorted as the contract says.

    Args:
        spec: the run (:class:`~sb3_marl_gnn.zoo.study.spec.RunSpec`).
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


# ---------------------------------------------------------------------------------------------- transfer
class SkippedCell(Exception):
    """A transfer cell the policy cannot play; its message is the reason recorded in the row."""


def reason_of(err: BaseException, limit: int = 300) -> str:
    """An exception's message on one line, at most ``limit`` characters (a skipped cell's ``detail``)."""
    lines = str(err).strip().splitlines()
    text = " ".join(line.strip() for line in lines) or type(err).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def game_at(config: Any, size: str, n_envs: int, seed: int) -> Any:
    """The run's game (``config``, a ``DefenceConfig``) at the team size ``size`` (``"3v5"``), ``n_envs``
    copies, seeded: every field but the sizes is the run's."""
    import dataclasses

    from sb3_marl_gnn.vec.defence_vec_env import make_defence_vec_env

    n_blue, n_red = (int(x) for x in size.split("v"))  # a checked label (eval_sizes, or a training size)
    fields = {**dataclasses.asdict(config), "n_blue": n_blue, "n_red": n_red}
    return make_defence_vec_env(n_envs=n_envs, seed=seed, **fields)


def untrained_model(manager: Any) -> Any:
    """The run's set-up as built, never trained (the transfer baseline): the run's ``ExperimentManager``
    makes its env and model with the run's seed, as ``zoo train`` does before its first step. The global
    random states are kept (building a model seeds them)."""
    with _RandomStates():
        env = manager.create_env(manager.n_envs, manager.seed)
        return manager.create_model(env)


class _Policy:
    """One policy a run is evaluated with at every size (final, a team's best, untrained).

    Attributes:
        kind: ``final``, ``absolute`` or ``untrained``.
        model: the model.
        teams: the teams evaluated (each against the scripted other team).
        games, timesteps: training games and timesteps when it was taken.
        n_games, seed: games per evaluation and their seed (the protocol's, as at the training size).
        own_env: under ``VecNormalize``, a function giving the training size's evaluation env with this
            policy's statistics (None: the plain game).
    """

    def __init__(self, kind: str, model: Any, teams: tuple[str, ...], games: int, timesteps: int, n_games: int,
                 seed: int, own_env: Any = None) -> None:
        self.kind, self.model, self.teams = kind, model, teams
        self.games, self.timesteps, self.n_games, self.seed, self.own_env = games, timesteps, n_games, seed, own_env


def _transfer_policies(model: Any, untrained: Any, state_dir: pathlib.Path, protocol: Any, game_env: Any,
                       normalized: bool) -> list[_Policy]:
    """The final policy, each learning team's best interim policy and the untrained one, as the protocol's
    final and absolute evaluations take them (same games, seeds and snapshots)."""
    from sb3_marl_gnn.zoo.evaluation import learning_teams_of

    records = read_interim(state_dir / "interim.jsonl")
    last = records[-1] if records else None
    n_envs = protocol.n_eval_envs

    def own(seed: int, stats: pathlib.Path | None, player: Any) -> Any:
        if not normalized:
            return None
        if stats is None:
            return lambda: _synced(player, make_eval_env(game_env, n_envs, seed))
        return lambda: _snapshot_env(make_eval_env(game_env, n_envs, seed), stats)

    teams = learning_teams_of(model)
    policies = [_Policy("final", model, teams, last["games"] if last else games_of(model), int(model.num_timesteps),
                        protocol.final_games, protocol.final_seed, own(protocol.final_seed, None, model))]
    n_absolute = protocol.absolute_factor * protocol.eval_games
    for team, index in sorted(best_interim(records).items()):
        record = records[index]
        if record["snapshot"] is None:
            snapshot, stats = model, None
        else:
            snapshot = type(model).load(state_dir / record["snapshot"], device="cpu")
            stats = _stats_path(state_dir / record["snapshot"], existing=True) if normalized else None
        policies.append(_Policy("absolute", snapshot, (team,), record["games"], record["timesteps"], n_absolute,
                                protocol.absolute_seed, own(protocol.absolute_seed, stats, snapshot)))
    # The untrained policy has no statistics: it plays the plain game at every size, the training size too.
    policies.append(_Policy("untrained", untrained, learning_teams_of(untrained), 0, 0, protocol.final_games,
                            protocol.final_seed))
    return policies


def _cell_player(policy: _Policy, size: str, own: str, config: Any, n_envs: int) -> tuple[Any, Any]:
    """``(player, env)`` of one policy at one size: the policy moved to the size (``played_at``) and the
    evaluation env, seeded with the policy's seed.

    Raises:
        SkippedCell: the policy cannot play that size (its reason: the model's refusal, or statistics of
            another size's observations).
    """
    if policy.own_env is not None:
        if size != own:
            raise SkippedCell(f"the run normalises observations (normalize): its statistics are of the {own} game's "
                              f"observations, so its policies play at {own} only")
        return policy.model, policy.own_env()
    env = game_at(config, size, n_envs, policy.seed)
    if size == own:
        return policy.model, env
    try:
        return policy.model.played_at(env), env
    except ValueError as err:  # the model's own refusal (an MLP actor reads one size only): recorded, not raised
        raise SkippedCell(reason_of(err)) from None


def _metric_rows(spec: Any, size: str, team: str, opponent: str, policy: _Policy, metrics: dict[str, float] | None,
                 detail: str) -> list[list[Any]]:
    """The rows of one cell: one per metric (``metrics`` None: skipped, ``detail`` is the reason)."""
    from sb3_marl_gnn.zoo.study.transfer import transfer_row

    return [transfer_row(spec, size, team, opponent, policy.kind, policy.games, policy.timesteps, metric,
                         None if metrics is None else metrics[key], 0 if metrics is None else int(metrics["episodes"]),
                         detail) for metric, key in METRICS.items()]


def transfer_evaluation(spec: Any, model: Any, untrained: Any, state_dir: str | pathlib.Path,
                        game_env: Any) -> list[list[Any]]:
    """A run's ``transfer.csv`` rows: its final policy, each learning team's best interim policy and the
    untrained policy of its set-up at each of ``spec.eval_sizes``, each learning team against the scripted
    other team (docs/study.md, "Transfer across team sizes").

    Each evaluation plays the protocol's games: ``final_games`` at the final seed (final and untrained),
    ``absolute_factor * eval_games`` at the absolute seed (best policies), so at the training size the final
    and best policies' rows equal the run's ``final`` and ``absolute`` rows against the scripted opponent, and
    every run evaluated at a size plays the same games there. A policy that cannot play a size is recorded as
    skipped with the reason (an MLP actor reads its training size only; a normalised run's statistics fit
    its training size's observations only).

    Args:
        spec: the run (:class:`~sb3_marl_gnn.zoo.study.spec.RunSpec`).
        model: its final model.
        untrained: :func:`untrained_model` of the run.
        state_dir: the run's study folder (``interim.jsonl``, ``snapshots/``).
        game_env: an env of the run's game (normalised as the run's, if it is).

    Raises:
        ValueError: if ``game_env`` has no game.
    """
    from stable_baselines3.common.vec_env import unwrap_vec_normalize

    from sb3_marl_gnn.common.multi_team import env_config
    from sb3_marl_gnn.zoo.evaluation import against_scripted
    from sb3_marl_gnn.zoo.study.transfer import train_size_of

    config = env_config(game_env)
    if config is None:
        raise ValueError("the transfer evaluation needs the library's game env (make_defence_vec_env)")
    normalized = unwrap_vec_normalize(game_env) is not None
    own = train_size_of(spec.env_id)
    rows: list[list[Any]] = []
    for policy in _transfer_policies(model, untrained, pathlib.Path(state_dir), spec.protocol, game_env, normalized):
        for size in spec.eval_sizes:
            try:
                player, env = _cell_player(policy, size, own, config, spec.protocol.n_eval_envs)
            except SkippedCell as skip:
                for team in policy.teams:
                    rows += _metric_rows(spec, size, team, "heuristic", policy, None, str(skip))
                continue
            for team in policy.teams:
                env.seed(policy.seed)  # the protocol's games, as evaluate_protocol plays them
                with _RandomStates():
                    metrics = against_scripted(player, env, team, policy.n_games)[team]
                rows += _metric_rows(spec, size, team, "heuristic", policy, metrics, "")
            env.close()
    return rows


def crossplay_evaluation(spec: Any, model: Any, normalized: bool, config: Any,
                         partners: dict[str, tuple[Any, Any, bool]]) -> list[list[Any]]:
    """A run's cross-play rows: its final blue, moved to each size, against the final red of the run trained
    from scratch at that size (the same seed), on ``final_games`` games at the final seed.

    Args:
        spec: the transferred run.
        model: its final model.
        normalized: whether it normalises observations (then it plays its own size only: skipped).
        config: its game (``DefenceConfig``).
        partners: ``{size: (partner spec, partner final model, partner normalises)}``.

    Returns:
        Rows with opponent ``cross_play``, kind ``final``, team ``blue``; ``detail`` the partner's run id (a
        skipped cell: the reason and the partner).
    """
    from sb3_marl_gnn.common.evaluation import evaluate_teams

    protocol = spec.protocol
    final = _Policy("final", model, ("blue",), games_of(model), int(model.num_timesteps), protocol.final_games,
                    protocol.final_seed)
    records = read_interim(pathlib.Path(spec.run_dir) / "interim.jsonl")
    if records:
        final.games = records[-1]["games"]
    rows: list[list[Any]] = []
    for size, (partner, partner_model, partner_normalized) in sorted(partners.items()):
        try:
            if normalized or partner_normalized:
                raise SkippedCell("a normalised run (normalize) plays its own training size only")
            env = game_at(config, size, protocol.n_eval_envs, protocol.final_seed)
            try:
                blue = model.played_at(env)
            except ValueError as err:
                raise SkippedCell(reason_of(err)) from None
        except SkippedCell as skip:
            rows += _metric_rows(spec, size, "blue", "cross_play", final, None, f"{skip} [partner {partner.run_id}]")
            continue
        env.seed(protocol.final_seed)
        with _RandomStates():
            metrics = evaluate_teams({"blue": blue, "red": partner_model}, env, n_episodes=protocol.final_games)["blue"]
        rows += _metric_rows(spec, size, "blue", "cross_play", final, metrics, partner.run_id)
        env.close()
    return rows
