"""``tune``: Optuna search over an algorithm's hyperparameters (docs/zoo.md, "tune").

The objective is the mean win rate of the learning teams against the scripted opponent, evaluated
``--n-evaluations`` times during each trial (intermediate values for pruning). Storage defaults to a
SQLite file in the log folder; a ``postgresql://`` URL (driver: ``psycopg2-binary``) lets many machines
run the same command on one study. ``--max-total-trials`` holds across processes: a trial whose
study-wide number is at or past the limit is not run (it is recorded as FAIL with the user attribute
``over_limit``), and each process stops asking once the limit is reached.
"""

from __future__ import annotations

import argparse
import pathlib
import time
from typing import Any

import yaml

from . import hyperparams as hp
from .exp_manager import ExperimentManager


class _OverLimit(Exception):
    """A trial numbered past ``--max-total-trials`` (started by a race between processes)."""


def sample_maddpg(trial: Any, n_envs: int) -> dict[str, Any]:
    """MADDPG / MADDPGv2 search space (``batch_size`` in team transitions; ``n_steps``: n-step returns,
    3 steps learnt 3v3 in fewer games than 1, docs/learning.md finding 7)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256]),
        "buffer_size": trial.suggest_categorical("buffer_size", [10_000, 50_000, 100_000]),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02, 0.05]),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99]),
        "exploration_std": trial.suggest_categorical("exploration_std", [0.3, 0.5, 1.0]),
        "exploration_decay": trial.suggest_float("exploration_decay", 1e-5, 1e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [1, 3, 5]),
    }


def sample_mappo(trial: Any, n_envs: int) -> dict[str, Any]:
    """MAPPO search space (PPO's usual ranges). ``batch_size`` counts (step, copy) pairs, so it is
    sampled as a number of minibatches per rollout of ``n_steps * n_envs`` pairs."""
    n_steps = trial.suggest_categorical("n_steps", [32, 64, 128, 256])
    n_minibatches = trial.suggest_categorical("n_minibatches", [1, 2, 4])
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "n_steps": n_steps,
        "batch_size": max(n_steps * n_envs // n_minibatches, 2),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 15]),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.9, 0.95, 0.99]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 0.05, log=True),
    }


SAMPLERS = {"maddpg": sample_maddpg, "maddpgv2": sample_maddpg, "mappo": sample_mappo}


def _sampler(name: str, n_startup_trials: int, seed: int) -> Any:
    import optuna

    if name == "tpe":
        return optuna.samplers.TPESampler(n_startup_trials=n_startup_trials, seed=seed)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise ValueError(f"--sampler must be tpe or random, got {name!r}")


def _pruner(name: str, n_startup_trials: int, n_evaluations: int) -> Any:
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=n_evaluations // 3)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=1, reduction_factor=4, min_early_stopping_rate=0)
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"--pruner must be median, halving or none, got {name!r}")


def default_storage(log_folder: str | pathlib.Path, algo: str, env_id: str) -> str:
    """``sqlite:///<log-folder>/<algo>/<EnvId>_optuna.db`` (the folder is created)."""
    folder = pathlib.Path(log_folder).resolve() / algo
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{folder / f'{env_id}_optuna.db'}"


def storage_url(url: str) -> str:
    """``postgresql://...`` with the installed driver: SQLAlchemy 2.1 maps the bare scheme to psycopg 3,
    so the URL names ``psycopg2`` (``postgresql+psycopg2://``) when only ``psycopg2-binary`` is installed."""
    if url.startswith(("postgresql://", "postgres://")):
        import importlib.util

        if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is not None:
            return "postgresql+psycopg2://" + url.split("://", 1)[1]
    return url


def _finished(study: Any) -> int:
    import optuna

    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.RUNNING)
    return len(study.get_trials(deepcopy=False, states=states))


def _create_or_join(optuna: Any, attempts: int = 5, **kwargs: Any) -> Any:
    """``optuna.create_study(load_if_exists=True)``, retried: processes that start together on a new
    database race to create its tables and the study, and the loser sees an integrity error."""
    import sqlalchemy.exc

    for attempt in range(attempts - 1):
        try:
            return optuna.create_study(**kwargs)
        except (optuna.exceptions.DuplicatedStudyError, sqlalchemy.exc.SQLAlchemyError):
            time.sleep(0.5 + attempt)
    return optuna.create_study(**kwargs)


