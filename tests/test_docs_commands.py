"""Every shell command that README.md and docs/*.md show for the package parses, and a subset runs.

A documented command is a line of a ``bash`` (or unlabelled) code block, or an inline code span, that
starts with ``python -m sb3_marl_gnn``, ``python benchmarks/`` or ``sb3-marl-gnn-zoo`` (after
``VAR=value`` prefixes; ``a && b`` are two commands; ``\\`` continues a line; redirections and pipes are
cut off). Synopses (``[--flag]`` optional parts are dropped; ``{a,b}`` gives one command per alternative;
``...`` and capitalised placeholders such as ``STUDY.yml`` are skipped).

Default suite: every command is parsed by its own program's ``argparse`` parser (run as ``python``
would, stopped right after parsing), every zoo ``train`` also builds its ``ExperimentManager`` (config
file, keys, values, env id checked), and the README's main job and zoo.md's ``train`` block (train,
``-i``, ``--resume``) run in a quick mode (few timesteps, small evaluations). Marked slow: every zoo
command of zoo.md in order, quick, with the runs the ``enjoy`` / ``record-video`` / ``plot`` commands
need trained first. Benchmark commands are only parsed here (tests/test_benchmarks.py runs each
script's ``--quick`` mode; running a documented benchmark command would overwrite docs/data files).
"""

from __future__ import annotations

import argparse
import itertools
import pathlib
import re
import runpy
import shlex
import sys
from typing import Any

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PREFIXES = ("python -m sb3_marl_gnn", "python benchmarks/", "sb3-marl-gnn-zoo")
#: Capitalised placeholders of synopses (a command holding one is not runnable as shown).
PLACEHOLDER = re.compile(r"\b(STUDY|PATH|ADDR|FILE|DIR|COMMAND)\b|\.\.\.")


def _raw_commands(text: str) -> list[tuple[int, str]]:
    """``(line, command)`` of the shell commands in a markdown text (fenced bash blocks and inline spans)."""
    found: list[tuple[int, str]] = []
    fence: str | None = None
    buf, start = "", 0
    for i, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("```"):
            fence = None if fence is not None else stripped[3:].strip()
            continue
        if fence is not None:
            if fence not in ("bash", "sh", "shell", "console", ""):
                continue
            if not buf:
                start = i
            buf += line.rstrip()
            if buf.endswith("\\"):
                buf = buf[:-1] + " "
                continue
            found += [(start, part) for part in re.split(r"&&|;", buf)]
            buf = ""
        else:
            found += [(i, span) for span in re.findall(r"`([^`]+)`", line)]
    return found


def _expand(command: str) -> list[str]:
    """A synopsis' runnable forms: optional ``[...]`` parts dropped, ``{a,b}`` alternatives expanded, both outside
    quotes only (as the shell's own expansions): a quoted ``-params`` value may hold a list or a dict."""
    pieces = re.split(r"""("[^"]*"|'[^']*')""", command)  # odd pieces: quoted
    quoted = pieces[1::2]
    text = "".join(re.sub(r"\s*\[[^\]]*\]", "", p) if i % 2 == 0 else f"\0{i // 2}\0"
                   for i, p in enumerate(pieces))
    parts = re.split(r"\{([^{}]*,[^{}]*)\}", text)
    texts, choices = parts[0::2], [p.split(",") for p in parts[1::2]]
    out = []
    for combo in itertools.product(*choices):
        form = "".join(t + c for t, c in itertools.zip_longest(texts, combo, fillvalue=""))
        out.append(re.sub(r"\0(\d+)\0", lambda m: quoted[int(m.group(1))], form))
    return out


def documented_commands() -> list[tuple[str, list[str]]]:
    """``(where, argv)`` of every documented command; ``argv[0]`` is the module (``-m``) or script path."""
    commands = []
    for doc in DOCS:
        for line, raw in _raw_commands(doc.read_text(encoding="utf-8")):
            text = re.sub(r"^(?:[A-Z_]+=\S+\s+)+", "", raw.strip())
            if not text.startswith(PREFIXES):
                continue
            for form in _expand(text):
                if PLACEHOLDER.search(form):
                    continue
                words = shlex.split(form, comments=True)
                cut = [i for i, w in enumerate(words) if w[:1] in (">", "|", "<") or w[:2] in ("1>", "2>")]
                words = words[:cut[0]] if cut else words  # the command, without its redirections / pipe
                argv = words[2:] if words[:2] == ["python", "-m"] else ["sb3_marl_gnn.zoo", *words[1:]] \
                    if words[0] == "sb3-marl-gnn-zoo" else words[1:]
                commands.append((f"{doc.name}:{line}", argv))
    return commands


