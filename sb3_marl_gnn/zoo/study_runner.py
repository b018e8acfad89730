"""``zoo study``: every run of a study file as a ``zoo train`` run, on a local process pool or on Ray
(docs/study.md, "Running" and "Executors").

Each run (:class:`~sb3_marl_gnn.zoo.study.RunSpec`) is trained by the zoo's
:class:`~sb3_marl_gnn.zoo.exp_manager.ExperimentManager` from the ``train`` arguments of
:func:`train_argv` (its ``command.txt`` replays it), in its own log folder
``<log-folder>/studies/<name>/runs/<run_id>/``, with :class:`~sb3_marl_gnn.zoo.study_eval.StudyEvalCallback`
as the config's ``callback``. A run whose ``results.csv`` exists is finished and skipped; any other is
resumed from its last exact checkpoint when ``zoo train --resume`` is available, else retrained from
the start (same seeds, so the same numbers). The driver merges the runs' rows into
``<log-folder>/studies/<name>/results.csv``, sorted, so the file does not depend on the executor, the
number of jobs, or interruptions — except the ``cpu_seconds`` column, a measurement of the machine.

This module imports no torch at the top: pool workers set their thread count before torch loads.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import dataclasses
import fnmatch
import math
import multiprocessing
import os
import pathlib
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from .study import RunSpec, Study, expand, load_study, quick_study, write_inline_configs

EXECUTORS = ("local", "ray")
CALLBACK_PATH = "sb3_marl_gnn.zoo.study_eval.StudyEvalCallback"


def add_study_flags(p: argparse.ArgumentParser) -> None:
    """The ``study`` sub-command's flags."""
    p.add_argument("study_file", help="study file (zoo_configs/studies/*.yml)")
    p.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 instead of the file's (none: the file's)")
    p.add_argument("--setups", nargs="+", default=None, metavar="PATTERN",
                   help="only the set-ups whose names match one of these shell patterns, e.g. '1v1_*' "
                        "(none: all); results.csv and the report then cover those set-ups")
    p.add_argument("--jobs", type=int, default=None, help="runs at once (none: the machine's cores)")
    p.add_argument("--executor", default="local", choices=EXECUTORS, help="local process pool, or Ray tasks")
    p.add_argument("--address", default=None, help="Ray cluster address (none: start a local Ray instance)")
    p.add_argument("--max-retries", type=int, default=3, help="Ray: retries of a run whose worker died")
    p.add_argument("--quick", action="store_true", help="the study's quick version (tiny budgets: a smoke test)")
    p.add_argument("--dry-run", action="store_true", help="list the runs and their state; train nothing")
    p.add_argument("--no-report", action="store_true", help="do not write the report after the runs")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder; the study goes to <it>/studies/<name>")


# ---------------------------------------------------------------------------------------------- one run
def _literal(value: Any) -> str:
    """A value as a ``-params`` / ``--env-kwargs`` item's text (strings as they are: ``-params`` parses them)."""
    return value if isinstance(value, str) else repr(value)


def _resume_supported() -> bool:
    from .cli import build_parser

    _, unknown = build_parser().parse_known_args(["train", "--resume"])
    return not unknown


def train_argv(spec: RunSpec, n_timesteps: int | None = None, callback: Any = None,
               save_freq: int | None = None) -> list[str]:
    """The ``zoo train`` arguments of a run (without ``--resume``).

    Args:
        spec: the run.
        n_timesteps: the timestep bound (``-n``); None: the config's.
        callback: the block's ``callback`` value including the study's evaluation callback.
        save_freq: timesteps between exact checkpoints (None: none).
    """
    params = [f"{k}:{_literal(v)}" for k, v in spec.params.items()]
    if callback is not None:
        params.append(f"callback:{callback!r}")
    argv = ["train", "--algo", spec.algo, "--env", spec.env_id, "-f", spec.run_dir, "--seed", str(spec.seed),
            "-conf", spec.conf_file, "--eval-freq", "-1", "--table-episodes", "0", "--no-plot", "--verbose", "0",
            "--num-threads", "1"]
    if n_timesteps is not None:
        argv += ["-n", str(n_timesteps)]
    if save_freq is not None:
        argv += ["--save-freq", str(save_freq), "--save-replay-buffer"]
    if params:
        argv += ["-params", *params]
    if spec.env_kwargs:
        argv += ["--env-kwargs", *[f"{k}:{_literal(v)}" for k, v in spec.env_kwargs.items()]]
    return argv