def tune(args: argparse.Namespace) -> dict[str, Any]:
    """Run ``--n-trials`` trials in this process on the study (created or joined).

    Returns:
        ``{"study": study, "trials": numbers run here, "best_yaml": path or None, "storage": url}``.
    """
    import optuna

    manager = ExperimentManager(args)
    if manager.algo not in SAMPLERS:
        raise ValueError(f"no search space for {manager.algo!r}; known: {sorted(SAMPLERS)}")
    storage = storage_url(args.storage) if args.storage else default_storage(args.log_folder, manager.algo,
                                                                              manager.env_id)
    study_name = args.study_name or f"{manager.algo}_{manager.env_id}"
    n_evaluations = max(int(args.n_evaluations), 1)
    study = _create_or_join(
        optuna, study_name=study_name, storage=storage, load_if_exists=True, direction="maximize",
        sampler=_sampler(args.sampler, args.n_startup_trials, manager.seed),
        pruner=_pruner(args.pruner, args.n_startup_trials, n_evaluations))
    valid = set(hp.constructor_keys(manager.algo_class))
    ran: list[int] = []
    max_total = args.max_total_trials

    def objective(trial: Any) -> float:
        if max_total is not None and trial.number >= max_total:
            trial.set_user_attr("over_limit", True)
            raise _OverLimit(f"trial {trial.number} is past --max-total-trials {max_total}")
        sampled = {k: v for k, v in SAMPLERS[manager.algo](trial, manager.n_envs).items() if k in valid}
        trial.set_user_attr("hyperparams", {k: hp.to_yaml_data(v) for k, v in sampled.items()})
        ran.append(trial.number)
        env = manager.create_env(manager.n_envs, manager.seed + trial.number)
        model = manager.create_model(env, extra=sampled)
        evaluate = manager.evaluator(args.eval_episodes, args.n_eval_envs, seed=manager.seed + 10_000)

        def report(score: float, step: int) -> bool:
            trial.report(score, step)
            return trial.should_prune()

        from .callbacks import TeamEvalCallback

        eval_freq = max(manager.n_timesteps // n_evaluations, 1)
        callback = TeamEvalCallback(evaluate, eval_freq, report=report)
        model.learn(manager.n_timesteps, callback=callback)
        if callback.pruned:
            raise optuna.TrialPruned()
        if not callback.history or callback.history[-1][0] != model.num_timesteps:
            callback.run_evaluation()
        return callback.last_score

    def stop_at_limit(study: Any, trial: Any) -> None:
        if max_total is not None and _finished(study) >= max_total:
            study.stop()

    n_trials = args.n_trials
    if max_total is not None:
        n_trials = min(n_trials, max(max_total - _finished(study), 0))
    if n_trials > 0:
        study.optimize(objective, n_trials=n_trials, n_jobs=args.n_jobs, callbacks=[stop_at_limit],
                       catch=(_OverLimit,), gc_after_trial=True)
    print(f"trials run by this process: {sorted(ran)}", flush=True)
    out = {"study": study, "trials": ran, "storage": storage, "best_yaml": None}
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if complete:
        best = study.best_trial
        block = {k: hp.to_yaml_data(v) for k, v in manager.hyperparams.items()}
        block.update(best.user_attrs.get("hyperparams", best.params))  # the constructor's values
        folder = pathlib.Path(args.log_folder) / manager.algo
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"best_{manager.env_id}.yml"
        header = (f"# best of {len(complete)} complete trials of study {study_name!r} "
                  f"({time.strftime('%Y-%m-%d %H:%M')}): win rate {best.value:.3f} against the scripted "
                  f"opponent after {manager.n_timesteps} timesteps (trial {best.number})\n")
        path.write_text(header + yaml.safe_dump({manager.env_id: block}, sort_keys=True), encoding="utf-8")
        out["best_yaml"] = path
        print(f"best trial {best.number}: score {best.value:.3f}, params {best.params}; YAML block in {path}")
    return out
