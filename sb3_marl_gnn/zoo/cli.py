"""The zoo's command line: ``python -m sb3_marl_gnn.zoo {train,enjoy,record-video,plot,tune}`` (docs/zoo.md).

Flag names follow rl-baselines3-zoo's ``train.py`` / ``enjoy.py`` / ``record_video.py``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Any

from .registry import ALGOS

DESCRIPTION = """rl-zoo-style command line of sb3_marl_gnn (docs/zoo.md).

  python -m sb3_marl_gnn.zoo train                        # MADDPGv2, Defence-1v1-v0, logs/ (~2-3 min)
  python -m sb3_marl_gnn.zoo train --save-freq 8000        # ... with checkpoints; killed, then:
  python -m sb3_marl_gnn.zoo train --resume                # continues the latest run bit-for-bit
  python -m sb3_marl_gnn.zoo enjoy --algo maddpgv2 --env Defence-1v1-v0 -f logs
  python -m sb3_marl_gnn.zoo record-video --algo maddpgv2 --env Defence-1v1-v0 -f logs -n 2
  python -m sb3_marl_gnn.zoo plot -f logs --algo maddpgv2 --env Defence-1v1-v0
  python -m sb3_marl_gnn.zoo tune --algo maddpgv2 --env Defence-1v1-v0 --n-trials 20
"""


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", default="maddpgv2", type=str.lower, choices=list(ALGOS), help="algorithm")
    p.add_argument("--env", default="Defence-1v1-v0", help="env id Defence-<N>v<M>-v0")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder")
    p.add_argument("--seed", type=int, default=0, help="random seed (-1: random)")
    p.add_argument("--device", default="auto", help="torch device (cpu, cuda, auto)")
    p.add_argument("--num-threads", type=int, default=1, help="torch threads (-1: torch's default)")
    p.add_argument("--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help="game fields to override")


def _train_flags(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("-n", "--n-timesteps", type=int, default=-1,
                   help="timesteps (drone steps), at least 1; -1: the config's n_timesteps")
    p.add_argument("--eval-freq", type=int, default=20_000, help="evaluate every N timesteps (-1: never)")
    p.add_argument("--eval-episodes", type=int, default=100, help="games per evaluation")
    p.add_argument("--n-eval-envs", type=int, default=20, help="game copies of the evaluation env")
    p.add_argument("--table-episodes", type=int, default=1000,
                   help="games of the before/after tables (0: no tables)")
    p.add_argument("--save-freq", type=int, default=-1,
                   help="exact-resume checkpoint (model, replay buffer, run state) every N timesteps (-1: never)")
    p.add_argument("--save-replay-buffer", action="store_true", help="save the final model's replay buffer too")
    p.add_argument("-params", "--hyperparams", nargs="+", default=None, metavar="KEY:VALUE",
                   help="override config keys, e.g. learning_rate:1e-3 policy_kwargs:\"dict(net_arch=[64])\"")
    p.add_argument("-conf", "--conf-file", default=None, help="YAML file (default zoo_configs/<algo>.yml)")
    p.add_argument("-tb", "--tensorboard-log", default=None, help="tensorboard log folder")
    p.add_argument("-P", "--progress", action="store_true", help="progress bar (needs tqdm and rich)")
    p.add_argument("-i", "--trained-agent", default="", help="continue training this model file")
    p.add_argument("--allow-import", action="store_true",
                   help="allow callback / wrapper import paths outside sb3_marl_gnn. and stable_baselines3.")
    p.add_argument("--no-plot", action="store_true", help="do not write curves.png / .svg")
    p.add_argument("--verbose", type=int, default=1, help="verbosity (0: quiet)")


def _resume_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resume", action="store_true",
                   help="continue the latest run of --algo/--env in -f (or --exp-id N) bit-for-bit from its last "
                        "complete checkpoint (--save-freq), with the run's own flags; a finished run is skipped")
    p.add_argument("--exp-id", type=int, default=0, help="with --resume: the run number (0: latest)")


def _tune_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("-optimize", "--optimize-hyperparameters", action="store_true",
                   help="accepted for rl-zoo compatibility (tune always optimises)")
    p.add_argument("--n-trials", type=int, default=20, help="trials to run in this process")
    p.add_argument("--max-total-trials", type=int, default=None, help="limit over all processes of the study")
    p.add_argument("--n-jobs", type=int, default=1, help="parallel trials in this process (threads)")
    p.add_argument("--sampler", default="tpe", choices=["tpe", "random"])
    p.add_argument("--pruner", default="median", choices=["median", "halving", "none"])
    p.add_argument("--n-startup-trials", type=int, default=5, help="trials before the sampler / pruner act")
    p.add_argument("--n-evaluations", type=int, default=4, help="evaluations per trial (pruning points)")
    p.add_argument("--storage", default=None,
                   help="Optuna storage URL (default: sqlite:///<log-folder>/<algo>/<EnvId>_optuna.db; "
                        "postgresql://user@host:port/db for many machines; a path ending in .log: a JournalStorage "
                        "file, no database server)")
    p.add_argument("--study-name", default=None, help="study name (default <algo>_<EnvId>); names best_<study>.yml")
    p.add_argument("--optimization-log-path", default=None,
                   help="folder of each trial's evaluations.npz / best_model.zip and the study's report.csv and "
                        "plots, under <path>/<study>/ (default: none)")
    p.add_argument("--no-optim-plots", action="store_true",
                   help="with --optimization-log-path: no optimisation history / parameter importance PNGs")
    p.add_argument("--trial-id", type=int, default=None,
                   help="train with the hyperparameters of this trial of --study-name in --storage")


def _enjoy_flags(p: argparse.ArgumentParser, video: bool = False) -> None:
    _common(p)
    p.add_argument("--exp-id", type=int, default=0, help="run number (0: latest)")
    p.add_argument("-n", "--n-episodes", type=int, default=5 if video else 100, help="games to play")
    p.add_argument("--deterministic", action="store_true", default=True, help="deterministic actions (default)")
    p.add_argument("--stochastic", dest="deterministic", action="store_false", help="explore while playing")
    p.add_argument("--load-best", action="store_true", help="load best_model.zip")
    p.add_argument("--load-checkpoint", type=int, default=None, metavar="N", help="load rl_model_<N>_steps.zip")
    if video:
        p.add_argument("-o", "--output-folder", default=None, help="folder of the videos (default <run>/videos)")
        p.add_argument("--format", default="mp4", choices=["mp4", "gif"])
        p.add_argument("--fps", type=int, default=10)
    else:
        p.add_argument("--no-render", action="store_true", help="no window: only print the outcome table")


def _plot_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("-f", "--log-folder", default="logs")
    p.add_argument("--algo", "--algos", dest="algos", nargs="+", default=["maddpgv2"], type=str.lower)
    p.add_argument("--env", "--envs", dest="envs", nargs="+", default=["Defence-1v1-v0"])
    p.add_argument("--exp-ids", type=int, nargs="+", default=None, help="runs to use (default: all)")
    p.add_argument("--kind", default="all", choices=["curves", "bars", "all"])
    p.add_argument("-x", "--x-axis", default="timesteps", choices=["timesteps", "episodes", "time"])
    p.add_argument("-w", "--window", type=int, default=100, help="games per rolling mean")
    p.add_argument("-o", "--output", default=None, help="output path without suffix (default <log-folder>/plot)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_marl_gnn.zoo", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    train = sub.add_parser("train", help="train one run")
    _train_flags(train)
    _resume_flags(train)
    _tune_flags(train)
    tune = sub.add_parser("tune", help="Optuna search (SQLite or PostgreSQL storage)")
    _train_flags(tune)
    _tune_flags(tune)
    _enjoy_flags(sub.add_parser("enjoy", help="watch a run, or print its outcome table"))
    _enjoy_flags(sub.add_parser("record-video", help="MP4 / GIF per game"), video=True)
    _plot_flags(sub.add_parser("plot", help="training curves and the study's bar charts"))
    _study_flags(sub.add_parser("study", help="a study file's runs (set-ups x factors x seeds), docs/study.md"))
    return parser


def _study_flags(p: argparse.ArgumentParser) -> None:
    from .study_runner import add_study_flags  # docs/study.md

    add_study_flags(p)


def _runs(args: argparse.Namespace) -> dict[str, list[pathlib.Path]]:
    from .exp_manager import latest_run_id

    groups: dict[str, list[pathlib.Path]] = {}
    for algo in args.algos:
        for env_id in args.envs:
            base = pathlib.Path(args.log_folder) / algo
            ids = args.exp_ids or range(1, latest_run_id(base, env_id) + 1)
            paths = [base / f"{env_id}_{i}" for i in ids if (base / f"{env_id}_{i}").is_dir()]
            if paths:
                groups[f"{algo} {env_id}"] = paths
    if not groups:
        raise ValueError(f"no runs of {args.algos} on {args.envs} in {args.log_folder}")
    return groups


def main(argv: list[str] | None = None, exit_on_error: bool = False) -> Any:
    """Run one command and return its result (for tests and scripts).

    Args:
        argv: the arguments (default ``sys.argv[1:]``); without a command, ``train`` is meant.
        exit_on_error: print a ``ValueError`` and exit with status 2 instead of raising it.

    Returns:
        The command's result: train's summary dict, enjoy's outcome table, the written files, ...

    Raises:
        ValueError: for bad flags, configs or runs (unless ``exit_on_error``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0].startswith("-"):
        argv = ["train", *argv]  # rl-zoo's train.py is the default
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        return _dispatch(args)
    except ValueError as err:
        if exit_on_error:
            parser.exit(2, f"error: {err}\n")
        raise


