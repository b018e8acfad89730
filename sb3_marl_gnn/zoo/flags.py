"""The flags of the zoo's commands and the experiment's defaults, as one leaf module.

The command line (:mod:`sb3_marl_gnn.zoo.cli`), :class:`~sb3_marl_gnn.zoo.exp_manager.ExperimentManager`
(``--resume`` compares a run's saved flags with the defaults) and the study runner (which builds each run's
``train`` arguments) all read the flags from here, so none of them imports the command line.
"""

from __future__ import annotations

import argparse
from typing import Any

from sb3_marl_gnn.zoo.registry import ALGOS

__all__ = ["HelpFormatter", "add_train_flags", "common_flags", "enjoy_flags", "int_at_least", "model_flags",
           "plot_flags", "resume_flags", "train_defaults", "train_only_flags", "train_parser", "tune_flags"]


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


def int_at_least(low: int, what: str) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{what} must be at least {low}, got {value}")
        return value

    return parse


def common_flags(p: argparse.ArgumentParser, env_kwargs_help: str = "game fields to override (DefenceConfig)") -> None:
    p.add_argument("--algo", default="maddpgv2", type=str.lower, choices=list(ALGOS), help="algorithm")
    p.add_argument("--env", default="Defence-1v1-v0",
                   help="env id Defence-<N>v<M>-v0 (N blue, M red drones), or mpe2-simple_spread_v4 / "
                   "mpe2-simple_tag_v4 (docs/pettingzoo_games.md)")
    p.add_argument("-f", "--log-folder", default="logs", help="log folder (runs are <it>/<algo>/<EnvId>_<N>)")
    p.add_argument("--seed", type=int, default=0, help="random seed (-1: random)")
    p.add_argument("--device", default="auto", help="torch device (cpu, cuda, auto)")
    p.add_argument("--num-threads", type=int, default=1, help="torch threads (-1: torch's default, one per core)")
    p.add_argument("--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help=env_kwargs_help)


def model_flags(p: argparse.ArgumentParser) -> None:
    """What ``train`` and ``tune`` share: the budget, the config, the evaluation games, -i."""
    common_flags(p)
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


def train_only_flags(p: argparse.ArgumentParser, hidden: bool = False) -> None:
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
        p.add_argument("--save-freq-games", type=int, default=0,
                       help="the same checkpoint every N finished games instead of --save-freq's timesteps (for "
                            "a budget in games whose games end early; the study's); 0: off")
        p.add_argument("--save-replay-buffer", action="store_true",
                       help="save the final model's replay buffer too (replay_buffer.safetensors, for -i)")
        p.add_argument("-P", "--progress", action="store_true",
                       help="SB3's progress bar (needs tqdm and rich) instead of the progress line")
        p.add_argument("--log-interval", type=int, default=-1,
                       help="SB3 logger interval (finished games for MADDPG/MADDPGv2, rollouts for MAPPO); -1: the "
                            "algorithm's default (rl-zoo's flag)")
        p.add_argument("-uuid", "--uuid", action="store_true",
                       help="add a unique id to the run folder's name: <EnvId>_<N>_<uuid> (rl-zoo's flag)")
    add("--table-episodes", type=int, default=1000, help="games of the before/after tables (0: no tables)")
    add("--no-plot", action="store_true", help="do not write curves.png / .svg")


def resume_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resume", action="store_true",
                   help="continue the latest run of --algo/--env in -f (or --exp-id N) bit-for-bit from its last "
                        "complete checkpoint (--save-freq), with the run's own flags; a finished run is skipped")
    p.add_argument("--exp-id", type=int, default=0, help="with --resume: the run number (0: latest)")


def tune_flags(p: argparse.ArgumentParser) -> None:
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


def enjoy_flags(p: argparse.ArgumentParser, video: bool = False) -> None:
    common_flags(p, env_kwargs_help="game fields over the run's own (its config.yml env_kwargs)")
    p.add_argument("--exp-id", type=int, default=0, help="run number (0: the latest run that did not fail)")
    p.add_argument("-n", "--n-episodes", type=int_at_least(1, "-n/--n-episodes"), default=5 if video else 100,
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
    p.add_argument("--run-env", default=None, metavar="ENV_ID",
                   help="the env id the run was trained on, when --env is another size to play at (a model with "
                        "actor='entity' plays any team size; docs/transfer.md); default: --env")
    if video:
        p.add_argument("-o", "--output-folder", default=None, help="folder of the video (none: <run>/videos)")
        p.add_argument("--format", default="mp4", choices=["mp4", "gif"],
                       help="mp4 (imageio-ffmpeg; gif when it is missing) or gif")
        p.add_argument("--fps", type=int_at_least(1, "--fps"), default=4, help="game steps shown per second")
        p.add_argument("--pause", type=float, default=1.5,
                       help="seconds the last frame of each game is held, its outcome drawn")
        p.add_argument("--no-legend", action="store_true",
                       help="no legend strip under the frames (what the zones, drones and circles are)")
    else:
        p.add_argument("--no-render", action="store_true", help="no window: only print the outcome table")


def plot_flags(p: argparse.ArgumentParser) -> None:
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


def add_train_flags(p: argparse.ArgumentParser) -> None:
    """Every flag of ``train``: the model's, train's own, ``--resume`` and the tuning group (``-optimize``)."""
    model_flags(p)
    train_only_flags(p)
    resume_flags(p)
    tune_flags(p.add_argument_group("tuning (with -optimize; --trial-id: one run with a trial's values)"))


def train_parser() -> argparse.ArgumentParser:
    """The parser of ``train`` alone (its arguments without the command name)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_marl_gnn.zoo train", formatter_class=HelpFormatter)
    add_train_flags(parser)
    return parser


def train_defaults() -> dict[str, Any]:
    """``train``'s flags and their default values (the destination names, as in a run's ``args.yml``)."""
    return vars(train_parser().parse_args([]))
