"""Learning curve of a MADDPG, MADDPGv2 or MAPPO team against a fixed opponent: win rate every ``--chunk`` timesteps.

The set-up of ``tests/maddpg/test_learning.py`` and ``tests/maddpgv2/test_learning.py`` (16 copies, the
study's defaults, 200 deterministic evaluation games on a VecEnv seeded ``1000 + seed``, the same games at
every evaluation), evaluated as it goes. ``--algo maddpgv2`` trains on the goal-mode env
(``goal_conditioned=True``, Elo curriculum, HER with ``goal_distribution_v2``, k = 4) and evaluates on a
goal-mode env without a goal sampler, i.e. with the true goals, so both algorithms play the same game.
``--algo mappo`` trains MAPPO (its learning check uses ``--n-envs 32 --kwargs n_steps:64``; ``learn`` rounds
each chunk up to whole rollouts).

``--kwargs`` takes constructor arguments and ``--env-kwargs`` game options, both as rl-zoo's
``key:value`` items parsed safely (``--kwargs gradient_steps:-1 "exploration_std:(1.0, 0.5)"``).
``--out`` appends one JSON line per evaluation (timesteps, games played, training seconds of wall-clock
and of this process's CPU time, win and exit rates, action saturation) for docs/learning.md and
``plot_curves.py``. ``--checkpoint-dir`` writes an exact checkpoint after every chunk and, when one is
there, resumes from it, so a long curve can span sessions (processes end with them): run the same
command again.

``--team both`` trains both teams against each other (the study's set-up, the zoo's both-teams blocks) and
evaluates each learning team against the other's scripted policy (as the zoo's evaluator and tuner do), so
the JSON lines hold one row per team per evaluation; each row also holds the head-to-head result of the
two learnt teams (``h2h_win_rate``: that team's wins against the other learnt team).

    python benchmarks/learning_curve.py --team red --opponent heuristic --seeds 0 1   # ~4 min per seed
    python benchmarks/learning_curve.py --algo maddpgv2 --team blue --chunk 16000 --chunks 5 --seeds 0 1 2
    python benchmarks/learning_curve.py --n-blue 3 --n-red 3 --team blue --policy MlpCriticPolicy \\
        --kwargs gradient_steps:-1 actor_reg:1e-3 --out runs/3v3.jsonl --checkpoint-dir runs/ckpt
    python benchmarks/learning_curve.py --algo mappo --team blue --n-envs 32 --kwargs n_steps:64 --chunk 16384
    python benchmarks/learning_curve.py --team both --n-blue 2 --n-red 2 --n-envs 8 --kwargs gradient_steps:-1
    python benchmarks/learning_curve.py --quick                                        # seconds, a smoke test

One torch thread; prints one markdown row per seed.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import torch  # noqa: E402

from sb3_marl_gnn import MADDPG, MAPPO, MADDPGv2, evaluate_teams, make_defence_vec_env  # noqa: E402
from sb3_marl_gnn.zoo.evaluation import evaluate_vs_scripted  # noqa: E402
from sb3_marl_gnn.zoo.hyperparams import parse_key_values  # noqa: E402

ALGOS = {"maddpg": MADDPG, "maddpgv2": MADDPGv2, "mappo": MAPPO}


def _games(model: Any) -> int:
    """Games finished so far: SB3's episode counter counts done rows (drones)."""
    return int(model._episode_num) // max(sum(model._team_sizes.values()), 1)