def _dispatch(args: argparse.Namespace) -> Any:
    import torch

    if getattr(args, "num_threads", -1) > 0:
        torch.set_num_threads(args.num_threads)
    if getattr(args, "trial_id", None) is not None:  # rl-zoo's --trial-id (docs/zoo.md, "tune")
        from .tune import apply_trial_id

        apply_trial_id(args)
    if args.command == "study":
        from .study_runner import study_command

        return study_command(args)
    if args.command == "train" and not args.optimize_hyperparameters:
        from .exp_manager import ExperimentManager

        return ExperimentManager(args).train()
    if args.command in ("train", "tune"):
        from .tune import tune

        return tune(args)
    if args.command == "enjoy":
        from .enjoy import enjoy

        return enjoy(args)
    if args.command == "record-video":
        from .enjoy import record_video

        return record_video(args)
    if args.command == "plot":
        from .plots import plot_bars, plot_training_curves

        groups = _runs(args)
        out = pathlib.Path(args.output) if args.output else pathlib.Path(args.log_folder) / "plot"
        written = []
        if args.kind in ("curves", "all"):
            written += plot_training_curves(groups, out.with_name(out.name + "_curves"), x=args.x_axis,
                                            window=args.window)
        if args.kind in ("bars", "all"):
            written += plot_bars(groups, out.with_name(out.name + "_bars"))
        print("wrote " + ", ".join(str(p) for p in written))
        return written
    raise ValueError(f"unknown command {args.command!r}")


def console_main() -> None:
    """Entry point of the ``sb3-marl-gnn-zoo`` console script (errors print, exit status 2)."""
    main(exit_on_error=True)
