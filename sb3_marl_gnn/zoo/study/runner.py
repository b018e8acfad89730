"""``zoo study``: every run of a study file as a ``zoo train`` run, on a local process pool or on Ray
(docs/study.md, "Running" and "Executors").

Each run (:class:`~sb3_marl_gnn.zoo.study.spec.RunSpec`) is trained by the zoo's
:class:`~sb3_marl_gnn.zoo.exp_manager.ExperimentManager` from the ``train`` arguments of
:func:`train_argv` (its ``command.txt`` replays it), in its own log folder
``<log-folder>/studies/<name>/runs/<run_id>/``, with :class:`~sb3_marl_gnn.zoo.study.evaluation.StudyEvalCallback`
as the config's ``callback``. A run whose ``results.csv`` exists is finished and skipped; any other is
resumed from its last exact checkpoint when ``zoo train --resume`` is available, else retrained from
the start (same seeds, so the same numbers). The driver merges the runs' rows into
``<log-folder>/studies/<name>/results.csv``, sorted, so the file does not depend on the executor, the
number of jobs, or interruptions — except the ``cpu_seconds`` column, a measurement of the machine.
With ``eval_sizes``, each run also writes ``transfer.csv`` (its policies at other team sizes), a finished run
without one is only evaluated, the driver plays the cross-play cells after the runs and merges the study's
``transfer.csv`` (docs/study.md, "Transfer across team sizes").

This module imports no torch at the top: pool workers set their thread count before torch loads.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fnmatch
import hashlib
import math
import multiprocessing
import os
import pathlib
import re
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from sb3_marl_gnn.checks import is_int
from sb3_marl_gnn.zoo.study.spec import (
    RunSpec,
    Study,
    expand,
    load_study,
    quick_study,
    scaled_budgets,
    write_budgets,
    write_inline_configs,
)

EXECUTORS = ("local", "ray")
CALLBACK_PATH = "sb3_marl_gnn.zoo.study.evaluation.StudyEvalCallback"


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
    p.add_argument("--max-retries", type=int, default=3,
                   help="restarts of a run whose worker died (killed, out of memory); each resumes from the run's "
                        "last checkpoint")
    p.add_argument("--quick", action="store_true", help="the study's quick version (tiny budgets: a smoke test)")
    p.add_argument("--dry-run", action="store_true",
                   help="run every check a real run makes before training, list the runs and their state; train "
                        "nothing")
    p.add_argument("--no-report", action="store_true", help="do not write the report after the runs")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="a folder of result bundles (<DIR>/<run_id>.json, one small JSON file per finished run): "
                        "runs with a valid bundle there are skipped, each run that finishes adds its own; commit or "
                        "copy it to carry a study across machines (docs/study.md, 'Several machines without Ray')")
    p.add_argument("--shard", default=None, metavar="K/N",
                   help="only the K-th of N disjoint parts of the study (1 <= K <= N; a run's part depends on its run "
                        "id only), so N machines split a study without a scheduler")
    p.add_argument("--report-only", action="store_true",
                   help="train nothing: merge the bundles of --results into results.csv and write the report from "
                        "them alone (no run folders needed)")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder; the study goes to <it>/studies/<name>")


# ---------------------------------------------------------------------------------------------- one run
def _literal(value: Any) -> str:
    """A value as a ``-params`` / ``--env-kwargs`` item's text (strings as they are: ``-params`` parses them)."""
    return value if isinstance(value, str) else repr(value)


def _resume_supported() -> bool:
    from sb3_marl_gnn.zoo.flags import train_parser

    _, unknown = train_parser().parse_known_args(["--resume"])
    return not unknown


def train_argv(spec: RunSpec, n_timesteps: int | None = None, callback: Any = None,
               save_freq: int | None = None, save_games: int | None = None) -> list[str]:
    """The ``zoo train`` arguments of a run (without ``--resume``).

    Args:
        spec: the run.
        n_timesteps: the timestep bound (``-n``); None: the config's.
        callback: the block's ``callback`` value including the study's evaluation callback.
        save_freq: timesteps between exact checkpoints (None: none).
        save_games: finished games between exact checkpoints (None: none; it replaces ``save_freq``).
    """
    params = [f"{k}:{_literal(v)}" for k, v in spec.params.items()]
    if callback is not None:
        params.append(f"callback:{callback!r}")
    argv = ["train", "--algo", spec.algo, "--env", spec.env_id, "-f", spec.run_dir, "--seed", str(spec.seed),
            "-conf", spec.conf_file, "--eval-freq", "-1", "--table-episodes", "0", "--no-plot", "--verbose", "0",
            "--num-threads", "1"]
    if n_timesteps is not None:
        argv += ["-n", str(n_timesteps)]
    if save_games is not None:
        argv += ["--save-freq-games", str(save_games), "--save-replay-buffer"]
    elif save_freq is not None:
        argv += ["--save-freq", str(save_freq), "--save-replay-buffer"]
    if params:
        argv += ["-params", *params]
    if spec.env_kwargs:
        argv += ["--env-kwargs", *[f"{k}:{_literal(v)}" for k, v in spec.env_kwargs.items()]]
    return argv


def _parse(argv: list[str]) -> argparse.Namespace:
    """``train`` arguments (``argv[0]`` is ``"train"``) as the command line would parse them."""
    from sb3_marl_gnn.zoo.flags import train_parser

    if argv[:1] != ["train"]:
        raise ValueError(f"a study run's arguments start with 'train', got {argv[:1]}")
    args = train_parser().parse_args(argv[1:])
    args.command = "train"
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
    from sb3_marl_gnn.zoo.exp_manager import ExperimentManager
    from sb3_marl_gnn.zoo.registry import check_env_kwargs, parse_env_id

    base = ExperimentManager(_parse(train_argv(spec)))
    check_env_kwargs(base.env_kwargs)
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
    # Checkpoints evenly over the games budget: the timestep bound is a worst case (every game lasting
    # max_cycles), and a cadence over it wrote the first checkpoint of a run whose games end early at
    # several times the intended point, or none (a killed run then started again from its first step).
    save_games = math.ceil(spec.games / max(protocol.checkpoints, 1)) if _resume_supported() else None
    argv = train_argv(spec, n_timesteps=bound, callback=callback, save_games=save_games)
    return argv, ExperimentManager(_parse(argv))


@contextlib.contextmanager
def _run_lock(run_dir: pathlib.Path):  # noqa: ANN202 - a context manager
    """Hold ``<run_dir>/.lock`` (a worker left over from a killed driver finishes its run first)."""
    from sb3_marl_gnn.common.io.locks import file_lock

    run_dir.mkdir(parents=True, exist_ok=True)
    with file_lock(run_dir / ".lock"):
        yield


