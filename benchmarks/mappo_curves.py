"""MAPPO vs MADDPG learning curves in 1v1: blue against the scripted red, at equal timesteps and at equal time.

Each algorithm uses the set-up of its slow learning check (``tests/mappo/test_mappo_learning.py``: 32 copies,
``n_steps`` 64, the study's defaults; ``tests/maddpg/test_learning.py``: 16 copies, one gradient step per VecEnv
step, the study's defaults) and is evaluated every ``--chunk`` timesteps (drone steps) over 200 deterministic
games on a VecEnv seeded ``1000 + seed``. The runs of one seed are interleaved (MAPPO, then MADDPG), so
a change in the machine's load hits both.

Two axes: timesteps, and training time, measured as the CPU time of this one-thread process while it
trains (evaluation excluded). On an idle core that equals the wall-clock time; on a shared machine it is
the wall-clock time the run would take alone, which wall-clock time itself is not.

    python benchmarks/mappo_curves.py --seeds 0 1 2            # ~10 minutes on one core
    python benchmarks/mappo_curves.py --n-blue 3 --n-red 3     # 3v3 (hours on a shared 2-core CPU)
    python benchmarks/mappo_curves.py --quick                  # seconds, a smoke test
    python benchmarks/mappo_curves.py --tables-from curves.json  # the tables of a run saved with --json

One torch thread; prints the per-seed curves and two markdown tables (mean ± std over seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import numpy as np  # noqa: E402
import torch  # noqa: E402

from sb3_marl_gnn import MADDPG, MAPPO, evaluate_teams, make_defence_vec_env  # noqa: E402

ALGOS = ("MAPPO", "MADDPG")


def build(algo: str, seed: int, n_blue: int, n_red: int, quick: bool):
    """The algorithm's learning-check set-up (blue learns, the scripted red plays)."""
    common = {"learning_teams": ("blue",), "opponent": "heuristic", "seed": seed}
    if algo == "MAPPO":
        env = make_defence_vec_env(n_envs=4 if quick else 32, n_blue=n_blue, n_red=n_red, seed=seed)
        return MAPPO("GnnCriticPolicy", env, n_steps=16 if quick else 64, **common)
    env = make_defence_vec_env(n_envs=4 if quick else 16, n_blue=n_blue, n_red=n_red, seed=seed)
    extra = {"learning_starts": 64, "batch_size": 32} if quick else {}
    return MADDPG("GnnCriticPolicy", env, **common, **extra)


def curve(algo: str, seed: int, chunk: int, chunks: int, n_blue: int, n_red: int, n_eval: int,
          quick: bool) -> list[tuple[int, float, float, float]]:
    """``[(timesteps, training CPU seconds, training wall seconds, blue win rate)]``, from the untrained model."""
    model = build(algo, seed, n_blue, n_red, quick)
    eval_env = make_defence_vec_env(n_envs=50, n_blue=n_blue, n_red=n_red, seed=1000 + seed)
    points = [(0, 0.0, 0.0, evaluate_teams(model, eval_env, n_episodes=n_eval)["blue"]["win_rate"])]
    cpu = wall = 0.0
    for k in range(1, chunks + 1):
        c0, w0 = time.process_time(), time.perf_counter()
        # learn in whole rollouts / steps up to the next checkpoint (MAPPO rounds up to its rollout size)
        model.learn(k * chunk - model.num_timesteps, reset_num_timesteps=False)
        cpu += time.process_time() - c0
        wall += time.perf_counter() - w0
        rate = evaluate_teams(model, eval_env, n_episodes=n_eval)["blue"]["win_rate"]
        points.append((int(model.num_timesteps), cpu, wall, rate))
        print(f"{algo:6} seed {seed} {model.num_timesteps:>7} timesteps {cpu:6.1f} s cpu {wall:6.1f} s wall: "
              f"blue win rate {rate:.3f}", flush=True)
    return points


def at_time(points: list[tuple[int, float, float, float]], seconds: float) -> tuple[float, bool]:
    """The win rate of the last evaluation whose training CPU time is at most ``seconds``, and whether the
    run had already ended by then."""
    done = [p for p in points if p[1] <= seconds]
    return done[-1][3], seconds > points[-1][1]


def mean_sd(values: list[float]) -> str:
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}" if len(values) > 1 else f"{values[0]:.2f}"


def tables(runs: dict[str, dict[int, list]], chunk: int, chunks: int) -> str:
    seeds = sorted(next(iter(runs.values())))
    lines = [f"blue win rate against the scripted red, mean ± std over seeds {seeds}", "",
             "| timesteps | " + " | ".join(ALGOS) + " |", "|---|" + "---|" * len(ALGOS)]
    for k in range(chunks + 1):
        cells = [mean_sd([runs[a][s][k][3] for s in seeds]) for a in ALGOS]
        lines.append(f"| {k * chunk:,} | " + " | ".join(cells) + " |")
    # time budgets on both algorithms' scales: quarters of the faster one's run, sixths of the slower one's
    ends = [np.mean([runs[a][s][-1][1] for s in seeds]) for a in ALGOS]
    grid = sorted({round(min(ends) * i / 4, 1) for i in range(1, 5)} | {round(max(ends) * i / 6, 1)
                                                                       for i in range(1, 7)})
    lines += ["", "(`*`: that algorithm's runs had all ended, its last evaluation is shown)", "",
              "| training CPU seconds | " + " | ".join(ALGOS) + " |", "|---|" + "---|" * len(ALGOS)]
    for seconds in grid:
        cells = []
        for a in ALGOS:
            rates, ended = zip(*(at_time(runs[a][s], seconds) for s in seeds))
            cells.append(mean_sd(list(rates)) + (" *" if all(ended) else ""))
        lines.append(f"| {seconds:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--chunk", type=int, default=8_192, help="timesteps between evaluations")
    parser.add_argument("--chunks", type=int, default=10)
    parser.add_argument("--n-blue", type=int, default=1)
    parser.add_argument("--n-red", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write the raw curves to this file")
    parser.add_argument("--tables-from", default=None, metavar="JSON",
                        help="print the tables of curves written earlier with --json (no training)")
    parser.add_argument("--quick", action="store_true",
                        help="tiny run (seconds): one seed, 2 chunks of 256 timesteps, 20 evaluation games")
    args = parser.parse_args(argv)
    n_eval = 200
    if args.quick:
        args.seeds, args.chunk, args.chunks, n_eval = args.seeds[:1], 256, 2, 20
    if args.chunk < 1 or args.chunks < 1:
        parser.error("--chunk and --chunks must be >= 1")
    if args.tables_from:
        with open(args.tables_from, encoding="utf-8") as f:
            runs = {a: {int(s): pts for s, pts in r.items()} for a, r in json.load(f).items()}
        print(tables(runs, args.chunk, args.chunks))
        return 0
    torch.set_num_threads(1)
    runs = {a: {} for a in ALGOS}
    for seed in args.seeds:
        for algo in ALGOS:
            runs[algo][seed] = curve(algo, seed, args.chunk, args.chunks, args.n_blue, args.n_red, n_eval,
                                     args.quick)
    print(f"\n{args.n_blue}v{args.n_red}, torch {torch.__version__}, 1 thread\n")
    print(tables(runs, args.chunk, args.chunks))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({a: {str(s): pts for s, pts in r.items()} for a, r in runs.items()}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
