"""Command line: train MADDPG on the defence game, print the study's evaluation table, save the model.

    python -m sb3_marl_gnn.train --n-blue 3 --n-red 3 --timesteps 30000 --out out/

The defaults finish in a few minutes on a laptop CPU (both teams learn, graph critics).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import torch

from . import MADDPG, evaluate_teams, make_defence_vec_env
from .common.evaluation import format_table


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-blue", type=int, default=3)
    p.add_argument("--n-red", type=int, default=3)
    p.add_argument("--n-envs", type=int, default=8, help="game copies stepped together")
    p.add_argument("--timesteps", type=int, default=30_000, help="drone steps to train (SB3 timesteps)")
    p.add_argument("--policy", default="GnnCriticPolicy", choices=sorted(MADDPG.policy_aliases))
    p.add_argument("--learning-teams", nargs="+", default=["blue", "red"], choices=["blue", "red"])
    p.add_argument("--max-cycles", type=int, default=30)
    p.add_argument("--eval-episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out"))
    p.add_argument("--verbose", type=int, default=0)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    game = dict(n_blue=args.n_blue, n_red=args.n_red, max_cycles=args.max_cycles)
    env = make_defence_vec_env(n_envs=args.n_envs, seed=args.seed, **game)
    model = MADDPG(args.policy, env, learning_teams=tuple(args.learning_teams), seed=args.seed,
                   verbose=args.verbose)
    start = time.perf_counter()
    model.learn(args.timesteps, progress_bar=False)
    seconds = time.perf_counter() - start
    eval_env = make_defence_vec_env(n_envs=50, seed=args.seed + 10_000, **game)
    results = evaluate_teams(model, eval_env, n_episodes=args.eval_episodes)
    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "maddpg_defence")
    summary = {"game": game, "timesteps": args.timesteps, "train_seconds": round(seconds, 1),
               "policy": args.policy, "evaluation": results}
    (args.out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    print(f"trained MADDPG ({args.policy}) on {args.n_blue}v{args.n_red} for {args.timesteps} timesteps "
          f"in {seconds:.0f} s")
    print(format_table(results))
    print(f"model saved to {args.out / 'maddpg_defence.zip'}")
    return summary


if __name__ == "__main__":
    main()
