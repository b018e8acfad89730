"""The zoo's command line: ``python -m sb3_marl_gnn.zoo {train,tune,enjoy,record-video,plot,study}`` (docs/zoo.md).

Flag names follow rl-baselines3-zoo's ``train.py`` / ``enjoy.py`` / ``record_video.py``. Every flag has a
help text, and ``--help`` shows its default (:class:`HelpFormatter`); each sub-command lists only the
flags it uses (``tune`` has no checkpoint, table or plot flags; ``train`` has the tuning flags because
rl-zoo's ``train.py -optimize`` tunes).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import warnings
from typing import Any

from ..common.extras import MissingExtraError
from .registry import ALGOS

DESCRIPTION = """rl-zoo-style command line of sb3_marl_gnn (docs/zoo.md). Without a command: train.

  python -m sb3_marl_gnn.zoo train                        # the main job: MADDPGv2, Defence-1v1-v0, logs/
  python -m sb3_marl_gnn.zoo train --resume                # killed? continue the latest run bit-for-bit
  python -m sb3_marl_gnn.zoo enjoy --algo maddpgv2 --env Defence-1v1-v0 -f logs
  python -m sb3_marl_gnn.zoo record-video --algo maddpgv2 --env Defence-1v1-v0 -f logs -n 5
  python -m sb3_marl_gnn.zoo plot -f logs --algo maddpgv2 --env Defence-1v1-v0
  python -m sb3_marl_gnn.zoo tune --algo maddpgv2 --env Defence-1v1-v0 --n-trials 20

