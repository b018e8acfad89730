"""``train``: one run of rl-zoo's layout, ``<log-folder>/<algo>/<EnvId>_<N>/`` (docs/zoo.md, "train").

The run folder holds ``<EnvId>.zip`` (the final model), ``best_model.zip``, ``evaluations.npz``,
``rl_model_<steps>_steps.zip`` checkpoints, ``games.csv`` (one row per finished game), ``curves.png``
/ ``.svg``, and ``<EnvId>/config.yml``, ``args.yml``, ``command.txt``. With the ``normalize`` key the
training env is wrapped in ``VecNormalize`` and its statistics are saved without pickle beside each
model: ``<EnvId>/vecnormalize.safetensors``, ``best_model_vecnormalize.safetensors``,
``rl_model_vecnormalize_<steps>_steps.safetensors`` (docs/zoo.md, "normalize"; run folders of earlier versions
hold ``.npz`` files of those names, which are read too).

Checkpoints (``--save-freq``) are the library's exact-resume pairs plus the zoo's run state
(:class:`~sb3_marl_gnn.zoo.callbacks.ZooCheckpointCallback`); ``train --resume`` (``args.resume``)
continues the latest run of ``--algo`` / ``--env`` under ``-f`` (or ``--exp-id N``) from its last
complete checkpoint, bit-for-bit; ``status.json`` in the run folder says whether a run finished
(:func:`run_status`). See docs/checkpoints.md, "Zoo runs".
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import re
import shlex
import shutil
import sys
import time
import uuid
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_normalize

from sb3_marl_gnn.checks import is_int
from sb3_marl_gnn.common.callbacks import complete_checkpoints
from sb3_marl_gnn.common.io.locks import file_lock, lock_is_held
from sb3_marl_gnn.common.io.persistence import (
    companion_path,
    find_replay_buffer_path,
    find_vec_normalize_path,
    load_vec_normalize,
    save_vec_normalize,
)
from sb3_marl_gnn.common.io.save_util import atomic_write
from sb3_marl_gnn.common.size_curriculum import learn_over_sizes, parse_schedule
from sb3_marl_gnn.zoo import hyperparams as hp
from sb3_marl_gnn.zoo.callbacks import (
    TEAM_COLUMNS,
    ZOO_STATE_FORMAT,
    ZOO_STATE_VERSION,
    GameCSVCallback,
    ProgressLineCallback,
    TeamEvalCallback,
    ZooCheckpointCallback,
    zoo_state_path,
)
from sb3_marl_gnn.zoo.evaluation import (
    RETURN_METRICS,
    evaluate_game_returns,
    evaluate_vs_scripted,
    format_return_table,
    format_tables,
    sync_normalization,
)
from sb3_marl_gnn.zoo.registry import (
    DEFENCE_GAME,
    MPE2_GAME,
    check_env_kwargs,
    game_of,
    get_algo_class,
    make_env,
    parse_env_id,
)

#: Keys fixed by a model file; a continued run (``-i``) does not pass them to ``load``.
STRUCTURAL_KEYS = ("policy", "policy_kwargs", "learning_teams", "share_parameters")
#: ``train`` arguments a ``--resume`` takes from the command line; every other one is the run's own
#: (its ``args.yml``), so the resumed run is the run that was started.
RESUME_OWN_ARGS = frozenset({"verbose", "progress", "no_plot", "log_folder", "resume", "exp_id", "argv", "func",
                             "tensorboard_log", "command", "log_interval"})
#: ``--save-freq 0``: this many checkpoints per run (every ``n_timesteps / AUTO_CHECKPOINTS`` timesteps).
AUTO_CHECKPOINTS = 4
#: The run folder's marker: ``{"status": "running" | "finished", ...}``, written atomically.
STATUS_FILE = "status.json"
#: Most bytes of a zoo checkpoint's state file (its evaluation history is a few KiB per evaluation).
ZOO_STATE_MAX_BYTES = 64 * 2**20
#: Matches the temporary files of :func:`~sb3_marl_gnn.common.io.save_util.atomic_write`: ``.<name>.<pid>.<hex>.tmp``.
_TEMPORARY = re.compile(r"^\..+\.(\d+)\.[0-9a-f]+\.tmp$")
#: The files of a checkpoint (``group(1)``: its steps), older versions' ``.npz`` and ``.pkl.npz`` included.
_CHECKPOINT_FILE = re.compile(r"^rl_model_(?:(?:replay_buffer|vecnormalize|zoo_state)_)?(\d+)_steps\."
                              r"(?:zip|safetensors|npz|json|pkl\.npz)$")
#: The final model's files beside ``<EnvId>.zip`` (rl-zoo's places), in the names this version writes.
FINAL_REPLAY_BUFFER, FINAL_VECNORMALIZE = "replay_buffer.safetensors", "vecnormalize.safetensors"


#: A run folder's name after ``<EnvId>_``: its number, and with ``-uuid`` a UUID (rl-zoo's ``_<uuid4>``).
_UUID = r"(?:_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12})?"
_RUN_SUFFIX = r"_(\d+)" + _UUID


def latest_run_id(folder: pathlib.Path, env_id: str) -> int:
    """The largest ``N`` of the ``<env_id>_<N>`` (and ``<env_id>_<N>_<uuid>``) folders in ``folder`` (0: none)."""
    best = 0
    if folder.is_dir():
        pattern = re.compile(rf"^{re.escape(env_id)}{_RUN_SUFFIX}$")
        for path in folder.iterdir():
            match = pattern.match(path.name)
            if match and path.is_dir():
                best = max(best, int(match.group(1)))
    return best


def find_run(base: pathlib.Path, env_id: str, exp_id: int) -> pathlib.Path | None:
    """The folder of run ``exp_id`` in ``base`` (``<env_id>_<N>``, or ``<env_id>_<N>_<uuid>``), or None."""
    path = base / f"{env_id}_{exp_id}"
    if path.is_dir():
        return path
    pattern = re.compile(rf"^{re.escape(env_id)}_{exp_id}{_UUID}$")
    found = sorted(p for p in base.glob(f"{glob_escape(env_id)}_{exp_id}_*") if pattern.match(p.name) and p.is_dir())
    return found[0] if found else None


def glob_escape(text: str) -> str:
    """``text`` with glob's special characters escaped."""
    return re.sub(r"([*?\[])", r"[\1]", text)