COMMANDS = documented_commands()


class _Parsed(Exception):
    def __init__(self, namespace: argparse.Namespace) -> None:
        super().__init__("parsed")
        self.namespace = namespace


def parse_only(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> argparse.Namespace | None:
    """Run ``python -m argv[0] argv[1:]`` (or the script ``argv[0]``) until its argument parser has parsed
    (None: it printed its ``--help`` and exited with status 0).

    Raises:
        AssertionError: if the parser refuses the arguments (argparse exits) or nothing parsed.
    """
    original = argparse.ArgumentParser.parse_args

    def stop(self: argparse.ArgumentParser, args: Any = None, namespace: Any = None) -> argparse.Namespace:
        raise _Parsed(original(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    target = argv[0]
    script = target.endswith(".py")
    monkeypatch.setattr(sys, "argv", [str(ROOT / target) if script else target, *argv[1:]])
    try:
        if script:
            monkeypatch.syspath_prepend(str((ROOT / target).parent))
            runpy.run_path(str(ROOT / target), run_name="__main__")
        else:
            module = target if target != "sb3_marl_gnn.zoo" else "sb3_marl_gnn.zoo.__main__"
            runpy.run_module(module, run_name="__main__", alter_sys=False)
    except _Parsed as parsed:
        return parsed.namespace
    except SystemExit as err:
        if err.code in (0, None) and ("-h" in argv or "--help" in argv):
            return None
        raise AssertionError(f"{' '.join(argv)}: the parser refused it (exit {err.code})") from err
    raise AssertionError(f"{' '.join(argv)}: finished without parsing arguments")


def test_commands_are_found():
    where = {w.split(":")[0] for w, _ in COMMANDS}
    assert {"README.md", "zoo.md", "benchmarks.md", "installation.md"} - where <= {"installation.md"}
    zoo = [argv for _, argv in COMMANDS if argv[0] == "sb3_marl_gnn.zoo"]
    assert len(zoo) >= 20 and any(a[1:2] == ["record-video"] for a in zoo)


@pytest.mark.parametrize("where,argv", COMMANDS, ids=[w for w, _ in COMMANDS])
def test_documented_command_parses(where, argv, monkeypatch, capsys):
    # The commands of 98190f4's runner are shown as `python learning_curve_v1.py` (docs/study.md): not collected.
    namespace = parse_only(argv, monkeypatch)
    assert isinstance(namespace, argparse.Namespace) or "--help" in argv, where


def _zoo_args(argv: list[str]) -> argparse.Namespace:
    from sb3_marl_gnn.zoo.cli import build_parser

    words = argv[1:]
    if not words or (words[0].startswith("-") and words[0] not in ("-h", "--help")):  # as cli.main
        words = ["train", *words]
    args = build_parser().parse_args(words)
    args.argv = words
    return args


def _is_train(argv: list[str]) -> bool:
    if argv[0] != "sb3_marl_gnn.zoo" or "-h" in argv or "--help" in argv:
        return False
    try:
        return _zoo_args(argv).command == "train"
    except SystemExit:  # reported by test_documented_command_parses
        return False


TRAINS = [(w, a) for w, a in COMMANDS if _is_train(a)]


@pytest.mark.parametrize("where,argv", TRAINS, ids=[w for w, _ in TRAINS])
def test_documented_train_builds_its_experiment(where, argv, tmp_path, monkeypatch):
    """The config file, its block, -params keys and values, --env-kwargs fields and the env id are checked."""
    from sb3_marl_gnn.zoo.exp_manager import ExperimentManager
    from sb3_marl_gnn.zoo.registry import check_env_kwargs

    args = _zoo_args(argv)
    if args.resume or args.optimize_hyperparameters or args.trial_id is not None:
        pytest.skip("needs an earlier run or study (run by the quick tests)")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "zoo_configs").symlink_to(ROOT / "zoo_configs")
    manager = ExperimentManager(args)
    check_env_kwargs(manager.env_kwargs)


# ---------------------------------------------------------------------------------------------- quick runs
QUICK_TIMESTEPS = 192


def quick(args: argparse.Namespace) -> argparse.Namespace:
    """``args`` shrunk to seconds: few timesteps, 2 game copies, tiny evaluations (the game as documented)."""
    if getattr(args, "resume", False):
        return args  # a resume takes the run's own flags (changing them is an error)
    if args.command in ("train", "tune"):
        from sb3_marl_gnn.zoo.registry import get_algo_class

        off_policy = hasattr(get_algo_class(args.algo), "load_replay_buffer")
        small = ["learning_starts:32", "batch_size:16"] if off_policy else ["n_steps:16", "batch_size:32"]
        # (the game stays as documented: a quick mode that changed it could hide a sequence of commands
        # that fails as written, e.g. -i of a run trained on another game)
        args.hyperparams = [*(args.hyperparams or []), *small, "n_envs:2"]
        args.n_timesteps, args.eval_episodes, args.n_eval_envs = QUICK_TIMESTEPS, 4, 2
        args.table_episodes, args.no_plot, args.verbose = 0, True, 0
        if args.command == "train":
            args.eval_freq = QUICK_TIMESTEPS // 2 if args.eval_freq > 0 else args.eval_freq
            args.save_freq = 0 if args.save_freq > 0 else args.save_freq
            args.progress = False
        args.n_trials, args.n_evaluations, args.n_jobs = 1, 1, 1
    elif args.command in ("enjoy", "record-video"):
        args.n_episodes = min(args.n_episodes, 2)
        if args.command == "enjoy":
            args.no_render = True
    elif args.command == "plot":
        args.window = min(args.window, 5)
    return args


def run_quick(argv: list[str]) -> Any:
    from sb3_marl_gnn.zoo.cli import _dispatch

    return _dispatch(quick(_zoo_args(argv)))


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A working directory with the repository's zoo_configs/ (relative paths of the docs land in it)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "zoo_configs").symlink_to(ROOT / "zoo_configs")
    import torch

    torch.set_num_threads(1)
    return tmp_path


def _commands_of(doc: str, line_from: int = 0, line_to: int = 10**9) -> list[tuple[str, list[str]]]:
    return [(w, a) for w, a in COMMANDS if w.split(":")[0] == doc and line_from <= int(w.split(":")[1]) <= line_to
            and a[0] == "sb3_marl_gnn.zoo"]


def test_readme_main_job_runs_quick(workdir):
    (where, argv), = [(w, a) for w, a in _commands_of("README.md") if a[1:] == ["train"]]  # its first block
    summary = run_quick(argv)
    assert summary["status"] == "finished", where
    assert (workdir / "logs" / "maddpgv2" / "Defence-1v1-v0_1" / "Defence-1v1-v0.zip").is_file()
    assert list((workdir / "logs" / "maddpgv2" / "Defence-1v1-v0_1").glob("rl_model_*_steps.zip")), \
        "the README lists checkpoints"


def test_zoo_md_train_block_runs_quick(workdir):
    """zoo.md's train block in order: a 2v2 run with -params/--env-kwargs/--save-freq, -i of it, --resume."""
    text = (ROOT / "docs" / "zoo.md").read_text(encoding="utf-8")
    start = text[:text.index("\n## train\n")].count("\n") + 1
    block = [(w, a) for w, a in _commands_of("zoo.md", start, start + 12)]
    assert len(block) == 3 and "-i" in block[1][1] and "--resume" in block[2][1], block
    first = run_quick(block[0][1])
    second = run_quick(block[1][1])
    assert second["path"].name.endswith("_2") and second["model"].num_timesteps > first["model"].num_timesteps
    third = run_quick(block[2][1])
    assert third.get("skipped") and third["path"] == second["path"]


def _needs(args: argparse.Namespace) -> list[tuple[str, str, int]]:
    """``(algo, env id, runs)`` an enjoy / record-video / plot command needs."""
    if args.command in ("enjoy", "record-video"):  # the run's env: --run-env when it plays another size
        return [(args.algo, getattr(args, "run_env", None) or args.env, max(args.exp_id, 1))]
    if args.command == "plot":
        runs = max(args.exp_ids) if args.exp_ids else 1
        return [(a, e, runs) for a in args.algos for e in args.envs]
    return []


@pytest.mark.slow
def test_every_zoo_md_command_runs_quick(workdir):
    """Every zoo command of zoo.md, in order, quick; runs that an enjoy / plot command needs are trained
    first (PostgreSQL tuning is skipped: no server)."""
    from sb3_marl_gnn.zoo.exp_manager import latest_run_id

    for where, argv in _commands_of("zoo.md"):
        if "-h" in argv or "--help" in argv:
            continue
        args = _zoo_args(argv)
        if "postgresql" in str(getattr(args, "storage", "")):
            continue
        for algo, env_id, runs in _needs(args):
            base = pathlib.Path(args.log_folder) / algo
            while latest_run_id(base, env_id) < runs:
                run_quick(["sb3_marl_gnn.zoo", "train", "--algo", algo, "--env", env_id, "-f", args.log_folder])
        try:
            run_quick(argv)
        except Exception as err:
            raise AssertionError(f"{where}: {' '.join(argv[1:])} failed: {err}") from err
