"""Learning curve of one MADDPG or MADDPGv2 team against a fixed opponent: win rate every ``--chunk`` timesteps.

The set-up of ``tests/maddpg/test_learning.py`` and ``tests/maddpgv2/test_learning.py`` (16 copies, one
gradient step per VecEnv step, the study's defaults, 200 deterministic evaluation games on a VecEnv seeded
``1000 + seed``), evaluated as it goes. ``--algo maddpgv2`` trains on the goal-mode env
(``goal_conditioned=True``, Elo curriculum, HER with ``goal_distribution_v2``, k = 4) and evaluates on a
goal-mode env without a goal sampler, i.e. with the true goals, so both algorithms play the same game.

    python benchmarks/learning_curve.py --team red --opponent heuristic --seeds 0 1   # ~4 min per seed
    python benchmarks/learning_curve.py --algo maddpgv2 --team blue --chunk 16000 --chunks 5 --seeds 0 1 2
    python benchmarks/learning_curve.py --n-blue 3 --n-red 3 ...                      # other team sizes
    python benchmarks/learning_curve.py --quick                                        # seconds, a smoke test

One torch thread; prints one markdown row per seed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import torch  # noqa: E402

from sb3_marl_gnn import MADDPG, MADDPGv2, evaluate_teams, make_defence_vec_env  # noqa: E402

ALGOS = {"maddpg": MADDPG, "maddpgv2": MADDPGv2}


def curve(team: str, opponent: str, seed: int, chunk: int, chunks: int, policy: str,
          n_eval: int = 200, algo: str = "maddpg", n_blue: int = 1, n_red: int = 1, **model_kwargs) -> list[float]:
    goal = algo == "maddpgv2"
    env = make_defence_vec_env(n_envs=16, n_blue=n_blue, n_red=n_red, seed=seed, goal_conditioned=goal)
    model = ALGOS[algo](policy, env, learning_teams=(team,), opponent=opponent, seed=seed, **model_kwargs)
    # No goal sampler on the evaluation env: MADDPGv2 is evaluated on the true goals.
    eval_env = make_defence_vec_env(n_envs=50, n_blue=n_blue, n_red=n_red, seed=1000 + seed, goal_conditioned=goal)
    rates = [evaluate_teams(model, eval_env, n_episodes=n_eval)[team]["win_rate"]]
    start = time.perf_counter()
    for _ in range(chunks):
        model.learn(chunk, reset_num_timesteps=False)
        rates.append(evaluate_teams(model, eval_env, n_episodes=n_eval)[team]["win_rate"])
        print(f"{algo} {team} seed {seed} {model.num_timesteps:>8} timesteps: win rate {rates[-1]:.3f} "
              f"({time.perf_counter() - start:.0f} s)", flush=True)
    return rates


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=sorted(ALGOS), default="maddpg")
    parser.add_argument("--team", choices=("blue", "red"), default="red")
    parser.add_argument("--n-blue", type=int, default=1)
    parser.add_argument("--n-red", type=int, default=1)
    parser.add_argument("--opponent", default="heuristic", help="'heuristic', 'passive' or a model path")
    parser.add_argument("--policy", default="GnnCriticPolicy")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--chunk", type=int, default=32_000, help="timesteps between evaluations")
    parser.add_argument("--chunks", type=int, default=10)
    parser.add_argument("--quick", action="store_true",
                        help="tiny run (seconds): one seed, one chunk of 320 timesteps, 50 evaluation games")
    args = parser.parse_args(argv)
    extra: dict = {}
    n_eval = 200
    if args.quick:
        args.seeds, args.chunk, args.chunks, n_eval = args.seeds[:1], 320, 1, 50
        extra = {"learning_starts": 64, "batch_size": 32}
    if args.chunk < 1 or args.chunks < 1 or args.n_blue < 1 or args.n_red < 1:
        parser.error("--chunk, --chunks, --n-blue and --n-red must be >= 1")
    torch.set_num_threads(1)
    rows = {seed: curve(args.team, args.opponent, seed, args.chunk, args.chunks, args.policy, n_eval, args.algo,
                        args.n_blue, args.n_red, **extra)
            for seed in args.seeds}
    header = " | ".join(f"{args.chunk * k / 1000:g}k" for k in range(args.chunks + 1))
    print(f"\n| timesteps | {header} |\n|---|" + "---|" * (args.chunks + 1))
    for seed, rates in rows.items():
        print(f"| seed {seed} | " + " | ".join(f"{r:.2f}" for r in rates) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