def _latest_zoo_run(spec: RunSpec) -> pathlib.Path | None:
    from sb3_marl_gnn.zoo.exp_manager import latest_run_id

    base = pathlib.Path(spec.run_dir) / spec.algo
    n = latest_run_id(base, spec.env_id)
    return base / f"{spec.env_id}_{n}" if n else None


class RunFailed(RuntimeError):
    """A run that failed: its one-line cause (the traceback is in the run's ``run.log``)."""


def one_line(err: BaseException, limit: int = 300) -> str:
    """``Type: message`` of an exception on one line, at most ``limit`` characters (for the study's output)."""
    cause = getattr(err, "cause", None)  # Ray wraps the task's exception (RayTaskError.cause)
    if isinstance(cause, BaseException):
        err = cause
    text = str(err).strip().splitlines()
    line = text[0] if text else ""
    line = line if isinstance(err, RunFailed) else f"{type(err).__name__}: {line}" if line else type(err).__name__
    return line if len(line) <= limit else line[:limit - 3] + "..."


def finished_rows(spec: RunSpec, out: TextIO | None = None) -> list[list[Any]] | None:
    """The rows of a finished run, checked against their integrity record; ``None`` if the run has not
    finished, or its ``results.csv`` is damaged (it is then moved aside to ``results.csv.damaged`` and the run
    is redone from its files: docs/study.md, "Failures and damaged folders").

    Raises:
        ForeignResults: the run folder holds another run's results (refused, left as it is).
    """
    from sb3_marl_gnn.zoo.study.results import ForeignResults, read_results, record_path

    results = pathlib.Path(spec.run_dir) / "results.csv"
    if not results.is_file():
        return None
    try:
        return read_results(results, verify=True, spec=spec)
    except ForeignResults:
        raise
    except (ValueError, OSError) as err:
        # Kept, not deleted: the user's data; the run's own files (interim.jsonl, snapshots, the zoo run)
        # give the same rows again.
        for path in (results, record_path(results)):
            if path.is_file():
                os.replace(path, path.with_name(path.name + ".damaged"))
        message = f"{err}; moved aside to results.csv.damaged, the run is redone from its files"
        with open(pathlib.Path(spec.run_dir) / "run.log", "a", encoding="utf-8") as log:
            print(message, file=log)
        if out is not None:
            print(f"[study] run {spec.run_id}: {message}", file=out, flush=True)
        return None


def finished_transfer(spec: RunSpec, out: TextIO | None = None) -> list[list[Any]] | None:
    """The rows of a run's ``transfer.csv``, checked against its record; ``None`` if there is none yet, it is
    damaged (moved aside to ``transfer.csv.damaged``), or it was made for other evaluation sizes (stale: the
    run is evaluated again from its files). Runs without ``eval_sizes`` have none (``None``)."""
    from sb3_marl_gnn.zoo.study.results import DamagedResults, ForeignResults
    from sb3_marl_gnn.zoo.study.transfer import FILE_NAME, read_transfer

    path = pathlib.Path(spec.run_dir) / FILE_NAME
    if not spec.eval_sizes or not path.is_file():
        return None
    try:
        return read_transfer(path, verify=True, spec=spec)
    except ForeignResults:
        message = "transfer.csv was made for other evaluation sizes; the run's policies are evaluated again"
        aside = None
    except (DamagedResults, ValueError, OSError) as err:
        message = f"{err}; moved aside to transfer.csv.damaged, the run's policies are evaluated again"
        aside = ".damaged"
    if aside is not None:
        from sb3_marl_gnn.zoo.study.results import record_path

        for file in (path, record_path(path)):
            if file.is_file():
                os.replace(file, file.with_name(file.name + aside))
    with contextlib.suppress(OSError), open(pathlib.Path(spec.run_dir) / "run.log", "a", encoding="utf-8") as log:
        print(message, file=log)
    if out is not None:
        print(f"[study] run {spec.run_id}: {message}", file=out, flush=True)
    return None


def run_one(spec: RunSpec) -> list[list[Any]]:
    """Train and evaluate one run (or read a finished one's rows); the pool / Ray worker's job. With
    ``eval_sizes``, also its transfer evaluation (``transfer.csv``), for a finished run without one from its
    final model and best snapshots.

    Returns:
        The run's ``results.csv`` rows.

    Raises:
        RunFailed: anything that stopped the run, as one line (the traceback goes to ``<run>/run.log``).
    """
    run_dir = pathlib.Path(spec.run_dir)
    try:
        return _run_one(spec, run_dir)
    except RunFailed:
        raise
    except Exception as err:
        import traceback

        with contextlib.suppress(OSError), open(run_dir / "run.log", "a", encoding="utf-8") as log:
            traceback.print_exc(file=log)
        raise RunFailed(one_line(err)) from None


def _run_one(spec: RunSpec, run_dir: pathlib.Path) -> list[list[Any]]:
    import torch

    from sb3_marl_gnn.zoo.study.results import write_results

    torch.set_num_threads(1)
    results = run_dir / "results.csv"
    with _run_lock(run_dir):
        rows = finished_rows(spec)
        transfer = bool(spec.eval_sizes) and finished_transfer(spec) is None
        if rows is not None and not transfer:
            run_bundle(spec, rows, finished_transfer(spec))  # a run finished before bundles existed gains one
            return rows
        (run_dir / ".worker_pid").write_text(f"{os.getpid()}\n", encoding="utf-8")
        model = game_env = None
        with _run_log(run_dir):
            argv, manager = prepare(spec)
            if rows is None:
                rows, model, game_env = _train_and_evaluate(spec, run_dir, argv, manager)
                fresh = True
            else:
                fresh = False
        if fresh:
            write_results(results, rows, spec)
            _prune_snapshots(run_dir)
        if transfer:
            _transfer(spec, run_dir, manager, model, game_env)
        run_bundle(spec, rows, finished_transfer(spec))
        return rows