def _parse(argv: list[str]) -> argparse.Namespace:
    from .cli import build_parser

    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    return args


def prepare(spec: RunSpec) -> tuple[list[str], Any]:
    """The full ``train`` arguments of a run and its checked ExperimentManager (nothing trained yet).

    The timestep bound ``-n`` is never reached: the study's callback stops training after ``games`` games.
    A copy finishes a game at least every ``max_cycles`` steps, so ``ceil(games / n_envs) + 1`` rounds of
    ``max_cycles`` VecEnv steps hold the budget.

    Raises:
        ValueError: for a bad config key (naming the closest), env field or value.
    """
    from .exp_manager import ExperimentManager
    from .registry import check_env_kwargs, parse_env_id

    base = ExperimentManager(_parse(train_argv(spec)))
    check_env_kwargs(base.env_kwargs)
    if base.normalize is not None:
        raise ValueError(f"{spec.run_id}: normalize is not supported by studies yet; remove it from the config")
    env = parse_env_id(spec.env_id)
    max_cycles = int(base.env_kwargs.get("max_cycles", 30))
    steps = (math.ceil(spec.games / base.n_envs) + 1) * max_cycles
    bound = steps * base.n_envs * (env.n_blue + env.n_red)
    protocol = spec.protocol
    mine = {CALLBACK_PATH: {"state_dir": spec.run_dir, "games": spec.games,
                            "n_evaluations": protocol.n_evaluations, "eval_games": protocol.eval_games,
                            "n_eval_envs": protocol.n_eval_envs, "eval_seed": protocol.eval_seed}}
    existing = base.hyperparams.get("callback")
    callback = ([] if existing is None else existing if isinstance(existing, list) else [existing]) + [mine]
    save_freq = max(bound // max(protocol.checkpoints, 1), 1) if _resume_supported() else None
    argv = train_argv(spec, n_timesteps=bound, callback=callback, save_freq=save_freq)
    return argv, ExperimentManager(_parse(argv))


@contextlib.contextmanager
def _run_lock(run_dir: pathlib.Path):  # noqa: ANN202 - a context manager
    """Hold ``<run_dir>/.lock`` (a worker left over from a killed driver finishes its run first)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / ".lock", "a+") as f:
        try:
            import fcntl

            fcntl.flock(f, fcntl.LOCK_EX)
        except ImportError:  # not POSIX: no lock
            pass
        yield


def _latest_zoo_run(spec: RunSpec) -> pathlib.Path | None:
    from .exp_manager import latest_run_id

    base = pathlib.Path(spec.run_dir) / spec.algo
    n = latest_run_id(base, spec.env_id)
    return base / f"{spec.env_id}_{n}" if n else None


def run_one(spec: RunSpec) -> list[list[Any]]:
    """Train and evaluate one run (or read a finished one's rows); the pool / Ray worker's job.

    Returns:
        The run's ``results.csv`` rows.
    """
    import torch

    from .study_eval import final_and_absolute, read_interim, read_results, result_rows, write_results

    torch.set_num_threads(1)
    run_dir = pathlib.Path(spec.run_dir)
    results = run_dir / "results.csv"
    with _run_lock(run_dir):
        if results.is_file():
            return read_results(results)
        (run_dir / ".worker_pid").write_text(f"{os.getpid()}\n", encoding="utf-8")
        with open(run_dir / "run.log", "a", encoding="utf-8") as log, contextlib.redirect_stdout(log), \
                contextlib.redirect_stderr(log):
            argv, manager = prepare(spec)
            previous = _latest_zoo_run(spec)
            if previous is not None and _resume_supported():
                # zoo train --resume: the last complete checkpoint, bit-for-bit (a finished run is only
                # loaded: the driver was killed during its final evaluations).
                argv = [*argv, "--resume"]
                from .exp_manager import ExperimentManager

                manager = ExperimentManager(_parse(argv))
            elif previous is not None:
                # No exact resume in this installation: the run starts again in a new zoo run folder (the
                # same seeds give the same numbers); the abandoned attempt's evaluations go.
                (run_dir / "interim.jsonl").unlink(missing_ok=True)
            print(f"zoo {' '.join(argv)}", flush=True)
            start = time.perf_counter()
            summary = manager.train()
            model = summary["model"]
            game_env = model.get_env() if model.get_env() is not None else manager.create_env(1, spec.seed)
            final, absolute = final_and_absolute(model, run_dir, spec.protocol, game_env=game_env)
            rows = result_rows(spec, read_interim(run_dir / "interim.jsonl"), final, absolute)
            print(f"{spec.run_id}: {time.perf_counter() - start:.0f} s, {len(rows)} rows", flush=True)
        write_results(results, rows)
        _prune_snapshots(run_dir)
        return rows


def _prune_snapshots(run_dir: pathlib.Path) -> None:
    """Keep only the snapshots of the teams' best interim policies once the run is finished (each is a
    whole model file; the absolute metric, already written, was their only use)."""
    from .study_eval import best_interim, read_interim

    records = read_interim(run_dir / "interim.jsonl")
    keep = {records[i]["snapshot"] for i in best_interim(records).values() if records[i]["snapshot"]}
    for path in (run_dir / "snapshots").glob("eval_*.zip"):
        if str(path.relative_to(run_dir)) not in keep:
            path.unlink()


# ---------------------------------------------------------------------------------------------- executors
def _init_worker() -> None:
    """Pool worker start: one torch thread, and die with the driver (Linux), so a killed driver leaves no
    run going on behind a restarted one."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass


class LocalExecutor:
    """A process pool (spawn) over the machine's cores; each run in a fresh process with one torch thread."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        # Spawned workers inherit the environment: OpenMP reads it before any code of ours runs.
        self._saved_env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        os.environ.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
        self.pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_init_worker, max_tasks_per_child=1)

    def submit(self, spec: RunSpec) -> Any:
        return self.pool.submit(run_one, spec)

    def wait(self, handles: list[Any], timeout: float) -> tuple[list[Any], int]:
        """``(finished handles, how many of the others are running)``."""
        done, rest = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        # A pool marks a call running once it is queued to a worker (one more than the workers may be).
        return list(done), min(sum(1 for h in rest if h.running()), self.jobs)

    def result(self, handle: Any) -> list[list[Any]]:
        return handle.result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _ray_run(spec_data: dict[str, Any]) -> list[list[Any]]:
    """A Ray task's body: the run from plain data (a retried task resumes from the run's checkpoint)."""
    from .study import Protocol

    spec = RunSpec(**{**spec_data, "protocol": Protocol(**spec_data["protocol"])})
    return run_one(spec)


class RayExecutor:
    """Each run a Ray task (``num_cpus=1``, a fresh worker process per run, ``max_retries`` on worker death);
    its rows come back as the task's return value.

    Args:
        address: an existing cluster (``ray start --head`` / ``--address``), or None for a local instance
            with ``jobs`` CPUs.
        jobs: CPUs of a local instance.
        max_retries: retries of a task whose worker died.

    Raises:
        ValueError: if ray is not installed (``pip install -e ".[distributed]"``).
    """

    name = "ray"

    def __init__(self, address: str | None, jobs: int, max_retries: int = 3) -> None:
        try:
            import ray
        except ImportError as err:
            raise ValueError('the ray executor needs ray: pip install "sb3_marl_gnn[distributed]" (in a checkout: '
                             'pip install -e ".[distributed]")') from err
        self.ray = ray
        env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=False, ignore_reinit_error=True)
        else:
            ray.init(num_cpus=jobs, include_dashboard=False, runtime_env=env, log_to_driver=False,
                     ignore_reinit_error=True)
        self.jobs = max(int(ray.cluster_resources().get("CPU", jobs)), 1)
        self.remote = ray.remote(num_cpus=1, max_calls=1, max_retries=max_retries)(_ray_run)

    def submit(self, spec: RunSpec) -> Any:
        return self.remote.remote(dataclasses.asdict(spec))

    def wait(self, handles: list[Any], timeout: float) -> tuple[list[Any], int]:
        done, rest = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return list(done), min(len(rest), self.jobs)

    def result(self, handle: Any) -> list[list[Any]]:
        return self.ray.get(handle)

    def close(self) -> None:
        self.ray.shutdown()


def make_executor(kind: str, jobs: int, address: str | None = None, max_retries: int = 3) -> Any:
    """A :class:`LocalExecutor` or :class:`RayExecutor`.

    Raises:
        ValueError: for an unknown kind.
    """
    if kind == "local":
        if address:
            raise ValueError("--address is for --executor ray")
        return LocalExecutor(jobs)
    if kind == "ray":
        return RayExecutor(address, jobs, max_retries)
    raise ValueError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")


# ---------------------------------------------------------------------------------------------- the driver
class Progress:
    """One line per change of (done, running, queued): runs done, running and queued, and the time left."""

    def __init__(self, name: str, total: int, jobs: int, stream: TextIO | None = None) -> None:
        self.name, self.total, self.jobs = name, total, jobs
        self.stream = stream if stream is not None else sys.stdout
        self.durations: list[float] = []
        self.last: tuple[int, int, int] | None = None
        self.start = time.perf_counter()

    def update(self, done: int, running: int, queued: int) -> None:
        state = (done, running, queued)
        if state == self.last:
            return
        self.last = state
        left = self.total - done
        if not left:
            eta = f"finished in {_duration(time.perf_counter() - self.start)}"
        elif self.durations:
            mean = sum(self.durations) / len(self.durations)
            eta = f"~{_duration(mean * math.ceil(left / max(self.jobs, 1)))} left"
        else:
            eta = "time left: after the first run"
        print(f"[study {self.name}] {done}/{self.total} runs done, {running} running, {queued} queued; {eta}",
              file=self.stream, flush=True)


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def study_dir(study: Study, log_folder: str | pathlib.Path) -> pathlib.Path:
    """``<log_folder>/studies/<name>``."""
    return pathlib.Path(log_folder) / "studies" / study.name


def merge(runs: list[RunSpec], rows_by_run: dict[str, list[list[Any]]], path: pathlib.Path) -> pathlib.Path:
    """Write the study's ``results.csv``: every run's rows, sorted (docs/study.md, "Results files")."""
    from .study_eval import sort_rows, write_results

    rows = [row for spec in runs for row in rows_by_run[spec.run_id]]
    return write_results(path, sort_rows(rows))


def run_study(study_file: str | pathlib.Path, log_folder: str | pathlib.Path = "logs", seeds: int | None = None,
              jobs: int | None = None, executor: str = "local", address: str | None = None, quick: bool = False,
              max_retries: int = 3, dry_run: bool = False, report: bool = True, stream: TextIO | None = None,
              on_submit: Callable[[RunSpec], None] | None = None,
              setups: list[str] | None = None) -> dict[str, Any]:
    """Run (or finish) every run of a study and merge their results (the ``study`` command).

    Args:
        study_file: the study file.
        log_folder: the ``-f`` folder.
        seeds: ``--seeds N``.
        jobs: runs at once (default: the machine's cores).
        executor: ``"local"`` or ``"ray"``.
        address: a Ray cluster's address.
        quick: the study's ``--quick`` version.
        max_retries: Ray retries of a run whose worker died.
        dry_run: list the runs; train nothing.
        report: write the report (``sb3_marl_gnn.zoo.study_report.write_report``) when it exists.
        stream: where the progress lines go (default stdout).
        on_submit: called with each run as it is handed to the executor (the tests kill workers with it).
        setups: ``--setups``: shell patterns (:func:`fnmatch.fnmatchcase`) of the set-ups to run; ``None``
            runs all. A part of a study is the same runs, in the same folders, as in the whole study.

    Returns:
        ``{"study_dir", "runs", "results", "report", "failed"}``.

    Raises:
        ValueError: for a bad study file, a bad config key in a run (before any run starts), or bad flags.
        RuntimeError: if some runs failed (the others' files are kept; run the command again to retry).
    """
    out = stream if stream is not None else sys.stdout
    study = load_study(study_file)
    if quick:
        study = quick_study(study)
    if jobs is not None and (isinstance(jobs, bool) or jobs < 1):
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    jobs = jobs or os.cpu_count() or 1
    write_inline_configs(study, log_folder)
    runs = select_setups(expand(study, log_folder, seeds=seeds), setups, study)
    folder = study_dir(study, log_folder).resolve()
    for spec in runs:
        prepare(spec)  # every run's config checked before anything trains
    finished = {s.run_id for s in runs if (pathlib.Path(s.run_dir) / "results.csv").is_file()}
    if dry_run:
        for spec in runs:
            state = "done" if spec.run_id in finished else \
                "interrupted" if _latest_zoo_run(spec) is not None else "queued"
            print(f"{spec.run_id}: {spec.algo} {spec.env_id}, {spec.games} games [{state}]", file=out)
        return {"study_dir": folder, "runs": runs, "results": None, "report": None, "failed": []}
    from .study_eval import read_results

    rows_by_run = {rid: read_results(pathlib.Path(s.run_dir) / "results.csv") for s in runs
                   for rid in [s.run_id] if rid in finished}
    pending = [s for s in runs if s.run_id not in finished]
    progress = Progress(study.name, len(runs), jobs, out)
    failed: list[tuple[str, str]] = []
    if pending:
        pool = make_executor(executor, jobs, address, max_retries)
        progress.jobs = pool.jobs
        try:
            handles = {}
            for spec in pending:
                handles[pool.submit(spec)] = (spec, time.perf_counter())
                if on_submit is not None:
                    on_submit(spec)
            progress.update(len(rows_by_run), 0, len(handles))
            while handles:
                done, running = pool.wait(list(handles), timeout=2.0)
                for handle in done:
                    spec, started = handles.pop(handle)
                    try:
                        rows_by_run[spec.run_id] = pool.result(handle)
                    except Exception as err:  # noqa: BLE001 - a failed run is reported, the others go on
                        failed.append((spec.run_id, f"{type(err).__name__}: {err}"))
                        print(f"[study {study.name}] run {spec.run_id} failed: {type(err).__name__}: {err}",
                              file=out, flush=True)
                        continue
                    progress.durations.append(time.perf_counter() - started)
                    # The rows came back as the task's value: the driver keeps the run's file too (Ray
                    # workers may write theirs on another machine).
                    from .study_eval import write_results

                    write_results(pathlib.Path(spec.run_dir) / "results.csv", rows_by_run[spec.run_id])
                n_done = len(rows_by_run) + len(failed)
                progress.update(n_done, running, len(handles) - running)
        finally:
            pool.close()
    progress.update(len(rows_by_run) + len(failed), 0, 0)
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(runs)} runs failed (their logs: <run>/run.log); run the "
                           "command again to retry them: " + "; ".join(f"{r}: {e}" for r, e in failed))
    results = merge(runs, rows_by_run, folder / "results.csv")
    print(f"[study {study.name}] wrote {results}", file=out, flush=True)
    report_out = None
    if report:
        report_out = _report(folder, out)
    return {"study_dir": folder, "runs": runs, "results": results, "report": report_out, "failed": failed}


def select_setups(runs: list[RunSpec], patterns: list[str] | None, study: Study) -> list[RunSpec]:
    """The runs of the set-ups matching one of ``patterns`` (``--setups``); all runs for ``None``.

    Raises:
        ValueError: if a pattern matches no set-up (naming the study's set-ups).
    """
    if patterns is None:
        return runs
    names = list(study.setups)
    for pattern in patterns:
        if not any(fnmatch.fnmatchcase(name, pattern) for name in names):
            raise ValueError(f"--setups {pattern!r} matches no set-up of {study.path}; its set-ups are: "
                             f"{', '.join(names)}")
    return [s for s in runs if any(fnmatch.fnmatchcase(s.setup, p) for p in patterns)]


def _report(folder: pathlib.Path, out: TextIO) -> Any:
    """Write the study's report (:func:`~sb3_marl_gnn.zoo.study_report.write_report`); without the report's
    optional dependencies (the ``zoo`` extra: rliable, matplotlib) say so and keep ``results.csv``."""
    try:
        from .study_report import write_report

        return write_report(folder)
    except ImportError as err:  # an optional dependency of the report (rliable, ...): results.csv stays
        print(f"[study] no report: {err} (install the report's dependencies, then run the command again)",
              file=out)
        return None


def study_command(args: argparse.Namespace) -> dict[str, Any]:
    """The ``study`` sub-command (``python -m sb3_marl_gnn.zoo study STUDY.yml ...``)."""
    return run_study(args.study_file, log_folder=args.log_folder, seeds=args.seeds, jobs=args.jobs,
                     executor=args.executor, address=args.address, quick=args.quick, max_retries=args.max_retries,
                     dry_run=args.dry_run, report=not args.no_report, setups=args.setups)
