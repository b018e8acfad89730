"""``train``: one run of rl-zoo's layout, ``<log-folder>/<algo>/<EnvId>_<N>/`` (docs/zoo.md, "train").

The run folder holds ``<EnvId>.zip`` (the final model), ``best_model.zip``, ``evaluations.npz``,
``rl_model_<steps>_steps.zip`` checkpoints, ``games.csv`` (one row per finished game), ``curves.png``
/ ``.svg``, and ``<EnvId>/config.yml``, ``args.yml``, ``command.txt``. With the ``normalize`` key the
training env is wrapped in ``VecNormalize`` and its statistics are saved without pickle beside each
model: ``<EnvId>/vecnormalize.npz``, ``best_model_vecnormalize.npz``,
``rl_model_vecnormalize_<steps>_steps.npz`` (docs/zoo.md, "normalize").
"""

from __future__ import annotations

import argparse
import pathlib
import re
import shlex
import sys
import time
import warnings
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_normalize

from ..common.persistence import default_vec_normalize_path, load_vec_normalize, save_vec_normalize
from . import hyperparams as hp
from .callbacks import GameCSVCallback, SafeCheckpointCallback, TeamEvalCallback
from .evaluation import evaluate_vs_scripted, format_tables, sync_normalization
from .registry import get_algo_class, make_env, parse_env_id

#: Keys fixed by a model file; a continued run (``-i``) does not pass them to ``load``.
STRUCTURAL_KEYS = ("policy", "policy_kwargs", "learning_teams", "share_parameters")


def latest_run_id(folder: pathlib.Path, env_id: str) -> int:
    """The largest ``N`` of the ``<env_id>_<N>`` folders in ``folder`` (0 when there is none)."""
    best = 0
    if folder.is_dir():
        pattern = re.compile(rf"^{re.escape(env_id)}_(\d+)$")
        for path in folder.iterdir():
            match = pattern.match(path.name)
            if match and path.is_dir():
                best = max(best, int(match.group(1)))
    return best


def run_folder(log_folder: str | pathlib.Path, algo: str, env_id: str, exp_id: int = 0) -> pathlib.Path:
    """An existing run's folder; ``exp_id`` 0 means the latest.

    Raises:
        ValueError: if there is no such run.
    """
    base = pathlib.Path(log_folder) / algo
    if exp_id == 0:
        exp_id = latest_run_id(base, env_id)
    path = base / f"{env_id}_{exp_id}"
    if exp_id == 0 or not path.is_dir():
        raise ValueError(f"no run {env_id}_{exp_id or '<N>'} of {algo} in {base}; train one first "
                         f"(python -m sb3_marl_gnn.zoo train --algo {algo} --env {env_id} -f {log_folder})")
    return path


def vecnormalize_path(model_file: str | pathlib.Path, env_id: str) -> pathlib.Path:
    """The VecNormalize statistics file that goes with a run's model file.

    rl-zoo's place for the final model, ``<run>/<EnvId>.zip`` -> ``<run>/<EnvId>/vecnormalize.npz``
    (``.npz`` for rl-zoo's pickled ``.pkl``); any other file as
    :func:`~sb3_marl_gnn.common.persistence.default_vec_normalize_path`: ``best_model_vecnormalize.npz``,
    ``rl_model_vecnormalize_<steps>_steps.npz``.
    """
    path = pathlib.Path(model_file)
    if path.name == f"{env_id}.zip":
        return path.parent / env_id / "vecnormalize.npz"
    return default_vec_normalize_path(path)


def read_run_config(path: pathlib.Path, env_id: str) -> dict[str, Any]:
    """The hyperparameters a run was trained with (its ``<EnvId>/config.yml``), or ``{}``."""
    file = path / env_id / "config.yml"
    if not file.is_file():
        return {}
    with open(file, encoding="utf-8") as f:
        return yaml.safe_load(f) or {}