def run_bundle(spec: RunSpec, rows: list[list[Any]], transfer: list[list[Any]] | None = None) -> dict[str, Any]:
    """The finished run's result bundle (:mod:`~sb3_marl_gnn.zoo.study.bundles`), kept in its run folder as
    ``bundle.json``: the one there when it holds these rows, else made from the run folder (its
    ``interim.jsonl``, the zoo run's ``config.yml``) and written there.

    Args:
        spec: the run.
        rows: its ``results.csv`` rows.
        transfer: its ``transfer.csv`` rows (with ``eval_sizes``), or None.
    """
    from sb3_marl_gnn.version import __version__
    from sb3_marl_gnn.zoo.study import bundles
    from sb3_marl_gnn.zoo.study.evaluation import read_interim
    from sb3_marl_gnn.zoo.study.transfer import sort_transfer_rows

    run_dir = pathlib.Path(spec.run_dir)
    path = run_dir / bundles.RUN_FILE
    want = sort_transfer_rows(transfer) if transfer is not None and spec.eval_sizes else None
    with contextlib.suppress(ValueError, OSError):
        kept = bundles.check_bundle(bundles.read_bundle(path), path, spec)
        if kept.rows == rows and kept.transfer == want:
            return kept.data
    config: dict[str, Any] = {}
    zoo_run = _latest_zoo_run(spec)
    if zoo_run is not None:
        from sb3_marl_gnn.zoo.exp_manager import read_run_config

        config = read_run_config(zoo_run, spec.env_id)
    data = bundles.make_bundle(spec, rows, read_interim(run_dir / "interim.jsonl"), config, __version__, want)
    bundles.write_bundle(path, data)
    return data


@contextlib.contextmanager
def _run_log(run_dir: pathlib.Path):  # noqa: ANN202 - a context manager
    """stdout and stderr appended to the run's ``run.log``."""
    with open(run_dir / "run.log", "a", encoding="utf-8") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        yield


def final_model(spec: RunSpec, manager: Any) -> Any:
    """A finished run's final model (``<zoo run>/<EnvId>.zip``), loaded without env.

    Raises:
        ValueError: if the run has no zoo run folder or no final model.
    """
    run = _latest_zoo_run(spec)
    path = run / f"{spec.env_id}.zip" if run is not None else None
    if path is None or not path.is_file():
        raise ValueError(f"run {spec.run_id}: its final model {path or spec.run_dir} is missing, so its policies "
                         "cannot be evaluated again; remove its results.csv to train the run again")
    return manager.algo_class.load(path, device="cpu")


def _transfer(spec: RunSpec, run_dir: pathlib.Path, manager: Any, model: Any, game_env: Any) -> None:
    """The run's transfer evaluation, written to ``transfer.csv`` with its record (docs/study.md, "Transfer
    across team sizes"); ``model`` None: a finished run, whose final model is loaded."""
    from sb3_marl_gnn.zoo.study.evaluation import transfer_evaluation, untrained_model
    from sb3_marl_gnn.zoo.study.transfer import FILE_NAME, write_transfer

    start = time.perf_counter()
    with _run_log(run_dir):
        if model is None:
            model, game_env = final_model(spec, manager), manager.create_env(1, spec.seed)
        rows = transfer_evaluation(spec, model, untrained_model(manager), run_dir, game_env)
        print(f"{spec.run_id}: transfer evaluation at {', '.join(spec.eval_sizes)}: "
              f"{time.perf_counter() - start:.0f} s, {len(rows)} rows", flush=True)
    write_transfer(run_dir / FILE_NAME, rows, spec)


def _train_and_evaluate(spec: RunSpec, run_dir: pathlib.Path, argv: list[str], manager: Any,
                        ) -> tuple[list[list[Any]], Any, Any]:
    """Train the run (or resume it), then its final and absolute evaluations: ``(rows, model, game env)``."""
    from sb3_marl_gnn.zoo.study.evaluation import final_and_absolute, read_interim, result_rows

    previous = _latest_zoo_run(spec)
    if previous is not None and _resume_supported():
        # zoo train --resume: the last complete checkpoint, bit-for-bit (a finished run is only
        # loaded: the driver was killed during its final evaluations).
        argv = [*argv, "--resume"]
        from sb3_marl_gnn.zoo.exp_manager import ExperimentManager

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
    return rows, model, game_env


def _prune_snapshots(run_dir: pathlib.Path) -> None:
    """Keep only the snapshots of the teams' best interim policies once the run is finished (each is a
    whole model file; the absolute metric, already written, was their only use)."""
    from sb3_marl_gnn.zoo.study.evaluation import best_interim, read_interim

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


class _LocalRun:
    """One run handed to :class:`LocalExecutor`: its process (while it runs) and its outcome."""

    def __init__(self, spec: RunSpec) -> None:
        self.spec = spec
        self.process: Any = None
        self.conn: Any = None
        self.attempts = 0
        self.outcome: tuple[str, str | None] | None = None  # ("ok", None) or ("error", cause)


def _local_worker(spec: RunSpec, conn: Any) -> None:
    """A local worker process: one run, then its outcome (one short message) on ``conn``."""
    _init_worker()
    try:
        run_one(spec)
        message: tuple[str, str | None] = ("ok", None)
    except BaseException as err:  # noqa: BLE001 - every failure goes back to the driver as one line
        message = ("error", one_line(err))
    conn.send(message)
    conn.close()