def run_folder(log_folder: str | pathlib.Path, algo: str, env_id: str, exp_id: int = 0,
               skip_failed: bool = False) -> pathlib.Path:
    """An existing run's folder; ``exp_id`` 0 means the latest.

    Args:
        log_folder, algo, env_id: where the runs are (``<log_folder>/<algo>/<env_id>_<N>``).
        exp_id: the run number; 0: the latest.
        skip_failed: with ``exp_id`` 0, skip runs whose ``status.json`` says ``failed`` (a ``train`` that
            raised after writing something: see :meth:`ExperimentManager.train`).

    Raises:
        ValueError: if there is no such run.
    """
    base = pathlib.Path(log_folder) / algo
    hint = f"train one first (python -m sb3_marl_gnn.zoo train --algo {algo} --env {env_id} -f {log_folder})"
    if exp_id == 0:
        skipped = []
        for candidate in range(latest_run_id(base, env_id), 0, -1):
            path = find_run(base, env_id, candidate)
            if path is None:
                continue
            if skip_failed and run_status(path)["status"] == "failed":
                skipped.append(path.name)
                continue
            if skipped:
                print(f"latest run: {path.name} (skipping the failed {', '.join(skipped)})", flush=True)
            return path
        failed = f" (failed runs skipped: {', '.join(skipped)})" if skipped else ""
        raise ValueError(f"no run {env_id}_<N> of {algo} in {base}{failed}; {hint}")
    path = find_run(base, env_id, exp_id)
    if path is None:
        raise ValueError(f"no run {env_id}_{exp_id} of {algo} in {base}; {hint}")
    return path


def vecnormalize_path(model_file: str | pathlib.Path, env_id: str) -> pathlib.Path:
    """The VecNormalize statistics file that goes with a run's model file (to read; check ``is_file()``).

    rl-zoo's place for the final model, ``<run>/<EnvId>.zip`` -> ``<run>/<EnvId>/vecnormalize.safetensors``
    (``.safetensors`` for rl-zoo's pickled ``.pkl``); any other file as
    :func:`~sb3_marl_gnn.common.io.persistence.default_vec_normalize_path`:
    ``best_model_vecnormalize.safetensors``, ``rl_model_vecnormalize_<steps>_steps.safetensors``. Where only
    the ``.npz`` of that name is there (a run of an earlier version, format 1), that file.
    """
    path = pathlib.Path(model_file)
    if path.name == f"{env_id}.zip":
        new, old = path.parent / env_id / FINAL_VECNORMALIZE, path.parent / env_id / "vecnormalize.npz"
        return old if not new.is_file() and old.is_file() else new
    return find_vec_normalize_path(path)


def read_run_config(path: pathlib.Path, env_id: str, name: str = "config.yml") -> dict[str, Any]:
    """The hyperparameters a run was trained with (its ``<EnvId>/config.yml``; ``name="args.yml"``: its
    command-line arguments), or ``{}``."""
    file = path / env_id / name
    if not file.is_file():
        return {}
    from sb3_marl_gnn.common.io.safe_yaml import (
        load_yaml_file,  # aliases budgeted before expansion (docs/safe_loading.md)
    )

    data = load_yaml_file(file) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{file}: a run's {name} is a mapping of key: value, got {type(data).__name__}")
    return data


def _exp_id(args: argparse.Namespace) -> int:
    exp_id = getattr(args, "exp_id", 0) or 0
    if not is_int(exp_id) or exp_id < 0:
        raise ValueError(f"--exp-id must be a run number (0: the latest), got {exp_id!r}")
    return exp_id


def run_status(path: str | pathlib.Path) -> dict[str, Any]:
    """Where a run folder stands: ``{"status": ..., "checkpoint": steps or None, ...}``.

    ``status`` is ``"finished"`` (training ended and every file of the run was written: ``status.json``
    says so), ``"running"`` (a process holds the run's lock now), ``"failed"`` (``train`` raised an
    error, in ``"error"``, after the run had written a model or games; ``train --resume`` can still
    continue it from a checkpoint), ``"interrupted"`` (started, not finished, no process on it:
    ``train --resume`` continues it) or ``"missing"`` (no such folder).
    ``checkpoint`` is the ``num_timesteps`` of the latest complete checkpoint a resume would start from.

    Args:
        path: the run folder ``<log-folder>/<algo>/<EnvId>_<N>``.

    Returns:
        The status dict (``status.json``'s entries, with ``status`` and ``checkpoint`` set as above).
    """
    path = pathlib.Path(path)
    if not path.is_dir():
        return {"status": "missing", "checkpoint": None}
    info: dict[str, Any] = {}
    try:
        with open(path / STATUS_FILE, encoding="utf-8") as f:
            data = json.load(f)
        if isinstance(data, dict):
            info = data
    except (OSError, ValueError):
        pass
    if info.get("status") != "finished":
        if _lock_is_held(path):
            info["status"] = "running"
        elif info.get("status") != "failed":  # a failed run stays failed (its error in "error")
            info["status"] = "interrupted"
    found = [steps for steps, model, _ in complete_checkpoints(path, needs_replay_buffer=False)
             if zoo_state_path(model).is_file()]
    info["checkpoint"] = found[0] if found else None
    return info


def _write_status(path: pathlib.Path, status: str, **extra: Any) -> None:
    text = json.dumps({"status": status, "time": time.time(), "pid": os.getpid(), **extra}, indent=1) + "\n"
    atomic_write(path / STATUS_FILE, lambda f: f.write(text.encode("utf-8")))


def _lock_file(path: pathlib.Path) -> pathlib.Path:
    return path / ".train.lock"


def _lock_is_held(path: pathlib.Path) -> bool:
    return lock_is_held(_lock_file(path))


@contextlib.contextmanager
def run_lock(path: pathlib.Path) -> Iterator[None]:
    """Hold the run folder's lock (``.train.lock``, :func:`~sb3_marl_gnn.common.io.locks.file_lock`) while
    training, so two processes never write one run.

    Raises:
        ValueError: if another process holds it.
    """
    busy = (f"another process is training the run {path} now (it holds {_lock_file(path)}); wait for it to "
            "end, or resume it after it stopped")
    with file_lock(_lock_file(path), blocking=False, busy=busy):
        yield


def remove_temporaries(path: pathlib.Path) -> list[pathlib.Path]:
    """Remove the temporary files that saves killed mid-write left in a run folder (and its ``<EnvId>/``).

    Only files named as :func:`~sb3_marl_gnn.common.io.save_util.atomic_write` names them
    (``.<name>.<pid>.<hex>.tmp``) whose process no longer runs are removed.

    Returns:
        The removed files.
    """
    removed = []
    for folder in [path, *(p for p in path.iterdir() if p.is_dir())]:
        for candidate in folder.iterdir():
            match = _TEMPORARY.match(candidate.name)
            if not match or not candidate.is_file():
                continue
            pid = int(match.group(1))
            if pid == os.getpid():
                continue
            try:
                os.kill(pid, 0)
                continue  # that process still runs (it may be saving right now)
            except ProcessLookupError:
                pass
            except (PermissionError, OverflowError, OSError):
                continue
            with contextlib.suppress(OSError):
                candidate.unlink()
                removed.append(candidate)
    return removed


