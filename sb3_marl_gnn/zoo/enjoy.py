"""``enjoy`` (watch a trained run, or print its outcome table) and ``record-video`` (MP4 or GIF per game).

See docs/zoo.md, "enjoy" and "record-video". Frames are the env's ``rgb_array`` render of copy 0
(team colours, zones drawn by :mod:`sb3_marl_gnn.envs.render`). A run trained with ``normalize`` plays
in a ``VecNormalize`` holding the statistics saved beside the selected model file, frozen
(``training=False``, ``norm_reward=False``); its scripted teams read the raw game.
"""

from __future__ import annotations

import argparse
import os
import pathlib
from typing import Any

import numpy as np

from ..common.evaluation import evaluate_teams, format_table
from ..common.persistence import load_vec_normalize
from .evaluation import play_as_trained
from .exp_manager import read_run_config, run_folder, vecnormalize_path
from .registry import get_algo_class, make_env


def model_path(args: argparse.Namespace) -> tuple[pathlib.Path, pathlib.Path]:
    """The run folder and the model file that ``--exp-id`` / ``--load-best`` / ``--load-checkpoint`` select.

    Raises:
        ValueError: if the file does not exist.
    """
    folder = run_folder(args.log_folder, args.algo.lower(), args.env, args.exp_id)
    if args.load_best:
        path = folder / "best_model.zip"
    elif args.load_checkpoint is not None:
        path = folder / f"rl_model_{args.load_checkpoint}_steps.zip"
    else:
        path = folder / f"{args.env}.zip"
    if not path.is_file():
        have = sorted(p.name for p in folder.glob("*.zip"))
        raise ValueError(f"{path} not found; this run has {have}")
    return folder, path


def load_run(args: argparse.Namespace, n_envs: int, render_mode: str | None = None) -> tuple[Any, Any]:
    """The selected model and an env of the run's game (its ``env_kwargs``, plus ``--env-kwargs``).

    When the run was trained with ``normalize`` (its ``config.yml`` says so, or the model file has a
    statistics file beside it, see :func:`~sb3_marl_gnn.zoo.exp_manager.vecnormalize_path`) the env is
    wrapped in a frozen ``VecNormalize`` with those statistics.

    Raises:
        ValueError: if the model file is missing, the run normalised but its statistics file is missing,
            or the statistics do not fit the env.
    """
    from .hyperparams import parse_key_values

    folder, path = model_path(args)
    config = read_run_config(folder, args.env)
    env_kwargs = dict(config.get("env_kwargs") or {})
    env_kwargs.update(parse_key_values(getattr(args, "env_kwargs", None), "--env-kwargs"))
    if render_mode is not None:
        env_kwargs["render_mode"] = render_mode
    env = make_env(args.env, n_envs, seed=args.seed, **env_kwargs)
    stats = vecnormalize_path(path, args.env)
    if config.get("normalize") or stats.is_file():
        if not stats.is_file():
            raise ValueError(f"{folder} was trained with normalize (VecNormalize), but {stats}, the statistics of "
                             f"{path.name}, is missing: without it the model would see raw observations. Restore "
                             "it, or pick a model file that has one (--load-best, --load-checkpoint N)")
        env = load_vec_normalize(stats, env, training=False, norm_reward=False)
    model = get_algo_class(args.algo).load(path, env=env, device=args.device)
    return model, env


def has_display() -> bool:
    """Whether a window can be opened (an X11 or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def enjoy(args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """Play ``-n`` games: in a window when there is a display (and no ``--no-render``), always printing
    the outcome table at the end.

    Returns:
        The :func:`~sb3_marl_gnn.evaluate_teams` result.
    """
    window = not args.no_render and has_display()
    if not window:
        model, env = load_run(args, n_envs=min(args.n_episodes, 50))
        results = evaluate_teams(play_as_trained(model, env), env, n_episodes=args.n_episodes,
                                 deterministic=args.deterministic)
    else:
        model, env = load_run(args, n_envs=1, render_mode="human")
        results = _play(play_as_trained(model, env), env, args.n_episodes, args.deterministic, render=True)
    print(f"{args.algo} {args.env}: {args.n_episodes} games")
    print(format_table(results))
    env.close()
    return results


def _play(model: Any, env: Any, n_episodes: int, deterministic: bool, render: bool = False,
          frames: list[list[np.ndarray]] | None = None) -> dict[str, dict[str, float]]:
    """Play copy 0 game by game (rendering, or collecting frames per game); returns per-team rates."""
    first = {t: int(rows[0, 0]) for t, rows in env.team_layout.rows.items()}
    stats: list[dict[str, Any]] = []
    obs = env.reset()
    current: list[np.ndarray] = []
    while len(stats) < n_episodes:
        if render:
            env.render("human")
        if frames is not None:
            current.append(env.render("rgb_array"))
        actions, _ = model.predict(obs, deterministic=deterministic)
        obs, _, dones, infos = env.step(actions)
        if dones[0]:
            stats.append({t: infos[row]["episode_team"] for t, row in first.items()})
            if frames is not None:
                frames.append(current)
                current = []
    out = {}
    for team in first:
        wins = np.array([s[team]["win"] for s in stats], dtype=np.float64)
        exits = np.array([s[team]["exit"] for s in stats], dtype=np.float64)
        coll = np.array([s[team]["collisions_opponents"] for s in stats], dtype=np.float64)
        length = np.array([s[team]["length"] for s in stats], dtype=np.float64)
        out[team] = {"win_rate": float(wins.mean()), "win_rate_se": _se(wins), "exit_rate": float(exits.mean()),
                     "exit_rate_se": _se(exits), "collisions_opponents": float(coll.mean()),
                     "collisions_opponents_se": _se(coll), "episode_length": float(length.mean()),
                     "episode_length_se": _se(length), "episodes": float(len(stats))}
    return out


def _se(values: np.ndarray) -> float:
    return float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def write_video(frames: list[np.ndarray], path: pathlib.Path, fps: int) -> pathlib.Path:
    """Write frames as MP4 (imageio + imageio-ffmpeg) or, for a ``.gif`` path or without ffmpeg, GIF."""
    import imageio.v2 as imageio

    if path.suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401  (the MP4 writer's backend)

            with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1) as writer:
                for frame in frames:
                    writer.append_data(frame)
            return path
        except ImportError:
            path = path.with_suffix(".gif")  # no ffmpeg: fall back to GIF
    imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    return path


def record_video(args: argparse.Namespace) -> list[pathlib.Path]:
    """Record ``-n`` games of the selected model, one file per game in ``-o`` (``<EnvId>-game<k>.<ext>``)."""
    model, env = load_run(args, n_envs=1, render_mode="rgb_array")
    games: list[list[np.ndarray]] = []
    results = _play(play_as_trained(model, env), env, args.n_episodes, args.deterministic, frames=games)
    out = pathlib.Path(args.output_folder) if args.output_folder else model_path(args)[0] / "videos"
    out.mkdir(parents=True, exist_ok=True)
    written = [write_video(frames, out / f"{args.env}-game{k}.{args.format}", args.fps)
               for k, frames in enumerate(games)]
    print(format_table(results))
    print("wrote " + ", ".join(str(p) for p in written))
    return written