class LocalExecutor:
    """Runs on this machine, each in a fresh (spawned) process with one torch thread, ``jobs`` at a time.

    A worker that dies (killed, out of memory) costs only its own run, which is started again up to
    ``max_retries`` times and resumes from its last exact checkpoint, as Ray retries a task; a run that
    raises is not retried (it would fail again), its cause comes back as one line.

    Args:
        jobs: runs at once.
        max_retries: restarts of a run whose worker died.
        stream: where the restarts are reported (default stdout).
    """

    name = "local"

    def __init__(self, jobs: int, max_retries: int = 3, stream: TextIO | None = None) -> None:
        self.jobs = jobs
        self.max_retries = max_retries
        self.stream = stream if stream is not None else sys.stdout
        self.context = multiprocessing.get_context("spawn")
        self.queued: list[_LocalRun] = []
        self.running: list[_LocalRun] = []
        # Spawned workers inherit the environment: OpenMP reads it before any code of ours runs.
        self._saved_env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        os.environ.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})

    def submit(self, spec: RunSpec) -> _LocalRun:
        handle = _LocalRun(spec)
        self.queued.append(handle)
        self._fill()
        return handle

    def _fill(self) -> None:
        while self.queued and len(self.running) < self.jobs:
            handle = self.queued.pop(0)
            receive, send = self.context.Pipe(duplex=False)
            handle.process = self.context.Process(target=_local_worker, args=(handle.spec, send),
                                                  name=f"study-run-{handle.spec.run_id}")
            handle.process.start()
            send.close()  # the child's end: the driver's copy closed, so a dead child reads as EOF
            handle.conn = receive
            handle.attempts += 1
            self.running.append(handle)

    def _collect(self, handle: _LocalRun) -> None:
        """The run's process has ended or spoken: its outcome, or a restart when it died without one."""
        message = None
        with contextlib.suppress(EOFError, OSError):
            if handle.conn.poll():
                message = handle.conn.recv()
        handle.process.join()
        handle.conn.close()
        self.running.remove(handle)
        if message is not None:
            handle.outcome = message
            return
        code = handle.process.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exited with status {code}"
        if handle.attempts <= self.max_retries:
            print(f"[study] run {handle.spec.run_id}: its worker died ({how}); starting it again from its last "
                  f"checkpoint (attempt {handle.attempts + 1} of {self.max_retries + 1})", file=self.stream,
                  flush=True)
            self.queued.insert(0, handle)
        else:
            handle.outcome = ("error", f"its worker died ({how}) {handle.attempts} times (--max-retries "
                                       f"{self.max_retries})")

    def wait(self, handles: list[_LocalRun], timeout: float) -> tuple[list[_LocalRun], int]:
        """``(finished handles, how many of the others are running)``."""
        from multiprocessing.connection import wait

        self._fill()
        if not any(h.outcome is not None for h in handles) and self.running:
            ready = set(wait([h.process.sentinel for h in self.running] + [h.conn for h in self.running],
                             timeout=timeout))
            for handle in list(self.running):
                if handle.process.sentinel in ready or handle.conn in ready:
                    self._collect(handle)
            self._fill()
        done = [h for h in handles if h.outcome is not None]
        return done, len(self.running)

    def result(self, handle: _LocalRun) -> list[list[Any]]:
        from sb3_marl_gnn.zoo.study.results import read_results

        status, cause = handle.outcome or ("error", "not finished")
        if status != "ok":
            raise RunFailed(cause)
        return read_results(pathlib.Path(handle.spec.run_dir) / "results.csv", verify=True, spec=handle.spec)

    def transfer_result(self, handle: _LocalRun) -> list[list[Any]]:
        """The finished run's ``transfer.csv`` rows (its worker wrote them on this machine)."""
        from sb3_marl_gnn.zoo.study.transfer import FILE_NAME, read_transfer

        return read_transfer(pathlib.Path(handle.spec.run_dir) / FILE_NAME, verify=True, spec=handle.spec)

    def close(self) -> None:
        """Stop what still runs (an interrupted driver: the runs resume from their checkpoints next time)."""
        self.queued.clear()
        for handle in self.running:
            handle.process.terminate()
        for handle in self.running:
            handle.process.join()
        self.running.clear()
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _ray_run(spec_data: dict[str, Any]) -> dict[str, Any]:
    """A Ray task's body: the run from plain data (a retried task resumes from the run's checkpoint).

    Returns:
        ``{"rows": results.csv rows, "transfer": transfer.csv rows or None, "bundle": the run's bundle's
        bytes}``: all travel back as the task's value (the worker's disk may be another machine's).
    """
    from sb3_marl_gnn.zoo.study.spec import Protocol
    from sb3_marl_gnn.zoo.study.transfer import FILE_NAME, read_transfer

    spec = RunSpec(**{**spec_data, "protocol": Protocol(**spec_data["protocol"]),
                      "eval_sizes": tuple(spec_data.get("eval_sizes", ()))})
    from sb3_marl_gnn.zoo.study.bundles import RUN_FILE

    rows = run_one(spec)
    transfer = read_transfer(pathlib.Path(spec.run_dir) / FILE_NAME, verify=True, spec=spec) if spec.eval_sizes \
        else None
    bundle = (pathlib.Path(spec.run_dir) / RUN_FILE).read_bytes()
    return {"rows": rows, "transfer": transfer, "bundle": bundle}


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
        return self.ray.get(handle)["rows"]

    def transfer_result(self, handle: Any) -> list[list[Any]]:
        return self.ray.get(handle)["transfer"]

    def bundle_result(self, handle: Any) -> bytes | None:
        """The run's bundle as its worker made it (its run folder may be on another machine)."""
        return self.ray.get(handle).get("bundle")

    def close(self) -> None:
        self.ray.shutdown()


def make_executor(kind: str, jobs: int, address: str | None = None, max_retries: int = 3,
                  stream: TextIO | None = None) -> Any:
    """A :class:`LocalExecutor` or :class:`RayExecutor`.

    Raises:
        ValueError: for an unknown kind.
    """
    if kind == "local":
        if address:
            raise ValueError("--address is for --executor ray")
        return LocalExecutor(jobs, max_retries, stream)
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
    from sb3_marl_gnn.zoo.study.results import sort_rows, write_results

    rows = [row for spec in runs for row in rows_by_run[spec.run_id]]
    return write_results(path, sort_rows(rows))  # with its integrity record (no spec: the study's file)


class StudyRunsFailed(RuntimeError):
    """Some runs of a study failed; the others finished, and their results and report were written.

    Attributes:
        result: :func:`run_study`'s result dict (``failed``: ``[(run_id, cause), ...]``).
    """

    #: The exit status of ``zoo study`` when runs failed (2: the study could not start; docs/study.md).
    EXIT_STATUS = 3

    def __init__(self, message: str, result: dict[str, Any]) -> None:
        super().__init__(message)
        self.result = result


#: ``--shard K/N``.
SHARD_PATTERN = re.compile(r"^\s*([0-9]{1,6})\s*/\s*([0-9]{1,6})\s*$")


def parse_shard(value: str | tuple[int, int] | None) -> tuple[int, int] | None:
    """``(K, N)`` of ``--shard K/N`` (None: the whole study).

    Raises:
        ValueError: for anything but ``K/N`` with 1 <= K <= N, saying what to write.
    """
    if value is None:
        return None
    if isinstance(value, tuple) and len(value) == 2 and all(is_int(v) for v in value):
        k, n = value
    else:
        match = SHARD_PATTERN.match(value) if isinstance(value, str) else None
        if match is None:
            raise ValueError(f"--shard must be K/N, the K-th of N parts (e.g. 1/2 and 2/2 on two machines), got "
                             f"{value!r}")
        k, n = int(match.group(1)), int(match.group(2))
    if not 1 <= k <= n:
        raise ValueError(f"--shard {k}/{n}: K must be between 1 and N (the parts are 1/{max(n, 1)} .. "
                         f"{max(n, 1)}/{max(n, 1)}), got K={k}, N={n}")
    return k, n