class ExperimentManager:
    """Reads the config, builds envs and the model, trains, evaluates and writes the run folder.

    Args:
        args: the parsed ``train`` (or ``tune``) arguments (see :mod:`sb3_marl_gnn.zoo.cli`).
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.algo = args.algo.lower()
        self.algo_class = get_algo_class(self.algo)
        self.env_id = args.env
        parse_env_id(self.env_id)
        self.seed = int(args.seed) if args.seed is not None and args.seed >= 0 else int(np.random.randint(2**31 - 1))
        path = hp.config_path(self.algo, args.conf_file)
        block = hp.block_for_env(hp.load_config_file(path), self.env_id, where=str(path))
        block.update(hp.parse_key_values(args.hyperparams, "-params/--hyperparams"))
        self.config_source = str(path)
        self.hyperparams = hp.prepare_block(block, self.algo_class, where=str(path))
        env_kwargs = dict(self.hyperparams.get("env_kwargs") or {})
        env_kwargs.update(hp.parse_key_values(args.env_kwargs, "--env-kwargs"))
        self.env_kwargs = env_kwargs
        self.n_envs = int(self.hyperparams.get("n_envs", 8))
        self.n_timesteps = int(args.n_timesteps) if args.n_timesteps and args.n_timesteps > 0 \
            else int(self.hyperparams.get("n_timesteps", 100_000))
        # VecNormalize arguments (None: off); the goal-conditioned game has Dict observations.
        self.normalize = hp.normalize_kwargs(self.hyperparams.get("normalize"), self.algo_class, self.hyperparams,
                                             dict_obs=bool(self.env_kwargs.get("goal_conditioned", False)))
        self.trained_stats = self._trained_agent_stats()
        self.save_path: pathlib.Path | None = None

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
    def create_env(self, n_envs: int, seed: int, eval_env: bool = False) -> Any:
        """The training env (with the ``vec_env_wrapper`` key applied) or an evaluation env.

        With ``normalize``, the training env is wrapped in ``VecNormalize`` after ``vec_env_wrapper`` (as
        rl-zoo), starting from the ``-i`` run's statistics when there is one; an evaluation env gets a
        frozen ``VecNormalize`` (``training=False``, ``norm_reward=False``) whose statistics
        :func:`~sb3_marl_gnn.zoo.evaluation.sync_normalization` copies from the training env.

        Args:
            n_envs: game copies.
            seed: seed of copy 0.
            eval_env: skip the wrappers (evaluation plays the raw game, normalised as in training).

        Returns:
            The VecEnv.

        Raises:
            ValueError: if ``vec_env_wrapper`` holds a ``VecNormalize`` (use ``normalize``), or the ``-i``
                run's statistics do not fit this env or this ``normalize``.
        """
        env = make_env(self.env_id, n_envs, seed=seed, **self.env_kwargs)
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
        common = dict(seed=self.seed, device=self.args.device, verbose=self.args.verbose,
                      tensorboard_log=self.args.tensorboard_log)
        if self.args.trained_agent:
            path = pathlib.Path(self.args.trained_agent)
            if not path.is_file():
                raise ValueError(f"-i/--trained-agent {str(path)!r} is not a file; give the .zip of a run")
            for key in STRUCTURAL_KEYS:
                kwargs.pop(key, None)
            model = self.algo_class.load(path, env=env, **common, **kwargs)
            buffer = path.parent / "replay_buffer.npz"  # written by --save-replay-buffer
            if hasattr(model, "load_replay_buffer") and buffer.is_file():
                model.load_replay_buffer(buffer)
            return model
        policy = kwargs.pop("policy", "GnnCriticPolicy")
        return self.algo_class(policy, env, **common, **kwargs)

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

    def make_run_folder(self) -> pathlib.Path:
        """Create ``<log-folder>/<algo>/<EnvId>_<N+1>/<EnvId>/`` and return the run folder."""
        base = pathlib.Path(self.args.log_folder) / self.algo
        exp_id = latest_run_id(base, self.env_id) + 1
        path = base / f"{self.env_id}_{exp_id}"
        (path / self.env_id).mkdir(parents=True, exist_ok=False)
        self.save_path = path
        return path

    def save_config(self, path: pathlib.Path) -> None:
        """``<EnvId>/config.yml`` (the hyperparameters used), ``args.yml`` and ``command.txt``."""
        config = {k: hp.to_yaml_data(v) for k, v in self.hyperparams.items()}
        config["env_kwargs"] = hp.to_yaml_data(self.env_kwargs)
        config["n_timesteps"] = self.n_timesteps
        config["n_envs"] = self.n_envs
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

    # ------------------------------------------------------------------ train
    def train(self) -> dict[str, Any]:
        """The ``train`` command; returns paths and the before/after evaluations."""
        args = self.args
        path = self.make_run_folder()
        self.save_config(path)
        env = self.create_env(self.n_envs, self.seed)
        model = self.create_model(env)
        evaluate = self.evaluator(args.eval_episodes, args.n_eval_envs, seed=self.seed + 10_000)
        table_eval = self.evaluator(args.table_episodes, max(args.n_eval_envs, 50), seed=self.seed + 20_000)
        summary: dict[str, Any] = {"path": path, "algo": self.algo, "env_id": self.env_id}
        if args.table_episodes > 0:
            summary["before"] = table_eval.full(model, args.table_episodes)
            print(format_tables(summary["before"], "before training"), flush=True)
        callbacks: list[Any] = [GameCSVCallback(path / "games.csv", env_id=self.env_id)]
        eval_cb = None
        if args.eval_freq > 0:
            eval_cb = TeamEvalCallback(evaluate, args.eval_freq, log_path=path, best_model_save_path=path,
                                       verbose=args.verbose)
            callbacks.append(eval_cb)
        if args.save_freq > 0:
            callbacks.append(SafeCheckpointCallback(max(args.save_freq // env.num_envs, 1), str(path), "rl_model",
                                                    save_replay_buffer=args.save_replay_buffer))
        callbacks += hp.make_callbacks(self.hyperparams.get("callback"), args.allow_import)
        start = time.perf_counter()
        model.learn(self.n_timesteps, callback=callbacks, progress_bar=args.progress,
                    reset_num_timesteps=not args.trained_agent)
        summary["train_seconds"] = time.perf_counter() - start
        if eval_cb is not None and (not eval_cb.history or eval_cb.history[-1][0] != model.num_timesteps):
            eval_cb.run_evaluation()  # the final model is evaluated too, and may be the best one
        model.save(path / self.env_id)
        vec_normalize = model.get_vec_normalize_env()
        if vec_normalize is not None:
            summary["vecnormalize"] = save_vec_normalize(vec_normalize, vecnormalize_path(path / f"{self.env_id}.zip",
                                                                                          self.env_id))
        if args.save_replay_buffer and hasattr(model, "save_replay_buffer"):
            model.save_replay_buffer(path / "replay_buffer")
        print(f"trained {self.algo_class.__name__} on {self.env_id} for {model.num_timesteps} timesteps in "
              f"{summary['train_seconds']:.0f} s; run folder {path}", flush=True)
        if args.table_episodes > 0:
            summary["after"] = table_eval.full(model, args.table_episodes)
            print(format_tables(summary["after"], "after training"), flush=True)
        if not args.no_plot:
            from .plots import plot_training_curves

            summary["plots"] = plot_training_curves([path], path / "curves", title=f"{self.algo} {self.env_id}")
        summary["model"] = model
        return summary