python -m sb3_marl_gnn.zoo COMMAND --help lists a command's flags with their defaults.
"""

#: One line per sub-command (``zoo --help``).
COMMANDS = {
    "train": "train one run into <log-folder>/<algo>/<EnvId>_<N>/ (the default command)",
    "tune": "Optuna search of the hyperparameters (SQLite, PostgreSQL or a .log JournalStorage)",
    "enjoy": "play a trained run: a window with a display, and its outcome table",
    "record-video": "one MP4 / GIF of several games of a trained run, game number and outcome drawn",
    "plot": "training curves and the study's bar charts of one or more runs",
    "study": "a study file's runs (set-ups x factors x seeds), docs/study.md",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's line breaks and ends every flag's help with its default.

    Switches (flags without a value) show ``(default: off)`` / ``(default: on)``; ``None`` and ``""``
    show as ``none``; a list as its items.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or "(default:" in text or action.default is argparse.SUPPRESS \
                or not action.option_strings:  # (a help text that says its default itself keeps its words)
            return text
        default = action.default
        if action.nargs == 0:  # a switch: store_true / store_false / store_const
            shown = "on" if default == action.const else "off"
        elif default is None or default == "":
            shown = "none"
        elif isinstance(default, (list, tuple)):
            shown = " ".join(str(v) for v in default)
        else:
            shown = "%(default)s"
        return f"{text} (default: {shown})"


def _int_at_least(low: int, what: str) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{what} must be at least {low}, got {value}")
        return value

    return parse


def _common(p: argparse.ArgumentParser, env_kwargs_help: str = "game fields to override (DefenceConfig)") -> None:
    p.add_argument("--algo", default="maddpgv2", type=str.lower, choices=list(ALGOS), help="algorithm")
    p.add_argument("--env", default="Defence-1v1-v0", help="env id Defence-<N>v<M>-v0 (N blue, M red drones)")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder (runs are <it>/<algo>/<EnvId>_<N>)")
    p.add_argument("--seed", type=int, default=0, help="random seed (-1: random)")
    p.add_argument("--device", default="auto", help="torch device (cpu, cuda, auto)")
    p.add_argument("--num-threads", type=int, default=1, help="torch threads (-1: torch's default, one per core)")
    p.add_argument("--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help=env_kwargs_help)


def _model_flags(p: argparse.ArgumentParser) -> None:
    """What ``train`` and ``tune`` share: the budget, the config, the evaluation games, -i."""
    _common(p)
    p.add_argument("-n", "--n-timesteps", type=int, default=-1,
                   help="timesteps (drone steps) to train, at least 1; -1: the config's n_timesteps")
    p.add_argument("--eval-episodes", type=int, default=100, help="games per evaluation")
    p.add_argument("--n-eval-envs", type=int, default=20, help="game copies of the evaluation env")
    p.add_argument("--eval-env-kwargs", nargs="+", default=None, metavar="KEY:VALUE",
                   help="game fields of the evaluation env only, over --env-kwargs (rl-zoo's flag)")
    p.add_argument("-params", "--hyperparams", nargs="+", default=None, metavar="KEY:VALUE",
                   help="override config keys, e.g. learning_rate:1e-3 policy_kwargs:\"dict(net_arch=[64])\"")
    p.add_argument("-conf", "--conf-file", default=None, help="YAML config file (none: zoo_configs/<algo>.yml)")
    p.add_argument("-tb", "--tensorboard-log", default=None, help="TensorBoard log folder (none: no TensorBoard)")
    p.add_argument("-i", "--trained-agent", default="",
                   help="continue training this model file (.zip) in a new run; not exact (use --resume for that)")
    p.add_argument("--allow-other-game", action="store_true",
                   help="with -i: accept a game (--env-kwargs, config env_kwargs) other than the model's")
    p.add_argument("--allow-import", action="store_true",
                   help="allow callback / wrapper import paths outside sb3_marl_gnn. and stable_baselines3.")
    p.add_argument("--verbose", type=int, default=1,
                   help="0: quiet; 1: train's progress line per evaluation (win rate, time left); 2: also SB3's "
                        "logger tables (in tune: per trial)")


def _train_only_flags(p: argparse.ArgumentParser, hidden: bool = False) -> None:
    """``train``'s own flags. ``hidden`` (for ``tune``): accepted and ignored, not listed (scripts pass
    ``--table-episodes 0 --no-plot`` to both commands)."""
    def add(*names: str, **kw: Any) -> None:
        if hidden:
            kw["help"] = argparse.SUPPRESS
        p.add_argument(*names, **kw)

    if not hidden:
        p.add_argument("--eval-freq", type=int, default=20_000,
                       help="evaluate every N timesteps; -1: never (the progress line then shows the games' "
                            "rolling win rate)")
        p.add_argument("--save-freq", type=int, default=0,
                       help="exact-resume checkpoint (model, replay buffer, run state) every N timesteps; 0: four "
                            "per run (every n_timesteps/4); -1: never")
        p.add_argument("--save-replay-buffer", action="store_true",
                       help="save the final model's replay buffer too (replay_buffer.npz, for -i)")
        p.add_argument("-P", "--progress", action="store_true",
                       help="SB3's progress bar (needs tqdm and rich) instead of the progress line")
        p.add_argument("--log-interval", type=int, default=-1,
                       help="SB3 logger interval (finished games for MADDPG/MADDPGv2, rollouts for MAPPO); -1: the "
                            "algorithm's default (rl-zoo's flag)")
        p.add_argument("-uuid", "--uuid", action="store_true",
                       help="add a unique id to the run folder's name: <EnvId>_<N>_<uuid> (rl-zoo's flag)")
    add("--table-episodes", type=int, default=1000, help="games of the before/after tables (0: no tables)")
    add("--no-plot", action="store_true", help="do not write curves.png / .svg")


def _resume_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resume", action="store_true",
                   help="continue the latest run of --algo/--env in -f (or --exp-id N) bit-for-bit from its last "
                        "complete checkpoint (--save-freq), with the run's own flags; a finished run is skipped")
    p.add_argument("--exp-id", type=int, default=0, help="with --resume: the run number (0: latest)")


def _tune_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("-optimize", "--optimize-hyperparameters", action="store_true",
                   help="tune instead of training one run (rl-zoo's spelling of the tune command); "
                        "accepted by tune, which always optimises")
    p.add_argument("--n-trials", type=int, default=20, help="trials to run in this process")
    p.add_argument("--max-total-trials", type=int, default=None, help="limit over all processes of the study")
    p.add_argument("--n-jobs", type=int, default=1, help="parallel trials in this process (threads)")
    p.add_argument("--sampler", default="tpe", choices=["tpe", "random"], help="Optuna sampler")
    p.add_argument("--pruner", default="median", choices=["median", "halving", "none"],
                   help="Optuna pruner (halving: successive halving)")
    p.add_argument("--n-startup-trials", type=int, default=5, help="trials before the sampler / pruner act")
    p.add_argument("--n-evaluations", type=int, default=4, help="evaluations per trial (pruning points)")
    p.add_argument("--storage", default=None,
                   help="Optuna storage URL (none: sqlite:///<log-folder>/<algo>/<EnvId>_optuna.db; "
                        "postgresql://user@host:port/db for many machines; a path ending in .log: a JournalStorage "
                        "file, no database server)")
    p.add_argument("--study-name", default=None, help="study name (none: <algo>_<EnvId>); names best_<study>.yml")
    p.add_argument("--optimization-log-path", default=None,
                   help="folder of each trial's evaluations.npz / best_model.zip and the study's report.csv and "
                        "plots, under <path>/<study>/ (none: not written)")
    p.add_argument("--no-optim-plots", action="store_true",
                   help="with --optimization-log-path: no optimisation history / parameter importance PNGs")
    p.add_argument("--trial-id", type=int, default=None,
                   help="train with the hyperparameters of this trial of --study-name in --storage")


def _enjoy_flags(p: argparse.ArgumentParser, video: bool = False) -> None:
    _common(p, env_kwargs_help="game fields over the run's own (its config.yml env_kwargs)")
    p.add_argument("--exp-id", type=int, default=0, help="run number (0: the latest run that did not fail)")
    p.add_argument("-n", "--n-episodes", type=_int_at_least(1, "-n/--n-episodes"), default=5 if video else 100,
                   help="games to play (not timesteps, unlike rl-zoo)")
    way = p.add_mutually_exclusive_group()
    way.add_argument("--deterministic", dest="deterministic", action="store_const", const=True, default=True,
                     help="deterministic actions (the actor's mean)")
    way.add_argument("--stochastic", dest="deterministic", action="store_const", const=False,
                     help="sample actions with the training exploration noise")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--load-best", action="store_true", help="load best_model.zip (the best evaluation)")
    which.add_argument("--load-checkpoint", type=int, default=None, metavar="N",
                       help="load the checkpoint rl_model_<steps>_steps.zip at N timesteps, or the nearest below N "
                            "(it says which)")
    which.add_argument("--load-last-checkpoint", action="store_true",
                       help="load the run's latest checkpoint instead of the final model (rl-zoo's flag)")
    p.add_argument("--allow-other-game", action="store_true",
                   help="play on a game (--env-kwargs) other than the one the model was trained on")
    if video:
        p.add_argument("-o", "--output-folder", default=None, help="folder of the video (none: <run>/videos)")
        p.add_argument("--format", default="mp4", choices=["mp4", "gif"],
                       help="mp4 (imageio-ffmpeg; gif when it is missing) or gif")
        p.add_argument("--fps", type=_int_at_least(1, "--fps"), default=4, help="game steps shown per second")
        p.add_argument("--pause", type=float, default=1.5,
                       help="seconds the last frame of each game is held, its outcome drawn")
    else:
        p.add_argument("--no-render", action="store_true", help="no window: only print the outcome table")


def _plot_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("-f", "--log-folder", default="logs", help="log folder")
    p.add_argument("--algo", "--algos", dest="algos", nargs="+", default=["maddpgv2"], type=str.lower,
                   help="algorithms (one group per algorithm and env id)")
    p.add_argument("--env", "--envs", dest="envs", nargs="+", default=["Defence-1v1-v0"], help="env ids")
    p.add_argument("--exp-ids", type=int, nargs="+", default=None,
                   help="run numbers to use, as seeds of one group (none: all runs)")
    p.add_argument("--kind", default="all", choices=["curves", "bars", "all"],
                   help="curves (games.csv), bars (the last evaluation), or both")
    p.add_argument("-x", "--x-axis", default="timesteps", choices=["timesteps", "episodes", "time"],
                   help="x axis of the curves")
    p.add_argument("-w", "--window", type=int, default=100, help="games per rolling mean of the curves")
    p.add_argument("-o", "--output", default=None,
                   help="output path without suffix (none: <log-folder>/plot); writes <it>_curves / _bars .png .svg")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command (``zoo --help`` lists them, ``zoo COMMAND --help`` their flags)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_marl_gnn.zoo", description=DESCRIPTION,
                                     formatter_class=HelpFormatter)
    sub = parser.add_subparsers(dest="command", title="commands", metavar="COMMAND")

    def add(name: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=COMMANDS[name], description=COMMANDS[name], formatter_class=HelpFormatter)

    train = add("train")
    _model_flags(train)
    _train_only_flags(train)
    _resume_flags(train)
    _tune_flags(train.add_argument_group("tuning (with -optimize; --trial-id: one run with a trial's values)"))
    tune = add("tune")
    _model_flags(tune)
    _train_only_flags(tune, hidden=True)
    _tune_flags(tune)
    _enjoy_flags(add("enjoy"))
    _enjoy_flags(add("record-video"), video=True)
    _plot_flags(add("plot"))
    _study_flags(sub.add_parser("study", help="a study file's runs (set-ups x factors x seeds), docs/study.md",
                                formatter_class=HelpFormatter))
    return parser


def _study_flags(p: argparse.ArgumentParser) -> None:
    from .study_runner import add_study_flags  # docs/study.md

    add_study_flags(p)


def _runs(args: argparse.Namespace) -> dict[str, list[pathlib.Path]]:
    """The run folders of each (algo, env id) group of ``plot``.

    Run ids of ``--exp-ids`` that a group does not have are named in a ``UserWarning`` (the plot would
    otherwise silently show fewer seeds than asked for).

    Raises:
        ValueError: if no group has a run.
    """
    from .exp_manager import find_run, latest_run_id

    groups: dict[str, list[pathlib.Path]] = {}
    for algo in args.algos:
        for env_id in args.envs:
            base = pathlib.Path(args.log_folder) / algo
            ids = args.exp_ids or range(1, latest_run_id(base, env_id) + 1)
            found = {i: find_run(base, env_id, i) for i in ids}
            paths = [p for p in found.values() if p is not None]
            missing = [i for i, p in found.items() if p is None]
            if args.exp_ids and missing:
                warnings.warn(f"plot: {algo} {env_id} has no run {', '.join(str(i) for i in missing)} in {base} "
                              f"(found: {[p.name for p in paths] or 'none'}); plotting the runs found",
                              UserWarning, stacklevel=2)
            if paths:
                groups[f"{algo} {env_id}"] = paths
    if not groups:
        raise ValueError(f"no runs of {args.algos} on {args.envs} in {args.log_folder}")
    return groups


def main(argv: list[str] | None = None, exit_on_error: bool = False) -> Any:
    """Run one command and return its result (for tests and scripts).

    Args:
        argv: the arguments (default ``sys.argv[1:]``); without a command, ``train`` is meant
            (``-h`` / ``--help`` alone: the list of commands).
        exit_on_error: print a ``ValueError`` and exit with status 2 instead of raising it.

    Returns:
        The command's result: train's summary dict, enjoy's outcome table, the written files, ...

    Raises:
        ValueError: for bad flags, configs or runs (unless ``exit_on_error``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["train", *argv]  # rl-zoo's train.py is the default
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        return _dispatch(args)
    except (ValueError, MissingExtraError) as err:  # a missing extra: its message says what to install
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