def shard_of(run_id: str, n: int) -> int:
    """The part (1..n) of a study that a run belongs to: a SHA-256 of its run id mod ``n``, so it depends on the run
    id only (not on the other runs, the machine or Python's randomised ``hash``)."""
    digest = hashlib.sha256(run_id.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") % n + 1


def select_shard(runs: list[RunSpec], shard: tuple[int, int] | None) -> list[RunSpec]:
    """The runs of ``--shard K/N`` (:func:`shard_of`), in the study's order; all runs for None."""
    if shard is None:
        return runs
    k, n = shard
    return [s for s in runs if shard_of(s.run_id, n) == k]


def check_flags(log_folder: str | pathlib.Path, jobs: int | None, max_retries: int, seeds: int | None,
                results_dir: str | pathlib.Path | None = None, report_only: bool = False) -> None:
    """The study command's flags, before anything is read or written.

    Raises:
        ValueError: for ``--jobs`` < 1, ``--max-retries`` < 0, a ``-f`` that exists and is not a folder, a
            ``--results`` that is a file, or ``--report-only`` without ``--results``.
    """
    if results_dir is not None and pathlib.Path(results_dir).exists() and not pathlib.Path(results_dir).is_dir():
        raise ValueError(f"--results {str(results_dir)!r} is a file, not a folder; give the folder of result "
                         "bundles (<DIR>/<run_id>.json)")
    if report_only and results_dir is None:
        raise ValueError("--report-only builds the report from result bundles: give their folder with --results DIR")
    if jobs is not None and (not is_int(jobs) or jobs < 1):
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if not is_int(max_retries) or max_retries < 0:
        raise ValueError(f"--max-retries must be an int >= 0 (restarts of a run whose worker died), got {max_retries}")
    if seeds is not None and (isinstance(seeds, bool) or seeds < 1):
        raise ValueError(f"--seeds must be >= 1 (seeds 0..N-1), got {seeds}")
    folder = pathlib.Path(log_folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"-f/--log-folder {str(folder)!r} is a file, not a folder; give the folder the study "
                         "writes under (<it>/studies/<name>)")


def _conf_is_the_studys(spec: RunSpec) -> bool:
    """Whether the run's config file was written from the study file's ``block`` (else it is a config file)."""
    # run_dir is <study dir>/runs/<setup>/<critic>/<variant>/seed_<n>; a block's config <study dir>/configs/.
    return pathlib.Path(spec.conf_file).parent == pathlib.Path(spec.run_dir).parents[4] / "configs"


def preflight(runs: list[RunSpec], out: TextIO) -> None:
    """Every check a run makes before it trains, for every run (``--dry-run`` too), so that a long study does
    not fail at its 40th run on a typo: the config and overrides (:func:`prepare`), the callback and wrapper
    classes, the game, the model with its opponent, and the callbacks.
    Runs that differ only in their seed are checked once. A config file's callback or wrapper argument that
    names where a run writes is kept, with a warning (a study file's own are refused when it is read).

    Raises:
        ValueError: the first problem, naming the run.
    """
    from sb3_marl_gnn.zoo import hyperparams as hp
    from sb3_marl_gnn.zoo.study.spec import PATH_KEYS

    seen: set[str] = set()
    warned: set[str] = set()
    for spec in runs:
        key = repr(dataclasses.replace(spec, seed=0, run_id="", run_dir=""))
        if key in seen:
            continue
        seen.add(key)
        try:
            _, manager = prepare(spec)
            for what in ("callback", "vec_env_wrapper"):
                for path, kwargs in hp._object_specs(manager.hyperparams.get(what), what, manager.config_source):
                    hp.resolve_object_class(path, what, False, manager.config_source)
                    named = sorted(k for k in (kwargs or {}) if k in PATH_KEYS or k.endswith(("_path", "_dir")))
                    if named and path != CALLBACK_PATH and manager.config_source not in warned \
                            and not _conf_is_the_studys(spec):
                        warned.add(manager.config_source)
                        print(f"[study] warning: {manager.config_source}: {what} {path} sets {', '.join(named)}, "
                              "so those files are written where it says, not in each run's folder", file=out)
            env = manager.create_env(manager.n_envs, spec.seed)
            try:
                manager.create_model(env)
                hp.make_callbacks(manager.hyperparams.get("callback"), False, manager.config_source)
            finally:
                env.close()
        except (ValueError, TypeError, MemoryError, OSError) as err:
            raise ValueError(f"run {spec.run_id}: {one_line(err)}") from err


def _state(spec: RunSpec, bundled: dict[str, Any] | None = None) -> str:
    """A run's state for ``--dry-run`` (``bundled``: the runs' valid bundles of ``--results``)."""
    from sb3_marl_gnn.zoo.study.results import ForeignResults, read_results

    bundle = (bundled or {}).get(spec.run_id)
    if bundle is not None:
        pending = spec.eval_sizes and bundle.transfer is None
        return f"done (bundle {bundle.path}){'; its evaluation at other sizes is pending' if pending else ''}"
    results = pathlib.Path(spec.run_dir) / "results.csv"
    if results.is_file():
        try:
            read_results(results, verify=True, spec=spec)
            if spec.eval_sizes and not _transfer_done(spec):
                return "done; its evaluation at other sizes is pending"
            return "done"
        except ForeignResults as err:
            return f"refused: {err}"
        except (ValueError, OSError) as err:
            return f"damaged, will be redone: {err}"
    return "interrupted" if _latest_zoo_run(spec) is not None else "queued"


def _transfer_done(spec: RunSpec) -> bool:
    """Whether the run's ``transfer.csv`` matches its record and sizes (nothing moved: ``--dry-run``)."""
    from sb3_marl_gnn.zoo.study.transfer import FILE_NAME, read_transfer

    try:
        read_transfer(pathlib.Path(spec.run_dir) / FILE_NAME, verify=True, spec=spec)
    except (ValueError, OSError):
        return False
    return True


def run_study(study_file: str | pathlib.Path, log_folder: str | pathlib.Path = "logs", seeds: int | None = None,
              jobs: int | None = None, executor: str = "local", address: str | None = None, quick: bool = False,
              max_retries: int = 3, dry_run: bool = False, report: bool = True, stream: TextIO | None = None,
              on_submit: Callable[[RunSpec], None] | None = None,
              setups: list[str] | None = None, results_dir: str | pathlib.Path | None = None,
              shard: str | tuple[int, int] | None = None, report_only: bool = False) -> dict[str, Any]:
    """Run (or finish) every run of a study and merge their results (the ``study`` command).

    Args:
        study_file: the study file.
        log_folder: the ``-f`` folder.
        seeds: ``--seeds N``.
        jobs: runs at once (default: the machine's cores).
        executor: ``"local"`` or ``"ray"``.
        address: a Ray cluster's address.
        quick: the study's ``--quick`` version.
        max_retries: restarts of a run whose worker died (both executors).
        dry_run: run every check, list the runs and their state; train nothing.
        report: write the report (``sb3_marl_gnn.zoo.study.report.write_report``) when it exists.
        stream: where the progress lines go (default stdout).
        on_submit: called with each run as it is handed to the executor (the tests kill workers with it).
        setups: ``--setups``: shell patterns (:func:`fnmatch.fnmatchcase`) of the set-ups to run; ``None``
            runs all. A part of a study is the same runs, in the same folders, as in the whole study.
        results_dir: ``--results``: the folder of result bundles (:mod:`~sb3_marl_gnn.zoo.study.bundles`); runs
            with a valid bundle there are done, each run that finishes adds its bundle.
        shard: ``--shard``: ``"K/N"`` or ``(K, N)``, the K-th of N disjoint parts (:func:`shard_of`), after
            ``setups``.
        report_only: train nothing; merge the bundles of ``results_dir`` and write the report from them.

    Returns:
        ``{"study_dir", "runs", "results", "report", "failed"}``.

    Raises:
        ValueError: for a bad study file or flags, a run that would fail before training (every run is
            checked before any starts), a run folder that holds another run's results, or a refused bundle
            (damaged, foreign or duplicated: :func:`~sb3_marl_gnn.zoo.study.bundles.scan_bundles`); nothing
            trained.
        StudyRunsFailed: if some runs failed: each was reported in one line as it failed, the others
            finished, and the results and report of those were written (run the command again to retry).
    """
    from sb3_marl_gnn.zoo.study.results import ForeignResults, write_results

    out = stream if stream is not None else sys.stdout
    check_flags(log_folder, jobs, max_retries, seeds, results_dir, report_only)
    shard = parse_shard(shard)
    study = load_study(study_file)
    if quick:
        study = quick_study(study)
    jobs = jobs or os.cpu_count() or 1
    every_run = expand(study, log_folder, seeds=seeds)  # paths proven inside -f
    runs = select_shard(select_setups(every_run, setups, study), shard)
    folder = study_dir(study, log_folder).resolve()
    # Every bundle is checked against the whole study (another shard's or set-up's bundle is the study's too).
    bundled = read_bundles(results_dir, every_run, study.name) if results_dir is not None else {}
    budgets = scaled_budgets(study)
    if report_only:
        return _report_only(study.name, runs, bundled, folder, pathlib.Path(results_dir), report, out, budgets)
    done_by_bundle = {s.run_id for s in runs if s.run_id in bundled and
                      (not s.eval_sizes or bundled[s.run_id].transfer is not None)}
    write_inline_configs(study, log_folder)
    preflight([s for s in runs if s.run_id not in done_by_bundle], out)
    if dry_run:
        if shard is not None:
            print(f"[study {study.name}] shard {shard[0]}/{shard[1]}: {len(runs)} of the "
                  f"{len(select_setups(every_run, setups, study))} runs", file=out)
        for spec in runs:
            print(f"{spec.run_id}: {spec.algo} {spec.env_id}, {spec.games} games [{_state(spec, bundled)}]",
                  file=out)
        return {"study_dir": folder, "runs": runs, "results": None, "report": None, "failed": []}
    rows_by_run: dict[str, list[list[Any]]] = {}
    transfer_by_run: dict[str, list[list[Any]]] = {}
    local_transfer: set[str] = set()  # runs whose transfer rows come from this machine's run folders
    for spec in runs:
        if spec.run_id in bundled:
            rows_by_run[spec.run_id] = bundled[spec.run_id].rows
            if bundled[spec.run_id].transfer is not None:
                transfer_by_run[spec.run_id] = bundled[spec.run_id].transfer
    foreign = []
    for spec in runs:
        if spec.run_id in bundled:
            continue  # its bundle is its results: its run folder (if this machine has one) is not read
        try:
            rows = finished_rows(spec, out)
        except ForeignResults as err:
            foreign.append(str(err))
            continue
        if rows is not None:
            rows_by_run[spec.run_id] = rows
    if foreign:
        raise ValueError(f"{len(foreign)} run folder(s) hold other runs' results; nothing was trained or changed. "
                         f"Use another -f (or study name), or remove those folders: {foreign[0]}")
    for spec in runs:
        if spec.run_id in rows_by_run and spec.eval_sizes and spec.run_id not in transfer_by_run:
            transfer = finished_transfer(spec, out)
            if transfer is not None:
                transfer_by_run[spec.run_id] = transfer
                local_transfer.add(spec.run_id)
    if results_dir is not None:
        # Runs finished in this machine's run folders before (or without) --results: their bundles too.
        for spec in runs:
            if spec.run_id in rows_by_run and spec.run_id not in bundled:
                export_bundle(spec, rows_by_run[spec.run_id], transfer_by_run.get(spec.run_id), results_dir)
    # A finished run without its transfer evaluation goes to a worker too (which only evaluates it).
    pending = [s for s in runs if s.run_id not in rows_by_run or (s.eval_sizes and s.run_id not in transfer_by_run)]
    progress = Progress(study.name, len(runs), jobs, out)
    failed: list[tuple[str, str]] = []
    if pending:
        from sb3_marl_gnn.zoo.study.transfer import FILE_NAME as TRANSFER_FILE
        from sb3_marl_gnn.zoo.study.transfer import write_transfer

        pool = make_executor(executor, jobs, address, max_retries, out)
        progress.jobs = pool.jobs
        try:
            handles = {}
            for spec in pending:
                handles[pool.submit(spec)] = (spec, time.perf_counter())
                if on_submit is not None:
                    on_submit(spec)
            progress.update(_n_done(runs, rows_by_run, transfer_by_run, failed), 0, len(handles))
            while handles:
                done, running = pool.wait(list(handles), timeout=2.0)
                for handle in done:
                    spec, started = handles.pop(handle)
                    try:
                        rows_by_run[spec.run_id] = pool.result(handle)
                    except Exception as err:  # noqa: BLE001 - a failed run is reported, the others go on
                        _report_failure(study.name, spec, err, failed, out)
                        continue
                    progress.durations.append(time.perf_counter() - started)
                    # The rows came back as the task's value: the driver keeps the run's file too (Ray
                    # workers may write theirs on another machine).
                    write_results(pathlib.Path(spec.run_dir) / "results.csv", rows_by_run[spec.run_id], spec)
                    if spec.eval_sizes:
                        try:
                            transfer_by_run[spec.run_id] = pool.transfer_result(handle)
                        except Exception as err:  # noqa: BLE001 - as a failed run
                            _report_failure(study.name, spec, err, failed, out)
                            continue
                        write_transfer(pathlib.Path(spec.run_dir) / TRANSFER_FILE, transfer_by_run[spec.run_id],
                                       spec)
                        local_transfer.add(spec.run_id)
                    if results_dir is not None:
                        export_bundle(spec, rows_by_run[spec.run_id], transfer_by_run.get(spec.run_id), results_dir,
                                      getattr(pool, "bundle_result", lambda h: None)(handle))
                progress.update(_n_done(runs, rows_by_run, transfer_by_run, failed), running,
                                len(handles) - running)
        finally:
            pool.close()
    progress.update(_n_done(runs, rows_by_run, transfer_by_run, failed), 0, 0)
    results = report_out = transfer_file = None
    finished = [s for s in runs if s.run_id in rows_by_run]
    if finished:
        results = merge(finished, rows_by_run, folder / "results.csv")
        print(f"[study {study.name}] wrote {results}" + (f" ({len(finished)} of {len(runs)} runs)" if failed else ""),
              file=out, flush=True)
        evaluated = [s for s in finished if s.run_id in transfer_by_run]
        if evaluated:
            # Cross-play loads both runs' final models: only runs evaluated from this machine's run folders.
            crossplay = crossplay_stage([s for s in evaluated if s.run_id in local_transfer], transfer_by_run, out,
                                        failed)
            transfer_file = merge_transfer(evaluated, transfer_by_run, crossplay, folder / "transfer.csv")
            print(f"[study {study.name}] wrote {transfer_file} ({len(evaluated)} runs evaluated at other sizes)",
                  file=out, flush=True)
        else:
            _drop_merged_transfer(folder, out)
        if report:
            write_budgets(folder, budgets)
            report_out = _report(folder, out)
    result = {"study_dir": folder, "runs": runs, "results": results, "report": report_out, "failed": failed,
              "transfer": transfer_file}
    if failed:
        raise StudyRunsFailed(f"{len(failed)} of {len(runs)} runs failed (each named above, with its log); the "
                              "others' results are written; run the same command again to retry the failed runs",
                              result)
    return result


def _report_failure(name: str, spec: RunSpec, err: BaseException, failed: list[tuple[str, str]],
                    out: TextIO) -> None:
    """A failed run: one line now, and its cause in ``failed``."""
    failed.append((spec.run_id, one_line(err)))
    print(f"[study {name}] run {spec.run_id} failed: {one_line(err)} (log: {pathlib.Path(spec.run_dir) / 'run.log'})",
          file=out, flush=True)


def _n_done(runs: list[RunSpec], rows_by_run: dict[str, Any], transfer_by_run: dict[str, Any],
            failed: list[tuple[str, str]]) -> int:
    """Runs done (their results, and their transfer evaluation when they have sizes) or failed."""
    done = {s.run_id for s in runs if s.run_id in rows_by_run and (not s.eval_sizes or s.run_id in transfer_by_run)}
    return len(done | {run_id for run_id, _ in failed})


def _drop_merged_transfer(folder: pathlib.Path, out: TextIO) -> None:
    """Remove a merged ``transfer.csv`` that the runs merged now do not make (the study file lost its
    ``eval_sizes``, or ``--setups`` chose set-ups without): the report must not show it beside this
    ``results.csv``. It is derived data; the runs' own transfer files stay."""
    from sb3_marl_gnn.zoo.study.results import record_path
    from sb3_marl_gnn.zoo.study.transfer import FILE_NAME

    path = folder / FILE_NAME
    if path.is_file():
        for file in (path, record_path(path)):
            file.unlink(missing_ok=True)
        print(f"[study] removed {path}: none of these runs has evaluation sizes (the runs' own files stay)",
              file=out, flush=True)


def merge_transfer(runs: list[RunSpec], transfer_by_run: dict[str, list[list[Any]]],
                   crossplay_by_run: dict[str, list[list[Any]]], path: pathlib.Path) -> pathlib.Path:
    """Write the study's ``transfer.csv``: every run's transfer and cross-play rows, sorted, with its record."""
    from sb3_marl_gnn.zoo.study.transfer import write_transfer

    rows = [row for spec in runs for row in transfer_by_run[spec.run_id] + crossplay_by_run.get(spec.run_id, [])]
    return write_transfer(path, rows)


def crossplay_pairs(runs: list[RunSpec], transfer_by_run: dict[str, list[list[Any]]],
                    ) -> dict[str, dict[str, RunSpec]]:
    """``{run_id: {size: partner}}``: for each evaluated run that trained blue and each of its other sizes, the
    run of the same seed of the from-scratch set-up at that size
    (:func:`~sb3_marl_gnn.zoo.study.transfer.from_scratch_setup` of the set-ups of its group trained there),
    when that run trained red too (docs/study.md, "Transfer across team sizes")."""
    from sb3_marl_gnn.zoo.study.transfer import from_scratch_setup, group_of, learned_teams, train_size_of

    by_group: dict[tuple[Any, ...], list[RunSpec]] = {}
    for spec in runs:
        by_group.setdefault(group_of(spec), []).append(spec)
    pairs: dict[str, dict[str, RunSpec]] = {}
    for spec in runs:
        own = train_size_of(spec.env_id)
        if "blue" not in learned_teams(transfer_by_run[spec.run_id]):
            continue
        group = by_group[group_of(spec)]
        for size in spec.eval_sizes:
            scratch = from_scratch_setup(s.setup for s in group if train_size_of(s.env_id) == size)
            if size == own or scratch is None:
                continue
            partner = next((s for s in group if s.setup == scratch and s.seed == spec.seed), None)
            if partner is not None and "red" in learned_teams(transfer_by_run[partner.run_id]):
                pairs.setdefault(spec.run_id, {})[size] = partner
    return pairs


def crossplay_stage(runs: list[RunSpec], transfer_by_run: dict[str, list[list[Any]]], out: TextIO,
                    failed: list[tuple[str, str]]) -> dict[str, list[list[Any]]]:
    """The cross-play rows of every pair of :func:`crossplay_pairs`, in this process after the runs: read from
    each run's ``crossplay.csv`` when its record names the same partners, else played and written there.

    A run whose cross-play fails is reported in one line and added to ``failed`` (the others go on).
    """
    from sb3_marl_gnn.zoo.study.results import DamagedResults
    from sb3_marl_gnn.zoo.study.transfer import CROSSPLAY_NAME, crossplay_digest, read_transfer, write_transfer

    by_id = {s.run_id: s for s in runs}
    out_rows: dict[str, list[list[Any]]] = {}
    for run_id, partners in crossplay_pairs(runs, transfer_by_run).items():
        spec = by_id[run_id]
        path, digest = pathlib.Path(spec.run_dir) / CROSSPLAY_NAME, crossplay_digest(spec, partners)
        with contextlib.suppress(DamagedResults, ValueError, OSError):
            out_rows[run_id] = read_transfer(path, verify=True, spec=spec, digest=digest)
            continue
        try:
            rows = _play_crossplay(spec, partners)
        except Exception as err:  # noqa: BLE001 - reported as a failed part of the study, the others go on
            failed.append((f"{run_id} (cross-play)", one_line(err)))
            print(f"[study] cross-play of run {run_id} failed: {one_line(err)}", file=out, flush=True)
            continue
        write_transfer(path, rows, spec, digest=digest)
        out_rows[run_id] = rows
        print(f"[study] run {run_id}: cross-play at {', '.join(sorted(partners))}", file=out, flush=True)
    return out_rows


def _play_crossplay(spec: RunSpec, partners: dict[str, RunSpec]) -> list[list[Any]]:
    """One run's cross-play rows (:func:`~sb3_marl_gnn.zoo.study.evaluation.crossplay_evaluation`)."""
    import torch

    from sb3_marl_gnn.common.multi_team import env_config
    from sb3_marl_gnn.zoo.study.evaluation import crossplay_evaluation

    torch.set_num_threads(1)

    def loaded(run: RunSpec) -> tuple[Any, bool, Any]:
        _, manager = prepare(run)
        env = manager.create_env(1, run.seed)
        return final_model(run, manager), manager.normalize is not None, env_config(env)

    model, normalized, config = loaded(spec)
    played = {}
    for size, partner in partners.items():
        partner_model, partner_normalized, _ = loaded(partner)
        played[size] = (partner, partner_model, partner_normalized)
    return crossplay_evaluation(spec, model, normalized, config, played)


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
    """Write the study's report (:func:`~sb3_marl_gnn.zoo.study.report.write_report`); without the report's
    optional dependencies (the ``zoo`` extra: rliable, matplotlib) say so and keep ``results.csv``. Its
    progress goes to ``out`` (a report of many set-ups takes minutes of bootstraps and drawing)."""
    try:
        from sb3_marl_gnn.zoo.study.report import ProgressPrinter, write_report

        return write_report(folder, progress=ProgressPrinter(out, prefix=f"[study {folder.name}] report:"))
    except ImportError as err:  # an optional dependency of the report (rliable, ...): results.csv stays
        print(f"[study] no report: {err} (install the report's dependencies, then run the command again)",
              file=out)
        return None


def read_bundles(results_dir: str | pathlib.Path, runs: list[RunSpec], name: str) -> dict[str, Any]:
    """The valid bundles of ``--results`` (:func:`~sb3_marl_gnn.zoo.study.bundles.scan_bundles`, under the
    folder's lock so that a driver sharing the folder does not write while it is read)."""
    from sb3_marl_gnn.common.io.locks import file_lock
    from sb3_marl_gnn.zoo.study.bundles import LOCK_NAME, scan_bundles

    folder = pathlib.Path(results_dir)
    if not folder.is_dir():
        return {}
    with file_lock(folder / LOCK_NAME):
        return scan_bundles(folder, runs, name)


def export_bundle(spec: RunSpec, rows: list[list[Any]], transfer: list[list[Any]] | None,
                  results_dir: str | pathlib.Path, made: bytes | None = None) -> pathlib.Path:
    """Write a finished run's bundle to ``<results_dir>/<run_id>.json``: the one its worker made (``made``: a Ray
    task's value) when it holds these rows, else the run folder's (:func:`run_bundle`)."""
    from sb3_marl_gnn.common.io.locks import file_lock
    from sb3_marl_gnn.zoo.study import bundles
    from sb3_marl_gnn.zoo.study.transfer import sort_transfer_rows

    data = None
    if made is not None:
        want = sort_transfer_rows(transfer) if transfer is not None and spec.eval_sizes else None
        with contextlib.suppress(ValueError):
            where = pathlib.Path(spec.run_dir) / bundles.RUN_FILE
            kept = bundles.check_bundle(bundles.parse_bundle(made, where), where, spec)
            if kept.rows == rows and kept.transfer == want:
                data = kept.data
    if data is None:
        data = run_bundle(spec, rows, transfer)
    folder = pathlib.Path(results_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = bundles.bundle_path(folder, spec.run_id)
    with file_lock(folder / bundles.LOCK_NAME):
        return bundles.write_bundle(path, data)


def _report_only(name: str, runs: list[RunSpec], bundled: dict[str, Any], folder: pathlib.Path,
                 results_dir: pathlib.Path, report: bool, out: TextIO,
                 budgets: dict[str, dict[str, int]] | None = None) -> dict[str, Any]:
    """``--report-only``: the study's ``results.csv`` (and ``transfer.csv``) merged from the runs' bundles, and the
    report from them; nothing is trained and no run folder is read.

    Raises:
        ValueError: if none of the runs has a bundle in ``results_dir``.
    """
    have = [s for s in runs if s.run_id in bundled]
    if not have:
        raise ValueError(f"--report-only: none of the {len(runs)} runs has a bundle in {results_dir}; run the study "
                         "with --results DIR first (or check the study file, --setups, --shard and --seeds)")
    folder.mkdir(parents=True, exist_ok=True)
    results = merge(have, {s.run_id: bundled[s.run_id].rows for s in have}, folder / "results.csv")
    missing = len(runs) - len(have)
    print(f"[study {name}] wrote {results} from {len(have)} bundle(s) in {results_dir}"
          + (f" ({missing} of {len(runs)} runs have no bundle there)" if missing else ""), file=out, flush=True)
    evaluated = [s for s in have if bundled[s.run_id].transfer is not None]
    transfer_file = None
    if evaluated:
        # Cross-play cells need both runs' final models, which bundles do not carry: none in this report.
        transfer_file = merge_transfer(evaluated, {s.run_id: bundled[s.run_id].transfer for s in evaluated}, {},
                                       folder / "transfer.csv")
    else:
        _drop_merged_transfer(folder, out)
    if report:
        write_budgets(folder, budgets or {})
    report_out = _report(folder, out) if report else None
    return {"study_dir": folder, "runs": runs, "results": results, "report": report_out, "failed": [],
            "transfer": transfer_file, "bundles": {s.run_id: bundled[s.run_id].path for s in have}}


def study_command(args: argparse.Namespace) -> dict[str, Any]:
    """The ``study`` sub-command (``python -m sb3_marl_gnn.zoo study STUDY.yml ...``)."""
    return run_study(args.study_file, log_folder=args.log_folder, seeds=args.seeds, jobs=args.jobs,
                     executor=args.executor, address=args.address, quick=args.quick, max_retries=args.max_retries,
                     dry_run=args.dry_run, report=not args.no_report, setups=args.setups,
                     results_dir=args.results, shard=args.shard, report_only=args.report_only)