def curve(team: str, opponent: str, seed: int, chunk: int, chunks: int, policy: str,
          n_eval: int = 200, algo: str = "maddpg", n_blue: int = 1, n_red: int = 1, n_envs: int = 16,
          env_kwargs: dict | None = None, out: pathlib.Path | None = None,
          checkpoint_dir: pathlib.Path | None = None, **model_kwargs: Any) -> list[float]:
    """Train ``chunks`` chunks of ``chunk`` timesteps, evaluating before and after each one.

    Args:
        team: the learning team, ``"blue"``, ``"red"`` or ``"both"`` (both learn; each is evaluated against
            the other's scripted policy and against the other learnt team).

    Returns:
        The win rates of ``team`` (for ``"both"``, the mean of the two teams' rates against the scripted
        opponent) at 0, chunk, 2 chunk, ... timesteps (from earlier sessions too when resuming).
    """
    goal = algo == "maddpgv2"
    env_kwargs = dict(env_kwargs or {})
    env = make_defence_vec_env(n_envs=n_envs, n_blue=n_blue, n_red=n_red, seed=seed, goal_conditioned=goal,
                               **env_kwargs)
    # No goal sampler on the evaluation env: MADDPGv2 is evaluated on the true goals.
    eval_env = make_defence_vec_env(n_envs=50, n_blue=n_blue, n_red=n_red, seed=1000 + seed,
                                    goal_conditioned=goal, **env_kwargs)
    tag = f"{algo} {team} seed {seed}"
    ckpt = checkpoint_dir / f"seed{seed}.zip" if checkpoint_dir else None
    rates: list[float] = []
    train_s = train_cpu_s = 0.0
    if ckpt is not None and ckpt.exists():
        model = ALGOS[algo].resume(ckpt, env)
        saved = json.loads(ckpt.with_suffix(".json").read_text())
        train_s, train_cpu_s, rates = float(saved["train_s"]), float(saved.get("train_cpu_s", 0.0)), saved["rates"]
        print(f"{tag}: resumed at {model.num_timesteps} timesteps ({train_s:.0f} s trained)", flush=True)
    else:
        teams = ("blue", "red") if team == "both" else (team,)
        model = ALGOS[algo](policy, env, learning_teams=teams, opponent=opponent, seed=seed, **model_kwargs)

    def record() -> None:
        # The same games at every evaluation (as the zoo's evaluator), so points of a curve compare like with
        # like and a resumed run evaluates exactly as the straight one.
        eval_env.seed(1000 + seed)
        if team == "both":
            results = {t: r[t] for t, r in evaluate_vs_scripted(model, eval_env, n_eval).items()}
            eval_env.seed(1000 + seed)
            h2h = evaluate_teams(model, eval_env, n_episodes=n_eval)
        else:
            results, h2h = {team: evaluate_teams(model, eval_env, n_episodes=n_eval)[team]}, None
        rates.append(sum(r["win_rate"] for r in results.values()) / len(results))
        for t, result in results.items():
            row = {"algo": algo, "team": t, "seed": seed, "policy": policy, "n_blue": n_blue, "n_red": n_red,
                   "timesteps": int(model.num_timesteps), "games": _games(model), "train_s": round(train_s, 1),
                   "train_cpu_s": round(train_cpu_s, 1),
                   "win_rate": result["win_rate"], "win_rate_se": result["win_rate_se"],
                   "exit_rate": result["exit_rate"], "saturation": getattr(model, "_last_saturation", {}).get(t),
                   "q_mean": getattr(model, "_last_q_mean", {}).get(t),
                   "kwargs": {k: repr(v) for k, v in model_kwargs.items()}, "env_kwargs": env_kwargs}
            if h2h is not None:
                row.update(learning_teams="both", h2h_win_rate=h2h[t]["win_rate"], h2h_exit_rate=h2h[t]["exit_rate"])
            vs = f", against the learnt team {row['h2h_win_rate']:.3f}" if h2h is not None else ""
            print(f"{algo} {t} seed {seed} {row['timesteps']:>8} timesteps, {row['games']:>6} games: win rate "
                  f"{row['win_rate']:.3f}, exits {row['exit_rate']:.3f}{vs} ({train_s:.0f} s)", flush=True)
            if out is not None:
                out.parent.mkdir(parents=True, exist_ok=True)
                with out.open("a") as f:
                    f.write(json.dumps(row) + "\n")

    if not rates:
        record()
    while len(rates) <= chunks:
        start, start_cpu = time.perf_counter(), time.process_time()
        model.learn(chunk, reset_num_timesteps=False)
        train_s += time.perf_counter() - start
        train_cpu_s += time.process_time() - start_cpu
        record()
        if ckpt is not None:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            model.checkpoint(ckpt)
            ckpt.with_suffix(".json").write_text(json.dumps({"train_s": train_s, "train_cpu_s": train_cpu_s,
                                                                  "rates": rates}))
    return rates


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=sorted(ALGOS), default="maddpg")
    parser.add_argument("--team", choices=("blue", "red", "both"), default="red",
                        help="the learning team; 'both': both learn, each evaluated against the scripted other")
    parser.add_argument("--n-blue", type=int, default=1)
    parser.add_argument("--n-red", type=int, default=1)
    parser.add_argument("--n-envs", type=int, default=16, help="game copies")
    parser.add_argument("--opponent", default="heuristic", help="'heuristic', 'passive' or a model path")
    parser.add_argument("--policy", default="GnnCriticPolicy")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--chunk", type=int, default=32_000, help="timesteps between evaluations")
    parser.add_argument("--chunks", type=int, default=10)
    parser.add_argument("--n-eval", type=int, default=200, help="evaluation games")
    parser.add_argument("--kwargs", nargs="*", default=[], help="constructor arguments, key:value")
    parser.add_argument("--env-kwargs", nargs="*", default=[], help="game options (DefenceConfig), key:value")
    parser.add_argument("--out", type=pathlib.Path, help="append one JSON line per evaluation here")
    parser.add_argument("--checkpoint-dir", type=pathlib.Path, help="checkpoint per chunk; resume from it")
    parser.add_argument("--quick", action="store_true",
                        help="tiny run (seconds): one seed, one chunk of 320 timesteps, 50 evaluation games")
    args = parser.parse_args(argv)
    try:
        kwargs = parse_key_values(args.kwargs, "--kwargs")
        env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    except ValueError as err:
        parser.error(str(err))
    if args.quick:
        args.seeds, args.chunk, args.chunks, args.n_eval = args.seeds[:1], 320, 1, 50
        tiny = {"n_steps": 8, "batch_size": 32} if args.algo == "mappo" else {"learning_starts": 64, "batch_size": 32}
        kwargs = {**tiny, **kwargs}
    if min(args.chunk, args.chunks, args.n_blue, args.n_red, args.n_envs, args.n_eval) < 1:
        parser.error("--chunk, --chunks, --n-blue, --n-red, --n-envs and --n-eval must be >= 1")
    torch.set_num_threads(1)
    rows = {seed: curve(args.team, args.opponent, seed, args.chunk, args.chunks, args.policy, args.n_eval, args.algo,
                        args.n_blue, args.n_red, args.n_envs, env_kwargs, args.out, args.checkpoint_dir, **kwargs)
            for seed in args.seeds}
    header = " | ".join(f"{args.chunk * k / 1000:g}k" for k in range(args.chunks + 1))
    print(f"\n| timesteps | {header} |\n|---|" + "---|" * (args.chunks + 1))
    for seed, rates in rows.items():
        print(f"| seed {seed} | " + " | ".join(f"{r:.2f}" for r in rates) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