def replay_buffer_beside(model_file: str | pathlib.Path, env_id: str) -> pathlib.Path | None:
    """The replay buffer file that goes with a run's model file, or None when there is none.

    ``rl_model_<steps>_steps.zip`` -> ``rl_model_replay_buffer_<steps>_steps.safetensors``; the final
    ``<EnvId>.zip`` -> ``replay_buffer.safetensors`` (``--save-replay-buffer``); any other ``<name>.zip`` ->
    ``<name>_replay_buffer.safetensors`` (``model.checkpoint``). Runs of earlier versions wrote ``.npz`` files
    of those names (and older zoo checkpoints ``..._steps.pkl.npz``), found too.
    """
    path = pathlib.Path(model_file)
    candidates = [find_replay_buffer_path(path), companion_path(path, "replay_buffer", ".pkl.npz")]
    if path.name == f"{env_id}.zip":
        candidates[:0] = [path.parent / FINAL_REPLAY_BUFFER, path.parent / "replay_buffer.npz"]
    return next((c for c in candidates if c.is_file()), None)


def read_zoo_state(model_path: pathlib.Path) -> dict[str, Any]:
    """The run state file of a zoo checkpoint (see :class:`~sb3_marl_gnn.zoo.callbacks.ZooCheckpointCallback`).

    Raises:
        ValueError: if it is missing, too large, not JSON, or not a state of this checkpoint.
    """
    file = zoo_state_path(model_path)
    match = re.search(r"_(\d+)_steps\.zip$", model_path.name)
    try:
        size = file.stat().st_size
        if size > ZOO_STATE_MAX_BYTES:
            raise ValueError(f"{file} has {size} bytes, more than a run state's {ZOO_STATE_MAX_BYTES}")
        with open(file, encoding="utf-8") as f:
            state = json.load(f)
    except OSError as err:
        raise ValueError(f"cannot read the run state {file}: {err}") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"{file} is not JSON ({err})") from err
    if not isinstance(state, dict) or state.get("format") != ZOO_STATE_FORMAT \
            or state.get("version") != ZOO_STATE_VERSION:
        raise ValueError(f"{file} is not a zoo run state of version {ZOO_STATE_VERSION}")
    if match is None or state.get("timesteps") != int(match.group(1)):
        raise ValueError(f"{file} is the state of {state.get('timesteps')!r} timesteps, not of {model_path.name}")
    for key in ("callbacks", "checkpoint", "run"):
        if not isinstance(state.get(key), dict):
            raise ValueError(f"{file}: {key!r} must be a JSON object")
    total = state["run"].get("total_timesteps")
    if not is_int(total) or total < state["timesteps"]:
        raise ValueError(f"{file}: run.total_timesteps must be an int of at least {state['timesteps']}")
    return state


class ExperimentManager:
    """Reads the config, builds envs and the model, trains, evaluates and writes the run folder.

    With ``args.resume`` (``train --resume``), the run folder is the latest run of ``args.algo`` /
    ``args.env`` under ``args.log_folder`` (or run ``args.exp_id``), its arguments are the run's own
    ``args.yml`` (but for :data:`RESUME_OWN_ARGS`), and :meth:`train` continues it from its last
    complete checkpoint (docs/checkpoints.md, "Zoo runs").

    Args:
        args: the parsed ``train`` (or ``tune``) arguments (see :mod:`sb3_marl_gnn.zoo.cli`).

    Raises:
        ValueError: for a bad flag or config, a size over its bound or a run whose estimated memory exceeds
            the limit (docs/zoo.md, "Bounds"); with ``resume``: no such run, or a flag or config that
            differs from the run's.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.algo = args.algo.lower()
        self.algo_class = get_algo_class(self.algo)
        self.env_id = args.env
        # Which game the id names (the defence game's team sizes bounded: docs/zoo.md, "Bounds"); the other
        # games (docs/pettingzoo_games.md) are evaluated by their returns, without the defence-only parts.
        self.game = game_of(self.env_id)
        if self.game == MPE2_GAME and self.algo == "maddpgv2":
            raise ValueError(f"--algo maddpgv2 trains the defence game's goals (steps held, radius reached) with "
                             f"hindsight relabelling; {self.env_id} is another game: use --algo maddpg or --algo "
                             "mappo (docs/pettingzoo_games.md)")
        self.save_path: pathlib.Path | None = None
        self.resuming = bool(getattr(args, "resume", False))
        if self.resuming:
            self.save_path = run_folder(args.log_folder, self.algo, self.env_id, _exp_id(args))
            self._take_run_args(self.save_path)
        n_timesteps = args.n_timesteps
        if n_timesteps is not None and n_timesteps != -1 and (isinstance(n_timesteps, bool)
                                                              or not isinstance(n_timesteps, int) or n_timesteps < 1):
            raise ValueError(f"-n/--n-timesteps must be a positive number of timesteps (or -1 for the config's "
                             f"n_timesteps), got {n_timesteps!r}")
        self.save_freq_games()  # a bad --save-freq-games is refused before anything is built
        self.seed = int(args.seed) if args.seed is not None and args.seed >= 0 else int(np.random.randint(2**31 - 1))
        path = hp.config_path(self.algo, args.conf_file)
        block = hp.block_for_env(hp.load_config_file(path), self.env_id, where=str(path))
        block.update(hp.parse_key_values(args.hyperparams, "-params/--hyperparams"))
        self.config_source = str(path)
        self.hyperparams = hp.prepare_block(block, self.algo_class, where=str(path))
        env_kwargs = dict(self.hyperparams.get("env_kwargs") or {})
        env_kwargs.update(hp.parse_key_values(args.env_kwargs, "--env-kwargs"))
        self.env_kwargs = env_kwargs
        # rl-zoo's --eval-env-kwargs: the evaluation env's game, over the training env's.
        self.eval_env_kwargs = {**env_kwargs, **hp.parse_key_values(getattr(args, "eval_env_kwargs", None),
                                                                    "--eval-env-kwargs")}
        self.n_envs = int(self.hyperparams.get("n_envs", 8))
        self.n_timesteps = int(n_timesteps) if n_timesteps is not None and n_timesteps > 0 \
            else int(self.hyperparams.get("n_timesteps", 100_000))
        # Every size is checked before anything is built (docs/zoo.md, "Bounds"): the block's own keys by
        # prepare_block, the game fields, the evaluation flags and the estimated memory of the whole run here,
        # where the env id and the game are known. A study's dry run builds this manager for every run.
        check_env_kwargs(self.env_kwargs, self.env_id)
        check_env_kwargs(self.eval_env_kwargs, self.env_id)
        n_eval_envs = self._check_eval_flags()
        if self.game == DEFENCE_GAME:
            spec = parse_env_id(self.env_id)
            hp.check_memory(self.algo_class, self.hyperparams, spec.n_blue, spec.n_red, self.env_kwargs, self.n_envs,
                            (n_eval_envs, max(n_eval_envs, 50)), where=str(path))  # the two evaluators of _train
        else:
            self._check_other_game(path)
        # VecNormalize arguments (None: off); the goal-conditioned game has Dict observations.
        self.normalize = hp.normalize_kwargs(self.hyperparams.get("normalize"), self.algo_class, self.hyperparams,
                                             dict_obs=bool(self.env_kwargs.get("goal_conditioned", False)))
        self.trained_stats = self._trained_agent_stats()
        # A team-size curriculum trains through sizes by game counts; the run's env id is where it is evaluated.
        self.size_curriculum = None
        if self.hyperparams.get("size_curriculum") is not None:
            self.size_curriculum = parse_schedule(self.hyperparams["size_curriculum"], f"{path}: size_curriculum")
            if self.normalize is not None:
                raise ValueError(f"{path}: size_curriculum with normalize: VecNormalize keeps statistics per "
                                 "observation number, which differ between team sizes; use one or the other")
            if self.resuming:
                raise ValueError(f"--resume: {self.save_path} trains with a size_curriculum, which --resume does not "
                                 "continue yet (docs/transfer.md); train it again, or continue its last checkpoint "
                                 "with -i")
        if self.resuming:
            self._check_run_config(self.save_path)

    def _check_other_game(self, path: pathlib.Path) -> None:
        """Refuse what only the defence game has, for an env id of another game (docs/pettingzoo_games.md).

        Raises:
            ValueError: naming the key and what to do instead.
        """
        where = f"{path} ({self.env_id}, another game than the defence game)"
        opponent = self.hyperparams.get("opponent")
        if isinstance(opponent, str) and opponent in ("heuristic", "passive"):
            raise ValueError(f"{where}: opponent: {opponent} is the defence game's scripted drones, which this game "
                             "does not have; leave opponent out (every team learns), or give a trained model's "
                             "path for the teams that do not learn")
        for key, why in (("normalize", "the returns evaluation reads the game's own observations and rewards"),
                         ("size_curriculum", "team sizes are the defence game's")):
            if self.hyperparams.get(key) not in (None, False):
                raise ValueError(f"{where}: {key} is not supported on this game ({why}); remove the key")
        self._check_other_game_memory(where)

    def _check_other_game_memory(self, where: str) -> None:
        """Refuse a run of another game whose buffers would not fit in memory (docs/zoo.md, "Bounds").

        The defence game's estimate (:func:`~sb3_marl_gnn.zoo.hyperparams.check_memory`) counts that game's
        observations; here one copy of the game is built to read its rows and widths, and the replay buffer
        (observation and next observation, action, three numbers per team, float32, per row and step) or
        the rollout buffer (observation, action, value, per row and step) is counted from them.

        Raises:
            ValueError: naming the buffer, its estimated size and the limit.
        """
        probe = make_env(self.env_id, 1, **self.env_kwargs)
        rows, obs = probe.num_envs, int(np.prod(probe.observation_space.shape))
        act, teams = int(np.prod(probe.action_space.shape)), len(probe.team_layout.teams)
        probe.close()
        if "buffer_size" in hp.signature_params(self.algo_class):  # off-policy: the replay buffer
            name, key, size = "replay buffer", "buffer_size", self.hyperparams.get("buffer_size", 0)
            per_step = 4 * rows * (2 * obs + act + 3 * teams)
        else:  # MAPPO: the rollout buffer of n_steps steps of every copy
            name, key, size = "rollout buffer", "n_steps x n_envs", self.hyperparams.get("n_steps", 0) * self.n_envs
            per_step = 4 * rows * (obs + act + 2)
        size = size if is_int(size) and size > 0 else 0
        limit, described = hp.memory_limit()
        if size * per_step > limit:
            raise ValueError(f"{where}: the {name} ({key} {size:,} steps x {rows} rows of {obs} observation numbers) "
                             f"would take about {size * per_step / 2**30:,.1f} GiB, more than {described}; lower "
                             f"{key}, or the game's agent counts (docs/zoo.md, \"Bounds\")")

    def _check_eval_flags(self) -> int:
        """Bound the evaluation flags (their games take time, their copies memory); returns ``--n-eval-envs``.

        Raises:
            ValueError: naming the flag, its value and its bound (docs/zoo.md, "Bounds").
        """
        n_eval_envs = getattr(self.args, "n_eval_envs", 20)
        if not is_int(n_eval_envs) or n_eval_envs < 1:
            raise ValueError(f"--n-eval-envs must be a positive number of game copies, got {n_eval_envs!r}")
        flags = (("--n-eval-envs", n_eval_envs, hp.MAX_N_ENVS, "game copies of each evaluation env"),
                 ("--eval-episodes", getattr(self.args, "eval_episodes", 0), hp.MAX_EVAL_GAMES, "games per evaluation"),
                 ("--table-episodes", getattr(self.args, "table_episodes", 0), hp.MAX_EVAL_GAMES,
                  "games of each before/after table"))
        for flag, value, bound, what in flags:
            if isinstance(value, int) and not isinstance(value, bool) and value > bound:
                raise ValueError(f"{flag} = {value:,} is more than {bound:,}, the most the zoo allows ({what}); "
                                 "lower it (docs/zoo.md, \"Bounds\")")
        return n_eval_envs

    def _take_run_args(self, path: pathlib.Path) -> None:
        """Take the run's own arguments (its ``args.yml``) for ``--resume``.

        Raises:
            ValueError: if the run has no ``args.yml``, or the command line sets a flag to another value
                than the run's (the resumed run would not be the run that was started).
        """
        saved = read_run_config(path, self.env_id, "args.yml")
        if not isinstance(saved, dict) or not saved:
            raise ValueError(f"{path} has no {self.env_id}/args.yml: it is not a zoo run folder that --resume "
                             "can continue")
        from sb3_marl_gnn.zoo.flags import train_defaults

        defaults = train_defaults()
        conflicts = []
        for key, value in saved.items():
            if key in RESUME_OWN_ARGS or key not in defaults:
                continue
            current = getattr(self.args, key, defaults[key])
            if hp.to_yaml_data(current) != value and current != defaults[key]:
                conflicts.append(f"{key}={current!r} (the run's: {value!r})")
            setattr(self.args, key, value)
        if conflicts:
            raise ValueError(f"--resume continues {path} with the arguments it was started with; these differ: "
                             f"{', '.join(conflicts)}. Drop them, or start a new run (without --resume)")
        threads = getattr(self.args, "num_threads", -1)
        if isinstance(threads, int) and threads > 0:
            import torch

            torch.set_num_threads(threads)  # exactness needs the run's thread count

    def _config_data(self) -> dict[str, Any]:
        """The run's ``config.yml`` content (plain YAML data)."""
        config = {k: hp.to_yaml_data(v) for k, v in self.hyperparams.items()}
        config["env_kwargs"] = hp.to_yaml_data(self.env_kwargs)
        config["n_timesteps"] = self.n_timesteps
        config["n_envs"] = self.n_envs
        return config

    def _check_run_config(self, path: pathlib.Path) -> None:
        """Refuse to resume a run whose config file changed since it started (``ValueError``)."""
        saved = read_run_config(path, self.env_id)
        # Through YAML and back, as config.yml was written.
        current = yaml.safe_load(yaml.safe_dump(self._config_data(), sort_keys=True))
        if saved != current:
            keys = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))
            raise ValueError(f"the config of {path} ({self.config_source}, -params) changed since the run started: "
                             f"{keys} differ from {path / self.env_id / 'config.yml'}; restore it to resume the run")

    def _trained_agent_stats(self) -> pathlib.Path | None:
        """The statistics file of the ``-i`` model when this run normalises (None: none, or fresh statistics).

        Raises:
            ValueError: if the ``-i`` run normalised and this config does not (or the reverse, and its
                statistics file is missing): the model would otherwise see observations of another scale.
        """
        if not self.args.trained_agent:
            return None
        model_file = pathlib.Path(self.args.trained_agent)
        stats = vecnormalize_path(model_file, self.env_id)
        trained_config = read_run_config(model_file.parent, self.env_id)
        trained_normalized = bool(trained_config.get("normalize")) or stats.is_file()
        if self.normalize is None:
            if trained_normalized:
                raise ValueError(f"-i/--trained-agent {str(model_file)!r} was trained with normalize (VecNormalize"
                                 f"{', statistics ' + str(stats) if stats.is_file() else ''}), this config has no "
                                 "normalize: add it (-params normalize:True, or the run's normalize value) so the "
                                 "model keeps seeing normalised observations")
            return None
        if stats.is_file():
            return stats
        if trained_config.get("normalize"):
            raise ValueError(f"-i/--trained-agent {str(model_file)!r} was trained with normalize, but its statistics "
                             f"file {stats} is missing; restore it (the model reads observations normalised with "
                             "them), or continue from a model file that has one")
        warnings.warn(f"-i/--trained-agent {str(model_file)!r} was trained without normalize: VecNormalize starts "
                      "with fresh statistics", stacklevel=3)
        return None

    # ------------------------------------------------------------------ pieces
    def create_env(self, n_envs: int, seed: int, eval_env: bool = False, size: tuple[int, int] | None = None) -> Any:
        """The training env (with the ``vec_env_wrapper`` key applied) or an evaluation env.

        With ``normalize``, the training env is wrapped in ``VecNormalize`` after ``vec_env_wrapper`` (as
        rl-zoo), starting from the ``-i`` run's statistics when there is one; an evaluation env gets a
        frozen ``VecNormalize`` (``training=False``, ``norm_reward=False``) whose statistics
        :func:`~sb3_marl_gnn.zoo.evaluation.sync_normalization` copies from the training env.

        Args:
            n_envs: game copies.
            seed: seed of copy 0.
            eval_env: skip the wrappers (evaluation plays the raw game, normalised as in training).
            size: ``(n_blue, n_red)`` of a size curriculum's stage (None: the run's env id's).

        Returns:
            The VecEnv.

        Raises:
            ValueError: if ``vec_env_wrapper`` holds a ``VecNormalize`` (use ``normalize``), or the ``-i``
                run's statistics do not fit this env or this ``normalize``.
        """
        env_id = self.env_id if size is None else re.sub(r"\d+v\d+", f"{size[0]}v{size[1]}", self.env_id, count=1)
        env = make_env(env_id, n_envs, seed=seed, **(self.eval_env_kwargs if eval_env else self.env_kwargs))
        if not eval_env:
            env = hp.wrap_vec_env(env, self.hyperparams.get("vec_env_wrapper"), self.args.allow_import)
            if unwrap_vec_normalize(env) is not None:
                raise ValueError("vec_env_wrapper holds a VecNormalize: use the normalize key instead (normalize: "
                                 "\"dict(norm_reward=False)\"), so that its statistics are saved with the run and "
                                 "used by the evaluations")
        if self.normalize is None:
            return env
        if eval_env:
            return VecNormalize(env, training=False, **{**self.normalize, "norm_reward": False})
        wrapper = VecNormalize(env, training=True, **self.normalize)
        if self.trained_stats is not None:
            saved = load_vec_normalize(self.trained_stats, env)  # checked against this env's observations
            if saved.norm_obs != wrapper.norm_obs or (saved.norm_obs and saved.norm_obs_keys != wrapper.norm_obs_keys):
                raise ValueError(f"{self.trained_stats} normalises norm_obs={saved.norm_obs}, norm_obs_keys="
                                 f"{saved.norm_obs_keys}; this config's normalize has norm_obs={wrapper.norm_obs}, "
                                 f"norm_obs_keys={wrapper.norm_obs_keys}: make them agree to continue that run")
            if wrapper.norm_obs:
                wrapper.obs_rms = saved.obs_rms
            wrapper.ret_rms = saved.ret_rms
        return wrapper

    def algo_kwargs(self) -> dict[str, Any]:
        """The constructor arguments of the config block (with ``policy``)."""
        return hp.algorithm_kwargs(self.hyperparams)

    def create_model(self, env: Any, extra: dict[str, Any] | None = None) -> Any:
        """A new model, or the ``-i/--trained-agent`` model loaded onto ``env``.

        Args:
            env: the training VecEnv.
            extra: constructor arguments overriding the block's (a tuning trial's samples).

        Returns:
            The model.

        Raises:
            ValueError: if ``-i`` names no file, or the algorithm refuses an argument.
        """
        kwargs = {**self.algo_kwargs(), **(extra or {})}
        threads = getattr(self.args, "num_threads", 1)
        common = dict(seed=self.seed, device=self.args.device, verbose=self.sb3_verbose(),
                      tensorboard_log=self.args.tensorboard_log, n_threads=threads if threads > 0 else None)
        if self.args.trained_agent:
            path = pathlib.Path(self.args.trained_agent)
            if not path.is_file():
                raise ValueError(f"-i/--trained-agent {str(path)!r} is not a file; give the .zip of a run")
            for key in STRUCTURAL_KEYS:
                kwargs.pop(key, None)
            model = self.algo_class.load(path, env=env, allow_other_game=bool(getattr(self.args, "allow_other_game",
                                                                                      False)), **common, **kwargs)
            if hasattr(model, "load_replay_buffer") and getattr(model, "replay_buffer", None) is not None:
                buffer = replay_buffer_beside(path, self.env_id)
                if buffer is not None:
                    model.load_replay_buffer(buffer)  # its unfinished games are cut: the env starts afresh
                    what = f"the replay buffer beside it ({buffer.name})"
                else:
                    what = (f"an EMPTY replay buffer (none beside it: {companion_path(path, 'replay_buffer').name} "
                            f"or {FINAL_REPLAY_BUFFER})")
            else:
                what = "no replay buffer (on-policy)"
            warnings.warn(f"-i/--trained-agent {str(path)!r}: training continues from the model's weights, optimiser "
                          f"states and counters with {what}, on freshly reset games and random streams seeded "
                          f"by --seed {self.seed}; this is NOT the exact continuation of the run that wrote it. To "
                          "continue a stopped run bit-for-bit, use train --resume (with its --exp-id) instead",
                          UserWarning, stacklevel=2)
            return model
        policy = kwargs.pop("policy", "GnnCriticPolicy")
        return self.algo_class(policy, env, **common, **kwargs)

    def sb3_verbose(self) -> int:
        """The model's ``verbose``: ``--verbose`` 2 and 3 give the model's 2 and 3 (SB3's logger tables);
        0 and 1 give 0, since at 1 the zoo adds its own progress line (with the evaluation column)."""
        return int(self.args.verbose) if int(self.args.verbose) >= 2 else 0

    def save_freq(self) -> int:
        """Timesteps between checkpoints: ``--save-freq``, with 0 meaning :data:`AUTO_CHECKPOINTS` per run
        (-1 or another negative number: none)."""
        freq = int(getattr(self.args, "save_freq", -1))
        if freq == 0:
            return max(self.n_timesteps // AUTO_CHECKPOINTS, 1)
        return freq

    def save_freq_games(self) -> int | None:
        """Finished games between checkpoints (``--save-freq-games``; it replaces ``--save-freq``), or None.

        Raises:
            ValueError: for a negative ``--save-freq-games``.
        """
        games = int(getattr(self.args, "save_freq_games", 0) or 0)
        if games < 0:
            raise ValueError(f"--save-freq-games must be a number of games >= 1 (or 0: off), got {games}")
        return games or None

    def evaluator(self, n_episodes: int, n_eval_envs: int, seed: int) -> Any:
        """``model -> {team: that team's metrics}``: each learning team against the scripted opponent, on
        the same games at every call; ``.full(model, n)`` gives the whole tables.

        Args:
            n_episodes: games per learning team.
            n_eval_envs: copies of the evaluation env.
            seed: seed of the evaluation games.

        Returns:
            The evaluation function.
        """
        env = self.create_env(n_eval_envs, seed=seed, eval_env=True)
        if self.game != DEFENCE_GAME:
            return self._returns_evaluator(env, n_episodes, seed)
        opponent = self.hyperparams.get("opponent", "heuristic")

        def evaluate(model: Any) -> dict[str, dict[str, float]]:
            sync_normalization(model, env)  # the training statistics as they are now, frozen
            env.seed(seed)  # the same games at every evaluation, so curves compare like with like
            full = evaluate_vs_scripted(model, env, n_episodes, opponent=opponent)
            return {team: r[team] for team, r in full.items()}

        def full(model: Any, n: int) -> dict[str, dict[str, dict[str, float]]]:
            sync_normalization(model, env)
            return evaluate_vs_scripted(model, env, n, opponent=opponent)

        evaluate.full = full  # type: ignore[attr-defined]
        return evaluate

    @staticmethod
    def _returns_evaluator(env: Any, n_episodes: int, seed: int) -> Any:
        """:meth:`evaluator` of another game than the defence game: every team's mean episode return
        (:func:`~sb3_marl_gnn.zoo.evaluation.evaluate_game_returns`) on the same games at every call; the
        score is the mean return of the learning teams (``evaluate.score_metric``)."""

        def evaluate(model: Any) -> dict[str, dict[str, float]]:
            env.seed(seed)  # the same games at every evaluation, so curves compare like with like
            return evaluate_game_returns(model, env, n_episodes, learning_only=True)

        def full(model: Any, n: int) -> dict[str, dict[str, float]]:
            env.seed(seed)
            return evaluate_game_returns(model, env, n)

        evaluate.full = full  # type: ignore[attr-defined]
        evaluate.score_metric = "return"  # type: ignore[attr-defined]
        evaluate.metrics = RETURN_METRICS  # type: ignore[attr-defined]
        return evaluate

    def format_tables(self, results: Any, title: str) -> str:
        """The before/after tables of :meth:`evaluator`'s ``full`` result (win rates, or returns)."""
        if self.game != DEFENCE_GAME:
            return format_return_table(results, f"{title}: {self.env_id}")
        return format_tables(results, title)

    def make_run_folder(self) -> pathlib.Path:
        """Create ``<log-folder>/<algo>/<EnvId>_<N+1>/<EnvId>/`` (``-uuid``: ``<EnvId>_<N+1>_<uuid4>``) and
        return the run folder."""
        base = pathlib.Path(self.args.log_folder) / self.algo
        exp_id = latest_run_id(base, self.env_id) + 1
        suffix = f"_{uuid.uuid4()}" if getattr(self.args, "uuid", False) else ""  # rl-zoo's -uuid
        path = base / f"{self.env_id}_{exp_id}{suffix}"
        (path / self.env_id).mkdir(parents=True, exist_ok=False)
        self.save_path = path
        return path

    def save_config(self, path: pathlib.Path) -> None:
        """``<EnvId>/config.yml`` (the hyperparameters used), ``args.yml`` and ``command.txt``."""
        config = self._config_data()
        with open(path / self.env_id / "config.yml", "w", encoding="utf-8") as f:
            yaml.safe_dump(config, f, sort_keys=True)
        args = {k: hp.to_yaml_data(v) for k, v in sorted(vars(self.args).items()) if k != "func"}
        args["seed"] = self.seed
        with open(path / self.env_id / "args.yml", "w", encoding="utf-8") as f:
            yaml.safe_dump(args, f, sort_keys=True)
        command = " ".join(shlex.quote(a) for a in [sys.executable, "-m", "sb3_marl_gnn.zoo", *self._argv()])
        (path / self.env_id / "command.txt").write_text(command + "\n", encoding="utf-8")

    def _argv(self) -> list[str]:
        return list(getattr(self.args, "argv", None) or sys.argv[1:])

    # ------------------------------------------------------------------ resume
    def _prepare_resume(self, path: pathlib.Path) -> tuple[pathlib.Path, dict[str, Any]] | None:
        """Pick the checkpoint ``--resume`` starts from and clean the run folder for it.

        The latest checkpoint whose files are all there (model file, replay buffer for an off-policy
        algorithm, run state) is taken; files of later (or incomplete) checkpoints and temporary files of
        killed saves are removed. Without one, the run starts again from its first step in the same folder
        (its outputs so far are removed; its config and arguments stay).

        Returns:
            ``(model file, run state)`` or None (start again).

        Raises:
            ValueError: if the folder has model checkpoints that a resume cannot continue (older zoo
                versions' files without run state): nothing is removed then.
        """
        remove_temporaries(path)
        needs_buffer = hasattr(self.algo_class, "load_replay_buffer")
        chosen: tuple[int, pathlib.Path, dict[str, Any]] | None = None
        for steps, model_path, _ in complete_checkpoints(path, needs_replay_buffer=needs_buffer):
            if not zoo_state_path(model_path).is_file():
                continue
            try:
                chosen = (steps, model_path, read_zoo_state(model_path))
                break
            except ValueError as err:
                warnings.warn(f"--resume skips the checkpoint {model_path.name}: {err}", UserWarning, stacklevel=3)
        files = [(int(m.group(1)), f) for f in path.iterdir() if (m := _CHECKPOINT_FILE.match(f.name)) and f.is_file()]
        if chosen is None:
            foreign = sorted(f.name for _, f in files if f.suffix == ".zip")
            if foreign:
                raise ValueError(f"{path} has checkpoints {foreign[:5]} without the run state or replay buffer that "
                                 "--resume needs (written by an older version, or without their pair): continue one "
                                 "with -i <file> in a new run, or move them away to restart this run from scratch")
            for name in ("games.csv", "evaluations.npz", "best_model.zip", "best_model_vecnormalize.safetensors",
                         "best_model_vecnormalize.npz", "curves.png", "curves.svg", f"{self.env_id}.zip",
                         FINAL_REPLAY_BUFFER, "replay_buffer.npz", f"{self.env_id}/{FINAL_VECNORMALIZE}",
                         f"{self.env_id}/vecnormalize.npz", STATUS_FILE):
                with contextlib.suppress(FileNotFoundError):
                    (path / name).unlink()
            for _, f in files:
                f.unlink()
            print(f"--resume: {path} has no complete checkpoint; training it again from the start", flush=True)
            return None
        steps, model_path, state = chosen
        for file_steps, f in files:
            if file_steps > steps:
                f.unlink()  # written after the checkpoint (or half-written): the resumed run writes them again
        print(f"--resume: continuing {path} from {model_path.name} ({steps} of "
              f"{state['run']['total_timesteps']} timesteps)", flush=True)
        return model_path, state

    # ------------------------------------------------------------------ train
    def train(self) -> dict[str, Any]:
        """The ``train`` command; returns paths and the before/after evaluations.

        The summary holds ``path`` (the run folder), ``model`` (the trained model), ``status``
        (``"finished"``), ``resumed_from`` (the checkpoint file a ``--resume`` started from, else None),
        ``train_seconds``, and ``before`` / ``after`` (the tables, when played). With ``args.resume``: continues
        the run (see the class docstring); a run that already finished is not trained again: the summary is
        then ``path``, ``status``, ``"skipped": True`` and ``model`` (its final model, loaded without env).

        Raises:
            ValueError: for a bad config or run folder, or when another process trains the run now.
        """
        if self.resuming:
            assert self.save_path is not None  # set by __init__
            path = self.save_path
        else:
            path = self.make_run_folder()
            self.save_config(path)
        with run_lock(path):  # (another process training this run is not a failure of the run)
            if self.resuming and run_status(path)["status"] == "finished":
                print(f"--resume: {path} has finished; nothing to do", flush=True)
                final = path / f"{self.env_id}.zip"
                if not final.is_file():  # status.json is written last; without the model it was forged or edited
                    raise ValueError(f"--resume: {path / STATUS_FILE} says the run finished, but its final model "
                                     f"{final} is missing: the run folder is damaged. Restore the model, or remove "
                                     f"{STATUS_FILE} to continue the run from its last checkpoint")
                model = self.algo_class.load(final, device=self.args.device)
                return {"path": path, "algo": self.algo, "env_id": self.env_id, "status": "finished", "skipped": True,
                        "model": model}
            try:
                return self._train(path)
            except Exception as err:
                self._failed(path, err)
                raise

    def _failed(self, path: pathlib.Path, err: Exception) -> None:
        """A ``train`` that raised: remove its run folder if it holds nothing but what :meth:`save_config`
        and the start of training wrote, else mark it failed (``status.json``) so that ``enjoy``'s latest
        run skips it. A ``--resume`` leaves the folder as it is (a refused resume is the command's error,
        not the run's; the run stays ``interrupted`` and resumable).

        A folder with only its config would otherwise be the "latest run" that ``enjoy`` and
        ``record-video`` pick, and fail on.
        """
        if self.resuming:
            return
        own = {STATUS_FILE, ".train.lock", "games.csv", self.env_id}
        games = path / "games.csv"
        try:
            few_games = True
            if games.is_file():
                with open(games, "rb") as f:  # the JSON header and the column names: no game yet
                    few_games = sum(1 for _ in f) <= 2
            names = {p.name for p in path.iterdir()}
        except OSError:
            return
        if names <= own and few_games \
                and {p.name for p in (path / self.env_id).iterdir()} <= {"config.yml", "args.yml", "command.txt"}:
            shutil.rmtree(path, ignore_errors=True)
            print(f"train failed before writing a model or a game; removed its run folder {path}", flush=True)
            return
        with contextlib.suppress(OSError):
            _write_status(path, "failed", error=f"{type(err).__name__}: {err}")

    def _train(self, path: pathlib.Path) -> dict[str, Any]:
        args = self.args
        checkpoint = self._prepare_resume(path) if self.resuming else None
        _write_status(path, "running")
        first_size = self.size_curriculum[0][1] if self.size_curriculum else None
        env = self.create_env(self.n_envs, self.seed, size=first_size)
        if checkpoint is None:
            model = self.create_model(env)
            evaluate = self.evaluator(args.eval_episodes, args.n_eval_envs, seed=self.seed + 10_000)
            table_eval = self.evaluator(args.table_episodes, max(args.n_eval_envs, 50), seed=self.seed + 20_000)
        else:
            # Everything else first: resume() restores the random streams last, so nothing may draw from
            # them between it and learn.
            evaluate = self.evaluator(args.eval_episodes, args.n_eval_envs, seed=self.seed + 10_000)
            table_eval = self.evaluator(args.table_episodes, max(args.n_eval_envs, 50), seed=self.seed + 20_000)
            model = self.algo_class.resume(checkpoint[0], env, device=args.device)
            model.verbose = self.sb3_verbose()  # --verbose is the command line's, not the run's
        summary: dict[str, Any] = {"path": path, "algo": self.algo, "env_id": self.env_id,
                                   "resumed_from": checkpoint[0] if checkpoint else None}
        if args.table_episodes > 0 and checkpoint is None:
            summary["before"] = table_eval.full(model, args.table_episodes)
            print(self.format_tables(summary["before"], "before training"), flush=True)
        # Another game has no outcomes, wins or tags: its games.csv holds each team's return.
        csv_cb = GameCSVCallback(path / "games.csv", env_id=self.env_id,
                                 team_columns=TEAM_COLUMNS if self.game == DEFENCE_GAME else ("return",))
        callbacks: list[Any] = [csv_cb]
        stateful: dict[str, Any] = {"games_csv": csv_cb}
        eval_cb = None
        if args.eval_freq > 0:
            eval_cb = TeamEvalCallback(evaluate, args.eval_freq, log_path=path, best_model_save_path=path,
                                       verbose=int(args.verbose >= 2))
            callbacks.append(eval_cb)
            stateful["evaluations"] = eval_cb
        extra = hp.make_callbacks(self.hyperparams.get("callback"), args.allow_import)
        stateless = []
        for i, cb in enumerate(extra):  # a config callback with get/set_resume_state is saved with checkpoints
            if callable(getattr(cb, "get_resume_state", None)) and callable(getattr(cb, "set_resume_state", None)):
                stateful[f"callback_{i}"] = cb
            else:
                stateless.append(type(cb).__name__)
        checkpoint_cb = None
        save_freq, every_games = self.save_freq(), self.save_freq_games()
        if save_freq > 0 or every_games is not None:
            checkpoint_cb = ZooCheckpointCallback(max(save_freq // env.num_envs, 1), path, stateful,
                                                  run_state=lambda: {"total_timesteps": int(model._total_timesteps)},
                                                  every_games=every_games)
            callbacks.append(checkpoint_cb)
        callbacks += extra
        if args.verbose == 1 and not args.progress:  # after the evaluation: it shows the new evaluation
            callbacks.append(ProgressLineCallback(eval_cb))
        if checkpoint is not None and stateless:
            warnings.warn(f"--resume: the config's callbacks {stateless} have no get_resume_state / set_resume_state, "
                          "so they start afresh; the run is exact only if they keep no state (docs/checkpoints.md)",
                          UserWarning, stacklevel=2)
        if checkpoint is not None:
            state = checkpoint[1]
            where = str(zoo_state_path(checkpoint[0]))
            for name, cb in stateful.items():
                if name not in state["callbacks"]:
                    raise ValueError(f"{where} has no {name!r} state: the checkpoint is not of this run's flags")
                cb.set_resume_state(state["callbacks"][name], where)
            if checkpoint_cb is not None:
                checkpoint_cb.set_resume_state(state["checkpoint"], where)
            if eval_cb is not None:
                if eval_cb.history:
                    eval_cb.save_npz(path / "evaluations.npz")  # as it was at the checkpoint
                else:
                    with contextlib.suppress(FileNotFoundError):
                        (path / "evaluations.npz").unlink()
            n_timesteps, reset = state["run"]["total_timesteps"] - model.num_timesteps, False
        else:
            n_timesteps, reset = self.n_timesteps, not args.trained_agent
        start = time.perf_counter()
        log_interval = getattr(args, "log_interval", -1)
        extra_learn = {"log_interval": log_interval} if log_interval is not None and log_interval > 0 else {}
        if self.size_curriculum:
            learn_over_sizes(model, self.hyperparams["size_curriculum"], n_timesteps, callback=callbacks,
                             make_env=lambda b, r: self.create_env(self.n_envs, self.seed, size=(b, r)),
                             progress_bar=args.progress, **extra_learn)
        else:
            model.learn(n_timesteps, callback=callbacks, progress_bar=args.progress, reset_num_timesteps=reset,
                        **extra_learn)
        summary["train_seconds"] = time.perf_counter() - start
        if eval_cb is not None and (not eval_cb.history or eval_cb.history[-1][0] != model.num_timesteps):
            eval_cb.run_evaluation()  # the final model is evaluated too, and may be the best one
        model.save(path / self.env_id)
        vec_normalize = model.get_vec_normalize_env()
        if vec_normalize is not None:
            summary["vecnormalize"] = save_vec_normalize(vec_normalize, path / self.env_id / FINAL_VECNORMALIZE)
        if args.save_replay_buffer and hasattr(model, "save_replay_buffer"):
            model.save_replay_buffer(path / "replay_buffer")
        print(f"trained {self.algo_class.__name__} on {self.env_id} for {model.num_timesteps} timesteps in "
              f"{summary['train_seconds']:.0f} s; run folder {path}", flush=True)
        if args.table_episodes > 0:
            summary["after"] = table_eval.full(model, args.table_episodes)
            print(self.format_tables(summary["after"], "after training"), flush=True)
        if not args.no_plot:
            from sb3_marl_gnn.extras import MissingExtraError
            from sb3_marl_gnn.zoo.plots import plot_training_curves

            try:
                summary["plots"] = plot_training_curves([path], path / "curves", title=f"{self.algo} {self.env_id}")
            except MissingExtraError as err:  # the core install trains; only the figures need the zoo extra
                print(f"plots skipped: {err}", flush=True)
        _write_status(path, "finished", timesteps=int(model.num_timesteps))  # last: every file is there
        summary["status"] = "finished"
        summary["model"] = model
        return summary
